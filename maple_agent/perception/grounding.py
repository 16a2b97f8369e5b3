"""Ground a referring expression on measured regions: parse it, score every region.

The parser reads the RefGraspNet grammar (noun, colour, size, shape, and one relation:
leftmost / rightmost / nearest / furthest, left of / right of / behind / in front of /
next to X, between X and Y) but takes any colour of the lexicon, so it reads "the
crimson can" as readily as "the red can". A noun or shape word is grounded by geometry
alone: each catalog type's footprint, height, roundness, centre drop and top offset at its
possible scales gives a likelihood, and a word's score is the posterior of the types it
denotes. Spatial words are world-frame facts seen from the robot: left = +y, behind = +x.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.perception.colour_names import ColourWord, find_colour_words, nearest_name, patch_distances
from maple_agent.world.scene import CATALOG, SIZES, fit_scale, noun_denotations

if TYPE_CHECKING:
    from maple_agent.perception.proposals import Region

GENERIC = ("object", "thing", "item", "one")
SIZE_WORDS = {"small": "small", "little": "small", "tiny": "small", "large": "large", "big": "large"}
SUPERLATIVE_WORDS = {"leftmost": "leftmost", "rightmost": "rightmost", "nearest": "nearest", "closest": "nearest",
                     "furthest": "furthest", "farthest": "furthest"}
SUPERLATIVE_PHRASES = {"on the far left": "leftmost", "on the far right": "rightmost", "closest to you": "nearest",
                       "nearest to you": "nearest", "furthest from you": "furthest", "farthest from you": "furthest"}
ANCHORED_PHRASES = (("to the left of", "left_of"), ("left of", "left_of"), ("to the right of", "right_of"),
                    ("right of", "right_of"), ("behind", "behind"), ("in front of", "in_front_of"),
                    ("next to", "next_to"), ("beside", "next_to"))
AXES = {"left_of": (1, 1.0), "right_of": (1, -1.0), "behind": (0, 1.0), "in_front_of": (0, -1.0)}
EXTREMES = {"leftmost": (1, 1.0), "rightmost": (1, -1.0), "nearest": (0, -1.0), "furthest": (0, 1.0)}

LOG_SIGMA = 0.22  # spread of log footprint and height around a type's prototype
FILL_SIGMA = 0.12
ROUND_FILL, SQUARE_FILL = 0.80, 0.95
COLOUR_SCALE = 6.0  # ΔE: a region this much worse than the best fit keeps 1/e of its score
SUPERLATIVE_SCALE = 0.03  # m behind the extreme region: 1/e
DROP_SIGMA = 0.08  # spread of the centre drop around a type's (0.3–0.5 for flasks in clutter)
# Each type's centre drop (``proposals.centre_drop``) alone under the overhead camera:
# ``python -m maple_agent.world.profiles`` (its first table). It tells an open cup from a
# jar or a can.
CENTRE_DROPS = {
    "box": 0.0,
    "block": 0.0,
    "brick": 0.0,
    "book": 0.0,
    "carton": 0.0,
    "can": 0.0,
    "tin": 0.0,
    "puck": 0.0,
    "jar": 0.0,
    "ball": 0.02,
    "golf ball": 0.03,
    "mug": 0.88,
    "cup": 0.9,
    "bottle": 0.18,
    "flask": 0.4,
    "bowl": 0.71,
    "cone": 0.22,
    "pyramid": 0.26,
    "hexagon": 0.0,
    "wedge": 0.45,
    "pill": 0.01,
    "dumbbell": 0.03,
    "plate": 0.0,
}
OFFSET_SIGMA = 0.15  # spread of the top offset around a type's
# Each type's top offset (``proposals.top_offset``) alone under the overhead camera, by the
# same command (its second table): a wedge's ridge lies along its edge, every other top
# near its middle.
TOP_OFFSETS = {
    "box": 0.01,
    "block": 0.06,
    "brick": 0.01,
    "book": 0.0,
    "carton": 0.03,
    "can": 0.03,
    "tin": 0.0,
    "puck": 0.01,
    "jar": 0.03,
    "ball": 0.02,
    "golf ball": 0.0,
    "mug": 0.09,
    "cup": 0.1,
    "bottle": 0.04,
    "flask": 0.09,
    "bowl": 0.04,
    "cone": 0.03,
    "pyramid": 0.02,
    "hexagon": 0.02,
    "wedge": 0.81,
    "pill": 0.01,
    "dumbbell": 0.0,
    "plate": 0.0,
}
NOUN_FLOOR = 0.25  # geometry is a weak cue; a poor fit only discounts a region
SIZE_SCALE = 0.08  # scale above (below) 1 at which "large" ("small") holds to 1/(1+e^-1)


@dataclass(frozen=True)
class NounPhrase:
    """What a query says about one object."""

    noun: str | None = None
    colour: ColourWord | None = None
    size: str | None = None
    shape: str | None = None


@dataclass(frozen=True)
class ParsedQuery:
    target: NounPhrase
    relation: str | None = None
    anchors: tuple[NounPhrase, ...] = ()


@lru_cache(maxsize=1)
def _vocabulary() -> tuple[dict[str, frozenset[str]], tuple[str, ...]]:
    nouns = noun_denotations()
    shapes = tuple(sorted({t.shape for t in CATALOG}, key=lambda s: -len(s.split())))
    return nouns, shapes


def _words(text: str) -> list[str]:
    return re.findall(r"[a-z]+", text.lower())


def parse_noun_phrase(words: list[str]) -> NounPhrase:
    """Head noun (longest catalog noun, last one wins), size, shape, then colour words among the rest."""
    nouns, shapes = _vocabulary()
    used = [False] * len(words)
    noun = size = shape = None

    def take(phrases, start: int) -> str | None:
        for phrase in phrases:
            n = len(phrase.split())
            if " ".join(words[start : start + n]) == phrase and not any(used[start : start + n]):
                used[start : start + n] = [True] * n
                return phrase
        return None

    by_length = sorted(nouns, key=lambda s: -len(s.split()))
    for i in range(len(words)):
        noun = take(by_length, i) or noun
    for i in range(len(words)):
        shape = take(shapes, i) or shape
        if not used[i] and words[i] in SIZE_WORDS:
            size, used[i] = SIZE_WORDS[words[i]], True
    rest = [w if not u and w not in GENERIC else "" for w, u in zip(words, used)]
    colours = find_colour_words(rest)
    return NounPhrase(noun, colours[-1][2] if colours else None, size, shape)


def _after_article(text: str) -> list[str]:
    words = _words(text)
    return words[words.index("the") + 1 :] if "the" in words else words


def parse(query: str) -> ParsedQuery:
    """The query's target phrase, relation and anchor phrases."""
    text = " ".join(_words(query))
    if not text:
        raise ToolInputError(f"query {query!r} has no words")
    relation, anchors = None, ()
    between = re.search(r"\bbetween (.+?) and (.+)$", text)
    if between:
        relation = "between"
        anchors = (parse_noun_phrase(_after_article(between[1])), parse_noun_phrase(_after_article(between[2])))
        text = text[: between.start()]
    else:
        for phrase, name in ANCHORED_PHRASES:
            found = re.search(rf"\b{phrase} (.+)$", text)
            if found:
                relation, anchors = name, (parse_noun_phrase(_after_article(found[1])),)
                text = text[: found.start()]
                break
    if relation is None:
        for phrase, name in SUPERLATIVE_PHRASES.items():
            if re.search(rf"\b{phrase}\b", text):
                relation, text = name, re.sub(rf"\b{phrase}\b", " ", text)
                break
    if relation is None:
        for word, name in SUPERLATIVE_WORDS.items():
            if re.search(rf"\b{word}\b", text):
                relation, text = name, re.sub(rf"\b{word}\b", " ", text)
                break
    return ParsedQuery(parse_noun_phrase(_after_article(text)), relation, anchors)


