"""Referring expressions that pick out one object of a tabletop scene, graded L1-L4.

A description is a set of constraints (a head noun, colour, size, shape word, and at
most one spatial relation); it is kept only if it matches the target and clearly
excludes every other object. Each constraint is three-valued (``Truth``): spatial and
size judgements within a margin are ``MAYBE``, so a description never relies on a
difference a person could not see, and an object that only *might* match keeps the
description from being unique.

Band rule (``Description.band``): every attribute counts one: the head (a category
noun such as "can", or a generic "object"), colour, size, shape, and an absolute
relation (leftmost, nearest, tallest, largest, …). ``band = min(count, 4)``, except that
a relation to other objects (left of X, right of X, behind X, in front of X, next to X,
between X and Y) always makes it L4, because grounding it needs a second object found
first; the anchors' own words are not counted. So L1 is a bare noun ("the can"), L2 one
modifier ("the red can", "the cylindrical object"), L3 two ("the leftmost red can").

Novel objects (``world.novel``) have no category noun and no shape word: they are said with
a generic head and colour, size, position and relations ("the large red object left of the
blue thing"); their shapes share one nominal size, so a size word goes with that generic
head for them (``Description.novel``), and as anchors they are "the <colour> object".

Spatial words are world-frame facts seen from the robot: left = +y, behind/further =
+x, in front of/nearer = -x ("nearest" is judged along x, the table's depth from the
robot, which is also the overhead image's vertical).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from enum import IntEnum
from itertools import combinations, product

import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.language.catalog import DENOTATIONS
from maple_agent.language.phrasing import GRAMMAR, TRAIN, Phrasing, say
from maple_agent.language.vocabulary import ANCHORED, DIRECTIONS, RELATIONS, SIZE_WORDS, SUPERLATIVES, spoken_nouns
from maple_agent.world.scene import (
    CATALOG,
    COLOURS,
    NOVEL,
    UNSEEN_TYPES,
    ObjectType,
    base_size,
    object_type,
)
from maple_agent.world.world import ObjectState

GENERIC_HEADS = TRAIN.generic_heads  # the first, "object", also heads a novel anchor
# (world axis, sign) each direction measures along
_DIRECTION_AXES = {"left_of": (1, 1.0), "right_of": (1, -1.0), "behind": (0, 1.0), "in_front_of": (0, -1.0)}

SUPERLATIVE_MARGIN = 0.03  # m: the extreme object must beat the runner-up by this much
HEIGHT_MARGIN = 0.02  # m: the tallest (shortest) must beat the runner-up by this much
VOLUME_MARGIN = 0.4  # log box volume: the largest (smallest) must be about 1.5× the runner-up
DIRECTION_MARGIN = 0.04  # m: "left of X" needs at least this much offset along y
NEXT_TO_GAP = (0.07, 0.12)  # m between footprints: clearly next to / clearly not
LARGE_SCALE = (1.09, 1.02)  # scale at or above which "large" holds / at or below which it fails
SMALL_SCALE = (0.85, 0.95)  # scale at or below which "small" holds / at or above which it fails

RELATION_PHRASES = GRAMMAR.relations  # the generator's first grammar, which the rule planner reads


class Truth(IntEnum):
    """Three-valued match of a constraint; a conjunction is the minimum."""

    FALSE = 0
    MAYBE = 1
    TRUE = 2


def tokenize(text: str) -> list[str]:
    """Lower-case words, split on anything that is not a letter."""
    return re.findall(r"[a-z]+", text.lower())


def _words(phrase: str) -> frozenset[str]:
    return frozenset(tokenize(phrase))


def nouns_for(type_name: str) -> tuple[str, ...]:
    """Category nouns the grammar may use for a type: its name first, then its synonyms; none for novel objects."""
    kind = object_type(type_name)
    return () if kind is NOVEL else spoken_nouns(kind)


@dataclass(frozen=True)
class Anchor:
    """Another object a relation refers to, described by its own noun (and colour if needed)."""

    instance_id: int
    noun: str
    colour: str | None = None


@dataclass(frozen=True)
class Description:
    """The structured form of a referring expression: what it says, not how.

    ``noun`` is the category noun said, or None for a generic head ("object"), which then
    needs a colour or a shape word. ``relation`` is one of ``RELATIONS``; anchored ones
    carry one ``Anchor`` (two for "between"). ``novel``: a generic head for a novel object,
    which may take a size word (their shapes share one nominal size) and needs nothing else.
    """

    noun: str | None
    colour: str | None = None
    size: str | None = None
    shape: str | None = None
    relation: str | None = None
    anchors: tuple[Anchor, ...] = ()
    novel: bool = False

    def __post_init__(self) -> None:
        if self.noun is not None and self.noun not in DENOTATIONS:
            raise ToolInputError(f"unknown noun {self.noun!r}")
        if self.novel and (self.noun is not None or self.shape is not None):
            raise ToolInputError("a novel object has no category noun or shape word")
        if self.noun is None and self.colour is None and self.shape is None and not (self.novel and self.size):
            raise ToolInputError("a generic head ('object') needs a colour or a shape word "
                                 "(a novel object's: or a size)")
        if self.size is not None and (self.size not in SIZE_WORDS or (self.noun is None and not self.novel)):
            raise ToolInputError(f"size must be one of {SIZE_WORDS} and needs a category noun or a novel object, "
                                 f"got {self.size!r}")
        if self.relation is not None and self.relation not in RELATIONS:
            raise ToolInputError(f"unknown relation {self.relation!r}; choose one of {', '.join(RELATIONS)}")
        wanted = 2 if self.relation == "between" else 1 if self.relation in ANCHORED else 0
        if len(self.anchors) != wanted:
            raise ToolInputError(f"relation {self.relation!r} needs {wanted} anchors, got {len(self.anchors)}")

    @property
    def attributes(self) -> tuple[str, ...]:
        """Attribute kinds used, head first: "noun" or "generic", then modifiers, then the relation."""
        kinds = ["noun" if self.noun is not None else "generic"]
        kinds += [name for name in ("colour", "size", "shape") if getattr(self, name) is not None]
        if self.relation is not None:
            kinds.append(self.relation)
        return tuple(kinds)

    @property
    def band(self) -> int:
        if self.relation in ANCHORED:
            return 4
        return min(len(self.attributes), 4)

    def to_json(self) -> str:
        """The form as JSON, stored beside each sample so its text can be said again in other words."""
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> Description:
        data = json.loads(text)
        return cls(**{**data, "anchors": tuple(Anchor(**a) for a in data["anchors"])})


@dataclass(frozen=True)
class Expression:
    """One instruction referring to ``target`` (an instance id), with its band and form."""

    text: str
    band: int
    attributes: tuple[str, ...]
    form: Description
    target: int


class SceneFacts:
    """Per-object truth of each atomic constraint over one scene, computed once and cached.

    Describing a target tries a few thousand constraint combinations; caching the atomic
    truth vectors keeps that to milliseconds.
    """

    def __init__(self, objects: Sequence[ObjectState]) -> None:
        if not objects:
            raise ToolInputError("a scene needs at least one object")
        self.objects = tuple(objects)
        self.ids = [o.instance_id for o in self.objects]
        if len(set(self.ids)) != len(self.ids):
            raise ToolInputError(f"instance ids must be distinct, got {self.ids}")
        self.xy = np.array([o.pose.position[:2] for o in self.objects])
        self.radius = np.array([0.5 * np.hypot(*o.dims[:2]) for o in self.objects])
        self.scale = np.array([o.dims[0] / base_size(o.type_name, o.shape_id)[0] for o in self.objects])
        self.height = np.array([o.dims[2] for o in self.objects])
        self.log_volume = np.log([np.prod(o.dims) for o in self.objects])
        self._cache: dict[tuple, np.ndarray] = {}

    def index(self, instance_id: int) -> int:
        if instance_id not in self.ids:
            raise ToolInputError(f"no object with instance id {instance_id} in this scene; have {self.ids}")
        return self.ids.index(instance_id)

    def _cached(self, key: tuple, compute: Callable[[], np.ndarray]) -> np.ndarray:
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    def _binary(self, flags: Iterable[bool]) -> np.ndarray:
        return np.array([Truth.TRUE if f else Truth.FALSE for f in flags], dtype=np.int8)

    def noun(self, noun: str | None) -> np.ndarray:
        if noun is None:
            return np.full(len(self.objects), Truth.TRUE, dtype=np.int8)
        types = DENOTATIONS[noun]
        return self._cached(("noun", noun), lambda: self._binary(o.type_name in types for o in self.objects))

    def colour(self, colour: str) -> np.ndarray:
        return self._cached(("colour", colour), lambda: self._binary(o.colour == colour for o in self.objects))

    def shape(self, shape: str) -> np.ndarray:
        """Catalog shape words; a novel object's shape no rule knows, so it might be any (MAYBE)."""
        words = _words(shape)  # "round" also fits "flat round"

        def compute() -> np.ndarray:
            fits = self._binary(words <= _words(object_type(o.type_name).shape) for o in self.objects)
            return np.where([o.type_name == NOVEL.name for o in self.objects], Truth.MAYBE, fits).astype(np.int8)

        return self._cached(("shape", shape), compute)

    def size(self, size: str) -> np.ndarray:
        def compute() -> np.ndarray:
            if size == "large":
                yes, no = self.scale >= LARGE_SCALE[0], self.scale <= LARGE_SCALE[1]
            else:
                yes, no = self.scale <= SMALL_SCALE[0], self.scale >= SMALL_SCALE[1]
            return np.where(yes, Truth.TRUE, np.where(no, Truth.FALSE, Truth.MAYBE)).astype(np.int8)

        return self._cached(("size", size), compute)

    def anchored(self, relation: str, anchors: tuple[int, ...]) -> np.ndarray:
        """Truth of "<object> <relation> <anchors>" for every object (indices of anchors)."""
        return self._cached((relation, anchors), lambda: self._anchored(relation, anchors))

    def _anchored(self, relation: str, anchors: tuple[int, ...]) -> np.ndarray:
        if relation == "between":
            a, b = self.xy[anchors[0]], self.xy[anchors[1]]
            span = b - a
            length = float(np.linalg.norm(span))
            rel = self.xy - a
            t = rel @ span / length**2
            off = np.abs(span[0] * rel[:, 1] - span[1] * rel[:, 0]) / length
            yes = (t >= 0.2) & (t <= 0.8) & (off <= 0.25 * length)
            no = (t < 0.1) | (t > 0.9) | (off > 0.5 * length)
        elif relation == "next_to":
            (i,) = anchors
            gap = np.linalg.norm(self.xy - self.xy[i], axis=1) - self.radius - self.radius[i]
            yes, no = gap < NEXT_TO_GAP[0], gap > NEXT_TO_GAP[1]
            no[i] = True
        else:
            (i,) = anchors
            axis, sign = _DIRECTION_AXES[relation]
            delta = self.xy - self.xy[i]
            along, across = sign * delta[:, axis], np.abs(delta[:, 1 - axis])
            yes = (along > DIRECTION_MARGIN) & (across < along)
            no = (along < 0.25 * DIRECTION_MARGIN) | (across > 2.0 * along)
        return np.where(yes & ~no, Truth.TRUE, np.where(no, Truth.FALSE, Truth.MAYBE)).astype(np.int8)

    def superlative(self, relation: str, candidates: np.ndarray) -> np.ndarray:
        """Truth of "the <relation> one" among objects not excluded by ``candidates``."""
        x, y = self.xy[:, 0], self.xy[:, 1]
        value, margin = {
            "leftmost": (y, SUPERLATIVE_MARGIN), "rightmost": (-y, SUPERLATIVE_MARGIN),
            "nearest": (-x, SUPERLATIVE_MARGIN), "furthest": (x, SUPERLATIVE_MARGIN),
            "tallest": (self.height, HEIGHT_MARGIN), "shortest": (-self.height, HEIGHT_MARGIN),
            "largest": (self.log_volume, VOLUME_MARGIN), "smallest": (-self.log_volume, VOLUME_MARGIN),
        }[relation]
        inside = np.flatnonzero(candidates > Truth.FALSE)
        result = np.full(len(self.objects), Truth.FALSE, dtype=np.int8)
        for i in inside:
            others = value[inside[inside != i]]
            best = others.max() if len(others) else -np.inf
            if value[i] > best + margin:
                result[i] = Truth.TRUE
            elif value[i] >= best - margin:
                result[i] = Truth.MAYBE
        return result

    def evaluate(self, form: Description) -> np.ndarray:
        """Truth of the whole description for every object (aligned with ``objects``)."""
        truth = self.noun(form.noun)
        if form.colour is not None:
            truth = np.minimum(truth, self.colour(form.colour))
        if form.size is not None:
            truth = np.minimum(truth, self.size(form.size))
        if form.shape is not None:
            truth = np.minimum(truth, self.shape(form.shape))
        if form.relation in ANCHORED:
            anchors = tuple(self.index(a.instance_id) for a in form.anchors)
            truth = np.minimum(truth, self.anchored(form.relation, anchors))
        elif form.relation in SUPERLATIVES:
            truth = np.minimum(truth, self.superlative(form.relation, truth))
        return truth

    def identifies(self, form: Description, target: int) -> bool:
        """True when the description clearly matches the object at index ``target`` and clearly no other."""
        truth = self.evaluate(form)
        others = np.delete(truth, target)
        return truth[target] == Truth.TRUE and bool(np.all(others == Truth.FALSE))

    def anchor(self, index: int) -> Anchor | None:
        """The shortest unique description of an object as a relation's anchor, if it has one;
        a novel object's is its colour with a generic head ("the blue object")."""
        obj = self.objects[index]
        if obj.type_name == NOVEL.name:
            found = self.identifies(Description(None, colour=obj.colour), index)
            return Anchor(obj.instance_id, GENERIC_HEADS[0], obj.colour) if found else None
        for colour in (None, obj.colour):
            form = Description(obj.type_name, colour=colour)
            if self.identifies(form, index):
                return Anchor(obj.instance_id, obj.type_name, colour)
        return None


