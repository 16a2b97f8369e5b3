"""``maple-agent bench …``: each benchmark's flags. Each writes its table under ``--out`` (bench_out)."""

from __future__ import annotations

import argparse

from maple_agent.cli.vocabulary import (
    EPISODE_VARIANTS,
    LATENCY_COMPARISONS,
    ROBOT_STATE_PERIOD,
    add_checkpoint,
    add_json,
    add_out,
    lazy,
    pair,
    size,
)

HANDLERS = "maple_agent.cli.handlers"


def _common(parser: argparse.ArgumentParser, outputs: str, checkpoint: bool = True) -> None:
    parser.add_argument("--seed", type=int, default=0)
    if checkpoint:
        add_checkpoint(parser)
    add_out(parser, outputs)
    add_json(parser)


def add(commands: argparse._SubParsersAction) -> None:
    bench = commands.add_parser("bench", help="benchmarks: figures as JSON, a table and a plot")
    benches = bench.add_subparsers(dest="bench", metavar="BENCH", required=True)

    grasp = benches.add_parser("grasp-exec", help="pick objects with ground-truth (oracle) grasps")
    grasp.add_argument("--trials", type=int, default=20)
    grasp.add_argument("--split", default="seen", choices=["seen", "val-unseen", "unseen", "novel", "all"])
    grasp.add_argument("--clutter", default="single", choices=["single", "cluttered"])
    grasp.add_argument(
        "--pose-noise",
        type=pair,
        default=(0.0, 0.0),
        metavar="CM,DEG",
        help="perturb the grasp by up to CM sideways and DEG about its axis",
    )
    grasp.add_argument("--tilt", type=float, default=0.0, metavar="DEG", help="tilt the approach away from vertical")
    _common(grasp, "the table (.md), plot (.png) and raw trials (.json)", checkpoint=False)
    grasp.set_defaults(func=lazy(f"{HANDLERS}:bench_grasp_exec"))

    episodes = benches.add_parser("episodes", help="language picks end to end (perception, retries, no oracle)")
    episodes.add_argument(
        "--split",
        default="seen",
        choices=["seen", "unseen", "novel"],
        help="catalog types seen in training, held-out ones, or novel shapes no rule knows",
    )
    episodes.add_argument("--clutter", default="single", choices=["single", "cluttered"])
    episodes.add_argument("--trials", type=int, default=20)
    episodes.add_argument(
        "--variant", default="maplegrasp", choices=EPISODE_VARIANTS, help="how the target is found and grasped"
    )
    episodes.add_argument(
        "--compare",
        action="store_true",
        help="every variant on seen/unseen x single/cluttered and novel single (--trials each): "
        "the paper's robot-trials table as episodes.md and episodes.png",
    )
    episodes.add_argument(
        "--unseen-colours",
        action="store_true",
        help="every query names its target's colour with a word the network never read (crimson, navy, teal, ...)",
    )
    episodes.add_argument(
        "--absent",
        action="store_true",
        help="besides --trials present ones, as many trials whose instruction "
        "names something the scene lacks: false picks (something lifted) and refusals",
    )
    episodes.add_argument(
        "--log-dir",
        metavar="DIR",
        default=None,
        help="write each episode's log here (default: none, so logging costs no time)",
    )
    _common(episodes, "episodes_<variant>_<split>_<clutter>.json, episodes.md and .png")
    episodes.set_defaults(func=lazy("maple_agent.bench.episodes:cmd"))

    logging = benches.add_parser(
        "logging",
        help="episode-log overhead, size and throughput (without a recorder, with the writer process, in process)",
    )
    logging.add_argument(
        "--episodes", type=int, default=10, help="episode seeds (each run without a recorder and with each writer)"
    )
    logging.add_argument("--repeats", type=int, default=3, help="back-to-back runs of each seed in each arm")
    logging.add_argument("--objects", type=int, default=5, help="objects on the table")
    logging.add_argument("--image-size", type=size, default=(320, 240), metavar="WxH", help="camera resolution")
    logging.add_argument(
        "--state-period",
        type=float,
        default=ROBOT_STATE_PERIOD,
        metavar="S",
        help="sim seconds between joint states (the Toolbox's rate by default)",
    )
    logging.add_argument(
        "--oracle-perception", action="store_true", help="ground truth instead of the network (shorter episodes)"
    )
    _common(logging, "logging.json, logging.md and logging.png")
    logging.set_defaults(func=lazy("maple_agent.bench.logging:cmd"))

    planners = benches.add_parser(
        "planners", help="rule planner: parse accuracy on generated phrasings; do vs a plan file"
    )
    planners.add_argument("--parse-n", type=int, default=600, help="generated instructions to parse")
    planners.add_argument("--trials", type=int, default=10, help="episodes per driver (0: parsing only)")
    planners.add_argument("--split", default="seen", choices=["seen", "unseen"])
    planners.add_argument("--clutter", default="cluttered", choices=["single", "cluttered"])
    _common(planners, "planners.json")
    planners.set_defaults(func=lazy("maple_agent.bench.planners:cmd"))

    latency = benches.add_parser(
        "latency",
        help="batch-1 latency: the shipped layout vs the default one, ensembling's type table vs none, "
        "or a query read cold vs warm",
    )
    latency.add_argument(
        "--compare", default="layouts", choices=LATENCY_COMPARISONS, help="which two pipelines to time"
    )
    latency.add_argument("--frames", type=int, default=60, help="detections per pipeline")
    latency.add_argument("--scenes", type=int, default=3)
    _common(latency, "latency.md, latency.png and latency.json")
    latency.set_defaults(func=lazy("maple_agent.bench.latency:cmd"))

    soak = benches.add_parser("soak", help="many pick episodes in one process: RSS and open fds after each")
    soak.add_argument("--episodes", type=int, default=60)
    soak.add_argument("--objects", type=int, default=4, help="objects per scene")
    _common(soak, "soak.md, soak.png and soak.json")
    soak.set_defaults(func=lazy("maple_agent.bench.soak:cmd"))

    referent = benches.add_parser(
        "referent-check", help="calibrate verify_grasp's referent check: right picks and deliberately wrong ones"
    )
    referent.add_argument("--scenes", type=int, default=100)
    _common(referent, "referent_check.json (rows and rates)", checkpoint=False)
    referent.set_defaults(func=lazy(f"{HANDLERS}:bench_referent_check"))

    text = benches.add_parser(
        "text-encoder", help="the text encoder's load time, encode latency and similarity table (its card's figures)"
    )
    text.add_argument("--threads", type=int, help="torch threads (default: torch's own choice)")
    text.set_defaults(func=lazy(f"{HANDLERS}:bench_text_encoder"))

    cli = benches.add_parser(
        "cli", help="wall time of `maple-agent --help`, each VERB --help and a failing audit, vs the old CLI"
    )
    cli.add_argument("--runs", type=int, default=3, help="fresh processes per command (the median is reported)")
    cli.add_argument(
        "--baseline",
        default="HEAD-before-cli",
        metavar="REV",
        help="the git revision whose CLI is the baseline (default: the commit before the cli package; 'none' to skip)",
    )
    add_out(cli, "cli.json and cli.md")
    add_json(cli)
    cli.set_defaults(func=lazy(f"{HANDLERS}:bench_cli"))
