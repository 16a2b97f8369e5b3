"""Arm and hand motions built on differential IK: move, pre-grasp, approach, close, lift, place, home.

Every motion checks its goal with IK before the arm moves (``Unreachable``), follows a
smooth Cartesian path at a bounded speed, watches contacts on the way (``Collision``),
and must settle within its timeout (``Timeout``). Closing reports what a real hand
senses: the jaw width and whether each finger touches something.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maple_agent.control.ik import DifferentialIK, PoseError, pose_error
from maple_agent.control.workspace import Workspace
from maple_agent.errors import Collision, GraspFailed, Timeout, ToolInputError, Unreachable
from maple_agent.types import Grasp6D, Pose, matrix_to_quat, quat_to_matrix
from maple_agent.world.world import CONTROL_DT, TIMESTEP, World

SUBSTEPS = round(CONTROL_DT / TIMESTEP)


@dataclass(frozen=True)
class MotionSettings:
    """Speeds and tolerances; the defaults are tuned for picking on the tabletop."""

    speed: float = 0.6  # m/s along the path
    approach_speed: float = 0.25  # m/s on the last centimetres to a grasp
    angular_speed: float = 2.5  # rad/s
    position_tol: float = 0.004  # m, when a motion counts as arrived
    rotation_tol: float = np.deg2rad(2.0)
    settle_timeout: float = 1.0  # s of sim time allowed after the path ends
    standoff: float = 0.10  # m, pre-grasp distance back along the approach
    jaw_speed: float = 0.15  # m/s, closing ramp (a step closes so hard the object squirts out)
    jaw_open_margin: float = 0.02  # m, opened beyond the grasp width before approaching
    lift_height: float = 0.20  # m


@dataclass(frozen=True)
class MotionReport:
    name: str
    sim_seconds: float
    final_error: PoseError


@dataclass(frozen=True)
class GripReport:
    """What the hand senses after closing: jaw width and per-finger contact."""

    width: float
    left_contact: bool
    right_contact: bool

    @property
    def holding(self) -> bool:
        return self.left_contact and self.right_contact and self.width > 0.002


def slerp_matrix(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    qa, qb = matrix_to_quat(a), matrix_to_quat(b)
    dot = float(qa @ qb)
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        q = qa + s * (qb - qa)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - s) * theta) * qa + np.sin(s * theta) * qb) / np.sin(theta)
    return quat_to_matrix(q / np.linalg.norm(q))


class Motions:
    """The motion skills of one arm in one ``World``."""

    def __init__(self, world: World, settings: MotionSettings = MotionSettings(),
                 workspace: Workspace = Workspace()) -> None:
        self.world, self.settings, self.workspace = world, settings, workspace
        self.ik = DifferentialIK(world.robot, dt=CONTROL_DT)
        self.on_tick = None  # optional callback(world) after each control tick (joint-state logging)

    # -- primitives -------------------------------------------------------------------
    def _tick(self, q_command: np.ndarray | None = None) -> None:
        if q_command is not None:
            self.world.command_arm(q_command)
        self.world.step(SUBSTEPS)
        if self.on_tick is not None:
            self.on_tick(self.world)

    def _check_contacts(self, name: str, allowed: set[int] | None) -> None:
        if allowed is None:
            return
        hits = self.world.robot_contacts(allowed)
        if hits:
            self.world.command_arm(self.world.arm_q())  # stop where we are
            a, b = hits[0]
            raise Collision(f"{name}: the arm touched {b if a in self._robot_names else a} ({len(hits)} contacts)")

    @property
    def _robot_names(self) -> set[str]:
        return {self.world.model.body(b).name for b in self.world.robot_bodies}

    def check_reachable(self, target: Pose) -> np.ndarray:
        """Joint configuration for ``target``, or ``OutsideWorkspace`` / ``Unreachable``; nothing moves.

        Every motion calls this for each of its targets before its first tick, so the
        workspace gate sees every target pose before the arm moves.
        """
        self.workspace.check(target)
        return self.ik.solve(target, self.world.arm_q())

    def move_to(
        self,
        target: Pose,
        name: str = "move",
        speed: float | None = None,
        allowed: set[int] | None = frozenset(),
        timeout: float | None = None,
    ) -> MotionReport:
        """Move the TCP to ``target`` along a straight, smoothly timed path.

        ``allowed`` are bodies the robot may touch on the way (None: don't check).
        """
        s = self.settings
        self.check_reachable(target)
        start = self.world.tcp_pose()
        distance = float(np.linalg.norm(target.position - start.position))
        angle = pose_error(start, target).rotation
        duration = max(distance / (speed or s.speed), angle / s.angular_speed, 0.1)
        # A min-jerk profile peaks at 1.875x the mean speed; stretch so the peak is the limit.
        duration *= 1.875
        budget = duration + (timeout if timeout is not None else s.settle_timeout)
        self.ik.reset(self.world.arm_q())
        t0 = self.world.time
        n_ticks = int(np.ceil(duration / CONTROL_DT))
        for k in range(1, n_ticks + 1):
            tau = k / n_ticks
            blend = tau**3 * (10 - 15 * tau + 6 * tau**2)
            waypoint = Pose.from_matrix(
                start.position + blend * (target.position - start.position),
                slerp_matrix(start.rotation, target.rotation, blend),
            )
            self._tick(self.ik.step(waypoint))
            self._check_contacts(name, allowed)
        while True:
            error = pose_error(self.world.tcp_pose(), target)
            if error.within(s.position_tol, s.rotation_tol):
                return MotionReport(name, self.world.time - t0, error)
            if self.world.time - t0 > budget:
                raise Timeout(
                    f"{name}: still {error.position * 1000:.1f} mm / {np.rad2deg(error.rotation):.1f} deg "
                    f"from the target after {budget:.1f} s"
                )
            self._tick(self.ik.step(target))
            self._check_contacts(name, allowed)

    def hold(self, seconds: float) -> None:
        """Keep the current commands for ``seconds`` of sim time."""
        for _ in range(int(round(seconds / CONTROL_DT))):
            self._tick()

    def set_jaw(self, width: float, settle: float = 0.3) -> float:
        """Open or close the jaw to ``width`` without caring for contact; returns the width reached."""
        self.workspace.check_width(width, self.world.robot.max_width)
        self.world.set_jaw(width)
        for _ in range(int(settle / CONTROL_DT)):
            self._tick()
            if abs(self.world.jaw_width() - width) < 5e-4:
                break
        return self.world.jaw_width()

    def close(self, timeout: float = 1.5) -> GripReport:
        """Ramp the jaw shut until it stalls on something or closes on nothing."""
        s = self.settings
        command = min(self.world.jaw_width(), self.world.robot.max_width)  # a finger pushed past its limit reads wider
        t0, still = self.world.time, 0
        previous = command
        while self.world.time - t0 < timeout:
            command = max(0.0, command - s.jaw_speed * CONTROL_DT)
            self.world.set_jaw(command)
            self._tick()
            width = self.world.jaw_width()
            still = still + 1 if abs(width - previous) < 2e-4 and command < width - 0.003 else 0
            previous = width
            if still >= 5 or (command == 0.0 and width < 0.001):
                break
        self.world.set_jaw(0.0)  # keep squeezing with the hand's full force
        for _ in range(5):
            self._tick()
        left, right = self.world.finger_contacts()
        return GripReport(self.world.jaw_width(), bool(left), bool(right))

    # -- grasp motions -----------------------------------------------------------------
    def validate_grasp(self, grasp: Grasp6D) -> None:
        if grasp.width > self.world.robot.max_width:
            raise ToolInputError(
                f"grasp width {grasp.width:.3f} m exceeds the hand's {self.world.robot.max_width:.3f} m opening"
            )
        if grasp.pose.position[2] < 0.0:
            raise ToolInputError(f"grasp is {-grasp.pose.position[2]:.3f} m below the table top")

    def canonical(self, grasp: Grasp6D) -> Grasp6D:
        """The same grasp turned half a turn about its approach when that twists the wrist less.

        A parallel-jaw grasp is symmetric under that turn; picking the variant nearer the
        home hand orientation keeps joint 7 well inside its limits.
        """
        home_closing = self.ik.fk(np.asarray(self.world.robot.q_home)).rotation[:, 1]
        if grasp.closing_axis @ home_closing >= 0:
            return grasp
        flipped = grasp.pose.rotation @ np.diag([-1.0, -1.0, 1.0])
        return Grasp6D(Pose.from_matrix(grasp.pose.position, flipped), grasp.width, grasp.score)

    def reachable(self, grasp: Grasp6D) -> bool:
        """Whether IK finds both the pre-grasp and the grasp pose (nothing moves)."""
        grasp = self.canonical(grasp)
        try:
            self.check_reachable(self.pregrasp_pose(grasp))
            self.check_reachable(grasp.pose)
        except Unreachable:  # OutsideWorkspace too
            return False
        return True

    def pregrasp_pose(self, grasp: Grasp6D) -> Pose:
        return Pose(grasp.pose.position - self.settings.standoff * grasp.approach, grasp.pose.quat)

    def pregrasp(self, grasp: Grasp6D) -> MotionReport:
        """Open the jaw wide enough and hover ``standoff`` back along the approach axis."""
        self.validate_grasp(grasp)
        self.check_reachable(grasp.pose)
        self.check_reachable(self.pregrasp_pose(grasp))  # both gated before the jaw is commanded
        self.world.set_jaw(min(self.world.robot.max_width, grasp.width + self.settings.jaw_open_margin))
        return self.move_to(self.pregrasp_pose(grasp), name="pregrasp", allowed=frozenset())

    def approach(self, grasp: Grasp6D) -> MotionReport:
        """Slide in along the approach axis; objects may be brushed, the table may not."""
        objects = set(self.world.object_bodies)
        return self.move_to(grasp.pose, name="approach", speed=self.settings.approach_speed, allowed=objects)

    def lift(self, height: float | None = None) -> MotionReport:
        tcp = self.world.tcp_pose()
        up = Pose(tcp.position + [0.0, 0.0, height or self.settings.lift_height], tcp.quat)
        return self.move_to(up, name="lift", allowed=set(self.world.object_bodies), timeout=1.5)

    def grasp(self, grasp: Grasp6D) -> GripReport:
        """Pre-grasp, approach and close; raises ``GraspFailed`` when the jaw shuts on nothing."""
        grasp = self.canonical(grasp)
        self.pregrasp(grasp)
        self.approach(grasp)
        report = self.close()
        if not report.holding:
            raise GraspFailed(
                f"jaw closed to {report.width * 1000:.1f} mm; finger contact left={report.left_contact} "
                f"right={report.right_contact}"
            )
        return report

    def place(self, position: np.ndarray, release_height: float = 0.0) -> MotionReport:
        """Carry the held object over ``position`` (TCP at release), lower it, open, back off."""
        s = self.settings
        tcp = self.world.tcp_pose()
        objects = set(self.world.object_bodies)
        carry_z = max(tcp.position[2], position[2] + 0.12)
        above = Pose(np.array([position[0], position[1], carry_z]), tcp.quat)
        release = Pose(np.asarray(position, float) + [0.0, 0.0, release_height], tcp.quat)
        self.check_reachable(release)
        self.move_to(above, name="carry", allowed=objects)
        self.move_to(release, name="lower", speed=s.approach_speed, allowed=objects)
        self.set_jaw(self.world.robot.max_width)
        return self.move_to(above, name="retreat", allowed=objects)

    def home(self) -> MotionReport:
        """Back to the home configuration (out of the overhead camera's view)."""
        target = self.ik.fk(np.asarray(self.world.robot.q_home))
        return self.move_to(target, name="home", allowed=set(self.world.object_bodies), timeout=2.0)
