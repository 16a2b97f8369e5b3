"""Differential inverse kinematics of the TCP with mink.

The IK runs on a robot-only model (the same MJCF, no objects), so the objects' free
joints never enter the QP. One ``step`` is one control tick: a frame task on the TCP,
a light posture task toward home (it picks the elbow), and configuration and
velocity limits, solved with daqp.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from maple_agent.errors import Unreachable
from maple_agent.types import Pose
from maple_agent.world.robot import RobotModel

SOLVER = "daqp"
REACH = 0.90  # metres from the shoulder beyond which no pose is reachable
SHOULDER = np.array([0.0, 0.0, 0.333])


@dataclass(frozen=True)
class PoseError:
    position: float  # metres
    rotation: float  # radians

    def within(self, position_tol: float, rotation_tol: float) -> bool:
        return self.position <= position_tol and self.rotation <= rotation_tol


def pose_error(a: Pose, b: Pose) -> PoseError:
    relative = a.rotation.T @ b.rotation
    angle = np.arccos(np.clip((np.trace(relative) - 1) / 2, -1.0, 1.0))
    return PoseError(float(np.linalg.norm(a.position - b.position)), float(angle))


def robot_only_model(robot: RobotModel) -> mujoco.MjModel:
    return robot.load_spec().compile()


class DifferentialIK:
    """TCP pose tracking for a 7-DoF arm; the arm's joints are all it sees."""

    def __init__(self, robot: RobotModel, dt: float = 0.01, posture_cost: float = 1e-3) -> None:
        self.robot, self.dt = robot, dt
        self.model = robot_only_model(robot)
        self.configuration = mink.Configuration(self.model)
        self._arm_qpos = np.array([self.model.joint(j).qposadr[0] for j in robot.arm_joints])
        self.q_min = self.model.jnt_range[[self.model.joint(j).id for j in robot.arm_joints], 0]
        self.q_max = self.model.jnt_range[[self.model.joint(j).id for j in robot.arm_joints], 1]
        self.tcp_task = mink.FrameTask(robot.tcp_site, "site", position_cost=1.0, orientation_cost=1.0)
        self.posture_task = mink.PostureTask(self.model, cost=posture_cost)
        self.limits = [
            mink.ConfigurationLimit(self.model),
            mink.VelocityLimit(self.model, dict(zip(robot.arm_joints, robot.v_max))),
        ]
        q_home = self._full_q(np.asarray(robot.q_home))
        self.posture_task.set_target(q_home)

    def _full_q(self, q_arm: np.ndarray) -> np.ndarray:
        q = self.model.qpos0.copy()
        q[self._arm_qpos] = q_arm
        return q

    def fk(self, q_arm: np.ndarray) -> Pose:
        self.configuration.update(self._full_q(q_arm))
        transform = self.configuration.get_transform_frame_to_world(self.robot.tcp_site, "site")
        return Pose(transform.translation(), transform.rotation().wxyz)

    def reset(self, q_arm: np.ndarray) -> None:
        """Start tracking from a measured arm configuration."""
        self.configuration.update(self._full_q(np.clip(q_arm, self.q_min, self.q_max)))

    def step(self, target: Pose) -> np.ndarray:
        """One control tick toward ``target``; returns the next commanded arm configuration."""
        self.tcp_task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(target.quat), target.position))
        velocity = mink.solve_ik(
            self.configuration, [self.tcp_task, self.posture_task], self.dt, SOLVER, damping=1e-3, limits=self.limits
        )
        self.configuration.integrate_inplace(velocity, self.dt)
        return self.configuration.q[self._arm_qpos].copy()

    def current_pose(self) -> Pose:
        transform = self.configuration.get_transform_frame_to_world(self.robot.tcp_site, "site")
        return Pose(transform.translation(), transform.rotation().wxyz)

    def solve(
        self,
        target: Pose,
        q_start: np.ndarray,
        position_tol: float = 2e-3,
        rotation_tol: float = np.deg2rad(1.0),
        max_iters: int = 600,
    ) -> np.ndarray:
        """A joint configuration that puts the TCP at ``target``, or ``Unreachable``."""
        distance = float(np.linalg.norm(target.position - SHOULDER))
        if distance > REACH:
            raise Unreachable(f"target {np.round(target.position, 3).tolist()} is {distance:.2f} m from the shoulder; "
                              f"the arm reaches {REACH} m")
        self.reset(q_start)
        best_score, since_best = np.inf, 0
        for _ in range(max_iters):
            q = self.step(target)
            error = pose_error(self.current_pose(), target)
            if error.within(position_tol, rotation_tol):
                return q
            score = error.position + 0.1 * error.rotation
            best_score, since_best = (score, 0) if score < best_score - 1e-7 else (best_score, since_best + 1)
            if since_best > 40:  # stuck against a joint limit or a singularity
                break
        raise Unreachable(
            f"IK cannot reach {np.round(target.position, 3).tolist()}: best error {error.position * 1000:.1f} mm, "
            f"{np.rad2deg(error.rotation):.1f} deg within joint limits"
        )
