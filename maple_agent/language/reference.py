"""The one parser of referring expressions: text → what it says of the target and its anchors.

"Could you grab the small crimson can to the left of the blue box, please?" reads as a
target phrase (noun can, colour crimson, size small), a relation (left_of) and an anchor
phrase (noun box, colour blue). It reads the generator's grammar and everyday variants of
it: post-nominal modifiers ("the can that is red", "the red one"), politeness and filler,
more ways to say each relation (``language.vocabulary``) and every colour of the lexicon.

Words it does not know are not errors: a head noun no known type has is kept as
``unknown_noun`` (perception weighs it by the text encoder), other unknown words are kept
in ``unread``; a strict reader (the rule planner) refuses them itself. When reading past
them finds a relation ("the can located on the left side of the box"), that reading wins,
and ``wording`` gives the text without them: what the network reads, so it sees phrasing it
was trained on. When it finds none, the relation reader (``language.relations``, the text
encoder's) may lend one it is sure of ("the can leftward of the box"), if the words have
that relation's shape. The encoder never picks a substitute word: its similarities put
antonyms side by side (leftmost/rightmost 0.89, behind/front 0.69). What is no referring
expression at all is a typed ``ToolInputError``: text in another
script, nothing left once filler is set aside, or noise.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import TYPE_CHECKING

from maple_agent.errors import ToolInputError
from maple_agent.language.colours import BASIC_NAMES, ColourName, find_colour_words, lexicon
from maple_agent.language.vocabulary import (
    ANCHORED,
    ANCHORED_PHRASES,
    ARTICLES,
    COPULAS,
    FILLER,
    HEADS,
    KNOWN,
    LEADERS,
    RELATIVES,
    SIZE_ALIASES,
    SUPERLATIVE_PHRASES,
    TRAILERS,
    VIEWERS,
    Vocabulary,
    plural,
)

if TYPE_CHECKING:
    from maple_agent.language.relations import RelationReader

COLOUR_HEADS = frozenset((*BASIC_NAMES, "cyan"))  # colour words that may end a phrase ("the red"), never a head noun
HEAD_PLURALS = frozenset(plural(h) for h in HEADS)
MAX_SYMBOL_SHARE = 0.25  # of the non-space characters: more digits and symbols than this is noise, not a phrase
MIN_KNOWN_SHARE = 0.2  # of the words, once there are NOISE_WORDS: fewer known than this is noise
NOISE_WORDS = 6
PARTICIPLES = ("ing", "ed")  # "sitting", "placed": after a noun these say where it is, they name nothing
# A reading past these could say the opposite.
NEGATIONS = frozenset(("not", "no", "never", "without", "except", "nor", "but", "isn", "aren", "than"))
PUNCTUATION = set(".,;:!?'\"-()")
_SUPERLATIVES_LONGEST = sorted(SUPERLATIVE_PHRASES, key=lambda p: -len(p.split()))
_ANCHORED_LONGEST = sorted(ANCHORED_PHRASES, key=lambda p: -len(p.split()))


@dataclass(frozen=True)
class NounPhrase:
    """What a phrase says of one object. ``noun`` is a noun of the vocabulary read with (singular);
    ``unknown_noun`` a head noun it lacks ("the teapot"): it names something, so it is kept;
    ``generic``: the head was "object", "thing", "item" or "one"; ``unread``: other words it
    does not know, in order."""

    noun: str | None = None
    colour: ColourName | None = None
    size: str | None = None
    shape: str | None = None
    unknown_noun: str | None = None
    generic: bool = False
    plural: bool = False
    unread: tuple[str, ...] = ()

    @property
    def says_nothing(self) -> bool:
        return not (self.noun or self.colour or self.size or self.shape or self.unknown_noun or self.generic)


@dataclass(frozen=True)
class Reference:
    """A referring expression: its target phrase, at most one relation, and the relation's anchors."""

    target: NounPhrase
    relation: str | None = None
    anchors: tuple[NounPhrase, ...] = ()


def words_of(text: str) -> list[str]:
    """Lower-case Latin words, 'gray' spelt 'grey'."""
    return [w.replace("gray", "grey") for w in re.findall(r"[a-z]+", text.lower())]


def parse(text: str, vocabulary: Vocabulary = KNOWN) -> Reference:
    """The target phrase, relation and anchor phrases of ``text``, with the nouns and shape
    words of ``vocabulary`` (by default the seen types': perception's)."""
    return _reading(text, vocabulary)[0]


def wording(text: str, vocabulary: Vocabulary = KNOWN) -> str:
    """``text`` as ``parse`` read it: without the words it read past (see the module), else as said."""
    return _reading(text, vocabulary)[1]