def referents(form: Description, objects: Sequence[ObjectState]) -> list[int]:
    """Instance ids of the objects the description may refer to (matching or ambiguous)."""
    facts = SceneFacts(objects)
    truth = facts.evaluate(form)
    return [facts.ids[i] for i in np.flatnonzero(truth > Truth.FALSE)]


def identifies(form: Description, objects: Sequence[ObjectState], target: int) -> bool:
    """Whether the description picks out exactly the object with instance id ``target``."""
    facts = SceneFacts(objects)
    return facts.identifies(form, facts.index(target))


def _relations(facts: SceneFacts, target: int) -> list[tuple[str | None, tuple[Anchor, ...]]]:
    """Candidate relations, keeping only anchored ones that clearly hold for the target."""
    anchors = {i: facts.anchor(i) for i in range(len(facts.objects)) if i != target}
    anchors = {i: a for i, a in anchors.items() if a is not None}
    found: list[tuple[str | None, tuple[Anchor, ...]]] = [(None, ()), *((r, ()) for r in SUPERLATIVES)]
    for i, anchor in anchors.items():
        for relation in (*DIRECTIONS, "next_to"):
            if facts.anchored(relation, (i,))[target] == Truth.TRUE:
                found.append((relation, (anchor,)))
    for i, j in combinations(anchors, 2):
        if facts.anchored("between", (i, j))[target] == Truth.TRUE:
            found.append(("between", (anchors[i], anchors[j])))
    return found


