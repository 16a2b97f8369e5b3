"""An episode log read back: typed steps, log lines, observations, masks and sim states,
and the ``Episode`` that holds them and decodes its images on demand.

``reader.read_episode`` builds it; checks, report, export and replay read it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from maple_agent.episode import records_v1
from maple_agent.episode.mcap_scan import McapContents, ScanReport
from maple_agent.episode.protobuf import decode_protobuf, raw_image_array
from maple_agent.episode.records import FORMAT_VERSION, Grasps, ToolAnnotations
from maple_agent.errors import ToolInputError
from maple_agent.types import CameraIntrinsics, CameraView, Grasp2D, Observation, Pose

RESULT_KEYS = ("observation_id", "mask_id", "grasp_id", "object_id", "success", "holding")


@dataclass(frozen=True)
class Step:
    """One tool call and what came of it. ``ok`` is None while the step has no result."""

    step: int
    tool: str
    attempt: int
    parent: int | None
    args: dict
    ok: bool | None
    result: dict | None
    error: dict | None
    duration_s: float | None
    called_at: float  # unix seconds (the call's log time)
    finished_at: float | None
    category: str = "other"  # perception, motion or other: from the tool's logged annotations

    @property
    def finished(self) -> bool:
        return self.ok is not None

    @property
    def key(self) -> str:
        """The result in a few words: its handle, or the error's kind."""
        if not self.finished:
            return "(no result: in flight when the log ended)"
        if not self.ok:
            return f"error {self.error.get('kind', '?')}" if self.error else "failed"
        result = {k: v for k, v in (self.result or {}).items() if k != "ok"}
        for name in RESULT_KEYS:
            if name in result:
                return f"{name}={_short(result[name])}"
        for name, value in result.items():
            if isinstance(value, list):
                return f"{name}: {len(value)}"
            return f"{name}={_short(value)}"
        return "ok"


@dataclass(frozen=True)
class LogLine:
    time: float
    level: str
    message: str
    name: str
    file: str
    line: int


@dataclass(frozen=True)
class ObservationRecord:
    observation_id: str
    index: int
    step: int | None
    time: float  # sim time
    cameras: tuple[str, ...]
    poses: dict
    intrinsics: dict
    joint_positions: tuple[float, ...]
    jaw_width: float
    log_time: int


@dataclass(frozen=True)
class PerceptionRecord:
    mask_id: str
    index: int
    camera: str
    step: int | None
    observation_id: str | None
    query: str | None
    has_quality: bool
    grasps: Grasps
    log_time: int


@dataclass(frozen=True)
class SimState:
    sim_time: float
    step: int | None
    spec: str
    state: np.ndarray
    log_time: int


def _short(value: Any, limit: int = 40) -> str:
    text = value if isinstance(value, str) else json.dumps(value, default=str)
    return text if len(text) <= limit else text[: limit - 1] + "…"


