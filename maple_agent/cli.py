"""The ``maple-agent`` command line: one subcommand per thing a user does."""

from __future__ import annotations

import argparse
import json
import sys

from maple_agent.errors import MapleAgentError


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers 'CM,DEG', got {text!r}") from None
    return a, b


def _cmd_bench_grasp_exec(args: argparse.Namespace) -> int:
    from maple_agent.bench import grasp_exec

    figures = grasp_exec.run(
        trials=args.trials,
        split=args.split,
        clutter=args.clutter,
        pose_noise=args.pose_noise,
        tilt_deg=args.tilt,
        seed=args.seed,
        robot=args.robot,
        out_dir=args.out,
    )
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from maple_agent.training.train import load_chain, ship, train_chain

    overrides = dict(steps=args.steps, out=args.out, variant=args.variant, data=args.data[0] if args.data and len(args.data) == 1 else args.data,
                     seed=args.seed, threads=args.threads, command="maple-agent " + " ".join(sys.argv[1:]))
    config = load_chain(args.config, **overrides)[-1]
    path = train_chain(args.config, **overrides)
    report = {"checkpoint": str(path)}
    if args.ship:
        report["shipped"] = str(ship(path, config, eval_n=args.ship_eval_n))
    print(json.dumps(report))
    return 0


def _cmd_eval_perception(args: argparse.Namespace) -> int:
    from maple_agent.training.evaluate import compare, compare_methods, evaluate

    if args.absent:
        from maple_agent.training.evaluate import evaluate_absent

        table = evaluate_absent(split=args.split, n=args.n, checkpoint_path=args.checkpoint, data_dir=args.data)
    elif args.compare == "ablations":
        table = compare(split=args.split, n=args.n, out_dir=args.out)
    elif args.compare == "methods":
        table = compare_methods(n=args.n, out_dir=args.out, checkpoint_path=args.checkpoint)
    else:
        table = evaluate(split=args.split, n=args.n, checkpoint_path=args.checkpoint, variant=args.variant, data_dir=args.data)
    print(json.dumps(table, indent=None if args.json else 2))
    return 0


def _cmd_eval_card(args: argparse.Namespace) -> int:
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint
    from maple_agent.training.train import remeasure

    target = remeasure(args.checkpoint or shipped_checkpoint(), eval_n=args.n)
    print(json.dumps({"card": str(target.with_suffix(".md")), "figures": str(target.with_suffix(".json"))}))
    return 0


def _cmd_eval_presence(args: argparse.Namespace) -> int:
    from maple_agent.perception.presence import SHIPPED
    from maple_agent.training.presence_sweep import run

    data = {split: path for split, path in (("val", args.data), ("val-unseen", args.unseen_data)) if path}
    figures = run(n=args.n, data_dirs=data, out=args.out or SHIPPED, plot_dir=args.plot_dir, seed=args.seed,
                  command="maple-agent " + " ".join(sys.argv[1:]))
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0


