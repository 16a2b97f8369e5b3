"""The episode recorder: every call, result, image, mask, grasp and joint state of one
episode into one MCAP file that Foxglove opens as is (figures: ``maple-agent bench logging``).

* Images are protobuf through foxglove-sdk (far cheaper to encode than JSON + base64, and
  what Rerun converts); the agent's own data stays JSON with ``$ref``-free JSON Schemas.
* RGB is PNG level 1 without a row filter: lossless, since replay re-runs perception on the
  logged pixels, and the cheapest lossless encoding of flat-shaded renders.
* Depth is raw ``32FC1`` left to the chunk's zstd: bit-exact metres, and a table plane compresses well.
* Off the control loop: the Toolbox runs this in a writer process (``writer_process``). Here,
  PNG encoding runs on two background threads (``cv2.imencode`` releases the GIL); robot states
  are batched and serialised before the next other message; more than 4 observations in
  flight block (backpressure), and the file stays in log-time order.
* The full sim state goes to ``/sim/state`` at each step's first robot state, every
  ``sim_state_period`` of sim time and before any other message, so every step's end and
  every observation has its exact state.
* Durable per step: ``tool_result`` returns only once ``mcap.Writer.flush()`` has written its
  chunk, so a killed process loses at most the step in flight; ``audit --recover`` indexes
  such a file.

Channels: the JSON ones write the records of ``records`` and nothing else; images, masks,
``/tf`` and ``/log`` are foxglove protobuf (``channels``).
"""

from __future__ import annotations

import atexit
import base64
import dataclasses
import json
import math
import os
import threading
import time
import warnings
import weakref
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

from maple_agent.episode import records as rec
from maple_agent.episode.channels import FOXGLOVE_TYPES, JSON_SCHEMAS
from maple_agent.episode.encoding import (
    fox_stamp,
    inline_refs,
    mask_to_mono8,
    pose_values,
    raw_image,
    to_json,
    transform,
    transform_values,
    view_dict,
)
from maple_agent.episode.feeding import caller_source, claim_log_file
from maple_agent.episode.records import FORMAT_VERSION, Record, RecordError, build
from maple_agent.errors import MapleAgentError, ToolInputError
from maple_agent.types import Observation, Pose

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import foxglove.messages as fox

RECORDER_VERSION = FORMAT_VERSION
PNG_LEVEL = 1
# No PNG row filter: on flat-shaded renders it is ~2x faster than the adaptive filters and
# the files come out no bigger (measured: 1.2 ms / 16.8 KB against 2.8 ms / 21.1 KB at 320x240).
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL] + (
    [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE] if hasattr(cv2, "IMWRITE_PNG_FILTER") else []
)
CHUNK_SIZE = 8 * 1024 * 1024
MAX_PENDING_OBSERVATIONS = 4
ROBOT_BATCH = 256  # robot states serialised in one go at the latest
FRAME_TOLERANCE = 1e-5  # m and quaternion units: a frame that moved less is not sent again on /tf
SIM_STATE_PERIOD = 0.25  # s of sim time between full sim states during a motion
SIM_STATE_SPEC = "mjSTATE_INTEGRATION"
LOG_LEVELS = {"debug": fox.LogLevel.Debug, "info": fox.LogLevel.Info, "warning": fox.LogLevel.Warning,
              "error": fox.LogLevel.Error}


class RecorderError(MapleAgentError):
    """The episode log could not be written (disk full, closed recorder, bad path)."""

    kind = "recorder"
    default_hint = "Check that the log folder is writable and has space; the episode itself is unaffected."


_OPEN: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_open_recorders() -> None:
    """An interpreter that exits normally still finishes its logs (a killed one cannot)."""
    for recorder in list(_OPEN):
        try:
            recorder.close()
        except Exception:  # noqa: BLE001 - exiting anyway; the log stays recoverable
            pass


