"""Reading an episode log back: typed steps, a timeline and a summary, checks, PNG frames
with masks and grasps drawn, and a replay that rebuilds the scene and re-runs perception.

``read_episode`` goes through ``mcap_scan`` rather than the ``mcap`` reader, so a log
cut short by a killed process or damaged on disk reads as far as it is whole, and its
``scan`` report says what was lost.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from maple_agent.episode import mcap_scan
from maple_agent.episode.recorder import MOTION_TOOLS, PERCEPTION_TOOLS
from maple_agent.errors import MapleAgentError, ToolInputError
from maple_agent.types import CameraIntrinsics, CameraView, Grasp2D, Observation, Pose

SUCCESS_KEYS = ("success", "holding", "held", "grasped", "lifted", "verified")
RESULT_KEYS = ("observation_id", "mask_id", "grasp_id", "object_id", "success", "holding")
GRASP_2D_KEYS = ("grasps_2d", "2d", "grasps2d", "ranked_2d", "rectangles", "grasps")
RGB_TOLERANCE = 2  # levels; replayed frames vs logged ones
DEPTH_TOLERANCE_M = 1e-3
PIXELS_SAME = 0.995  # fraction of pixels within tolerance for a replayed frame to match
LEVEL_NAMES = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}


# -- typed records -------------------------------------------------------------------------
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

    @property
    def finished(self) -> bool:
        return self.ok is not None

    @property
    def category(self) -> str:
        return "perception" if self.tool in PERCEPTION_TOOLS else "motion" if self.tool in MOTION_TOOLS else "other"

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
    grasps: dict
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


# -- protobuf ------------------------------------------------------------------------------
@lru_cache(maxsize=64)
def _proto_class(name: str, data: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = list(descriptor_pb2.FileDescriptorSet.FromString(data).file)
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()
    while files:  # add in dependency order, whatever order the set lists them
        ready = [f for f in files if all(d in added for d in f.dependency)]
        if not ready:
            raise MapleAgentError(f"the descriptor set of {name} has unresolved imports")
        for f in ready:
            pool.Add(f)
            added.add(f.name)
            files.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _unknown_fields(message) -> int:
    try:
        from google.protobuf.unknown_fields import UnknownFieldSet

        return len(UnknownFieldSet(message))
    except (ImportError, NotImplementedError):
        return 0


def decode_protobuf(schema: mcap_scan.Schema, data: bytes):
    """A protobuf message decoded with the descriptor set its channel registered."""
    return _proto_class(schema.name, schema.data).FromString(data)


def raw_image_array(message) -> np.ndarray:
    """A foxglove.RawImage's pixels as an array of the encoding's dtype."""
    dtypes = {"32FC1": ("<f4", 1), "mono8": ("u1", 1), "8UC1": ("u1", 1), "16UC1": ("<u2", 1), "mono16": ("<u2", 1), "rgb8": ("u1", 3), "bgr8": ("u1", 3)}
    if message.encoding not in dtypes:
        raise MapleAgentError(f"raw image encoding {message.encoding!r} is not supported here")
    dtype, channels = dtypes[message.encoding]
    itemsize = np.dtype(dtype).itemsize
    rows = np.frombuffer(message.data, dtype=dtype).reshape(message.height, message.step // itemsize)
    pixels = rows[:, : message.width * channels]
    return pixels.reshape(message.height, message.width, channels) if channels > 1 else pixels


# -- the episode -----------------------------------------------------------------------------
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
    contents: mcap_scan.McapContents
    orphan_results: list[int] = field(default_factory=list)
    duplicate_steps: list[int] = field(default_factory=list)
    malformed: list[str] = field(default_factory=list)  # records left out, and why
    _raw: dict = field(default_factory=dict, repr=False)

    # -- identity and outcome ---------------------------------------------------------------
    @property
    def scan(self) -> mcap_scan.ScanReport:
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
        """The last ``verify_grasp``'s verdict; without one, whether the last step succeeded."""
        if not self.steps:
            return None
        verifies = [s for s in self.steps if s.tool == "verify_grasp"]
        if verifies:
            last = verifies[-1]
            if not last.ok:
                return False
            for key in SUCCESS_KEYS:
                if isinstance((last.result or {}).get(key), bool):
                    return last.result[key]
            return True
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
            out.append({"step": step.step, "tool": step.tool, "attempt": step.attempt, "after_step": cause.step if cause else None, "why": why})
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
            raise ToolInputError(f"the log's {topic} message #{sequence} does not decode as {schema.name} ({type(error).__name__})") from None

    def observation_record(self, observation_id: str) -> ObservationRecord:
        for record in self.observations:
            if record.observation_id == observation_id:
                return record
        raise ToolInputError(f"no observation {observation_id!r} in {self.path.name}; have {[o.observation_id for o in self.observations]}")

    def view(self, observation_id: str, camera: str = "overhead") -> CameraView:
        """One camera of a logged observation; ``ToolInputError`` when the log cannot give it whole."""
        record = self.observation_record(observation_id)
        if camera not in record.cameras:
            raise ToolInputError(f"observation {observation_id!r} has no camera {camera!r}; have {list(record.cameras)}")
        image = self._message(f"/camera/{camera}/image", record.index)
        bgr = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ToolInputError(f"observation {observation_id!r} / {camera}: the logged image does not decode as {image.format or 'an image'}")
        try:
            depth = raw_image_array(self._message(f"/camera/{camera}/depth", record.index)).astype(np.float32)
            try:
                ids = raw_image_array(self._message(f"/camera/{camera}/instances", record.index)).astype(np.int32)
            except ToolInputError:
                ids = np.zeros(depth.shape, np.int32)
            pose = record.poses[camera]
            intrinsics = CameraIntrinsics(**{k: (int(v) if k in ("width", "height") else float(v)) for k, v in record.intrinsics[camera].items()})
            pose = Pose(np.asarray(pose["position"], float), np.asarray(pose["quat_wxyz"], float))
        except (KeyError, TypeError, ValueError) as error:
            raise ToolInputError(f"observation {observation_id!r} / {camera}: its depth, pose or intrinsics in the log are not usable ({error!r})") from None
        return CameraView(name=camera, rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth=depth, instance_ids=ids, intrinsics=intrinsics, pose=pose)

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


