"""The zero-shot baseline: the second source's best mask and a grasp from its geometry.

The paper's Molmo + SAM2 + GraspNet baseline, with nothing learned: the region's
minimum-area rectangle gives the centre and the narrow axis the jaws close along, the
opening is the region's extent across that axis plus a margin, and the finger width is
2 cm at the region's depth. Round regions also get the other closing directions, as
further-ranked candidates.
"""

from __future__ import annotations

import cv2
import numpy as np

from maple_agent.errors import TargetNotFound
from maple_agent.perception.detector import Detection
from maple_agent.perception.grasp_maps import rects_to_maps
from maple_agent.perception.proposals import MaskSource
from maple_agent.types import CameraView, Grasp2D

FINGER_WIDTH = 0.02  # m, the rectangle's short side
OPENING_MARGIN = 1.15  # the opening, as a multiple of the region's narrow extent
ROUND_ASPECT = 1.2  # long / short side below which a region counts as round


def geometric_grasps(view: CameraView, mask: np.ndarray, k: int = 5) -> list[Grasp2D]:
    """Ranked rectangles across the region's narrow axis (then other angles for round ones)."""
    vs, us = np.nonzero(mask)
    if len(us) < 3:
        return []
    (cu, cv), (w, h), angle = cv2.minAreaRect(np.column_stack([us, vs]).astype(np.float32))
    # cv2's angle turns the box's first side (length w) clockwise on screen from +u;
    # the jaws close along the shorter side, counter-clockwise from +u in Grasp2D.
    narrow, wide = (w, h) if w <= h else (h, w)
    theta = -np.deg2rad(angle if w <= h else angle + 90.0)
    depth = float(np.median(view.depth[mask.astype(bool)]))
    finger = FINGER_WIDTH * view.intrinsics.fx / max(depth, 1e-3)
    round_ = wide / max(narrow, 1.0) < ROUND_ASPECT
    turns = (0.0, np.pi / 2, np.pi / 4, -np.pi / 4) if round_ else (0.0, np.pi / 2)
    grasps = []
    for rank, turn in enumerate(turns[:k]):
        t = (theta + turn + np.pi / 2) % np.pi - np.pi / 2  # into [-pi/2, pi/2)
        t = t if t > -np.pi / 2 + 1e-6 else t + np.pi
        opening = (narrow if round_ or turn == 0.0 else wide) * OPENING_MARGIN
        grasps.append(Grasp2D(float(cu), float(cv), float(t), float(max(opening, 1.0)), float(finger), 1.0 / (1 + rank)))
    return grasps


def zero_shot_detect(source: MaskSource, view: CameraView, query: str, k: int = 5) -> Detection:
    """The source's best candidate for the query and geometric grasps on it."""
    candidates = source.propose(view, query)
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
