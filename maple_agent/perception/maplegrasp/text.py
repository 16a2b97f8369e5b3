"""Words → ids → token features and a sentence embedding.

The vocabulary travels inside the checkpoint, so a model always reads text the way it was
trained; words it never saw map to <unk> (the open-vocabulary mask source of the
ensembling issue is what handles those).
"""

from __future__ import annotations

import re

import torch
from torch import nn

PAD, UNK = "<pad>", "<unk>"
MAX_TOKENS = 24


def words(text: str) -> list[str]:
    return re.findall(r"[a-z]+", text.lower())


class Tokenizer:
    def __init__(self, vocabulary: list[str]) -> None:
        self.vocabulary = [PAD, UNK] + sorted(set(vocabulary) - {PAD, UNK})
        self.index = {w: i for i, w in enumerate(self.vocabulary)}

    def __len__(self) -> int:
        return len(self.vocabulary)

    def unknown(self, text: str) -> list[str]:
        """The words of ``text`` this vocabulary never saw (they read as <unk>)."""
        return [w for w in words(text) if w not in self.index]

    def encode(self, texts: list[str], max_tokens: int = MAX_TOKENS) -> torch.Tensor:
        """(B, max_tokens) int64 ids, 0-padded."""
        ids = torch.zeros(len(texts), max_tokens, dtype=torch.long)
        for row, text in enumerate(texts):
            tokens = [self.index.get(w, 1) for w in words(text)][:max_tokens]
            ids[row, : len(tokens)] = torch.tensor(tokens, dtype=torch.long)
        return ids


class TextEncoder(nn.Module):
    """Word embeddings and a bidirectional GRU: token features (B, T, D) and a sentence (B, D)."""

    def __init__(self, vocabulary_size: int, dim: int = 128) -> None:
        super().__init__()
        self.embed = nn.Embedding(vocabulary_size, dim // 2, padding_idx=0)
        self.gru = nn.GRU(dim // 2, dim // 2, batch_first=True, bidirectional=True)
        self.out = nn.Linear(dim, dim)

    def forward(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        valid = ids != 0
        lengths = valid.sum(1).clamp(min=1)
        packed = nn.utils.rnn.pack_padded_sequence(self.embed(ids), lengths.cpu(), batch_first=True, enforce_sorted=False)
        tokens, _ = self.gru(packed)
        tokens, _ = nn.utils.rnn.pad_packed_sequence(tokens, batch_first=True, total_length=ids.shape[1])
        tokens = self.out(tokens)
        sentence = (tokens * valid.unsqueeze(-1)).sum(1) / lengths.unsqueeze(-1)
        return tokens, sentence, valid
