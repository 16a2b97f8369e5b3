"""The simulated tabletop: a Panda, a table, seeded objects and two cameras.

``World`` is the only room that touches ``mujoco.MjData`` of the scene. Its surface is
Gymnasium-small: ``reset(seed, split, n_objects)``, ``step``, ``observe``. Ground truth
(object names, colours, poses) is reached through ``ground_truth()`` only, which the
benchmark's judge and the data generator use and perception never sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.types import Observation, Pose, matrix_to_quat
from maple_agent.world.camera import CameraRig
from maple_agent.world.novel import novel_shape
from maple_agent.world.robot import RobotModel, load_robot
from maple_agent.world.scene import SceneSpec, sample_scene
from maple_agent.world.shapes import BUILDERS, MATTE, BodyBuilder, build_novel

TIMESTEP = 0.002
CONTROL_DT = 0.01  # one IK solve and one actuator update per 10 ms
TABLE_HALF = (0.65, 0.65, 0.02)
TABLE_CENTER = (0.35, 0.0, -0.02)
OVERHEAD_CAMERA = "overhead"
SETTLE_SECONDS = 0.6


@dataclass(frozen=True)
class ObjectState:
    """Ground truth of one object: what it is and where it is now (``shape_id``: a novel object's shape)."""

    instance_id: int
    body: str
    type_name: str
    family: str
    colour: str
    size_label: str
    dims: tuple[float, float, float]
    pose: Pose
    shape_id: int | None = None

    @property
    def label(self) -> str:
        return f"{self.colour} {self.type_name}"


def _yaw_quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def build_scene_spec(robot: RobotModel, scene: SceneSpec) -> mujoco.MjSpec:
    """The MjSpec of the robot at the origin, with table, lights, cameras and the scene's objects."""
    spec = robot.load_spec()  # the robot's own spec is the root, so its names stay as they are
    spec.modelname = "maple_tabletop"
    spec.option.timestep = TIMESTEP
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.stat.extent = 1.5
    spec.stat.center = [0.4, 0.0, 0.2]
    spec.add_material(name=MATTE, specular=0.15, shininess=0.2, reflectance=0.0)
    world = spec.worldbody
    world.add_light(pos=[0.5, 0.0, 2.0], dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.5], castshadow=False)
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_HALF),
        pos=list(TABLE_CENTER),
        rgba=[0.62, 0.52, 0.42, 1.0],
        material=MATTE,
        contype=1,
        conaffinity=3,
        friction=[1.0, 0.02, 0.002],
        solref=[0.004, 1.0],
        condim=4,
    )
    # Looking straight down over the workspace; image right is the robot's right (-y).
    camera_axes = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns: x, y, z
    world.add_camera(name=OVERHEAD_CAMERA, pos=[0.53, 0.0, 0.9], fovy=32.0, quat=matrix_to_quat(camera_axes).tolist())
    for index, obj in enumerate(scene.objects, start=1):
        body = world.add_body(name=f"object{index}", pos=[obj.x, obj.y, 0.002], quat=_yaw_quat(obj.yaw))
        body.add_freejoint(name=f"object{index}_joint")
        builder = BodyBuilder(spec, body, obj.rgba)
        if obj.shape_id is not None:
            build_novel(builder, novel_shape(obj.shape_id), obj.scale)
        else:
            BUILDERS[obj.type.builder](builder, obj.dims)
    for mesh in spec.meshes:
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX
    return spec


