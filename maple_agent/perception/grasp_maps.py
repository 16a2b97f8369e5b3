"""Grasp rectangles ↔ dense maps (quality, cos 2θ, sin 2θ, width), and maps → ranked grasps.

The maps are what the network regresses; ranked rectangles are what the metric and the
6-DoF lifter take. Angles are doubled so that θ and θ + π (the same parallel-jaw grasp)
have one encoding.
"""

from __future__ import annotations

import cv2
import numpy as np

from maple_agent.types import Grasp2D

WIDTH_SCALE = 40.0  # px: width maps hold width / WIDTH_SCALE so they live near [0, 1]
CENTRE_FRACTION = 0.5  # only the middle of a rectangle along the closing axis is labelled graspable


def rects_to_maps(rects: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(K, 5) rectangles [u, v, theta, w, h] (NaN rows ignored) → (5, H, W) float32 maps:
    quality, cos 2θ, sin 2θ, width, and where the angle is known.

    Quality peaks at each rectangle's centre and falls off towards its middle part's edges,
    so the best pixel of a predicted map is a rectangle's centre, not any plateau pixel;
    angle and width come from the rectangle that peaks highest there. The angle is *known*
    only where every rectangle covering a pixel has the same one: a ball's centre (8
    angles) or a cube's (2) have none, and regressing their mean taught the network an
    angle that no object has (measured: it then answered 0° for books and pills). Training
    supervises the angle only where it is known.
    """
    quality = np.zeros(shape, np.float32)
    cos2 = np.zeros(shape, np.float32)
    sin2 = np.zeros(shape, np.float32)
    width = np.zeros(shape, np.float32)
    first = np.full(shape, np.nan, np.float32)  # the angle of the first rectangle over each pixel
    known = np.zeros(shape, bool)
    for u, v, theta, w, h in rects[~np.isnan(rects).any(axis=1)]:
        half_along, half_across = max(w * CENTRE_FRACTION / 2, 1.0), max(h / 2, 1.0)
        reach = int(np.ceil(np.hypot(half_along, half_across))) + 1
        v0, v1 = max(int(v) - reach, 0), min(int(v) + reach + 1, shape[0])
        u0, u1 = max(int(u) - reach, 0), min(int(u) + reach + 1, shape[1])
        if v0 >= v1 or u0 >= u1:
            continue
        vs, us = np.mgrid[v0:v1, u0:u1].astype(np.float32)
        du, dv = us - u, vs - v
        along = du * np.cos(theta) - dv * np.sin(theta)
        across = du * np.sin(theta) + dv * np.cos(theta)
        inside = (np.abs(along) <= half_along) & (np.abs(across) <= half_across)
        peak = np.exp(-2.0 * ((along / half_along) ** 2 + (across / half_across) ** 2)).astype(np.float32)
        window = (slice(v0, v1), slice(u0, u1))
        fresh = inside & np.isnan(first[window])
        first[window][fresh] = theta
        known[window][fresh] = True
        known[window][inside & ~fresh & (np.abs(np.sin(first[window] - theta)) > 1e-3)] = False
        better = inside & (peak > quality[window])
        quality[window][better] = peak[better]
        cos2[window][better] = np.cos(2 * theta)
        sin2[window][better] = np.sin(2 * theta)
        width[window][better] = w / WIDTH_SCALE
    return np.stack([quality, cos2, sin2, width, known.astype(np.float32)])


def extract_grasps(
    maps: np.ndarray,
    mask: np.ndarray | None = None,
    k: int = 5,
    nms_radius: int = 4,
    finger_px: float = 5.0,
    min_quality: float = 0.05,
) -> list[Grasp2D]:
    """Top-``k`` peaks of the quality map (inside ``mask``), with non-maximum suppression."""
    quality, cos2, sin2, width = (np.asarray(m, np.float32) for m in maps[:4])
    quality = cv2.GaussianBlur(quality, (5, 5), 1.0)
    if mask is not None:
        quality = quality * (np.asarray(mask) > 0.5)
    kernel = np.ones((2 * nms_radius + 1, 2 * nms_radius + 1), np.uint8)
    peaks = (quality == cv2.dilate(quality, kernel)) & (quality > min_quality)
    vs, us = np.nonzero(peaks)
    order = np.argsort(-quality[vs, us])
    grasps: list[Grasp2D] = []
    for index in order:
        v, u = int(vs[index]), int(us[index])
        if any((g.u - u) ** 2 + (g.v - v) ** 2 < nms_radius**2 for g in grasps):
            continue
        theta = 0.5 * float(np.arctan2(sin2[v, u], cos2[v, u]))
        grasps.append(Grasp2D(u, v, theta, max(float(width[v, u]) * WIDTH_SCALE, 1.0), finger_px, float(quality[v, u])))
        if len(grasps) == k:
            break
    return grasps
