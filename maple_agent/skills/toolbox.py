"""The Toolbox: the one door to the robot's skills, for Python, plans, LLM planners and MCP.

Every call passes ``Toolbox.call``: the registry validates and runs the skill, and the
same place numbers the step, times it and feeds the episode recorder (call, result,
observations, masks and grasps as they are stored, joint states during motions, log
lines). No skill has to remember to log.

>>> world = World(); world.reset(seed=3, n_objects=4)
>>> toolbox = Toolbox(world, log_dir="logs")
>>> found = toolbox.detect_grasp(query="the red can")      # typed: DetectGraspOutput
>>> toolbox.call("execute_grasp", {"grasp_id": found.grasps[0].grasp_id})   # JSON: {"ok": ...}
"""

from __future__ import annotations

import ctypes
import inspect
import json
import logging
import os
import sys
import time
import warnings
import weakref
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

import maple_agent.skills.manipulation  # noqa: F401  (registers the manipulation tools)
import maple_agent.skills.perception  # noqa: F401  (registers the perception tools)
from maple_agent.control.motions import Motions
from maple_agent.episode.feeding import (
    ROBOT_STATE_PERIOD,
    episode_path,
    log_plumbing,
    new_episode_id,
    package_versions,
    safe_episode_id,
)
from maple_agent.episode.log_status import LogStatus, log_status
from maple_agent.episode.writer_process import ProcessRecorder
from maple_agent.errors import MapleAgentError, NotAllowed, ToolInputError
from maple_agent.skills.registry import (
    ARGUMENT_BOUNDS,
    ERROR_RESULT_SCHEMA,
    REGISTRY,
    Registry,
    Skill,
    SkillContext,
    clip,
    error_result,
    parse_raw_args,
)
from maple_agent.skills.store import GraspRecord, HandleStore, MaskRecord
from maple_agent.types import Grasp6D
from maple_agent.world.world import World

log = logging.getLogger("maple_agent")
log.addHandler(logging.NullHandler())  # a library logs; the application decides where to

CHECKPOINT_ENV = "MAPLE_AGENT_CHECKPOINT"  # overrides the shipped checkpoint when no checkpoint= is given
# glibc's malloc_trim (None elsewhere): see Toolbox.close
_MALLOC_TRIM = getattr(ctypes.CDLL(None), "malloc_trim", None) if sys.platform == "linux" else None
LOGGED_RAW_CHARS = 4096  # refused raw arguments are logged up to here: the record stays, a 10 MB attack does not
UNKNOWN_TOOL_SCHEMA = {"type": "object", "description": "arguments of an unknown tool"}


class _TrimWhenReleased:
    """A Toolbox's last attribute, dropped after the others when the Toolbox is let go, so that
    glibc's heap is trimmed once the episode's views, masks and IK are freed. ``close`` trims
    too, but its caller still holds the Toolbox then, so those pages stayed resident until the
    next episode's close (bench soak: samples 10-20 MiB high after a failed pick or at random,
    on 1 in 4 episodes or so; with this the RSS follows what is allocated)."""

    __slots__ = ()

    def __del__(self, trim=_MALLOC_TRIM) -> None:
        if trim is not None:
            trim(0)


class ToolError(MapleAgentError):
    """A typed method's tool returned an error result; ``kind`` is the result's kind."""

    def __init__(self, tool: str, kind: str, message: str, hint: str = "", details: dict | None = None) -> None:
        super().__init__(f"{tool}: {message}", hint, details)
        self.kind = kind
        self.tool = tool


@dataclass(frozen=True)
class CallRecord:
    """One step of the episode: a tool call and its result."""

    step: int
    name: str
    args: Any
    attempt: int
    parent: int | None
    result: dict
    duration_s: float

    @property
    def ok(self) -> bool:
        return bool(self.result.get("ok"))

    @property
    def error_kind(self) -> str | None:
        return None if self.ok else self.result.get("error", {}).get("kind")


def resolve_checkpoint(checkpoint: str | Path | None) -> Path:
    """The checkpoint to load: the argument, else ``$MAPLE_AGENT_CHECKPOINT``, else the shipped one."""
    if checkpoint is not None:
        return Path(checkpoint)
    if os.environ.get(CHECKPOINT_ENV):
        return Path(os.environ[CHECKPOINT_ENV])
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint

    return shipped_checkpoint()


