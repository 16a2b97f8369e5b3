"""Perception tools: look, find what a query names, and propose grasps on it.

Pure perception underneath (``MapleDetector`` and ``lift_to_6dof`` see camera frames
only); these tools add the handles: an observation, a mask and each grasp candidate are
stored in the episode and returned as ``observation_id`` / ``mask_id`` / ``grasp_id``.
Ground truth is never read here.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from maple_agent.errors import MapleAgentError, NoGraspFound, TargetNotFound, ToolInputError
from maple_agent.perception.detector import Detection
from maple_agent.perception.ensemble import ensemble_detect
from maple_agent.perception.lift6d import lift_to_6dof
from maple_agent.perception.presence import require_present
from maple_agent.perception.proposals import Candidate
from maple_agent.perception.zero_shot import zero_shot_detect
from maple_agent.skills.registry import SkillContext, ToolInput, ToolOutput, skill
from maple_agent.skills.store import GraspRecord, MaskId, MaskRecord, ObservationId
from maple_agent.types import CameraView, Grasp2D, Grasp6D

Camera = Literal["overhead", "wrist"]
Query = Annotated[
    str,
    Field(min_length=1, max_length=300, pattern=r"\S",
          description="a referring expression, e.g. 'the red can on the left'"),
]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3, description="x, y, z in metres (world frame)")]
Quat = Annotated[list[float], Field(min_length=4, max_length=4, description="unit quaternion w, x, y, z")]
MIN_MASK_PIXELS = 12  # fewer pixels than this above 0.5 is "nothing found"
TABLE_Z = 0.0


# -- shared pieces --------------------------------------------------------------------------
def observation_for(ctx: SkillContext, observation_id: str | None, camera: str) -> tuple[str, CameraView]:
    """The named observation's view, or a fresh observation when none is named (stored and logged)."""
    if observation_id is None:
        observation_id = ctx.store.put_observation(ctx.world.observe((camera,)))
    return observation_id, ctx.store.view(observation_id, camera)


def mask_stats(view: CameraView, binary: np.ndarray) -> dict:
    vs, us = np.nonzero(binary)
    points = view.point_cloud()[binary]
    above = points[points[:, 2] > TABLE_Z + 0.003]
    use = above if len(above) >= 5 else points
    return {
        "area_px": int(binary.sum()),
        "bbox_px": [int(us.min()), int(vs.min()), int(us.max()), int(vs.max())],
        "centroid_px": [float(us.mean()), float(vs.mean())],
        "centroid": [float(v) for v in np.median(use, axis=0)],
        "top_z": float(np.percentile(use[:, 2], 95)),
    }


class MaskSummary(ToolOutput):
    area_px: int = Field(description="pixels of the view inside the mask")
    bbox_px: list[int] = Field(description="u_min, v_min, u_max, v_max")
    centroid_px: list[float] = Field(description="u, v of the mask's centre")
    centroid: list[float] = Field(description="median of the mask's 3D points, world frame (m)")
    top_z: float = Field(description="height of the mask's top surface (m, 95th percentile)")


class GraspPixels(ToolOutput):
    u: float
    v: float
    theta_deg: float = Field(description="jaw-closing direction in the image, counter-clockwise from +u")
    width_px: float
    height_px: float


class GraspCandidate(ToolOutput):
    """One grasp candidate: its handle, where it is, and how good perception thinks it is."""

    grasp_id: str
    rank: int = Field(description="0 = the network's best rectangle")
    score_2d: float = Field(description="grasp quality of the 2D rectangle")
    score_6d: float = Field(description="fraction of the rectangle's object points inside the closing volume")
    reachable: bool = Field(description="whether IK reaches the pre-grasp and the grasp (nothing moved)")
    position: list[float] = Field(description="TCP position at the grasp, world frame (m)")
    quat: list[float] = Field(description="TCP orientation w, x, y, z (z = approach, y = closing axis)")
    width_m: float = Field(description="jaw opening for the approach (m)")
    pixels: GraspPixels | None = None


class Unlifted(ToolOutput):
    rank: int
    reason: str


def candidate(ctx: SkillContext, grasp_id: str, record: GraspRecord) -> GraspCandidate:
    g = record.grasp
    pixels = None
    if record.grasp2d is not None:
        r = record.grasp2d
        pixels = GraspPixels(u=r.u, v=r.v, theta_deg=float(np.rad2deg(r.theta)), width_px=r.width, height_px=r.height)
    return GraspCandidate(
        grasp_id=grasp_id,
        rank=record.rank if record.rank is not None else 0,
        score_2d=float(record.grasp2d.quality) if record.grasp2d is not None else 0.0,
        score_6d=float(g.score),
        reachable=bool(ctx.motions.reachable(g)),
        position=[float(x) for x in g.pose.position],
        quat=[float(x) for x in g.pose.quat],
        width_m=float(g.width),
        pixels=pixels,
    )


