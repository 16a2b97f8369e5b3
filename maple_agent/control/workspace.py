"""The safety gate every motion passes before the arm moves: a workspace box and the hand's limits.

IK alone says only whether the arm *can* reach a pose; the gate says whether it *may*:
the TCP stays inside a box over the table (not behind the base, not through the table,
not above the cameras), approaches from above within a tilt limit, and the jaw is asked
for no more than it opens. A refused target raises ``OutsideWorkspace`` before anything
moves; the box is convex, so the straight paths between accepted targets stay inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple_agent.errors import OutsideWorkspace
from maple_agent.types import Pose


@dataclass(frozen=True)
class Workspace:
    """Where the TCP may go (world frame, metres) and how far the approach may tilt from straight down."""

    lo: tuple[float, float, float] = (0.15, -0.60, 0.0)
    hi: tuple[float, float, float] = (0.85, 0.60, 0.70)
    max_tilt_deg: float = 75.0

    def check(self, pose: Pose, what: str = "target") -> None:
        """Raise ``OutsideWorkspace`` unless ``pose`` lies in the box and approaches from above."""
        position = np.asarray(pose.position, float)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        outside = [f"{axis} {value:.3f} not in {a:.2f}..{b:.2f}"
                   for axis, value, a, b in zip("xyz", position, lo, hi) if not a <= value <= b]
        if outside:
            raise OutsideWorkspace(f"{what} at {np.round(position, 3).tolist()} is outside the workspace box: "
                                   f"{'; '.join(outside)} m")
        approach = pose.rotation[:, 2]  # the TCP's z axis points from the hand into the grasp
        tilt = float(np.degrees(np.arccos(np.clip(-approach[2], -1.0, 1.0))))
        if tilt > self.max_tilt_deg:
            raise OutsideWorkspace(f"{what} approaches {tilt:.0f} deg from straight down; the hand's limit is "
                                   f"{self.max_tilt_deg:.0f} deg")

    def check_width(self, width: float, max_width: float, what: str = "jaw") -> None:
        """Raise ``OutsideWorkspace`` unless ``width`` is an opening the hand has."""
        if not 0.0 <= width <= max_width + 1e-9:
            raise OutsideWorkspace(f"{what} width {width:.4f} m is outside the hand's 0..{max_width:.3f} m",
                                   hint="ask for an opening the hand has")
