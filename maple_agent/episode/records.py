"""The records of the episode log's JSON channels: one pydantic model a channel.

They are the log's contract. The recorder writes these models and nothing else,
``channels`` derives the JSON Schemas registered in the file from them, and ``reader``
parses every message with them, so no reader guesses what a writer called a field.
A change here is a new ``FORMAT_VERSION``; logs of format 1 are read by ``records_v1``.
"""

from __future__ import annotations

from typing import Any, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field

FORMAT_VERSION = 2


class Record(BaseModel):
    """Closed: a field the contract does not name is refused, on writing and on reading."""

    model_config = ConfigDict(extra="forbid")


class PoseRecord(Record):
    position: list[float] = Field(min_length=3, max_length=3)
    quat_wxyz: list[float] = Field(min_length=4, max_length=4)


class IntrinsicsRecord(Record):
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


class RecorderInfo(Record):
    """How the recorder encoded what it wrote; ``version`` is the log format's."""

    version: int
    rgb: str
    depth: str
    mask: str
    quality: str
    sim_state: str
    compression: str


class EpisodeMeta(Record):
    """What is needed to rebuild and judge the episode: seed, scene, plan, model hash, versions."""

    episode_id: str
    started_at: str
    recorder: RecorderInfo
    task: str | None = None
    seed: int | None = None
    scene: dict[str, Any] | None = None
    plan: dict[str, Any] | None = None
    checkpoint: str | None = None
    checkpoint_sha256: str | None = None
    versions: dict[str, Any] = Field(default_factory=dict)


class ToolAnnotations(Record):
    """What a tool may do, as the registry declares it (``skills.registry.Annotations``)."""

    reads_only: bool = False
    moves_robot: bool = False
    changes_world: bool = False

    @property
    def category(self) -> str:
        """Where the audit counts the tool's time: a tool that moves the robot is motion, one
        that reads only is perception (sensing and judging), anything else is other."""
        return "motion" if self.moves_robot else "perception" if self.reads_only else "other"


class ToolSchema(Record):
    """A tool's input (call) or output (result) JSON Schema, $ref-free, as first used, and its annotations."""

    tool: str
    direction: Literal["call", "result"]
    schema_: dict[str, Any] = Field(alias="schema")
    annotations: ToolAnnotations | None = None

    model_config = ConfigDict(extra="forbid", populate_by_name=True, serialize_by_alias=True)


class ToolCall(Record):
    """One tool call: its step, attempt, the step it derives from and its arguments."""

    step: int = Field(ge=0)
    tool: str
    attempt: int = Field(ge=1)
    parent: int | None
    args: dict[str, Any]


class ToolError(Record):
    """A typed error: machine-readable kind, message, what to try instead, what the failure found."""

    kind: str
    message: str
    hint: str | None = None
    details: dict[str, Any] | None = None


class ToolResult(Record):
    """One tool result: ok, the result or the typed error, and the call's duration."""

    step: int = Field(ge=0)
    tool: str
    ok: bool
    result: dict[str, Any]
    error: ToolError | None
    duration_s: float = Field(ge=0)


class ObservationRecord(Record):
    """An observation's handle and what is needed to rebuild its camera views."""

    observation_id: str
    index: int = Field(ge=0)
    step: int | None
    time: float
    cameras: list[str]
    poses: dict[str, PoseRecord]
    intrinsics: dict[str, IntrinsicsRecord]
    joint_positions: list[float]
    jaw_width: float


class Grasp2DRow(Record):
    """A ranked grasp rectangle in pixels (theta in rad) and its predicted quality."""

    rank: int | None = None
    u: float
    v: float
    theta: float
    width: float
    height: float
    quality: float


class Grasps(Record):
    """A mask's query, confidence and source with its ranked 2D grasps and their 6D lifts."""

    query: str | None = None
    confidence: float | None = None
    source: str | None = None
    ranked_2d: list[Grasp2DRow] = Field(default_factory=list)
    grasps_6d: list[dict[str, Any]] = Field(default_factory=list)


class PerceptionRecord(Record):
    """A predicted mask's handle, where it came from (camera, observation, query) and its grasps."""

    mask_id: str
    index: int = Field(ge=0)
    camera: str
    step: int | None
    observation_id: str | None
    query: str | None
    has_quality: bool
    grasps: Grasps


class JointState(Record):
    """Joint positions at a sim time (rad for hinges, m for slides)."""

    sim_time: float
    step: int | None
    joints: dict[str, float]


class SimStateRecord(Record):
    """The full MuJoCo state (mj_getState, mjSTATE_INTEGRATION) as little-endian float64, base64."""

    sim_time: float
    step: int | None
    spec: str
    size: int = Field(ge=0)
    dtype: Literal["<f8"]
    data: str = Field(json_schema_extra={"contentEncoding": "base64"})


# topic -> (schema name, record): the log's JSON channels
CHANNELS: dict[str, tuple[str, type[Record]]] = {
    "/episode/meta": ("maple_agent.EpisodeMeta", EpisodeMeta),
    "/tool/schema": ("maple_agent.ToolSchema", ToolSchema),
    "/tool/call": ("maple_agent.ToolCall", ToolCall),
    "/tool/result": ("maple_agent.ToolResult", ToolResult),
    "/episode/observation": ("maple_agent.Observation", ObservationRecord),
    "/perception/grasps": ("maple_agent.Grasps", PerceptionRecord),
    "/robot/joints": ("maple_agent.JointState", JointState),
    "/sim/state": ("maple_agent.SimState", SimStateRecord),
}


class RecordError(ValueError):
    """A message that does not parse as its channel's record; says why in the reader's words."""


class NotJson(RecordError):
    """A message that is not JSON at all (the schema check reports it)."""


def _why(error: pydantic.ValidationError) -> str:
    problems = []
    for item in error.errors()[:3]:
        where = ".".join(str(part) for part in item.get("loc", ()))
        if item.get("type") == "missing":
            problems.append(f"it has no {where!r}")
        elif item.get("type") == "model_type":
            problems.append("the record is not a JSON object")
        else:
            problems.append(f"its {where!r}: {item.get('msg')}" if where else str(item.get("msg")))
    more = f" (and {error.error_count() - 3} more)" if error.error_count() > 3 else ""
    return "; ".join(problems) + more


def parse(topic: str, data: bytes | str) -> Record:
    """The record of a message on ``topic`` (strict JSON types: no "3" for 3); ``RecordError`` when it is not one."""
    _, model = CHANNELS[topic]
    try:
        return model.model_validate_json(data, strict=True)
    except pydantic.ValidationError as error:
        if error.errors()[0].get("type") == "json_invalid":
            raise NotJson(str(error.errors()[0].get("msg"))) from None
        raise RecordError(_why(error)) from None


def build(model: type[Record], **fields: Any) -> Record:
    """A record for writing, from Python values (numpy scalars and tuples converted); ``RecordError`` when invalid."""
    try:
        return model.model_validate(fields)
    except pydantic.ValidationError as error:
        raise RecordError(f"{model.__name__}: {_why(error)}") from None
