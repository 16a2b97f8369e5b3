"""Text → token features and a sentence embedding, by one of two readers.

``words``: the first models' own vocabulary and GRU, trained from scratch; the vocabulary
travels inside the checkpoint and every other word reads as <unk>. ``all-minilm-l6-v2``:
the frozen pretrained encoder (``maple_agent.language.encoder``) with a small trained
adapter, as the paper keeps CLIP's text side frozen: it reads every English word, so
phrasings and nouns the grasp data never had still land near the ones it had.

A reader turns texts into what its branch takes (``encode``) and names the words it cannot
read (``unknown``); the branch gives token features (B, T, D), a sentence (B, D) and which
tokens are real (B, T).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import torch
from torch import nn

from maple_agent.errors import ToolInputError
from maple_agent.language.reference import wording

PAD, UNK = "<pad>", "<unk>"
MAX_TOKENS = 24
TEXT_ENCODERS = ("words", "all-minilm-l6-v2")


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
        packed = nn.utils.rnn.pack_padded_sequence(self.embed(ids), lengths.cpu(), batch_first=True,
                                                   enforce_sorted=False)
        tokens, _ = self.gru(packed)
        tokens, _ = nn.utils.rnn.pad_packed_sequence(tokens, batch_first=True, total_length=ids.shape[1])
        tokens = self.out(tokens)
        sentence = (tokens * valid.unsqueeze(-1)).sum(1) / lengths.unsqueeze(-1)
        return tokens, sentence, valid


@dataclass(frozen=True)
class PretrainedText:
    """The frozen encoder's reading of a batch: hidden states (B, T, 384), word tokens (B, T), sentence (B, 384)."""

    hidden: torch.Tensor
    words: torch.Tensor
    sentence: torch.Tensor

    @staticmethod
    def collate(items: list[PretrainedText]) -> PretrainedText:
        longest = max(i.hidden.shape[1] for i in items)
        hidden = torch.zeros(sum(i.hidden.shape[0] for i in items), longest, items[0].hidden.shape[2])
        words = torch.zeros(hidden.shape[:2], dtype=torch.bool)
        row = 0
        for item in items:
            n, t = item.hidden.shape[:2]
            hidden[row : row + n, :t], words[row : row + n, :t] = item.hidden, item.words
            row += n
        return PretrainedText(hidden, words, torch.cat([i.sentence for i in items]))


class PretrainedReader:
    """Texts → ``PretrainedText`` through the installed all-MiniLM-L6-v2 (cached per text)."""

    vocabulary: list[str] = []  # nothing to store in a checkpoint: the encoder is pinned by sha256

    def __init__(self) -> None:
        from maple_agent.language.encoder import TextEncoder

        self.encoder = TextEncoder.load()

    def encode(self, texts: list[str]) -> PretrainedText:
        """Each text as the parser read it (``language.reference.wording``): the words it read
        past to find a relation are left out, so the phrasing is one the adapter was trained on."""
        return PretrainedText(*self.encoder.read([_worded(t) for t in texts]))

    def unknown(self, text: str) -> list[str]:
        return self.encoder.unread(text)


def _worded(text: str) -> str:
    try:
        return wording(text)
    except ToolInputError:  # no referring expression: the skills refuse it; a batch still reads it as said
        return text


class PretrainedTextBranch(nn.Module):
    """A trained adapter over the frozen encoder: an MLP per token and one for the sentence."""

    def __init__(self, dim: int = 128, encoder_dim: int = 384) -> None:
        super().__init__()
        self.tokens = nn.Sequential(nn.LayerNorm(encoder_dim), nn.Linear(encoder_dim, dim), nn.GELU(),
                                    nn.Linear(dim, dim))
        self.sentence = nn.Sequential(nn.Linear(encoder_dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, text: PretrainedText) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        valid = text.words.clone()
        valid[valid.sum(1) == 0, 0] = True  # a text of no words attends to its [CLS], never to nothing
        return self.tokens(text.hidden), self.sentence(text.sentence), valid


def reader(text_encoder: str, vocabulary: list[str]) -> Tokenizer | PretrainedReader:
    """The reader a checkpoint's text branch was trained with."""
    return Tokenizer(vocabulary) if text_encoder == "words" else PretrainedReader()


def text_branch(text_encoder: str, vocabulary_size: int, dim: int) -> nn.Module:
    return TextEncoder(vocabulary_size, dim) if text_encoder == "words" else PretrainedTextBranch(dim)
