"""Set the ensembling threshold τ (and how many candidates take part) on the val split.

Every val sample is run once through the network and once through the second source;
for each candidate count the chosen mask's pooled grasps are computed once, and each τ
then only decides, per sample, which of the two outcomes counts. The best Top-1 wins
(ties: the smaller τ, which changes the network's answer least) and is written with the
checkpoint's sha256 to ``checkpoints/ensemble.json``; re-run it after shipping a new
checkpoint: ``maple-agent eval ensemble-sweep --split val --n 400``.
"""

from __future__ import annotations

import json
import tempfile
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
from maple_agent.training.evaluate import network_outputs, pooled_grasps, sample_view

THRESHOLDS = (0.0, *np.round(np.arange(0.50, 1.0001, 0.025), 3).tolist(), 1.01)  # 0: network alone; 1.01: always ensemble
TOP_KS = (1, 2, 3, 5)


def _hit(sample: dict, ranked: list) -> bool:
    return bool(ranked) and grasp_success(ranked[0], rects_to_grasps(sample["rects"]))


def sweep(detector: MapleDetector, shards: RefGraspShards, source: MaskSource, thresholds=THRESHOLDS, top_ks=TOP_KS,
          batch_size: int = 32, progress: bool = True) -> list[dict]:
    """Top-1 and mask IoU for every (top_k, τ) on the samples."""
    confidence, network_hit, network_iou = [], [], []
    swap_hit = {k: [] for k in top_ks}
    swap_iou = {k: [] for k in top_ks}
    for start in tqdm(range(0, len(shards), batch_size), desc="sweep", unit="batch", disable=not progress):
        samples = [shards[i] for i in range(start, min(start + batch_size, len(shards)))]
        for sample, mask, maps, conf in zip(samples, *network_outputs(detector, samples)):
            confidence.append(float(conf))
            network_hit.append(_hit(sample, extract_grasps(maps, mask if (mask > 0.5).any() else None, k=1)))
            network_iou.append(mask_iou(mask, sample["mask"] > 0))
            candidates = source.propose(sample_view(sample), str(sample["text"]))
            outcomes: dict[int, tuple[bool, float]] = {}
            for k in top_ks:
                choice = choose(mask, float(conf), candidates, EnsembleConfig(top_k=k), force=True)
                if choice.mask is None:
                    swap_hit[k].append(network_hit[-1])
                    swap_iou[k].append(network_iou[-1])
                    continue
                key = id(choice.candidate)
                if key not in outcomes:
                    outcomes[key] = (_hit(sample, pooled_grasps(detector, sample, choice.mask)), mask_iou(choice.mask, sample["mask"] > 0))
                swap_hit[k].append(outcomes[key][0])
                swap_iou[k].append(outcomes[key][1])
    confidence = np.array(confidence)
    rows = []
    for k in top_ks:
        for tau in thresholds:
            swap = confidence < tau
            rows.append({
                "top_k": k,
                "threshold": float(tau),
                "top1": float(np.where(swap, swap_hit[k], network_hit).mean()),
                "mask_iou": float(np.where(swap, swap_iou[k], network_iou).mean()),
                "ensembled_fraction": float(swap.mean()),
            })
    return rows


def best(rows: list[dict]) -> dict:
    return max(rows, key=lambda r: (round(r["top1"], 6), -r["threshold"], -r["top_k"]))


def run(split: str = "val", n: int = 400, checkpoint_path: str | Path | None = None, out: str | Path = SHIPPED,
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
        rows = sweep(detector, shards, ProposalSource(), progress=progress)
        n = len(shards)
    chosen = best(rows)
    result = {
        "threshold": chosen["threshold"],
        "top_k": chosen["top_k"],
        "val_top1": chosen["top1"],
        "checkpoint": path.name,
        "checkpoint_sha256": detector.sha256,
        "split": split,
        "n": n,
        "seed": seed,
        "val_top1_network_alone": next(r["top1"] for r in rows if r["threshold"] == 0.0),
        "command": command,
        "table": rows,
    }
    Path(out).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return {k: v for k, v in result.items() if k != "table"}
