"""Set mask ensembling's τ, candidate count and τ_q on the val splits, seen and unseen.

Every sample of ``val`` (seen types) and ``val-unseen`` (the held-out types, on their own
seeds: never test-unseen's) is run once through the network and once through the second
source; for each candidate count the chosen mask's pooled grasps and geometric grasp are
computed once, so each setting (top_k, τ, τ_q) then only decides, per sample, which
outcome counts, under the whole rule (``ensemble.choose``/``choose_grasps``, unread words
included). Of the settings whose val Top-1 is within ``COST_BUDGET`` of the best val
Top-1, the one with the best val-unseen Top-1 wins (ties: higher val Top-1, then the
smaller τ, τ_q and top_k, which change the network's answer least): the rule is there for
what the network never saw, and may cost the seen objects at most the budget. Written,
with the checkpoint's sha256 and two slices of the grid through the chosen setting, to
``checkpoints/ensemble.json``; re-run it after shipping a new checkpoint:
``maple-agent eval ensemble-sweep --n 1000``.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, fields
from itertools import product
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maple_agent.data.refgrasp_sim import RefGraspShards, generate
from maple_agent.perception.detector import MapleDetector
from maple_agent.perception.ensemble import SHIPPED, EnsembleConfig, choose
from maple_agent.perception.grasp_maps import extract_grasps
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.perception.metrics import grasp_success, mask_iou, rects_to_grasps
from maple_agent.perception.proposals import MaskSource, ProposalSource
from maple_agent.perception.zero_shot import geometric_grasps
from maple_agent.training.evaluate import network_outputs, pooled_grasps, sample_view

THRESHOLDS = (0.0, *np.round(np.arange(0.50, 1.0001, 0.025), 3).tolist(), 1.01)  # 0: network alone; 1.01: always ensemble
TOP_KS = (1, 2, 3, 5)
GRASP_THRESHOLDS = tuple(np.round(np.arange(0.0, 0.9001, 0.05), 3).tolist())
COST_BUDGET = 0.01  # the val Top-1 a setting may cost against the best (the budget on seen objects)
SPLITS = ("val", "val-unseen")


@dataclass(frozen=True)
class Outcome:
    """One pooling mask's result on one sample, with either grasp source."""

    network_hit: bool
    geometric_hit: bool
    best_quality: float  # the network's best grasp quality on this mask
    iou: float


@dataclass(frozen=True)
class SplitOutcomes:
    """Every sample's outcome under each choice the rule can make, on one split, as columns
    (``Outcome``'s fields), so that scoring a setting is array selection only."""

    confidence: np.ndarray
    unread: np.ndarray  # words the network never read: the source's mask, whatever the confidence
    names: np.ndarray  # names of things it never learnt: geometric grasps, whatever their quality
    network: dict[str, np.ndarray]  # with the network's own mask
    swapped: dict[int, dict[str, np.ndarray]]  # per top_k: with the rule's chosen candidate

    def score(self, top_k: int, threshold: float, grasp_threshold: float) -> dict:
        """Top-1, mask IoU and how often each half of the rule stepped in, at one setting."""
        swap = (self.confidence < threshold) | self.unread
        used = {name: np.where(swap, chosen, self.network[name]) for name, chosen in self.swapped[top_k].items()}
        geometric = (used["best_quality"] < grasp_threshold) | self.names
        hits = np.where(geometric, used["geometric_hit"], used["network_hit"])
        return {"top1": float(hits.mean()), "mask_iou": float(used["iou"].mean()),
                "ensembled_fraction": float(swap.mean()), "geometric_fraction": float(geometric.mean())}


def _columns(outcomes: list[Outcome]) -> dict[str, np.ndarray]:
    return {f.name: np.array([getattr(o, f.name) for o in outcomes]) for f in fields(Outcome)}


def _hit(sample: dict, ranked: list) -> bool:
    return bool(ranked) and grasp_success(ranked[0], rects_to_grasps(sample["rects"]))


def _outcome(sample: dict, mask: np.ndarray, ranked: list) -> Outcome:
    geometric = geometric_grasps(sample_view(sample), mask > 0.5, 1)
    return Outcome(_hit(sample, ranked), _hit(sample, geometric), ranked[0].quality if ranked else 0.0,
                   mask_iou(mask, sample["mask"] > 0))


