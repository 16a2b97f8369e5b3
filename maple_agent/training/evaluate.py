"""The paper's metrics for a MapleGrasp checkpoint on freshly generated RefGraspNet scenes.

Top-1 / Top-5 grasp success (rectangle IoU > 0.25 and angle < 30° against any
ground-truth rectangle of the referred object), mask IoU, Top-1 by band L1–L4, and the
end-to-end latency at batch 1 from an ``Observation`` to ranked grasps.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from maple_agent.data.expressions import UNSEEN_COLOUR_WORDS, with_unseen_colour_words
from maple_agent.data.refgrasp_sim import CATALOG_SPLIT, RefGraspShards, generate
from maple_agent.errors import TargetNotFound, ToolInputError
from maple_agent.perception.detector import MapleDetector
from maple_agent.perception.ensemble import EnsembleConfig, choose, choose_grasps, ensemble_detect
from maple_agent.perception.grasp_maps import extract_grasps
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.perception.maplegrasp.model import normalise_input
from maple_agent.perception.metrics import grasp_success, mask_iou, rects_to_grasps
from maple_agent.perception.proposals import MaskSource, ProposalSource
from maple_agent.perception.zero_shot import zero_shot_detect
from maple_agent.training.model_card import training_runs
from maple_agent.types import CameraIntrinsics, CameraView, Pose

EVAL_SEED = 0  # the test splits' own seed range never meets train/val's


METHODS = ("maplegrasp", "maplegrasp+ensemble", "zero-shot")
CLUTTER = {"few": (1, 4), "cluttered": (5, 10)}  # objects in the scene
RIGHT_OBJECT_IOU = 0.5  # a mask at least this close to the referred object's found the right one


def sample_view(sample: dict) -> CameraView:
    """A stored sample as the camera view it was rendered from; no instance ids, so a mask
    source cannot read the answer from the segmentation."""
    fx, fy, cx, cy = (float(v) for v in sample["intrinsics"])
    height, width = sample["depth"].shape
    pose = sample["camera_pose"].astype(float)
    return CameraView("overhead", sample["rgb"], sample["depth"].astype(np.float32),
                      np.zeros((height, width), np.int32),
                      CameraIntrinsics(width, height, fx, fy, cx, cy), Pose(pose[:3], pose[3:]))


@dataclass
class Scored:
    """Per-sample outcomes of one method on a set of samples."""

    top1: list[bool] = field(default_factory=list)
    top5: list[bool] = field(default_factory=list)
    ious: list[float] = field(default_factory=list)
    bands: list[int] = field(default_factory=list)
    objects: list[int] = field(default_factory=list)
    types: list[str] = field(default_factory=list)
    swapped: list[bool] = field(default_factory=list)
    geometric: list[bool] = field(default_factory=list)

    def add(self, sample: dict, mask: np.ndarray, ranked: list, swapped: bool = False, geometric: bool = False) -> None:
        truths = rects_to_grasps(sample["rects"])
        hits = [grasp_success(g, truths) for g in ranked]
        self.top1.append(bool(hits[:1] and hits[0]))
        self.top5.append(any(hits))
        self.ious.append(mask_iou(mask, sample["mask"] > 0))
        self.bands.append(int(sample["band"]))
        self.objects.append(int(sample["n_objects"]))
        self.types.append(str(sample["target_type"]))
        self.swapped.append(swapped)
        self.geometric.append(geometric)

    def failures(self) -> dict:
        """Where Top-1 is lost: grounding (the mask missed the referred object) or the grasp
        (the mask found it and the best grasp still failed), overall and by target type."""
        top1, types = np.array(self.top1, bool), np.array(self.types)
        right = np.array(self.ious) >= RIGHT_OBJECT_IOU
        lost = ~top1

        def split(inside: np.ndarray) -> dict:
            return {
                "n": int(inside.sum()),
                "top1": float(top1[inside].mean()),
                "wrong_object": int((inside & lost & ~right).sum()),
                "wrong_grasp_on_right_object": int((inside & lost & right).sum()),
            }

        return {"right_object_iou": RIGHT_OBJECT_IOU, "all": split(np.ones_like(top1)),
                "by_type": {t: split(types == t) for t in sorted(set(self.types))}}

    def figures(self) -> dict:
        bands, top1, objects = np.array(self.bands), np.array(self.top1), np.array(self.objects)
        return {
            "n": len(self.top1),
            "top1": float(np.mean(self.top1)),
            "top5": float(np.mean(self.top5)),
            "mask_iou": float(np.mean(self.ious)),
            "by_band": {f"L{b}": float(top1[bands == b].mean()) for b in sorted(set(self.bands))},
            "by_clutter": {
                name: {"n": int(inside.sum()), "top1": float(top1[inside].mean()) if inside.any() else None}
                for name, (low, high) in CLUTTER.items()
                for inside in [(objects >= low) & (objects <= high)]
            },
            "failures": self.failures(),
            "ensembled_fraction": float(np.mean(self.swapped)),
            "geometric_grasp_fraction": float(np.mean(self.geometric)),
        }


def network_outputs(detector: MapleDetector, samples: list[dict]):
    """The network's masks, grasp maps and confidences for a batch of samples."""
    rgb = torch.from_numpy(np.stack([s["rgb"] for s in samples]))
    depth = torch.from_numpy(np.stack([s["depth"].astype(np.float32) for s in samples]))
    text = detector.reader.encode([str(s["text"]) for s in samples])
    with torch.inference_mode():
        out = detector.model(normalise_input(rgb, depth).contiguous(memory_format=detector.memory_format), text)
    return out.mask[:, 0].numpy(), out.grasp_maps.numpy(), out.confidence.numpy()


