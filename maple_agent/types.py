"""Shared contracts between the rooms: poses, cameras, observations, grasps.

Everything here is plain data (numpy arrays in frozen dataclasses) so perception can run
unchanged on a real camera's frames and nothing here knows about the simulator.
Frames: world z is up, x points away from the robot base, y to the robot's left.
Cameras use the OpenCV convention (x right, y down, z forward).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from maple_agent.errors import ToolInputError


def _finite(name: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    array = np.asarray(array, dtype=float)
    if array.shape != shape:
        raise ToolInputError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ToolInputError(f"{name} must be finite, got {array.tolist()}")
    return array


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(quat_wxyz, dtype=float) / np.linalg.norm(quat_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(rotation, dtype=float)
    trace = np.trace(m)
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position in metres and orientation as a unit quaternion (w, x, y, z)."""

    position: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _finite("position", self.position, (3,)))
        quat = _finite("quaternion", self.quat, (4,))
        with np.errstate(over="ignore"):
            norm = np.linalg.norm(quat)
        if not np.isfinite(norm):  # 1e200 squared overflows: dividing by inf would give a zero quaternion
            raise ToolInputError(f"quaternion {quat.tolist()} is too large to normalise; "
                                 "give a unit quaternion (w, x, y, z)")
        if norm < 1e-6:
            raise ToolInputError("quaternion must not be zero")
        object.__setattr__(self, "quat", quat / norm)

    @classmethod
    def from_matrix(cls, position: np.ndarray, rotation: np.ndarray) -> Pose:
        return cls(np.asarray(position, dtype=float), matrix_to_quat(rotation))

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quat)

    def as_matrix(self) -> np.ndarray:
        transform = np.eye(4)
        transform[:3, :3] = self.rotation
        transform[:3, 3] = self.position
        return transform


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def deproject(self, depth: np.ndarray) -> np.ndarray:
        """Depth image (H, W) in metres to camera-frame points (H, W, 3)."""
        v, u = np.indices(depth.shape, dtype=float)
        x = (u - self.cx) / self.fx * depth
        y = (v - self.cy) / self.fy * depth
        return np.stack([x, y, depth], axis=-1)

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) to pixel coordinates (N, 2) (u right, v down)."""
        points = np.atleast_2d(points_camera)
        u = points[:, 0] / points[:, 2] * self.fx + self.cx
        v = points[:, 1] / points[:, 2] * self.fy + self.cy
        return np.stack([u, v], axis=-1)


def _world_points(view: CameraView) -> np.ndarray:
    camera_to_world = np.hstack([view.pose.rotation, view.pose.position[:, None]])
    # per-pixel affine map: ~10× numpy's (H, W, 3) @ (3, 3)
    return cv2.transform(view.intrinsics.deproject(view.depth), camera_to_world)


@dataclass(frozen=True)
class CameraView:
    """One camera's RGB-D frame, with where the camera was.

    ``instance_ids`` labels each pixel with an anonymous object number (0 = table, robot
    or background). It is what a segmentation sensor gives: it says which pixels belong
    together, never what they are. Names, colours and poses live in ``GroundTruth``.
    """

    name: str
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres along the optical axis
    instance_ids: np.ndarray  # (H, W) int32
    intrinsics: CameraIntrinsics
    pose: Pose  # camera-to-world, OpenCV axes
    _derived: dict[str, np.ndarray] = field(default_factory=dict, init=False, repr=False, compare=False)

    def derived(self, name: str, compute: Callable[[CameraView], np.ndarray]) -> np.ndarray:
        """``compute(self)`` once per view, read-only: one detection reads the point cloud and
        the table's heights in several places (the source, the rule, the geometric grasp)."""
        if name not in self._derived:
            value = compute(self)
            value.setflags(write=False)
            self._derived[name] = value
        return self._derived[name]

    def __getstate__(self) -> dict:
        # a view sent to another process carries its frame, not what was derived from it
        return {**self.__dict__, "_derived": {}}

    def point_cloud(self, stride: int = 1) -> np.ndarray:
        """World-frame points (H/stride, W/stride, 3) from the depth image (read-only)."""
        return self.derived("point_cloud", _world_points)[::stride, ::stride]

    def project_world(self, points_world: np.ndarray) -> np.ndarray:
        """World points (N, 3) to pixel coordinates (N, 2)."""
        points = (np.atleast_2d(points_world) - self.pose.position) @ self.pose.rotation
        return self.intrinsics.project(points)


@dataclass(frozen=True)
class Observation:
    """What the robot's sensors report at one instant: camera frames and proprioception."""

    time: float
    views: dict[str, CameraView]
    joint_positions: np.ndarray
    jaw_width: float

    def view(self, name: str = "overhead") -> CameraView:
        if name not in self.views:
            raise ToolInputError(f"no camera {name!r} in this observation; have {sorted(self.views)}")
        return self.views[name]


@dataclass(frozen=True)
class Grasp6D:
    """A parallel-jaw grasp: TCP pose (z = approach, y = closing axis) and jaw opening."""

    pose: Pose
    width: float
    score: float = 1.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.width) or self.width <= 0:
            raise ToolInputError(f"grasp width must be a positive number of metres, got {self.width}")

    @property
    def approach(self) -> np.ndarray:
        return self.pose.rotation[:, 2]

    @property
    def closing_axis(self) -> np.ndarray:
        return self.pose.rotation[:, 1]


@dataclass(frozen=True)
class Grasp2D:
    """A 4-DoF grasp in an image: centre (px), jaw-closing angle (rad, counter-clockwise on
    screen from +u, in (-pi/2, pi/2]), opening and finger width (px), and its quality."""

    u: float
    v: float
    theta: float
    width: float
    height: float
    quality: float = 1.0

    def corners(self) -> np.ndarray:
        """The rectangle's four corners (4, 2) in pixel coordinates (u right, v down)."""
        along = np.array([np.cos(self.theta), -np.sin(self.theta)]) * self.width / 2
        across = np.array([np.sin(self.theta), np.cos(self.theta)]) * self.height / 2
        centre = np.array([self.u, self.v])
        return np.array([centre + along + across, centre - along + across, centre - along - across,
                         centre + along - across])