@contextmanager
def reading_with(reader: RelationReader) -> Iterator[None]:
    """Parse with ``reader`` as the relation reader inside the block, every text read afresh;
    the shipped reader again after it (a sweep's thresholds, the tables alone)."""
    from maple_agent.language import relations

    relations.use(reader)
    _reading.cache_clear()
    try:
        yield
    finally:
        relations.use(None)
        _reading.cache_clear()


@lru_cache(maxsize=4096)
def _reading(text: str, vocabulary: Vocabulary) -> tuple[Reference, str]:
    reference = _parse_once(text, vocabulary)
    words = words_of(text)
    if any(w in NEGATIONS for w in words):
        return reference, text
    skipped = _skippable(words, vocabulary)
    past = _read_past(text, words, skipped, reference, vocabulary) if skipped else None
    if past is not None:
        return past
    if reference.relation is None and _new_words(words, reference, vocabulary):
        return _read_by_encoder(text, reference, vocabulary), text
    return reference, text


def _read_past(text: str, words: list[str], skipped: list[int], reference: Reference,
               vocabulary: Vocabulary) -> tuple[Reference, str] | None:
    """The reading without the ``skipped`` words, when it finds the relation (the same one, if
    the first reading found any)."""
    plain = _without(text, skipped)
    try:
        past = _parse_once(plain, vocabulary)
    except ToolInputError:
        return None
    if past.relation is None or reference.relation not in (None, past.relation) or past.target.says_nothing:
        return None
    unread = tuple(words[i] for i in skipped)
    return replace(past, target=replace(past.target, unread=(*unread, *past.target.unread))), plain


def _new_words(words: list[str], reference: Reference, vocabulary: Vocabulary) -> list[str]:
    """The phrase's words no table knows, but its head nouns."""
    known = _known_words(vocabulary, requests=False)
    heads = {p.unknown_noun for p in (reference.target, *reference.anchors)}
    start = words.index("the") if "the" in words else 0
    return [w for w in words[start:] if w not in known and w not in heads]


def _read_by_encoder(text: str, reference: Reference, vocabulary: Vocabulary) -> Reference:
    """``reference`` with the relation the encoder's reader is sure of (``language.relations``),
    when the phrase has the shape that relation needs; else ``reference`` as it was."""
    from maple_agent.language.relations import shipped_reader

    reader = shipped_reader()
    relation = reader.read(text).relation if reader is not None else None
    if relation is None:
        return reference
    if relation not in ANCHORED:
        return replace(reference, relation=relation)
    return _anchored_by_shape(_phrase_of(text, vocabulary), relation, vocabulary) or reference


def _anchored_by_shape(words: list[str], relation: str, vocabulary: Vocabulary) -> Reference | None:
    """The target phrase up to its known head noun, the anchors from the next article on (two,
    joined by "and", for between); None when the words do not fall into that shape."""
    heads = _noun_words(vocabulary) | set(HEADS) | HEAD_PLURALS
    first = next((i for i, w in enumerate(words) if w in ARTICLES), None)
    head = next((i for i in range(first + 1, len(words)) if words[i] in heads), None) if first is not None else None
    if head is None:
        return None
    while head + 1 < len(words) and words[head + 1] in heads:
        head += 1
    start = next((i for i in range(head + 1, len(words)) if words[i] in ARTICLES), None)
    if start is None:
        return None
    rest = words[start:]
    if relation == "between":
        if "and" not in rest:
            return None
        parts = [rest[: rest.index("and")], rest[rest.index("and") + 1 :]]
    else:
        parts = [rest]
    anchors = tuple(_noun_phrase(part, vocabulary) for part in parts)
    if any(a.noun is None and not a.generic and a.colour is None for a in anchors):
        return None
    target = _noun_phrase(words[: head + 1], vocabulary)
    return Reference(replace(target, unread=(*target.unread, *words[head + 1 : start])), relation, anchors)


def _skippable(words: list[str], vocabulary: Vocabulary) -> list[int]:
    """Where the phrase's words no table knows stand (a request's own words before the first
    article are set aside anyway), unless one could be a head noun: after an article, a colour,
    size or shape word, or after another new word and no participle ("the teapot", "the tea
    pot", but "the teapot sitting")."""
    known, nouns = _known_words(vocabulary, requests=False), _noun_words(vocabulary)
    modifiers = _modifier_words(vocabulary)
    start = words.index("the") if "the" in words else 0

    def may_be_head(i: int) -> bool:
        before = words[i - 1]
        after_modifier = before in modifiers and before not in nouns
        return after_modifier or (before not in known and not words[i].endswith(PARTICIPLES))

    return [i for i in range(start, len(words)) if words[i] not in known and not (i and may_be_head(i))]