# -- geometry → catalog types ------------------------------------------------------------------
@lru_cache(maxsize=1)
def _prototypes() -> tuple[list[str], np.ndarray, np.ndarray]:
    """Per type and scale: log (long, short, height), expected fill, centre drop and top offset; and the scale."""
    names, features, scales = [], [], []
    for kind in CATALOG:
        for wanted in SIZES.values():
            s = fit_scale(kind, wanted)
            sx, sy, sz = (d * s for d in kind.size)
            names.append(kind.name)
            features.append([np.log(max(sx, sy)), np.log(min(sx, sy)), np.log(sz), ROUND_FILL if kind.round else SQUARE_FILL,
                             CENTRE_DROPS[kind.name], TOP_OFFSETS[kind.name]])
            scales.append(s)
    return names, np.array(features), np.array(scales)


@lru_cache(maxsize=1)
def _columns() -> list[np.ndarray]:
    """Each type's rows of ``_prototypes`` (one per size), in the order types first appear."""
    names = _prototypes()[0]
    return [np.flatnonzero(np.array(names) == name) for name in dict.fromkeys(names)]


def type_posteriors(regions: list[Region]) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(types, P(type | region) of shape (R, T), each region's scale under each type (R, T))."""
    names, protos, scales = _prototypes()
    types = list(dict.fromkeys(names))
    measured = np.array([[np.log(max(r.long_side, 1e-3)), np.log(max(r.short_side, 1e-3)), np.log(max(r.height, 1e-3)), r.fill,
                          r.centre_drop, r.top_offset] for r in regions])
    d = measured[:, None, :] - protos[None]
    z2 = ((d[..., :3] ** 2).sum(-1) / LOG_SIGMA**2 + d[..., 3] ** 2 / FILL_SIGMA**2 + d[..., 4] ** 2 / DROP_SIGMA**2
          + d[..., 5] ** 2 / OFFSET_SIGMA**2)
    like = np.exp(-0.5 * (z2 - z2.min(axis=1, keepdims=True)))
    posterior = np.zeros((len(regions), len(types)))
    scale = np.zeros((len(regions), len(types)))
    rows = np.arange(len(regions))
    for t, cols in enumerate(_columns()):
        best = cols[np.argmax(like[:, cols], axis=1)]  # the scale that fits each region best
        posterior[:, t] = like[:, cols].sum(1)
        scale[:, t] = scales[best] * np.exp(d[rows, best, :3].mean(-1))  # measured / prototype, in size
    posterior /= posterior.sum(1, keepdims=True)
    return types, posterior, scale


def phrase_scores(phrase: NounPhrase, regions: list[Region], types: list[str], posterior: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """How well each region fits a noun phrase, in (0, 1]."""
    nouns, _ = _vocabulary()
    score = np.ones(len(regions))
    wanted = [True] * len(types)
    if phrase.noun is not None:
        wanted = [t in nouns[phrase.noun] for t in types]
    if phrase.shape is not None:
        words = set(phrase.shape.split())
        shaped = {k.name for k in CATALOG if words <= set(k.shape.split())}
        wanted = [w and t in shaped for w, t in zip(wanted, types)]
    if not all(wanted):
        fit = posterior[:, wanted].sum(1)
        score *= NOUN_FLOOR + (1 - NOUN_FLOOR) * fit / max(fit.max(), 1e-9)
    cols = np.flatnonzero(wanted)
    if phrase.size is not None and len(cols):  # the region's scale under the wanted type it fits best
        s = scale[np.arange(len(regions)), cols[np.argmax(posterior[:, cols], axis=1)]]
        score *= _sigmoid((s - 1.0) / SIZE_SCALE if phrase.size == "large" else (1.0 - s) / SIZE_SCALE)
    if phrase.colour is not None:
        d = np.array([patch_distances(r.rgb, phrase.colour.lab)[0] for r in regions])
        score *= np.exp(-(d - d.min()) / COLOUR_SCALE)
    return score


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def relation_truth(relation: str, xy: np.ndarray, radius: np.ndarray, anchors: list[int]) -> np.ndarray:
    """Soft truth of "<region> <relation> <anchor(s)>" for every region."""
    if relation == "between":
        a, b = xy[anchors[0]], xy[anchors[1]]
        span = b - a
        length = max(float(np.linalg.norm(span)), 1e-6)
        rel = xy - a
        t = rel @ span / length**2
        off = np.abs(span[0] * rel[:, 1] - span[1] * rel[:, 0]) / length
        return _sigmoid((np.minimum(t, 1 - t) - 0.1) / 0.05) * _sigmoid((0.4 * length - off) / (0.1 * length))
    (i,) = anchors
    if relation == "next_to":
        gap = np.linalg.norm(xy - xy[i], axis=1) - radius - radius[i]
        return _sigmoid((0.09 - gap) / 0.015)
    axis, sign = AXES[relation]
    delta = xy - xy[i]
    along, across = sign * delta[:, axis], np.abs(delta[:, 1 - axis])
    return _sigmoid((along - 0.02) / 0.01) * _sigmoid((along - across) / 0.02)


def ground(query: str | ParsedQuery, regions: list[Region]) -> list[tuple[int, float, str]]:
    """(region index, score, label), best first, for every region; the label names its
    colour in basic terms and the type it looks like, "red can"."""
    parsed = parse(query) if isinstance(query, str) else query
    if not regions:
        return []
    types, posterior, scale = type_posteriors(regions)
    score = phrase_scores(parsed.target, regions, types, posterior, scale)
    xy = np.array([r.centre[:2] for r in regions])
    if parsed.relation in EXTREMES:
        axis, sign = EXTREMES[parsed.relation]
        inside = score >= 0.5 * score.max()
        value = sign * xy[:, axis]
        score = score * np.where(inside, np.exp(-(value[inside].max() - value) / SUPERLATIVE_SCALE), 0.02)
    elif parsed.relation is not None:
        chosen: list[int] = []
        for phrase in parsed.anchors:
            fit = phrase_scores(phrase, regions, types, posterior, scale)
            fit[chosen] = -1.0
            chosen.append(int(np.argmax(fit)))
        radius = np.array([0.5 * np.hypot(r.long_side, r.short_side) for r in regions])
        score = score * (0.02 + relation_truth(parsed.relation, xy, radius, chosen))
        score[chosen] *= 0.05
    score = score / max(score.max(), 1e-12)
    order = np.argsort(-score)
    return [(int(i), float(score[i]), f"{nearest_name(regions[i].rgb)} {types[int(np.argmax(posterior[i]))]}") for i in order]
