"""The relation a phrase says when no table holds its words, read through the frozen text encoder.

The parser's tables hold the training phrasing's relation phrases; "the can leftward of the
box" says left_of in words none of them holds. A small classifier on the encoder's token
states (their mean and maximum over the words) names the relation, or none. It is trained on
the training phrasing's texts alone (``maple-agent train relations``, ``training.relations``)
and ships beside the checkpoints with the confidence below which it is not believed, chosen
on val-paraphrase. The parser asks it only when its own reading finds no relation in a phrase
with words it does not know (``reference``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from maple_agent.errors import NotAvailable
from maple_agent.language.encoder import DIM, TextEncoder
from maple_agent.language.vocabulary import RELATIONS

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "relations.pt"
LABELS = ("none", *RELATIONS)
HIDDEN = 256


def features(encoder: TextEncoder, texts: list[str]) -> torch.Tensor:
    """(N, 2·384): the mean and the maximum of each text's word-token states."""
    hidden, words, _ = encoder.read(texts)
    mask = words[..., None].float()
    mean = (hidden * mask).sum(1) / mask.sum(1).clamp(min=1.0)
    top = (hidden + (mask - 1.0) * 1e4).max(1).values
    return torch.cat([mean, top], dim=1)


class RelationClassifier(nn.Module):
    """Standardised features → one logit per label (``LABELS``)."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(2 * DIM))
        self.register_buffer("scale", torch.ones(2 * DIM))
        self.layers = nn.Sequential(nn.Dropout(0.1), nn.Linear(2 * DIM, HIDDEN), nn.ReLU(), nn.Dropout(0.2),
                                    nn.Linear(HIDDEN, len(LABELS)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers((x - self.mean) / self.scale)


@dataclass(frozen=True)
class RelationReading:
    relation: str | None  # None: it reads no relation, or is not sure enough of one
    confidence: float  # the classifier's probability of what it read


class RelationReader:
    """The shipped classifier and its confidence threshold."""

    def __init__(self, model: RelationClassifier, min_confidence: float, encoder: TextEncoder) -> None:
        self.model, self.min_confidence, self.encoder = model.eval(), min_confidence, encoder

    @classmethod
    def load(cls, path: Path = SHIPPED) -> RelationReader:
        """Raises NotAvailable when the file or the text encoder is missing."""
        if not Path(path).is_file():
            raise NotAvailable(f"no relation reader at {path}", "maple-agent train relations")
        saved = torch.load(path, map_location="cpu", weights_only=True)
        model = RelationClassifier()
        model.load_state_dict(saved["state"])
        return cls(model, float(saved["min_confidence"]), TextEncoder.load())

    def read(self, text: str) -> RelationReading:
        with torch.inference_mode():
            p = self.model(features(self.encoder, [text])).softmax(dim=1)[0]
        best = int(p.argmax())
        relation = LABELS[best] if best and float(p[best]) >= self.min_confidence else None
        return RelationReading(relation, float(p[best]))


_IN_USE: list[RelationReader | None] = []  # a reader set by ``use`` (a sweep's), else the shipped one


def use(reader: RelationReader | None) -> None:
    """Read with ``reader`` from now on (None: the shipped one again)."""
    _IN_USE[:] = [reader] if reader is not None else []


def shipped_reader() -> RelationReader | None:
    """The reader in use: the shipped one, loaded once; None where it or the encoder is not installed."""
    return _IN_USE[0] if _IN_USE else _shipped()


@functools.lru_cache(maxsize=1)
def _shipped() -> RelationReader | None:
    try:
        return RelationReader.load()
    except NotAvailable:
        return None