def _without(text: str, skipped: list[int]) -> str:
    """``text`` without its ``skipped``-th words (as ``words_of`` counts them) and a hyphen joining one on."""
    spans = [m.span() for m in re.finditer(r"[A-Za-z]+", text)]
    kept, start = [], 0
    for i in skipped:
        a, b = spans[i]
        a -= text[a - 1 : a] == "-"
        kept.append(text[start:a])
        start = b
    return " ".join("".join([*kept, text[start:]]).split())


def _phrase_of(text: str, vocabulary: Vocabulary) -> list[str]:
    """The words that say the phrase: without filler and what a request says after it."""
    words = [w for w in _readable_words(text, vocabulary) if w not in FILLER]
    while trailer := next((t for t in TRAILERS if words[-len(t.split()):] == t.split()), None):
        words = words[: -len(trailer.split())]
    return words


def _parse_once(text: str, vocabulary: Vocabulary) -> Reference:
    words = _phrase_of(text, vocabulary)
    if not words:
        raise ToolInputError(f"query {text!r} names nothing once its filler is set aside",
                             hint="name the object: 'the red can', 'the tallest box'")
    reference = _reference(words, vocabulary)
    if reference.target.says_nothing and reference.relation is None:
        raise ToolInputError(f"query {text!r} names no object, colour, size, shape or relation",
                             hint="name the object: 'the red can', 'the tallest box'")
    if any(a.says_nothing for a in reference.anchors):
        raise ToolInputError(f"query {text!r} says {reference.relation} but not of what",
                             hint="name the other object too: 'the can left of the blue box'")
    return reference


def _readable_words(text: str, vocabulary: Vocabulary) -> list[str]:
    """The text's words, or a typed error when it is in another script or noise."""
    words = words_of(text)
    latin = sum(c.isascii() and c.isalpha() for c in text)
    other = sum(c.isalpha() and not c.isascii() for c in text)
    if other > latin:
        raise ToolInputError(f"query {text!r} is not written in the Latin alphabet",
                             hint="say it in English: 'the red can'")
    if not words:
        raise ToolInputError(f"query {text!r} has no words", hint="name the object: 'the red can'")
    marks = [c for c in text if not c.isspace()]
    symbols = sum(not c.isalpha() and c not in PUNCTUATION for c in marks)
    known = sum(w in _known_words(vocabulary) for w in words)
    if symbols > MAX_SYMBOL_SHARE * len(marks) or (len(words) >= NOISE_WORDS and known < MIN_KNOWN_SHARE * len(words)):
        raise ToolInputError(f"query {text[:40]!r}… reads as noise, not a referring expression "
                             f"({known} of its {len(words)} words known, {symbols} digits or symbols)",
                             hint="name the object: 'the red can'")
    return words


@lru_cache(maxsize=8)
def _known_words(vocabulary: Vocabulary, requests: bool = True) -> frozenset[str]:
    """Every word some table holds: what tells a phrase with a few new words from noise
    (``requests``: with the words a request says before its phrase, "could you hand me")."""
    phrases = [*ARTICLES, *FILLER, *RELATIVES, *COPULAS, *SIZE_ALIASES, *HEADS, *HEAD_PLURALS, *VIEWERS, *TRAILERS,
               *SUPERLATIVE_PHRASES, *ANCHORED_PHRASES, *vocabulary.spoken, *vocabulary.plurals, *vocabulary.shapes,
               *lexicon(), "to", "from", "and",
               *(LEADERS if requests else ())]
    return frozenset(w for p in phrases for w in p.split())


@lru_cache(maxsize=4)
def _noun_words(vocabulary: Vocabulary) -> frozenset[str]:
    return frozenset(w for p in (*vocabulary.spoken, *vocabulary.plurals) for w in p.split())


@lru_cache(maxsize=4)
def _modifier_words(vocabulary: Vocabulary) -> frozenset[str]:
    """Words that come before a head noun: articles, sizes, shapes and colour names."""
    phrases = [*ARTICLES, *SIZE_ALIASES, *vocabulary.shapes, *lexicon()]
    return frozenset(w for p in phrases for w in p.split()) - {"of"}


# -- relations --------------------------------------------------------------------------------
def _starts_at(words: list[str], i: int, phrase: str) -> bool:
    said = phrase.split()
    return words[i : i + len(said)] == said


def _viewer_after(words: list[str], i: int) -> int:
    """How many words from ``i`` say who is near or far: "to you", "from the robot", "you"; 0 if none."""
    start = i + 1 if words[i : i + 1] in (["to"], ["from"]) else i
    for viewer in VIEWERS:
        if _starts_at(words, start, viewer):
            return start - i + len(viewer.split())
    return 0


