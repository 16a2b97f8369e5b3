"""Set mask ensembling's τ, candidate count and τ_q on the val splits, seen and unseen.

Every sample of ``val`` (seen types) and ``val-unseen`` (the held-out types, on their own
seeds: never test-unseen's) is run once through the network and once through the second
source; for each candidate count the chosen mask's pooled grasps and geometric grasp are
computed once, so each setting (top_k, τ, τ_q) then only decides, per sample, which
outcome counts, under the whole rule (``ensemble.choose``/``choose_grasps``, unknown nouns
included). Each setting gets its table of geometric types: what each used mask looks
like is recorded with its outcome, and a type joins the table where geometric grasps beat
the network's on both splits together by a sign test (``geometric_types``). Of the
settings whose val Top-1 is within ``COST_BUDGET`` of the best val Top-1, the one with the
best mean Top-1 over both splits wins (ties: higher val Top-1, then the smaller τ, τ_q and
top_k, which change the network's answer least): seen and unseen objects count alike, and
the seen may lose at most the budget. (Taking the best val-unseen Top-1 within the budget
instead, as before, spent the whole budget for 0.3 points on val-unseen.) Written,
with the checkpoint's sha256 and two slices of the grid through the chosen setting, to
``checkpoints/ensemble.json``; re-run it after shipping a new checkpoint:
``maple-agent eval ensemble-sweep --n 2000``.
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
from maple_agent.perception.proposals import MaskSource, ProposalSource, looks_like
from maple_agent.perception.zero_shot import geometric_grasps
from maple_agent.training.evaluate import network_outputs, pooled_grasps, sample_view
from maple_agent.types import CameraView

# 0: network alone; 1.01: always ensemble
THRESHOLDS = (0.0, *np.round(np.arange(0.50, 1.0001, 0.025), 3).tolist(), 1.01)
TOP_KS = (1, 2, 3, 5)
GRASP_THRESHOLDS = tuple(np.round(np.arange(0.0, 0.9001, 0.05), 3).tolist())
SIGN_TEST_Z = 2.0  # how many standard errors geometry must win a type by
COST_BUDGET = 0.01  # the val Top-1 a setting may cost against the best (the budget on seen objects)
SPLITS = ("val", "val-unseen")


@dataclass(frozen=True)
class Outcome:
    """One pooling mask's result on one sample, with either grasp source."""

    network_hit: bool
    geometric_hit: bool
    best_quality: float  # the network's best grasp quality on this mask
    iou: float
    looks: str  # the type the mask's geometry reads as ("" when too little of it stands above the table)


@dataclass(frozen=True)
class SplitOutcomes:
    """Every sample's outcome under each choice the rule can make, on one split, as columns
    (``Outcome``'s fields), so that scoring a setting is array selection only."""

    confidence: np.ndarray
    unread: np.ndarray  # names no seen type has: the source's mask and geometric grasps, whatever the confidences
    network: dict[str, np.ndarray]  # with the network's own mask
    swapped: dict[int, dict[str, np.ndarray]]  # per top_k: with the rule's chosen candidate

    def rule(self, top_k: int, threshold: float,
             grasp_threshold: float) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """Per sample at one setting, before any type table: whether the mask was swapped, the
        used outcome's columns, and whether τ_q or an unknown noun sent the grasp to geometry."""
        swap = (self.confidence < threshold) | self.unread
        used = {name: np.where(swap, chosen, self.network[name]) for name, chosen in self.swapped[top_k].items()}
        return swap, used, (used["best_quality"] < grasp_threshold) | self.unread

    def duels(self, top_k: int, threshold: float, grasp_threshold: float) -> dict[str, np.ndarray]:
        """Per type the mask reads as: (wins, losses) of geometric grasps against the network's
        on the samples the rest of the rule leaves to the network."""
        _, used, geometric = self.rule(top_k, threshold, grasp_threshold)
        kinds, geo, net = used["looks"][~geometric], used["geometric_hit"][~geometric], used["network_hit"][~geometric]
        return {kind: np.array([(inside & geo & ~net).sum(), (inside & ~geo & net).sum()])
                for kind in set(kinds) - {""} for inside in [kinds == kind]}

    def score(self, top_k: int, threshold: float, grasp_threshold: float,
              geometric_types: tuple[str, ...] = ()) -> dict:
        """Top-1, mask IoU and how often each half of the rule stepped in, at one setting."""
        swap, used, geometric = self.rule(top_k, threshold, grasp_threshold)
        geometric = geometric | np.isin(used["looks"], list(geometric_types))
        hits = np.where(geometric, used["geometric_hit"], used["network_hit"])
        return {"top1": float(hits.mean()), "mask_iou": float(used["iou"].mean()),
                "ensembled_fraction": float(swap.mean()), "geometric_fraction": float(geometric.mean())}


def geometry_duels(splits: list[SplitOutcomes], top_k: int, threshold: float,
                   grasp_threshold: float) -> dict[str, np.ndarray]:
    """``SplitOutcomes.duels`` summed over the splits."""
    duels: dict[str, np.ndarray] = {}
    for split in splits:
        for kind, counts in split.duels(top_k, threshold, grasp_threshold).items():
            duels[kind] = duels.get(kind, np.zeros(2, int)) + counts
    return duels