def _file_sha256(path: Path) -> str | None:
    if not path.is_file():
        return None
    from maple_agent.perception.maplegrasp.checkpoint import sha256

    return sha256(path)


def _jsonable(args: Any) -> Any:
    """Arguments as logged: what the caller sent, made JSON-safe (NaN as a string, objects as repr)."""
    try:
        json.dumps(args, allow_nan=False)
        return args
    except (TypeError, ValueError):
        if isinstance(args, dict):
            return {str(k): _jsonable(v) for k, v in args.items()}
        if isinstance(args, (list, tuple)):
            return [_jsonable(v) for v in args]
        if isinstance(args, (bytes, bytearray)):
            return args.decode("utf-8", "replace")
        return repr(args)


def _logged_args(args: Any) -> dict:
    """The call's arguments as the log keeps them: always an object (a JSON string parsed;
    anything refused under ``_raw``, clipped when long or too deep to log, with why)."""
    try:
        return _jsonable(parse_raw_args(args))
    except MapleAgentError as error:
        return {"_raw": _logged_raw(args), "_refused": clip(error.message)}


def _logged_raw(args: Any) -> Any:
    if isinstance(args, (bytes, bytearray)):
        args = args.decode("utf-8", "replace")
    if isinstance(args, str):
        return clip(args, LOGGED_RAW_CHARS)
    try:
        ARGUMENT_BOUNDS.check(args)
    except ToolInputError:
        return f"<{type(args).__name__} out of bounds>"
    return _jsonable(args)


def _weakly(method: Callable[..., None]) -> Callable[..., None]:
    """``method`` of a Toolbox as a callback that does not keep the Toolbox alive (a no-op once it is gone)."""
    ref = weakref.WeakMethod(method)

    @log_plumbing  # a log line's source is the skill that logged, not this hop
    def call(*args: Any) -> None:
        bound = ref()
        if bound is not None:
            bound(*args)

    return call


def _load_detector(checkpoint_path: Path, log_line: Callable[[str, str], None]):
    from maple_agent.perception.detector import MapleDetector

    detector = MapleDetector(checkpoint_path)
    log_line("info", f"loaded MapleGrasp from {checkpoint_path} (sha256 {detector.sha256[:12]})")
    return detector


def _logged_name(name: Any) -> str:
    """The tool name as logged: a string, short, whatever the caller passed."""
    return clip(name, 100) if isinstance(name, str) else f"<{type(name).__name__}>"


