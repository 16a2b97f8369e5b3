"""``read_episode``: an episode log as typed steps, as far as the file is whole.

It goes through ``mcap_scan`` rather than the ``mcap`` reader, so a log cut short by a
killed process or damaged on disk reads as far as it is whole, and its ``scan`` report
says what was lost. A record that lacks a field it needs is left out and named, never a
failure of the whole read.
"""

from __future__ import annotations

import base64
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel

from maple_agent.episode import mcap_format, mcap_scan, records, records_v1
from maple_agent.episode.logged import Episode, LogLine, ObservationRecord, PerceptionRecord, SimState, Step
from maple_agent.episode.protobuf import decode_protobuf

LEVEL_NAMES = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}


def _plain(value: Any) -> Any:
    """Nested records as the dicts they were written as (format-1 records hold dicts already)."""
    if isinstance(value, BaseModel):
        return value.model_dump(by_alias=True)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _observation(record: records.ObservationRecord, log_time: int) -> ObservationRecord:
    r = record
    joints = tuple(float(v) for v in r.joint_positions)
    return ObservationRecord(r.observation_id, r.index, r.step, float(r.time), tuple(r.cameras), _plain(r.poses),
                             _plain(r.intrinsics), joints, float(r.jaw_width), log_time)


def _perception(r: records.PerceptionRecord, log_time: int) -> PerceptionRecord:
    return PerceptionRecord(r.mask_id, r.index, r.camera, r.step, r.observation_id, r.query, r.has_quality, r.grasps,
                            log_time)


def _sim_state(record: records.SimStateRecord, log_time: int) -> SimState:
    state = np.frombuffer(base64.b64decode(record.data, validate=True), dtype=np.dtype(record.dtype)).copy()
    return SimState(float(record.sim_time), record.step, record.spec, state, log_time)


def format_version(contents: mcap_scan.McapContents) -> int:
    """The log's format: its meta's ``recorder.version``, else its header's library; 1 when it says none."""
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is not None and channel.topic == "/episode/meta":
            try:
                version = json.loads(message.data).get("recorder", {}).get("version")
            except (ValueError, RecursionError, AttributeError):
                break
            if isinstance(version, int) and not isinstance(version, bool):
                return version
            break
    found = re.fullmatch(r"maple-agent recorder v(\d+)", contents.report.library or "")
    return int(found.group(1)) if found else 1


@dataclass
class _Parts:
    """What one pass over the messages collects, by channel."""

    version: int
    meta: dict = field(default_factory=dict)
    annotations: dict[str, records.ToolAnnotations] = field(default_factory=dict)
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
            if self.version >= 2:
                record = records.parse(topic, message.data) if topic in records.CHANNELS else None
            else:
                try:
                    body = json.loads(message.data)
                except (ValueError, RecursionError):
                    return  # reported by the schema check
                record = records_v1.parse(topic, body)
        except records.NotJson:
            return  # reported by the schema check
        except ValueError as error:  # RecordError; bad base64
            self.malformed.append(f"{topic} #{message.sequence}: {error}; left out")
            return
        try:
            if record is not None:
                self._take_record(topic, record, message.log_time)
        except (ValueError, TypeError) as error:  # bad base64 or dtype
            self.malformed.append(f"{topic} #{message.sequence}: {error}; left out")

    def _take_record(self, topic: str, record: Any, log_time: int) -> None:
        if topic == "/episode/meta":
            self.meta = _plain(record)
        elif topic == "/tool/schema":
            self.schemas[(record.tool, record.direction)] = record.schema_
            if record.direction == "call" and record.annotations is not None:
                self.annotations[record.tool] = record.annotations
        elif topic == "/tool/call":
            if record.step in self.calls:
                self.duplicates.append(record.step)
            self.calls[record.step] = (record, log_time)
        elif topic == "/tool/result":
            self.results[record.step] = (record, log_time)
        elif topic == "/episode/observation":
            self.observations.append(_observation(record, log_time))
        elif topic == "/perception/grasps":
            self.perceptions.append(_perception(record, log_time))
        elif topic == "/sim/state":
            self.states.append(_sim_state(record, log_time))
        elif topic == "/robot/joints":
            self.joints.append({"log_time": log_time, **_plain(record)})

    def category(self, tool: str) -> str:
        if self.version < 2:
            return records_v1.category(tool)
        annotations = self.annotations.get(tool)
        return annotations.category if annotations is not None else "other"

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
            error = None if result is None or result.error is None else result.error.model_dump(exclude_none=True)
            steps.append(
                Step(
                    step=number,
                    tool=call.tool,
                    attempt=call.attempt,
                    parent=call.parent,
                    args=call.args,
                    ok=None if result is None else result.ok,
                    result=None if result is None else result.result,
                    error=error,
                    duration_s=None if result is None else result.duration_s,
                    called_at=called_at / 1e9,
                    finished_at=None if finished_at is None else finished_at / 1e9,
                    category=self.category(call.tool),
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
    parts = _Parts(format_version(contents))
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
        tool_annotations=parts.annotations,
        format_version=parts.version,
        contents=contents,
        orphan_results=sorted(set(parts.results) - set(parts.calls)),
        duplicate_steps=parts.duplicates,
        malformed=parts.malformed,
        _raw=parts.raw,
    )
