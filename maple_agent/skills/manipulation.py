"""Manipulation tools: grasp a candidate, lift, check the hold, place, put back, open, go home.

``verify_grasp`` judges the hold only from what a real robot senses: the jaw width after
closing and now (not shut on nothing), whether each finger touches something and how
hard, and a fresh look from the overhead camera (the target gone from where it stood).
The same look says *what* was taken: the pixels at the grasp that vanished between the
grasp's observation and now, measured on the earlier image (colour, footprint, height)
and checked against the query that made the grasp (``perception.referent_check``); a
hold on something else is ``wrong_object``, and ``put_back`` returns it where it stood.
It never reads ground truth: which body a finger touches is reduced to a boolean.
"""

from __future__ import annotations

from typing import Annotated

import cv2
import numpy as np
from pydantic import Field, model_validator

from maple_agent.errors import GraspFailed, StateError, Timeout, ToolInputError, WrongObject
from maple_agent.perception.proposals import describe_region, table_heights
from maple_agent.perception.referent_check import check_referent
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
PUT_BACK_CLEARANCE = 0.005  # m above the grasp's own TCP height: where put_back lets go
PLACE_XY_TOLERANCE = 0.01  # m: a release this close to the planned point is at it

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
    return HandOutput(tcp_position=_vec(ctx.world.tcp_pose().position), jaw_width_m=ctx.world.jaw_width(),
                      sim_seconds=ctx.world.time - t0)


