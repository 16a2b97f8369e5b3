"""The embedded Panda matches Franka's published kinematics and limits, its gripper grips,
and Menagerie-style files are normalised to the same contract."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from maple_agent.errors import RobotModelError, ToolInputError
from maple_agent.world.robot import RobotModel, embedded_panda, load_robot

# Franka's modified (Craig) DH table: (a, d, alpha) per joint, then the flange (theta = 0).
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
]
FLANGE_D = 0.107
Q_MIN = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
Q_MAX = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
V_MAX = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
TAU_MAX = (87, 87, 87, 87, 12, 12, 12)
PREFIX = "robot/"


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def dh_flange(q: np.ndarray) -> np.ndarray:
    """Base-to-flange transform: T_i = RotX(alpha) TransX(a) RotZ(theta) TransZ(d)."""
    t = np.eye(4)
    for (a, d, alpha), theta in zip(DH, q):
        t = t @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(theta) @ _trans(0, 0, d)
    return t @ _trans(0, 0, FLANGE_D)


def _site_pose(data: mujoco.MjData, name: str) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = data.site(name).xmat.reshape(3, 3)
    t[:3, 3] = data.site(name).xpos
    return t


def _angle_deg(r1: np.ndarray, r2: np.ndarray) -> float:
    cos = (np.trace(r1.T @ r2) - 1) / 2
    return math.degrees(math.acos(np.clip(cos, -1.0, 1.0)))


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return embedded_panda()


@pytest.fixture(scope="module")
def alone(robot: RobotModel) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = robot.load_spec().compile()
    return model, mujoco.MjData(model)


def _at(model: mujoco.MjModel, data: mujoco.MjData, q) -> None:
    data.qpos[:7] = q
    mujoco.mj_fwdPosition(model, data)  # sites and cameras


# --- kinematics and limits ------------------------------------------------------------


def test_flange_and_tcp_match_dh_chain(robot, alone):
    model, data = alone
    rng = np.random.default_rng(7)
    configs = [np.zeros(7), np.array(robot.q_home)]
    configs += [rng.uniform(Q_MIN, Q_MAX) for _ in range(12)]
    tcp_in_flange = _rot_z(-math.pi / 4) @ _trans(0, 0, 0.1034)
    for q in configs:
        _at(model, data, q)
        for site, expected in (("flange", dh_flange(q)), ("tcp", dh_flange(q) @ tcp_in_flange)):
            actual = _site_pose(data, site)
            assert np.linalg.norm(actual[:3, 3] - expected[:3, 3]) < 1e-3, (site, q)
            assert _angle_deg(actual[:3, :3], expected[:3, :3]) < 0.1, (site, q)


def test_home_tcp_points_down_and_closes_along_world_y(robot, alone):
    model, data = alone
    _at(model, data, robot.q_home)
    r = data.site(robot.tcp_site).xmat.reshape(3, 3)
    assert r[:, 2] == pytest.approx([0, 0, -1], abs=1e-3)  # approach: down
    assert abs(r[1, 1]) == pytest.approx(1, abs=1e-3)  # closing axis: world y
    assert np.allclose(np.cross(r[:, 1], r[:, 2]), r[:, 0])  # right-handed, x = y cross z
    # Fingers slide along the TCP's y axis.
    left = data.body("left_finger").xpos.copy()
    data.qpos[7:9] = 0.03
    mujoco.mj_kinematics(model, data)
    motion = data.body("left_finger").xpos - left
    assert abs(motion @ r[:, 1]) == pytest.approx(0.03, abs=1e-9)


def test_limits_match_published(robot, alone):
    model, _ = alone
    assert robot.q_min == Q_MIN and robot.q_max == Q_MAX and robot.v_max == V_MAX
    assert robot.q_home == pytest.approx((0, -0.785, 0, -2.356, 0, 1.571, 0.785))
    assert all(lo <= q <= hi for lo, q, hi in zip(Q_MIN, robot.q_home, Q_MAX))
    for joint, actuator, tau in zip(robot.arm_joints, robot.arm_actuators, TAU_MAX):
        assert model.joint(joint).limited
        assert model.actuator(actuator).ctrlrange == pytest.approx(model.joint(joint).range)
        assert np.all(np.abs(model.actuator(actuator).forcerange) <= tau)
    for joint in robot.finger_joints:
        assert model.joint(joint).range == pytest.approx([0, 0.04])
    assert robot.max_width == pytest.approx(0.08)
    assert robot.gripper_ctrl_range == (0.0, 0.08)


def test_model_is_attachable_and_filters_self_collision(robot, alone):
    model, _ = alone
    assert model.nkey == 0
    assert model.body(robot.base_body).pos == pytest.approx([0, 0, 0])
    assert np.all(model.body_gravcomp[1:] == 1)
    for g in range(model.ngeom):
        pair = (model.geom_contype[g], model.geom_conaffinity[g])
        assert pair in {(2, 1), (0, 0)}
        if pair == (0, 0):
            assert model.geom_group[g] == 2
    assert model.camera(robot.wrist_camera).fovy[0] == pytest.approx(65)


# --- gripper in a scene ---------------------------------------------------------------


def _scene(robot: RobotModel, table_top: float | None = None, box_at=None):
    """Robot attached under PREFIX in a world with a floor; optionally a table and a 4 cm box."""
    spec = mujoco.MjSpec()
    spec.option.timestep = 0.002
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10
    world = spec.worldbody
    scenery = {"contype": 1, "conaffinity": 3}
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1], **scenery)
    spec.attach(robot.load_spec(), prefix=PREFIX, frame=world.add_frame())
    if table_top is not None:
        table_pos = [box_at[0], box_at[1], table_top - 0.01]
        box_type = mujoco.mjtGeom.mjGEOM_BOX
        world.add_geom(name="table", type=box_type, size=[0.1, 0.1, 0.01], pos=table_pos, **scenery)
        body = world.add_body(name="box", pos=list(box_at))
        body.add_freejoint()
        body.add_geom(name="box", type=box_type, size=[0.02] * 3, mass=0.1, **scenery)
    model = spec.compile()
    data = mujoco.MjData(model)
    arm = [model.joint(PREFIX + j).qposadr[0] for j in robot.arm_joints]
    data.qpos[arm] = robot.q_home
    data.ctrl[[model.actuator(PREFIX + a).id for a in robot.arm_actuators]] = robot.q_home
    return model, data, arm


def _width(model, data, robot) -> float:
    return sum(data.qpos[model.joint(PREFIX + j).qposadr[0]] for j in robot.finger_joints)


def test_gripper_opens_and_closes_within_a_second(robot):
    model, data, arm = _scene(robot)
    fingers = [model.joint(PREFIX + j).qposadr[0] for j in robot.finger_joints]
    gripper = model.actuator(PREFIX + robot.gripper_actuator).id
    for width in (0.08, 0.0):
        data.ctrl[gripper] = robot.width_to_ctrl(width)
        for _ in range(500):
            mujoco.mj_step(model, data)
            assert abs(data.qpos[fingers[0]] - data.qpos[fingers[1]]) < 1e-3
        assert _width(model, data, robot) == pytest.approx(width, abs=1e-3)
        assert np.abs(data.qpos[arm] - robot.q_home).max() < 1e-3


def test_gripper_holds_a_4cm_box_with_both_pads(robot, alone):
    standalone, standalone_data = alone
    _at(standalone, standalone_data, robot.q_home)
    tcp = standalone_data.site(robot.tcp_site).xpos.copy()
    model, data, _ = _scene(robot, table_top=tcp[2] - 0.02, box_at=tcp)
    for j in robot.finger_joints:
        data.qpos[model.joint(PREFIX + j).qposadr[0]] = robot.max_width / 2
    gripper = model.actuator(PREFIX + robot.gripper_actuator).id
    data.ctrl[gripper] = robot.width_to_ctrl(0.0)
    for _ in range(250):
        mujoco.mj_step(model, data)

    box = model.geom("box").id
    pads = {model.geom(PREFIX + name).id for name in robot.pad_geoms}

    def touching() -> set[int]:
        contacts = data.contact[: data.ncon]
        return {c.geom1 + c.geom2 - box for c in contacts if box in (c.geom1, c.geom2)}  # the other

    assert pads <= touching()
    assert _width(model, data, robot) == pytest.approx(0.04, abs=3e-3)

    # Drop the table away: the grip alone must now carry the box.
    model.geom_pos[model.geom("table").id, 2] -= 0.2
    for _ in range(250):
        mujoco.mj_step(model, data)
    assert pads <= touching()
    assert np.linalg.norm(data.body("box").xpos - tcp) < 5e-3


# --- Menagerie loader and errors ------------------------------------------------------

# Menagerie's link frames (body pos/quat in the parent) and joint ranges.
MENAGERIE_LINKS = [
    ("0 0 0.333", "1 0 0 0", "-2.8973 2.8973"),
    ("0 0 0", "1 -1 0 0", "-1.7628 1.7628"),
    ("0 -0.316 0", "1 1 0 0", "-2.8973 2.8973"),
    ("0.0825 0 0", "1 1 0 0", "-3.0718 -0.0698"),
    ("-0.0825 0.384 0", "1 -1 0 0", "-2.8973 2.8973"),
    ("0 0 0", "1 1 0 0", "-0.0175 3.7525"),
    ("0.088 0 0", "1 1 0 0", "-2.8973 2.8973"),
]
CUBE_OBJ = "\n".join(
    [f"v {x} {y} {z}" for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]
    + ["f 1 3 4 2", "f 5 6 8 7", "f 1 2 6 5", "f 3 7 8 4", "f 1 5 7 3", "f 2 4 8 6"]
)


def _finger(name: str, joint: str, quat: str) -> str:
    return f"""
      <body name="{name}" pos="0 0 0.0584" quat="{quat}">
        <inertial mass="0.015" pos="0 0 0" diaginertia="2.4e-6 2.4e-6 7.5e-7"/>
        <joint name="{joint}" class="finger"/>
        <geom mesh="link_0" class="visual"/>
        <geom mesh="link_0" class="collision"/>
        <geom class="fingertip_pad_collision_1"/>
        <geom class="fingertip_pad_collision_2"/>
      </body>"""


def write_menagerie_standin(folder: Path) -> Path:
    """A compact franka_emika_panda/panda.xml with Menagerie's names, classes and quirks:
    meshes from assets/, unnamed pads, tendon "split" driven by actuator8 over 0..255,
    no tcp site, no wrist camera, and a "home" keyframe."""
    (folder / "assets").mkdir(parents=True)
    (folder / "assets" / "link_0.obj").write_text(CUBE_OBJ)
    links = "".join(
        f"""<body name="link{i + 1}" pos="{pos}" quat="{quat}">
          <inertial mass="1" pos="0 0 0.05" diaginertia="0.01 0.01 0.005"/>
          <joint name="joint{i + 1}" range="{rng}"/>
          <geom mesh="link_0" class="visual"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.05" size="0.05" class="collision"/>"""
        for i, (pos, quat, rng) in enumerate(MENAGERIE_LINKS)
    )
    actuators = "".join(
        f'<general class="panda" name="actuator{i}" joint="joint{i}" ctrlrange="{rng}"'
        ' gainprm="2000" biasprm="0 -2000 -100"/>'
        for i, (_, _, rng) in enumerate(MENAGERIE_LINKS, start=1)
    )
    xml = f"""<mujoco model="panda">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>
  <option integrator="implicitfast"/>
  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" axis="0 0 1"/>
      <general dyntype="none" biastype="affine" forcerange="-87 87"/>
      <default class="finger"><joint axis="0 1 0" type="slide" range="0 0.04"/></default>
      <default class="visual"><geom type="mesh" contype="0" conaffinity="0" group="2"/></default>
      <default class="collision">
        <geom type="mesh" group="3"/>
        <default class="fingertip_pad_collision_1">
          <geom type="box" size="0.0085 0.004 0.0085" pos="0 0.0055 0.0445"/>
        </default>
        <default class="fingertip_pad_collision_2">
          <geom type="box" size="0.003 0.002 0.003" pos="0.0055 0.002 0.05"/>
        </default>
      </default>
    </default>
  </default>
  <asset><mesh file="link_0.obj"/></asset>
  <worldbody>
    <light name="top" pos="0 0 2"/>
    <body name="link0" childclass="panda">
      <inertial mass="0.63" pos="0 0 0" diaginertia="0.003 0.004 0.004"/>
      <geom mesh="link_0" class="visual"/>
      {links}
      <body name="link8" pos="0 0 0.107">
      <body name="hand" quat="0.9238795 0 0 -0.3826834">
        <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
        <geom type="box" size="0.02 0.09 0.03" pos="0 0 0.03" class="collision"/>
        {_finger("left_finger", "finger_joint1", "1 0 0 0")}
        {_finger("right_finger", "finger_joint2", "0 0 0 1")}
      </body></body>
      {"</body>" * len(MENAGERIE_LINKS)}
    </body>
  </worldbody>
  <tendon>
    <fixed name="split">
      <joint joint="finger_joint1" coef="0.5"/>
      <joint joint="finger_joint2" coef="0.5"/>
    </fixed>
  </tendon>
  <equality><joint joint1="finger_joint1" joint2="finger_joint2"/></equality>
  <actuator>
    {actuators}
    <general class="panda" name="actuator8" tendon="split" forcerange="-100 100" ctrlrange="0 255"
        gainprm="0.01568627451 0 0" biasprm="0 -100 -10"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853 0.04 0.04"
        ctrl="0 0 0 -1.57079 0 1.57079 -0.7853 255"/>
  </keyframe>
</mujoco>
"""
    path = folder / "panda.xml"
    path.write_text(xml)
    return path


