"""Train the relation reader (``language.relations``) on the training phrasing's texts alone.

Forms come from seeded layouts of the train split's seeds (no rendering: a form needs only the
objects' types, colours, sizes and places), said in ``TRAIN``. The confidence threshold is
chosen on val-paraphrase by the shipped perception path's Top-1 (the parser asks the reader
only where its tables find no relation in a phrase with new words): the highest threshold
within half a point of the best, since a lower one lends relations to more phrases that say none.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from maple_agent.data.expressions import Description, describe
from maple_agent.data.refgrasp_sim import SPLIT_SEED_OFFSET
from maple_agent.language.encoder import TextEncoder
from maple_agent.language.phrasing import TRAIN, VAL, Phrasing, say
from maple_agent.language.reference import parse, reading_with
from maple_agent.language.relations import LABELS, SHIPPED, RelationClassifier, RelationReader, features
from maple_agent.types import Pose
from maple_agent.world.scene import sample_scene
from maple_agent.world.world import ObjectState

THRESHOLDS = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
NEAR_BEST = 0.005  # Top-1 within this of the best counts as the best


def said_forms(split: str, phrasing: Phrasing, n: int, seed: int) -> tuple[list[str], list[str]]:
    """``n`` (text, relation label) pairs: one random minimal form of one object per layout."""
    rng = np.random.default_rng(seed)
    texts, labels = [], []
    scene = SPLIT_SEED_OFFSET[split] + seed * 10**6
    while len(texts) < n:
        layout = sample_scene(scene, "seen", 2 + scene % 7)
        scene += 1
        objects = [ObjectState(i, f"object{i}", o.type_name, o.type.family, o.colour, o.size_label, o.dims,
                               Pose(np.array([o.x, o.y, o.dims[2] / 2])), o.shape_id)
                   for i, o in enumerate(layout.objects, 1)]
        target = objects[int(rng.integers(len(objects)))].instance_id
        forms: list[Description] = describe(objects, target)
        if forms:
            form = forms[int(rng.integers(len(forms)))]
            texts.append(say(form, rng, phrasing))
            labels.append(form.relation or "none")
    return texts, labels


def _encoded(encoder: TextEncoder, texts: list[str], batch: int = 256) -> torch.Tensor:
    rows = []
    for start in tqdm(range(0, len(texts), batch), desc="encode", unit="batch", leave=False):
        rows.append(features(encoder, texts[start : start + batch]))
        encoder.forget()
    return torch.cat(rows)


def _fallback_accuracy(parsed: list[str], read: torch.Tensor, truth: list[str]) -> dict[float, float]:
    """Relations read right, per threshold, when the reader fills the parser's gaps."""
    best, confidence = read.argmax(dim=1), read.max(dim=1).values
    figures = {}
    for threshold in THRESHOLDS:
        right = 0
        for i, said in enumerate(parsed):
            if said == "none" and int(best[i]) and float(confidence[i]) >= threshold:
                said = LABELS[int(best[i])]
            right += said == truth[i]
        figures[threshold] = right / len(truth)
    return figures


def fit(n: int = 8000, steps: int = 300, seed: int = 0) -> tuple[RelationClassifier, dict]:
    """The classifier on ``n`` training texts, and its accuracy there."""
    torch.manual_seed(seed)
    encoder = TextEncoder.load()
    texts, labels = said_forms("train", TRAIN, n, seed)
    x = _encoded(encoder, texts)
    y = torch.tensor([LABELS.index(label) for label in labels])
    model = RelationClassifier()
    model.mean.copy_(x.mean(0))
    model.scale.copy_(x.std(0) + 1e-6)
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-3)
    for _ in tqdm(range(steps), desc="train relations", unit="step"):
        model.train()
        optimiser.zero_grad()
        F.cross_entropy(model(x), y).backward()
        optimiser.step()
    model.eval()
    with torch.inference_mode():
        accuracy = float((model(x).argmax(1) == y).float().mean())
    return model, {"train_texts": n, "steps": steps, "seed": seed, "train_accuracy": accuracy}


def text_figures(model: RelationClassifier, n: int, seed: int) -> dict:
    """On ``n`` val-paraphrase texts: how often the reader, the parser, and both read the relation."""
    encoder = TextEncoder.load()
    texts, labels = said_forms("val", VAL, n, seed)
    with torch.inference_mode():
        read = model(_encoded(encoder, texts)).softmax(dim=1)
    with reading_with(RelationReader(model, 1.01, encoder)):  # never sure enough: the tables alone
        parsed = [parse(t).relation or "none" for t in texts]
    truth = torch.tensor([LABELS.index(label) for label in labels])
    return {
        "val_paraphrase_texts": n,
        "reader_accuracy": float((read.argmax(1) == truth).float().mean()),
        "parser_accuracy": sum(p == t for p, t in zip(parsed, labels)) / n,
        "parser_then_reader_accuracy": _fallback_accuracy(parsed, read, labels),
    }


def _save(model: RelationClassifier, threshold: float, figures: dict, out: Path) -> None:
    torch.save({"state": model.state_dict(), "min_confidence": threshold, "labels": list(LABELS)}, out)
    Path(out).with_suffix(".json").write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")


def run(n: int = 8000, val_n: int = 500, data_dir: str | Path | None = None, seed: int = 0, out: str | Path = SHIPPED,
        command: str = "") -> dict:
    """Fit, measure on val-paraphrase texts, choose the threshold by the shipped path's Top-1 on
    val-paraphrase (``data_dir``, or ``val_n`` fresh samples), save to ``out``; the figures."""
    from maple_agent.training.evaluate import evaluate

    started = time.perf_counter()
    out = Path(out)
    model, figures = fit(n=n, seed=seed)
    figures |= text_figures(model, 1000, seed)
    _save(model, 1.0, figures, out)
    reader = RelationReader.load(out)
    top1 = {}
    for threshold in THRESHOLDS:
        reader.min_confidence = threshold
        with reading_with(reader):
            top1[threshold] = evaluate("val-paraphrase", val_n, variant="maplegrasp+ensemble", data_dir=data_dir,
                                       progress=False)["top1"]
    best = max(top1.values())
    threshold = max(t for t, v in top1.items() if v >= best - NEAR_BEST)
    figures |= {"val_paraphrase_top1_by_threshold": top1, "min_confidence": threshold, "command": command,
                "seconds": round(time.perf_counter() - started, 1)}
    _save(model, threshold, figures, out)
    return figures