class _Malformed(Exception):
    """A JSON record that parses but lacks a field the reader needs (or has the wrong type)."""


def _need(body: Any, key: str, kind: type | tuple[type, ...], default: Any = ...) -> Any:
    """``body[key]`` if it is a ``kind`` (``default`` when absent, if given), else ``_Malformed``."""
    if not isinstance(body, dict):
        raise _Malformed(f"the record is a JSON {type(body).__name__}, not an object")
    if key not in body:
        if default is not ...:
            return default
        raise _Malformed(f"it has no {key!r}")
    value = body[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        raise _Malformed(f"its {key!r} is {type(value).__name__}, not {' or '.join(k.__name__ for k in kinds)}")
    return value


_NUMBER = (int, float)
_OPTIONAL_INT = (int, type(None))


def _call(body: Any) -> dict:
    return {
        "step": _need(body, "step", int),
        "tool": _need(body, "tool", str),
        "attempt": _need(body, "attempt", int, 1),
        "parent": _need(body, "parent", _OPTIONAL_INT, None),
        "args": _need(body, "args", dict, {}),
    }


def _result(body: Any) -> dict:
    return {
        "step": _need(body, "step", int),
        "ok": _need(body, "ok", bool),
        "result": _need(body, "result", (dict, type(None)), None),
        "error": _need(body, "error", (dict, type(None)), None),
        "duration_s": _need(body, "duration_s", (*_NUMBER, type(None)), None),
    }


def _observation(body: Any, log_time: int) -> ObservationRecord:
    cameras = tuple(_need(body, "cameras", list))
    if not all(isinstance(c, str) for c in cameras):
        raise _Malformed("its 'cameras' are not all strings")
    return ObservationRecord(
        _need(body, "observation_id", str), _need(body, "index", int), _need(body, "step", _OPTIONAL_INT, None),
        float(_need(body, "time", _NUMBER)), cameras, _need(body, "poses", dict), _need(body, "intrinsics", dict),
        tuple(float(v) for v in _need(body, "joint_positions", list)), float(_need(body, "jaw_width", _NUMBER)), log_time,
    )


def _perception(body: Any, log_time: int) -> PerceptionRecord:
    return PerceptionRecord(
        _need(body, "mask_id", str), _need(body, "index", int), _need(body, "camera", str), _need(body, "step", _OPTIONAL_INT, None),
        _need(body, "observation_id", (str, type(None)), None), _need(body, "query", (str, type(None)), None),
        _need(body, "has_quality", bool), _need(body, "grasps", (dict, list)), log_time,
    )


def _sim_state(body: Any, log_time: int) -> SimState:
    data = base64.b64decode(_need(body, "data", str), validate=True)
    state = np.frombuffer(data, dtype=np.dtype(_need(body, "dtype", str, "<f8"))).copy()
    return SimState(float(_need(body, "sim_time", _NUMBER)), _need(body, "step", _OPTIONAL_INT, None), _need(body, "spec", str), state, log_time)


def read_episode(path: str | Path) -> Episode:
    """The episode in ``path`` as typed steps (as far as the file is whole; see ``.scan``).

    A record that lacks a field it needs (another writer's log, a hand-made one) is left
    out and named in ``malformed``, which the schema check reports: reading never fails
    on what a valid MCAP file holds."""
    path = Path(path)
    contents = mcap_scan.read(path)
    meta: dict = {}
    calls: dict[int, tuple[dict, int]] = {}
    results: dict[int, tuple[dict, int]] = {}
    duplicates: list[int] = []
    malformed: list[str] = []
    logs, observations, perceptions, states, joints = [], [], [], [], []
    schemas: dict[tuple[str, str], dict] = {}
    raw: dict = {}
    log_schema = None
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is None:
            continue
        topic = channel.topic
        if channel.message_encoding == "json":
            try:
                body = json.loads(message.data)
            except (ValueError, RecursionError):
                continue  # reported by the schema check
            try:
                if topic == "/episode/meta":
                    meta = body if isinstance(body, dict) else meta
                elif topic == "/tool/schema":
                    schemas[(_need(body, "tool", str), _need(body, "direction", str))] = _need(body, "schema", dict)
                elif topic == "/tool/call":
                    call = _call(body)
                    if call["step"] in calls:
                        duplicates.append(call["step"])
                    calls[call["step"]] = (call, message.log_time)
                elif topic == "/tool/result":
                    result = _result(body)
                    results[result["step"]] = (result, message.log_time)
                elif topic == "/episode/observation":
                    observations.append(_observation(body, message.log_time))
                elif topic == "/perception/grasps":
                    perceptions.append(_perception(body, message.log_time))
                elif topic == "/sim/state":
                    states.append(_sim_state(body, message.log_time))
                elif topic == "/robot/joints" and isinstance(body, dict):
                    joints.append({"log_time": message.log_time, **body})
            except (_Malformed, ValueError, TypeError) as error:  # ValueError: bad base64 or dtype
                malformed.append(f"{topic} #{message.sequence}: {error}; left out")
        elif topic == "/log":
            log_schema = log_schema or contents.schemas.get(channel.schema_id)
            if log_schema is not None:
                try:
                    entry = decode_protobuf(log_schema, message.data)
                    logs.append(LogLine(message.log_time / 1e9, LEVEL_NAMES.get(entry.level, str(entry.level)), entry.message, entry.name, entry.file, entry.line))
                except Exception:  # noqa: BLE001 - reported by the schema check
                    pass
        else:
            raw[(topic, message.sequence)] = message
    steps = []
    for number in sorted(calls):
        call, called_at = calls[number]
        result, finished_at = results.get(number, (None, None))
        steps.append(
            Step(
                step=number,
                tool=call["tool"],
                attempt=call["attempt"],
                parent=call["parent"],
                args=call["args"],
                ok=None if result is None else result["ok"],
                result=None if result is None else result["result"],
                error=None if result is None else result["error"],
                duration_s=None if result is None else result["duration_s"],
                called_at=called_at / 1e9,
                finished_at=None if finished_at is None else finished_at / 1e9,
            )
        )
    return Episode(
        path=path,
        meta=meta,
        steps=steps,
        logs=logs,
        observations=observations,
        perceptions=perceptions,
        sim_states=states,
        joint_states=joints,
        tool_schemas=schemas,
        contents=contents,
        orphan_results=sorted(set(results) - set(calls)),
        duplicate_steps=duplicates,
        malformed=malformed,
        _raw=raw,
    )


# -- checks ---------------------------------------------------------------------------------
def _check(name: str, ok: bool | None, detail: str) -> dict:
    return {"name": name, "ok": ok, "detail": detail}


def _validation_failures(episode: Episode) -> tuple[int, list[str]]:
    import jsonschema

    contents = episode.contents
    validators: dict[int, Any] = {}
    failures: list[str] = []
    checked = 0
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is None:
            failures.append(f"message on unknown channel {message.channel_id}")
            continue
        schema = contents.schemas.get(channel.schema_id)
        checked += 1
        if channel.message_encoding == "json":
            try:
                body = json.loads(message.data)
            except (ValueError, RecursionError) as error:
                failures.append(f"{channel.topic}: not JSON ({error})")
                continue
            if schema is None or schema.encoding != "jsonschema":
                failures.append(f"{channel.topic}: no JSON Schema registered")
                continue
            if channel.id not in validators:
                try:
                    validators[channel.id] = _validator(json.loads(schema.data))
                except (ValueError, TypeError, LookupError, RecursionError, jsonschema.exceptions.SchemaError) as bad:
                    failures.append(f"{channel.topic}: its registered schema {schema.name!r} is not a usable JSON Schema ({type(bad).__name__})")
                    validators[channel.id] = None  # said once for the channel
            if validators[channel.id] is None:
                continue
            error = jsonschema.exceptions.best_match(validators[channel.id].iter_errors(body))
            if error is not None:
                failures.append(f"{channel.topic} #{message.sequence}: {error.message}")
        elif channel.message_encoding == "protobuf":
            if schema is None or schema.encoding != "protobuf":
                failures.append(f"{channel.topic}: no protobuf descriptor registered")
                continue
            try:
                decoded = decode_protobuf(schema, message.data)
            except Exception as error:  # noqa: BLE001
                failures.append(f"{channel.topic} #{message.sequence}: does not decode as {schema.name} ({error})")
                continue
            if _unknown_fields(decoded):
                failures.append(f"{channel.topic} #{message.sequence}: fields unknown to {schema.name}")
        else:
            failures.append(f"{channel.topic}: unexpected message encoding {channel.message_encoding!r}")
    # Each tool's own arguments and results against the schemas the tool declared.
    for step in episode.steps:
        for direction, payload in (("call", step.args), ("result", step.result if step.ok else None)):
            schema = episode.tool_schemas.get((step.tool, direction))
            if payload is None or not schema:
                continue
            checked += 1
            properties = schema.get("properties") if isinstance(schema.get("properties"), dict) else {"ok": 1}
            if direction == "result" and "ok" in payload and "ok" not in properties:
                payload = {k: v for k, v in payload.items() if k != "ok"}
            try:
                error = jsonschema.exceptions.best_match(_validator(schema).iter_errors(payload))
            except (ValueError, TypeError, LookupError, RecursionError, jsonschema.exceptions.SchemaError) as bad:
                failures.append(f"step {step.step} {step.tool}: its {direction} schema is not a usable JSON Schema ({type(bad).__name__})")
                continue
            if error is not None:
                failures.append(f"step {step.step} {step.tool} {direction}: {error.message}")
    failures += episode.malformed
    return checked, failures


def _validator(schema: Any):
    """A validator of ``schema``, checked first (``SchemaError`` for one that is not a schema)."""
    import jsonschema

    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def _monotonic_failures(episode: Episode) -> list[str]:
    contents = episode.contents
    failures = []
    last_global = 0
    last_by_channel: dict[int, int] = {}
    for message in contents.messages:
        if message.log_time < last_global:
            failures.append(f"{contents.topic(message)}: log time {message.log_time} after {last_global}")
        if message.log_time < last_by_channel.get(message.channel_id, 0):
            failures.append(f"{contents.topic(message)}: log time goes backwards")
        last_global = max(last_global, message.log_time)
        last_by_channel[message.channel_id] = message.log_time
    for a, b in zip(episode.steps, episode.steps[1:]):
        if b.called_at < a.called_at:
            failures.append(f"step {b.step} was called before step {a.step}")
    for s in episode.steps:
        if s.finished_at is not None and s.finished_at < s.called_at:
            failures.append(f"step {s.step}'s result is logged before its call")
    for a, b in zip(episode.sim_states, episode.sim_states[1:]):
        if b.sim_time < a.sim_time - 1e-12:
            failures.append(f"sim time goes back from {a.sim_time:.3f} to {b.sim_time:.3f} s")
            break
    return failures


def installed_checkpoint() -> Path | None:
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint

    path = shipped_checkpoint()
    return path if path.is_file() else None


def run_checks(episode: Episode, checkpoint: str | Path | None = None) -> list[dict]:
    """The audit's checks, each ``{"name", "ok" (True, False or None when skipped), "detail"}``."""
    checks = []
    scan = episode.scan
    checks.append(_check("log file is whole", scan.ok, "; ".join(scan.problems) or f"{scan.chunks} chunks, CRCs and summary check"))
    unfinished = [s.step for s in episode.steps if not s.finished]
    detail = "all {} calls have results".format(len(episode.steps))
    if unfinished or episode.orphan_results or episode.duplicate_steps:
        parts = []
        if unfinished:
            parts.append(f"steps without a result: {unfinished}")
        if episode.orphan_results:
            parts.append(f"results without a call: {episode.orphan_results}")
        if episode.duplicate_steps:
            parts.append(f"step numbers used twice: {episode.duplicate_steps}")
        detail = "; ".join(parts)
    checks.append(_check("every call has a result", not (unfinished or episode.orphan_results or episode.duplicate_steps), detail))
    checked, failures = _validation_failures(episode)
    checks.append(
        _check(
            "messages validate against their recorded schemas",
            not failures,
            f"{checked} messages and tool payloads validated" if not failures else f"{len(failures)} failures: " + "; ".join(failures[:5]),
        )
    )
    failures = _monotonic_failures(episode)
    checks.append(_check("timestamps are monotonic", not failures, "log times, step order and sim time never go back" if not failures else "; ".join(failures[:5])))
    logged = episode.meta.get("checkpoint_sha256")
    path = Path(checkpoint) if checkpoint else installed_checkpoint()
    if not logged:
        checks.append(_check("checkpoint hash matches the installed model", None, "the episode logged no checkpoint hash"))
    elif path is None or not path.is_file():
        checks.append(_check("checkpoint hash matches the installed model", None, "no installed checkpoint to compare with"))
    else:
        actual = hashlib.sha256(path.read_bytes()).hexdigest()
        checks.append(
            _check(
                "checkpoint hash matches the installed model",
                actual == logged,
                f"{path.name} sha256 {actual[:12]}… {'matches' if actual == logged else 'differs from'} the logged {logged[:12]}…",
            )
        )
    return checks


# -- folder table ------------------------------------------------------------------------------
def folder_table(folder: str | Path) -> list[dict]:
    """One row per episode log in ``folder``, newest first."""
    rows = []
    for path in sorted(Path(folder).glob("*.mcap")):
        try:
            episode = read_episode(path)
        except MapleAgentError as error:
            rows.append({"file": path.name, "episode_id": path.stem, "started_at": None, "task": None, "success": None, "attempts": None, "duration_s": None, "problem": error.message})
            continue
        rows.append(
            {
                "file": path.name,
                "episode_id": episode.episode_id,
                "started_at": episode.started_at.isoformat(),
                "task": episode.task,
                "success": episode.success,
                "attempts": episode.attempts,
                "duration_s": round(episode.duration_s, 3),
                "problem": "; ".join([*episode.scan.problems, *episode.malformed])[:200] or None,
            }
        )
    rows.sort(key=lambda row: row["started_at"] or "", reverse=True)
    return rows


def format_folder(rows: list[dict]) -> str:
    header = f"{'time':25s} {'episode':28s} {'task':30s} {'success':7s} {'attempts':8s} {'duration':>9s}"
    lines = [header, "-" * len(header)]
    for row in rows:
        success = {True: "yes", False: "no", None: "?"}[row["success"]]
        duration = "" if row["duration_s"] is None else f"{row['duration_s']:.2f} s"
        lines.append(
            f"{(row['started_at'] or '')[:25]:25s} {row['episode_id'][:28]:28s} {(row['task'] or '')[:30]:30s} "
            f"{success:7s} {str(row['attempts'] if row['attempts'] is not None else ''):8s} {duration:>9s}"
            + (f"  ! {row['problem'][:80]}" if row.get("problem") else "")
        )
    if not rows:
        lines.append("(no .mcap episode logs here)")
    return "\n".join(lines)


def audit_report(episode: Episode, checkpoint: str | Path | None = None) -> dict:
    return {
        "file": str(episode.path),
        "summary": episode.summary(),
        "timeline": episode.timeline(),
        "logs": [line.__dict__ for line in episode.logs if line.level != "info"],
        "checks": run_checks(episode, checkpoint),
        "integrity": episode.scan.to_dict(),
    }


def format_report(report: dict) -> str:
    s = report["summary"]
    lines = [f"episode {s['episode_id']}  ({s['started_at']})", f"task: {s['task'] or '?'}", ""]
    lines.append(f"{'step':>4s}  {'tool':16s} {'try':>3s}  {'ok':3s} {'duration':>9s}  result")
    for row in report["timeline"]:
        ok = {True: "ok", False: "ERR", None: "…"}[row["ok"]]
        duration = "" if row["duration_s"] is None else f"{row['duration_s']:.3f} s"
        lines.append(f"{row['step']:>4d}  {row['tool'][:16]:16s} {row['attempt']:>3d}  {ok:3s} {duration:>9s}  {row['key']}")
    success = {True: "yes", False: "no", None: "?"}[s["success"]]
    lines += [
        "",
        f"success: {success}   attempts: {s['attempts']}   steps: {s['steps']} ({s['failed_steps']} failed)",
        f"time: perception {s['perception_s']:.2f} s, motion {s['motion_s']:.2f} s, other {s['other_s']:.2f} s, wall {s['wall_s']:.2f} s",
        f"logged: {s['observations']} observations, {s['perceptions']} masks, {s['robot_states']} sim states",
    ]
    for retry in s["retries"]:
        lines.append(f"retry: step {retry['step']} {retry['tool']} attempt {retry['attempt']} because {retry['why'] or 'no failure recorded'}")
    for log in report["logs"]:
        lines.append(f"{log['level']}: {log['message']}")
    lines.append("")
    lines.append("checks:")
    for check in report["checks"]:
        mark = {True: "PASS", False: "FAIL", None: "skip"}[check["ok"]]
        lines.append(f"  [{mark}] {check['name']}: {check['detail']}")
    if "replay" in report:
        r = report["replay"]
        lines.append("")
        lines.append(f"replay: {'MATCH' if r['match'] else 'MISMATCH' if r['match'] is False else 'incomplete'}")
        for note in r["notes"]:
            lines.append(f"  {note}")
    return "\n".join(lines)


# -- grasps ---------------------------------------------------------------------------------
def grasps_2d(grasps: dict) -> list[Grasp2D]:
    """Ranked 2D grasps from a logged grasps document: ``[u, v, theta, width, height, quality]``
    rows (or dicts with those keys) under ``grasps_2d`` (or a similar key)."""

    def parse(items: Any) -> list[Grasp2D] | None:
        if not isinstance(items, list) or not items:
            return None
        out = []
        for item in items:
            if isinstance(item, dict) and {"u", "v", "theta", "width", "height"} <= set(item):
                out.append(Grasp2D(*(float(item[k]) for k in ("u", "v", "theta", "width", "height")), float(item.get("quality", 1.0))))
            elif isinstance(item, (list, tuple)) and len(item) >= 5 and all(isinstance(x, (int, float)) for x in item[:6]):
                out.append(Grasp2D(*(float(x) for x in item[:6])))
            else:
                return None
        return out

    if not isinstance(grasps, dict):
        return parse(grasps) or []
    for key in GRASP_2D_KEYS:
        found = parse(grasps.get(key))
        if found:
            return found
    for value in grasps.values():
        found = parse(value) if isinstance(value, list) else grasps_2d(value) if isinstance(value, dict) else None
        if found:
            return found
    return []


# -- export ------------------------------------------------------------------------------------
def draw_perception(rgb: np.ndarray, mask: np.ndarray | None, grasps: list[Grasp2D], top: int = 5) -> np.ndarray:
    """BGR image: the mask tinted green with its outline, the ranked grasps as rectangles
    (jaw plates thick, best in red, the rest in light blue, rank numbers beside them)."""
    image = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    if mask is not None:
        region = mask > 0.5
        tint = image.copy()
        tint[region] = (0.45 * tint[region] + 0.55 * np.array([60, 220, 60])).astype(np.uint8)
        image = tint
        contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(image, contours, -1, (40, 255, 40), 1, cv2.LINE_AA)
    for rank, grasp in reversed(list(enumerate(grasps[:top]))):
        corners = np.round(grasp.corners()).astype(np.int32)
        colour = (40, 40, 255) if rank == 0 else (255, 200, 0)
        cv2.polylines(image, [corners.reshape(-1, 1, 2)], True, colour, 1, cv2.LINE_AA)
        cv2.line(image, tuple(corners[0]), tuple(corners[3]), colour, 2, cv2.LINE_AA)  # jaw plates
        cv2.line(image, tuple(corners[1]), tuple(corners[2]), colour, 2, cv2.LINE_AA)
        cv2.putText(image, str(rank + 1), tuple(corners[0] + [2, -2]), cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1, cv2.LINE_AA)
    return image


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    band = np.full((18, image.shape[1], 3), 30, np.uint8)
    cv2.putText(band, text[:90], (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (235, 235, 235), 1, cv2.LINE_AA)
    return np.vstack([band, image])


class ExportError(MapleAgentError):
    """Frames could not be written where ``--export`` points."""

    kind = "export"
    default_hint = "Pass a folder (new or existing) on a writable disk with space; not a file, nor a path under one."


def _file_stem(text: str) -> str:
    """A name from the log (a camera's) made safe as part of a file name: no separators, no dots."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text)[:40] or "_"


def _export_folder(out_dir: str | Path) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--export {out}: that is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (NotADirectoryError, FileExistsError) as error:
        raise ExportError(f"--export {out}: part of that path is a file, not a folder ({error.filename})") from None
    except OSError as error:
        raise ExportError(f"--export {out}: cannot make the folder: {error.strerror}") from None
    return out.resolve()


def export_frames(episode: Episode, out_dir: str | Path, columns: int = 4, thumb_width: int = 320) -> dict:
    """PNG frames (every camera of every observation; every mask with its grasps drawn on
    the RGB it was predicted from) and a contact sheet of them all, in log order.

    File names come from the log only through ``_file_stem``, so every file lands in
    ``out_dir``; ``frames`` lists what was really written, ``skipped`` what the log could
    not give (a frame that is not in it), each with why."""
    out = _export_folder(out_dir)
    steps = {s.step: s for s in episode.steps}
    frames: list[tuple[int, str, np.ndarray]] = []
    skipped: list[str] = []
    for record in episode.observations:
        for camera in record.cameras:
            try:
                view = episode.view(record.observation_id, camera)
            except MapleAgentError as error:
                skipped.append(f"{record.observation_id} / {camera}: {error.message}")
                continue
            tool = steps[record.step].tool if record.step in steps else "?"
            image = _caption(cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR), f"step {record.step} {tool}: {record.observation_id} / {camera}")
            frames.append((record.log_time, f"obs{record.index:02d}-{_file_stem(camera)}", image))
    for perception in episode.perceptions:
        record = episode.observation_of(perception)
        if record is None:
            skipped.append(f"{perception.mask_id}: no observation of it in the log")
            continue
        try:
            view = episode.view(record.observation_id, perception.camera)
            mask = episode.mask(perception)
        except MapleAgentError as error:
            skipped.append(f"{perception.mask_id}: {error.message}")
            continue
        ranked = grasps_2d(perception.grasps)
        image = draw_perception(view.rgb, mask, ranked)
        tool = steps[perception.step].tool if perception.step in steps else "?"
        query = f" '{perception.query}'" if perception.query else ""
        image = _caption(image, f"step {perception.step} {tool}:{query} {perception.mask_id}, {len(ranked)} grasps")
        frames.append((perception.log_time, f"mask{perception.index:02d}-{_file_stem(perception.camera)}", image))
    frames.sort(key=lambda item: item[0])
    written = [_write_png(out / f"frame-{number:03d}-{stem}.png", image) for number, (_, stem, image) in enumerate(frames)]
    sheet_path = None
    if frames:
        thumbs = []
        for _, _, image in frames:
            scale = thumb_width / image.shape[1]
            thumbs.append(cv2.resize(image, (thumb_width, int(round(image.shape[0] * scale))), interpolation=cv2.INTER_AREA))
        height = max(t.shape[0] for t in thumbs)
        rows = []
        for start in range(0, len(thumbs), columns):
            row = [np.pad(t, ((0, height - t.shape[0]), (0, 0), (0, 0))) for t in thumbs[start : start + columns]]
            row += [np.zeros((height, thumb_width, 3), np.uint8)] * (columns - len(row))
            rows.append(np.hstack(row))
        sheet = _caption(np.vstack(rows), f"{episode.episode_id}: {episode.task or ''}  success={episode.success}")
        sheet_path = _write_png(out / "contact-sheet.png", sheet)
    return {"frames": [str(p) for p in written], "contact_sheet": str(sheet_path) if sheet_path else None, "skipped": skipped}


def _write_png(path: Path, image: np.ndarray) -> Path:
    """Write ``image``; ``ExportError`` if it did not reach the disk (OpenCV only returns False)."""
    if not cv2.imwrite(str(path), image) or not path.is_file():
        raise ExportError(f"could not write {path}")
    return path


# -- replay ----------------------------------------------------------------------------------
def _state_at(episode: Episode, log_time: int) -> SimState | None:
    earlier = [s for s in episode.sim_states if s.log_time <= log_time]
    return earlier[-1] if earlier else None


def _angle_gap(a: float, b: float) -> float:
    gap = (a - b) % np.pi
    return float(min(gap, np.pi - gap))


def replay(episode: Episode, checkpoint: str | Path | None = None, render: bool = True, threads: int | None = 1) -> dict:
    """Rebuild the scene from the logged seed and scene spec, restore the logged sim states
    and re-render each observation, and re-run perception on the logged frames.

    ``match`` is True when every comparison that could run matched and every observation's
    own state was restored, False when one did not match, None when nothing could be
    compared or some observation's state could not be restored (``states_restored`` of
    ``states_needed``; ``unrestored`` names them). ``notes`` says what was compared and how.
    """

    from maple_agent.world.scene import SceneSpec
    from maple_agent.world.world import World

    notes: list[str] = []
    verdicts: list[bool] = []
    unrestored: list[str] = []
    report: dict = {"states": [], "perception": [], "notes": notes, "states_needed": len(episode.observations), "states_restored": 0, "unrestored": unrestored}
    meta = episode.meta
    scene_dict = meta.get("scene") or meta.get("scene_spec")
    seed = meta.get("seed")
    world = None
    if scene_dict is None or seed is None:
        notes.append("the log has no seed or scene spec: the scene cannot be rebuilt")
        unrestored.extend(o.observation_id for o in episode.observations)
    else:
        size = (320, 240)
        if episode.observations:
            first = episode.observations[0]
            intrinsics = first.intrinsics[first.cameras[0]]
            size = (int(intrinsics["width"]), int(intrinsics["height"]))
        world = World(image_size=size)
        try:
            world.reset(int(seed), scene=SceneSpec.from_dict(scene_dict))
            expected = world.sim_state().size
            notes.append(f"scene rebuilt from seed {seed}: {len(world.scene.objects)} objects, state size {expected}")
            first_state = episode.sim_states[0] if episode.sim_states else None
            if first_state is not None and abs(first_state.sim_time - world.time) < 1e-9 and first_state.state.size == expected:
                now = world.sim_state()
                gap = float(np.max(np.abs(now - first_state.state)))
                verdicts.append(gap == 0.0)
                notes.append(f"rebuilt initial state vs the first logged one: max |Δ| = {gap:.3g}")
            for record in episode.observations:
                state = _state_at(episode, record.log_time)
                entry = {"observation_id": record.observation_id, "state_sim_time": None if state is None else state.sim_time, "obs_sim_time": record.time}
                if state is None:
                    entry["note"] = "no sim state logged before this observation"
                elif state.state.size != expected:
                    entry["note"] = f"logged state has {state.state.size} numbers, this model needs {expected} (another scene or MuJoCo version)"
                    verdicts.append(False)
                else:
                    world.restore_state(state.state)
                    if abs(state.sim_time - record.time) > 1e-9:
                        entry["note"] = f"nearest logged state is at sim time {state.sim_time:.3f} s, the observation at {record.time:.3f} s"
                    else:
                        report["states_restored"] += 1
                    if render:
                        rendered = world.observe(tuple(record.cameras))
                        for camera in record.cameras:
                            logged = episode.view(record.observation_id, camera)
                            rgb_gap = np.abs(rendered.views[camera].rgb.astype(np.int16) - logged.rgb.astype(np.int16)).max(axis=2)
                            depth_gap = np.abs(rendered.views[camera].depth - logged.depth)
                            entry[camera] = {
                                "rgb_max_abs_diff": int(rgb_gap.max()),
                                "rgb_pixels_same": round(float((rgb_gap <= RGB_TOLERANCE).mean()), 6),
                                "depth_pixels_same": round(float((depth_gap <= DEPTH_TOLERANCE_M).mean()), 6),
                            }
                            if "note" not in entry:
                                same = min(entry[camera]["rgb_pixels_same"], entry[camera]["depth_pixels_same"])
                                verdicts.append(same >= PIXELS_SAME)
                if "note" in entry:
                    unrestored.append(record.observation_id)
                report["states"].append(entry)
            if render and report["states"]:
                same = [min(v["rgb_pixels_same"], v["depth_pixels_same"]) for e in report["states"] if "note" not in e for v in e.values() if isinstance(v, dict)]
                if same:
                    notes.append(
                        f"restored {report['states_restored']} of {len(episode.observations)} observations' logged states and re-rendered: at worst "
                        f"{min(same) * 100:.3f} % of pixels within {RGB_TOLERANCE} RGB levels and {DEPTH_TOLERANCE_M * 1000:.0f} mm (a frame shows "
                        "the kinematics of the start of MuJoCo's last step, a restored state its end: moving edges may shift a pixel)"
                    )
        finally:
            world.close()
    if unrestored:
        notes.append(f"could not restore the state {len(unrestored)} of {len(episode.observations)} observations were taken in "
                     f"({', '.join(unrestored[:10])}): replay cannot show what perception saw there")
    # Perception on the logged frames.
    path = Path(checkpoint) if checkpoint else installed_checkpoint()
    if path is None or not path.is_file():
        notes.append("no checkpoint: perception not re-run (pass --checkpoint or install the shipped model)")
    elif not episode.perceptions:
        notes.append("the episode has no perception results to compare")
    else:
        import torch

        from maple_agent.perception.detector import MapleDetector

        if threads:
            torch.set_num_threads(threads)
        detector = MapleDetector(path)
        if meta.get("checkpoint_sha256") and meta["checkpoint_sha256"] != detector.sha256:
            notes.append(f"warning: replaying with {path.name} ({detector.sha256[:12]}…), the episode ran {meta['checkpoint_sha256'][:12]}…")
        for perception in episode.perceptions:
            entry: dict = {"mask_id": perception.mask_id, "step": perception.step}
            record = episode.observation_of(perception)
            if not perception.query or record is None:
                entry["note"] = "no query or observation recorded for this mask: skipped"
                report["perception"].append(entry)
                continue
            source = perception.grasps.get("source", "maplegrasp") if isinstance(perception.grasps, dict) else "maplegrasp"
            if source != "maplegrasp":
                entry["note"] = f"mask from the {source} source: replay re-runs MapleGrasp alone; skipped"
                report["perception"].append(entry)
                continue
            view = episode.view(record.observation_id, perception.camera)
            logged_grasps = grasps_2d(perception.grasps)
            detection = detector.detect(view, perception.query, k=max(1, len(logged_grasps) or 5))
            logged_mask = episode.mask(perception)
            a, b = logged_mask > 0.5, detection.mask > 0.5
            union = np.logical_or(a, b).sum()
            iou = 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)
            entry.update({"query": perception.query, "observation_id": record.observation_id, "mask_iou": round(iou, 4), "mask_max_abs_diff": round(float(np.max(np.abs(detection.mask - logged_mask))), 4)})
            same = iou >= 0.99
            if logged_grasps and detection.grasps:
                g0, r0 = logged_grasps[0], detection.grasps[0]
                shift = float(np.hypot(g0.u - r0.u, g0.v - r0.v))
                turn = _angle_gap(g0.theta, r0.theta)
                entry.update({"top_grasp_shift_px": round(shift, 3), "top_grasp_turn_rad": round(turn, 5)})
                same = same and shift <= 1.0 and turn <= 1e-2
            elif logged_grasps or detection.grasps:
                same = False
            entry["match"] = bool(same)
            verdicts.append(bool(same))
            report["perception"].append(entry)
        compared = [e for e in report["perception"] if "match" in e]
        notes.append(f"re-ran perception on {len(compared)} logged frames with {path.name}: {sum(e['match'] for e in compared)} match")
        for e in compared:
            if not e["match"]:
                moved = f", top grasp moved {e['top_grasp_shift_px']} px / {e['top_grasp_turn_rad']} rad" if "top_grasp_shift_px" in e else ""
                notes.append(f"  {e['mask_id']} (step {e['step']}, '{e['query']}'): mask IoU {e['mask_iou']}{moved}")
    if not verdicts or (all(verdicts) and unrestored):
        report["match"] = None  # nothing compared, or not all of it: never a MATCH
    else:
        report["match"] = all(verdicts)
    return report
