"""Episode logs written by a process of their own: the control loop only hands them over.

Why: in the caller's process the recorder's encoding, chunking and compression cost the
control loop's thread several per cent of an episode (``maple-agent bench logging``), and a
thread cannot take it over, since Python on another thread competes for the GIL. So a
``ProcessRecorder`` pickles each call's arguments (a copy: the caller may reuse its arrays)
down a pipe to one long-lived writer process that runs an ``EpisodeRecorder`` per log.

Durability: ``tool_result`` returns only once the writer says the step is in the file
(``mcap.Writer.flush``: in the OS's hands), so a kill of the caller, of its process group
or of the writer loses no step whose call returned. The writer runs in a session of its
own, so a terminal hang-up, ``timeout``, Ctrl-C or a service stop that signals the
caller's group leaves it running: it reads the pipe to its end, writes it all, adds a
``/log`` error line and leaves the log unfinished (no footer) for ``maple-agent audit
--recover``, as a killed in-process recorder does. A writer that fails (a full disk) or
dies says so, and the caller raises ``RecorderError`` at that step's result or at
``close``; a writer that died is restarted for the next log.

It is started as ``python -P -c`` with this package's own folder first on its path, so
a stray ``maple_agent/`` in the current folder cannot run inside it.

Wire: both pipes carry frames, an 8-byte little-endian length and a pickle. To the
writer: ``(recorder id, method, args)``; back: ``("flushed", id, step)`` after each
step's result, ``("error", id, message)`` and ``("closed", id, bytes written, writer
CPU seconds, error or None)``.
"""

from __future__ import annotations

import dataclasses
import fcntl
import itertools
import os
import pickle
import queue
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from maple_agent.episode.feeding import caller_source, claim_log_file
from maple_agent.episode.recorder import _OPEN, LOG_LEVELS, EpisodeRecorder, RecorderError
from maple_agent.errors import ToolInputError
from maple_agent.types import Observation, Pose

HEADER = struct.Struct("<Q")
PIPE_BYTES = 1 << 20  # Linux's default limit for an unprivileged pipe: most of an observation in one write
SEND_EARLY_BYTES = 8 << 20  # a step that queues more than this is sent before its result
CLOSE_TIMEOUT_S = 120.0
STEP_TIMEOUT_S = 60.0  # a writer that has not confirmed a step by then is reported as failed
PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])  # the folder holding the maple_agent the caller runs
# The writer's entry point: this package's folder first on its path, never the current folder (-P).
BOOT = ("import sys; sys.path.insert(0, sys.argv[1]); from maple_agent.episode.writer_process import main; "
        "sys.exit(main())")


