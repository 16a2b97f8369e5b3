"""Set the ensembling threshold τ (and how many candidates take part) on the val split.

Every val sample is run once through the network and once through the second source;
for each candidate count the chosen mask's pooled grasps are computed once, and each τ
then only decides, per sample, which of the two outcomes counts. The best Top-1 wins
(ties: the smaller τ, which changes the network's answer least). At that (top_k, τ) the
grasp threshold τ_q is swept the same way, each sample's geometric grasp computed once;
the largest τ_q within ``GRASP_COST_BUDGET`` of the best Top-1 wins (why: ``ensemble``'s
docstring). All is written with the checkpoint's sha256 to ``checkpoints/ensemble.json``; re-run it after shipping a new
checkpoint: ``maple-agent eval ensemble-sweep --split val --n 1000``.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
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
GRASP_COST_BUDGET = 0.01  # the val Top-1 τ_q may cost against its best (the budget on seen objects)


@dataclass(frozen=True)
class Outcome:
    """One pooling mask's result on one sample, with either grasp source."""

    network_hit: bool
    geometric_hit: bool
    best_quality: float  # the network's best grasp quality on this mask
    iou: float


def _hit(sample: dict, ranked: list) -> bool:
    return bool(ranked) and grasp_success(ranked[0], rects_to_grasps(sample["rects"]))


def _outcome(sample: dict, mask: np.ndarray, ranked: list) -> Outcome:
    geometric = geometric_grasps(sample_view(sample), mask > 0.5, 1)
    return Outcome(_hit(sample, ranked), _hit(sample, geometric), ranked[0].quality if ranked else 0.0,
                   mask_iou(mask, sample["mask"] > 0))


def sweep(detector: MapleDetector, shards: RefGraspShards, source: MaskSource, thresholds=THRESHOLDS, top_ks=TOP_KS,
          grasp_thresholds=GRASP_THRESHOLDS, batch_size: int = 32, progress: bool = True) -> tuple[list[dict], list[dict]]:
    """Top-1 and mask IoU for every (top_k, τ) with the network's grasps; then, at the best
    (top_k, τ), Top-1 for every τ_q."""
    confidence, network, swapped = [], [], {k: [] for k in top_ks}
    for start in tqdm(range(0, len(shards), batch_size), desc="sweep", unit="batch", disable=not progress):
        samples = [shards[i] for i in range(start, min(start + batch_size, len(shards)))]
        for sample, mask, maps, conf in zip(samples, *network_outputs(detector, samples)):
            confidence.append(float(conf))
            network.append(_outcome(sample, mask, extract_grasps(maps, mask if (mask > 0.5).any() else None, k=1)))
            candidates = source.propose(sample_view(sample), str(sample["text"]))
            outcomes: dict[int, Outcome] = {}
            for k in top_ks:
                choice = choose(mask, float(conf), candidates, EnsembleConfig(top_k=k), force=True)
                if choice.mask is None:
                    swapped[k].append(network[-1])
                    continue
                key = id(choice.candidate)
                if key not in outcomes:
                    outcomes[key] = _outcome(sample, choice.mask, pooled_grasps(detector, sample, choice.mask))
                swapped[k].append(outcomes[key])
    confidence = np.array(confidence)

    def column(outcomes: list[Outcome], name: str) -> np.ndarray:
        return np.array([getattr(o, name) for o in outcomes])

    rows = []
    for k in top_ks:
        for tau in thresholds:
            swap = confidence < tau
            rows.append({
                "top_k": k,
                "threshold": float(tau),
                "top1": float(np.where(swap, column(swapped[k], "network_hit"), column(network, "network_hit")).mean()),
                "mask_iou": float(np.where(swap, column(swapped[k], "iou"), column(network, "iou")).mean()),
                "ensembled_fraction": float(swap.mean()),
            })
    chosen = best(rows)
    used = [s if c < chosen["threshold"] else n for s, n, c in zip(swapped[chosen["top_k"]], network, confidence)]
    grasp_rows = []
    for tau_q in grasp_thresholds:
        geometric = column(used, "best_quality") < tau_q
        grasp_rows.append({
            "grasp_threshold": float(tau_q),
            "top1": float(np.where(geometric, column(used, "geometric_hit"), column(used, "network_hit")).mean()),
            "geometric_fraction": float(geometric.mean()),
        })
    return rows, grasp_rows


def best(rows: list[dict]) -> dict:
    return max(rows, key=lambda r: (round(r["top1"], 6), -r["threshold"], -r["top_k"]))


def best_grasp_threshold(grasp_rows: list[dict], budget: float = GRASP_COST_BUDGET) -> dict:
    """The largest τ_q whose Top-1 is within ``budget`` of the best."""
    top = max(r["top1"] for r in grasp_rows)
    return max((r for r in grasp_rows if r["top1"] >= top - budget - 1e-9), key=lambda r: r["grasp_threshold"])


def run(split: str = "val", n: int = 1000, checkpoint_path: str | Path | None = None, out: str | Path = SHIPPED,
        data_dir: str | Path | None = None, seed: int = 0, workers: int = 2, progress: bool = True,
        command: str | None = None) -> dict:
    """Sweep, pick, and write the setting (with the whole table) to ``out``."""
    path = Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint()
    detector = MapleDetector(path)
    with tempfile.TemporaryDirectory(prefix="maple-sweep-") as tmp:
        if data_dir is None:
            generate(split, n, tmp, seed=seed, workers=workers)
            data_dir = tmp
        shards = RefGraspShards(data_dir, split)
        rows, grasp_rows = sweep(detector, shards, ProposalSource(), progress=progress)
        n = len(shards)
    chosen, grasp = best(rows), best_grasp_threshold(grasp_rows)
    result = {
        "threshold": chosen["threshold"],
        "top_k": chosen["top_k"],
        "grasp_threshold": grasp["grasp_threshold"],
        "val_top1": grasp["top1"],
        "val_top1_network_grasps": chosen["top1"],
        "grasp_cost_budget": GRASP_COST_BUDGET,
        "checkpoint": path.name,
        "checkpoint_sha256": detector.sha256,
        "split": split,
        "n": n,
        "seed": seed,
        "val_top1_network_alone": next(r["top1"] for r in rows if r["threshold"] == 0.0),
        "command": command,
        "table": rows,
        "grasp_table": grasp_rows,
    }
    Path(out).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return {k: v for k, v in result.items() if k not in ("table", "grasp_table")}
