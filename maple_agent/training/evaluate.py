"""The paper's metrics for a MapleGrasp checkpoint on freshly generated RefGraspNet scenes.

Top-1 / Top-5 grasp success (rectangle IoU > 0.25 and angle < 30° against any
ground-truth rectangle of the referred object), mask IoU, Top-1 by band L1–L4, and the
end-to-end latency at batch 1 from an ``Observation`` to ranked grasps.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from maple_agent.data.refgrasp_sim import RefGraspShards, generate
from maple_agent.perception.detector import MapleDetector
from maple_agent.perception.grasp_maps import extract_grasps
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.perception.maplegrasp.model import normalise_input
from maple_agent.perception.metrics import grasp_success, mask_iou, rects_to_grasps

EVAL_SEED = 0  # the test splits' own seed range never meets train/val's


def evaluate_shards(detector: MapleDetector, shards: RefGraspShards, batch_size: int = 32, progress: bool = True) -> dict:
    model, tokenizer = detector.model, detector.tokenizer
    top1, top5, ious, bands = [], [], [], []
    indices = range(0, len(shards), batch_size)
    for start in tqdm(indices, desc="eval", unit="batch", disable=not progress):
        samples = [shards[i] for i in range(start, min(start + batch_size, len(shards)))]
        rgb = torch.from_numpy(np.stack([s["rgb"] for s in samples]))
        depth = torch.from_numpy(np.stack([s["depth"].astype(np.float32) for s in samples]))
        ids = tokenizer.encode([str(s["text"]) for s in samples])
        with torch.inference_mode():
            out = model(normalise_input(rgb, depth), ids)
        masks, maps = out.mask[:, 0].numpy(), out.grasp_maps.numpy()
        for sample, mask, grasp_maps in zip(samples, masks, maps):
            region = mask if (mask > 0.5).any() else None
            ranked = extract_grasps(grasp_maps, region, k=5)
            truths = rects_to_grasps(sample["rects"])
            hits = [grasp_success(g, truths) for g in ranked]
            top1.append(bool(hits[:1] and hits[0]))
            top5.append(any(hits))
            ious.append(mask_iou(mask, sample["mask"] > 0))
            bands.append(int(sample["band"]))
    bands_arr, top1_arr = np.array(bands), np.array(top1)
    return {
        "n": len(top1),
        "top1": float(np.mean(top1)),
        "top5": float(np.mean(top5)),
        "mask_iou": float(np.mean(ious)),
        "by_band": {f"L{b}": float(top1_arr[bands_arr == b].mean()) for b in sorted(set(bands)) if (bands_arr == b).any()},
    }


def latency_ms(detector: MapleDetector, split: str, frames: int = 20, seed: int = 0) -> float:
    """Median wall time from an Observation to ranked grasps, batch 1."""
    from maple_agent.world.world import World

    world = World()
    world.reset(seed=seed, split="unseen" if split == "test-unseen" else "seen", n_objects=6)
    view = world.observe(("overhead",)).view("overhead")
    detector.detect(view, "the red object")  # warm-up
    times = []
    for k in range(frames):
        start = time.perf_counter()
        detector.detect(view, ["grasp the red can", "pick up the leftmost box", "the ball behind the mug"][k % 3])
        times.append(time.perf_counter() - start)
    world.close()
    return float(np.median(times) * 1000)


def evaluate(
    split: str = "test-seen",
    n: int = 500,
    checkpoint_path: str | Path | None = None,
    variant: str = "maplegrasp",
    data_dir: str | Path | None = None,
    seed: int = EVAL_SEED,
    workers: int = 2,
    progress: bool = True,
) -> dict:
    """Figures of one checkpoint on ``n`` fresh samples of ``split`` (or shards in ``data_dir``)."""
    path = Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint(variant)
    detector = MapleDetector(path)
    with tempfile.TemporaryDirectory(prefix="maple-eval-") as tmp:
        if data_dir is None:
            generate(split, n, tmp, seed=seed, workers=workers)
            data_dir = tmp
        figures = evaluate_shards(detector, RefGraspShards(data_dir, split), progress=progress)
    figures.update(
        {
            "split": split,
            "variant": variant,
            "latency_ms_median": latency_ms(detector, split),
            "params": detector.params,
            "checkpoint": str(path),
            "checkpoint_sha256": detector.sha256,
        }
    )
    return figures


COMPARED = (("maplegrasp", False), ("maplegrasp", True), ("no-pooling", True), ("standard-l1", True))


def compare(split: str = "test-seen", n: int = 300, out_dir: str | Path = "bench_out") -> list[dict]:
    """The shipped model and the equal-budget ablations on the same fresh samples:
    a Markdown table and a plot of Top-1 by band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="maple-compare-") as tmp:
        generate(split, n, tmp, seed=EVAL_SEED)
        for variant, ablation in COMPARED:
            path = checkpoint.shipped_checkpoint(variant, ablation)
            label = path.stem
            if not path.is_file():
                rows.append({"model": label, "missing": str(path)})
                continue
            figures = evaluate(split, n, path, variant, data_dir=tmp, progress=False)
            _, _, meta = checkpoint.load(path)
            steps = [m.get("train_config", {}).get("steps") for m in (meta.get("warm_start"), meta) if m]
            figures.update({"model": label, "train_steps": "+".join(str(k) for k in steps)})
            rows.append(figures)
    lines = [f"| model ({split}, n={n}) | steps | Top-1 | Top-5 | mask IoU | L1 | L2 | L3 | L4 |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "missing" in r:
            lines.append(f"| {r['model']} | not shipped | | | | | | | |")
            continue
        bands = " | ".join(f"{r['by_band'].get(f'L{b}', float('nan')):.3f}" for b in range(1, 5))
        lines.append(f"| {r['model']} | {r['train_steps']} | {r['top1']:.3f} | {r['top5']:.3f} | {r['mask_iou']:.3f} | {bands} |")
    (out / f"perception-compare-{split}.md").write_text("\n".join(lines) + "\n")
    present = [r for r in rows if "missing" not in r]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    bar = 0.8 / max(len(present), 1)
    for k, r in enumerate(present):
        values = [r["by_band"].get(f"L{b}", np.nan) for b in range(1, 5)]
        ax.bar(np.arange(4) + k * bar, values, width=bar, label=f"{r['model']} ({r['train_steps']} steps)")
    ax.set_xticks(np.arange(4) + 0.4 - bar / 2, ["L1", "L2", "L3", "L4"])
    ax.set_ylabel("Top-1 grasp success")
    ax.set_ylim(0, 1)
    ax.set_title(f"MapleGrasp and ablations on {split}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / f"perception-compare-{split}.png", dpi=110)
    plt.close(fig)
    return rows