def _cmd_eval_sweep(args: argparse.Namespace) -> int:
    from maple_agent.training.ensemble_sweep import run

    data = {split: path for split, path in (("val", args.data), ("val-unseen", args.unseen_data)) if path}
    figures = run(n=args.n, checkpoint_path=args.checkpoint, out=args.out, data_dirs=data, seed=args.seed,
                  command="maple-agent " + " ".join(sys.argv[1:]))
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maple-agent",
        description="Language-driven robotic grasping (MapleGrasp) as typed tools, on a simulated Franka Panda.",
    )
    parser.add_argument("--robot", metavar="PATH", default=None, help="a Menagerie franka_emika_panda folder (default: the embedded Panda)")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    from maple_agent.skills.commands import add_run_options, add_tool_commands, cmd_demo

    demo = commands.add_parser("demo", help="run plans/pick_and_lift.yaml: find, grasp, lift and verify, with retries")
    add_run_options(demo)
    demo.set_defaults(func=cmd_demo)
    add_tool_commands(commands)

    from maple_agent.data.refgrasp_sim import add_data_commands

    add_data_commands(commands)
    from maple_agent.episode.commands import add_audit_commands

    add_audit_commands(commands)
    from maple_agent.agent.commands import add_planner_commands

    add_planner_commands(commands)

    train = commands.add_parser("train", help="train MapleGrasp (two stages) from a config file or a chain of them; resumable")
    train.add_argument("--config", required=True, help="YAML file, e.g. configs/maplegrasp.yaml")
    train.add_argument("--steps", type=int)
    train.add_argument("--out", help="run folder (state.pt, curves.jsonl, checkpoint.pt)")
    train.add_argument("--variant", choices=["maplegrasp", "no-pooling", "standard-l1"])
    train.add_argument("--data", nargs="+", metavar="DIR", help="folder(s) of RefGraspNet shards (trained on all)")
    train.add_argument("--seed", type=int)
    train.add_argument("--threads", type=int, help="torch CPU threads (1 keeps its pace when other work shares the cores)")
    train.add_argument("--ship", action="store_true", help="then evaluate on fresh test scenes and install into maple_agent/checkpoints/ with a model card")
    train.add_argument("--ship-eval-n", type=int, default=500, help="test samples per split for the model card")
    train.set_defaults(func=_cmd_train)

    from maple_agent.training.evaluate import VARIANTS

    evaluation = commands.add_parser("eval", help="evaluate perception with the paper's metrics")
    evaluations = evaluation.add_subparsers(dest="eval", metavar="WHAT", required=True)
    perception = evaluations.add_parser("perception", help="Top-1/Top-5, mask IoU, by band, latency on fresh test scenes")
    perception.add_argument("--split", default="test-seen", choices=["test-seen", "test-paraphrase", "test-unseen", "val", "val-paraphrase", "val-unseen", "test-novel"])
    perception.add_argument("--n", type=int, default=500, help="samples to generate and evaluate")
    perception.add_argument("--variant", default="maplegrasp", choices=list(VARIANTS),
                            help="a method (maplegrasp, maplegrasp+ensemble, zero-shot) or an ablation's checkpoint")
    perception.add_argument("--checkpoint", help="a checkpoint file (default: the shipped one of --variant)")
    perception.add_argument("--data", help="evaluate these shards instead of generating fresh ones")
    perception.add_argument("--compare", nargs="?", const="methods", choices=["methods", "ablations"],
                            help="side by side, as a Markdown table and plot: the three methods on test-seen and "
                                 "test-unseen (default), or the equal-budget ablations on --split")
    perception.add_argument("--absent", action="store_true",
                            help="the shipped path on present referents and, on the same views, absent ones: refusal rate and "
                                 "what the presence gate costs the present ones' Top-1")
    perception.add_argument("--out", default="bench_out", help="where --compare writes its table and plot")
    perception.add_argument("--json", action="store_true")
    perception.set_defaults(func=_cmd_eval_perception)
    from maple_agent.perception.ensemble import SHIPPED as ENSEMBLE_FILE

    def val_sweep(name: str, summary: str, func) -> argparse.ArgumentParser:
        """A verb that sets something on val and val-unseen, from fresh samples or given shards."""
        parser = evaluations.add_parser(name, help=summary)
        parser.add_argument("--n", type=int, default=2000, help="samples per split to generate and set it on")
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument("--data", help="use these val shards instead of generating fresh ones")
        parser.add_argument("--unseen-data", help="use these val-unseen shards instead of generating fresh ones")
        parser.add_argument("--json", action="store_true")
        parser.set_defaults(func=func)
        return parser

    sweep = val_sweep("ensemble-sweep", "set ensembling's τ, top_k, τ_q and geometric types on val and val-unseen and record them",
                      _cmd_eval_sweep)
    sweep.add_argument("--checkpoint", help="MapleGrasp weights (default: the shipped file)")
    sweep.add_argument("--out", default=str(ENSEMBLE_FILE), help="where the setting goes (default: the shipped file)")
    presence = val_sweep("presence-sweep", "fit the presence model ('not here') and set its threshold on val and val-unseen",
                         _cmd_eval_presence)
    presence.add_argument("--out", help="where the model goes (default: the shipped file)")
    presence.add_argument("--plot-dir", default="bench_out", help="where presence_curve.png goes")
    card = evaluations.add_parser("card", help="re-measure a shipped checkpoint's model-card figures with this code (its weights stay)")
    card.add_argument("--checkpoint", help="a shipped checkpoint (default: maple_agent/checkpoints/maplegrasp.pt)")
    card.add_argument("--n", type=int, default=500, help="fresh test samples per split")
    card.set_defaults(func=_cmd_eval_card)

    bench = commands.add_parser("bench", help="benchmarks: figures as JSON, a table and a plot")
    benches = bench.add_subparsers(dest="bench", metavar="BENCH", required=True)
    grasp = benches.add_parser("grasp-exec", help="pick objects with ground-truth (oracle) grasps")
    grasp.add_argument("--trials", type=int, default=20)
    grasp.add_argument("--split", default="seen", choices=["seen", "val-unseen", "unseen", "novel", "all"])
    grasp.add_argument("--clutter", default="single", choices=["single", "cluttered"])
    grasp.add_argument("--pose-noise", type=_pair, default=(0.0, 0.0), metavar="CM,DEG", help="perturb the grasp by up to CM sideways and DEG about its axis")
    grasp.add_argument("--tilt", type=float, default=0.0, metavar="DEG", help="tilt the approach away from vertical")
    grasp.add_argument("--seed", type=int, default=0)
    grasp.add_argument("--out", default="bench_out", help="folder for the table (.md), plot (.png) and raw trials (.json)")
    grasp.add_argument("--json", action="store_true", help="print the figures as one line of JSON")
    grasp.set_defaults(func=_cmd_bench_grasp_exec)
    from maple_agent.bench.episodes import add_episode_bench
    from maple_agent.bench.logging import add_logging_bench

    add_episode_bench(benches)
    add_logging_bench(benches)
    from maple_agent.bench.planners import add_planner_bench

    add_planner_bench(benches)
    from maple_agent.bench.latency import add_latency_bench

    add_latency_bench(benches)
    from maple_agent.bench.soak import add_soak_bench

    add_soak_bench(benches)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MapleAgentError as error:
        print(json.dumps({"ok": False, "error": error.to_dict()}), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
