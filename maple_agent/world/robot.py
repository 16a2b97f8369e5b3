"""Which arm + hand the world simulates, and the names the rest of maple-agent may rely on.

Two sources give the same Franka Panda:

* ``embedded_panda()``: our primitive-only MJCF in ``assets/panda.xml``. Always available,
  cheap to simulate, used by tests and CI.
* ``menagerie_panda(folder)``: MuJoCo Menagerie's ``franka_emika_panda`` (meshes, nicer
  images). It is not shipped with maple-agent; the user points ``--robot`` at it.

Both share Menagerie's names (``joint1..7``, ``finger_joint1/2``, ``link0..7``, ``hand``,
``left_finger``/``right_finger``, ``actuator1..7``). ``RobotModel.load_spec`` normalises
either file to one contract, so the world and the controllers never branch on the source:

* a ``tcp`` site on ``hand``, 0.1034 m along its z (between the pads; z approach, y closing);
* a ``wrist`` camera on ``hand`` looking along the hand's +z;
* pad geoms ``left_pad``/``right_pad`` (Menagerie's are unnamed: we name the largest
  collision box of each finger);
* robot collision geoms get contype=2 conaffinity=1 (no self-collision; scene geoms use
  contype=1 conaffinity=3); visual geoms (contype=conaffinity=0) are left alone;
* every robot body has gravcomp=1, so position servos hold poses without gravity sag;
* no keyframes (a robot keyframe breaks ``MjSpec.attach`` once the scene has more dofs).

Contact: Menagerie fingers have several collision geoms, so "finger touches object" is decided
by body (``finger_bodies``); ``pad_geoms`` is the narrower "touches with the pad" test.
All names are the robot's own; after ``MjSpec.attach(..., prefix=p)`` prepend ``p``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco

from maple_agent.errors import RobotModelError, ToolInputError

EMBEDDED_MJCF = Path(__file__).parent / "assets" / "panda.xml"

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
ARM_ACTUATORS = tuple(f"actuator{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
FINGER_BODIES = ("left_finger", "right_finger")
PAD_GEOMS = ("left_pad", "right_pad")
HAND_BODY = "hand"
BASE_BODY = "link0"
TCP_SITE = "tcp"
WRIST_CAMERA = "wrist"

# Franka's published ready pose: the TCP points straight down, fingers close along world y.
Q_HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
# Franka's published joint velocity limits (rad/s); MJCF has no place for them.
V_MAX = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)

TCP_OFFSET = 0.1034  # flange to the middle of the fingertip pads, along the hand z (m)
# Wrist camera, in the hand frame: beside the hand (off the finger plane, so the fingers stay
# out of view), looking along +z; image right = hand +y, image up = hand +x.
WRIST_CAMERA_POS = (0.05, 0.0, 0.043)
WRIST_CAMERA_QUAT = (0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0)
WRIST_CAMERA_FOVY = 65.0

ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1


@dataclass(frozen=True)
class RobotModel:
    """What the world and controllers need to know about an arm + hand, whatever file it came from.

    Limits, jaw width and gripper control range are read from the compiled model, so they
    are whatever the file says; ``v_max`` and ``q_home`` are Franka's published values.
    """

    name: str  # "embedded-panda" or "menagerie-panda"
    mjcf_path: Path
    arm_joints: tuple[str, ...]  # 7 hinge joints, base to wrist
    arm_actuators: tuple[str, ...]  # position servos on arm_joints, ctrl in rad
    finger_joints: tuple[str, str]  # slide joints, each 0..max_width/2, coupled by an equality
    gripper_actuator: str  # one actuator for the whole jaw; see width_to_ctrl
    pad_geoms: tuple[str, str]  # left, right fingertip pad
    finger_bodies: tuple[str, str]  # left, right; decide "finger touches object" by these
    hand_body: str
    base_body: str
    tcp_site: str
    wrist_camera: str | None
    q_home: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    v_max: tuple[float, ...]  # rad/s
    max_width: float  # jaw opening with both fingers at their limit (m)
    gripper_ctrl_range: tuple[float, float]  # ctrl for width 0 and for max_width (linear)

    def width_to_ctrl(self, width: float) -> float:
        """Gripper ctrl for a jaw opening in metres (the actuator's ctrl is linear in width)."""
        try:
            w = float(width)
        except (TypeError, ValueError):
            raise ToolInputError(f"width must be a number in metres, got {width!r}") from None
        if not (math.isfinite(w) and 0.0 <= w <= self.max_width):
            raise ToolInputError(f"width must be within [0, {self.max_width}] m, got {width!r}")
        lo, hi = self.gripper_ctrl_range
        return lo + (hi - lo) * (w / self.max_width)

    def load_spec(self) -> mujoco.MjSpec:
        """A fresh, normalised MjSpec of the robot alone, ready for ``MjSpec.attach``."""
        spec = _read_spec(self.mjcf_path)
        _normalise(spec)
        return spec


def embedded_panda() -> RobotModel:
    """Our primitive-only Panda; needs nothing outside the package."""
    return _describe("embedded-panda", EMBEDDED_MJCF, gripper_actuator="gripper")


def menagerie_panda(folder: str | Path) -> RobotModel:
    """Menagerie's Panda from its ``franka_emika_panda`` folder (or the Menagerie root)."""
    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise RobotModelError(f"Menagerie folder not found: {folder}")
    candidates = (folder / "panda.xml", folder / "franka_emika_panda" / "panda.xml")
    xml = next((c for c in candidates if c.is_file()), None)
    if xml is None:
        looked = ", ".join(str(c) for c in candidates)
        raise RobotModelError(f"No panda.xml in {folder} (looked for {looked})")
    # Menagerie's actuator8 drives tendon "split" with ctrl 0..255 for a 0..0.08 m jaw.
    return _describe("menagerie-panda", xml.resolve(), gripper_actuator="actuator8")


def load_robot(path: str | Path | None = None) -> RobotModel:
    """The embedded Panda when ``path`` is None, else the Menagerie Panda found at ``path``."""
    return embedded_panda() if path is None else menagerie_panda(path)


def _describe(name: str, mjcf_path: Path, gripper_actuator: str) -> RobotModel:
    """Compile the normalised file once: proves it loads, has every part, and yields its limits."""
    spec = _read_spec(mjcf_path)
    _normalise(spec)
    try:
        model = spec.compile()
    except ValueError as e:
        raise RobotModelError(f"{mjcf_path} does not compile: {e}") from e
    _require_names(model, mjcf_path, gripper_actuator)
    arm_range = [model.joint(j).range for j in ARM_JOINTS]
    gripper_lo, gripper_hi = model.actuator(gripper_actuator).ctrlrange
    return RobotModel(
        name=name,
        mjcf_path=mjcf_path,
        arm_joints=ARM_JOINTS,
        arm_actuators=ARM_ACTUATORS,
        finger_joints=FINGER_JOINTS,
        gripper_actuator=gripper_actuator,
        pad_geoms=PAD_GEOMS,
        finger_bodies=FINGER_BODIES,
        hand_body=HAND_BODY,
        base_body=BASE_BODY,
        tcp_site=TCP_SITE,
        wrist_camera=WRIST_CAMERA,
        q_home=Q_HOME,
        q_min=tuple(float(r[0]) for r in arm_range),
        q_max=tuple(float(r[1]) for r in arm_range),
        v_max=V_MAX,
        max_width=float(sum(model.joint(j).range[1] for j in FINGER_JOINTS)),
        gripper_ctrl_range=(float(gripper_lo), float(gripper_hi)),
    )


def _read_spec(mjcf_path: Path) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(mjcf_path))
    except ValueError as e:
        raise RobotModelError(f"Could not parse {mjcf_path}: {e}") from e