def grasps_json(query: str | None, confidence: float, ranked: list[Grasp2D], lifted: list[GraspCandidate]) -> dict:
    """What the recorder logs on /perception/grasps: ranked 2D and their 6D lifts with scores."""
    return {
        "query": query,
        "confidence": confidence,
        "ranked_2d": [
            {"rank": i, "u": g.u, "v": g.v, "theta": g.theta, "width": g.width, "height": g.height,
             "quality": g.quality}
            for i, g in enumerate(ranked)
        ],
        "grasps_6d": [c.model_dump(mode="json") for c in lifted],
    }


# -- observe ---------------------------------------------------------------------------------
class ObserveInput(ToolInput):
    """Take RGB-D frames (and the arm's joint state) now."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {"examples": [{}, {"cameras": ["overhead"]}, {"cameras": ["overhead", "wrist"]}]}
    }
    cameras: list[Camera] = Field(default=["overhead"], min_length=1, max_length=2, description="cameras to read")


class ObserveOutput(ToolOutput):
    observation_id: str
    time_s: float = Field(description="simulation time of the frames")
    cameras: list[str]
    image_size: list[int] = Field(description="width, height in pixels")
    jaw_width_m: float
    joint_positions: list[float] = Field(description="the arm's 7 joint angles (rad)")


@skill(ObserveInput, ObserveOutput, "Take RGB-D frames from the cameras; returns an observation handle.",
       reads_only=True)
def observe(ctx: SkillContext, args: ObserveInput) -> ObserveOutput:
    cameras = tuple(dict.fromkeys(args.cameras))
    observation = ctx.world.observe(cameras)
    handle = ctx.store.put_observation(observation)
    first = observation.views[cameras[0]]
    return ObserveOutput(
        observation_id=handle,
        time_s=observation.time,
        cameras=list(cameras),
        image_size=[int(first.depth.shape[1]), int(first.depth.shape[0])],
        jaw_width_m=float(observation.jaw_width),
        joint_positions=[float(q) for q in observation.joint_positions],
    )


# -- segment_target ------------------------------------------------------------------------------
class SegmentInput(ToolInput):
    """Segment the object a referring expression names."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [
                {"query": "the red can"},
                {"query": "the leftmost block", "observation_id": "obs-demo-1"},
                {"query": "the blue box", "observation_id": "obs-demo-1", "camera": "overhead"},
            ]
        }
    }
    query: Query
    observation_id: ObservationId | None = Field(default=None,
                                                 description="observation to use; omitted: a fresh one is taken")
    camera: Camera = "overhead"


class SegmentOutput(ToolOutput):
    mask_id: str
    observation_id: str
    query: str
    confidence: float = Field(description="mean mask probability over the predicted region (0..1)")
    mask: MaskSummary


def _require_found(query: str, mask: np.ndarray, confidence: float) -> np.ndarray:
    binary = np.asarray(mask) > 0.5
    if binary.sum() < MIN_MASK_PIXELS:
        raise TargetNotFound(f"nothing in view matches {query!r} (mask of {int(binary.sum())} pixels, confidence "
                             f"{confidence:.2f})")
    return binary


@skill(SegmentInput, SegmentOutput, "Segment the object a query names (MapleGrasp mask); returns a mask handle.",
       reads_only=True)
def segment_target(ctx: SkillContext, args: SegmentInput) -> SegmentOutput:
    observation_id, view = observation_for(ctx, args.observation_id, args.camera)
    detection = ctx.detector.detect(view, args.query, k=1)
    binary = _require_found(args.query, detection.mask, detection.confidence)
    record = MaskRecord(observation_id, args.camera, detection.mask, float(detection.confidence), args.query,
                        detection.quality,
                        grasps_json(args.query, float(detection.confidence), [], []))
    mask_id = ctx.store.put_mask(record)
    return SegmentOutput(
        mask_id=mask_id,
        observation_id=observation_id,
        query=args.query,
        confidence=float(detection.confidence),
        mask=MaskSummary(**mask_stats(view, binary)),
    )


