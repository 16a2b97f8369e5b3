"""The object catalog as words and facts: its types, their seen/held-out split, colours, sizes.

It lives at the bottom of the house because everything above names objects by it: the
world builds them, the generator describes them, perception grounds their nouns by the
seen types' geometry, and the planners read them. Nothing here knows a simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_GRASP_EXTENT = 0.068  # the narrow side must fit the 0.08 m hand with margin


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
    ObjectType("golf ball", "sphere", "round", "sphere", (0.043, 0.043, 0.043), ("small sphere",), round=True,
               grasp_height=0.5),
    ObjectType("mug", "mug", "cylindrical", "mug", (0.082, 0.06, 0.08), ("coffee mug",), (1,), grasp_width=0.06),
    ObjectType("cup", "mug", "conical", "cup", (0.064, 0.064, 0.075), ("beaker",), round=True, grasp_width=0.058),
    ObjectType("bottle", "bottle", "cylindrical", "bottle", (0.056, 0.056, 0.15), ("flask bottle",), round=True,
               grasp_width=0.0224, grasp_height=0.93),
    ObjectType("flask", "bottle", "conical", "flask", (0.064, 0.064, 0.11), ("vial",), round=True, grasp_width=0.0224,
               grasp_height=0.88),
    ObjectType("bowl", "bowl", "round", "bowl", (0.066, 0.066, 0.045), ("basin",), round=True),
    ObjectType("cone", "cone", "conical", "cone", (0.06, 0.06, 0.05), ("traffic cone",), round=True, grasp_width=0.04,
               grasp_height=0.35),
    ObjectType("pyramid", "cone", "pointed", "pyramid", (0.06, 0.06, 0.055), ("tetrahedron",), grasp_width=0.04,
               grasp_height=0.3),
    ObjectType("hexagon", "prism", "hexagonal", "hexagon", (0.06, 0.06, 0.04), ("hex nut", "nut"), round=True,
               grasp_width=0.056),
    ObjectType("wedge", "prism", "triangular", "wedge", (0.06, 0.05, 0.045), ("ramp", "doorstop"), (1,),
               grasp_height=0.4, grasp_offset=(-0.2, 0.0)),
    ObjectType("pill", "capsule", "elongated", "capsule", (0.1, 0.036, 0.036), ("capsule",), (1,), grasp_height=0.5),
    ObjectType("dumbbell", "capsule", "elongated", "dumbbell", (0.12, 0.044, 0.044), ("weight",), (1,),
               grasp_width=0.022, grasp_height=0.5),
    ObjectType("plate", "plate", "flat round", "plate", (0.14, 0.14, 0.014), ("dish", "saucer"), round=True,
               graspable=False),
)
TYPES = {t.name: t for t in CATALOG}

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
    """A paint of the catalog: the colours objects are made in, by their basic name."""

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

SIZES = {"small": 0.8, "medium": 1.0, "large": 1.2}  # size label → the scale it asks for


def fitted_scale(kind: ObjectType, wanted: float, narrowest: float | None = None) -> float:
    """Shrink a scale until the object's narrowest grasp fits the hand; ``narrowest``: the
    object's own narrowest extent at scale 1 when it is not its type's (a generated shape)."""
    if narrowest is None:
        narrowest = min(kind.grasp_extent(axis, 1.0) for axis in kind.grasp_axes)
    return min(wanted, MAX_GRASP_EXTENT / narrowest) if kind.graspable else wanted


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


DENOTATIONS = noun_denotations()  # every noun of the whole catalog: what the generator and the planners may say
