"""``read_episode``: an episode log as typed steps, as far as the file is whole.

It goes through ``mcap_scan`` rather than the ``mcap`` reader, so a log cut short by a
killed process or damaged on disk reads as far as it is whole, and its ``scan`` report
says what was lost. A record that lacks a field it needs is left out and named, never a
failure of the whole read.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from maple_agent.episode import mcap_format, mcap_scan
from maple_agent.episode.logged import Episode, LogLine, ObservationRecord, PerceptionRecord, SimState, Step
from maple_agent.episode.protobuf import decode_protobuf

LEVEL_NAMES = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}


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


@dataclass
class _Parts:
    """What one pass over the messages collects, by channel."""

    meta: dict = field(default_factory=dict)
    calls: dict[int, tuple[dict, int]] = field(default_factory=dict)
    results: dict[int, tuple[dict, int]] = field(default_factory=dict)
    duplicates: list[int] = field(default_factory=list)
    malformed: list[str] = field(default_factory=list)
    logs: list[LogLine] = field(default_factory=list)
    observations: list[ObservationRecord] = field(default_factory=list)
    perceptions: list[PerceptionRecord] = field(default_factory=list)
    states: list[SimState] = field(default_factory=list)
    joints: list[dict] = field(default_factory=list)
    schemas: dict[tuple[str, str], dict] = field(default_factory=dict)
    raw: dict = field(default_factory=dict)
    log_schema: mcap_format.Schema | None = None

    def take_json(self, topic: str, message: mcap_format.Message) -> None:
        try:
            body = json.loads(message.data)
        except (ValueError, RecursionError):
            return  # reported by the schema check
        try:
            self._take_body(topic, body, message.log_time)
        except (_Malformed, ValueError, TypeError) as error:  # ValueError: bad base64 or dtype
            self.malformed.append(f"{topic} #{message.sequence}: {error}; left out")

    def _take_body(self, topic: str, body: Any, log_time: int) -> None:
        if topic == "/episode/meta":
            self.meta = body if isinstance(body, dict) else self.meta
        elif topic == "/tool/schema":
            self.schemas[(_need(body, "tool", str), _need(body, "direction", str))] = _need(body, "schema", dict)
        elif topic == "/tool/call":
            call = _call(body)
            if call["step"] in self.calls:
                self.duplicates.append(call["step"])
            self.calls[call["step"]] = (call, log_time)
        elif topic == "/tool/result":
            result = _result(body)
            self.results[result["step"]] = (result, log_time)
        elif topic == "/episode/observation":
            self.observations.append(_observation(body, log_time))
        elif topic == "/perception/grasps":
            self.perceptions.append(_perception(body, log_time))
        elif topic == "/sim/state":
            self.states.append(_sim_state(body, log_time))
        elif topic == "/robot/joints" and isinstance(body, dict):
            self.joints.append({"log_time": log_time, **body})

    def take_log(self, schema: mcap_format.Schema | None, message: mcap_format.Message) -> None:
        self.log_schema = self.log_schema or schema
        if self.log_schema is None:
            return
        try:
            entry = decode_protobuf(self.log_schema, message.data)
            level = LEVEL_NAMES.get(entry.level, str(entry.level))
            self.logs.append(LogLine(message.log_time / 1e9, level, entry.message, entry.name, entry.file, entry.line))
        except Exception:  # noqa: BLE001 - reported by the schema check
            pass

    def steps(self) -> list[Step]:
        steps = []
        for number in sorted(self.calls):
            call, called_at = self.calls[number]
            result, finished_at = self.results.get(number, (None, None))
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
        return steps


def read_episode(path: str | Path) -> Episode:
    """The episode in ``path`` as typed steps (as far as the file is whole; see ``.scan``).

    A record that lacks a field it needs (another writer's log, a hand-made one) is left
    out and named in ``malformed``, which the schema check reports: reading never fails
    on what a valid MCAP file holds."""
    path = Path(path)
    contents = mcap_scan.read(path)
    parts = _Parts()
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is None:
            continue
        if channel.message_encoding == "json":
            parts.take_json(channel.topic, message)
        elif channel.topic == "/log":
            parts.take_log(contents.schemas.get(channel.schema_id), message)
        else:
            parts.raw[(channel.topic, message.sequence)] = message
    return Episode(
        path=path,
        meta=parts.meta,
        steps=parts.steps(),
        logs=parts.logs,
        observations=parts.observations,
        perceptions=parts.perceptions,
        sim_states=parts.states,
        joint_states=parts.joints,
        tool_schemas=parts.schemas,
        contents=contents,
        orphan_results=sorted(set(parts.results) - set(parts.calls)),
        duplicate_steps=parts.duplicates,
        malformed=parts.malformed,
        _raw=parts.raw,
    )