def present_candidates(ctx: SkillContext, view: CameraView, query: str) -> list[Candidate]:
    """The second source's candidates for ``query``, after its calibrated belief that the
    referent is here at all has passed the source's threshold (else ``not_found``, with what it saw)."""
    candidates = ctx.mask_source.propose(view, query)
    threshold = float(getattr(ctx.mask_source, "presence_threshold", 0.0))
    if not candidates:  # nothing stands on the table: whatever the threshold, the referent is not here
        require_present(query, 0.0, 1.0, [])
    require_present(query, candidates[0].score, threshold, [c.label for c in candidates])
    return candidates


# -- detect_grasp ------------------------------------------------------------------------------
class DetectGraspInput(ToolInput):
    """Ranked grasps on the object a referring expression names."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [
                {"query": "the red can"},
                {"query": "the small green ball", "observation_id": "obs-demo-1", "k": 3},
                {"query": "the mug behind the box", "observation_id": "obs-demo-2", "camera": "overhead", "k": 8},
            ]
        }
    }
    query: Query
    observation_id: ObservationId | None = Field(default=None,
                                                 description="observation to use; omitted: a fresh one is taken")
    camera: Camera = "overhead"
    k: int = Field(default=5, ge=1, le=20, description="how many ranked 2D grasps to lift")


class DetectGraspOutput(ToolOutput):
    observation_id: str
    mask_id: str
    query: str
    confidence: float = Field(description="mean mask probability over the predicted region (0..1)")
    presence: float | None = Field(default=None,
                                   description="the second source's calibrated probability that the query's "
                                                             "referent is here at all; below its threshold the call "
                                                             "fails as not_found")
    mask: MaskSummary
    grasps: list[GraspCandidate] = Field(description="lifted 6-DoF grasps, reachable first, then by 2D rank")
    unlifted: list[Unlifted] = Field(description="2D grasps no collision-free 6-DoF grasp was found for")


def lift_and_store(ctx: SkillContext, view: CameraView, observation_id: str, camera: str, detection: Detection,
                   source: str = "maplegrasp", presence: float | None = None) -> DetectGraspOutput:
    """Store a detection's mask, lift every ranked rectangle, store the lifts; the shared core
    of ``detect_grasp``, ``ensemble_masks`` and ``zero_shot_grasp`` (``source`` says whose mask)."""
    query = detection.query
    binary = _require_found(query, detection.mask, detection.confidence)
    lifted: list[tuple[int, Grasp2D, Grasp6D]] = []
    unlifted: list[Unlifted] = []
    for rank, g2 in enumerate(detection.grasps):
        try:
            lifted.append((rank, g2, lift_to_6dof(view, g2, detection.mask)))
        except MapleAgentError as error:
            unlifted.append(Unlifted(rank=rank, reason=f"{error.kind}: {error.message}"))
    confidence = float(detection.confidence)
    # The recorder logs a mask with its grasps, so the mask's handle is reserved first, the
    # grasps are stored under it, and the mask is stored last, with their handles.
    mask_id = ctx.store.reserve("mask")
    candidates = []
    for rank, g2, g6 in lifted:
        record = GraspRecord(g6, observation_id, mask_id, camera, g2, rank, source)
        candidates.append(candidate(ctx, ctx.store.put_grasp(record), record))
    candidates.sort(key=lambda c: (not c.reachable, c.rank))
    json_grasps = {**grasps_json(query, confidence, detection.grasps, candidates), "source": source}
    ctx.store.fill(mask_id,
                   MaskRecord(observation_id, camera, detection.mask, confidence, query, detection.quality, json_grasps,
                              source))
    if not candidates:
        reasons = ("; ".join(f"#{u.rank}: {u.reason}" for u in unlifted[:3])
                   or "the network proposed no rectangle on the mask")
        reasons += f" (and {len(unlifted) - 3} more)" if len(unlifted) > 3 else ""
        raise NoGraspFound(f"found {query!r} (confidence {confidence:.2f}) but no grasp could be lifted: {reasons}")
    return DetectGraspOutput(
        observation_id=observation_id,
        mask_id=mask_id,
        query=query,
        confidence=confidence,
        presence=presence,
        mask=MaskSummary(**mask_stats(view, binary)),
        grasps=candidates,
        unlifted=unlifted,
    )


@skill(
    DetectGraspInput,
    DetectGraspOutput,
    "Find the object a query names and propose ranked grasps on it (MapleGrasp), each lifted to 6-DoF as a grasp "
    "handle.",
    reads_only=True,
)
def detect_grasp(ctx: SkillContext, args: DetectGraspInput) -> DetectGraspOutput:
    observation_id, view = observation_for(ctx, args.observation_id, args.camera)
    presence = present_candidates(ctx, view, args.query)[0].score
    return lift_and_store(ctx, view, observation_id, args.camera, ctx.detector.detect(view, args.query, k=args.k),
                          presence=presence)


# -- grasp_6dof ----------------------------------------------------------------------------------
class Grasp6DofInput(ToolInput):
    """Lift a 4-DoF image grasp (rectangle) to a 6-DoF grasp on the observation's point cloud."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [
                {"observation_id": "obs-demo-1", "u": 160, "v": 120, "theta_deg": 0, "width_px": 30},
                {"observation_id": "obs-demo-1", "u": 201.5, "v": 88, "theta_deg": -35, "width_px": 24, "height_px": 8,
                 "mask_id": "mask-demo-2"},
            ]
        }
    }
    observation_id: ObservationId
    u: float = Field(ge=0, le=4096, description="rectangle centre, pixels right")
    v: float = Field(ge=0, le=4096, description="rectangle centre, pixels down")
    theta_deg: float = Field(ge=-90, le=90, description="jaw-closing direction, counter-clockwise from +u")
    width_px: float = Field(gt=0, le=1000, description="jaw opening in pixels")
    height_px: float = Field(default=10.0, gt=0, le=500, description="finger width in pixels")
    mask_id: MaskId | None = Field(default=None,
                                   description="keep only points inside this mask of the same observation")
    camera: Camera = "overhead"


