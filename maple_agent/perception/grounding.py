"""Ground a referring expression on measured regions: parse it, score every region.

The words are read by the language layer's one parser (``language.reference``) with the
seen types' vocabulary (``language.vocabulary.KNOWN``): noun, colour (any of the lexicon,
so "the crimson can" as readily as "the red can"), size, shape, and one relation:
leftmost / rightmost / nearest / furthest, tallest / shortest / largest / smallest, left
of / right of / behind / in front of / next to X, between X and Y. A noun or shape word is
grounded by geometry alone: each seen type's footprint, height, roundness, centre drop and
top offset at its possible scales gives a likelihood, and a word's score is the posterior
of the types it denotes; a noun no seen type has is kept and weighed by the text encoder's
prior over the seen types. Spatial words are world-frame facts seen from the robot: left =
+y, behind = +x; tallest is a region's height, largest its bulk (footprint area × height).
Besides a ranking, every region gets its absolute misfit to the query, for ``presence``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from maple_agent.language.catalog import KNOWN_TYPES, SIZES, VAL_UNSEEN_TYPES, fitted_scale
from maple_agent.language.colours import BASIC_NAMES
from maple_agent.language.reference import NounPhrase, Reference, parse
from maple_agent.language.vocabulary import KNOWN, SUPERLATIVES
from maple_agent.perception.colour_names import colour, delta_e, nearest_name, patch_distances, seen_labs

if TYPE_CHECKING:
    from maple_agent.perception.proposals import Region

OWN_COLOURS = (*BASIC_NAMES, "cyan")  # what a region may be called before a query's colour word is weighed against it
AXES = {"left_of": (1, 1.0), "right_of": (1, -1.0), "behind": (0, 1.0), "in_front_of": (0, -1.0)}
EXTREMES = {"leftmost": (1, 1.0), "rightmost": (1, -1.0), "nearest": (0, -1.0), "furthest": (0, 1.0)}

LOG_SIGMA = 0.22  # spread of log footprint and height around a type's prototype
FILL_SIGMA = 0.12
ROUND_FILL, SQUARE_FILL = 0.80, 0.95
COLOUR_SCALE = 6.0  # ΔE: a region this much worse than the best fit keeps 1/e of its score
SUPERLATIVE_SCALE = 0.03  # m behind the extreme region: 1/e
HEIGHT_SCALE = 0.02  # m below the tallest (above the shortest) region: 1/e
BULK_SCALE = 0.4  # log box volume below the largest (above the smallest) region: 1/e, about 1.5 times smaller
DROP_SIGMA = 0.08  # spread of the centre drop around a type's (0.3–0.5 for flasks in clutter)
# Each type's centre drop (``proposals.centre_drop``) alone under the overhead camera:
# ``python -m maple_agent.world.profiles`` (its first table). It tells an open cup from a
# jar or a can.
CENTRE_DROPS = {
    "box": 0.0,
    "block": 0.0,
    "book": 0.0,
    "carton": 0.0,
    "can": 0.0,
    "tin": 0.0,
    "puck": 0.0,
    "ball": 0.02,
    "mug": 0.88,
    "bottle": 0.18,
    "bowl": 0.71,
    "cone": 0.22,
    "pyramid": 0.26,
    "wedge": 0.45,
    "pill": 0.01,
    "plate": 0.0,
}
OFFSET_SIGMA = 0.15  # spread of the top offset around a type's
# Each type's top offset (``proposals.top_offset``) alone under the overhead camera, by the
# same command (its second table): a wedge's ridge lies along its edge, every other top
# near its middle.
TOP_OFFSETS = {
    "box": 0.01,
    "block": 0.06,
    "book": 0.0,
    "carton": 0.03,
    "can": 0.03,
    "tin": 0.0,
    "puck": 0.01,
    "ball": 0.02,
    "mug": 0.09,
    "bottle": 0.04,
    "bowl": 0.04,
    "cone": 0.03,
    "pyramid": 0.02,
    "wedge": 0.81,
    "pill": 0.01,
    "plate": 0.0,
}
NOUN_FLOOR = 0.25  # geometry is a weak cue; a poor fit only discounts a region
SIZE_SCALE = 0.08  # scale above (below) 1 at which "large" ("small") holds to 1/(1+e^-1)
UNKNOWN_NOUN_FLOOR = 0.25  # a poor fit to an unknown noun's text prior discounts a region, never excludes it
UNKNOWN_NOUN_TEMPERATURE = 0.05  # cosine similarity between words: a 0.05 lead makes a type e times likelier
UNNAMED_TYPES = ("plate",)  # placement targets, never what a pick names
_VAL_UNSEEN_WORDS = frozenset(w for name in VAL_UNSEEN_TYPES for w in name.split())
MIN_FIT = 0.05  # a kind misfit's ceiling, -log of this: type posteriors are overconfident when geometry misleads


# -- geometry → catalog types ------------------------------------------------------------------
@lru_cache(maxsize=1)
def _prototypes() -> tuple[list[str], np.ndarray, np.ndarray]:
    """Per type and scale: log (long, short, height), expected fill, centre drop and top offset; and the scale."""
    names, features, scales = [], [], []
    for kind in KNOWN_TYPES:
        for wanted in SIZES.values():
            s = fitted_scale(kind, wanted)
            sx, sy, sz = (d * s for d in kind.size)
            names.append(kind.name)
            features.append([np.log(max(sx, sy)), np.log(min(sx, sy)), np.log(sz),
                             ROUND_FILL if kind.round else SQUARE_FILL,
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
    measured = np.array([[np.log(max(r.long_side, 1e-3)), np.log(max(r.short_side, 1e-3)), np.log(max(r.height, 1e-3)),
                          r.fill, r.centre_drop, r.top_offset] for r in regions])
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


def phrase_scores(phrase: NounPhrase, regions: list[Region], types: list[str], posterior: np.ndarray,
                  scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How well each region fits a noun phrase: a score in (0, 1] relative to the best fit
    (for ranking), and absolute misfit (R, 2) — colour, and kind (noun, shape and size); 0 is
    a perfect fit — that says whether the phrase fits anything at all (for ``presence``)."""
    score = np.ones(len(regions))
    misfit = np.zeros((len(regions), 2))
    denoted = KNOWN.denoted(phrase.noun, phrase.shape)
    wanted = [denoted is None or t in denoted for t in types]
    if not all(wanted):
        fit = posterior[:, wanted].sum(1)
        score *= NOUN_FLOOR + (1 - NOUN_FLOOR) * fit / max(fit.max(), 1e-9)
        misfit[:, 1] = -np.log(np.maximum(fit, MIN_FIT))
    if phrase.unknown_noun is not None and UNKNOWN_NOUN_FLOOR < 1.0:
        fit = posterior @ noun_prior(phrase.unknown_noun, tuple(types))
        score *= UNKNOWN_NOUN_FLOOR + (1 - UNKNOWN_NOUN_FLOOR) * fit / max(fit.max(), 1e-9)
    cols = np.flatnonzero(wanted)
    if phrase.size is not None and len(cols):  # the region's scale under the wanted type it fits best
        s = scale[np.arange(len(regions)), cols[np.argmax(posterior[:, cols], axis=1)]]
        size_fit = _sigmoid((s - 1.0) / SIZE_SCALE if phrase.size == "large" else (1.0 - s) / SIZE_SCALE)
        score *= size_fit
        misfit[:, 1] += -np.log(np.maximum(size_fit, MIN_FIT))
    if phrase.colour is not None:
        word = colour(phrase.colour.name)
        d = np.array([patch_distances(r.rgb, word.lab)[0] for r in regions])
        score *= np.exp(-(d - d.min()) / COLOUR_SCALE)
        said = np.stack([word.seen, *seen_labs(colour_terms(word.name))])
        named = np.concatenate([said, seen_labs(OWN_COLOURS)])
        seen = np.array([patch_distances(r.rgb, named, exposure=False) for r in regions])
        # worse than the region's own colour name, the word fitting as itself or as its terms ("amber": orange, yellow)
        misfit[:, 0] = np.maximum(seen[:, :len(said)].min(1) - seen[:, len(said):].min(1), 0.0) / COLOUR_SCALE
    return score, misfit