def _is_minimal(form: Description, unique: set[Description]) -> bool:
    """No size, shape or relation may be dropped while staying unique.

    Colour is exempt: people routinely name it when it is not needed, and a redundant
    colour makes the phrase easier to ground.
    """
    reduced = []
    # "the large object" needs its size
    if form.size is not None and (form.noun is not None or form.colour is not None):
        reduced.append(replace(form, size=None))
    if form.shape is not None and form.colour is not None:  # without either, a generic head is not a description
        reduced.append(replace(form, shape=None))
    if form.relation is not None:
        reduced.append(replace(form, relation=None, anchors=()))
    return not any(r in unique for r in reduced)


_COMPOUND_NOUNS = {noun: types for noun, types in DENOTATIONS.items() if " " in noun}


def _misreads(form: Description, type_name: str) -> bool:
    """Whether the modifiers and noun together spell another type's noun ("small sphere" is a golf ball)."""
    spoken = " " + " ".join(w for w in (form.size, form.colour, form.shape, form.noun) if w is not None) + " "
    return any(f" {noun} " in spoken and type_name not in types for noun, types in _COMPOUND_NOUNS.items())


def describe(objects: Sequence[ObjectState], target: int) -> list[Description]:
    """Every minimal description that picks out the object with instance id ``target``."""
    facts = SceneFacts(objects)
    index = facts.index(target)
    obj = facts.objects[index]
    kind = object_type(obj.type_name)
    novel = kind is NOVEL
    size_words = (None, obj.size_label) if obj.size_label in SIZE_WORDS else (None,)
    relations = _relations(facts, index)
    unique: list[Description] = []
    for noun in (*nouns_for(obj.type_name), None):
        sizes = size_words if noun is not None or novel else (None,)
        shapes = (None, kind.shape) if noun is None and not novel else (None,)
        for colour, size, shape, (relation, anchors) in product((None, obj.colour), sizes, shapes, relations):
            if noun is None and colour is None and shape is None and size is None:
                continue
            form = Description(noun, colour, size, shape, relation, anchors, novel=novel)
            if not _misreads(form, obj.type_name) and facts.identifies(form, index):
                unique.append(form)
    found = set(unique)
    return [f for f in unique if _is_minimal(f, found)]


