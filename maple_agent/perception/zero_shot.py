"""The zero-shot baseline: the second source's best mask and a grasp from its geometry.

The paper's Molmo + SAM2 + GraspNet baseline, with nothing learned. The jaws close on
the region's cross-section at the pads' height, a little below its top: for a solid
standing on the table, seen from above, that section is the pixels whose surface is at
least that high, so a bottle is taken by its neck and a cone across its upper part,
not across the footprint. The footprint's minimum-area rectangle, taken on the table from
the region's points, gives the narrow axis the jaws close along (a ramp closes along its
ridge); the section gives the centre, the opening (its extent along that axis plus a
margin) and the depth at which the fingers are 2 cm wide. Round footprints also get the
other closing directions, as further-ranked candidates.
"""

from __future__ import annotations

import numpy as np

from maple_agent.errors import TargetNotFound
from maple_agent.perception.detector import Detection
from maple_agent.perception.grasp_maps import rects_to_maps
from maple_agent.perception.proposals import (
    ABOVE_TABLE,
    Candidate,
    MaskSource,
    footprint_rect,
    table_heights,
    top_offset,
)
from maple_agent.types import CameraView, Grasp2D

FINGER_WIDTH = 0.02  # m, the rectangle's short side
OPENING_MARGIN = 1.15  # the opening, as a multiple of the region's narrow extent
ROUND_ASPECT = 1.2  # long / short side below which a region counts as round
RAMP_OFFSET = 0.5  # top offset from which a region is a ramp (a wedge ≈ 0.8; every other catalog type < 0.3)
PAD_DEPTH = 0.025  # m below the region's top where the pads close (half way down a shorter one)


def closing_section(view: CameraView, mask: np.ndarray) -> np.ndarray:
    """The region's pixels at least as high as the pads close: its cross-section there."""
    heights = view.point_cloud()[..., 2][mask]
    valid = np.isfinite(heights)
    if not valid.any():
        return mask
    top = float(np.percentile(heights[valid], 95))
    section = np.zeros_like(mask)
    section[mask] = heights >= top - min(PAD_DEPTH, 0.5 * top)  # invalid depth compares False
    return section if section.sum() >= 3 else mask


def _direction(t: float) -> np.ndarray:
    """The on-screen unit vector at angle ``t`` counter-clockwise from +u (v points down)."""
    return np.array([np.cos(t), -np.sin(t)])


def footprint_axis(view: CameraView, mask: np.ndarray) -> tuple[float, float] | None:
    """(on-screen angle of the footprint's narrow axis, long / short side) from the region's
    points on the table, not its pixels: seen in perspective a tall object shows a side, and
    a wedge's high end looms, so the image's outline can turn the narrow axis by 90°. A ramp
    (its top at one end: ``top_offset`` ≥ ``RAMP_OFFSET``) is closed along its ridge, on
    its two upright ends: its footprint is near square, and the low tip, too thin to stand
    above the table, shortens the side along its slope, so the narrow axis is no guide."""
    selected = mask & (view.depth > 0)
    points, heights = view.point_cloud()[selected], table_heights(view)[selected]
    finite = np.isfinite(points).all(axis=1)
    points, heights = points[finite], heights[finite]
    if len(points) < 3:
        return None
    (cx, cy), (a, b), angle = footprint_rect(points)
    turn = np.deg2rad(angle if a <= b else angle + 90.0)  # the first side (length a) turns by ``angle`` from +x
    raised = heights > ABOVE_TABLE
    if raised.sum() >= 3:
        offset, fraction = top_offset(points[raised], heights[raised])
        if fraction >= RAMP_OFFSET:
            turn = float(np.arctan2(offset[1], offset[0])) + np.pi / 2  # across the slope: along the ridge
    centre = np.array([cx, cy, float(np.median(points[:, 2]))])
    ends = view.project_world(np.stack([centre, centre + 0.01 * np.array([np.cos(turn), np.sin(turn), 0.0])]))
    du, dv = ends[1] - ends[0]
    return float(np.arctan2(-dv, du)), max(a, b) / max(min(a, b), 1e-9)


def geometric_grasps(view: CameraView, mask: np.ndarray, k: int = 5) -> list[Grasp2D]:
    """Ranked rectangles across the footprint's narrow axis (then other angles for round
    footprints), each as wide as the closing section across it."""
    mask = np.asarray(mask, bool)
    axis = footprint_axis(view, mask)
    if axis is None:
        return []
    theta, aspect = axis
    section = closing_section(view, mask)
    sv, su = np.nonzero(section)
    points = np.column_stack([su, sv]).astype(float)
    depth = float(np.median(view.depth[section]))
    finger = FINGER_WIDTH * view.intrinsics.fx / max(depth, 1e-3)
    middle = np.zeros(2)
    for t in (theta, theta + np.pi / 2):  # the section's middle along the closing axis and across it
        spread = points @ _direction(t)
        middle += 0.5 * (spread.min() + spread.max()) * _direction(t)
    round_ = aspect < ROUND_ASPECT
    turns = (0.0, np.pi / 2, np.pi / 4, -np.pi / 4) if round_ else (0.0, np.pi / 2)
    grasps = []
    for rank, turn in enumerate(turns[:k]):
        t = (theta + turn + np.pi / 2) % np.pi - np.pi / 2  # into [-pi/2, pi/2)
        t = t if t > -np.pi / 2 + 1e-6 else t + np.pi
        extent = np.ptp(points @ _direction(t)) + 1.0
        grasps.append(Grasp2D(float(middle[0]), float(middle[1]), float(t), float(extent * OPENING_MARGIN),
                              float(finger), 1.0 / (1 + rank)))
    return grasps


def zero_shot_detect(source: MaskSource, view: CameraView, query: str, k: int = 5,
                     candidates: list[Candidate] | None = None) -> Detection:
    """The source's best candidate for the query (``candidates``: already proposed) and geometric grasps on it."""
    candidates = source.propose(view, query) if candidates is None else candidates
    if not candidates:
        raise TargetNotFound(f"the {source.name} mask source found no object for {query!r}")
    best = candidates[0]
    grasps = geometric_grasps(view, best.mask, k)
    rects = np.array([[g.u, g.v, g.theta, g.width, g.height] for g in grasps], np.float32).reshape(-1, 5)
    return Detection(
        query=query,
        mask=best.mask.astype(np.float32),
        confidence=float(best.score),
        quality=rects_to_maps(rects, best.mask.shape)[0],
        grasps=grasps,
    )