class WriterProcess:
    """The writer process: started on first use, shared by a caller process's recorders."""

    def __init__(self) -> None:
        self._process = subprocess.Popen(
            [sys.executable, "-P", "-c", BOOT, PACKAGE_ROOT],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            close_fds=True,
            start_new_session=True,  # a signal to the caller's process group must not take the log with it
        )
        self._out = self._process.stdin.fileno()
        self._in = self._process.stdout.fileno()
        for fd in (self._out, self._in):
            try:
                fcntl.fcntl(fd, getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
            except OSError:
                pass  # a smaller pipe only means more, shorter writes
        self._owner = os.getpid()  # a forked child must not write into its parent's pipe
        self._ids = itertools.count(1)
        self._send_lock = threading.Lock()
        self._reply_lock = threading.Lock()  # apart, so a close waiting for its reply holds up no one's sends
        self._replies: dict[int, list[tuple]] = {}

    @property
    def pid(self) -> int:
        return self._process.pid

    def alive(self) -> bool:
        return self._owner == os.getpid() and self._process.poll() is None

    def new_id(self) -> int:
        return next(self._ids)

    def send(self, frames: list[bytes]) -> None:
        """Write the frames (each from ``pack_frame``) in one go; blocks while the pipe is full."""
        data = memoryview(b"".join(frames))
        with self._send_lock:
            try:
                while data:
                    data = data[os.write(self._out, data):]
            except OSError as error:
                raise RecorderError(f"the episode writer process (pid {self.pid}) is gone: {error}",
                                    hint=self._exit_hint()) from error

    def replies(self, recorder_id: int, until: tuple[str, ...] = (), timeout_s: float = CLOSE_TIMEOUT_S) -> list[tuple]:
        """The replies that have come for ``recorder_id``; with ``until``, wait for one of those kinds."""
        deadline = time.monotonic() + timeout_s
        with self._reply_lock:
            while True:
                waiting = bool(until) and not any(r[0] in until for r in self._replies.get(recorder_id, []))
                wait = max(deadline - time.monotonic(), 0.0) if waiting else 0.0
                if not select.select([self._in], [], [], wait)[0]:
                    if waiting:
                        raise RecorderError(f"the episode writer process (pid {self.pid}) did not answer in "
                                            f"{timeout_s:.0f} s", hint=self._exit_hint())
                    break
                reply = self._read_reply()
                self._replies.setdefault(reply[1], []).append(reply)
            return self._replies.pop(recorder_id, [])

    def _read_reply(self) -> tuple:
        header = self._read(HEADER.size)
        return pickle.loads(self._read(HEADER.unpack(header)[0]))

    def _read(self, n: int) -> bytes:
        parts = []
        while n:
            part = os.read(self._in, n)
            if not part:
                raise RecorderError(f"the episode writer process (pid {self.pid}) ended", hint=self._exit_hint())
            parts.append(part)
            n -= len(part)
        return b"".join(parts)

    def _exit_hint(self) -> str:
        code = self._process.poll()
        return "Its error is on stderr above." if code not in (None, 0) else "A new log starts a new writer process."


_shared: WriterProcess | None = None
_shared_lock = threading.Lock()


def shared_writer() -> WriterProcess:
    """This process's writer, started on demand (again when it died, or in a forked child)."""
    global _shared
    with _shared_lock:
        if _shared is None or not _shared.alive():
            _shared = WriterProcess()
        return _shared


def pack_frame(message: tuple) -> bytes:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return HEADER.pack(len(data)) + data


class ProcessRecorder:
    """An ``EpisodeRecorder`` that writes in the writer process; the same calls.

    The caller's share of each call is a pickle; ``tool_result`` sends the step and
    returns once the writer has it in the file, ``close`` waits until the log is finished.
    """

    def __init__(self, path: str | Path, meta: dict, writer: WriterProcess | None = None) -> None:
        self.path = Path(path)
        claim_log_file(self.path).close()  # the name is taken now, as the in-process recorder takes it
        self._writer = writer or shared_writer()
        self._id = self._writer.new_id()
        self._lock = threading.Lock()
        self._frames: list[bytes] = []
        self._queued = 0
        self._closed = False
        self._error: str | None = None
        self.caller_seconds = 0.0  # time spent inside recorder calls on the caller's thread
        self.encoder_cpu_seconds = 0.0  # the writer process's CPU time for this log (known at close)
        self.bytes_written = 0
        self.steps_logged = 0  # step results the writer confirmed are in the file
        self._queue("open", (str(self.path), meta))
        self._send()
        _OPEN.add(self)

    @property
    def writer_pid(self) -> int:
        return self._writer.pid

    def tool_call(self, step: int, name: str, args: dict, attempt: int, parent: int | None, schema: dict,
                  annotations: dict | None = None) -> None:
        self._queue("tool_call", (step, name, args, attempt, parent, schema, annotations))

    def tool_result(self, step: int, name: str, result: dict, duration_s: float, schema: dict) -> None:
        """Hand the step over and wait until it is in the file: after this, no kill loses it."""
        self._queue("tool_result", (step, name, result, duration_s, schema))
        start = time.perf_counter()
        try:
            self._send()
            replies = self._writer.replies(self._id, until=("flushed", "error", "closed"), timeout_s=STEP_TIMEOUT_S)
        except RecorderError as error:
            self._error = self._error or error.message
            raise
        finally:
            self.caller_seconds += time.perf_counter() - start
        self._raise_reported(replies)

    def observation(self, observation_id: str, observation: Observation) -> None:
        self._queue("observation", (observation_id, _narrow_instance_ids(observation)))
        self._send()  # now, so the writer encodes its PNGs while the step goes on

    def perception(self, mask_id: str, camera: str, mask: np.ndarray, quality: np.ndarray | None, grasps: dict,
                   query: str | None = None, observation_id: str | None = None) -> None:
        self._queue("perception", (mask_id, camera, mask, quality, grasps, query, observation_id))

    def robot_state(self, sim_time: float, joints: dict[str, float], frames: dict[str, Pose],
                    sim_state: np.ndarray) -> None:
        """The hot path (10 calls per sim second): every number goes as one float64 buffer,
        which pickles 10x faster than the dict of small arrays (measured: 6 µs against 67 µs
        a call with the default scene's 6 frames)."""
        parts = [np.fromiter(joints.values(), float, len(joints))]
        for pose in frames.values():
            parts += (pose.position, pose.quat) if isinstance(pose, Pose) else pose
        state = np.asarray(sim_state, "<f8").ravel()
        packed = np.concatenate([*parts, state]).astype("<f8", copy=False)
        if packed.size != len(joints) + 7 * len(frames) + state.size:
            raise ToolInputError("a frame must be a Pose or (position[3], quat_wxyz[4])")
        self._queue("robot_state", (float(sim_time), tuple(joints), tuple(frames), packed.tobytes()))

    def log(self, level: str, message: str) -> None:
        """A ``/log`` line whose source is the caller's file and line, never the writer's."""
        if level not in LOG_LEVELS:
            raise ToolInputError(f"log level must be one of {sorted(LOG_LEVELS)}, got {level!r}")
        self._queue("log", (level, str(message), caller_source()))

    def close(self) -> None:
        """Send what is queued and wait until the writer has finished the log; idempotent."""
        if self._closed:
            return
        start = time.perf_counter()
        self._queue("close", ())
        self._closed = True
        _OPEN.discard(self)
        try:
            self._send()
            replies = self._writer.replies(self._id, until=("closed",))
        finally:
            self.caller_seconds += time.perf_counter() - start
        self._raise_reported(replies)

    def __enter__(self) -> ProcessRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _queue(self, method: str, args: tuple) -> None:
        start = time.perf_counter()
        if self._closed:
            raise RecorderError(f"the recorder of {self.path} is closed")
        if self._error is not None:
            raise RecorderError(f"writing {self.path} failed earlier: {self._error}")
        data = pack_frame((self._id, method, args))
        with self._lock:
            self._frames.append(data)
            self._queued += len(data)
            early = self._queued > SEND_EARLY_BYTES
        if early:
            self._send()
        self.caller_seconds += time.perf_counter() - start

    def _send(self) -> None:
        with self._lock:  # held through the write, so batches reach the pipe in the order they were queued
            frames, self._frames, self._queued = self._frames, [], 0
            if frames:
                try:
                    self._writer.send(frames)
                except RecorderError as error:
                    self._error = self._error or error.message  # later calls fail at once, not on a dead pipe
                    raise

    def _raise_reported(self, replies: list[tuple]) -> None:
        for reply in replies:
            if reply[0] == "flushed":
                self.steps_logged += 1
            elif reply[0] == "closed":
                _, _, self.bytes_written, self.encoder_cpu_seconds, error = reply
                self._error = self._error or error
            elif reply[0] == "error":
                self._error = self._error or reply[2]
        if self._error is not None:
            raise RecorderError(f"writing {self.path} failed: {self._error}")


def open_recorder(path: str | Path, meta: dict, in_process: bool = False):
    """The recorder the Toolbox uses: the writer process's, or with ``in_process`` the
    caller's own (``EpisodeRecorder``: no child process, more time on the control loop)."""
    return EpisodeRecorder(path, meta) if in_process else ProcessRecorder(path, meta)


def _narrow_instance_ids(observation: Observation) -> Observation:
    """Instance ids as uint8 where they fit (they always do on a tabletop): a quarter of
    the bytes through the pipe, and what the log stores anyway (mono8)."""
    views = {}
    for name, view in observation.views.items():
        ids = np.asarray(view.instance_ids)
        fits = ids.dtype != np.uint8 and ids.size and ids.min() >= 0 and ids.max() < 256
        views[name] = dataclasses.replace(view, instance_ids=ids.astype(np.uint8)) if fits else view
    return dataclasses.replace(observation, views=views)


# -- the writer process -------------------------------------------------------------------------
def _unpack_robot_state(recorder: EpisodeRecorder, sim_time: float, joint_names: tuple, frame_names: tuple,
                        packed: bytes) -> None:
    values = np.frombuffer(packed, "<f8")
    n, m = len(joint_names), 7 * len(frame_names)
    rows = values[n : n + m].reshape(-1, 7)
    frames = {name: (row[:3], row[3:]) for name, row in zip(frame_names, rows)}
    recorder.robot_state(sim_time, dict(zip(joint_names, values[:n].tolist())), frames, values[n + m :])


def _read_ahead(stream, calls: queue.Queue) -> None:
    """Empty the pipe as fast as the caller fills it, so the caller never waits on a full
    pipe while the writer is busy with an earlier step."""
    try:
        for call in _frames(stream):
            calls.put(call)
    finally:
        calls.put(None)


def _frames(stream):
    while True:
        header = stream.read(HEADER.size)
        if len(header) < HEADER.size:
            return
        (size,) = HEADER.unpack(header)
        data = stream.read(size)
        if len(data) < size:
            return  # the caller died mid-write: that call is the step in flight
        yield pickle.loads(data)


def serve(stream, reply) -> None:
    """Run calls until the caller's end of the pipe closes, then abandon the open logs."""
    recorders: dict[int, EpisodeRecorder] = {}
    cpu: dict[int, float] = {}
    failed: set[int] = set()
    calls: queue.Queue = queue.Queue()
    threading.Thread(target=_read_ahead, args=(stream, calls), daemon=True, name="episode-pipe").start()
    for recorder_id, method, args in iter(calls.get, None):
        start = time.process_time()
        try:
            if method == "open":
                recorders[recorder_id] = EpisodeRecorder(*args, claimed=True)
            elif method == "close":
                recorder = recorders.pop(recorder_id, None)
                error = None
                try:
                    if recorder is not None:
                        recorder.close()
                except Exception as exc:  # noqa: BLE001 - reported to the caller
                    error = f"{type(exc).__name__}: {exc}"
                size = recorder.bytes_written if recorder is not None else 0
                reply(("closed", recorder_id, size, cpu.pop(recorder_id, 0.0) + time.process_time() - start, error))
                failed.discard(recorder_id)
                continue
            elif method == "robot_state" and recorder_id in recorders:
                _unpack_robot_state(recorders[recorder_id], *args)
            elif method == "tool_result" and recorder_id in recorders:
                recorders[recorder_id].tool_result(*args)
                reply(("flushed", recorder_id, args[0]))
            elif recorder_id in recorders:
                getattr(recorders[recorder_id], method)(*args)
        except Exception as exc:  # noqa: BLE001 - reported to the caller, who raises it
            if recorder_id not in failed:
                failed.add(recorder_id)
                reply(("error", recorder_id, f"{type(exc).__name__}: {exc}"))
            broken = recorders.pop(recorder_id, None)
            if broken is not None:
                try:
                    broken.abandon(f"the recorder failed: {type(exc).__name__}: {exc}")
                except Exception:  # noqa: BLE001 - the file is what it is; the error is reported
                    pass
        cpu[recorder_id] = cpu.get(recorder_id, 0.0) + time.process_time() - start
    for recorder in recorders.values():
        recorder.abandon("the episode's process ended without closing its log (killed?): the log ends here")


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the caller's to handle; its logs are ours to finish
    try:
        # the log may wait; the control loop, whose core it shares when torch or rendering take both, may not
        os.nice(10)
    except OSError:
        pass
    sys.setswitchinterval(0.0005)  # the pipe's reader gets the GIL soon, so the caller's writes never wait long
    out = sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing but replies on the reply pipe

    gone = False

    def reply(message: tuple) -> None:
        nonlocal gone
        if gone:
            return
        try:
            out.write(pack_frame(message))
            out.flush()
        except OSError:  # the caller died: keep writing what its pipe still holds
            gone = True

    serve(sys.stdin.buffer, reply)
    return 0


if __name__ == "__main__":
    sys.exit(main())
