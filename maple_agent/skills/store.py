"""The episode's handle store: big data stays here, small strings travel.

Observations, masks and grasp candidates are kept per episode and named by handles
``obs-<episode>-<token>-<n>`` (also ``mask-…``, ``grasp-…``). A tool takes and returns
handles, so an LLM never sees a megabyte of pixels, and every stored item can be logged
once, when it is stored (listeners are told; the Toolbox feeds the recorder). The token
is the store's own (random, never reused in a process): two stores given one episode id
(two servers, a restart) never issue the same handle for different observations.

A handle of another store, of the wrong kind, of a scene before the last ``world.reset()``,
or one that was never issued is a typed ``HandleError`` (kind ``unknown_handle``), never a
lookup that silently picks something.
"""

from __future__ import annotations

import re
import secrets
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
from pydantic import Field

from maple_agent.episode.feeding import safe_episode_id
from maple_agent.errors import HandleError, ToolInputError
from maple_agent.types import CameraView, Grasp2D, Grasp6D, Observation

KINDS = ("obs", "mask", "grasp")
HANDLE = re.compile(r"^(obs|mask|grasp)-([A-Za-z0-9_-]{1,64})-([0-9]{1,9})$")
# JSON Schema patterns of the three handle kinds (what the tools' schemas say).
HANDLE_PATTERNS = {kind: rf"^{kind}-[A-Za-z0-9_-]{{1,64}}-[0-9]{{1,9}}$" for kind in KINDS}
TOKEN_CHARS = 6  # hex digits of a store's token; the middle ``<episode>-<token>`` stays within the 64 above
_tokens_issued: set[str] = set()  # every token of this process: a store never takes one already taken
_tokens_lock = threading.Lock()


