"""Fit the presence model and set its threshold on val scenes with present and absent referents.

Every val and val-unseen sample gives two queries on its view: its own (present) and one
about something its scene lacks (``data.absent``). The second source grounds both; the top
region's misfits are the features. The threshold is the highest whose refusals of present
queries that the source grounded rightly stay within ``FALSE_REFUSAL_BUDGET`` on each val
split, so that saying "not here" costs the present picks at most that. Written to ``checkpoints/presence.json`` with
the curve; ``maple-agent eval presence-sweep --n 2000``.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maple_agent.data.absent import absent_query, nameable_types
from maple_agent.data.refgrasp_sim import CATALOG_SPLIT, RefGraspShards, compose_scene, generate
from maple_agent.perception.grounding import MISFITS, ground
from maple_agent.perception.metrics import mask_iou
from maple_agent.perception.presence import SHIPPED, PresenceModel
from maple_agent.perception.proposals import regions
from maple_agent.training.evaluate import RIGHT_OBJECT_IOU, sample_view, separation_auc

SPLITS = ("val", "val-unseen")
FALSE_REFUSAL_BUDGET = 0.015  # of rightly grounded present queries: the goal allows 2 points of present picks
NOTHING_SEEN = 10.0  # misfit of every feature when the table is empty
THRESHOLDS = np.round(np.linspace(0.0, 1.0, 201), 3)


def paired_misfits(shards, split: str, seed: int = 0,
                   progress: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(2N, len(MISFITS)) misfits of the top region for each sample's own query and its absent
    twin; whether the referent was present; and whether the top region was the referent (mask
    IoU ≥ ``RIGHT_OBJECT_IOU``). Samples without an absent twin are skipped."""
    rng = np.random.default_rng((seed, 7))
    types = nameable_types(CATALOG_SPLIT[split])
    misfits, present, right = [], [], []
    found, last_seed = [], None
    for i in tqdm(range(len(shards)), desc=f"presence {split}", disable=not progress):
        sample = shards[i]
        scene_seed = int(sample["scene_seed"])
        absent = absent_query(compose_scene(split, scene_seed), rng, types)
        if absent is None:
            continue
        if scene_seed != last_seed:
            found, last_seed = regions(sample_view(sample)), scene_seed
        for text, label in ((str(sample["text"]), True), (absent, False)):
            grounded = ground(text, found)
            top = grounded.ranked[0][0] if grounded.ranked else None
            misfits.append(grounded.misfit[top] if top is not None else np.full(len(MISFITS), NOTHING_SEEN))
            present.append(label)
            right.append(label and top is not None
                         and mask_iou(found[top].mask, sample["mask"] > 0) >= RIGHT_OBJECT_IOU)
    return np.array(misfits), np.array(present), np.array(right)


def curve(model: PresenceModel, misfits: np.ndarray, present: np.ndarray, right: np.ndarray) -> dict:
    """Refusal rates at every threshold of ``THRESHOLDS``: of absent queries, of present ones,
    and of present ones whose top region was the referent (a refusal there loses a pick)."""
    p = model.probability(misfits)
    refused = p[None, :] < THRESHOLDS[:, None]
    return {"threshold": THRESHOLDS.tolist(), "absent_refused": refused[:, ~present].mean(1).tolist(),
            "present_refused": refused[:, present].mean(1).tolist(),
            "right_refused": refused[:, right].mean(1).tolist(),
            "auc": separation_auc(p[present], p[~present])}


def choose_threshold(curves: dict[str, dict], budget: float = FALSE_REFUSAL_BUDGET) -> float:
    """The highest threshold whose refusals of rightly grounded present queries stay within
    ``budget`` on every split."""
    ok = np.all([np.array(c["right_refused"]) <= budget for c in curves.values()], axis=0)
    return float(THRESHOLDS[np.flatnonzero(ok).max()]) if ok.any() else 0.0


def plot(curves: dict[str, dict], threshold: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for split, c in curves.items():
        ax.plot(c["present_refused"], c["absent_refused"], label=f"{split} (AUC {c['auc']:.3f})")
        k = THRESHOLDS.tolist().index(threshold)
        ax.plot(c["present_refused"][k], c["absent_refused"][k], "ko")
    ax.set_xlabel("present referents refused (false 'not here')")
    ax.set_ylabel("absent referents refused")
    ax.set_xlim(0, 0.2)
    ax.set_title(f"presence threshold {threshold:.3f} (dots)")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(n: int = 2000, data_dirs: dict[str, str] | None = None, out: str | Path = SHIPPED,
        plot_dir: str | Path = "bench_out",
        seed: int = 0, command: str = "") -> dict:
    """Fit on both val splits together, choose the threshold, write the model and its curve."""
    data_dirs = dict(data_dirs or {})
    collected = {}
    with tempfile.TemporaryDirectory(prefix="maple-presence-") as tmp:
        for split in SPLITS:
            if split not in data_dirs:
                data_dirs[split] = str(Path(tmp) / split)
                generate(split, n, data_dirs[split], seed=seed)
            shards = RefGraspShards(data_dirs[split], split)
            collected[split] = paired_misfits([shards[i] for i in range(min(n, len(shards)))], split, seed)
    misfits = np.concatenate([c[0] for c in collected.values()])
    present = np.concatenate([c[1] for c in collected.values()])
    model = PresenceModel.fit(misfits, present)
    curves = {split: curve(model, *collected[split]) for split in SPLITS}
    threshold = choose_threshold(curves)
    model = PresenceModel(model.weights, model.bias, threshold)
    k = THRESHOLDS.tolist().index(threshold)
    figures = {
        "features": list(MISFITS),
        "weights": list(model.weights),
        "bias": model.bias,
        "threshold": threshold,
        "false_refusal_budget": FALSE_REFUSAL_BUDGET,
        "val": {split: {"n_queries": int(len(collected[split][1])), "auc": c["auc"],
                        "absent_refused": c["absent_refused"][k], "present_refused": c["present_refused"][k],
                        "right_refused": c["right_refused"][k]}
                for split, c in curves.items()},
        "seed": seed,
        "command": command,
        "curves": curves,
    }
    Path(out).write_text(json.dumps(figures, indent=1), encoding="utf-8")
    Path(plot_dir).mkdir(parents=True, exist_ok=True)
    plot(curves, threshold, Path(plot_dir) / "presence_curve.png")
    return {key: value for key, value in figures.items() if key != "curves"}
