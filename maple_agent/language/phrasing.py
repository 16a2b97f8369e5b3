"""How a referring form is said: instruction templates, relation phrasings, words and word orders.

A form (``data.expressions.Description``: noun, colour, size, shape, relation, anchors) fixes
what is said; a ``Phrasing`` fixes only the words. Every word here means exactly what the
catalog's own word means: a spoken noun names the one type its catalog noun names, a colour
word the scene colour it is listed under, a word order moves words without adding any. So
saying one form in any phrasing never changes which object it picks out.

``GRAMMAR`` is the generator's first grammar (the planners' benchmark still says it);
``TRAIN`` is that grammar plus free phrasing, what the training data says. The held-out
paraphrases (``language.paraphrase``) are written apart and read only by the split built on them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

PLAIN_ORDER = "{adj} {head}"  # "large red can": the catalog's own word order, said in every phrasing


class SaidAnchor(Protocol):
    @property
    def noun(self) -> str: ...

    @property
    def colour(self) -> str | None: ...


class SaidForm(Protocol):
    """What ``say`` reads of a form; ``data.expressions.Description`` is one."""

    @property
    def noun(self) -> str | None: ...

    @property
    def colour(self) -> str | None: ...

    @property
    def size(self) -> str | None: ...

    @property
    def shape(self) -> str | None: ...

    @property
    def relation(self) -> str | None: ...

    @property
    def anchors(self) -> Sequence[SaidAnchor]: ...


@dataclass(frozen=True)
class Phrasing:
    """The words one form may be said in.

    ``templates`` wrap the target's noun phrase (``{np}``, article included); ``relations``
    say each relation around it (``{a}``, ``{b}``: the anchors' phrases); ``orders`` are noun
    phrase word orders besides ``PLAIN_ORDER`` (fields ``{adj}`` all modifiers before the
    head, ``{pred}`` all of them after it, "large and red", ``{rest}`` all but the colour,
    ``{colour}``; an order is said only when the fields it names are filled). ``nouns``,
    ``colours``, ``sizes`` and ``shapes`` map a catalog word to more words for it; with
    probability ``plain`` the catalog's own word (and ``PLAIN_ORDER``) is said instead.
    """

    templates: tuple[str, ...]
    relations: Mapping[str, tuple[str, ...]]
    generic_heads: tuple[str, ...]
    orders: tuple[str, ...] = ()
    nouns: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    colours: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    sizes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    shapes: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    plain: float = 1.0

    def __post_init__(self) -> None:
        tables = {"relations": self.relations, "nouns": self.nouns, "colours": self.colours, "sizes": self.sizes,
                  "shapes": self.shapes}
        for name, table in tables.items():
            for key, said in table.items():
                if not isinstance(said, tuple) or not all(isinstance(p, str) for p in said):
                    raise TypeError(f"{name}[{key!r}] must be a tuple of phrases, got {said!r}")

    def plus(self, more: Phrasing, plain: float) -> Phrasing:
        """This phrasing with ``more``'s words added to each list."""

        def merged(a: Mapping[str, tuple[str, ...]], b: Mapping[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
            return {key: (*a.get(key, ()), *b.get(key, ())) for key in {**a, **b}}

        return Phrasing(
            templates=(*self.templates, *more.templates),
            relations=merged(self.relations, more.relations),
            generic_heads=(*self.generic_heads, *more.generic_heads),
            orders=(*self.orders, *more.orders),
            nouns=merged(self.nouns, more.nouns),
            colours=merged(self.colours, more.colours),
            sizes=merged(self.sizes, more.sizes),
            shapes=merged(self.shapes, more.shapes),
            plain=plain,
        )

    def words(self) -> frozenset[str]:
        """Every word this phrasing can say besides the catalog's own."""
        fragments = [*self.templates, *self.generic_heads, *self.orders]
        fragments += [p for table in (self.relations, self.nouns, self.colours, self.sizes, self.shapes)
                      for phrases in table.values() for p in phrases]
        return frozenset(w for f in fragments for w in re.findall(r"[a-z]+", re.sub(r"\{\w+\}", " ", f).lower()))


GRAMMAR = Phrasing(
    templates=(
        "Grasp the {np}.",
        "Pick up the {np}.",
        "Hand me the {np}.",
        "Get the {np}.",
        "I need the {np}.",
        "Can you grab the {np}?",
    ),
    relations={
        "leftmost": ("leftmost {np}", "{np} on the far left"),
        "rightmost": ("rightmost {np}", "{np} on the far right"),
        "nearest": ("nearest {np}", "{np} closest to you"),
        "furthest": ("furthest {np}", "{np} furthest from you"),
        "tallest": ("tallest {np}",),
        "shortest": ("shortest {np}",),
        "largest": ("largest {np}",),
        "smallest": ("smallest {np}",),
        "left_of": ("{np} to the left of {a}", "{np} left of {a}"),
        "right_of": ("{np} to the right of {a}", "{np} right of {a}"),
        "behind": ("{np} behind {a}",),
        "in_front_of": ("{np} in front of {a}",),
        "next_to": ("{np} next to {a}", "{np} beside {a}"),
        "between": ("{np} between {a} and {b}",),
    },
    generic_heads=("object", "thing", "item"),
)

# Free phrasing: politeness and filler, more relation phrasings, spoken nouns, colour words
# beyond the basic terms (none of ``data.expressions.UNSEEN_COLOUR_WORDS``, held out for their
# own benchmark), and relative clauses. "Nearest"/"closest to the robot" is along the table's
# depth from the robot, as "nearest" is. Spoken nouns are given for seen types only, and only
# for catalog nouns that name one type, so none narrows or widens what its noun says.
FREE = Phrasing(
    templates=(
        "Could you grab the {np}, please?",
        "The {np}, please.",
        "Pick up the {np} now.",
        "Please pick up the {np}.",
        "Can you get me the {np}?",
        "Grab the {np}.",
        "Take the {np}, please.",
        "I'd like the {np}.",
        "Go ahead and pick up the {np}.",
        "Could you pick up the {np} for me?",
        "Would you pick up the {np}?",
        "Pass me the {np}, please.",
        "I want the {np}.",
    ),
    relations={
        "leftmost": ("{np} furthest to the left", "{np} at the far left", "{np} furthest left",
                     "{np} on the very left"),
        "rightmost": ("{np} furthest to the right", "{np} at the far right", "{np} furthest right",
                      "{np} on the very right"),
        "nearest": ("{np} closest to the robot", "closest {np}", "{np} nearest to you", "{np} closest to me",
                    "{np} nearest the robot"),
        "furthest": ("{np} furthest from the robot", "farthest {np}", "{np} farthest away", "{np} farthest from me"),
        "tallest": ("highest {np}", "{np} standing tallest"),
        "shortest": ("lowest {np}",),
        "largest": ("biggest {np}",),
        "smallest": ("tiniest {np}",),
        "left_of": ("{np} on the left side of {a}", "{np} on the left of {a}", "{np} just left of {a}",
                    "{np} on the left-hand side of {a}"),
        "right_of": ("{np} on the right side of {a}", "{np} on the right of {a}", "{np} just right of {a}",
                     "{np} on the right-hand side of {a}"),
        "behind": ("{np} in back of {a}", "{np} on the far side of {a}", "{np} at the back of {a}",
                   "{np} just behind {a}"),
        "in_front_of": ("{np} on the near side of {a}", "{np} ahead of {a}", "{np} just in front of {a}"),
        "next_to": ("{np} by {a}", "{np} alongside {a}", "{np} close to {a}", "{np} right next to {a}"),
        "between": ("{np} in between {a} and {b}", "{np} in the middle of {a} and {b}"),
    },
    generic_heads=("one",),
    orders=("{head} that is {pred}",),
    nouns={
        "box": ("crate", "cardboard box"),
        "block": ("building block", "toy block"),
        "book": ("notebook",),
        "carton": ("juice carton",),
        "can": ("drink can",),
        "tin": ("cookie tin",),
        "puck": ("hockey puck",),
        "mug": ("tea mug",),
        "bottle": ("water bottle",),
        "bowl": ("cereal bowl",),
        "cone": ("pylon",),
        "wedge": ("door wedge",),
        "pill": ("tablet",),
        "plate": ("dinner plate",),
    },
    colours={
        "red": ("scarlet", "cherry"),
        "green": ("shamrock",),
        "blue": ("sapphire",),
        "yellow": ("golden", "mustard"),
        "orange": ("tangerine",),
        "purple": ("amethyst",),
        "pink": ("bubblegum",),
        "brown": ("chestnut", "mocha"),
        "cyan": ("turquoise",),
    },
    sizes={"small": ("little",), "large": ("big",)},
    shapes={"pointed": ("pointy",), "round": ("rounded",), "elongated": ("long",)},
)
TRAIN = GRAMMAR.plus(FREE, plain=0.5)  # half the time the catalog's own word: the grammar stays in distribution

# What the val-paraphrase split says: everyday phrasings no training text and no table holds,
# for choosing settings that must hold on new words (as the held-out paraphrases are for reporting).
VAL = Phrasing(
    templates=(
        "Retrieve the {np}.",
        "Give me the {np}.",
        "Collect the {np}.",
        "Could I have the {np}?",
        "Get hold of the {np}.",
        "Reach for the {np} and pick it up.",
    ),
    relations={
        "leftmost": ("{np} at the extreme left", "{np} over on the left edge"),
        "rightmost": ("{np} at the extreme right", "{np} over on the right edge"),
        "nearest": ("{np} nearest the front edge", "{np} positioned closest to you"),
        "furthest": ("remotest {np}", "{np} way at the back"),
        "tallest": ("loftiest {np}",),
        "shortest": ("squattest {np}",),
        "largest": ("hugest {np}",),
        "smallest": ("teeniest {np}",),
        "left_of": ("{np} to the immediate left of {a}", "{np} leftward of {a}"),
        "right_of": ("{np} to the immediate right of {a}", "{np} rightward of {a}"),
        "behind": ("{np} on the back side of {a}", "{np} located behind {a}"),
        "in_front_of": ("{np} before {a}", "{np} out in front of {a}"),
        "next_to": ("{np} up against {a}", "{np} snug against {a}"),
        "between": ("{np} wedged between {a} and {b}", "{np} with {a} on one side and {b} on the other"),
    },
    generic_heads=("article",),
    orders=("{rest} {head} coloured {colour}",),
    nouns={"box": ("storage box",), "bowl": ("soup bowl",), "book": ("textbook",)},
    colours={"green": ("kelly green",), "blue": ("ultramarine",), "yellow": ("dandelion",)},
    sizes={"small": ("smallish",), "large": ("largish",)},
    shapes={"cylindrical": ("columnar",)},
    plain=0.0,
)


def _pick(rng: np.random.Generator, options: Sequence[str]) -> str:
    return options[rng.integers(len(options))]


def _word(rng: np.random.Generator, word: str, more: Mapping[str, tuple[str, ...]], plain: float) -> str:
    """The catalog's ``word`` or, unless ``plain`` wins, one of the words listed for it."""
    others = more.get(word, ())
    if not others or rng.random() < plain:
        return word
    return _pick(rng, others)


def _ordered(rng: np.random.Generator, phrasing: Phrasing, head: str, size: str | None, colour: str | None,
             shape: str | None) -> str:
    modifiers = [w for w in (size, colour, shape) if w is not None]
    fields = {
        "head": head,
        "adj": " ".join(modifiers),
        "pred": " and ".join(modifiers),
        "rest": " ".join(w for w in (size, shape) if w is not None),
        "colour": colour or "",
    }
    needed = {"pred": bool(modifiers), "colour": colour is not None}
    usable = [o for o in phrasing.orders if all(needed.get(f, True) for f in re.findall(r"\{(\w+)\}", o))]
    order = PLAIN_ORDER if not usable or rng.random() < phrasing.plain else _pick(rng, usable)
    return " ".join(order.format(**fields).split())


def _anchor(rng: np.random.Generator, anchor: SaidAnchor, phrasing: Phrasing) -> str:
    """An anchor always in the plain order: "the blue box", never a clause inside a clause
    (a novel anchor's generic head, "the blue object", is said as stored)."""
    noun = _word(rng, anchor.noun, phrasing.nouns, phrasing.plain)
    colour = None if anchor.colour is None else _word(rng, anchor.colour, phrasing.colours, phrasing.plain)
    return " ".join(w for w in ("the", colour, noun) if w is not None)


def noun_phrase(form: SaidForm, rng: np.random.Generator, phrasing: Phrasing = TRAIN) -> str:
    """Say a form as a noun phrase without its article ("red can left of the blue box")."""
    head = (_pick(rng, phrasing.generic_heads) if form.noun is None
            else _word(rng, form.noun, phrasing.nouns, phrasing.plain))
    size, colour, shape = (None if value is None else _word(rng, value, table, phrasing.plain)
                           for value, table in ((form.size, phrasing.sizes), (form.colour, phrasing.colours),
                                                (form.shape, phrasing.shapes)))
    said = _ordered(rng, phrasing, head, size, colour, shape)
    if form.relation is not None:
        anchors = {key: _anchor(rng, a, phrasing) for key, a in zip("ab", form.anchors)}
        said = _pick(rng, phrasing.relations[form.relation]).format(np=said, **anchors)
    return said


def say(form: SaidForm, rng: np.random.Generator, phrasing: Phrasing = TRAIN) -> str:
    """Say a form as an instruction: its noun phrase inside one of the phrasing's templates."""
    return _pick(rng, phrasing.templates).format(np=noun_phrase(form, rng, phrasing))