def pooled_grasps(detector: MapleDetector, sample: dict, pooling_mask: np.ndarray) -> list:
    """Ranked grasps when the network pools its features with ``pooling_mask``."""
    _, maps, _, _ = detector.infer(sample["rgb"], sample["depth"].astype(np.float32), str(sample["text"]),
                                   pooling_mask.astype(np.float32))
    return extract_grasps(maps, pooling_mask.astype(np.float32), k=5)


def evaluate_shards(detector: MapleDetector | None, shards: RefGraspShards | Sequence[dict], batch_size: int = 32,
                    progress: bool = True, method: str = "maplegrasp", config: EnsembleConfig | None = None,
                    source: MaskSource | None = None) -> dict:
    """Figures of one method: the network alone, the network with mask ensembling, or the
    zero-shot baseline (``source``'s best mask and a geometric grasp; no network)."""
    if method not in METHODS:
        raise ToolInputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if detector is None and method != "zero-shot":
        raise ToolInputError(f"method {method!r} needs a MapleGrasp detector")
    source = source or ProposalSource()
    config = config or EnsembleConfig.load()
    scored = Scored()
    for start in tqdm(range(0, len(shards), batch_size), desc=f"eval {method}", unit="batch", disable=not progress):
        samples = [shards[i] for i in range(start, min(start + batch_size, len(shards)))]
        if method == "zero-shot":
            for sample in samples:
                try:
                    found = zero_shot_detect(source, sample_view(sample), str(sample["text"]))
                    scored.add(sample, found.mask, found.grasps, geometric=True)
                except TargetNotFound:
                    scored.add(sample, np.zeros_like(sample["mask"]), [])
            continue
        for sample, mask, maps, confidence in zip(samples, *network_outputs(detector, samples)):
            if method == "maplegrasp":
                scored.add(sample, mask, extract_grasps(maps, mask if (mask > 0.5).any() else None, k=5))
                continue
            text, view = str(sample["text"]), sample_view(sample)
            unread = config.unknown_nouns(text)
            choice = None
            if confidence < config.threshold or unread:
                choice = choose(mask, float(confidence), source.propose(view, text), config, unread=unread)
            swapped = choice is not None and choice.mask is not None
            if swapped:
                mask, ranked = choice.mask, pooled_grasps(detector, sample, choice.mask)
            else:
                ranked = extract_grasps(maps, mask if (mask > 0.5).any() else None, k=5)
            grasps, _ = choose_grasps(view, mask, ranked, config, unread)
            scored.add(sample, mask, grasps, swapped=swapped, geometric=grasps is not ranked)
    return scored.figures()


