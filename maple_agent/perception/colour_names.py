"""Colour words → CIELAB, and how well a patch of pixels fits a colour word.

The words and the paint each one names are the language layer's (``language.colours``:
the xkcd survey and the CSS names), so "crimson", "navy", "teal" or "burnt orange" have a
meaning although the grasp network never read them. Matching is done in CIELAB, where distances follow what
people see. Ranking regions for a word uses the word's own colour and lets exposure
vary; judging whether a region is that colour at all (is it here? is this what was asked
for?) uses what the camera reads of that paint (``as_seen``: the simulator's scene is lit
about 2.8x brighter than the paint, clipped at 1) at the camera's own exposure. A camera's
exposure scales every pixel by an unknown gain, so the ranking fit lets the patch's linear
RGB be rescaled by a gain and charges a price for it: little for darkening (shade and
over-exposure both brighten a surface beyond its name) and more for brightening, so white
still beats grey for "white". Without the gain a dark named colour ("navy") would fit a
black object better than a well-lit blue one.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from maple_agent.language.colours import BASIC_NAMES, colour_name

GAINS = np.geomspace(1 / 24, 4.0, 49)  # exposure gains tried, in linear RGB
DARKEN_PRICE, BRIGHTEN_PRICE = 6.0, 16.0  # ΔE charged per unit of |log gain|
LIGHTNESS_WEIGHT = 0.5  # CIE94's textile setting: lightness differences count half


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] → linear RGB."""
    rgb = np.asarray(rgb, dtype=float)
    return np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)


_RGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_WHITE = _RGB_TO_XYZ.sum(axis=1)  # D65
_LINEAR_TO_WHITE_XYZ = _RGB_TO_XYZ / _WHITE[:, None]  # XYZ over the white point's
# (f(X), f(Y), f(Z), 1) → Lab
_F_TO_LAB = np.array([[0.0, 116.0, 0.0, -16.0], [500.0, -500.0, 0.0, 0.0], [0.0, 200.0, -200.0, 0.0]])
_LINEAR_BYTES = srgb_to_linear(np.arange(256) / 255.0)  # each 8-bit sRGB value's linear one


def linear_to_lab(linear: np.ndarray) -> np.ndarray:
    """Linear RGB (..., 3), clipped to [0, 1] as a sensor saturates → CIELAB (..., 3), in
    float32 for float32 input (a camera image: cv2's per-pixel transforms, ~10× numpy's)."""
    linear = np.asarray(linear)
    dtype = np.float32 if linear.dtype == np.float32 else np.float64
    flat = np.clip(linear, 0.0, 1.0).astype(dtype, copy=False).reshape(-1, 1, 3)
    xyz = cv2.transform(flat, _LINEAR_TO_WHITE_XYZ.astype(dtype))
    f = cv2.pow(xyz, 1.0 / 3.0)  # xyz >= 0: the cube root
    small = xyz <= (6 / 29) ** 3
    f[small] = xyz[small] / (3 * (6 / 29) ** 2) + 4 / 29
    return cv2.transform(f, _F_TO_LAB.astype(dtype)).reshape(linear.shape)


def rgb8_to_lab(rgb: np.ndarray) -> np.ndarray:
    """sRGB in 0–255 → CIELAB; an 8-bit image goes through a table of the 256 linear values (float32)."""
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8:
        return linear_to_lab(_LINEAR_BYTES.astype(np.float32)[rgb])
    return linear_to_lab(srgb_to_linear(rgb.astype(float) / 255.0))


def delta_e(lab: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Colour difference with lightness weighted by ``LIGHTNESS_WEIGHT`` (broadcasts)."""
    d = np.asarray(lab) - np.asarray(reference)
    return np.sqrt((LIGHTNESS_WEIGHT * d[..., 0]) ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2)


@dataclass(frozen=True)
class ColourWord:
    name: str
    lab: np.ndarray  # the name's own colour; ranking regions against it, exposure free, is what val prefers
    seen: np.ndarray  # what the camera reads of a surface painted this colour (``as_seen``): for absolute judgements
    paint: np.ndarray  # the name's linear RGB, before any camera


# The overhead camera's response to paint, linear: seen = gain * paint + offset, clipped at 1
# (the scene is lit brighter than the paint). ``python -m maple_agent.world.profiles`` fits it
# on the paint colours of seen objects.
CAMERA_GAIN, CAMERA_OFFSET = 2.779, 0.0218


def as_seen(rgb: np.ndarray) -> np.ndarray:
    """The Lab the camera reads of a surface of sRGB colour ``rgb`` (0..1)."""
    return linear_to_lab(np.clip(CAMERA_GAIN * srgb_to_linear(np.asarray(rgb, float)) + CAMERA_OFFSET, 0.0, 1.0))


@lru_cache(maxsize=1024)
def colour(name: str) -> ColourWord:
    """A colour word's Lab, what the camera reads of its paint, and the paint (``ToolInputError``: no colour)."""
    said = colour_name(name)
    rgb = np.array(said.rgb)
    return ColourWord(said.name, rgb8_to_lab(rgb * 255.0), as_seen(rgb), srgb_to_linear(rgb))


def patch_distances(rgb_pixels: np.ndarray, references: np.ndarray, exposure: bool = True) -> np.ndarray:
    """How far a patch's colour is from each reference Lab (K, 3), letting exposure vary:
    the best ΔE over gains applied to the patch's median linear colour, plus the gain's price
    (``exposure=False``: at the camera's own exposure, which the references are calibrated to)."""
    pixels = np.asarray(rgb_pixels).reshape(-1, 3)
    linear = np.median(_LINEAR_BYTES[pixels] if pixels.dtype == np.uint8
                       else srgb_to_linear(pixels.astype(float) / 255.0), axis=0)
    gains = GAINS if exposure else np.ones(1)
    labs = linear_to_lab(gains[:, None] * linear[None])  # (G, 3)
    log_gain = np.log(gains)
    price = np.where(log_gain < 0, -DARKEN_PRICE * log_gain, BRIGHTEN_PRICE * log_gain)
    cost = delta_e(labs[:, None], np.atleast_2d(references)[None]) + price[:, None]
    return cost.min(axis=0)


def nearest_name(rgb_pixels: np.ndarray, names: tuple[str, ...] = BASIC_NAMES) -> str:
    """The one of ``names`` (lexicon names) the patch looks most like to this camera."""
    return names[int(np.argmin(patch_distances(rgb_pixels, seen_labs(names), exposure=False)))]


@lru_cache(maxsize=8)
def seen_labs(names: tuple[str, ...]) -> np.ndarray:
    """(K, 3) what the camera reads of each of ``names``."""
    return np.stack([colour(n).seen for n in names])
