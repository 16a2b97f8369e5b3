"""The words of referring expressions: nouns, shapes, sizes, heads, filler, and the relations.

One table for each kind of word, read by the one parser (``language.reference``). Each holds
this module's own words and every word the training phrasing says (``language.phrasing.TRAIN``),
so whatever the generator says is read back. A ``Vocabulary`` is the nouns and shape words
of some catalog types: perception knows the seen types' (``KNOWN``) and nothing of a
held-out type; the planners and the generator know every type's (``EVERY``).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property

from maple_agent.language.catalog import CATALOG, KNOWN_TYPES, ObjectType, noun_denotations
from maple_agent.language.phrasing import TRAIN, Phrasing

SUPERLATIVES = ("leftmost", "rightmost", "nearest", "furthest", "tallest", "shortest", "largest", "smallest")
DIRECTIONS = ("left_of", "right_of", "behind", "in_front_of")
ANCHORED = (*DIRECTIONS, "next_to", "between")
RELATIONS = (*SUPERLATIVES, *ANCHORED)
POSITIONAL = ("leftmost", "rightmost", "nearest", "furthest")  # superlatives of where a thing stands, not what it is

SIZE_WORDS = ("small", "large")  # what the generator says ("medium" is never said)
ARTICLES = ("the", "a", "an", "this", "that", "these", "those")
FILLER = ("please", "now", "thanks", "there", "here")  # politeness and filler: never a word of the phrase
RELATIVES = ("that",)  # "the can that is red": what follows is said of the head
COPULAS = ("is", "are")
# No table holds a word only the held-out paraphrases say (``language.paraphrase``), save
# "thanks", filler since before they were written: "which" and "'s" are read as any unknown
# word is, ignored ("the can which is red" still reads as a red can).
VIEWERS = ("you", "me", "the robot")  # "closest to you", "nearest me", "furthest from the robot"


def _said(words: Mapping[str, str], phrasing: Mapping[str, Iterable[str]]) -> dict[str, str]:
    """``words`` and a phrasing's words for the same things (each listed under what it means)."""
    return {**words, **{said: meant for meant, options in phrasing.items() for said in options}}


def relation_phrases(phrasing: Phrasing) -> tuple[dict[str, str], dict[str, str]]:
    """(superlative phrases, anchored phrases) → relation, as a phrasing's relation templates say
    them: "closest {np}" and "{np} farthest away" are superlative, "{np} by {a}" anchored."""
    superlative, anchored = {}, {}
    for relation, templates in phrasing.relations.items():
        for template in templates:
            said = template.replace("{np}", " ").split("{a}")
            (anchored if len(said) > 1 else superlative)[" ".join(re.findall(r"[a-z]+", said[0].lower()))] = relation
    return superlative, anchored


# Every way a relation is read, anywhere in a phrase: "the tallest can", "the can on the far left";
# an anchored phrase is followed by its anchor (two for "between", joined by "and"). This
# module's own words, then the training phrasing's (which must mean the same where they meet).
OWN_SUPERLATIVES = {
    "leftmost": "leftmost", "rightmost": "rightmost", "on the far left": "leftmost", "on the far right": "rightmost",
    "nearest": "nearest", "closest": "nearest", "furthest": "furthest", "farthest": "furthest",
    "tallest": "tallest", "highest": "tallest", "shortest": "shortest", "lowest": "shortest",
    "largest": "largest", "biggest": "largest", "smallest": "smallest", "tiniest": "smallest",
}
OWN_ANCHORED = {
    "to the left of": "left_of", "on the left side of": "left_of", "on the left of": "left_of", "left of": "left_of",
    "to the right of": "right_of", "on the right side of": "right_of", "on the right of": "right_of",
    "right of": "right_of",
    "behind": "behind", "in back of": "behind", "in front of": "in_front_of",
    "next to": "next_to", "beside": "next_to", "near": "next_to", "by": "next_to", "between": "between",
}
TRAINED_SUPERLATIVES, TRAINED_ANCHORED = relation_phrases(TRAIN)
SUPERLATIVE_PHRASES = {**OWN_SUPERLATIVES, **TRAINED_SUPERLATIVES}
ANCHORED_PHRASES = {**OWN_ANCHORED, **TRAINED_ANCHORED}
SIZE_ALIASES = _said({"small": "small", "little": "small", "tiny": "small", "large": "large", "big": "large"},
                     TRAIN.sizes)
