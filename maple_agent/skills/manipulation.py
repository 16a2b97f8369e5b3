"""Manipulation tools: grasp a candidate, lift, check the hold, place, open, go home.

``verify_grasp`` judges the hold only from what a real robot senses: the jaw width after
closing and now (not shut on nothing), whether each finger touches something and how
hard, and a fresh look from the overhead camera (the target gone from where it stood).
It never reads ground truth: which body a finger touches is reduced to a boolean.
"""

from __future__ import annotations

from typing import Annotated

import cv2
import numpy as np
from pydantic import Field, model_validator

from maple_agent.errors import GraspFailed, StateError, Timeout, ToolInputError
from maple_agent.skills.perception import Camera, Query, _require_found, mask_stats, observation_for
from maple_agent.skills.registry import SkillContext, ToolInput, ToolOutput, skill
from maple_agent.skills.store import GraspId, HeldState, MaskId, MaskRecord, ObservationId
from maple_agent.types import Pose
from maple_agent.world.world import TABLE_CENTER, TABLE_HALF

MIN_HELD_WIDTH = 0.003  # m: a jaw narrower than this closed on nothing
LOOK_MIN_LIFT = 0.05  # m the TCP must be above the grasp before a look can tell "gone"
STILL_TOLERANCE = 0.01  # m: a pixel whose height changed less than this still shows the object
GONE_FRACTION = 0.5  # the target is gone when less than this share of its pixels still show it
MIN_LOOK_PIXELS = 20
TOUCHDOWN_MARGIN = 0.03  # m: lowering that stalls this far above the release is a touchdown
GRASP_PIXEL_RADIUS = 15  # px: an object this close to the grasp centre is the one grasped

Coordinate = Annotated[float, Field(ge=-2.0, le=2.0)]
Point = Annotated[list[Coordinate], Field(min_length=3, max_length=3, description="x, y, z in metres (world frame)")]


def _vec(values) -> list[float]:
    return [float(v) for v in values]


def _contacts(world) -> tuple[bool, bool]:
    left, right = world.finger_contacts()
    return bool(left), bool(right)


# -- execute_grasp ----------------------------------------------------------------------------
class ExecuteGraspInput(ToolInput):
    """Move to the grasp's pre-grasp pose, approach along its axis and close the hand."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{"grasp_id": "grasp-demo-3"}]}}
    grasp_id: GraspId


class ExecuteGraspOutput(ToolOutput):
    grasp_id: str
    jaw_width_m: float = Field(description="jaw opening after closing")
    left_contact: bool
    right_contact: bool
    sim_seconds: float


@skill(
    ExecuteGraspInput,
    ExecuteGraspOutput,
    "Execute a grasp candidate: pre-grasp, approach, close; fails with grasp_failed when the jaw shuts on nothing.",
    moves_robot=True,
    changes_world=True,
)
def execute_grasp(ctx: SkillContext, args: ExecuteGraspInput) -> ExecuteGraspOutput:
    record = ctx.store.grasp(args.grasp_id)
    if ctx.store.held is not None:
        raise StateError(
            f"the hand still holds what {ctx.store.held.grasp_id} grasped",
            hint="place it or open_gripper before a new grasp",
        )
    t0 = ctx.world.time
    try:
        ctx.motions.validate_grasp(record.grasp)
    except ToolInputError as error:  # the candidate's fault, not the caller's arguments
        raise GraspFailed(f"{args.grasp_id} cannot be executed: {error.message}") from None
    report = ctx.motions.grasp(record.grasp)
    ctx.store.held = HeldState(args.grasp_id, float(record.grasp.pose.position[2]), float(report.width))
    return ExecuteGraspOutput(
        grasp_id=args.grasp_id,
        jaw_width_m=float(report.width),
        left_contact=report.left_contact,
        right_contact=report.right_contact,
        sim_seconds=ctx.world.time - t0,
    )


# -- lift -------------------------------------------------------------------------------------------
class LiftInput(ToolInput):
    """Raise the hand straight up, keeping its orientation."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{}, {"height_m": 0.15}]}}
    height_m: float = Field(default=0.2, ge=0.01, le=0.4, description="how far to raise the TCP (m)")


class HandOutput(ToolOutput):
    tcp_position: list[float] = Field(description="TCP position after the motion (m)")
    jaw_width_m: float
    sim_seconds: float