class EpisodeRecorder:
    """Writes one episode to ``path`` (MCAP, chunked, zstd), durable at every tool result.

    Fed by the Toolbox. PNG encoding runs on a background thread as soon as an
    observation arrives; everything else is serialised on the caller's thread (a few
    µs to tens of µs a message) so no Python-level work competes for the GIL during the
    control loop. ``tool_result`` waits for the step's images, closes the chunk and
    writes it. Errors writing the file raise ``RecorderError``.
    """

    def __init__(self, path: str | Path, meta: dict, *, claimed: bool = False) -> None:
        """``claimed``: the file exists, empty, made by whoever claimed the name for this
        episode (the caller of a ``ProcessRecorder``); otherwise it must not exist yet."""
        self.path = Path(path)
        if claimed:
            self._file = open(self.path, "r+b")
            self._file.truncate()
        else:
            self._file = claim_log_file(self.path)
        self._lock = threading.RLock()
        self._writer = Writer(self._file, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(profile="", library=f"maple-agent recorder v{RECORDER_VERSION}")
        self._encoder = ThreadPoolExecutor(max_workers=2, thread_name_prefix="episode-png")
        self._backlog: deque = deque()  # messages waiting behind an observation still being encoded
        self._channels: dict[str, int] = {}
        self._sequences: dict[str, int] = {}
        self._tool_schemas: dict[tuple[str, str], bytes] = {}
        self._last_time = 0
        self._closed = False
        self._broken: BaseException | None = None
        self._step: int | None = None
        self._observations = 0
        self._perceptions = 0
        self._last_state: tuple | None = None  # (sim time, step) of the last sim state written
        self._pending_state: tuple | None = None
        self._robots: list = []  # robot states queued for serialisation
        self._json_keys: dict[str, str] = {}
        self._published: dict[str, list[float]] = {}  # each frame's last pose on /tf
        self.sim_state_period = SIM_STATE_PERIOD
        self.caller_seconds = 0.0  # time spent inside recorder calls on the caller's thread
        self.encoder_cpu_seconds = 0.0  # CPU time of the PNG thread
        self.bytes_written = 0
        self.meta = self._full_meta(meta)
        with self._guard():
            keys = ("episode_id", "seed", "checkpoint_sha256", "started_at")
            self._writer.add_metadata("episode", {k: str(self.meta.get(k)) for k in keys})
            self._emit("/episode/meta", self._now(), to_json(self.meta), 0)
            self._writer.flush()
        _OPEN.add(self)

    # -- the contract ---------------------------------------------------------------------
    def tool_call(self, step: int, name: str, args: dict, attempt: int, parent: int | None, schema: dict,
                  annotations: dict | None = None) -> None:
        """``annotations``: the tool's (``Annotations.to_dict()``), logged with its schema."""
        with self._guard():
            now = self._now()
            parent = None if parent is None else int(parent)
            record = build(rec.ToolCall, step=int(step), tool=name, attempt=int(attempt), parent=parent,
                           args=args or {})
            self._step = record.step
            self._tool_schema(now, name, "call", schema, annotations)
            self._emit("/tool/call", now, _json(record), record.step)
            if int(attempt) > 1:
                self._log(now, "info", f"step {step}: {name} attempt {attempt} (retry of step {parent})")

    def tool_result(self, step: int, name: str, result: dict, duration_s: float, schema: dict) -> None:
        """Log the result and return once the whole step is written to the file."""
        with self._guard():
            now = self._now()
            result = dict(result or {})
            error = result.get("error") if isinstance(result.get("error"), dict) else None
            ok = bool(result.get("ok", error is None))
            record = build(rec.ToolResult, step=int(step), tool=name, ok=ok, result=result, error=error,
                           duration_s=float(duration_s))
            self._tool_schema(now, name, "result", schema)
            self._emit("/tool/result", now, _json(record), record.step)
            self._drain(block=True)
            self._writer.flush()

    def observation(self, observation_id: str, observation: Observation) -> None:
        """Every camera view: RGB (PNG, encoded on the background thread), depth, instance
        ids, calibration, and the cameras' poses on ``/tf``."""
        with self._guard():
            now = self._now()
            index = self._observations
            self._observations += 1
            views, pngs = {}, {}
            for name, view in observation.views.items():
                # One copy each, made here so the caller may reuse its arrays: BGR for the PNG
                # thread, the raw images already serialised.
                bgr = cv2.cvtColor(np.ascontiguousarray(view.rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
                pngs[name] = self._encoder.submit(self._png, bgr)
                depth = raw_image(now, name, np.asarray(view.depth, dtype="<f4"), "32FC1")
                ids = np.asarray(view.instance_ids)
                if ids.size == 0 or (ids.min() >= 0 and ids.max() < 256):
                    instances = raw_image(now, name, ids.astype(np.uint8), "mono8")
                else:
                    instances = raw_image(now, name, ids.clip(0, 65535).astype("<u2"), "16UC1")
                views[name] = (depth, instances, view.intrinsics, view.pose)
            record = build(
                rec.ObservationRecord,
                observation_id=str(observation_id),
                index=index,
                step=self._step,
                time=float(observation.time),
                cameras=list(views),
                poses={n: view_dict(v.pose) for n, v in observation.views.items()},
                intrinsics={n: dataclasses.asdict(v.intrinsics) for n, v in observation.views.items()},
                joint_positions=np.asarray(observation.joint_positions, float).tolist(),
                jaw_width=float(observation.jaw_width),
            )
            self._emit("/episode/observation", now, _json(record), index)
            self._backlog.append(("observation", now, index, views, pngs))
            if sum(1 for item in self._backlog if item[0] == "observation") > MAX_PENDING_OBSERVATIONS:
                self._drain(block=True)  # backpressure: never more than a few frames in memory

    def perception(self, mask_id: str, camera: str, mask: np.ndarray, quality: np.ndarray | None, grasps: dict,
                   query: str | None = None, observation_id: str | None = None) -> None:
        """A mask, its quality map and its grasps (a ``records.Grasps``); ``query`` and
        ``observation_id`` are the mask's own (``MaskRecord``), the grasps' query by default."""
        with self._guard():
            now = self._now()
            record = build(rec.PerceptionRecord, mask_id=str(mask_id), index=self._perceptions, camera=str(camera),
                           step=self._step,
                           observation_id=observation_id,
                           query=query if query is not None else (grasps or {}).get("query"),
                           has_quality=quality is not None, grasps=grasps or {})
            index = self._perceptions
            self._perceptions += 1
            self._emit("/perception/mask", now, raw_image(now, str(camera), mask_to_mono8(mask), "mono8"), index)
            if quality is not None:
                self._emit("/perception/quality", now,
                           raw_image(now, str(camera), np.asarray(quality, dtype="<f4"), "32FC1"), index)
            self._emit("/perception/grasps", now, _json(record), index)

    def robot_state(self, sim_time: float, joints: dict[str, float], frames: dict[str, Pose],
                    sim_state: np.ndarray) -> None:
        """Joint positions, frames (``Pose``, or ``(position, quat_wxyz)``, cheaper to build)
        and the full sim state (``mj_getState``).

        The hot path (one call per ``ROBOT_STATE_PERIOD`` of sim time inside the control loop): the values are
        copied and queued, and serialised in one warm batch before the next other message
        (at the latest the step's result). ``/robot/joints`` gets every call, ``/tf`` the
        frames that moved since they were last sent; ``/sim/state`` gets one every
        ``sim_state_period`` s of sim time, the first of each step, and the last before any
        other message, so the end of every step and every observation has its exact state in
        the log.
        """
        start = time.perf_counter()
        with self._lock:
            self._refuse_if_unusable()
            try:
                flat = [(name, pose_values(pose)) for name, pose in frames.items()]
                self._robots.append((self._now(), float(sim_time), self._step, list(joints.items()), flat,
                                     np.array(sim_state, dtype="<f8", copy=True)))
                if len(self._robots) >= ROBOT_BATCH:
                    self._serialize_robots()
            except OSError as error:
                self._broken = error
                raise RecorderError(f"writing {self.path} failed: {error}") from error
            finally:
                self.caller_seconds += time.perf_counter() - start

    def _serialize_robots(self) -> None:
        batch, self._robots = self._robots, []
        for now, sim_time, step, joints, frames, array in batch:
            self._emit_robot("/robot/joints", now, self._joints_json(sim_time, step, joints))
            moved = [(name, values) for name, values in frames if self._moved(name, values)]
            if moved:
                stamp = fox_stamp(now)
                transforms = [transform_values(stamp, name, values) for name, values in moved]
                self._emit_robot("/tf", now, fox.FrameTransforms(transforms=transforms).encode())
            state = (now, sim_time, step, array)
            last = self._last_state
            if last is None or last[1] != step or sim_time >= last[0] + self.sim_state_period or sim_time < last[0]:
                self._pending_state = None
                self._write_state(state)
            else:
                self._pending_state = state

    def _moved(self, name: str, values: list[float]) -> bool:
        """Whether a frame moved since it was last on ``/tf`` (a viewer keeps each frame's
        latest transform, so the objects resting on the table are sent once, not 10x a second)."""
        last = self._published.get(name)
        if last is not None and max(abs(a - b) for a, b in zip(values, last)) < FRAME_TOLERANCE:
            return False
        self._published[name] = values
        return True

    def _joints_json(self, sim_time: float, step: int | None, joints: list[tuple[str, float]]) -> bytes:
        """``{"sim_time", "step", "joints"}`` formatted by hand (3x faster than json.dumps)."""
        values = [float(v) for _, v in joints]
        if not (math.isfinite(sim_time) and all(map(math.isfinite, values))):
            return to_json({"sim_time": sim_time, "step": step,
                            "joints": {name: v for (name, _), v in zip(joints, values)}})
        keys = self._json_keys
        parts = []
        for (name, _), value in zip(joints, values):
            key = keys.get(name)
            if key is None:
                key = keys[name] = json.dumps(str(name))
            parts.append(f"{key}:{value!r}")
        number = "null" if step is None else str(step)
        return f'{{"sim_time":{sim_time!r},"step":{number},"joints":{{{",".join(parts)}}}}}'.encode()

    def log(self, level: str, message: str, source: tuple[str, int] | None = None) -> None:
        """A ``/log`` line; ``source`` (file, line), given by a ``ProcessRecorder``, defaults to the caller's."""
        if level not in LOG_LEVELS:
            raise ToolInputError(f"log level must be one of {sorted(LOG_LEVELS)}, got {level!r}")
        source = source or caller_source()
        with self._guard():
            self._log(self._now(), level, str(message), source)

    def close(self) -> None:
        """Write what is pending, the summary and the footer; idempotent."""
        self._end(self._writer.finish)

    def abandon(self, reason: str) -> None:
        """Write what is pending and a last ``/log`` error line saying why, then close the
        file without the summary and footer: the log stays "unfinished", as the episode
        was, for ``maple-agent audit --recover``."""
        self._end(self._writer.flush, reason)

    def _end(self, last_write, reason: str | None = None) -> None:
        """Close once: pending robot states, the last sim state and images, then ``last_write``."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            _OPEN.discard(self)
            try:
                if self._broken is None:
                    if reason is not None:
                        self._log(self._now(), "error", reason)
                    if self._robots:
                        self._serialize_robots()
                    if self._pending_state is not None:
                        self._write_state(self._pending_state)
                        self._pending_state = None
                    self._drain(block=True)
                    last_write()
            except OSError as error:
                raise RecorderError(f"finishing the episode log {self.path} failed: {error}") from error
            finally:
                self._encoder.shutdown(wait=True)
                self._file.close()
                self.bytes_written = self.path.stat().st_size

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------
    @contextmanager
    def _guard(self):
        """One call: serialised, timed, refused once closed or broken, errors typed."""
        start = time.perf_counter()
        with self._lock:
            self._refuse_if_unusable()
            try:
                self._drain(block=False)
                yield
            except RecordError as error:  # refused before anything was written: the log goes on
                raise RecorderError(f"not a valid log record: {error}") from None
            except RecorderError as error:
                self._broken = error
                raise
            except OSError as error:
                self._broken = error
                raise RecorderError(f"writing {self.path} failed: {error}") from error
            finally:
                self.caller_seconds += time.perf_counter() - start

    def _refuse_if_unusable(self) -> None:
        if self._closed:
            raise RecorderError(f"the recorder of {self.path} is closed")
        if self._broken is not None:
            raise RecorderError(f"writing {self.path} failed earlier: {self._broken}") from self._broken

    def _full_meta(self, meta: dict) -> dict:
        meta = dict(meta or {})
        meta.setdefault("episode_id", self.path.stem)
        meta.setdefault("started_at", datetime.now(timezone.utc).isoformat())
        meta["recorder"] = {
            "version": RECORDER_VERSION,
            "rgb": f"foxglove.CompressedImage png level {PNG_LEVEL}, no row filter",
            "depth": "foxglove.RawImage 32FC1 metres",
            "mask": "foxglove.RawImage mono8 probability x 255",
            "quality": "foxglove.RawImage 32FC1",
            "sim_state": SIM_STATE_SPEC,
            "compression": "zstd",
        }
        try:
            return build(rec.EpisodeMeta, **json.loads(to_json(meta))).model_dump()
        except RecordError as error:
            raise RecorderError(f"the episode's meta is not an EpisodeMeta: {error}") from None

    def _now(self) -> int:
        """Wall-clock ns, strictly increasing across all calls (one clock for all channels)."""
        self._last_time = max(time.time_ns(), self._last_time + 1)
        return self._last_time

    def _png(self, bgr: np.ndarray) -> bytes:
        cpu = time.thread_time()  # two workers may add at once; a lost update only skews a statistic
        ok, png = cv2.imencode(".png", bgr, PNG_PARAMS)
        self.encoder_cpu_seconds += time.thread_time() - cpu
        if not ok:
            raise RecorderError("PNG encoding failed")
        return png.tobytes()

    def _tool_schema(self, now: int, tool: str, direction: str, schema: dict | None,
                     annotations: dict | None = None) -> None:
        inlined = inline_refs(schema or {})
        encoded = to_json([inlined, annotations])
        if self._tool_schemas.get((tool, direction)) != encoded:
            self._tool_schemas[(tool, direction)] = encoded
            record = build(rec.ToolSchema, tool=tool, direction=direction, schema=inlined, annotations=annotations)
            self._emit("/tool/schema", now, _json(record), 0)

    def _log(self, log_time: int, level: str, message: str, source: tuple[str, int] | None = None) -> None:
        """``source``: where the line was logged; the recorder's own lines name their line here."""
        file, line = source or caller_source()
        data = fox.Log(
            timestamp=fox_stamp(log_time), level=LOG_LEVELS[level], message=message, name="maple_agent",
            file=os.path.basename(file), line=int(line)
        ).encode()
        self._emit("/log", log_time, data)

    def _write_state(self, state: tuple) -> None:
        log_time, sim_time, step, array = state
        self._last_state = (sim_time, step)
        record = build(rec.SimStateRecord, sim_time=sim_time, step=step, spec=SIM_STATE_SPEC, size=int(array.size),
                       dtype="<f8",
                       data=base64.b64encode(array.tobytes()).decode())
        self._emit_robot("/sim/state", log_time, _json(record))

    def _emit(self, topic: str, log_time: int, data: bytes, sequence: int | None = None) -> None:
        """Any message but the robot's: queued robot states and the latest sim state go first."""
        if self._robots:
            self._serialize_robots()
        if self._pending_state is not None:
            state, self._pending_state = self._pending_state, None
            self._write_state(state)
        self._emit_robot(topic, log_time, data, sequence)

    def _emit_robot(self, topic: str, log_time: int, data: bytes, sequence: int | None = None) -> None:
        """Into the chunk now, or behind an observation still being encoded (file order = log-time order)."""
        if self._backlog:
            self._backlog.append(("message", topic, log_time, data, sequence))
        else:
            self._add(topic, log_time, data, sequence)

    def _drain(self, block: bool) -> None:
        while self._backlog:
            item = self._backlog[0]
            if item[0] == "observation":
                _, log_time, index, views, pngs = item
                if not block and not all(f.done() for f in pngs.values()):
                    return
                self._write_observation(log_time, index, views, {name: f.result() for name, f in pngs.items()})
            else:
                self._add(*item[1:])
            self._backlog.popleft()

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is not None:
            return channel
        if topic in JSON_SCHEMAS:
            name, schema = JSON_SCHEMAS[topic]
            schema_id = self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
            channel = self._writer.register_channel(topic, "json", schema_id)
        else:
            kind = topic.rsplit("/", 1)[-1]
            schema = FOXGLOVE_TYPES[kind].get_schema()
            schema_id = self._writer.register_schema(schema.name, schema.encoding, bytes(schema.data))
            channel = self._writer.register_channel(topic, "protobuf", schema_id)
        self._channels[topic] = channel
        return channel

    def _add(self, topic: str, log_time: int, data: bytes, sequence: int | None = None) -> None:
        if sequence is None:
            sequence = self._sequences.get(topic, 0)
            self._sequences[topic] = sequence + 1
        self._writer.add_message(self._channel(topic), log_time=log_time, data=data, publish_time=log_time,
                                 sequence=sequence)

    def _write_observation(self, log_time: int, index: int, views: dict, pngs: dict[str, bytes]) -> None:
        transforms = []
        stamp = fox_stamp(log_time)
        for name, (depth, instances, intrinsics, pose) in views.items():
            image = fox.CompressedImage(timestamp=stamp, frame_id=name, data=pngs[name], format="png")
            self._add(f"/camera/{name}/image", log_time, image.encode(), index)
            self._add(f"/camera/{name}/depth", log_time, depth, index)
            self._add(f"/camera/{name}/instances", log_time, instances, index)
            i = intrinsics
            calibration = fox.CameraCalibration(
                timestamp=stamp,
                frame_id=name,
                width=int(i.width),
                height=int(i.height),
                distortion_model="plumb_bob",
                D=[0.0] * 5,
                K=[i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0],
                R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P=[i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            )
            self._add(f"/camera/{name}/calibration", log_time, calibration.encode(), index)
            transforms.append(transform(stamp, name, pose))
        self._add("/tf", log_time, fox.FrameTransforms(transforms=transforms).encode())


def _json(record: Record) -> bytes:
    """A record as the log's JSON (field aliases, non-finite floats as strings, as ``to_json``)."""
    return to_json(record.model_dump(by_alias=True))
