"""Benchmark: many pick episodes in one process, for memory and file descriptors that grow.

A long-lived agent (an MCP server, a planner loop) runs episode after episode in one
process, so anything kept per episode, per observation or per query is a leak there. Each
episode is the ``bench episodes`` one (a seeded scene, a referring expression, the shipped
plan on a real Toolbox with its log written by the writer process into a temporary
folder); after each, the process's resident set (``VmRSS``) and open descriptors
(``/proc/self/fd``) are read. Growth is measured from episode ``WARMUP`` (the model,
the renderers and the allocator's pools are in place by then) to the last: sample to
sample, and, what the goal is judged on, median to median over ``WINDOW`` episodes
around each end, since one episode's own working set is not growth (a pick retried four
times used to leave RSS 10-40 MiB higher for an episode or a few: its failure's reference
cycle, and a heap trimmed before the episode's data was freed; both are fixed).
Goal (issue 22): ≤ 3 % RSS growth over 200 episodes, descriptors flat.

``maple-agent bench soak --episodes 200 --json``
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from maple_agent.agent.plan import Plan, load_plan
from maple_agent.agent.runner import Runner
from maple_agent.bench.episodes import run_episode
from maple_agent.errors import ToolInputError
from maple_agent.skills.commands import DEFAULT_PLAN
from maple_agent.skills.toolbox import Toolbox
from maple_agent.world.world import World

if TYPE_CHECKING:
    from maple_agent.perception.detector import MapleDetector

WARMUP = 10  # episodes before growth is counted
WINDOW = 10  # episodes whose median RSS stands for each end of the run
GOAL_GROWTH_PCT = 3.0
MIB = 1 << 20


@dataclass(frozen=True)
class Sample:
    """The process after one episode."""

    episode: int  # 1-based
    rss_mib: float
    fds: int
    outcome: str  # "success", "failed" or "skipped"


def rss_mib() -> float:
    """This process's resident set now (``VmRSS``; not the peak, which never comes down)."""
    for line in Path("/proc/self/status").read_text(encoding="ascii").splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024 / MIB
    raise OSError("/proc/self/status has no VmRSS line")


def open_fds() -> int:
    """Descriptors this process holds (the listing's own one included, the same every time)."""
    return len(os.listdir("/proc/self/fd"))


def run(episodes: int = 60, seed: int = 0, n_objects: int = 4, checkpoint: str | Path | None = None,
        out_dir: str | Path | None = "bench_out", progress: bool = True) -> dict:
    """Run ``episodes`` picks in this process, sampling after each; returns the figures
    (and writes ``soak.json``, ``soak.md`` and ``soak.png`` to ``out_dir``)."""
    if episodes < 2:
        raise ToolInputError(f"a soak needs at least 2 episodes, got {episodes}")
    plan = load_plan(DEFAULT_PLAN)
    world = World()
    detector = None
    samples: list[Sample] = []
    try:
        with tempfile.TemporaryDirectory(prefix="maple-soak-") as log_dir:
            for k in tqdm(range(episodes), desc="soak", unit="episode", disable=not progress):
                outcome, detector = _episode(world, plan, seed * 100_000 + k, n_objects, log_dir, checkpoint, detector)
                samples.append(Sample(k + 1, rss_mib(), open_fds(), outcome))
    finally:
        world.close()
    figures = summarise(samples, seed, n_objects)
    if out_dir is not None:
        write_report(Path(out_dir), figures, samples)
    return figures


def _episode(world: World, plan: Plan, seed: int, n_objects: int, log_dir: str, checkpoint: str | Path | None,
             detector: MapleDetector | None) -> tuple[str, MapleDetector | None]:
    """One episode and its outcome; its Toolbox is gone on return, as a long-lived agent drops a
    finished one (a sample taken while it lives would count its views as growth). The detector
    is loaded once and shared, as there."""
    toolboxes: list[Toolbox] = []

    def runner_factory() -> Runner:
        toolboxes.append(Toolbox(world, log_dir=log_dir, checkpoint=checkpoint, detector=detector))
        return Runner(toolboxes[-1])

    episode = run_episode(world, runner_factory, plan, seed, "seen", n_objects)
    for toolbox in toolboxes:
        toolbox.close()
        detector = toolbox.context._detector or detector
    return "skipped" if "skipped" in episode else "success" if episode["success"] else "failed", detector