def evaluate_absent(split: str = "test-seen", n: int = 500, checkpoint_path: str | Path | None = None,
                    data_dir: str | Path | None = None, seed: int = EVAL_SEED, progress: bool = True) -> dict:
    """The shipped path (ensembling behind the presence gate) on ``n`` samples of ``split``,
    each asked for its own referent and, on the same view, for something its scene lacks
    (``data.absent``): how often "not here" is said of absent referents, and what the gate
    costs the present ones' Top-1."""
    from maple_agent.data.absent import absent_query, nameable_types
    from maple_agent.data.refgrasp_sim import compose_scene

    detector = MapleDetector(Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint("maplegrasp"))
    source, config = ProposalSource(), EnsembleConfig.load()
    threshold = source.presence_threshold
    rng, types = np.random.default_rng((seed, 7)), nameable_types(CATALOG_SPLIT[split])
    present_p, absent_p, hits = [], [], []
    with tempfile.TemporaryDirectory(prefix="maple-absent-") as tmp:
        if data_dir is None:
            generate(split, n, tmp, seed=seed)
            data_dir = tmp
        shards = RefGraspShards(data_dir, split)
        for i in tqdm(range(min(n, len(shards))), desc=f"absent {split}", disable=not progress):
            sample = shards[i]
            view, text = sample_view(sample), str(sample["text"])
            absent = absent_query(compose_scene(split, int(sample["scene_seed"])), rng, types)
            if absent is None:
                continue
            candidates = source.propose(view, text)
            present_p.append(candidates[0].score if candidates else 0.0)
            detection, _ = ensemble_detect(detector, source, view, text, config, candidates=candidates)
            hits.append(bool(detection.grasps) and grasp_success(detection.grasps[0], rects_to_grasps(sample["rects"])))
            absent_candidates = source.propose(view, absent)
            absent_p.append(absent_candidates[0].score if absent_candidates else 0.0)
    present_p, absent_p, hits = np.array(present_p), np.array(absent_p), np.array(hits)
    kept = present_p >= threshold
    return {
        "split": split,
        "n": int(len(hits)),
        "presence_threshold": threshold,
        "absent_refused": float(np.mean(absent_p < threshold)),
        "present_refused": float(np.mean(~kept)),
        "present_top1_without_gate": float(hits.mean()),
        "present_top1": float((hits & kept).mean()),
        "present_top1_drop_points": float(100 * (hits.mean() - (hits & kept).mean())),
        "presence_auc": separation_auc(present_p, absent_p),
    }


def separation_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(a present query's presence exceeds an absent one's), ties half."""
    greater = (positive[:, None] > negative[None]).sum() + 0.5 * (positive[:, None] == negative[None]).sum()
    return float(greater / max(len(positive) * len(negative), 1))


LATENCY_QUERIES = ("grasp the red can", "pick up the leftmost box", "the ball behind the mug")


def latency_ms(detect, split: str, frames: int = 60, scenes: int = 3, seed: int = 0) -> float:
    """Median wall time of ``detect(view, query)`` from an Observation to ranked grasps, batch 1,
    over ``frames`` calls on ``scenes`` seeded scenes of the split's catalog (one scene's
    layout would decide how often ensembling pools a second mask)."""
    from maple_agent.world.world import World

    world = World()
    views = []
    for k in range(scenes):
        world.reset(seed=seed + k, split=CATALOG_SPLIT[split], n_objects=6)
        views.append(world.observe(("overhead",)).view("overhead"))
    world.close()
    detect(replace(views[0]), "the red object")  # warm-up
    times = []
    for k in range(frames):
        frame = replace(views[k % scenes])  # a new frame each time, as from a camera: nothing derived from it yet
        start = time.perf_counter()
        detect(frame, LATENCY_QUERIES[(k // scenes) % len(LATENCY_QUERIES)])  # every scene with every query
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000)


MODEL_VARIANTS = ("maplegrasp", "no-pooling", "standard-l1")
VARIANTS = (*METHODS, *MODEL_VARIANTS[1:])


def evaluate(
    split: str = "test-seen",
    n: int = 500,
    checkpoint_path: str | Path | None = None,
    variant: str = "maplegrasp",
    data_dir: str | Path | None = None,
    seed: int = EVAL_SEED,
    workers: int = 2,
    progress: bool = True,
    config: EnsembleConfig | None = None,
) -> dict:
    """Figures of one variant on ``n`` fresh samples of ``split`` (or shards in ``data_dir``).

    ``variant``: a method (``maplegrasp``, ``maplegrasp+ensemble``, ``zero-shot``) or an
    ablation's checkpoint (``no-pooling``, ``standard-l1``)."""
    if variant not in VARIANTS:
        raise ToolInputError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    method = variant if variant in METHODS else "maplegrasp"
    detector, path, source = None, None, ProposalSource()
    config = config or EnsembleConfig.load()
    if method != "zero-shot":
        shipped = variant if variant in MODEL_VARIANTS else "maplegrasp"
        path = Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint(shipped)
        detector = MapleDetector(path)
    with tempfile.TemporaryDirectory(prefix="maple-eval-") as tmp:
        if data_dir is None:
            generate(split, n, tmp, seed=seed, workers=workers)
            data_dir = tmp
        figures = evaluate_shards(detector, RefGraspShards(data_dir, split), progress=progress, method=method,
                                  config=config, source=source)
    if method == "zero-shot":
        detect = lambda view, query: zero_shot_detect(source, view, query)  # noqa: E731
    elif method == "maplegrasp+ensemble":
        detect = lambda view, query: ensemble_detect(detector, source, view, query, config)  # noqa: E731
    else:
        detect = detector.detect
    figures.update(
        {
            "split": split,
            "variant": variant,
            "latency_ms_median": latency_ms(detect, split),
            "params": detector.params if detector else 0,
            "checkpoint": str(path) if path else None,
            "checkpoint_sha256": detector.sha256 if detector else None,
        }
    )
    if method == "maplegrasp+ensemble":
        figures["ensemble"] = {"threshold": config.threshold, "top_k": config.top_k,
                               "swept_for_sha256": config.checkpoint_sha256}
    if split in GOALS:
        figures["goals"] = goals_met(figures, split)
    return figures