def refer(objects: Sequence[ObjectState], target: int, rng: np.random.Generator, k: int = 2,
          phrasing_rng: np.random.Generator | None = None, phrasing: Phrasing = TRAIN) -> list[Expression]:
    """Up to ``k`` expressions for ``target``, from different bands when there are enough.

    Bands are drawn uniformly among those available for this target, so the far more
    numerous relational (L4) descriptions do not crowd out the short ones. The words are
    drawn from ``phrasing_rng`` (default: ``rng``), so with a stream of its own, saying the
    same forms in other words (or in another ``phrasing``) never changes which forms are chosen.
    """
    forms = describe(objects, target)
    by_band: dict[int, list[Description]] = {}
    for form in forms:
        by_band.setdefault(form.band, []).append(form)
    chosen: list[Description] = []
    bands = [int(b) for b in rng.permutation(sorted(by_band))]
    for band in bands[:k]:
        options = by_band[band]
        chosen.append(options[rng.integers(len(options))])
    if len(chosen) < k and bands:
        rest = [f for f in by_band[bands[0]] if f not in chosen]
        chosen += [rest[i] for i in rng.permutation(len(rest))[: k - len(chosen)]]
    phrasing_rng = rng if phrasing_rng is None else phrasing_rng
    return [Expression(say(f, phrasing_rng, phrasing), f.band, f.attributes, f, target) for f in chosen]


