"""Does what the hand took fit the words that asked for it? Colour first, then the noun.

Once an object is in the hand it can no longer be pointed at, but what it looked like on
the table can still be read: ``verify_grasp`` hands this module the region that vanished
from the grasp's observation (a ``proposals.Region``, measured on the *before* image) and
the query that made the grasp. Each word that can be checked on one region alone is:

* **colour**, the strongest cue: the CIELAB ΔE between the region's median colour and the
  named paint as the camera would show it (``colour_names.as_seen``) on some face of an
  object, lit by any of ``SHADING`` before the sensor clips (a bright orange's shaded slope
  still reads orange), against the best term of another colour category. A region that
  fits another category by ``COLOUR_MARGIN`` better, while the named colour fits worse than
  ``COLOUR_FLOOR``, is of another colour.
* **noun and shape words**, weak cues: grounding's type posteriors. Only a posterior below
  ``NOUN_FLOOR`` for every type the word can mean is a mismatch (a ball for "the book").
* **size words** and **relations** cannot be checked on the held object alone: skipped,
  and said so.

Conservative on purpose: a false "mismatch" costs a put-back and a retry, a missed one
leaves the old behaviour. Thresholds were set on seen-type scenes only
(``python -m maple_agent.bench.referent_check``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from maple_agent.language.colours import BASIC_NAMES
from maple_agent.language.reference import NounPhrase, parse
from maple_agent.language.vocabulary import KNOWN, POSITIONAL
from maple_agent.perception.colour_names import (
    _LINEAR_BYTES,
    CAMERA_GAIN,
    CAMERA_OFFSET,
    colour,
    delta_e,
    linear_to_lab,
    srgb_to_linear,
)
from maple_agent.perception.grounding import type_posteriors
from maple_agent.perception.proposals import Region

COLOUR_TERMS = (*BASIC_NAMES, "cyan")  # what a region's colour is compared among
SHADING = np.geomspace(0.2, 2.0, 31)  # light on a face relative to the table's: turned away (< 1) or shiny (> 1)
COLOUR_MARGIN = 12.0  # ΔE: another term fits this much better than the named colour: another colour
COLOUR_FLOOR = 15.0  # ΔE: a named colour fitting this well is never a mismatch, whatever the margin
COLOUR_SCALE = 3.0  # ΔE: how fast the colour verdict's confidence grows past the margin
NOUN_FLOOR = 0.003  # posterior of every type the noun (or shape word) can mean: below it, another thing
MIN_PIXELS = 20  # a region smaller than this is too little to read


@dataclass(frozen=True)
class ReferentCheck:
    """The verdict, the words it rests on, and what was seen."""

    matches: bool
    confidence: float  # in the verdict (matches or not), 0.5 when nothing could be checked
    reasons: list[str]  # why it does not match (empty when it does)
    saw: str  # "a black tin-like object"
    asked: str  # the target phrase's words that were read: "red can"
    checked: list[str] = field(default_factory=list)  # "colour red", "noun can"
    skipped: list[str] = field(default_factory=list)  # words that cannot be checked after the pick, and why
    evidence: dict[str, float | str] = field(default_factory=dict)  # the measured numbers


def _phrase_words(phrase: NounPhrase) -> str:
    words = [phrase.size, phrase.colour.name if phrase.colour else None, phrase.shape, phrase.noun or "object"]
    return " ".join(w for w in words if w)


def paint(name: str) -> np.ndarray:
    """The linear RGB of the paint a colour word names, before the camera's exposure."""
    return colour(name).paint