def collect(detector: MapleDetector, shards: RefGraspShards, source: MaskSource, top_ks=TOP_KS, batch_size: int = 32,
            progress: bool = True) -> SplitOutcomes:
    """Run every sample through the network and the source once, and score each outcome."""
    rule = EnsembleConfig()  # only for which words it never read; the setting is what is swept
    confidence, unread, names, network, swapped = [], [], [], [], {k: [] for k in top_ks}
    for start in tqdm(range(0, len(shards), batch_size), desc="sweep", unit="batch", disable=not progress):
        samples = [shards[i] for i in range(start, min(start + batch_size, len(shards)))]
        for sample, mask, maps, conf in zip(samples, *network_outputs(detector, samples)):
            text = str(sample["text"])
            unread_words = rule.unsure_words(text)
            confidence.append(float(conf))
            unread.append(bool(unread_words))
            names.append(bool(rule.unread_names(text)))
            network.append(_outcome(sample, mask, extract_grasps(maps, mask if (mask > 0.5).any() else None, k=1)))
            candidates = source.propose(sample_view(sample), text)
            outcomes: dict[int, Outcome] = {}
            for k in top_ks:
                choice = choose(mask, float(conf), candidates, EnsembleConfig(top_k=k), force=True, unread=unread_words)
                if choice.mask is None:
                    swapped[k].append(network[-1])
                    continue
                key = id(choice.candidate)
                if key not in outcomes:
                    outcomes[key] = _outcome(sample, choice.mask, pooled_grasps(detector, sample, choice.mask))
                swapped[k].append(outcomes[key])
    return SplitOutcomes(np.array(confidence), np.array(unread, bool), np.array(names, bool), _columns(network),
                         {k: _columns(v) for k, v in swapped.items()})


def grid(seen: SplitOutcomes, unseen: SplitOutcomes, top_ks=TOP_KS, thresholds=THRESHOLDS,
         grasp_thresholds=GRASP_THRESHOLDS) -> list[dict]:
    """Both splits' figures at every (top_k, τ, τ_q)."""
    rows = []
    for k, tau, tau_q in product(top_ks, thresholds, grasp_thresholds):
        row = {"top_k": k, "threshold": float(tau), "grasp_threshold": float(tau_q)}
        for prefix, outcomes in (("", seen), ("unseen_", unseen)):
            row |= {prefix + name: value for name, value in outcomes.score(k, tau, tau_q).items()}
        rows.append(row)
    return rows


def best(rows: list[dict], budget: float = COST_BUDGET) -> dict:
    """The best val-unseen Top-1 among the settings within ``budget`` of the best val Top-1."""
    top = max(r["top1"] for r in rows)
    allowed = [r for r in rows if r["top1"] >= top - budget - 1e-9]
    return max(allowed, key=lambda r: (round(r["unseen_top1"], 6), round(r["top1"], 6), -r["threshold"], -r["grasp_threshold"], -r["top_k"]))


def run(n: int = 1000, checkpoint_path: str | Path | None = None, out: str | Path = SHIPPED,
        data_dirs: dict[str, str | Path] | None = None, seed: int = 0, workers: int = 2, progress: bool = True,
        command: str | None = None) -> dict:
    """Sweep both val splits, pick, and write the setting (with two slices of the grid) to ``out``;
    ``data_dirs``: shards to use per split instead of generating ``n`` fresh samples."""
    path = Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint()
    detector, source = MapleDetector(path), ProposalSource()
    outcomes, sizes = {}, {}
    with tempfile.TemporaryDirectory(prefix="maple-sweep-") as tmp:
        for split in SPLITS:
            directory = (data_dirs or {}).get(split)
            if directory is None:
                directory = Path(tmp) / split
                generate(split, n, directory, seed=seed, workers=workers)
            shards = RefGraspShards(directory, split)
            outcomes[split], sizes[split] = collect(detector, shards, source, progress=progress), len(shards)
    rows = grid(outcomes["val"], outcomes["val-unseen"])
    chosen = best(rows)
    alone = next(r for r in rows if r["threshold"] == 0.0 and r["grasp_threshold"] == 0.0)
    result = {
        "threshold": chosen["threshold"],
        "top_k": chosen["top_k"],
        "grasp_threshold": chosen["grasp_threshold"],
        "val_top1": chosen["top1"],
        "val_unseen_top1": chosen["unseen_top1"],
        "val_top1_best": max(r["top1"] for r in rows),
        "val_top1_network_alone": alone["top1"],
        "val_unseen_top1_unread_rule_only": alone["unseen_top1"],  # τ = τ_q = 0: only unread words step in
        "cost_budget": COST_BUDGET,
        "checkpoint": path.name,
        "checkpoint_sha256": detector.sha256,
        "n": sizes,
        "seed": seed,
        "command": command,
        "mask_table": [r for r in rows if r["grasp_threshold"] == chosen["grasp_threshold"]],
        "grasp_table": [r for r in rows if (r["top_k"], r["threshold"]) == (chosen["top_k"], chosen["threshold"])],
    }
    Path(out).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return {k: v for k, v in result.items() if not k.endswith("_table")}