# Menagerie asks for an implicit integrator; on attach the scene's option wins, with a warning.
@pytest.mark.filterwarnings("ignore:Attach conflict")
def test_menagerie_standin_is_normalised(tmp_path, robot, alone):
    folder = tmp_path / "franka_emika_panda"
    write_menagerie_standin(folder)
    menagerie = load_robot(folder)
    assert menagerie.name == "menagerie-panda"
    assert menagerie.gripper_actuator == "actuator8"
    assert menagerie.gripper_ctrl_range == (0.0, 255.0)
    assert menagerie.width_to_ctrl(0.08) == 255
    assert menagerie.width_to_ctrl(0.04) == pytest.approx(127.5)
    assert (menagerie.q_min, menagerie.q_max, menagerie.max_width) == (Q_MIN, Q_MAX, 0.08)
    assert load_robot(tmp_path).mjcf_path == menagerie.mjcf_path  # the Menagerie root works too

    model = menagerie.load_spec().compile()
    data = mujoco.MjData(model)
    assert model.nkey == 0
    assert np.all(model.body_gravcomp[1:] == 1)
    colliding = model.geom_contype + model.geom_conaffinity > 0
    assert np.all(model.geom_contype[colliding] == 2)
    assert np.all(model.geom_conaffinity[colliding] == 1)
    pad = model.geom("left_pad")
    assert pad.size == pytest.approx([0.0085, 0.004, 0.0085])  # the big pad box, not a small one
    assert model.body(pad.bodyid[0]).name == "left_finger"
    assert model.geom("right_pad").bodyid[0] == model.body("right_finger").id
    # Same kinematics as ours: the added tcp and camera agree with the embedded ones.
    embedded, embedded_data = alone
    for m, d in ((model, data), (embedded, embedded_data)):
        _at(m, d, robot.q_home)
    assert data.site("tcp").xpos == pytest.approx(embedded_data.site("tcp").xpos, abs=1e-6)
    assert data.site("tcp").xmat == pytest.approx(embedded_data.site("tcp").xmat, abs=1e-6)
    assert data.cam("wrist").xpos == pytest.approx(embedded_data.cam("wrist").xpos, abs=1e-6)

    # Attaches into a scene with more dofs (the deleted keyframe would break this) and meshes
    # still resolve from the Menagerie folder.
    scene, _, _ = _scene(menagerie, table_top=0.2, box_at=(0.5, 0.0, 0.22))
    assert scene.nmesh == 1 and scene.nq == 9 + 7