@dataclass
class Episode:
    """An episode log read back. Images are decoded on demand (``view``, ``mask``)."""

    path: Path
    meta: dict
    steps: list[Step]
    logs: list[LogLine]
    observations: list[ObservationRecord]
    perceptions: list[PerceptionRecord]
    sim_states: list[SimState]
    joint_states: list[dict]
    tool_schemas: dict[tuple[str, str], dict]
    contents: McapContents
    tool_annotations: dict[str, ToolAnnotations] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    orphan_results: list[int] = field(default_factory=list)
    duplicate_steps: list[int] = field(default_factory=list)
    malformed: list[str] = field(default_factory=list)  # records left out, and why
    _raw: dict = field(default_factory=dict, repr=False)

    # -- identity and outcome ---------------------------------------------------------------
    @property
    def scan(self) -> ScanReport:
        return self.contents.report

    @property
    def episode_id(self) -> str:
        return str(self.meta.get("episode_id") or self.path.stem)

    @property
    def started_at(self) -> datetime:
        text = self.meta.get("started_at")
        if isinstance(text, str):
            try:
                return datetime.fromisoformat(text)
            except ValueError:
                pass
        first = self.scan.message_start_ns or 0
        return datetime.fromtimestamp(first / 1e9, timezone.utc)

    @property
    def duration_s(self) -> float:
        r = self.scan
        return 0.0 if r.message_start_ns is None else (r.message_end_ns - r.message_start_ns) / 1e9

    @property
    def task(self) -> str | None:
        for key in ("task", "instruction", "goal"):
            if isinstance(self.meta.get(key), str):
                return self.meta[key]
        plan = self.meta.get("plan") if isinstance(self.meta.get("plan"), dict) else {}
        for key in ("task", "instruction", "goal", "description", "name"):
            if isinstance(plan.get(key), str):
                return plan[key]
        for step in self.steps:
            for key in ("query", "expression", "instruction", "text", "target"):
                if isinstance(step.args.get(key), str):
                    return step.args[key]
        return None

    @property
    def success(self) -> bool | None:
        """The last ``verify_grasp``'s verdict (its output's ``held``); without one, whether the last step succeeded."""
        if not self.steps:
            return None
        verifies = [s for s in self.steps if s.tool == "verify_grasp"]
        if verifies:
            last = verifies[-1]
            if not last.ok:
                return False
            if self.format_version < 2:
                return records_v1.success(last.result)
            held = (last.result or {}).get("held")
            return held if isinstance(held, bool) else True
        return bool(self.steps[-1].ok)

    @property
    def attempts(self) -> int:
        """Grasp attempts (``execute_grasp`` calls); without any, the highest attempt number."""
        grasps = sum(1 for s in self.steps if s.tool == "execute_grasp")
        return grasps or max((s.attempt for s in self.steps), default=0)

    def retries(self) -> list[dict]:
        """Every step with attempt > 1, and why: the failure of its parent or of the last failed step."""
        by_step = {s.step: s for s in self.steps}
        out = []
        for step in self.steps:
            if step.attempt <= 1:
                continue
            cause = by_step.get(step.parent) if step.parent is not None else None
            if cause is None or cause.ok:
                cause = next((s for s in reversed(self.steps) if s.step < step.step and s.ok is False), cause)
            why = None
            if cause is not None and cause.error:
                why = f"step {cause.step} {cause.tool}: {cause.error.get('kind')}: {cause.error.get('message')}"
            elif cause is not None and cause.ok is False:
                why = f"step {cause.step} {cause.tool} failed"
            out.append({"step": step.step, "tool": step.tool, "attempt": step.attempt,
                        "after_step": cause.step if cause else None, "why": why})
        return out

    # -- reports ------------------------------------------------------------------------------
    def timeline(self) -> list[dict]:
        return [
            {
                "step": s.step,
                "tool": s.tool,
                "attempt": s.attempt,
                "parent": s.parent,
                "ok": s.ok,
                "duration_s": s.duration_s,
                "key": s.key,
                "at_s": round(s.called_at - (self.scan.message_start_ns or 0) / 1e9, 3),
            }
            for s in self.steps
        ]

    def summary(self) -> dict:
        spent = {"perception": 0.0, "motion": 0.0, "other": 0.0}
        for s in self.steps:
            spent[s.category] += s.duration_s or 0.0
        return {
            "episode_id": self.episode_id,
            "started_at": self.started_at.isoformat(),
            "task": self.task,
            "success": self.success,
            "attempts": self.attempts,
            "steps": len(self.steps),
            "failed_steps": sum(1 for s in self.steps if s.ok is False),
            "unfinished_steps": [s.step for s in self.steps if not s.finished],
            "retries": self.retries(),
            "perception_s": round(spent["perception"], 4),
            "motion_s": round(spent["motion"], 4),
            "other_s": round(spent["other"], 4),
            "wall_s": round(self.duration_s, 4),
            "observations": len(self.observations),
            "perceptions": len(self.perceptions),
            "robot_states": len(self.sim_states),
            "warnings": sum(1 for line in self.logs if line.level in ("warning", "error", "fatal")),
            "seed": self.meta.get("seed"),
            "checkpoint_sha256": self.meta.get("checkpoint_sha256"),
        }

    # -- images --------------------------------------------------------------------------
    def _message(self, topic: str, sequence: int):
        found = self._raw.get((topic, sequence))
        if found is None:
            raise ToolInputError(f"the log has no {topic} message #{sequence}")
        schema = self.contents.schemas.get(self.contents.channels[found.channel_id].schema_id)
        if schema is None or schema.encoding != "protobuf":
            raise ToolInputError(f"the log's {topic} has no protobuf schema to decode it with")
        try:
            return decode_protobuf(schema, found.data)
        except Exception as error:  # noqa: BLE001 - protobuf's DecodeError and descriptor errors alike
            raise ToolInputError(f"the log's {topic} message #{sequence} does not decode as {schema.name} "
                                 f"({type(error).__name__})") from None

    def observation_record(self, observation_id: str) -> ObservationRecord:
        for record in self.observations:
            if record.observation_id == observation_id:
                return record
        raise ToolInputError(f"no observation {observation_id!r} in {self.path.name}; have "
                             f"{[o.observation_id for o in self.observations]}")

    def view(self, observation_id: str, camera: str = "overhead") -> CameraView:
        """One camera of a logged observation; ``ToolInputError`` when the log cannot give it whole."""
        record = self.observation_record(observation_id)
        if camera not in record.cameras:
            raise ToolInputError(f"observation {observation_id!r} has no camera {camera!r}; have "
                                 f"{list(record.cameras)}")
        image = self._message(f"/camera/{camera}/image", record.index)
        bgr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ToolInputError(f"observation {observation_id!r} / {camera}: the logged image does not decode as "
                                 f"{image.format or 'an image'}")
        try:
            depth = raw_image_array(self._message(f"/camera/{camera}/depth", record.index)).astype(np.float32)
            try:
                ids = raw_image_array(self._message(f"/camera/{camera}/instances", record.index)).astype(np.int32)
            except ToolInputError:
                ids = np.zeros(depth.shape, np.int32)
            pose = record.poses[camera]
            intrinsics = CameraIntrinsics(**{k: (int(v) if k in ("width", "height") else float(v))
                                             for k, v in record.intrinsics[camera].items()})
            pose = Pose(np.asarray(pose["position"], float), np.asarray(pose["quat_wxyz"], float))
        except (KeyError, TypeError, ValueError) as error:
            raise ToolInputError(f"observation {observation_id!r} / {camera}: its depth, pose or intrinsics in the log "
                                 f"are not usable ({error!r})") from None
        return CameraView(name=camera, rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth=depth, instance_ids=ids,
                          intrinsics=intrinsics, pose=pose)

    def observation(self, observation_id: str) -> Observation:
        record = self.observation_record(observation_id)
        views = {name: self.view(observation_id, name) for name in record.cameras}
        return Observation(record.time, views, np.asarray(record.joint_positions), record.jaw_width)

    def mask(self, perception: PerceptionRecord) -> np.ndarray:
        """The logged mask as a probability in [0, 1]."""
        return raw_image_array(self._message("/perception/mask", perception.index)).astype(np.float32) / 255.0

    def quality(self, perception: PerceptionRecord) -> np.ndarray | None:
        if not perception.has_quality:
            return None
        return raw_image_array(self._message("/perception/quality", perception.index)).astype(np.float32)

    def observation_of(self, perception: PerceptionRecord) -> ObservationRecord | None:
        """The observation a perception ran on: named in its step's args, else the latest before it."""
        if perception.observation_id:
            for record in self.observations:
                if record.observation_id == perception.observation_id:
                    return record
        earlier = [o for o in self.observations if o.log_time <= perception.log_time and perception.camera in o.cameras]
        return earlier[-1] if earlier else None

def grasps_2d(grasps: Grasps) -> list[Grasp2D]:
    """A logged mask's ranked 2D grasps."""
    return [Grasp2D(g.u, g.v, g.theta, g.width, g.height, g.quality) for g in grasps.ranked_2d]
