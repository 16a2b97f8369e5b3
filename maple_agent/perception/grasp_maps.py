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
ANGLE_SIGMA = 4.0  # px: a peak's angle is the quality-weighted mean of the doubled-angle vectors this far around it


ONE_ANGLE, TWO_ANGLES = 1.0, 2.0  # the angle channel's values: one right angle, or two at 90° (either is right)


def rects_to_maps(rects: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(K, 5) rectangles [u, v, theta, w, h] (NaN rows ignored) → (5, H, W) float32 maps:
    quality, cos 2θ, sin 2θ, width, and which angles are right there.

    Quality peaks at each rectangle's centre and falls off towards its middle part's edges,
    so the best pixel of a predicted map is a rectangle's centre, not any plateau pixel;
    angle and width come from the rectangle that peaks highest there. The fifth map says
    how the angle may be learnt at each pixel: ``ONE_ANGLE`` where every rectangle over it
    has the same angle; ``TWO_ANGLES`` where two perpendicular ones meet (a cube's or a
    pyramid's centre: in the doubled angle they are opposite vectors, and training takes
    whichever the prediction is nearer); 0 where more meet (a ball's centre, 8 angles) or
    none. Regressing the mean there taught the network an angle that no object has
    (measured: it then answered 0° for books and pills); leaving two-fold centres
    unsupervised left pyramids' angles at random (9 of 26 wrong with the true mask).
    """
    quality = np.zeros(shape, np.float32)
    cos2 = np.zeros(shape, np.float32)
    sin2 = np.zeros(shape, np.float32)
    width = np.zeros(shape, np.float32)
    first = np.full(shape, np.nan, np.float32)  # the first and second distinct angles over each pixel
    second = np.full(shape, np.nan, np.float32)
    more = np.zeros(shape, bool)  # a third distinct angle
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
        f, g = first[window], second[window]
        fresh = inside & np.isnan(f)
        new_angle = inside & ~fresh & (np.abs(np.sin(f - theta)) > 1e-3)
        third = new_angle & ~np.isnan(g) & (np.abs(np.sin(g - theta)) > 1e-3)
        g[new_angle & np.isnan(g)] = theta
        f[fresh] = theta
        more[window] |= third
        better = inside & (peak > quality[window])
        quality[window][better] = peak[better]
        cos2[window][better] = np.cos(2 * theta)
        sin2[window][better] = np.sin(2 * theta)
        width[window][better] = w / WIDTH_SCALE
    one = ~np.isnan(first) & np.isnan(second)
    two = ~np.isnan(second) & ~more & (np.abs(np.cos(first - second)) < 1e-3)
    angles = np.where(one, ONE_ANGLE, np.where(two, TWO_ANGLES, 0.0)).astype(np.float32)
    return np.stack([quality, cos2, sin2, width, angles])


def extract_grasps(
    maps: np.ndarray,
    mask: np.ndarray | None = None,
    k: int = 5,
    nms_radius: int = 4,
    finger_px: float = 5.0,
    min_quality: float = 0.05,
) -> list[Grasp2D]:
    """Top-``k`` peaks of the quality map (inside ``mask``), with non-maximum suppression.

    Each peak's angle is read from the quality-weighted mean of the angle vectors around it
    (``ANGLE_SIGMA``), not from its pixel alone: where the network is unsure of the angle
    its vector there is short and turns from pixel to pixel, and the graspable
    neighbourhood agrees better (val, 2000 samples, the network alone: Top-1 0.8725 →
    0.8805, 28 won and 12 lost; a smoothed width lost as many as it won, so width stays the pixel's).
    """
    quality, cos2, sin2, width = (np.asarray(m, np.float32) for m in maps[:4])
    reach = (int(4 * ANGLE_SIGMA) | 1, int(4 * ANGLE_SIGMA) | 1)
    cos2, sin2 = (cv2.GaussianBlur(np.clip(quality, 0.0, None) * c, reach, ANGLE_SIGMA) for c in (cos2, sin2))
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