def test_embedded_is_the_default():
    assert load_robot().name == "embedded-panda"
    assert load_robot(None).mjcf_path.name == "panda.xml"


def test_missing_folder_or_file_is_reported(tmp_path):
    with pytest.raises(RobotModelError, match="not found"):
        load_robot(tmp_path / "nowhere")
    with pytest.raises(RobotModelError, match="No panda.xml"):
        load_robot(tmp_path)


def test_missing_names_are_listed(tmp_path):
    path = write_menagerie_standin(tmp_path / "franka_emika_panda")
    text = path.read_text().replace('"joint7"', '"wrist_roll"').replace('"actuator8"', '"fingers"')
    path.write_text(text)
    with pytest.raises(RobotModelError, match="joint 'joint7'.*actuator 'actuator8'"):
        load_robot(path.parent)


def test_broken_file_is_a_robot_model_error(tmp_path):
    (tmp_path / "panda.xml").write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(RobotModelError, match="Could not parse"):
        load_robot(tmp_path)


@pytest.mark.parametrize("width", [0.1, -0.01, float("nan"), float("inf"), "wide", None])
def test_bad_widths_are_rejected(robot, width):
    with pytest.raises(ToolInputError):
        robot.width_to_ctrl(width)


def test_width_maps_linearly(robot):
    assert robot.width_to_ctrl(0.0) == 0.0
    assert robot.width_to_ctrl(0.08) == pytest.approx(0.08)
    assert robot.width_to_ctrl(0.03) == pytest.approx(0.03)