@lru_cache(maxsize=256)
def noun_prior(word: str, types: tuple[str, ...]) -> np.ndarray:
    """P(type | a noun no known type has), over ``types``: a softmax of how close the pretrained
    text encoder puts the word to each type's nearest noun. It carries what a word means
    beyond our catalog ("golf ball" is a kind of ball); plates are never meant."""
    from maple_agent.language.encoder import TextEncoder

    encoder = TextEncoder.load()
    said = encoder.encode_one(word)
    closeness = np.full(len(types), -np.inf)
    for noun, denoted in KNOWN.nouns.items():
        if set(noun.split()) & _VAL_UNSEEN_WORDS:  # "flask bottle" would hand val-unseen a lookup test-unseen lacks
            continue
        similarity = float(encoder.encode_one(noun) @ said)
        for t, name in enumerate(types):
            if name in denoted and name not in UNNAMED_TYPES:
                closeness[t] = max(closeness[t], similarity)
    prior = np.exp((closeness - closeness.max()) / UNKNOWN_NOUN_TEMPERATURE)
    return prior / prior.sum()


@lru_cache(maxsize=256)
def colour_terms(name: str) -> tuple[str, ...]:
    """The ones of ``OWN_COLOURS`` a colour word belongs to: itself when it is one; else the
    nearest by its own colour and the nearest as the camera reads it ("amber": orange, yellow)."""
    if name in OWN_COLOURS:
        return (name,)
    word = colour(name)
    by_name = OWN_COLOURS[int(np.argmin(delta_e(np.stack([colour(n).lab for n in OWN_COLOURS]), word.lab)))]
    by_sight = OWN_COLOURS[int(np.argmin(delta_e(seen_labs(OWN_COLOURS), word.seen)))]
    return tuple(dict.fromkeys((by_name, by_sight)))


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