@skill(LiftInput, HandOutput, "Raise the hand straight up by height_m.", moves_robot=True, changes_world=True)
def lift(ctx: SkillContext, args: LiftInput) -> HandOutput:
    t0 = ctx.world.time
    ctx.motions.lift(args.height_m)
    return HandOutput(tcp_position=_vec(ctx.world.tcp_pose().position), jaw_width_m=ctx.world.jaw_width(), sim_seconds=ctx.world.time - t0)


# -- verify_grasp ----------------------------------------------------------------------------------
class VerifyGraspInput(ToolInput):
    """Judge whether the hand holds the target, from the jaw, the fingers and a fresh camera look."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [{}, {"grasp_id": "grasp-demo-3"}, {"grasp_id": "grasp-demo-3", "look": False, "require_held": False}]
        }
    }
    grasp_id: GraspId | None = Field(default=None, description="the grasp executed; omitted: the last one that closed")
    look: bool = Field(default=True, description="take a fresh overhead look at where the target stood")
    require_held: bool = Field(default=True, description="fail with grasp_failed when not held (false: report held=false)")


class LookResult(ToolOutput):
    observation_id: str | None = None
    still_there_fraction: float | None = Field(default=None, description="share of the target's pixels that still show it")
    target_gone: bool | None = None
    skipped: str | None = Field(default=None, description="why no look was taken")


class VerifyGraspOutput(ToolOutput):
    held: bool
    grasp_id: str | None
    jaw_width_at_close_m: float | None
    jaw_width_now_m: float
    left_contact: bool
    right_contact: bool
    left_force_n: float
    right_force_n: float
    look: LookResult
    reasons: list[str] = Field(description="why the hold was judged failed (empty when held)")


def _grasped_region(ctx: SkillContext, record, view, heights: np.ndarray) -> np.ndarray | None:
    """The target's pixels at the grasp, in the grasp's observation.

    Objects stand apart on the table, so the depth image's above-table pixels split into
    one connected region per object. With a target mask, the target is the mask's part in
    the region under the grasp centre (a mask that bleeds onto neighbours must not count
    them as "still there"); when the grasp is not on the mask at all, it is the whole mask
    (the hand took something else, and the target still stands). Without a mask, it is
    the region under the grasp.
    """
    above = heights > 0.005
    if not above.any():
        return None
    if record.grasp2d is not None:
        u, v = record.grasp2d.u, record.grasp2d.v
    else:
        u, v = view.project_world(record.grasp.pose.position)[0]
    _, labels = cv2.connectedComponents(above.astype(np.uint8), connectivity=8)
    rows, cols = np.nonzero(above)
    nearest = int(np.argmin((cols - u) ** 2 + (rows - v) ** 2))
    near = (cols[nearest] - u) ** 2 + (rows[nearest] - v) ** 2 <= GRASP_PIXEL_RADIUS**2
    region = labels == labels[rows[nearest], cols[nearest]] if near else None
    if record.mask_id is None:
        return region
    target = ctx.store.mask(record.mask_id).binary & above
    if region is not None and (region & target).sum() >= MIN_LOOK_PIXELS:
        return region & target
    return target


def _look(ctx: SkillContext, grasp_id: str | None) -> LookResult:
    if grasp_id is None:
        return LookResult(skipped="no grasp to compare with")
    record = ctx.store.grasp(grasp_id)
    if record.observation_id is None:
        return LookResult(skipped="the grasp has no observation to compare with")
    if record.camera != "overhead":
        return LookResult(skipped=f"the grasp was seen by the moving {record.camera!r} camera")
    raised = ctx.world.tcp_pose().position[2] - record.grasp.pose.position[2]
    if raised < LOOK_MIN_LIFT:
        return LookResult(skipped=f"the hand is only {raised * 100:.1f} cm above the grasp; lift first so the camera can tell")
    before = ctx.store.view(record.observation_id, record.camera)
    heights_before = before.point_cloud()[..., 2]
    region = _grasped_region(ctx, record, before, heights_before)
    if region is None or region.sum() < MIN_LOOK_PIXELS:
        found = 0 if region is None else int(region.sum())
        return LookResult(skipped=f"only {found} pixels of an object at the grasp to compare")
    observation_id = ctx.store.put_observation(ctx.world.observe((record.camera,)))
    now = ctx.store.view(observation_id, record.camera)
    heights_now = now.point_cloud()[..., 2]
    still = float(np.mean(np.abs(heights_now[region] - heights_before[region]) < STILL_TOLERANCE))
    return LookResult(observation_id=observation_id, still_there_fraction=still, target_gone=still < GONE_FRACTION)


@skill(
    VerifyGraspInput,
    VerifyGraspOutput,
    "Judge the hold from jaw width, finger contact forces and a fresh look (target gone from where it stood); lift first.",
    reads_only=True,
)
def verify_grasp(ctx: SkillContext, args: VerifyGraspInput) -> VerifyGraspOutput:
    held_state = ctx.store.held
    grasp_id = args.grasp_id or (held_state.grasp_id if held_state else None)
    if grasp_id is None:
        raise StateError("nothing was grasped in this episode", hint="execute_grasp (and lift) before verify_grasp")
    if args.grasp_id is not None:
        ctx.store.grasp(args.grasp_id)  # an unknown handle is an error before anything else
    at_close = held_state.width_at_close if held_state and held_state.grasp_id == grasp_id else None
    now = ctx.world.jaw_width()
    left, right = _contacts(ctx.world)
    left_force, right_force = ctx.world.finger_forces()
    look = _look(ctx, grasp_id) if args.look else LookResult(skipped="look=false")
    reasons = []
    if at_close is None:
        reasons.append(f"the hand did not close on {grasp_id} (or opened since)")
    elif at_close < MIN_HELD_WIDTH:
        reasons.append(f"the jaw shut on nothing at closing ({at_close * 1000:.1f} mm)")
    if now < MIN_HELD_WIDTH:
        reasons.append(f"the jaw is shut now ({now * 1000:.1f} mm): the object slipped out")
    if not (left and right):
        reasons.append(f"finger contact left={left} right={right}")
    if look.target_gone is False:
        reasons.append(f"the target still stands where it was ({look.still_there_fraction:.0%} of its pixels unchanged)")
    held = not reasons
    if not held and args.require_held:
        raise GraspFailed(f"{grasp_id} does not hold the target: " + "; ".join(reasons))
    return VerifyGraspOutput(
        held=held,
        grasp_id=grasp_id,
        jaw_width_at_close_m=at_close,
        jaw_width_now_m=now,
        left_contact=left,
        right_contact=right,
        left_force_n=left_force,
        right_force_n=right_force,
        look=look,
        reasons=reasons,
    )


# -- place ------------------------------------------------------------------------------------------
class PlaceInput(ToolInput):
    """Put the held object down at a point, or on an object (a mask, or one named by a query)."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [
                {"position": [0.45, 0.2, 0.0]},
                {"on_query": "the blue box"},
                {"mask_id": "mask-demo-2"},
                {"on_query": "the green plate", "observation_id": "obs-demo-1", "clearance_m": 0.02},
            ]
        }
    }
    position: Point | None = Field(default=None, description="where the object's base goes (surface point, m)")
    mask_id: MaskId | None = Field(default=None, description="put it on top of this segmented object")
    on_query: Query | None = Field(default=None, description="put it on top of the object this query names (a fresh look)")
    observation_id: ObservationId | None = Field(default=None, description="with on_query: observation to segment in")
    camera: Camera = "overhead"
    clearance_m: float = Field(default=0.01, ge=0.0, le=0.1, description="release this far above the surface (m)")

    @model_validator(mode="after")
    def _one_target(self) -> PlaceInput:
        given = [name for name in ("position", "mask_id", "on_query") if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of position, mask_id, on_query (got {', '.join(given) or 'none'})")
        if self.observation_id is not None and self.on_query is None:
            raise ValueError("observation_id only goes with on_query")
        return self


class PlaceOutput(ToolOutput):
    surface_point: list[float] = Field(description="where the object's base was put (m)")
    tcp_release: list[float] = Field(description="TCP position when the hand opened (m)")
    mask_id: str | None = None
    observation_id: str | None = None
    jaw_width_m: float
    sim_seconds: float


def _on_table(point: np.ndarray) -> None:
    lo = np.array(TABLE_CENTER[:2]) - TABLE_HALF[:2]
    hi = np.array(TABLE_CENTER[:2]) + TABLE_HALF[:2]
    if np.any(point[:2] < lo) or np.any(point[:2] > hi) or point[2] < 0.0 or point[2] > 0.4:
        raise ToolInputError(
            f"field 'position': {point.round(3).tolist()} is not on the table (x {lo[0]:.2f}..{hi[0]:.2f}, "
            f"y {lo[1]:.2f}..{hi[1]:.2f}, z 0..0.4 m)"
        )


def _put_down(ctx: SkillContext, release: np.ndarray) -> None:
    """Carry over ``release``, lower until there or until the object touches down, open, back off.

    ``Motions.place`` with one change: when the held object meets the surface before the
    TCP reaches the planned release (it sits lower in the hand than at the grasp), the
    lowering stalls a little short; that is a touchdown, and the hand opens there.
    """
    motions, world = ctx.motions, ctx.world
    tcp = world.tcp_pose()
    objects = set(world.object_bodies)
    above = Pose(np.array([release[0], release[1], max(tcp.position[2], release[2] + 0.12)]), tcp.quat)
    target = Pose(np.asarray(release, float), tcp.quat)
    motions.check_reachable(target)
    motions.move_to(above, name="carry", allowed=objects)
    try:
        motions.move_to(target, name="lower", speed=motions.settings.approach_speed, allowed=objects)
    except Timeout:
        now = world.tcp_pose().position
        short = float(now[2] - release[2])
        if not (0.0 <= short <= TOUCHDOWN_MARGIN and np.linalg.norm(now[:2] - release[:2]) < 0.01):
            raise
        ctx.log("info", f"place: touched down {short * 1000:.0f} mm above the planned release; releasing there")
    motions.set_jaw(world.robot.max_width)
    motions.move_to(above, name="retreat", allowed=objects)


@skill(PlaceInput, PlaceOutput, "Put the held object down at a point or on an object named by a mask or a query, then open.",
       moves_robot=True, changes_world=True)
def place(ctx: SkillContext, args: PlaceInput) -> PlaceOutput:
    mask_id, observation_id = args.mask_id, None
    if mask_id is not None:  # bad handles say so before anything else
        ctx.store.mask(mask_id)
    if args.observation_id is not None:
        ctx.store.view(args.observation_id, args.camera)
    held = ctx.store.held
    if held is None:
        raise StateError("the hand holds nothing to place", hint="execute_grasp, lift and verify_grasp first")
    if args.position is not None:
        surface = np.array(args.position, float)
    else:
        if args.on_query is not None:
            observation_id, view = observation_for(ctx, args.observation_id, args.camera)
            detection = ctx.detector.detect(view, args.on_query, k=1)
            binary = _require_found(args.on_query, detection.mask, detection.confidence)
            mask_id = ctx.store.put_mask(
                MaskRecord(observation_id, args.camera, detection.mask, float(detection.confidence), args.on_query,
                           detection.quality, {"query": args.on_query, "confidence": float(detection.confidence)})
            )
        else:
            record = ctx.store.mask(mask_id)
            observation_id = record.observation_id
            view = ctx.store.view(record.observation_id, record.camera)
            binary = record.binary
            if binary.sum() == 0:
                raise ToolInputError(f"field 'mask_id': {mask_id} is empty")
        stats = mask_stats(view, binary)
        surface = np.array([stats["centroid"][0], stats["centroid"][1], stats["top_z"]])
    _on_table(surface)
    release = surface + [0.0, 0.0, held.grasp_z + args.clearance_m]
    t0 = ctx.world.time
    _put_down(ctx, release)
    ctx.store.held = None
    return PlaceOutput(
        surface_point=_vec(surface),
        tcp_release=_vec(release),
        mask_id=mask_id,
        observation_id=observation_id,
        jaw_width_m=ctx.world.jaw_width(),
        sim_seconds=ctx.world.time - t0,
    )


# -- open_gripper, move_home ---------------------------------------------------------------------------
class OpenGripperInput(ToolInput):
    """Open the jaw (releases whatever it holds)."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{}, {"width_m": 0.05}]}}
    width_m: float = Field(default=0.08, ge=0.0, le=0.08, description="jaw opening to reach (m)")


class OpenGripperOutput(ToolOutput):
    jaw_width_m: float


@skill(OpenGripperInput, OpenGripperOutput, "Open the jaw to width_m, releasing whatever it holds.", moves_robot=True, changes_world=True)
def open_gripper(ctx: SkillContext, args: OpenGripperInput) -> OpenGripperOutput:
    width = min(args.width_m, ctx.world.robot.max_width)
    reached = ctx.motions.set_jaw(width)
    ctx.store.held = None
    return OpenGripperOutput(jaw_width_m=float(reached))


class MoveHomeInput(ToolInput):
    """Move the arm to its home configuration, out of the overhead camera's view."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{}]}}


@skill(MoveHomeInput, HandOutput, "Move the arm home, out of the overhead camera's view.", moves_robot=True, changes_world=True)
def move_home(ctx: SkillContext, args: MoveHomeInput) -> HandOutput:
    t0 = ctx.world.time
    ctx.motions.home()
    return HandOutput(tcp_position=_vec(ctx.world.tcp_pose().position), jaw_width_m=ctx.world.jaw_width(), sim_seconds=ctx.world.time - t0)
