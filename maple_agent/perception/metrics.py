"""The paper's metrics: rectangle grasp success (IoU > 0.25 and angle < 30°) and mask IoU."""

from __future__ import annotations

import cv2
import numpy as np

from maple_agent.types import Grasp2D

IOU_THRESHOLD = 0.25
ANGLE_THRESHOLD = np.deg2rad(30.0)


def angle_difference(a: float, b: float) -> float:
    """Difference of two jaw angles modulo 180° (a grasp and its half-turn are the same)."""
    d = abs(a - b) % np.pi
    return float(min(d, np.pi - d))


def rectangle_iou(a: Grasp2D, b: Grasp2D) -> float:
    """Intersection over union of two rotated rectangles."""
    ra = ((a.u, a.v), (a.width, a.height), -np.rad2deg(a.theta))
    rb = ((b.u, b.v), (b.width, b.height), -np.rad2deg(b.theta))
    kind, points = cv2.rotatedRectangleIntersection(ra, rb)
    if kind == cv2.INTERSECT_NONE or points is None:
        return 0.0
    inter = cv2.contourArea(cv2.convexHull(points))
    union = a.width * a.height + b.width * b.height - inter
    return float(inter / union) if union > 0 else 0.0


def grasp_success(predicted: Grasp2D, truths: list[Grasp2D]) -> bool:
    """True when the prediction matches any ground-truth rectangle of the referred object."""
    return any(
        angle_difference(predicted.theta, t.theta) < ANGLE_THRESHOLD and rectangle_iou(predicted, t) > IOU_THRESHOLD
        for t in truths
    )


def mask_iou(predicted: np.ndarray, truth: np.ndarray) -> float:
    p, t = np.asarray(predicted) > 0.5, np.asarray(truth) > 0.5
    union = np.logical_or(p, t).sum()
    return float(np.logical_and(p, t).sum() / union) if union else 1.0


def rects_to_grasps(rects: np.ndarray) -> list[Grasp2D]:
    return [Grasp2D(*map(float, r)) for r in rects[~np.isnan(rects).any(axis=1)]]
