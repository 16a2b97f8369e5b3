"""Saving and loading MapleGrasp weights: plain tensors and JSON-able metadata only.

Checkpoints load with ``torch.load(weights_only=True)``, so a file can never run code;
a corrupt file or one made for another architecture is refused with a clear error.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from maple_agent.errors import MapleAgentError
from maple_agent.perception.maplegrasp.model import MapleGrasp, ModelConfig
from maple_agent.perception.maplegrasp.text import PretrainedReader, Tokenizer, reader

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints"
FORMAT = "maplegrasp-v1"


class CheckpointError(MapleAgentError):
    kind = "checkpoint"
    default_hint = "Re-train with `maple-agent train` or point --checkpoint at a file written by it."


def shipped_checkpoint(variant: str = "maplegrasp", ablation: bool = False) -> Path:
    """The installed weights of a variant: the product model, or an ablation's small run.

    The ablations (and a MapleGrasp run of the same small budget to compare them with)
    ship as ``ablation-<variant>.pt``; ``no-pooling`` and ``standard-l1`` exist only so.
    """
    name = f"ablation-{variant}" if ablation or variant != "maplegrasp" else variant
    return SHIPPED / f"{name}.pt"


def sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save(path: str | Path, model: MapleGrasp, tokenizer: Tokenizer | PretrainedReader, meta: dict) -> None:
    payload = {
        "format": FORMAT,
        "config": model.config.to_dict(),
        "vocabulary": tokenizer.vocabulary,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load(path: str | Path) -> tuple[MapleGrasp, Tokenizer | PretrainedReader, dict]:
    """The model (in eval mode), the reader of its text branch and its metadata."""
    path = Path(path)
    if not path.is_file() and path.parent == SHIPPED and path.name.startswith("ablation-"):
        raise CheckpointError(f"no checkpoint at {path}: the ablations' weights do not ship in the wheel",
                              f"from a source checkout: maple-agent train --config configs/{path.stem}.yaml --ship")
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # truncated zip, pickle with code, random bytes
        raise CheckpointError(f"{path} is not a readable MapleGrasp checkpoint ({type(error).__name__}: "
                              f"{error})") from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint")
    config = dict(payload["config"])
    config["widths"] = tuple(config["widths"])
    if "head_dilations" in config:
        config["head_dilations"] = tuple(config["head_dilations"])
    model = MapleGrasp(ModelConfig(**config))
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as error:
        raise CheckpointError(f"{path} does not match the MapleGrasp architecture: {str(error)[:300]}") from error
    words = [w for w in payload["vocabulary"] if w not in ("<pad>", "<unk>")]
    text_reader = reader(model.config.text_encoder, words)
    if text_reader.vocabulary != payload["vocabulary"]:
        raise CheckpointError(f"{path} has a malformed vocabulary")
    return model.eval(), text_reader, dict(payload["meta"])