GOALS = {  # (figure, the goal, whether it is a floor) per test split
    "test-seen": (("top1", 0.90, True), ("mask_iou", 0.85, True), ("latency_ms_median", 40.0, False)),
    "test-paraphrase": (("top1", 0.85, True), ("latency_ms_median", 40.0, False)),
    "test-unseen": (("top1", 0.75, True), ("latency_ms_median", 40.0, False)),
    "test-novel": (("top1", 0.70, True), ("latency_ms_median", 40.0, False)),
}


def goals_met(figures: dict, split: str) -> dict:
    """Each goal of ``split`` beside the figure measured for it, and whether it is met."""
    return {name: {"goal": goal, "measured": figures[name],
                   "met": bool(figures[name] >= goal if floor else figures[name] <= goal)}
            for name, goal, floor in GOALS[split]}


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
            steps = [run.get("train_config", {}).get("steps") for run in reversed(training_runs(meta))]
            figures.update({"model": label, "train_steps": "+".join(str(k) for k in steps)})
            rows.append(figures)
    lines = [f"| model ({split}, n={n}) | steps | Top-1 | Top-5 | mask IoU | L1 | L2 | L3 | L4 |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "missing" in r:
            lines.append(f"| {r['model']} | not shipped | | | | | | | |")
            continue
        bands = " | ".join(f"{r['by_band'].get(f'L{b}', float('nan')):.3f}" for b in range(1, 5))
        lines.append(f"| {r['model']} | {r['train_steps']} | {r['top1']:.3f} | {r['top5']:.3f} | {r['mask_iou']:.3f} | "
                     f"{bands} |")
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


def with_unseen_colours(samples: list[dict]) -> list[dict]:
    """The samples whose query names a colour, with every colour word swapped for an unseen one."""
    swapped = [(s, with_unseen_colour_words(str(s["text"]))) for s in samples]
    return [{**s, "text": text} for s, text in swapped if text is not None]


METHOD_LABELS = {"maplegrasp": "MapleGrasp", "maplegrasp+ensemble": "MapleGrasp + ensembling",
                 "zero-shot": "Zero-shot (proposals + geometric grasp)"}


def compare_methods(n: int = 300, out_dir: str | Path = "bench_out", checkpoint_path: str | Path | None = None,
                    methods: tuple[str, ...] = METHODS, seed: int = EVAL_SEED, workers: int = 2) -> list[dict]:
    """The three methods on the same fresh test-seen and test-unseen samples, in the shape of
    the paper's robot-trials table (seen / unseen × few / cluttered), plus queries whose
    colour words the network never read; Markdown and a plot in ``out_dir``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = Path(checkpoint_path) if checkpoint_path else checkpoint.shipped_checkpoint()
    detector, config, source = MapleDetector(path), EnsembleConfig.load(), ProposalSource()
    rows = [{"method": m} for m in methods]
    with tempfile.TemporaryDirectory(prefix="maple-methods-") as tmp:
        for split in ("test-seen", "test-unseen"):
            generate(split, n, Path(tmp) / split, seed=seed, workers=workers)
            shards = RefGraspShards(Path(tmp) / split, split)
            samples = [shards[i] for i in range(len(shards))]
            recoloured = with_unseen_colours(samples)
            for row in rows:
                use = None if row["method"] == "zero-shot" else detector
                row[split] = evaluate_shards(use, samples, progress=False, method=row["method"], config=config,
                                             source=source)
                row[f"{split}/unseen-colours"] = evaluate_shards(use, recoloured, progress=False, method=row["method"],
                                                                 config=config, source=source)
    columns = [("test-seen", "few"), ("test-seen", "cluttered"), ("test-unseen", "few"), ("test-unseen", "cluttered")]

    def pct(value) -> str:
        return "–" if value is None else f"{100 * value:.1f}"

    lines = [
        f"# Perception: Top-1 grasp success (%) on fresh RefGraspNet samples (n={n} per split)",
        "",
        "| Method | Seen few (1–4) | Seen cluttered (5–10) | Unseen few | Unseen cluttered | Seen all | Unseen all | "
        "Unseen colour words | mask IoU seen / unseen |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        cells = [pct(row[s]["by_clutter"][c]["top1"]) for s, c in columns]
        colour_hits = sum(row[f"{s}/unseen-colours"]["top1"] * row[f"{s}/unseen-colours"]["n"]
                          for s in ("test-seen", "test-unseen"))
        colour_n = sum(row[f"{s}/unseen-colours"]["n"] for s in ("test-seen", "test-unseen"))
        row["unseen_colours_top1"] = colour_hits / colour_n if colour_n else None
        lines.append(f"| {METHOD_LABELS[row['method']]} | " + " | ".join(cells)
                     + f" | {pct(row['test-seen']['top1'])} | {pct(row['test-unseen']['top1'])} | "
                       f"{pct(row['unseen_colours_top1'])}"
                     + f" | {row['test-seen']['mask_iou']:.3f} / {row['test-unseen']['mask_iou']:.3f} |")
    counts = " · ".join(f"{s} {c}: {rows[0][s]['by_clutter'][c]['n']}" for s, c in columns)
    lines += ["", f"Samples per cell: {counts}; unseen colour words: {colour_n} queries whose colour was swapped "
              f"({', '.join(f'{a}→{b}' for a, b in UNSEEN_COLOUR_WORDS.items())}).",
              f"Checkpoint {path.name} (sha256 {detector.sha256[:12]}…); ensembling τ = {config.threshold}, top_k = "
              f"{config.top_k}, "
              f"τ_q = {config.grasp_threshold}, geometric types = {', '.join(config.geometric_types) or 'none'}"
              + ("" if config.checkpoint_sha256 == detector.sha256 else " (swept for another checkpoint: re-run "
                                                                        "`maple-agent eval ensemble-sweep`)") + "."]
    (out / "perception-methods.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    fig, ax = plt.subplots(figsize=(8, 3.5))
    labels = [f"{s.removeprefix('test-')} {c}" for s, c in columns] + ["unseen colour words"]
    bar = 0.8 / len(rows)
    for k, row in enumerate(rows):
        values = [row[s]["by_clutter"][c]["top1"] or 0.0 for s, c in columns] + [row["unseen_colours_top1"] or 0.0]
        ax.bar(np.arange(len(labels)) + k * bar, values, width=bar, label=METHOD_LABELS[row["method"]])
    ax.set_xticks(np.arange(len(labels)) + 0.4 - bar / 2, labels)
    ax.set_ylabel("Top-1 grasp success")
    ax.set_ylim(0, 1)
    ax.set_title("MapleGrasp, with ensembling, and the zero-shot baseline")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "perception-methods.png", dpi=110)
    plt.close(fig)
    return rows