class Grasp6DofOutput(ToolOutput):
    grasp: GraspCandidate


@skill(Grasp6DofInput, Grasp6DofOutput,
       "Lift a 2D grasp rectangle to a collision-free 6-DoF grasp; returns a grasp handle.", reads_only=True)
def grasp_6dof(ctx: SkillContext, args: Grasp6DofInput) -> Grasp6DofOutput:
    view = ctx.store.view(args.observation_id, args.camera)
    mask = None
    if args.mask_id is not None:
        record = ctx.store.mask(args.mask_id)
        if record.observation_id != args.observation_id or record.camera != args.camera:
            raise ToolInputError(
                f"field 'mask_id': {args.mask_id} was made from {record.observation_id}/{record.camera}, "
                f"not from {args.observation_id}/{args.camera}"
            )
        mask = record.mask
    height, width = view.depth.shape
    if args.u > width - 1 or args.v > height - 1:
        raise ToolInputError(f"field 'u'/'v': ({args.u}, {args.v}) lies outside the {width}x{height} image")
    g2 = Grasp2D(args.u, args.v, float(np.deg2rad(args.theta_deg)), args.width_px, args.height_px, 1.0)
    g6 = lift_to_6dof(view, g2, mask)
    record = GraspRecord(g6, args.observation_id, args.mask_id, args.camera, g2, 0, "grasp_6dof")
    return Grasp6DofOutput(grasp=candidate(ctx, ctx.store.put_grasp(record), record))


