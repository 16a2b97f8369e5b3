"""The object catalog, its seen/unseen split, and seeded tabletop layouts.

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
from maple_agent.world.novel import NOMINAL_EXTENT, novel_shape

Split = Literal["seen", "val-unseen", "unseen", "novel", "all"]
SPLITS: tuple[str, ...] = ("seen", "val-unseen", "unseen", "novel", "all")

# The workspace on the table (metres, world frame, table top at z = 0).
WORKSPACE_X = (0.36, 0.70)
WORKSPACE_Y = (-0.26, 0.26)
MIN_GAP = 0.035  # free space between footprints, room for a finger
MAX_GRASP_EXTENT = 0.068  # the narrow side must fit the 0.08 m hand with margin
MAX_SHAPE_ID = 2**31  # novel shape ids are drawn below this


@dataclass(frozen=True)
class ObjectType:
    """A named kind of object and how to build and grasp it.

    ``size`` is the full extent (x, y, z) at scale 1, upright, in the body frame.
    ``grasp_axes`` lists the body axes the jaws may close along (0 = x, 1 = y); a
    ``round`` body may be closed along any horizontal direction.
    """

    name: str
    family: str
    shape: str
    builder: str
    size: tuple[float, float, float]
    synonyms: tuple[str, ...] = ()
    grasp_axes: tuple[int, ...] = (0, 1)
    round: bool = False
    grasp_width: float | None = None  # jaw-closing extent when it is not the footprint (mug body, dumbbell bar)
    grasp_height: float | None = None  # pad centre as a fraction of height; None: just below the top
    grasp_offset: tuple[float, float] = (0.0, 0.0)  # grasp centre in the body's xy, as fractions of size
    graspable: bool = True

    def grasp_extent(self, axis: int, scale: float) -> float:
        if self.grasp_width is not None:
            return self.grasp_width * scale
        return self.size[axis] * scale


CATALOG: tuple[ObjectType, ...] = (
    ObjectType("box", "box", "rectangular", "box", (0.05, 0.08, 0.05), ("package", "parcel"), (0,)),
    ObjectType("block", "box", "cubic", "box", (0.042, 0.042, 0.042), ("cube",)),
    ObjectType("brick", "box", "rectangular", "box", (0.034, 0.11, 0.034), ("bar",), (0,)),
    ObjectType("book", "box", "flat", "box", (0.05, 0.09, 0.03), ("slab",), (0,)),
    ObjectType("carton", "box", "tall", "box", (0.05, 0.05, 0.12), ("milk carton",), grasp_height=0.6),
    ObjectType("can", "cylinder", "cylindrical", "cylinder", (0.062, 0.062, 0.10), ("tin can", "soda can"), round=True),
    ObjectType("tin", "cylinder", "cylindrical", "cylinder", (0.06, 0.06, 0.05), ("canister",), round=True),
    ObjectType("puck", "cylinder", "flat round", "cylinder", (0.06, 0.06, 0.03), ("disc",), round=True),
    ObjectType("jar", "cylinder", "cylindrical", "jar", (0.058, 0.058, 0.08), ("pot",), round=True, grasp_height=0.5),
    ObjectType("ball", "sphere", "round", "sphere", (0.06, 0.06, 0.06), ("sphere",), round=True, grasp_height=0.5),
    ObjectType("golf ball", "sphere", "round", "sphere", (0.043, 0.043, 0.043), ("small sphere",), round=True, grasp_height=0.5),
    ObjectType("mug", "mug", "cylindrical", "mug", (0.082, 0.06, 0.08), ("coffee mug",), (1,), grasp_width=0.06),
    ObjectType("cup", "mug", "conical", "cup", (0.064, 0.064, 0.075), ("beaker",), round=True, grasp_width=0.058),
    ObjectType("bottle", "bottle", "cylindrical", "bottle", (0.056, 0.056, 0.15), ("flask bottle",), round=True, grasp_width=0.0224, grasp_height=0.93),
    ObjectType("flask", "bottle", "conical", "flask", (0.064, 0.064, 0.11), ("vial",), round=True, grasp_width=0.0224, grasp_height=0.88),
    ObjectType("bowl", "bowl", "round", "bowl", (0.066, 0.066, 0.045), ("basin",), round=True),
    ObjectType("cone", "cone", "conical", "cone", (0.06, 0.06, 0.05), ("traffic cone",), round=True, grasp_width=0.04, grasp_height=0.35),
    ObjectType("pyramid", "cone", "pointed", "pyramid", (0.06, 0.06, 0.055), ("tetrahedron",), grasp_width=0.04, grasp_height=0.3),
    ObjectType("hexagon", "prism", "hexagonal", "hexagon", (0.06, 0.06, 0.04), ("hex nut", "nut"), round=True, grasp_width=0.056),
    ObjectType("wedge", "prism", "triangular", "wedge", (0.06, 0.05, 0.045), ("ramp", "doorstop"), (1,), grasp_height=0.4, grasp_offset=(-0.2, 0.0)),
    ObjectType("pill", "capsule", "elongated", "capsule", (0.1, 0.036, 0.036), ("capsule",), (1,), grasp_height=0.5),
    ObjectType("dumbbell", "capsule", "elongated", "dumbbell", (0.12, 0.044, 0.044), ("weight",), (1,), grasp_width=0.022, grasp_height=0.5),
    ObjectType("plate", "plate", "flat round", "plate", (0.14, 0.14, 0.014), ("dish", "saucer"), round=True, graspable=False),
)
TYPES = {t.name: t for t in CATALOG}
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



def noun_denotations(types: tuple[ObjectType, ...] = CATALOG) -> dict[str, frozenset[str]]:
    """Every catalog noun, and the last word of each, mapped to the types it can mean.

    Conservative on purpose: "ball" also means a golf ball, "sphere" also a golf ball
    ("small sphere"), so "the ball" is not unique while a golf ball is on the table.
    """
    meaning: dict[str, set[str]] = {}
    for kind in types:
        for phrase in (kind.name, *kind.synonyms):
            for noun in {phrase, phrase.split()[-1]}:
                meaning.setdefault(noun, set()).add(kind.name)
    return {noun: frozenset(types) for noun, types in meaning.items()}


# About 30 % of the graspable types are held out: never trained on. They are split once, by
# ``np.random.default_rng(0).permutation`` of their sorted names, into types for choosing
# settings (val-unseen) and types for reporting (test-unseen, the catalog split "unseen").
# Nothing hand-set, swept or tested may read a test-unseen type. ``KNOWN_TYPES``, what the
# tables of perception's second source are built from, holds the seen types only, so that
# val-unseen stands in for test-unseen faithfully when settings are chosen on it.
VAL_UNSEEN_TYPES = frozenset({"dumbbell", "golf ball", "flask"})
TEST_UNSEEN_TYPES = frozenset({"jar", "hexagon", "brick", "cup"})
UNSEEN_TYPES = VAL_UNSEEN_TYPES | TEST_UNSEEN_TYPES
KNOWN_TYPES: tuple[ObjectType, ...] = tuple(t for t in CATALOG if t.name not in UNSEEN_TYPES)


@dataclass(frozen=True)
class Colour:
    name: str
    rgb: tuple[float, float, float]


COLOURS: tuple[Colour, ...] = (
    Colour("red", (0.85, 0.12, 0.10)),
    Colour("green", (0.15, 0.65, 0.20)),
    Colour("blue", (0.12, 0.28, 0.85)),
    Colour("yellow", (0.95, 0.85, 0.10)),
    Colour("orange", (0.98, 0.50, 0.05)),
    Colour("purple", (0.50, 0.18, 0.70)),
    Colour("pink", (0.98, 0.55, 0.75)),
    Colour("white", (0.95, 0.95, 0.95)),
    Colour("black", (0.08, 0.08, 0.08)),
    Colour("brown", (0.50, 0.30, 0.12)),
    Colour("grey", (0.55, 0.55, 0.55)),
    Colour("cyan", (0.10, 0.80, 0.85)),
)
COLOUR_BY_NAME = {c.name: c for c in COLOURS}

SIZES = {"small": 0.8, "medium": 1.0, "large": 1.2}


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
    """Shrink a scale until the object's narrowest grasp fits the hand."""
    if shape_id is not None:
        narrowest = min(novel_shape(shape_id).size[:2])
    else:
        narrowest = min(kind.grasp_extent(axis, 1.0) for axis in kind.grasp_axes)
    return min(wanted, MAX_GRASP_EXTENT / narrowest) if kind.graspable else wanted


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