def new_store_token() -> str:
    """A token no other store of this process has (random, so other processes' rarely collide)."""
    with _tokens_lock:
        while True:
            token = secrets.token_hex(TOKEN_CHARS // 2)
            if token not in _tokens_issued:
                _tokens_issued.add(token)
                return token


@dataclass(frozen=True)
class MaskRecord:
    """A predicted mask of one camera view of one observation, with what produced it."""

    observation_id: str
    camera: str
    mask: np.ndarray  # (H, W) probability in [0, 1]
    confidence: float
    query: str | None = None
    quality: np.ndarray | None = None  # (H, W) grasp quality map, when a grasp head produced it
    grasps: dict = field(default_factory=dict)  # JSON: ranked 2D and 6D grasps with scores
    source: str = "maplegrasp"

    @property
    def binary(self) -> np.ndarray:
        return np.asarray(self.mask) > 0.5


@dataclass(frozen=True)
class GraspRecord:
    """A 6-DoF grasp candidate and where it came from (its observation, mask and 2D rectangle)."""

    grasp: Grasp6D
    observation_id: str | None = None
    mask_id: str | None = None
    camera: str = "overhead"
    grasp2d: Grasp2D | None = None
    rank: int | None = None
    source: str = "detect_grasp"


@dataclass
class HeldState:
    """What the hand did last: set by a successful close, cleared when the hand opens."""

    grasp_id: str
    grasp_z: float  # TCP height at the grasp (m): how far the TCP sits above the object's base
    width_at_close: float


class HandleStore:
    """Everything big of one episode, by handle.

    ``scene`` names the world's current scene (``World.resets``): when it changes, every
    handle issued before is stale, refused rather than applied to a scene it never saw.
    """

    def __init__(self, episode_id: str, scene: Callable[[], int] = lambda: 0) -> None:
        self.episode_id = safe_episode_id(episode_id)
        self.token = new_store_token()
        # A long episode id is cut so that the handle still matches HANDLE_PATTERNS.
        self._named = self.episode_id[:64 - TOKEN_CHARS - 1]
        self._middle = f"{self._named}-{self.token}"
        self._items: dict[str, Any] = {}
        self._counter = 0
        self._reserved: dict[str, str] = {}
        self.listeners: list[Callable[[str, str, Any], None]] = []  # (kind, handle, value)
        self.held: HeldState | None = None
        self.last_observation_id: str | None = None
        self._scene = scene
        self._scene_seen = scene()
        self._first_of_scene = 1  # handles numbered below this belong to an earlier scene

    def sync(self) -> None:
        """Forget everything of an earlier scene once the world was reset (the hand is empty again)."""
        current = self._scene()
        if current != self._scene_seen:
            self._scene_seen = current
            self._first_of_scene = self._counter + 1
            self._items.clear()
            self._reserved.clear()
            self.held = None
            self.last_observation_id = None

    def __len__(self) -> int:
        return len(self._items)

    def _put(self, kind: str, value: Any) -> str:
        return self._store(self.reserve(kind), value)

    def reserve(self, kind: str) -> str:
        """A fresh handle to fill later (so items stored meanwhile can refer to it)."""
        if kind not in KINDS:
            raise ValueError(f"unknown handle kind {kind!r}")
        self.sync()
        self._counter += 1
        handle = f"{kind}-{self._middle}-{self._counter}"
        self._reserved[handle] = kind
        return handle

    def fill(self, handle: str, value: Any) -> str:
        """Store the item of a reserved handle (a mask: ``MaskRecord``)."""
        kind = self._reserved.get(handle)
        if kind is None:
            raise HandleError(f"{handle!r} was not reserved in episode {self.episode_id!r}")
        expected = {"obs": Observation, "mask": MaskRecord, "grasp": GraspRecord}[kind]
        if not isinstance(value, expected):
            raise TypeError(f"{handle} needs a {expected.__name__}, got {type(value).__name__}")
        return self._store(handle, value)

    def _store(self, handle: str, value: Any) -> str:
        kind = self._reserved.pop(handle)
        self._items[handle] = value
        for listener in self.listeners:
            listener(kind, handle, value)
        return handle

    def put_observation(self, observation: Observation) -> str:
        if not isinstance(observation, Observation):
            raise TypeError(f"expected an Observation, got {type(observation).__name__}")
        handle = self._put("obs", observation)
        self.last_observation_id = handle
        return handle

    def put_mask(self, record: MaskRecord) -> str:
        if not isinstance(record, MaskRecord):
            raise TypeError(f"expected a MaskRecord, got {type(record).__name__}")
        self.observation(record.observation_id)  # a mask belongs to an observation of this episode
        return self._put("mask", record)

    def put_grasp(self, record: GraspRecord) -> str:
        if not isinstance(record, GraspRecord):
            raise TypeError(f"expected a GraspRecord, got {type(record).__name__}")
        if record.observation_id is not None:
            self.observation(record.observation_id)
        if record.mask_id is not None and record.mask_id not in self._reserved:
            self.mask(record.mask_id)
        return self._put("grasp", record)

    def get(self, handle: str, kind: str) -> Any:
        """The item behind ``handle``, which must be of ``kind`` and of this episode."""
        if not isinstance(handle, str):
            raise HandleError(f"a {kind} handle must be a string, got {type(handle).__name__}")
        match = HANDLE.match(handle)
        if not match:
            raise HandleError(f"{handle!r} is not a handle; handles look like '{kind}-{self._middle}-1'")
        prefix, middle, number = match.groups()
        if prefix != kind:
            raise HandleError(f"{handle!r} is a {prefix} handle where a {kind} handle is needed")
        if middle != self._middle:
            ours = middle == self.episode_id or re.fullmatch(rf"{re.escape(self._named)}-[0-9a-f]{{{TOKEN_CHARS}}}",
                                                             middle)
            raise HandleError(
                f"{handle!r} was not issued here: "
                + (f"another toolbox (or an earlier run) of episode {self.episode_id!r} issued it" if ours else
                   f"it belongs to another episode, not to this episode {self.episode_id!r}")
                + f"; this toolbox's handles look like '{kind}-{self._middle}-1'",
                hint="Handles do not survive their toolbox; observe again in this one.",
            )
        self.sync()
        if handle not in self._items and int(number) < self._first_of_scene:
            raise HandleError(
                f"{handle!r} is stale: it belongs to a scene before the world was reset",
                hint="Handles do not survive world.reset(); observe again in the new scene.",
            )
        if handle not in self._items:
            raise HandleError(f"{handle!r} was never issued in episode {self.episode_id!r}")
        return self._items[handle]

    def observation(self, handle: str) -> Observation:
        return self.get(handle, "obs")

    def view(self, handle: str, camera: str) -> CameraView:
        observation = self.observation(handle)
        if camera not in observation.views:
            raise ToolInputError(
                f"observation {handle} has no {camera!r} view; it has {sorted(observation.views)}",
                hint=f"observe with cameras including {camera!r}",
            )
        return observation.views[camera]

    def mask(self, handle: str) -> MaskRecord:
        return self.get(handle, "mask")

    def grasp(self, handle: str) -> GraspRecord:
        return self.get(handle, "grasp")

    def handles(self, kind: str | None = None) -> list[str]:
        return [h for h in self._items if kind is None or h.startswith(f"{kind}-")]


# -- handle fields for the tools' input and output models ---------------------------------
ObservationId = Annotated[
    str,
    Field(pattern=HANDLE_PATTERNS["obs"], max_length=140,
          description="an observation handle from observe, e.g. obs-ep1-1"),
]
MaskId = Annotated[
    str,
    Field(pattern=HANDLE_PATTERNS["mask"], max_length=140,
          description="a mask handle from segment_target or detect_grasp"),
]
GraspId = Annotated[
    str,
    Field(pattern=HANDLE_PATTERNS["grasp"], max_length=140,
          description="a grasp handle from detect_grasp or grasp_6dof"),
]