# -- ensemble_masks ------------------------------------------------------------------------------
class EnsembleInput(ToolInput):
    """Ensemble MapleGrasp's mask with a second mask source when its confidence is low."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {
            "examples": [
                {"query": "the teal mug"},
                {"query": "the crimson ball", "observation_id": "obs-demo-1", "mask_id": "mask-demo-2"},
            ]
        }
    }
    query: Query
    observation_id: ObservationId | None = Field(default=None,
                                                 description="observation to use; omitted: a fresh one is taken")
    mask_id: MaskId | None = Field(default=None, description="MapleGrasp's mask to compare against; omitted: computed")
    camera: Camera = "overhead"
    k: int = Field(default=5, ge=1, le=20, description="how many ranked 2D grasps to lift")
    force: bool = Field(default=False, description="pool the second source's mask even when MapleGrasp is confident "
                                                   "(the retry ladder's fallback does, after MapleGrasp's grasps "
                                                   "failed)")


class EnsembleOutput(DetectGraspOutput):
    ensembled: bool = Field(description="whether the second source's mask was pooled (else the network's own)")
    reason: str = Field(description="why, by the rule: the confidence against τ, the chosen candidate's overlap")
    threshold: float = Field(description="τ: below this network confidence the second source's mask is pooled")
    geometric_grasps: bool = Field(description="whether the grasps came from the mask's geometry (else from the "
                                               "network's grasp heads)")
    grasp_reason: str = Field(description="why, by the rule: the best grasp's quality against τ_q, names the network "
                                          "never learnt, "
                                          "or the type the mask looks like")
    grasp_threshold: float = Field(description="τ_q: below this best-grasp quality the grasps come from the mask's "
                                               "geometry")
    geometric_types: list[str] = Field(description="the types a mask may look like for its grasps to come from its "
                                                   "geometry "
                                                   "(the sweep's table: where geometry beat the network's grasp heads)")
    mask_source: str = Field(description="the second mask source's name")
    candidate_score: float | None = Field(default=None, description="the source's score of the pooled candidate")
    candidate_label: str | None = Field(default=None,
                                        description="what the source calls the pooled candidate, e.g. 'red can'")


@skill(
    EnsembleInput,
    EnsembleOutput,
    "Find the object a query names by MapleGrasp and, when its mask confidence is low (or force), pool the "
    "best-overlapping "
    "mask of a second, open-vocabulary source (its best one when the query has words MapleGrasp never learnt, such as "
    "'crimson' or an unseen object's name); propose ranked grasps on it, from MapleGrasp's heads, or from the mask's "
    "geometry when their quality is low, the query names a thing MapleGrasp never learnt, or the mask looks like a "
    "type whose "
    "grasps geometry gets right more often (a bottle, a flask); each lifted to 6-DoF as a grasp handle.",
    reads_only=True,
)
def ensemble_masks(ctx: SkillContext, args: EnsembleInput) -> EnsembleOutput:
    observation_id, view = observation_for(ctx, args.observation_id, args.camera)
    network = None
    if args.mask_id is not None:
        record = ctx.store.mask(args.mask_id)
        if record.observation_id != observation_id or record.camera != args.camera:
            raise ToolInputError(f"field 'mask_id': {args.mask_id} was made from "
                                 f"{record.observation_id}/{record.camera}, "
                                 f"not from {observation_id}/{args.camera}")
        if record.source != "maplegrasp":
            raise ToolInputError(f"field 'mask_id': {args.mask_id} came from the {record.source} source, not from "
                                 "MapleGrasp",
                                 hint="give the mask_id of a detect_grasp or segment_target result")
        network = Detection(args.query, record.mask, record.confidence, record.quality if record.quality is not None
                            else np.zeros_like(record.mask), [])
    config = ctx.ensemble
    candidates = present_candidates(ctx, view, args.query)
    detection, choice = ensemble_detect(ctx.detector, ctx.mask_source, view, args.query, config, k=args.k,
                                        force=args.force, network=network, candidates=candidates)
    ctx.log("info", f"ensemble_masks {args.query!r}: {choice.reason}; {choice.grasp_reason}")
    found = lift_and_store(ctx, view, observation_id, args.camera, detection,
                           ctx.mask_source.name if choice.mask is not None else "maplegrasp",
                           presence=candidates[0].score)
    return EnsembleOutput(
        **found.model_dump(),
        ensembled=choice.mask is not None,
        reason=choice.reason,
        threshold=config.threshold,
        geometric_grasps=choice.geometric,
        grasp_reason=choice.grasp_reason,
        grasp_threshold=config.grasp_threshold,
        geometric_types=list(config.geometric_types),
        mask_source=ctx.mask_source.name,
        candidate_score=choice.candidate.score if choice.candidate is not None else None,
        candidate_label=choice.candidate.label if choice.candidate is not None else None,
    )


# -- zero_shot_grasp ---------------------------------------------------------------------------
class ZeroShotInput(ToolInput):
    """The zero-shot baseline: the second mask source's best region and a grasp from its geometry."""

    model_config = ToolInput.model_config | {
        "json_schema_extra": {"examples": [{"query": "the navy cup"},
                                           {"query": "the leftmost box", "observation_id": "obs-demo-1", "k": 2}]}
    }
    query: Query
    observation_id: ObservationId | None = Field(default=None,
                                                 description="observation to use; omitted: a fresh one is taken")
    camera: Camera = "overhead"
    k: int = Field(default=4, ge=1, le=4, description="how many geometric 2D grasps to lift")


@skill(
    ZeroShotInput,
    DetectGraspOutput,
    "Zero-shot baseline, nothing learned: the second mask source's best region for the query and grasps across its "
    "narrow axis, as wide as its section where the fingers close (a bottle by its neck), each lifted to 6-DoF as a "
    "grasp handle.",
    reads_only=True,
)
def zero_shot_grasp(ctx: SkillContext, args: ZeroShotInput) -> DetectGraspOutput:
    observation_id, view = observation_for(ctx, args.observation_id, args.camera)
    candidates = present_candidates(ctx, view, args.query)
    detection = zero_shot_detect(ctx.mask_source, view, args.query, k=args.k, candidates=candidates)
    return lift_and_store(ctx, view, observation_id, args.camera, detection, ctx.mask_source.name,
                          presence=candidates[0].score)