def _anchored(words: list[str]) -> tuple[int, int, str] | None:
    """The first anchored relation said: (start, end of its words, relation), longest at a place.

    "closest to X" with X no viewer is next to X ("the can closest to the box")."""
    for i in range(len(words)):
        for phrase in _ANCHORED_LONGEST:
            if _starts_at(words, i, phrase):
                return i, i + len(phrase.split()), ANCHORED_PHRASES[phrase]
        nearest_to = SUPERLATIVE_PHRASES.get(words[i]) == "nearest" and words[i + 1 : i + 2] == ["to"]
        if nearest_to and not _viewer_after(words, i + 1):
            return i, i + 2, "next_to"
    return None


def _superlative(words: list[str]) -> tuple[list[str], str] | None:
    """The words without the superlative they say (and who the nearest is nearest to), and which."""
    for i in range(len(words)):
        for phrase in _SUPERLATIVES_LONGEST:
            if _starts_at(words, i, phrase):
                relation, end = SUPERLATIVE_PHRASES[phrase], i + len(phrase.split())
                if relation in ("nearest", "furthest"):
                    end += _viewer_after(words, end)
                return words[:i] + words[end:], relation
    return None


def _reference(words: list[str], vocabulary: Vocabulary) -> Reference:
    found = _anchored(words)
    if found is not None:
        start, end, relation = found
        rest = words[end:]
        if relation == "between":
            cut = rest.index("and") if "and" in rest else len(rest)
            anchors = (_noun_phrase(rest[:cut], vocabulary), _noun_phrase(rest[cut + 1:], vocabulary))
        else:
            anchors = (_noun_phrase(rest, vocabulary),)
        return Reference(_noun_phrase(words[:start], vocabulary), relation, anchors)
    said = _superlative(words)
    if said is not None:
        return Reference(_noun_phrase(said[0], vocabulary), said[1])
    return Reference(_noun_phrase(words, vocabulary))


# -- noun phrases -----------------------------------------------------------------------------
def _phrase_words(words: list[str]) -> tuple[list[str], list[str]]:
    """(words before the phrase's first "the", which are no part of it: "pick up the can";
    the phrase's words, a relative clause's before the head: "can that is red" → "red can")."""
    cut = words.index("the") + 1 if "the" in words else 0
    before, words = words[: max(cut - 1, 0)], words[cut:]
    for k in range(1, len(words)):
        if words[k] in RELATIVES and any(w not in ARTICLES for w in words[:k]):
            after = [w for w in words[k + 1 :] if w != "and"]  # "that is small and red"
            while after and after[0] in COPULAS:
                after = after[1:]
            words = after + words[:k]
            break
    return before, [w for w in words if w not in ARTICLES and w not in COPULAS]


def _noun_phrase(said: list[str], vocabulary: Vocabulary) -> NounPhrase:
    """Head noun (the longest known noun at a place; the last one wins), size, shape, then colour
    words among the rest. Without a known noun, the phrase's last word is its head unless it is
    generic, a size, a shape or a basic colour word: "the red apple" names an apple, red, not
    the colour apple."""
    before, words = _phrase_words(said)
    used = [False] * len(words)

    def take(phrases: tuple[str, ...], start: int) -> str | None:
        for phrase in phrases:
            n = len(phrase.split())
            if words[start : start + n] == phrase.split() and not any(used[start : start + n]):
                used[start : start + n] = [True] * n
                return phrase
        return None

    noun = size = shape = unknown = None
    generic = many = False
    for i in range(len(words)):
        said_noun = take(vocabulary.said_nouns, i)
        if said_noun is not None:
            noun = vocabulary.spoken.get(said_noun) or vocabulary.plurals[said_noun]
            many = said_noun in vocabulary.plurals
    for i, word in enumerate(words):
        said_shape = take(vocabulary.said_shapes, i)
        shape = vocabulary.shapes[said_shape] if said_shape is not None else shape
        if used[i]:
            continue
        if word in SIZE_ALIASES:
            size, used[i] = SIZE_ALIASES[word], True
        elif word in HEADS or word in HEAD_PLURALS:
            generic, many, used[i] = True, many or word in HEAD_PLURALS, True
    if noun is None and not generic and words and not used[-1] and words[-1] not in COLOUR_HEADS:
        unknown, used[-1] = words[-1], True
    colours = find_colour_words([w if not u else "" for w, u in zip(words, used)])
    for start, end, _ in colours:
        used[start:end] = [True] * (end - start)
    unread = (*before, *(w for w, u in zip(words, used) if not u and w not in RELATIVES))
    return NounPhrase(noun, colours[-1][2] if colours else None, size, shape, unknown, generic, many, unread)

