"""Benchmark: batch-1 latency, from an observed view to ranked grasps, of two pipelines.

``layouts`` (the default): the shipped detector runs the network channels-last; the
baseline is the same checkpoint in PyTorch's default (contiguous) layout. ``ensembling``:
``ensemble_masks`` as shipped against the same rule without its table of geometric types,
which reads what the pooled mask looks like on every call. Both pipelines detect on the
same seeded scenes and queries, alternating in blocks of ``BLOCK`` calls so that a
machine's drift falls on both alike while each runs as a user's would, its weights warm
in cache; the figures are the medians, the speed-up is baseline median / pipeline median,
and the grasps each ranks first are compared (a faster layout must not change the answer;
the type table is there to change some). ``text``: a query read for the first time (the
pretrained encoder's reading cache emptied before every call) against one read before (a
cache hit), on the same network. Goal (issue 3): ≤ 40 ms on 2 CPU cores, for the network.

``maple-agent bench latency --frames 60 --json``, ``… --compare ensembling``, ``… --compare text``
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maple_agent.errors import ToolInputError
from maple_agent.perception.detector import MEMORY_FORMATS, Detection, MapleDetector
from maple_agent.perception.ensemble import EnsembleConfig, ensemble_detect
from maple_agent.perception.maplegrasp.checkpoint import sha256, shipped_checkpoint
from maple_agent.perception.proposals import ProposalSource
from maple_agent.types import CameraView
from maple_agent.world.world import World

GOAL_MS = 40.0
BLOCK = 10  # frames a layout runs in a row: alternating every call would keep neither network's weights in cache
COMPARISONS = ("layouts", "ensembling", "text")
QUERIES = ("grasp the red can", "pick up the leftmost box", "the ball behind the mug",
           "hand me the small object next to the bowl")


Detect = Callable[[CameraView, str], Detection]


def pipelines(compare: str, checkpoint: str | None = None) -> tuple[dict[str, Detect], str, str]:
    """(the pipelines by name, the baseline's name, the shipped one's) of one comparison."""
    if compare == "layouts":
        detectors = {name: MapleDetector(checkpoint, memory_format=name) for name in MEMORY_FORMATS}
        return {name: d.detect for name, d in detectors.items()}, "contiguous", "channels-last"
    if compare == "ensembling":
        detector, source, shipped = MapleDetector(checkpoint), ProposalSource(), EnsembleConfig.load()
        configs = {"ensembling": shipped, "without geometric types": replace(shipped, geometric_types=())}
        pipelines = {name: (lambda view, query, c=c: ensemble_detect(detector, source, view, query, c)[0])
                     for name, c in configs.items()}
        return pipelines, "without geometric types", "ensembling"
    if compare == "text":
        detector = MapleDetector(checkpoint)
        encoder = getattr(detector.reader, "encoder", None)
        if encoder is None:
            raise ToolInputError("--compare text needs a checkpoint that reads with the pretrained encoder; "
                                 "this one has its own word branch")

        def cold(view: CameraView, query: str) -> Detection:
            encoder.forget()
            return detector.detect(view, query)

        return {"warm query": detector.detect, "cold query": cold}, "warm query", "cold query"
    raise ToolInputError(f"unknown comparison {compare!r}; choose one of {', '.join(COMPARISONS)}")


def run(frames: int = 60, scenes: int = 3, seed: int = 0, checkpoint: str | None = None,
        out_dir: str | Path | None = "bench_out",
        progress: bool = True, compare: str = "layouts") -> dict:
    """Time ``frames`` detections per pipeline; returns the figures (and writes a table and plot)."""
    if frames < 1 or scenes < 1:
        raise ToolInputError(f"frames and scenes must be at least 1, got {frames} and {scenes}")
    detectors, baseline, shipped = pipelines(compare, checkpoint)
    world = World()
    views = []
    for k in range(scenes):
        world.reset(seed=seed + k, split="seen", n_objects=6)
        views.append(world.observe(("overhead",)).view("overhead"))
    world.close()
    for detect in detectors.values():  # warm-up: first calls allocate
        detect(views[0], QUERIES[0])
    times = {name: [] for name in detectors}
    firsts = {name: [] for name in detectors}
    with tqdm(total=frames, desc="latency", unit="frame", disable=not progress) as bar:
        for block, start in enumerate(range(0, frames, BLOCK)):
            frame_ids = range(start, min(start + BLOCK, frames))
            for name in (list(detectors) if block % 2 == 0 else list(reversed(detectors))):
                for k in frame_ids:
                    # a new frame each time, as from a camera: nothing derived from it yet
                    view = replace(views[k % scenes])
                    began = time.perf_counter()
                    detection = detectors[name](view, QUERIES[k % len(QUERIES)])
                    times[name].append((time.perf_counter() - began) * 1000)
                    firsts[name].append(detection.grasps[0] if detection.grasps else None)
            bar.update(len(frame_ids))
    same_grasp = sum(_same(a, b) for a, b in zip(*firsts.values()))
    base = float(np.median(times[baseline]))
    measured = {
        name: {"median_ms": float(np.median(t)), "p90_ms": float(np.percentile(t, 90)), "mean_ms": float(np.mean(t)),
               "speedup": base / float(np.median(t)), "meets_goal": float(np.median(t)) <= GOAL_MS}
        for name, t in times.items()
    }
    figures = {"compare": compare, "frames": frames, "scenes": scenes, "seed": seed, "goal_ms": GOAL_MS,
               "baseline": baseline,
               "shipped": shipped, "pipelines": measured, "same_top_grasp": f"{same_grasp}/{frames}",
               "checkpoint_sha256": sha256(Path(checkpoint) if checkpoint else shipped_checkpoint())}
    if out_dir is not None:
        write_report(Path(out_dir), figures, times)
    return figures


def _same(a, b) -> bool:
    """Two top grasps (or two empty answers) that are the same to a thousandth of a pixel and radian."""
    if a is None or b is None:
        return a is b
    return bool(np.allclose([a.u, a.v, a.theta, a.width], [b.u, b.v, b.theta, b.width], atol=1e-3))


def write_report(out_dir: Path, figures: dict, times: dict[str, list[float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    lines = [f"| {figures['compare'].removesuffix('s')} | median ms | p90 ms | mean ms | speed-up vs "
             f"{figures['baseline']} | ≤ 40 ms |",
             "|---|---|---|---|---|---|"]
    for name, f in figures["pipelines"].items():
        lines.append(f"| {name} | {f['median_ms']:.1f} | {f['p90_ms']:.1f} | {f['mean_ms']:.1f} | {f['speedup']:.2f}× "
                     f"| {'yes' if f['meets_goal'] else 'no'} |")
    lines += ["",
              f"{figures['frames']} detections each, alternating in blocks of {BLOCK}, batch 1, "
              "from an observed view to ranked grasps; "
              f"the same top grasp in {figures['same_top_grasp']} frames."]
    (out_dir / "latency.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out_dir / "latency.json").write_text(json.dumps(figures | {"times_ms": times}, indent=1) + "\n", encoding="utf-8")
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.boxplot(list(times.values()), tick_labels=list(times), orientation="horizontal", showfliers=False)
    ax.axvline(GOAL_MS, color="tab:red", linestyle="--", label=f"goal {GOAL_MS:.0f} ms")
    ax.set_xlabel("ms per detection (batch 1)")
    ax.set_title(f"Latency: {figures['shipped']} against {figures['baseline']}")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out_dir / "latency.png", dpi=110)
    plt.close(fig)


def cmd(args: argparse.Namespace) -> int:
    figures = run(frames=args.frames, scenes=args.scenes, seed=args.seed, checkpoint=args.checkpoint, out_dir=args.out,
                  compare=args.compare)
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0