def _vocabulary(types: tuple[ObjectType, ...] = CATALOG) -> list[str]:
    fragments = [*SIZE_WORDS, *(c.name for c in COLOURS)]
    fragments += [t.shape for t in types]
    fragments += [noun for t in types for noun in nouns_for(t.name)]
    fragments.append("the")  # anchors: "the blue box"
    return sorted(TRAIN.words() | {w for f in fragments for w in tokenize(f)})


VOCABULARY: list[str] = _vocabulary()
# What the training split's expressions can say: the vocabulary without the words only the
# unseen types have. The tokenizer knows those too (they are in VOCABULARY), but their
# embeddings were never trained, so a query with one is outside what the network learnt.
TRAINED_VOCABULARY: frozenset[str] = frozenset(_vocabulary(tuple(t for t in CATALOG if t.name not in UNSEEN_TYPES)))

# Colour words the network never read, one per scene colour: what a person might say instead
# (the second mask source reads them from its lexicon; see ``perception.colour_names``).
UNSEEN_COLOUR_WORDS = {"red": "crimson", "blue": "navy", "cyan": "teal", "green": "emerald", "purple": "violet",
                       "yellow": "lemon", "orange": "amber", "pink": "rose", "brown": "chocolate", "black": "charcoal",
                       "grey": "silver", "white": "ivory"}
_TRAINED_COLOUR = re.compile(r"\b(" + "|".join(UNSEEN_COLOUR_WORDS) + r")\b")


def with_unseen_colour_words(text: str) -> str | None:
    """``text`` with every colour word swapped for one the network never read; None when it names no colour."""
    if not _TRAINED_COLOUR.search(text):
        return None
    return _TRAINED_COLOUR.sub(lambda m: UNSEEN_COLOUR_WORDS[m[1]], text)
