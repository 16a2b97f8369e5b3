"""4-DoF image grasp → 6-DoF grasp, as the paper does it.

The rectangle is projected onto the point cloud to mark the *graspable points*; 6-DoF
candidates are sampled around it (approach tilts, yaws and depths — our stand-in for
Contact-GraspNet); each candidate is kept only if its fingers and palm are free of
points and clear of the table, and the winner is the one whose closing volume holds the
most graspable points.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from maple_agent.errors import GraspFailed
from maple_agent.types import CameraView, Grasp2D, Grasp6D, Pose

TABLE_Z = 0.0


@dataclass(frozen=True)
class HandGeometry:
    """The Franka hand as boxes in the TCP frame (z approach, y closing)."""

    max_width: float = 0.08
    finger_depth: float = 0.018  # pad extent along z
    finger_breadth: float = 0.018  # pad extent along x
    finger_thickness: float = 0.012  # along y, outside the opening
    palm_offset: float = 0.045  # TCP to palm along -z
    palm_half: tuple[float, float] = (0.03, 0.11)  # palm half extents along x, y
    margin: float = 0.012  # opening added to the measured object extent


def _frame(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    z = approach / np.linalg.norm(approach)
    y = closing - closing @ z * z
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


def graspable_points(view: CameraView, grasp: Grasp2D,
                     mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points inside the grasp rectangle (and mask), of the object (the mask; the
    rectangle's without one), and all points above the table."""
    cloud = view.point_cloud()
    region = np.zeros(view.depth.shape, np.uint8)
    cv2.fillPoly(region, [np.round(grasp.corners()).astype(np.int32)], 1)
    raised = cloud[..., 2] > TABLE_Z + 0.003
    inside = region.astype(bool) & raised
    if mask is None:
        return cloud[inside], cloud[inside], cloud[raised]
    body = raised & (np.asarray(mask) > 0.5)
    return cloud[inside & body], cloud[body], cloud[raised]


def image_direction_to_world(view: CameraView, grasp: Grasp2D, depth: float) -> np.ndarray:
    """World direction of the rectangle's closing axis, at the grasp's depth."""
    k = view.intrinsics
    along = np.array([np.cos(grasp.theta), -np.sin(grasp.theta)])
    pixels = np.array([[grasp.u, grasp.v], [grasp.u + along[0] * 5, grasp.v + along[1] * 5]])
    rays = np.column_stack([(pixels[:, 0] - k.cx) / k.fx, (pixels[:, 1] - k.cy) / k.fy, np.ones(2)]) * depth
    world = rays @ view.pose.rotation.T + view.pose.position
    direction = world[1] - world[0]
    return direction / np.linalg.norm(direction)


def lift_to_6dof(
    view: CameraView,
    grasp: Grasp2D,
    mask: np.ndarray | None = None,
    hand: HandGeometry = HandGeometry(),
    tilts_deg: tuple[float, ...] = (0.0, 15.0, 30.0),
    yaw_rings_deg: tuple[tuple[float, ...], ...] = ((0.0, -10.0, 10.0), (-30.0, 30.0, -60.0, 60.0, 90.0)),
    depths: tuple[float, ...] = (0.032, 0.022, 0.012),  # deepest first: ties go to the firmer hold
) -> Grasp6D:
    """The collision-free 6-DoF candidate that holds the most graspable points.

    Candidates turn about the approach by the yaws of the first ring (near the rectangle's
    angle) and, only when none of those is free, of the next: a closing axis the network
    got wrong (across a box's long side, wider than the hand opens) still yields the grasp
    its graspable points allow, as the paper's free-standing candidates would.
    """
    target, body, obstacles = graspable_points(view, grasp, mask)
    if len(target) < 5:
        raise GraspFailed(f"the grasp at pixel ({grasp.u:.0f}, {grasp.v:.0f}) covers no object points in the depth "
                          "image")
    top = float(np.percentile(target[:, 2], 95))
    centre_xy = np.median(target[:, :2], axis=0)
    camera_depth = float(np.median((target - view.pose.position) @ view.pose.rotation[:, 2]))
    closing0 = image_direction_to_world(view, grasp, camera_depth)
    closing0[2] = 0.0
    closing0 /= np.linalg.norm(closing0)
    best, best_count = None, 0
    for ring in yaw_rings_deg:
        for yaw in np.deg2rad(ring):
            c, s = np.cos(yaw), np.sin(yaw)
            closing = np.array([c * closing0[0] - s * closing0[1], s * closing0[0] + c * closing0[1], 0.0])
            across = np.cross(closing, [0.0, 0.0, 1.0])
            for tilt in np.deg2rad(tilts_deg):
                for sign in (1.0, -1.0) if tilt else (1.0,):
                    approach = np.array([0.0, 0.0, -1.0]) * np.cos(tilt) + sign * across * np.sin(tilt)
                    rotation = _frame(approach, closing)
                    for depth in depths:
                        centre = np.array([*centre_xy, max(top - depth, TABLE_Z + 0.016)])
                        count, width = _evaluate(rotation, centre, target, body, obstacles, hand)
                        if count > best_count:
                            best_count = count
                            best = Grasp6D(Pose.from_matrix(centre, rotation), width=width,
                                           score=float(count) / len(target))
        if best is not None:
            break
    if best is None:
        raise GraspFailed("no collision-free 6-DoF grasp around this rectangle: the hand would hit a neighbour or the "
                          "table")
    return best