# generic heads: no category said
HEADS = tuple(dict.fromkeys(("object", "thing", "item", "one", *TRAIN.generic_heads)))
# What instruction templates say before the phrase ("could you grab the"): words of a request, no part of it.
LEADERS = tuple(sorted({w for t in TRAIN.templates for w in re.findall(r"[a-z]+", t.split("{np}")[0].lower())}))
# What instruction templates say after the phrase ("…, please", "… for me"): never part of it.
TRAILERS = tuple(sorted({" ".join(re.findall(r"[a-z]+", t.split("{np}")[1].lower())) for t in TRAIN.templates} - {""},
                        key=lambda t: -len(t.split())))


def plural(word: str) -> str:
    """The plural the planners read ("boxes", "cans")."""
    return word + ("es" if word.endswith(("s", "x", "sh", "ch")) else "s")


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """The nouns and shape words of ``types``, what each one denotes, and the training
    phrasing's other words for them ("crate" for box, "pointy" for pointed). Two are the same
    vocabulary only when they are one object (it keys the parser's caches)."""

    types: tuple[ObjectType, ...]

    @cached_property
    def nouns(self) -> dict[str, frozenset[str]]:
        """Every catalog noun of the types (names, synonyms and their last words) → the types it can mean."""
        return noun_denotations(self.types)

    @cached_property
    def spoken(self) -> dict[str, str]:
        """Every word said for one of the nouns → the catalog noun it stands for."""
        return _said({noun: noun for noun in self.nouns}, {n: w for n, w in TRAIN.nouns.items() if n in self.nouns})

    @cached_property
    def plurals(self) -> dict[str, str]:
        """The plural of every spoken noun (its last word made plural) → the catalog noun."""
        found = {_plural_of(word): noun for word, noun in self.spoken.items()}
        return {said: noun for said, noun in found.items() if said not in self.spoken}

    @cached_property
    def shapes(self) -> dict[str, str]:
        """Every shape word of the types, and the training phrasing's others → the catalog's."""
        own = {t.shape: t.shape for t in self.types if t.shape}
        return _said(own, {s: w for s, w in TRAIN.shapes.items() if s in own})

    @cached_property
    def said_nouns(self) -> tuple[str, ...]:
        """Spoken nouns and plurals, longest first, so "golf ball" is read before "ball"."""
        return _longest((*self.spoken, *self.plurals))

    @cached_property
    def said_shapes(self) -> tuple[str, ...]:
        return _longest(tuple(self.shapes))

    def denoted(self, noun: str | None = None, shape: str | None = None) -> frozenset[str] | None:
        """The types a noun and a shape word allow together (None: they allow any)."""
        wanted = None if noun is None else self.nouns.get(noun, frozenset())
        if shape is not None:
            words = set(shape.split())
            shaped = frozenset(t.name for t in self.types if words <= set(t.shape.split()))
            wanted = shaped if wanted is None else wanted & shaped
        return wanted


def _longest(phrases: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(sorted(phrases, key=lambda s: -len(s.split())))


def _plural_of(noun: str) -> str:
    *first, last = noun.split()
    return " ".join([*first, plural(last)])


KNOWN = Vocabulary(KNOWN_TYPES)  # the seen types': what perception may know
EVERY = Vocabulary(CATALOG)  # the whole catalog's: what the generator says and the planners read


def spoken_nouns(kind: ObjectType) -> tuple[str, ...]:
    """The nouns the generator may say for a type: its name first, then the synonyms safe to say.

    None that contains a size word or another type's name: "small sphere" (golf ball) would
    read as size + noun, and "tin can" or "flask bottle" name another catalog type; saying
    them would make the grammar ambiguous.
    """
    others = [set(t.name.split()) for t in CATALOG if t.name != kind.name]
    safe = tuple(s for s in kind.synonyms
                 if not set(s.split()) & set(SIZE_WORDS) and not any(name <= set(s.split()) for name in others))
    return (kind.name, *safe)