def geometric_types(duels: dict[str, np.ndarray]) -> tuple[str, ...]:
    """The types (as the mask reads) whose grasps should come from geometry: those where it
    beats the network by a sign test at ``SIGN_TEST_Z`` (wins − losses ≥ z·√(wins + losses)),
    so that chance does not add a type."""
    return tuple(sorted(str(kind) for kind, (wins, losses) in duels.items()
                        if wins - losses >= max(SIGN_TEST_Z * np.sqrt(wins + losses), 1)))


def _columns(outcomes: list[Outcome]) -> dict[str, np.ndarray]:
    return {f.name: np.array([getattr(o, f.name) for o in outcomes]) for f in fields(Outcome)}


def _hit(sample: dict, ranked: list) -> bool:
    return bool(ranked) and grasp_success(ranked[0], rects_to_grasps(sample["rects"]))


def _outcome(sample: dict, view: CameraView, mask: np.ndarray, ranked: list) -> Outcome:
    geometric = geometric_grasps(view, mask > 0.5, 1)
    return Outcome(_hit(sample, ranked), _hit(sample, geometric), ranked[0].quality if ranked else 0.0,
                   mask_iou(mask, sample["mask"] > 0), looks_like(view, mask) or "")


def collect(detector: MapleDetector, shards: RefGraspShards, source: MaskSource, top_ks=TOP_KS, batch_size: int = 32,
            progress: bool = True) -> SplitOutcomes:
    """Run every sample through the network and the source once, and score each outcome."""
    rule = EnsembleConfig()  # only for which nouns no seen type has; the setting is what is swept
    confidence, unread, network, swapped = [], [], [], {k: [] for k in top_ks}
    for start in tqdm(range(0, len(shards), batch_size), desc="sweep", unit="batch", disable=not progress):
        samples = [shards[i] for i in range(start, min(start + batch_size, len(shards)))]
        for sample, mask, maps, conf in zip(samples, *network_outputs(detector, samples)):
            text, view = str(sample["text"]), sample_view(sample)
            unread_words = rule.unknown_nouns(text)
            confidence.append(float(conf))
            unread.append(bool(unread_words))
            network.append(_outcome(sample, view, mask,
                                    extract_grasps(maps, mask if (mask > 0.5).any() else None, k=1)))
            candidates = source.propose(view, text)
            outcomes: dict[int, Outcome] = {}
            for k in top_ks:
                choice = choose(mask, float(conf), candidates, EnsembleConfig(top_k=k), force=True, unread=unread_words)
                if choice.mask is None:
                    swapped[k].append(network[-1])
                    continue
                key = id(choice.candidate)
                if key not in outcomes:
                    outcomes[key] = _outcome(sample, view, choice.mask, pooled_grasps(detector, sample, choice.mask))
                swapped[k].append(outcomes[key])
    return SplitOutcomes(np.array(confidence), np.array(unread, bool), _columns(network),
                         {k: _columns(v) for k, v in swapped.items()})


def grid(seen: SplitOutcomes, unseen: SplitOutcomes, top_ks=TOP_KS, thresholds=THRESHOLDS,
         grasp_thresholds=GRASP_THRESHOLDS) -> list[dict]:
    """Both splits' figures at every (top_k, τ, τ_q), each with its table of geometric types."""
    rows = []
    for k, tau, tau_q in product(top_ks, thresholds, grasp_thresholds):
        kinds = geometric_types(geometry_duels([seen, unseen], k, tau, tau_q))
        row = {"top_k": k, "threshold": float(tau), "grasp_threshold": float(tau_q), "geometric_types": list(kinds)}
        for prefix, outcomes in (("", seen), ("unseen_", unseen)):
            row |= {prefix + name: value for name, value in outcomes.score(k, tau, tau_q, kinds).items()}
        rows.append(row)
    return rows


def best(rows: list[dict], budget: float = COST_BUDGET) -> dict:
    """The best mean Top-1 over both splits among the settings within ``budget`` of the best val Top-1."""
    top = max(r["top1"] for r in rows)
    allowed = [r for r in rows if r["top1"] >= top - budget - 1e-9]
    return max(allowed, key=lambda r: (round(r["top1"] + r["unseen_top1"], 6), round(r["top1"], 6), -r["threshold"],
                                       -r["grasp_threshold"], -r["top_k"]))


def run(n: int = 2000, checkpoint_path: str | Path | None = None, out: str | Path = SHIPPED,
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
    setting = (chosen["top_k"], chosen["threshold"], chosen["grasp_threshold"])
    alone = {split: s.score(TOP_KS[0], 0.0, 0.0)["top1"] for split, s in outcomes.items()}  # only unknown nouns step in
    result = {
        "threshold": chosen["threshold"],
        "top_k": chosen["top_k"],
        "grasp_threshold": chosen["grasp_threshold"],
        "geometric_types": chosen["geometric_types"],
        "geometry_duels": {str(kind): counts.tolist()
                           for kind, counts in sorted(geometry_duels(list(outcomes.values()), *setting).items())},
        "val_top1": chosen["top1"],
        "val_unseen_top1": chosen["unseen_top1"],
        "val_top1_best": max(r["top1"] for r in rows),
        "val_top1_network_alone": alone["val"],
        "val_unseen_top1_unread_rule_only": alone["val-unseen"],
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
