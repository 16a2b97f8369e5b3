"""Mask ensembling, the paper's rule: trust MapleGrasp's mask unless it is unsure.

When the network's mask confidence is below τ, the second source's candidate with the
highest IoU with the network's mask (or, when none overlaps, the source's best) becomes
the pooling mask: the network's features are pooled with it before the grasp heads, so
grasps come from the network and the object's extent from the second source. τ, how many
candidates take part, τ_q and the geometric types (below) are set by ``maple-agent eval
ensemble-sweep`` on val and val-unseen and shipped in ``checkpoints/ensemble.json``.

One addition to the paper's rule: a query that names a thing no seen type is (its parse
has an unknown head noun: "the dumbbell", "the teapot") counts as unsure whatever its
confidence, because that confidence says how sure the network is of *some* object, not that
it knows what the noun looks like; then the source's best candidate is pooled. Words the
network merely never met in training ("please", "crimson", "the one that is red") are no
such sign: the pretrained text encoder reads them.

The same rule for the grasp (``choose_grasps``): the network's grasps stand unless it is
unsure of them too, when its best grasp's quality is below τ_q or the query names a thing
no seen type is; then the grasps come from the pooled mask's geometry, as the zero-shot
baseline's do. They also do when the pooled mask looks like one of ``geometric_types``
(``proposals.looks_like``: its geometry read as a seen type, no words needed), the types
whose grasps geometry gets right more often than the network on both val splits.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from maple_agent.errors import ToolInputError
from maple_agent.language.catalog import KNOWN_TYPES
from maple_agent.language.reference import parse
from maple_agent.perception.detector import Detection, MapleDetector
from maple_agent.perception.metrics import mask_iou
from maple_agent.perception.proposals import Candidate, MaskSource, looks_like
from maple_agent.perception.zero_shot import geometric_grasps
from maple_agent.types import CameraView, Grasp2D

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "ensemble.json"


@dataclass(frozen=True)
class EnsembleConfig:
    threshold: float = 0.9  # τ: below this mask confidence the second source's mask is pooled
    top_k: int = 3  # how many of the source's ranked candidates may be chosen
    grasp_threshold: float = 0.0  # τ_q: below this best-grasp quality the grasps come from the mask's geometry
    geometric_types: tuple[str, ...] = ()  # what the pooled mask looks like when its grasps come from its geometry
    checkpoint_sha256: str | None = None  # the checkpoint τ was swept for
    unknown_nouns_unsure: bool = True  # a query naming a thing no seen type is counts as unsure

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.01:
            raise ToolInputError(f"ensemble threshold must lie in [0, 1.01], got {self.threshold}")
        if self.top_k < 1:
            raise ToolInputError(f"ensemble top_k must be at least 1, got {self.top_k}")
        if not 0.0 <= self.grasp_threshold <= 1.01:
            raise ToolInputError(f"ensemble grasp_threshold must lie in [0, 1.01], got {self.grasp_threshold}")
        unknown = sorted(set(self.geometric_types) - {kind.name for kind in KNOWN_TYPES})
        if unknown:
            raise ToolInputError(f"ensemble geometric_types names no known (seen) type: {', '.join(unknown)}")

    def unknown_nouns(self, query: str) -> list[str]:
        """The head nouns of ``query`` (target and anchors) that no seen type has (none when
        ``unknown_nouns_unsure`` is off): any makes the rule unsure of the mask and the grasps."""
        if not self.unknown_nouns_unsure:
            return []
        parsed = parse(query)
        return [p.unknown_noun for p in (parsed.target, *parsed.anchors) if p.unknown_noun is not None]

    @classmethod
    def load(cls, path: str | Path = SHIPPED) -> EnsembleConfig:
        """The swept setting (the defaults when no sweep has been shipped)."""
        path = Path(path)
        if not path.is_file():
            return cls()
        data = json.loads(path.read_text(encoding="utf-8"))
        return cls(threshold=float(data["threshold"]), top_k=int(data["top_k"]),
                   grasp_threshold=float(data.get("grasp_threshold", 0.0)),
                   geometric_types=tuple(data.get("geometric_types", ())),
                   checkpoint_sha256=data.get("checkpoint_sha256"))


@dataclass(frozen=True)
class Choice:
    """What the rule decided for one detection."""

    mask: np.ndarray | None  # the pooling mask, or None: keep the network's
    reason: str
    candidate: Candidate | None = None
    iou: float = 0.0
    geometric: bool = False  # the grasps came from the mask's geometry, not the network's heads
    grasp_reason: str = ""


def choose(network_mask: np.ndarray, confidence: float, candidates: list[Candidate], config: EnsembleConfig,
           force: bool = False, unread: list[str] | tuple[str, ...] = ()) -> Choice:
    """The paper's rule on one network mask and the source's ranked candidates; ``unread``:
    the query's nouns no seen type has (see ``EnsembleConfig.unknown_nouns``)."""
    if confidence >= config.threshold and not force and not unread:
        return Choice(None, f"confidence {confidence:.2f} >= τ {config.threshold:.2f}: the network's mask")
    pool = candidates[: config.top_k]
    if not pool:
        return Choice(None, "the second source proposed nothing: the network's mask")
    if unread:
        return Choice(pool[0].mask, f"names no seen type ({', '.join(unread)}): the source's best", pool[0],
                      mask_iou(network_mask, pool[0].mask))
    ious = [mask_iou(network_mask, c.mask) for c in pool]
    best = int(np.argmax(ious))
    if ious[best] > 0.0:
        return Choice(pool[best].mask, f"candidate {best} overlaps the network's mask most (IoU {ious[best]:.2f})",
                      pool[best], ious[best])
    return Choice(pool[0].mask, "no candidate overlaps the network's mask: the source's best", pool[0], 0.0)


