"""Seeded tabletop layouts of the catalog's objects (``language.catalog``), by split.

A scene is fully determined by ``(split, seed, n_objects)``: the same triple always gives
the same objects, colours, sizes and placements, so episodes can be rebuilt from a log.

Besides the catalog there is the ``novel`` family (``NOVEL``): one shape per object,
generated from its ``shape_id`` (``world.novel``), only in the ``novel`` split. It is in
no table: not in ``CATALOG``, ``TYPES``, ``KNOWN_TYPES`` or any other split.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.language.catalog import (  # noqa: F401  (world's names for the catalog, as before it moved)
    CATALOG,
    COLOUR_BY_NAME,
    COLOURS,
    KNOWN_TYPES,
    MAX_GRASP_EXTENT,
    SIZES,
    TEST_UNSEEN_TYPES,
    TYPES,
    UNSEEN_TYPES,
    VAL_UNSEEN_TYPES,
    ObjectType,
    fitted_scale,
)
from maple_agent.world.novel import NOMINAL_EXTENT, novel_shape

Split = Literal["seen", "val-unseen", "unseen", "novel", "all"]
SPLITS: tuple[str, ...] = ("seen", "val-unseen", "unseen", "novel", "all")

# The workspace on the table (metres, world frame, table top at z = 0).
WORKSPACE_X = (0.36, 0.70)
WORKSPACE_Y = (-0.26, 0.26)
MIN_GAP = 0.035  # free space between footprints, room for a finger
MAX_SHAPE_ID = 2**31  # novel shape ids are drawn below this

# The family no rule knows: its ``size`` is nominal, each object's own comes from its shape.
NOVEL = ObjectType("novel", "novel", "", "novel", (NOMINAL_EXTENT,) * 3)


def object_type(name: str) -> ObjectType:
    """The catalog type, or ``NOVEL``, called ``name``."""
    if name == NOVEL.name:
        return NOVEL
    if name not in TYPES:
        raise ToolInputError(f"unknown object type {name!r}")
    return TYPES[name]


def base_size(type_name: str, shape_id: int | None = None) -> tuple[float, float, float]:
    """An object's full extent (x, y, z) at scale 1: its type's, or its novel shape's."""
    return novel_shape(shape_id).size if shape_id is not None else object_type(type_name).size


def types_in_split(split: str) -> tuple[ObjectType, ...]:
    """Graspable types of a split; plates (placement targets) belong to every split.

    ``all`` is the whole catalog; ``novel`` holds ``NOVEL`` alone (and the plates).
    """
    if split not in SPLITS:
        raise ToolInputError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    if split == "all":
        return CATALOG
    if split == "novel":
        return (NOVEL, *(t for t in CATALOG if not t.graspable))
    held_out = {"seen": frozenset(), "val-unseen": VAL_UNSEEN_TYPES, "unseen": TEST_UNSEEN_TYPES}[split]
    keep = (lambda t: t.name in held_out) if held_out else (lambda t: t.name not in UNSEEN_TYPES)
    return tuple(t for t in CATALOG if keep(t) or not t.graspable)


@dataclass(frozen=True)
class ObjectSpec:
    """One object as placed: what it is and where it starts (before physics settles it).

    ``shape_id`` names a novel object's generated shape and is None for every catalog type.
    """

    type_name: str
    colour: str
    size_label: str
    scale: float
    x: float
    y: float
    yaw: float
    shape_id: int | None = None

    def __post_init__(self) -> None:
        if (self.type_name == NOVEL.name) != (self.shape_id is not None):
            raise ToolInputError(f"a shape_id goes with type {NOVEL.name!r} and only with it, got "
                                 f"{self.type_name!r} with shape_id {self.shape_id!r}")

    @property
    def type(self) -> ObjectType:
        return object_type(self.type_name)

    @property
    def dims(self) -> tuple[float, float, float]:
        return tuple(s * self.scale for s in base_size(self.type_name, self.shape_id))

    @property
    def footprint_radius(self) -> float:
        return 0.5 * float(np.hypot(*self.dims[:2]))

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        return (*COLOUR_BY_NAME[self.colour].rgb, 1.0)


@dataclass(frozen=True)
class SceneSpec:
    split: str
    seed: int
    objects: tuple[ObjectSpec, ...]

    def to_dict(self) -> dict:
        """Plain JSON; a catalog object's dict has no ``shape_id``, as before novel objects existed."""
        objects = [{k: v for k, v in asdict(o).items() if k != "shape_id" or v is not None} for o in self.objects]
        return {"split": self.split, "seed": self.seed, "objects": objects}

    @classmethod
    def from_dict(cls, data: dict) -> SceneSpec:
        return cls(data["split"], int(data["seed"]), tuple(ObjectSpec(**o) for o in data["objects"]))


def fit_scale(kind: ObjectType, wanted: float, shape_id: int | None = None) -> float:
    """Shrink a scale until the object's narrowest grasp fits the hand (a novel object's: its shape's)."""
    return fitted_scale(kind, wanted, min(novel_shape(shape_id).size[:2]) if shape_id is not None else None)


def sample_scene(seed: int, split: str = "seen", n_objects: int = 1, max_tries: int = 2000) -> SceneSpec:
    """Seeded layout of ``n_objects`` graspable objects without overlap in the workspace."""
    if not isinstance(n_objects, (int, np.integer)) or not 1 <= n_objects <= 12:
        raise ToolInputError(f"n_objects must be an integer from 1 to 12, got {n_objects!r}")
    kinds = [t for t in types_in_split(split) if t.graspable]
    rng = np.random.default_rng(seed)
    placed: list[ObjectSpec] = []
    for _ in range(max_tries):
        if len(placed) == n_objects:
            break
        kind = kinds[rng.integers(len(kinds))]
        shape_id = int(rng.integers(MAX_SHAPE_ID)) if kind is NOVEL else None
        size_label = list(SIZES)[rng.integers(len(SIZES))]
        scale = fit_scale(kind, SIZES[size_label], shape_id)
        candidate = ObjectSpec(
            type_name=kind.name,
            colour=COLOURS[rng.integers(len(COLOURS))].name,
            size_label=size_label,
            scale=float(scale),
            x=float(rng.uniform(*WORKSPACE_X)),
            y=float(rng.uniform(*WORKSPACE_Y)),
            yaw=float(rng.uniform(-np.pi, np.pi)),
            shape_id=shape_id,
        )
        if all(
            np.hypot(candidate.x - o.x, candidate.y - o.y) > candidate.footprint_radius + o.footprint_radius + MIN_GAP
            for o in placed
        ):
            placed.append(candidate)
    if len(placed) < n_objects:
        raise ToolInputError(f"could not place {n_objects} objects without overlap; ask for fewer")
    return SceneSpec(split=split, seed=int(seed), objects=tuple(placed))
