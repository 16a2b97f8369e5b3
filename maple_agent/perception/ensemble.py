"""Mask ensembling, the paper's rule: trust MapleGrasp's mask unless it is unsure.

When the network's mask confidence is below τ, the second source's candidate with the
highest IoU with the network's mask (or, when none overlaps, the source's best) becomes
the pooling mask: the network's features are pooled with it before the grasp heads, so
grasps come from the network and the object's extent from the second source. τ and how
many of the source's ranked candidates take part are set by ``maple-agent eval
ensemble-sweep`` on the val split and shipped in ``checkpoints/ensemble.json``, with the
checkpoint they were swept for.

One addition to the paper's rule: a query with words the network never learnt (they reach
it as <unk>, "the crimson can", or as the never-trained embedding of an unseen type's
noun, "the dumbbell") counts as unsure whatever its confidence, because the network's
confidence says how sure it is of *some* object, not that it understood which; and then
the source's best candidate is pooled, not the one overlapping the network's mask most,
because that mask was found without the words that pick the object out (measured on
queries with unseen colour words: overlap picked the wrong one of two cans). The val
split has no such words, so the sweep is not affected by it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from maple_agent.data.expressions import TRAINED_VOCABULARY
from maple_agent.errors import ToolInputError
from maple_agent.perception.detector import Detection, MapleDetector
from maple_agent.perception.maplegrasp.text import words
from maple_agent.perception.metrics import mask_iou
from maple_agent.perception.proposals import Candidate, MaskSource
from maple_agent.types import CameraView

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "ensemble.json"


@dataclass(frozen=True)
class EnsembleConfig:
    threshold: float = 0.9  # τ: below this mask confidence the second source's mask is pooled
    top_k: int = 3  # how many of the source's ranked candidates may be chosen
    checkpoint_sha256: str | None = None  # the checkpoint τ was swept for
    unknown_words_unsure: bool = True  # a query with words the network never read counts as unsure

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.01:
            raise ToolInputError(f"ensemble threshold must lie in [0, 1.01], got {self.threshold}")
        if self.top_k < 1:
            raise ToolInputError(f"ensemble top_k must be at least 1, got {self.top_k}")

    def unsure_words(self, query: str) -> list[str]:
        """The words of ``query`` outside what the network was trained to read (none when
        ``unknown_words_unsure`` is off): any makes the rule unsure."""
        return [w for w in words(query) if w not in TRAINED_VOCABULARY] if self.unknown_words_unsure else []

    @classmethod
    def load(cls, path: str | Path = SHIPPED) -> EnsembleConfig:
        """The swept setting (the defaults when no sweep has been shipped)."""
        path = Path(path)
        if not path.is_file():
            return cls()
        data = json.loads(path.read_text(encoding="utf-8"))
        return cls(float(data["threshold"]), int(data["top_k"]), data.get("checkpoint_sha256"))


@dataclass(frozen=True)
class Choice:
    """What the rule decided for one detection."""

    mask: np.ndarray | None  # the pooling mask, or None: keep the network's
    reason: str
    candidate: Candidate | None = None
    iou: float = 0.0


def choose(network_mask: np.ndarray, confidence: float, candidates: list[Candidate], config: EnsembleConfig,
           force: bool = False, unread: list[str] | tuple[str, ...] = ()) -> Choice:
    """The paper's rule on one network mask and the source's ranked candidates; ``unread``:
    the query's words the network never learnt (see ``EnsembleConfig.unsure_words``)."""
    if confidence >= config.threshold and not force and not unread:
        return Choice(None, f"confidence {confidence:.2f} >= τ {config.threshold:.2f}: the network's mask")
    pool = candidates[: config.top_k]
    if not pool:
        return Choice(None, "the second source proposed nothing: the network's mask")
    if unread:
        return Choice(pool[0].mask, f"words the network never read ({', '.join(unread)}): the source's best", pool[0],
                      mask_iou(network_mask, pool[0].mask))
    ious = [mask_iou(network_mask, c.mask) for c in pool]
    best = int(np.argmax(ious))
    if ious[best] > 0.0:
        return Choice(pool[best].mask, f"candidate {best} overlaps the network's mask most (IoU {ious[best]:.2f})", pool[best], ious[best])
    return Choice(pool[0].mask, "no candidate overlaps the network's mask: the source's best", pool[0], 0.0)


def ensemble_detect(detector: MapleDetector, source: MaskSource, view: CameraView, query: str, config: EnsembleConfig,
                    k: int = 5, force: bool = False, network: Detection | None = None) -> tuple[Detection, Choice]:
    """Detect with the network, apply the rule, and when it swaps masks detect again pooled
    with the chosen mask; the returned detection's mask is the one its grasps came from."""
    network = network or detector.detect(view, query, k=k)
    unread = config.unsure_words(query)
    if network.confidence >= config.threshold and not force and not unread:
        return network, choose(network.mask, network.confidence, [], config)
    choice = choose(network.mask, network.confidence, source.propose(view, query), config, force, unread)
    if choice.mask is None:
        return network, choice
    pooled = detector.detect(view, query, pooling_mask=choice.mask, k=k, reuse=network)
    return replace(pooled, mask=choice.mask.astype(np.float32), confidence=network.confidence), choice