def _normalise(spec: mujoco.MjSpec) -> None:
    """Bring a Panda spec to the contract in the module docstring (a no-op on our own file).

    Parts whose anchor is missing (no hand, no finger) are skipped here and reported by
    ``_require_names``, so the user sees every missing name at once.
    """
    for key in list(spec.keys):
        spec.delete(key)
    for body in spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_BODY):
        body.gravcomp = 1.0
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            geom.contype, geom.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
    hand = spec.body(HAND_BODY)
    if hand is not None:
        if spec.site(TCP_SITE) is None:
            hand.add_site(name=TCP_SITE, pos=[0.0, 0.0, TCP_OFFSET])
        if spec.camera(WRIST_CAMERA) is None:
            hand.add_camera(
                name=WRIST_CAMERA,
                pos=list(WRIST_CAMERA_POS),
                quat=list(WRIST_CAMERA_QUAT),
                fovy=WRIST_CAMERA_FOVY,
            )
    for body_name, pad_name in zip(FINGER_BODIES, PAD_GEOMS):
        finger = spec.body(body_name)
        if finger is not None and spec.geom(pad_name) is None:
            pad = _pad_candidate(finger)
            if pad is not None and not pad.name:
                pad.name = pad_name


def _pad_candidate(finger: mujoco.MjsBody) -> mujoco.MjsGeom | None:
    """The finger's largest collision box (Menagerie's fingertip pad), else any collision geom."""
    colliding = [g for g in finger.geoms if g.contype or g.conaffinity]
    boxes = [g for g in colliding if g.type == mujoco.mjtGeom.mjGEOM_BOX]
    if boxes:
        return max(boxes, key=lambda g: g.size[0] * g.size[1] * g.size[2])
    return colliding[0] if colliding else None


def _require_names(model: mujoco.MjModel, mjcf_path: Path, gripper_actuator: str) -> None:
    required = {
        mujoco.mjtObj.mjOBJ_JOINT: ARM_JOINTS + FINGER_JOINTS,
        mujoco.mjtObj.mjOBJ_ACTUATOR: ARM_ACTUATORS + (gripper_actuator,),
        mujoco.mjtObj.mjOBJ_BODY: (BASE_BODY, HAND_BODY) + FINGER_BODIES,
        mujoco.mjtObj.mjOBJ_SITE: (TCP_SITE,),
        mujoco.mjtObj.mjOBJ_CAMERA: (WRIST_CAMERA,),
        mujoco.mjtObj.mjOBJ_GEOM: PAD_GEOMS,
    }
    missing = [
        f"{kind.name.removeprefix('mjOBJ_').lower()} '{name}'"
        for kind, names in required.items()
        for name in names
        if mujoco.mj_name2id(model, kind, name) < 0
    ]
    if missing:
        raise RobotModelError(f"{mjcf_path} lacks {', '.join(missing)}")