@dataclass(frozen=True)
class Grounding:
    """A query grounded on regions: their ranking, and each region's absolute misfit to it
    (``MISFITS``, 0 = fits perfectly; an anchor's misfit counts for every region), which
    ``presence`` turns into a probability."""

    ranked: list[tuple[int, float, str]]  # (region index, score relative to the best, label), best first
    misfit: np.ndarray  # (R, len(MISFITS))


MISFITS = ("colour", "kind", "relation")  # the target's and its anchors' colour and kind misfits add up


def superlative_values(relation: str, regions: list[Region]) -> tuple[np.ndarray, float]:
    """What a superlative makes largest in the region it names, per region, and the lead over
    a region at which that region keeps 1/e of its score."""
    if relation in EXTREMES:
        axis, sign = EXTREMES[relation]
        return sign * np.array([r.centre[axis] for r in regions]), SUPERLATIVE_SCALE
    height = np.array([r.height for r in regions])
    if relation in ("tallest", "shortest"):
        return (height if relation == "tallest" else -height), HEIGHT_SCALE
    bulk = np.log(np.maximum(np.array([r.long_side * r.short_side for r in regions]) * height, 1e-9))
    return (bulk if relation == "largest" else -bulk), BULK_SCALE


def ground(query: str | Reference, regions: list[Region]) -> Grounding:
    """Rank every region for the query; each label names the region's colour in basic terms
    and the type it looks like, "red can"."""
    parsed = parse(query) if isinstance(query, str) else query
    if not regions:
        return Grounding([], np.zeros((0, len(MISFITS))))
    types, posterior, scale = type_posteriors(regions)
    score, phrase_misfit = phrase_scores(parsed.target, regions, types, posterior, scale)
    misfit = np.zeros((len(regions), len(MISFITS)))
    misfit[:, :2] = phrase_misfit
    xy = np.array([r.centre[:2] for r in regions])
    if parsed.relation in SUPERLATIVES:
        value, lead = superlative_values(parsed.relation, regions)
        inside = score >= 0.5 * score.max()
        score = score * np.where(inside, np.exp(-(value[inside].max() - value) / lead), 0.02)
    elif parsed.relation is not None:
        chosen: list[int] = []
        for phrase in parsed.anchors:
            fit, anchor_misfit = phrase_scores(phrase, regions, types, posterior, scale)
            fit[chosen] = -1.0
            chosen.append(int(np.argmax(fit)))
            misfit[:, :2] += anchor_misfit[chosen[-1]]
        radius = np.array([0.5 * np.hypot(r.long_side, r.short_side) for r in regions])
        truth = 0.02 + relation_truth(parsed.relation, xy, radius, chosen)
        score = score * truth
        misfit[:, 2] = -np.log(truth / 1.02)
        score[chosen] *= 0.05
    score = score / max(score.max(), 1e-12)
    order = np.argsort(-score)
    ranked = [(int(i), float(score[i]), f"{nearest_name(regions[i].rgb)} "
                                        f"{types[int(np.argmax(posterior[i]))]}") for i in order]
    return Grounding(ranked, misfit)