def choose_grasps(view: CameraView, mask: np.ndarray, network: list[Grasp2D], config: EnsembleConfig,
                  names: list[str] | tuple[str, ...] = (), k: int = 5) -> tuple[list[Grasp2D], str]:
    """The rule's grasp half on the pooled ``mask`` (view resolution): the network's ranked
    grasps, or the mask's geometric ones when the best is below τ_q, ``names`` (see
    ``EnsembleConfig.unknown_nouns``) are given, or the mask looks like one of
    ``geometric_types``; returns the grasps and why."""
    best = network[0].quality if network else 0.0
    if names:
        why = f"names no seen type ({', '.join(names)})"
    elif best < config.grasp_threshold:
        why = f"best grasp quality {best:.2f} < τ_q {config.grasp_threshold:.2f}"
    elif config.geometric_types and (looks := looks_like(view, mask)) in config.geometric_types:
        why = f"the mask looks like a {looks}, whose grasps the network gets wrong more often than geometry"
    else:
        return network, f"best grasp quality {best:.2f} >= τ_q {config.grasp_threshold:.2f}: the network's grasps"
    geometric = geometric_grasps(view, np.asarray(mask) > 0.5, k)
    if not geometric:
        return network, f"{why}, but the mask is too small for a geometric grasp: the network's grasps"
    return geometric, f"{why}: grasps from the mask's geometry"


def ensemble_detect(detector: MapleDetector, source: MaskSource, view: CameraView, query: str, config: EnsembleConfig,
                    k: int = 5, force: bool = False, network: Detection | None = None,
                    candidates: list[Candidate] | None = None) -> tuple[Detection, Choice]:
    """Detect with the network, apply the rule to the mask, pool the kept one (the network's
    own, or the chosen candidate) for the grasps, then apply the rule to the grasps; the
    returned detection's mask is the one its grasps came from. ``network``: a detection
    already made of ``query`` on ``view`` (with or without grasps); ``candidates``: the
    source's, already proposed for it."""
    # the grasp heads run once, on the mask the rule keeps
    network = network or detector.detect(view, query, k=k, grasps=False)
    unread = config.unknown_nouns(query)
    confident = network.confidence >= config.threshold and not force and not unread
    if not confident and candidates is None:
        candidates = source.propose(view, query)
    choice = choose(network.mask, network.confidence, [] if confident else candidates, config, force, unread)
    if choice.mask is None:
        detection = network if network.grasps else detector.detect(view, query, k=k, reuse=network)
    else:
        pooled = detector.detect(view, query, pooling_mask=choice.mask, k=k, reuse=network)
        detection = replace(pooled, mask=choice.mask.astype(np.float32), confidence=network.confidence)
    grasps, why = choose_grasps(view, detection.mask, detection.grasps, config, unread, k)
    return replace(detection, grasps=grasps), replace(choice, geometric=grasps is not detection.grasps,
                                                      grasp_reason=why)