# -- verify_grasp ----------------------------------------------------------------------------------
class VerifyGraspInput(ToolInput):
    """Judge whether the hand holds the target, from the jaw, the fingers and a fresh camera look."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [{}, {"grasp_id": "grasp-demo-3"},
                         {"grasp_id": "grasp-demo-3", "look": False, "require_held": False}]
        }
    }
    grasp_id: GraspId | None = Field(default=None, description="the grasp executed; omitted: the last one that closed")
    look: bool = Field(default=True, description="take a fresh overhead look at where the target stood")
    require_held: bool = Field(default=True,
                               description="fail with grasp_failed when not held (false: report held=false)")
    query: Query | None = Field(default=None, description="check what is held against this query "
                                                          "(omitted: the query of the detection that made the grasp)")


class LookResult(ToolOutput):
    observation_id: str | None = None
    still_there_fraction: float | None = Field(default=None,
                                               description="share of the target's pixels that still show it")
    target_gone: bool | None = None
    taken_pixels: int | None = Field(default=None,
                                     description="pixels at the grasp that vanished since the grasp's observation")
    skipped: str | None = Field(default=None, description="why no look was taken")


class ReferentResult(ToolOutput):
    """What the hand took, read from where it stood, against what the query asked for."""

    query: str | None = Field(default=None, description="the query checked against")
    matches: bool | None = Field(default=None, description="what was taken fits the query's words (null: not checked)")
    confidence: float | None = Field(default=None, description="confidence in the verdict, 0..1")
    saw: str | None = Field(default=None, description="what was taken looked like, e.g. 'a black tin-like object'")
    asked: str | None = Field(default=None, description="the query's target words read, e.g. 'red can'")
    checked: list[str] = Field(default_factory=list, description="the words checked, e.g. 'colour red', 'noun can'")
    not_checkable: list[str] = Field(default_factory=list,
                                     description="words that cannot be checked after the pick (relations, sizes)")
    reasons: list[str] = Field(default_factory=list, description="why it does not match (empty when it does)")
    measured: dict[str, float | str] = Field(default_factory=dict,
                                             description="the numbers the verdict rests on (ΔE, posteriors)")
    skipped: str | None = Field(default=None, description="why no check was made")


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
    referent: ReferentResult = Field(description="what was taken against what the query named")
    reasons: list[str] = Field(description="why the hold was judged failed (empty when held)")


def _object_at_grasp(record, view, heights: np.ndarray) -> np.ndarray | None:
    """The connected above-table region under the grasp centre in the grasp's observation
    (objects stand apart on the table, so each is one region); None when no object's
    pixel lies within ``GRASP_PIXEL_RADIUS`` of it."""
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
    return labels == labels[rows[nearest], cols[nearest]] if near else None


def _grasped_region(ctx: SkillContext, record, view, heights: np.ndarray) -> np.ndarray | None:
    """The target's pixels at the grasp, in the grasp's observation.

    With a target mask, the target is the mask's part in the region under the grasp
    centre (a mask that bleeds onto neighbours must not count them as "still there");
    when the grasp is not on the mask at all, it is the whole mask (the hand took
    something else, and the target still stands). Without a mask, it is the region under
    the grasp.
    """
    region = _object_at_grasp(record, view, heights)
    if record.mask_id is None:
        return region
    target = ctx.store.mask(record.mask_id).binary & (heights > 0.005)
    if region is not None and (region & target).sum() >= MIN_LOOK_PIXELS:
        return region & target
    return target


def _look(ctx: SkillContext, grasp_id: str | None) -> tuple[LookResult, np.ndarray | None]:
    """The fresh look, and the pixels of the grasp's observation that the hand took: the
    object under the grasp (or, off every object, the target mask) where the look differs."""
    if grasp_id is None:
        return LookResult(skipped="no grasp to compare with"), None
    record = ctx.store.grasp(grasp_id)
    if record.observation_id is None:
        return LookResult(skipped="the grasp has no observation to compare with"), None
    if record.camera != "overhead":
        return LookResult(skipped=f"the grasp was seen by the moving {record.camera!r} camera"), None
    raised = ctx.world.tcp_pose().position[2] - record.grasp.pose.position[2]
    if raised < LOOK_MIN_LIFT:
        return LookResult(skipped=f"the hand is only {raised * 100:.1f} cm above the grasp; lift first so the camera "
                                  "can tell"), None
    before = ctx.store.view(record.observation_id, record.camera)
    heights_before = before.point_cloud()[..., 2]
    region = _grasped_region(ctx, record, before, heights_before)
    if region is None or region.sum() < MIN_LOOK_PIXELS:
        found = 0 if region is None else int(region.sum())
        return LookResult(skipped=f"only {found} pixels of an object at the grasp to compare"), None
    observation_id = ctx.store.put_observation(ctx.world.observe((record.camera,)))
    now = ctx.store.view(observation_id, record.camera)
    heights_now = now.point_cloud()[..., 2]
    changed = ~(np.abs(heights_now - heights_before) < STILL_TOLERANCE) & np.isfinite(heights_before)
    still = float(np.mean(~changed[region]))
    at_grasp = _object_at_grasp(record, before, heights_before)
    if at_grasp is None and record.mask_id is not None:
        at_grasp = ctx.store.mask(record.mask_id).binary & (heights_before > 0.005)
    # taken: what changed, and what stood too low to tell from the table once bare (a mug's floor)
    taken = None if at_grasp is None else at_grasp & (changed | (heights_before < STILL_TOLERANCE))
    look = LookResult(observation_id=observation_id, still_there_fraction=still, target_gone=still < GONE_FRACTION,
                      taken_pixels=None if taken is None else int(taken.sum()))
    return look, taken


def _query_of(ctx: SkillContext, grasp_id: str) -> str | None:
    record = ctx.store.grasp(grasp_id)
    return None if record.mask_id is None else ctx.store.mask(record.mask_id).query


def _check_taken(ctx: SkillContext, grasp_id: str, taken: np.ndarray | None, query: str | None) -> ReferentResult:
    """Measure the taken pixels on the grasp's observation and check them against the query."""
    if query is None:
        return ReferentResult(skipped="no query to check against (the grasp came from outside the detection tools)")
    if taken is None or taken.sum() < MIN_LOOK_PIXELS:
        found = 0 if taken is None else int(taken.sum())
        return ReferentResult(query=query,
                              skipped=f"only {found} pixels at the grasp changed since its observation: nothing to "
                                      "read")
    record = ctx.store.grasp(grasp_id)
    before = ctx.store.view(record.observation_id, record.camera)
    heights = table_heights(before)
    taken = taken & (np.nan_to_num(heights, nan=-1.0) > 0.0)
    if taken.sum() < MIN_LOOK_PIXELS:
        return ReferentResult(query=query,
                              skipped=f"only {int(taken.sum())} of the changed pixels stood above the table")
    verdict = check_referent(query, describe_region(before, taken, heights, before.point_cloud()))
    measured = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in verdict.evidence.items()
                if not isinstance(v, float) or np.isfinite(v)}
    return ReferentResult(query=query, matches=verdict.matches, confidence=verdict.confidence, saw=verdict.saw,
                          asked=verdict.asked, checked=verdict.checked, not_checkable=verdict.skipped,
                          reasons=verdict.reasons, measured=measured)