class World:
    """A seeded tabletop scene with a Panda, stepped in MuJoCo.

    >>> world = World()
    >>> world.reset(seed=3, split="seen", n_objects=5)
    >>> obs = world.observe()
    """

    def __init__(self, robot: RobotModel | str | None = None, image_size: tuple[int, int] = (320, 240)) -> None:
        self.robot = robot if isinstance(robot, RobotModel) else load_robot(robot)
        self.image_size = image_size
        self.scene: SceneSpec | None = None
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._rig: CameraRig | None = None
        self._snapshot_index = None
        self.resets = 0  # scenes built so far: whatever refers to an earlier one is stale

    # -- lifecycle ---------------------------------------------------------------------
    def reset(self, seed: int, split: str = "seen", n_objects: int = 1, scene: SceneSpec | None = None) -> SceneSpec:
        """Build and settle a new scene; returns its spec (enough to rebuild it)."""
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool):
            raise ToolInputError(f"seed must be an integer, got {seed!r}")
        self.scene = scene if scene is not None else sample_scene(int(seed), split, n_objects)
        self.resets += 1
        self.model = build_scene_spec(self.robot, self.scene).compile()
        self.data = mujoco.MjData(self.model)
        self._index_model()
        self._snapshot_index = None
        self.set_arm(np.asarray(self.robot.q_home))
        self.set_jaw(self.robot.max_width, instant=True)
        mujoco.mj_forward(self.model, self.data)
        self.step(int(SETTLE_SECONDS / TIMESTEP))
        if self._rig is not None:
            self._rig.bind(self.model, self.geom_instance)
        return self.scene

    def _index_model(self) -> None:
        model, robot = self.model, self.robot
        self.arm_qpos = np.array([model.joint(j).qposadr[0] for j in robot.arm_joints])
        self.arm_dof = np.array([model.joint(j).dofadr[0] for j in robot.arm_joints])
        self.arm_actuators = np.array([model.actuator(a).id for a in robot.arm_actuators])
        self.finger_qpos = np.array([model.joint(j).qposadr[0] for j in robot.finger_joints])
        self.gripper_actuator = model.actuator(robot.gripper_actuator).id
        self.tcp_site = model.site(robot.tcp_site).id
        self.object_bodies = [model.body(f"object{i}").id for i in range(1, len(self.scene.objects) + 1)]
        self.object_qpos = [model.joint(f"object{i}_joint").qposadr[0] for i in range(1, len(self.scene.objects) + 1)]
        robot_root = model.body(robot.base_body).id
        self.robot_bodies = {b for b in range(model.nbody) if self._is_descendant(b, robot_root)}
        self.is_robot_body = np.zeros(model.nbody, dtype=bool)
        self.is_robot_body[list(self.robot_bodies)] = True
        self.finger_bodies = [model.body(b).id for b in robot.finger_bodies]
        instance_of_body = np.zeros(model.nbody, dtype=np.int32)
        instance_of_body[self.object_bodies] = np.arange(1, len(self.object_bodies) + 1)
        self.geom_instance = instance_of_body[model.geom_bodyid]

    def _is_descendant(self, body: int, root: int) -> bool:
        while body != 0:
            if body == root:
                return True
            body = self.model.body_parentid[body]
        return root == 0

    def fork(self) -> World:
        """A second world in exactly this state (same scene, same physics state): dry runs move it, not this one."""
        self._require_scene()
        copy = World(self.robot, self.image_size)
        copy.reset(seed=self.scene.seed, scene=self.scene)
        copy.restore_state(self.sim_state())
        return copy

    def close(self) -> None:
        if self._rig is not None:
            self._rig.close()
            self._rig = None

    def _require_scene(self) -> None:
        if self.model is None:
            raise ToolInputError("the world has no scene yet; call reset(seed) first")

    # -- stepping and actuation ----------------------------------------------------------
    def step(self, n: int = 1) -> None:
        self._require_scene()
        mujoco.mj_step(self.model, self.data, nstep=n)

    def set_arm(self, q: np.ndarray) -> None:
        """Teleport the arm (used at reset) and hold it there."""
        self.data.qpos[self.arm_qpos] = q
        self.data.qvel[self.arm_dof] = 0.0
        self.command_arm(q)

    def command_arm(self, q: np.ndarray) -> None:
        self.data.ctrl[self.arm_actuators] = q

    def set_jaw(self, width: float, instant: bool = False) -> None:
        """Command the jaw opening in metres; ``instant`` also teleports the fingers."""
        self.data.ctrl[self.gripper_actuator] = self.robot.width_to_ctrl(width)
        if instant:
            self.data.qpos[self.finger_qpos] = width / 2

    # -- proprioception (what a real robot senses) -----------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def arm_q(self) -> np.ndarray:
        return self.data.qpos[self.arm_qpos].copy()

    def jaw_width(self) -> float:
        return float(np.sum(self.data.qpos[self.finger_qpos]))

    def tcp_pose(self) -> Pose:
        site = self.data.site(self.tcp_site)
        return Pose.from_matrix(site.xpos.copy(), site.xmat.reshape(3, 3))

    def _contact_bodies(self) -> np.ndarray:
        """(ncon, 2) body ids of the current contacts."""
        return self.model.geom_bodyid[self.data.contact.geom[: self.data.ncon]]

    def finger_contacts(self) -> list[set[int]]:
        """For each finger, the bodies (outside the robot) it touches now."""
        pairs = self._contact_bodies()
        touching = []
        for finger in self.finger_bodies:
            rows = pairs[(pairs == finger).any(axis=1)]
            others = rows[rows != finger]
            touching.append({int(b) for b in others if not self.is_robot_body[b]})
        return touching

    def robot_contacts(self, allowed: set[int] = frozenset()) -> list[tuple[str, str]]:
        """Contacts between the robot and anything outside it, except ``allowed`` bodies."""
        pairs = self._contact_bodies()
        robot = self.is_robot_body[pairs]
        mixed = pairs[robot[:, 0] != robot[:, 1]]
        hits = []
        for b1, b2 in mixed:
            other = b2 if self.is_robot_body[b1] else b1
            if other not in allowed:
                hits.append((self.model.body(b1).name, self.model.body(b2).name))
        return hits

    def finger_forces(self) -> tuple[float, float]:
        """Normal force (N) each finger presses on things outside the robot: the hand's force sensing."""
        forces = [0.0, 0.0]
        wrench = np.zeros(6)
        for i, (b1, b2) in enumerate(self._contact_bodies()):
            for side, finger in enumerate(self.finger_bodies):
                if finger in (b1, b2) and not self.is_robot_body[b2 if b1 == finger else b1]:
                    mujoco.mj_contactForce(self.model, self.data, i, wrench)
                    forces[side] += abs(float(wrench[0]))
        return forces[0], forces[1]

    # -- simulator state (logging and replay) ----------------------------------------------
    _STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads: restoring it replays exactly

    def sim_state(self) -> np.ndarray:
        """The full physics state (``mj_getState``), enough to restore this instant exactly."""
        state = np.empty(mujoco.mj_stateSize(self.model, self._STATE))
        mujoco.mj_getState(self.model, self.data, state, self._STATE)
        return state

    def restore_state(self, state: np.ndarray) -> None:
        expected = mujoco.mj_stateSize(self.model, self._STATE)
        if np.shape(state) != (expected,):
            raise ToolInputError(f"a state of this scene has {expected} numbers, got {np.shape(state)}")
        mujoco.mj_setState(self.model, self.data, np.asarray(state, float), self._STATE)
        mujoco.mj_forward(self.model, self.data)

    # -- sensing ------------------------------------------------------------------------
    def observe(self, cameras: tuple[str, ...] = (OVERHEAD_CAMERA, "wrist")) -> Observation:
        """RGB-D and instance ids from the named cameras, plus the arm's joint state."""
        self._require_scene()
        if self._rig is None:
            self._rig = CameraRig(*self.image_size)
            self._rig.bind(self.model, self.geom_instance)
        available = [self.model.camera(i).name for i in range(self.model.ncam)]
        views = {}
        for name in cameras:
            if name not in available:
                raise ToolInputError(f"unknown camera {name!r}; this world has {available}")
            views[name] = self._rig.render(self.data, name)
        return Observation(time=self.time, views=views, joint_positions=self.arm_q(), jaw_width=self.jaw_width())

    # -- ground truth (judge, data generator and episode log only) ---------------------------
    def snapshot(self) -> tuple[float, dict[str, float], dict[str, tuple[np.ndarray, np.ndarray]], np.ndarray]:
        """One episode-log record: sim time, joint positions, TCP and object frames, sim state.

        Frames are ``(position, quat_wxyz)`` straight from MjData: this runs 10 times per sim
        second while logging, where named accessors and validated ``Pose``s would cost more
        than the rest of the record.
        """
        if self._snapshot_index is None:
            model = self.model
            joints = [(n, int(model.joint(n).qposadr[0])) for n in (*self.robot.arm_joints, *self.robot.finger_joints)]
            bodies = [(model.body(b).name, b) for b in self.object_bodies]
            self._snapshot_index = (joints, bodies)
        joints, bodies = self._snapshot_index
        data = self.data
        tcp_quat = np.empty(4)
        mujoco.mju_mat2Quat(tcp_quat, data.site_xmat[self.tcp_site])
        frames = {"tcp": (data.site_xpos[self.tcp_site].copy(), tcp_quat)}
        frames.update({name: (data.xpos[b].copy(), data.xquat[b].copy()) for name, b in bodies})
        return float(data.time), {name: float(data.qpos[a]) for name, a in joints}, frames, self.sim_state()

    def ground_truth(self) -> list[ObjectState]:
        self._require_scene()
        states = []
        for index, (spec, body) in enumerate(zip(self.scene.objects, self.object_bodies), start=1):
            xpos, xquat = self.data.xpos[body].copy(), self.data.xquat[body].copy()
            states.append(
                ObjectState(
                    instance_id=index,
                    body=self.model.body(body).name,
                    type_name=spec.type_name,
                    family=spec.type.family,
                    colour=spec.colour,
                    size_label=spec.size_label,
                    dims=spec.dims,
                    pose=Pose(xpos, xquat),
                    shape_id=spec.shape_id,
                )
            )
        return states