def summarise(samples: list[Sample], seed: int, n_objects: int) -> dict:
    """RSS at episode ``WARMUP`` (halfway, in a shorter run) and at the end, each alone and as
    the median of the ``WINDOW`` episodes around it (in the run's own half), growth, fds."""
    half = len(samples) // 2
    at = min(WARMUP, half)
    base, last = samples[at - 1], samples[-1]
    first_window = samples[max(at - WINDOW // 2, 0):min(at + WINDOW // 2, half)]
    base_median = float(np.median([s.rss_mib for s in first_window]))
    end_median = float(np.median([s.rss_mib for s in samples[-min(WINDOW, len(samples) - half):]]))
    growth = 100 * (last.rss_mib - base.rss_mib) / base.rss_mib
    median_growth = 100 * (end_median - base_median) / base_median
    return {
        "benchmark": "soak",
        "episodes": len(samples),
        "seed": seed,
        "n_objects": n_objects,
        "baseline_episode": base.episode,
        "rss_mib_baseline": round(base.rss_mib, 1),
        "rss_mib_end": round(last.rss_mib, 1),
        "rss_mib_max": round(max(s.rss_mib for s in samples), 1),
        "rss_growth_pct": round(growth, 2),
        "rss_mib_baseline_median": round(base_median, 1),
        "rss_mib_end_median": round(end_median, 1),
        "rss_growth_pct_median": round(median_growth, 2),
        "fds_first": samples[0].fds,
        "fds_last": last.fds,
        "fds_max": max(s.fds for s in samples),
        "successes": sum(s.outcome == "success" for s in samples),
        "skipped": sum(s.outcome == "skipped" for s in samples),
        "goal_rss_growth_pct": GOAL_GROWTH_PCT,
        "meets_goal": bool(median_growth <= GOAL_GROWTH_PCT and max(s.fds for s in samples) <= samples[0].fds),
    }


def write_report(out: Path, figures: dict, samples: list[Sample]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    report = {"figures": figures, "samples": [asdict(s) for s in samples]}
    (out / "soak.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    f = figures
    lines = ["| episodes | RSS at episode {0} (MiB) | RSS at the end (MiB) | growth | goal | fds first → last |"
             .format(f["baseline_episode"]),
             "|---|---|---|---|---|---|",
             f"| {f['episodes']}, one episode each end | {f['rss_mib_baseline']:.1f} | {f['rss_mib_end']:.1f} | "
             f"{f['rss_growth_pct']:+.2f} % | | {f['fds_first']} → {f['fds_last']} |",
             f"| {f['episodes']}, medians of {WINDOW} episodes about each | {f['rss_mib_baseline_median']:.1f} | "
             f"{f['rss_mib_end_median']:.1f} | {f['rss_growth_pct_median']:+.2f} % | ≤ {GOAL_GROWTH_PCT:.0f} % "
             f"({'met' if f['meets_goal'] else 'not met'}) | max {f['fds_max']} |",
             "",
             f"Shipped pick plan, seeded scenes of {f['n_objects']} objects (seed {f['seed']}), one process, "
             "logs written; "
             f"{f['successes']} picks succeeded, {f['skipped']} skipped. "
             "RSS is VmRSS after each episode, its Toolbox let go."]
    (out / "soak.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    fig, (ax, fds) = plt.subplots(2, 1, figsize=(6.5, 4.2), sharex=True, height_ratios=(3, 1))
    episodes = [s.episode for s in samples]
    ax.plot(episodes, [s.rss_mib for s in samples], marker=".", linewidth=1)
    ax.axhline(f["rss_mib_baseline_median"] * (1 + GOAL_GROWTH_PCT / 100), color="tab:red", linestyle="--",
               label=f"goal: +{GOAL_GROWTH_PCT:.0f} % on the median around episode {f['baseline_episode']}")
    ax.axhline(f["rss_mib_end_median"], color="tab:green", linewidth=0.8, label=f"median of the last {WINDOW}")
    ax.axvline(f["baseline_episode"], color="grey", linewidth=0.8)
    ax.set_ylabel("RSS (MiB)")
    ax.set_title(f"Soak: {f['episodes']} episodes in one process ({f['rss_growth_pct_median']:+.1f} % RSS, medians)")
    ax.legend(loc="lower right", fontsize=8)
    fds.step(episodes, [s.fds for s in samples], where="mid")
    fds.set_ylabel("open fds")
    fds.set_xlabel("episode")
    fig.tight_layout()
    fig.savefig(out / "soak.png", dpi=110)
    plt.close(fig)


def cmd(args: argparse.Namespace) -> int:
    figures = run(episodes=args.episodes, seed=args.seed, n_objects=args.objects, checkpoint=args.checkpoint,
                  out_dir=args.out)
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0