def appearance_distances(rgb_pixels: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """ΔE from a patch to how each named colour would look on some face of an object.

    The camera reads paint as ``CAMERA_GAIN`` × paint + ``CAMERA_OFFSET``, clipped where
    the sensor saturates (``colour_names.as_seen``): that is a face lit like the table. A
    face turned from the light (a cone's slope, a bottle's shoulder) gets less, a shiny
    one more; so each paint is lit by every factor of ``SHADING`` before the clip and the
    best kept. Lit before the clip, not after: a bright orange whose red saturates on top
    is still orange, not brown, on its shaded side.
    """
    pixels = np.asarray(rgb_pixels).reshape(-1, 3)
    linear = np.median(_LINEAR_BYTES[pixels] if pixels.dtype == np.uint8
                       else srgb_to_linear(pixels.astype(float) / 255.0), axis=0)
    patch = linear_to_lab(linear[None])[0]
    paints = np.stack([paint(n) for n in names])  # (K, 3)
    lit = np.clip(SHADING[:, None, None] * CAMERA_GAIN * paints[None] + CAMERA_OFFSET, 0.0, 1.0)  # (S, K, 3)
    return delta_e(linear_to_lab(lit), patch).min(axis=0)


def colour_category(name: str) -> str:
    """The colour term a colour word belongs to: itself when it is one, else the nearest
    paint ("crimson": red)."""
    if name in COLOUR_TERMS:
        return name
    labs = linear_to_lab(np.stack([paint(n) for n in COLOUR_TERMS]))
    return COLOUR_TERMS[int(np.argmin(delta_e(labs, linear_to_lab(paint(name)[None])[0])))]


def colour_fit(rgb: np.ndarray, name: str) -> tuple[float, float, str]:
    """(ΔE to the named colour, ΔE to the best term of another category, that term) for a patch."""
    category = colour_category(name)
    others = tuple(n for n in COLOUR_TERMS if n != category)
    d = appearance_distances(rgb, (name, *others))
    best = int(np.argmin(d[1:]))
    return float(d[0]), float(d[1 + best]), others[best]


def describe(region: Region) -> tuple[str, str, dict[str, float]]:
    """(colour term, the type it looks like, P(type | region) by type) of a region."""
    types, posterior, _ = type_posteriors([region])
    d = appearance_distances(region.rgb, COLOUR_TERMS)
    return COLOUR_TERMS[int(np.argmin(d))], types[int(np.argmax(posterior[0]))], dict(zip(types, posterior[0].tolist()))


def check_referent(query: str, region: Region) -> ReferentCheck:
    """Check one measured region against the target phrase of ``query``."""
    parsed = parse(query)
    target = parsed.target
    asked = _phrase_words(target)
    skipped = []
    if parsed.relation in POSITIONAL or parsed.anchors:
        skipped.append(f"relation {parsed.relation}: where it stood, not what it is")
    elif parsed.relation is not None:
        skipped.append(f"relation {parsed.relation}: relative to the other objects")
    if target.size is not None:
        skipped.append(f"size {target.size}: relative to the other objects")
    pixels = int(np.asarray(region.mask).sum())
    if pixels < MIN_PIXELS or len(region.rgb) < 3:
        return ReferentCheck(True, 0.5, [], "too little of it to see", asked, [],
                             [*skipped, f"only {pixels} pixels to read"],
                             {"pixels": float(pixels)})
    seen_colour, seen_type, posterior = describe(region)
    saw = f"{'an' if seen_colour[0] in 'aeiou' else 'a'} {seen_colour} {seen_type}-like object"
    checked, reasons, p_match = [], [], []
    evidence: dict[str, float | str] = {"seen_colour": seen_colour, "seen_type": seen_type, "pixels": float(pixels)}

    if target.colour is not None:
        named, other, other_name = colour_fit(region.rgb, target.colour.name)
        margin = named - other
        evidence.update(colour_delta_e=named, colour_best_other=other_name, colour_margin=margin)
        checked.append(f"colour {target.colour.name}")
        mismatch = margin > COLOUR_MARGIN and named > COLOUR_FLOOR
        p = 1.0 / (1.0 + np.exp((margin - COLOUR_MARGIN) / COLOUR_SCALE))
        p_match.append(p if named > COLOUR_FLOOR else max(p, 0.95))
        if mismatch:
            reasons.append(f"it looks {other_name}, not {target.colour.name} "
                           f"(ΔE {named:.0f} to {target.colour.name}, {other:.0f} to {other_name})")

    wanted = KNOWN.denoted(target.noun, target.shape)
    if wanted is not None and not wanted:
        skipped.append(f"{asked}: no catalog type has that noun and shape")
    elif wanted is not None:
        fit = float(sum(posterior.get(t, 0.0) for t in wanted))
        word = " ".join(w for w in (target.shape, target.noun) if w)
        evidence.update(noun_posterior=fit)
        checked.append(" ".join(["shape"] * bool(target.shape) + ["noun"] * bool(target.noun)) + f" {word}")
        p_match.append(min(1.0, fit / (2 * NOUN_FLOOR)) if fit < 2 * NOUN_FLOOR else 1.0)
        if fit < NOUN_FLOOR:
            reasons.append(f"its shape reads as a {seen_type}, not a {word} (posterior {fit:.3f})")

    matches = not reasons
    if not p_match:
        confidence = 0.5
    else:
        overall = float(np.prod(p_match))
        confidence = overall if matches else 1.0 - overall
    return ReferentCheck(matches, round(float(confidence), 3), reasons, saw, asked, checked, skipped, evidence)