@skill(
    VerifyGraspInput,
    VerifyGraspOutput,
    "Judge the hold from jaw width, finger contacts and a fresh look (target gone from where it stood), and check that "
    "what "
    "was taken fits the query (colour, shape); fails with grasp_failed, or wrong_object; lift first.",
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
    look, taken = _look(ctx, grasp_id) if args.look else (LookResult(skipped="look=false"), None)
    reasons = []
    if at_close is None:
        reasons.append(f"the hand did not close on {grasp_id} (or opened since)")
    elif at_close < MIN_HELD_WIDTH:
        reasons.append(f"the jaw shut on nothing at closing ({at_close * 1000:.1f} mm)")
    if now < MIN_HELD_WIDTH:
        reasons.append(f"the jaw is shut now ({now * 1000:.1f} mm): the object slipped out")
    if not (left and right):
        reasons.append(f"finger contact left={left} right={right}")
    query = args.query or _query_of(ctx, grasp_id)
    if reasons:  # the hand holds nothing: there is no "what" to check
        referent = ReferentResult(query=query, skipped="the hand does not hold anything")
    elif look.skipped:
        referent = ReferentResult(query=query, skipped=f"no look: {look.skipped}")
    else:
        referent = _check_taken(ctx, grasp_id, taken, query)
    if look.target_gone is False:
        reasons.append(f"the target still stands where it was ({look.still_there_fraction:.0%} of its pixels "
                       "unchanged)")
    if referent.matches is False:
        reasons.append(f"it took {referent.saw}, but the query asked for the {referent.asked}: "
                       + "; ".join(referent.reasons))
    held = not reasons
    if not held and args.require_held:
        if referent.matches is False:
            raise WrongObject(f"{grasp_id} holds the wrong object: " + "; ".join(reasons),
                              details={"grasp_id": grasp_id, "held": referent.saw, "asked": query,
                                       "reasons": referent.reasons})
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
        referent=referent,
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
    on_query: Query | None = Field(default=None,
                                   description="put it on top of the object this query names (a fresh look)")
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


class PlaceCheck(ToolOutput):
    """Whether the object was let go where it was asked to go, by what the hand sensed."""

    verified: bool = Field(description="held until the release point, let go there, and not carried away")
    held_at_release: bool = Field(description="the jaw still held something (open, both fingers in contact) before "
                                              "opening")
    touched_down: bool = Field(description="the object met the surface before the planned release height")
    release_error_m: float = Field(description="distance on the table between the planned release point and where the "
                                               "hand opened")
    height_above_release_m: float = Field(description="how far above the planned release the hand opened")
    released: bool = Field(description="after retreating, no finger touches anything")
    reasons: list[str] = Field(default_factory=list, description="why it is not verified (empty when it is)")


class PlaceOutput(ToolOutput):
    surface_point: list[float] = Field(description="where the object's base was put (m)")
    tcp_release: list[float] = Field(description="TCP position when the hand opened (m)")
    mask_id: str | None = None
    observation_id: str | None = None
    jaw_width_m: float
    sim_seconds: float
    placed: PlaceCheck = Field(description="whether it was put where asked, by what the hand sensed")


def _on_table(point: np.ndarray) -> None:
    lo = np.array(TABLE_CENTER[:2]) - TABLE_HALF[:2]
    hi = np.array(TABLE_CENTER[:2]) + TABLE_HALF[:2]
    if np.any(point[:2] < lo) or np.any(point[:2] > hi) or point[2] < 0.0 or point[2] > 0.4:
        raise ToolInputError(
            f"field 'position': {point.round(3).tolist()} is not on the table (x {lo[0]:.2f}..{hi[0]:.2f}, "
            f"y {lo[1]:.2f}..{hi[1]:.2f}, z 0..0.4 m)"
        )


def _put_down(ctx: SkillContext, release: np.ndarray) -> PlaceCheck:
    """Carry over ``release``, lower until there or until the object touches down, open, back off.

    ``Motions.place`` with one change: when the held object meets the surface before the
    TCP reaches the planned release (it sits lower in the hand than at the grasp), the
    lowering stalls a little short; that is a touchdown, and the hand opens there. What
    the hand sensed on the way says whether the object was put there (``PlaceCheck``):
    still held when the hand arrived, opened at the point, and not carried off after.
    """
    motions, world = ctx.motions, ctx.world
    tcp = world.tcp_pose()
    objects = set(world.object_bodies)
    above = Pose(np.array([release[0], release[1], max(tcp.position[2], release[2] + 0.12)]), tcp.quat)
    target = Pose(np.asarray(release, float), tcp.quat)
    motions.check_reachable(target)
    motions.move_to(above, name="carry", allowed=objects)
    touched = False
    try:
        motions.move_to(target, name="lower", speed=motions.settings.approach_speed, allowed=objects)
    except Timeout:
        now = world.tcp_pose().position
        short = float(now[2] - release[2])
        if not (0.0 <= short <= TOUCHDOWN_MARGIN and np.linalg.norm(now[:2] - release[:2]) < 0.01):
            raise
        touched = True
        ctx.log("info", f"place: touched down {short * 1000:.0f} mm above the planned release; releasing there")
    at_release = world.tcp_pose().position
    left, right = _contacts(world)
    jaw = world.jaw_width()
    held = jaw >= MIN_HELD_WIDTH and left and right
    motions.set_jaw(world.robot.max_width)
    motions.move_to(above, name="retreat", allowed=objects)
    after = _contacts(world)
    error_xy = float(np.linalg.norm(at_release[:2] - release[:2]))
    height = float(at_release[2] - release[2])
    reasons = []
    if not held:
        reasons.append(f"the hand held nothing when it reached the release point (jaw {jaw * 1000:.0f} mm, "
                       f"contacts left={left} right={right}): the object was dropped on the way")
    if error_xy > PLACE_XY_TOLERANCE:
        reasons.append(f"the hand opened {error_xy * 100:.1f} cm from the planned point")
    if not -0.005 <= height <= TOUCHDOWN_MARGIN:
        reasons.append(f"the hand opened {height * 100:.1f} cm above the planned release")
    if any(after):
        reasons.append("a finger still touches something after letting go: the object may have come along")
    return PlaceCheck(verified=not reasons, held_at_release=bool(held), touched_down=touched, release_error_m=error_xy,
                      height_above_release_m=height, released=not any(after), reasons=reasons)


@skill(PlaceInput, PlaceOutput,
       "Put the held object down at a point or on an object named by a mask or a query, then open.",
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
    placed = _put_down(ctx, release)
    ctx.store.held = None
    return PlaceOutput(
        surface_point=_vec(surface),
        tcp_release=_vec(release),
        mask_id=mask_id,
        observation_id=observation_id,
        jaw_width_m=ctx.world.jaw_width(),
        sim_seconds=ctx.world.time - t0,
        placed=placed,
    )


# -- put_back -----------------------------------------------------------------------------------------
class PutBackInput(ToolInput):
    """Put the held object back where it was grasped from (a wrong pick undone), then open."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{}]}}


class PutBackOutput(ToolOutput):
    put_down: bool = Field(description="something was in the hand and was put down (false: the hand was empty and just "
                                       "opened)")
    grasp_id: str | None = Field(default=None, description="the grasp whose object was put back")
    tcp_release: list[float] | None = Field(default=None, description="TCP position when the hand opened (m)")
    placed: PlaceCheck | None = None
    jaw_width_m: float
    sim_seconds: float
    note: str


@skill(PutBackInput, PutBackOutput,
       "Put what the hand holds back where its grasp took it from (undo a wrong pick), then open; an empty hand just "
       "opens.",
       moves_robot=True, changes_world=True)
def put_back(ctx: SkillContext, args: PutBackInput) -> PutBackOutput:
    held, world = ctx.store.held, ctx.world
    t0 = world.time
    left, right = _contacts(world)
    if held is None or world.jaw_width() < MIN_HELD_WIDTH or not (left or right):
        ctx.motions.set_jaw(world.robot.max_width)
        ctx.store.held = None
        why = "the hand had closed on nothing" if held is None else "the hand holds nothing now"
        return PutBackOutput(put_down=False, jaw_width_m=world.jaw_width(), sim_seconds=world.time - t0,
                             note=f"{why}; opened it")
    grasp = ctx.store.grasp(held.grasp_id).grasp
    # the TCP where it closed on the object
    release = np.asarray(grasp.pose.position, float) + [0.0, 0.0, PUT_BACK_CLEARANCE]
    placed = _put_down(ctx, release)
    ctx.store.held = None
    return PutBackOutput(put_down=True, grasp_id=held.grasp_id, tcp_release=_vec(release), placed=placed,
                         jaw_width_m=world.jaw_width(), sim_seconds=world.time - t0,
                         note=f"put back where {held.grasp_id} took it from"
                         + ("" if placed.verified else ": " + "; ".join(placed.reasons)))


# -- open_gripper, move_home ---------------------------------------------------------------------------
class OpenGripperInput(ToolInput):
    """Open the jaw (releases whatever it holds)."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{}, {"width_m": 0.05}]}}
    width_m: float = Field(default=0.08, ge=0.0, le=0.08, description="jaw opening to reach (m)")


class OpenGripperOutput(ToolOutput):
    jaw_width_m: float


@skill(OpenGripperInput, OpenGripperOutput, "Open the jaw to width_m, releasing whatever it holds.", moves_robot=True,
       changes_world=True)
def open_gripper(ctx: SkillContext, args: OpenGripperInput) -> OpenGripperOutput:
    width = min(args.width_m, ctx.world.robot.max_width)
    reached = ctx.motions.set_jaw(width)
    ctx.store.held = None
    return OpenGripperOutput(jaw_width_m=float(reached))


class MoveHomeInput(ToolInput):
    """Move the arm to its home configuration, out of the overhead camera's view."""

    model_config = ToolInput.model_config | {"json_schema_extra": {"examples": [{}]}}


@skill(MoveHomeInput, HandOutput, "Move the arm home, out of the overhead camera's view.", moves_robot=True,
       changes_world=True)
def move_home(ctx: SkillContext, args: MoveHomeInput) -> HandOutput:
    t0 = ctx.world.time
    ctx.motions.home()
    return HandOutput(tcp_position=_vec(ctx.world.tcp_pose().position), jaw_width_m=ctx.world.jaw_width(),
                      sim_seconds=ctx.world.time - t0)