class Toolbox:
    """The robot's skills as typed tools over one world, for one episode.

    ``log_dir``: where ``<episode_id>.mcap`` goes (None: no log), written by the shared
    writer process (``maple_agent.episode.writer_process``). ``recorder``: a recorder
    object to use instead (duck-typed; e.g. an in-process
    ``maple_agent.episode.recorder.EpisodeRecorder``). ``checkpoint``: the MapleGrasp
    weights (default ``$MAPLE_AGENT_CHECKPOINT`` or the shipped file), loaded on the first
    perception call (``detector``: an already loaded ``MapleDetector`` to share between
    episodes). ``mask_source``: the second mask source (a ``MaskSource``: SAM, Molmo, an
    HTTP service; default the built-in zero-shot ``ProposalSource``). ``plan``: recorded
    in the episode's meta. ``allow``: the only tools this caller may call (None: all); a
    call to any other is refused as ``not_allowed`` and logged like every call.
    """

    def __init__(
        self,
        world: World,
        log_dir: str | Path | None = "logs",
        checkpoint: str | Path | None = None,
        recorder: Any = None,
        episode_id: str | None = None,
        *,
        allow: Iterable[str] | None = None,
        plan: dict | None = None,
        motions: Motions | None = None,
        detector: Any = None,
        mask_source: Any = None,
        registry: Registry = REGISTRY,
    ) -> None:
        if world.model is None:
            raise MapleAgentError("the world has no scene yet",
                                  hint="call world.reset(seed=...) before making a Toolbox")
        self.world = world
        self.registry = registry
        self.allow = None if allow is None else frozenset(allow)
        unknown = sorted((self.allow or set()) - set(registry.names()))
        if unknown:
            raise ToolInputError(f"the allowlist names unknown tools {', '.join(unknown)}; tools: "
                                 f"{', '.join(registry.names())}")
        self.episode_id = safe_episode_id(episode_id) if episode_id is not None else new_episode_id()
        self.checkpoint_path = resolve_checkpoint(checkpoint)
        self.motions = motions or Motions(world)
        self.store = HandleStore(self.episode_id, scene=lambda: world.resets)
        self.history: list[CallRecord] = []
        self._step = 0
        self._last_state_time = -np.inf
        self.recorder_error: str | None = None  # the first failure of the episode log, if any
        self.log_path: Path | None = None
        self.recorder = recorder if recorder is not None else self._make_recorder(log_dir, plan)
        # The context, store and motions call back into the Toolbox weakly: strong callbacks
        # made a cycle that only a full GC collection frees, rare in a long-lived process,
        # which then carried every finished episode's views, masks and IK (bench soak: RSS
        # +15 to +30 % over 60 episodes, +27 % over 200); now a dropped Toolbox goes at once.
        log_line = _weakly(self.log)
        self.context = SkillContext(world, self.motions, self.store,
                                    partial(_load_detector, self.checkpoint_path, log_line),
                                    log_line, _detector=detector, mask_source=mask_source)
        self._warn_unswept()
        self.store.listeners.append(_weakly(self._on_store))
        self._previous_tick = self.motions.on_tick
        self.motions.on_tick = _weakly(self._on_tick)
        # Last, so that it goes last when the Toolbox is let go: see _TrimWhenReleased.
        self._trim_when_released = _TrimWhenReleased()

    # -- recorder ----------------------------------------------------------------------------
    def meta(self, plan: dict | None = None) -> dict:
        scene = self.world.scene
        return {
            "episode_id": self.episode_id,
            "seed": scene.seed if scene is not None else None,
            "scene": scene.to_dict() if scene is not None else None,
            "plan": plan,
            "checkpoint": str(self.checkpoint_path),
            "checkpoint_sha256": _file_sha256(self.checkpoint_path),
            "versions": package_versions(),
        }

    def _make_recorder(self, log_dir: str | Path | None, plan: dict | None) -> Any:
        if log_dir is None:
            return None
        folder = Path(log_dir)
        folder.mkdir(parents=True, exist_ok=True)
        self.log_path = episode_path(folder, self.episode_id)
        return ProcessRecorder(self.log_path, self.meta(plan))

    @log_plumbing
    def _record(self, method: str, *args: Any) -> None:
        """Call a recorder hook; a failing recorder is reported once and never stops the robot.

        The episode runs on when its log fails: stopping would leave the arm mid-motion,
        perhaps holding an object, and would not bring the log back. The failure is kept in
        ``recorder_error`` and ``log_status()`` so the caller can tell its user."""
        if self.recorder is None:
            return
        try:
            getattr(self.recorder, method)(*args)
        except Exception as error:  # the log must not take the robot down with it
            if self.recorder_error is None:
                self.recorder_error = f"{method}: {type(error).__name__}: {error}"
                warnings.warn(f"episode recorder failed in {method}: {type(error).__name__}: {error}", RuntimeWarning,
                              stacklevel=3)

    def log_status(self) -> LogStatus | None:
        """Whether the episode log holds every step so far (None: no log); after ``close``, final."""
        path = self.log_path or getattr(self.recorder, "path", None)
        return log_status(path, self._step, self.recorder_error) if path is not None or self.recorder_error else None

    def _on_store(self, kind: str, handle: str, value: Any) -> None:
        if kind == "obs":
            self._robot_state()  # the exact state of what the cameras saw, logged before it, for replay
            self._record("observation", handle, value)
        elif kind == "mask":
            self._record("perception", handle, value.camera, value.mask, value.quality, value.grasps, value.query,
                         value.observation_id)

    def _robot_state(self) -> None:
        self._record("robot_state", *self.world.snapshot())

    def _on_tick(self, world: World) -> None:
        if self._previous_tick is not None:
            self._previous_tick(world)
        if self.recorder is not None and world.time - self._last_state_time >= ROBOT_STATE_PERIOD - 1e-9:
            self._last_state_time = world.time
            self._robot_state()

    @log_plumbing
    def log(self, level: str, message: str) -> None:
        """A line in the episode log (and Python's logging): ``info``, ``warning`` or ``error``;
        the log names the caller's file and line as its source."""
        if level not in ("info", "warning", "error"):
            raise ValueError(f"log level must be info, warning or error, got {level!r}")
        log.log({"info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}[level], "[%s] %s",
                self.episode_id, message)
        self._record("log", level, message)

    # -- perception model --------------------------------------------------------------------------
    @property
    def detector(self):
        """The MapleGrasp detector (loaded now if no tool needed it yet)."""
        return self.context.detector

    def _warn_unswept(self) -> None:
        """τ belongs to the checkpoint it was swept for; say so when they differ."""
        swept = self.context.ensemble.checkpoint_sha256
        if swept and swept != _file_sha256(self.checkpoint_path):
            self.log("warning", f"ensembling's τ = {self.context.ensemble.threshold} was swept for another checkpoint "
                                f"({swept[:12]}…); re-run `maple-agent eval ensemble-sweep` for "
                                f"{self.checkpoint_path.name}")

    # -- the one door ---------------------------------------------------------------------------
    def call(self, name: str, args: Any = None, *, attempt: int = 1, parent: int | None = None) -> dict:
        """Run tool ``name`` with raw JSON ``args`` (a dict or a JSON string); always a result dict."""
        self._step += 1
        step = self._step
        self.store.sync()  # a reset of the world since the last call retires every handle
        try:
            skill = self.registry.get(name)
            if self.allow is not None and name not in self.allow:
                raise NotAllowed(f"tool {name!r} is not on this caller's allowlist ({', '.join(sorted(self.allow))})")
        except MapleAgentError as error:
            skill = None
            result = error_result(error)
        input_schema = skill.input_schema if skill else UNKNOWN_TOOL_SCHEMA
        result_schema = skill.result_schema if skill else ERROR_RESULT_SCHEMA
        logged_args, logged_name = _logged_args(args), _logged_name(name)
        annotations = skill.annotations.to_dict() if skill else None
        self._record("tool_call", step, logged_name, logged_args, attempt, parent, input_schema, annotations)
        start = time.perf_counter()
        if skill is not None:
            result = skill.run(self.context, args)
        duration = time.perf_counter() - start
        # The state after a motion and the failure's line go before the result, so they are
        # in the step's flush: once the result is logged, the whole step is.
        if self.recorder is not None and skill is not None and not skill.annotations.reads_only:
            self._robot_state()  # the state after every motion step, for replay
        if not result["ok"]:
            error = result["error"]
            self.log("warning", f"step {step} {logged_name} failed: {error['kind']}: {error['message']}")
        self._record("tool_result", step, logged_name, result, duration, result_schema)
        self.history.append(CallRecord(step, logged_name, logged_args, attempt, parent, result, duration))
        return result

    @property
    def last_step(self) -> int:
        return self._step

    def skill(self, name: str) -> Skill:
        return self.registry.get(name)

    def available(self, name: str) -> bool:
        return name in self.registry and self.registry.get(name).available and self.allows(name)

    def allows(self, name: str) -> bool:
        """Whether this caller may call ``name`` (the allowlist; every tool when there is none)."""
        return self.allow is None or name in self.allow

    def skills(self) -> list[Skill]:
        """The tools this caller may call, in registration order."""
        return [s for s in self.registry if self.allows(s.name)]

    def tools(self) -> list[dict]:
        """Every allowed tool's manifest: name, description, availability, annotations, input and output schema."""
        return [s.to_manifest() for s in self.skills()]

    # -- grasps and masks from elsewhere (other grasp sources, tests) -------------------------------
    def add_grasp(self, grasp: Grasp6D, observation_id: str | None = None, mask_id: str | None = None,
                  camera: str = "overhead", source: str = "external") -> str:
        """Store a grasp computed outside the tools (another grasp generator) and return its handle."""
        return self.store.put_grasp(GraspRecord(grasp, observation_id, mask_id, camera, None, 0, source))

    def add_mask(self, observation_id: str, mask: np.ndarray, camera: str = "overhead",
                 source: str = "external") -> str:
        """Store a mask computed outside the tools (another mask source) and return its handle."""
        view = self.store.view(observation_id, camera)
        mask = np.asarray(mask, dtype=np.float32)
        if mask.shape != view.depth.shape:
            raise ValueError(f"mask shape {mask.shape} differs from the view's {view.depth.shape}")
        return self.store.put_mask(MaskRecord(observation_id, camera, mask, 1.0, None, None, {}, source))

    # -- lifecycle ---------------------------------------------------------------------------------
    def close(self) -> None:
        """Close the episode log; the world stays as it is."""
        self.motions.on_tick = self._previous_tick
        if self.recorder is not None:
            self._record("close")
            self.recorder = None
        if _MALLOC_TRIM is not None:
            # An episode's big passing buffers (activations, images, pickled steps) land in
            # glibc's heap once its mmap threshold has risen, and their pages stay resident
            # when freed, more of them episode after episode (bench soak, 200 episodes: +3.1 %
            # without this, +1.8 % with, ~35 MiB lower). It takes ~1 ms; the next episode's
            # extra page faults cost no CPU we could measure.
            _MALLOC_TRIM(0)

    def __enter__(self) -> Toolbox:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- typed methods, one per tool -------------------------------------------------------------------
def _typed_method(skill: Skill):
    name = skill.name

    def method(self: Toolbox, **kwargs: Any):
        result = self.call(name, kwargs)
        if not result["ok"]:
            error = result["error"]
            raise ToolError(name, error["kind"], error["message"], error["hint"], error.get("details"))
        payload = {k: v for k, v in result.items() if k != "ok"}
        return self.registry.get(name).output_model.model_validate(payload)

    parameters = [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
    for field_name, info in skill.input_model.model_fields.items():
        default = inspect.Parameter.empty if info.is_required() else info.get_default(call_default_factory=True)
        parameters.append(inspect.Parameter(field_name, inspect.Parameter.KEYWORD_ONLY, default=default,
                                            annotation=info.annotation))
    method.__signature__ = inspect.Signature(parameters, return_annotation=skill.output_model)
    method.__name__ = name
    method.__qualname__ = f"Toolbox.{name}"
    method.__doc__ = (f"{skill.description}\n\nReturns {skill.output_model.__name__}; raises ToolError on a typed "
                      "error result.")
    return method


def _install_typed_methods() -> None:
    for skill in REGISTRY:
        if hasattr(Toolbox, skill.name) and not getattr(getattr(Toolbox, skill.name), "_generated", False):
            raise RuntimeError(f"tool {skill.name!r} would shadow Toolbox.{skill.name}")
        method = _typed_method(skill)
        method._generated = True
        setattr(Toolbox, skill.name, method)


_install_typed_methods()


# -- tools/ manifests ---------------------------------------------------------------------------------
def openai_tools(registry: Registry = REGISTRY) -> list[dict]:
    """The tools in OpenAI's chat-completions format (also vLLM, Ollama, llama.cpp servers)."""
    return [
        {"type": "function",
         "function": {"name": s.name, "description": s.description, "parameters": _bare(s.input_schema)}}
        for s in registry
    ]


def anthropic_tools(registry: Registry = REGISTRY) -> list[dict]:
    """The tools in Anthropic's messages-API format."""
    return [{"name": s.name, "description": s.description, "input_schema": _bare(s.input_schema)} for s in registry]


def _bare(schema: dict) -> dict:
    """An input schema without the keys the LLM APIs do not want at the top ($schema)."""
    return {k: v for k, v in schema.items() if k != "$schema"}


def _dump(data: Any) -> str:
    return json.dumps(data, indent=2, ensure_ascii=False) + "\n"


def tool_files(registry: Registry = REGISTRY) -> dict[str, str]:
    """File name → exact text of every file in ``tools/``."""
    from maple_agent.agent.plan import plan_json_schema

    files = {f"{s.name}.json": _dump(s.to_manifest()) for s in registry}
    files["openai.json"] = _dump(openai_tools(registry))
    files["anthropic.json"] = _dump(anthropic_tools(registry))
    files["plan.schema.json"] = _dump(plan_json_schema())
    return files


def export_tools(out_dir: str | Path = "tools", registry: Registry = REGISTRY) -> list[Path]:
    """Write ``tools/`` (and remove JSON files of tools that no longer exist); returns the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = tool_files(registry)
    for stale in out.glob("*.json"):
        if stale.name not in files:
            stale.unlink()
    written = []
    for name, text in files.items():
        path = out / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def check_tools(out_dir: str | Path = "tools", registry: Registry = REGISTRY) -> list[str]:
    """Files of ``out_dir`` that drifted from the code: missing, different, or stale (no such tool)."""
    out = Path(out_dir)
    files = tool_files(registry)
    drifted = []
    for name, text in files.items():
        path = out / name
        if not path.is_file():
            drifted.append(f"{name} (missing)")
        elif path.read_text(encoding="utf-8") != text:
            drifted.append(f"{name} (differs)")
    if out.is_dir():
        drifted += [f"{p.name} (no such tool)" for p in sorted(out.glob("*.json")) if p.name not in files]
    return drifted
