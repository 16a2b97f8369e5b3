"""Handlers of the verbs whose rooms take plain arguments, not a parsed namespace.

Each imports its room when it runs, never at parse time.
"""

from __future__ import annotations

import argparse
import json
import sys


def _command() -> str:
    return "maple-agent " + " ".join(sys.argv[1:])


def _print(figures, args: argparse.Namespace) -> int:
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0


def tools_list(args: argparse.Namespace) -> int:
    import maple_agent.skills.toolbox  # noqa: F401  (registers every tool)
    from maple_agent.skills.registry import REGISTRY

    rows = []
    for skill in REGISTRY:
        a = skill.annotations
        gates = (
            "reads only"
            if a.reads_only
            else ", ".join(w for w, on in (("moves", a.moves_robot), ("changes world", a.changes_world)) if on)
        )
        rows.append({"name": skill.name, "description": skill.description, "annotations": gates})
    if args.json:
        print(json.dumps(rows))
    else:
        width = max(len(r["name"]) for r in rows)
        gate_width = max(len(r["annotations"]) for r in rows)
        for r in rows:
            print(f"{r['name']:<{width}}  {r['annotations']:<{gate_width}}  {r['description']}")
    return 0


def train(args: argparse.Namespace) -> int:
    from maple_agent.training.train import load_chain, ship, train_chain

    overrides = dict(
        steps=args.steps,
        out=args.out,
        variant=args.variant,
        data=args.data[0] if args.data and len(args.data) == 1 else args.data,
        seed=args.seed,
        threads=args.threads,
        command=_command(),
    )
    config = load_chain(args.config, **overrides)[-1]
    path = train_chain(args.config, **overrides)
    report = {"checkpoint": str(path)}
    if args.ship:
        report["shipped"] = str(ship(path, config, eval_n=args.ship_eval_n))
    print(json.dumps(report))
    return 0


def eval_perception(args: argparse.Namespace) -> int:
    from maple_agent.training.evaluate import compare, compare_methods, evaluate

    if args.absent:
        from maple_agent.training.evaluate import evaluate_absent

        table = evaluate_absent(split=args.split, n=args.n, checkpoint_path=args.checkpoint, data_dir=args.data)
    elif args.compare == "ablations":
        table = compare(split=args.split, n=args.n, out_dir=args.out)
    elif args.compare == "methods":
        table = compare_methods(n=args.n, out_dir=args.out, checkpoint_path=args.checkpoint)
    else:
        table = evaluate(
            split=args.split, n=args.n, checkpoint_path=args.checkpoint, variant=args.variant, data_dir=args.data
        )
    return _print(table, args)


def eval_card(args: argparse.Namespace) -> int:
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint
    from maple_agent.training.train import remeasure

    target = remeasure(args.checkpoint or shipped_checkpoint(), eval_n=args.n)
    print(json.dumps({"card": str(target.with_suffix(".md")), "figures": str(target.with_suffix(".json"))}))
    return 0


def _val_data(args: argparse.Namespace) -> dict:
    return {split: path for split, path in (("val", args.data), ("val-unseen", args.unseen_data)) if path}


def eval_presence_sweep(args: argparse.Namespace) -> int:
    from maple_agent.perception.presence import SHIPPED
    from maple_agent.training.presence_sweep import run

    return _print(
        run(
            n=args.n,
            data_dirs=_val_data(args),
            out=args.out or SHIPPED,
            plot_dir=args.plot_dir,
            seed=args.seed,
            command=_command(),
        ),
        args,
    )


def eval_ensemble_sweep(args: argparse.Namespace) -> int:
    from maple_agent.perception.ensemble import SHIPPED
    from maple_agent.training.ensemble_sweep import run

    return _print(
        run(
            n=args.n,
            checkpoint_path=args.checkpoint,
            out=args.out or str(SHIPPED),
            data_dirs=_val_data(args),
            seed=args.seed,
            command=_command(),
        ),
        args,
    )


def eval_relation_reader(args: argparse.Namespace) -> int:
    from maple_agent.language.relations import SHIPPED
    from maple_agent.training.relations import run

    return _print(
        run(n=args.n, val_n=args.val_n, data_dir=args.data, seed=args.seed, out=args.out or SHIPPED,
            command=_command()),
        args,
    )


def bench_grasp_exec(args: argparse.Namespace) -> int:
    from maple_agent.bench import grasp_exec

    return _print(
        grasp_exec.run(
            trials=args.trials,
            split=args.split,
            clutter=args.clutter,
            pose_noise=args.pose_noise,
            tilt_deg=args.tilt,
            seed=args.seed,
            robot=args.robot,
            out_dir=args.out,
        ),
        args,
    )


def bench_referent_check(args: argparse.Namespace) -> int:
    from pathlib import Path

    from maple_agent.bench.referent_check import collect, rates

    rows = collect(args.scenes, args.seed, robot=args.robot)
    figures = rates(rows)
    out = Path(args.out) / "referent_check.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"command": _command(), "figures": figures, "rows": rows}, indent=1))
    print(json.dumps(figures, indent=2))
    return 0


def bench_text_encoder(args: argparse.Namespace) -> int:
    from maple_agent.language.encoder import main

    main(threads=args.threads)
    return 0


def bench_cli(args: argparse.Namespace) -> int:
    from maple_agent.bench.cli_startup import run

    return _print(run(runs=args.runs, baseline=args.baseline, out_dir=args.out), args)