def _in_closing_slab(local: np.ndarray, hand: HandGeometry) -> np.ndarray:
    """Points (in the TCP frame) between the fingers' planes, from their tips back to the palm's clearance."""
    in_z = (local[:, 2] < hand.finger_depth / 2) & (local[:, 2] > -hand.palm_offset + 0.005)
    return (np.abs(local[:, 0]) < hand.finger_breadth / 2) & in_z


def _evaluate(rotation: np.ndarray, centre: np.ndarray, target: np.ndarray, body: np.ndarray, obstacles: np.ndarray,
              hand: HandGeometry) -> tuple[int, float]:
    """Graspable points in the closing volume (0 if the hand collides) and the jaw width,
    which spans the whole object's cross-section there, not only the rectangle's part of it
    (a rectangle narrower than the object would put the fingers into it)."""
    local_target = (target - centre) @ rotation
    held = local_target[_in_closing_slab(local_target, hand) & (np.abs(local_target[:, 1]) < hand.max_width / 2)]
    if len(held) == 0:
        return 0, 0.0
    local_body = (body - centre) @ rotation
    # The body holds every graspable point, so its section is never empty where points are held.
    section = local_body[_in_closing_slab(local_body, hand)
                         & (np.abs(local_body[:, 1]) < hand.max_width / 2 + hand.finger_thickness)]
    extent = 2 * float(np.max(np.abs(section[:, 1])))
    width = min(hand.max_width, extent + hand.margin)
    if extent + 0.004 > hand.max_width:
        return 0, 0.0
    local = (obstacles - centre) @ rotation
    near_z = (local[:, 2] > -hand.finger_depth / 2 - 0.06) & (local[:, 2] < hand.finger_depth / 2)
    finger_x = np.abs(local[:, 0]) < hand.finger_breadth / 2
    finger_y = (np.abs(local[:, 1]) > width / 2) & (np.abs(local[:, 1]) < width / 2 + hand.finger_thickness)
    if np.any(near_z & finger_x & finger_y):
        return 0, 0.0
    palm = (
        (local[:, 2] < -hand.palm_offset)
        & (local[:, 2] > -hand.palm_offset - 0.06)
        & (np.abs(local[:, 0]) < hand.palm_half[0])
        & (np.abs(local[:, 1]) < hand.palm_half[1])
    )
    if np.any(palm):
        return 0, 0.0
    # Finger tips must clear the table: the lowest pad corner in world z.
    tips = centre + rotation @ np.array([0.0, width / 2, hand.finger_depth / 2])
    tips2 = centre + rotation @ np.array([0.0, -width / 2, hand.finger_depth / 2])
    if min(tips[2], tips2[2]) < TABLE_Z + 0.004:
        return 0, 0.0
    return len(held), width
