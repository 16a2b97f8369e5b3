"""Benchmark: MapleGrasp's batch-1 latency, from an observed view to ranked grasps, per tensor layout.

The shipped detector runs the network channels-last; the baseline is the same checkpoint
in PyTorch's default (contiguous) layout. Both detect on the same seeded scenes and
queries, alternating in blocks of ``BLOCK`` calls so that a machine's drift falls on both
alike while each runs as a user's single detector would, its weights warm in cache; the
figures are the medians, the speed-up is baseline median / layout median, and the grasps
each layout ranks first are compared, since a faster layout must not change the answer.
Goal (issue 3): ≤ 40 ms on 2 CPU cores.

``maple-agent bench latency --frames 60 --json``
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maple_agent.errors import ToolInputError
from maple_agent.perception.detector import MEMORY_FORMATS, MapleDetector
from maple_agent.world.world import World

GOAL_MS = 40.0
BLOCK = 10  # frames a layout runs in a row: alternating every call would keep neither network's weights in cache
BASELINE = "contiguous"
QUERIES = ("grasp the red can", "pick up the leftmost box", "the ball behind the mug", "hand me the small object next to the bowl")


def run(frames: int = 60, scenes: int = 3, seed: int = 0, checkpoint: str | None = None, out_dir: str | Path | None = "bench_out",
        progress: bool = True) -> dict:
    """Time ``frames`` detections per layout; returns the figures (and writes a table and plot)."""
    if frames < 1 or scenes < 1:
        raise ToolInputError(f"frames and scenes must be at least 1, got {frames} and {scenes}")
    detectors = {name: MapleDetector(checkpoint, memory_format=name) for name in MEMORY_FORMATS}
    world = World()
    views = []
    for k in range(scenes):
        world.reset(seed=seed + k, split="seen", n_objects=6)
        views.append(world.observe(("overhead",)).view("overhead"))
    world.close()
    for detector in detectors.values():  # warm-up: first calls allocate
        detector.detect(views[0], QUERIES[0])
    times = {name: [] for name in detectors}
    firsts = {name: [] for name in detectors}
    with tqdm(total=frames, desc="latency", unit="frame", disable=not progress) as bar:
        for block, start in enumerate(range(0, frames, BLOCK)):
            frame_ids = range(start, min(start + BLOCK, frames))
            for name in (list(detectors) if block % 2 == 0 else list(reversed(detectors))):
                for k in frame_ids:
                    began = time.perf_counter()
                    detection = detectors[name].detect(views[k % scenes], QUERIES[k % len(QUERIES)])
                    times[name].append((time.perf_counter() - began) * 1000)
                    firsts[name].append(detection.grasps[0] if detection.grasps else None)
            bar.update(len(frame_ids))
    same_grasp = sum(_same(a, b) for a, b in zip(*firsts.values()))
    base = float(np.median(times[BASELINE]))
    layouts = {
        name: {"median_ms": float(np.median(t)), "p90_ms": float(np.percentile(t, 90)), "mean_ms": float(np.mean(t)),
               "speedup": base / float(np.median(t)), "meets_goal": float(np.median(t)) <= GOAL_MS}
        for name, t in times.items()
    }
    figures = {"frames": frames, "scenes": scenes, "seed": seed, "goal_ms": GOAL_MS, "baseline": BASELINE,
               "shipped": "channels-last", "layouts": layouts, "same_top_grasp": f"{same_grasp}/{frames}",
               "checkpoint_sha256": detectors[BASELINE].sha256}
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
    lines = ["| layout | median ms | p90 ms | mean ms | speed-up vs contiguous | ≤ 40 ms |", "|---|---|---|---|---|---|"]
    for name, f in figures["layouts"].items():
        lines.append(f"| {name} | {f['median_ms']:.1f} | {f['p90_ms']:.1f} | {f['mean_ms']:.1f} | {f['speedup']:.2f}× | {'yes' if f['meets_goal'] else 'no'} |")
    lines += ["", f"{figures['frames']} detections per layout, alternating in blocks of {BLOCK}, batch 1, from an observed view to ranked grasps; "
              f"the same top grasp in {figures['same_top_grasp']} frames."]
    (out_dir / "latency.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out_dir / "latency.json").write_text(json.dumps(figures | {"times_ms": times}, indent=1) + "\n", encoding="utf-8")
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.boxplot(list(times.values()), tick_labels=list(times), orientation="horizontal", showfliers=False)
    ax.axvline(GOAL_MS, color="tab:red", linestyle="--", label=f"goal {GOAL_MS:.0f} ms")
    ax.set_xlabel("ms per detection (batch 1)")
    ax.set_title("MapleGrasp latency by tensor layout")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out_dir / "latency.png", dpi=110)
    plt.close(fig)


def _cmd(args: argparse.Namespace) -> int:
    figures = run(frames=args.frames, scenes=args.scenes, seed=args.seed, checkpoint=args.checkpoint, out_dir=args.out)
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0


def add_latency_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench latency`` to the CLI's ``bench`` subparsers."""
    bench = bench_subparsers.add_parser("latency", help="MapleGrasp batch-1 latency, shipped layout vs the default one")
    bench.add_argument("--frames", type=int, default=60, help="detections per layout")
    bench.add_argument("--scenes", type=int, default=3)
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--checkpoint", help="MapleGrasp weights (default: the shipped file)")
    bench.add_argument("--out", default="bench_out", help="folder for latency.md, latency.png and latency.json")
    bench.add_argument("--json", action="store_true", help="print the figures as one line of JSON")
    bench.set_defaults(func=_cmd)
