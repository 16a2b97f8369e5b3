"""The verbs that make and measure the model: ``data generate``, ``train``, ``eval …``."""

from __future__ import annotations

import argparse

from maple_agent.cli.vocabulary import (
    BENCH_OUT,
    DATA_MAX_SEED,
    DATA_SPLITS,
    EVAL_SPLITS,
    EVAL_VARIANTS,
    MODEL_VARIANTS,
    add_checkpoint,
    add_json,
    add_out,
    lazy,
)

HANDLERS = "maple_agent.cli.handlers"


def add(commands: argparse._SubParsersAction) -> None:
    data = commands.add_parser("data", help="the synthetic referring-grasp dataset")
    actions = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    gen = actions.add_parser("generate", help="render N samples of a split into npz shards and a manifest")
    gen.add_argument("--split", required=True, choices=DATA_SPLITS)
    gen.add_argument("--n", type=int, required=True, help="samples to write")
    gen.add_argument(
        "--out", required=True, metavar="DIR", help="folder for <split>-NNNNN.npz and manifest-<split>.json"
    )
    gen.add_argument("--seed", type=int, default=0, help=f"dataset seed, 0 to {DATA_MAX_SEED - 1}")
    gen.add_argument("--workers", type=int, default=2, help="processes rendering shards in parallel")
    gen.set_defaults(func=lazy("maple_agent.data.refgrasp_sim:cmd_generate"))

    train = commands.add_parser(
        "train", help="train MapleGrasp (two stages) from a config file or a chain of them; resumable"
    )
    train.add_argument("--config", required=True, help="YAML file, e.g. configs/maplegrasp.yaml")
    train.add_argument("--steps", type=int)
    train.add_argument("--out", help="run folder (state.pt, curves.jsonl, checkpoint.pt)")
    train.add_argument("--variant", choices=MODEL_VARIANTS)
    train.add_argument("--data", nargs="+", metavar="DIR", help="folder(s) of RefGraspNet shards (trained on all)")
    train.add_argument("--seed", type=int)
    train.add_argument(
        "--threads", type=int, help="torch CPU threads (1 keeps its pace when other work shares the cores)"
    )
    train.add_argument(
        "--ship",
        action="store_true",
        help="then evaluate on fresh test scenes and install into maple_agent/checkpoints/ with a model card",
    )
    train.add_argument("--ship-eval-n", type=int, default=500, help="test samples per split for the model card")
    train.set_defaults(func=lazy(f"{HANDLERS}:train"))

    evaluation = commands.add_parser("eval", help="evaluate perception with the paper's metrics")
    evaluations = evaluation.add_subparsers(dest="eval", metavar="WHAT", required=True)
    perception = evaluations.add_parser(
        "perception", help="Top-1/Top-5, mask IoU, by band, latency on fresh test scenes"
    )
    perception.add_argument("--split", default="test-seen", choices=EVAL_SPLITS)
    perception.add_argument("--n", type=int, default=500, help="samples to generate and evaluate")
    perception.add_argument(
        "--variant",
        default="maplegrasp",
        choices=EVAL_VARIANTS,
        help="a method (maplegrasp, maplegrasp+ensemble, zero-shot) or an ablation's checkpoint",
    )
    add_checkpoint(perception, "the shipped one of --variant")
    perception.add_argument("--data", metavar="DIR", help="evaluate these shards instead of generating fresh ones")
    perception.add_argument(
        "--compare",
        nargs="?",
        const="methods",
        choices=["methods", "ablations"],
        help="side by side, as a Markdown table and plot: the three methods on test-seen and "
        "test-unseen (default), or the equal-budget ablations on --split",
    )
    perception.add_argument(
        "--absent",
        action="store_true",
        help="the shipped path on present referents and, on the same views, absent ones: refusal rate and "
        "what the presence gate costs the present ones' Top-1",
    )
    add_out(perception, "--compare's table and plot")
    add_json(perception)
    perception.set_defaults(func=lazy(f"{HANDLERS}:eval_perception"))

    def val_sweep(name: str, summary: str, handler: str) -> argparse.ArgumentParser:
        """A verb that sets something on val and val-unseen, from fresh samples or given shards."""
        parser = evaluations.add_parser(name, help=summary)
        parser.add_argument("--n", type=int, default=2000, help="samples per split to generate and set it on")
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument("--data", metavar="DIR", help="use these val shards instead of generating fresh ones")
        parser.add_argument(
            "--unseen-data", metavar="DIR", help="use these val-unseen shards instead of generating fresh ones"
        )
        add_json(parser)
        parser.set_defaults(func=lazy(f"{HANDLERS}:{handler}"))
        return parser

    sweep = val_sweep(
        "ensemble-sweep",
        "set ensembling's τ, top_k, τ_q and geometric types on val and val-unseen and record them",
        "eval_ensemble_sweep",
    )
    add_checkpoint(sweep, "the shipped file")
    sweep.add_argument(
        "--out",
        metavar="PATH",
        help="where the setting goes (default: the shipped maple_agent/checkpoints/ensemble.json)",
    )
    presence = val_sweep(
        "presence-sweep",
        "fit the presence model ('not here') and set its threshold on val and val-unseen",
        "eval_presence_sweep",
    )
    presence.add_argument(
        "--out",
        metavar="PATH",
        help="where the model goes (default: the shipped maple_agent/checkpoints/presence.json)",
    )
    presence.add_argument(
        "--plot-dir", metavar="DIR", default=BENCH_OUT, help=f"where presence_curve.png goes (default: {BENCH_OUT})"
    )
    reader = evaluations.add_parser(
        "relation-reader",
        help="train the relation reader on the training phrasing; set its threshold on val-paraphrase",
    )
    reader.add_argument("--n", type=int, default=8000, help="training texts (said forms, nothing rendered)")
    reader.add_argument("--val-n", type=int, default=500, help="val-paraphrase samples when --data is not given")
    reader.add_argument(
        "--data", metavar="DIR", help="use these val-paraphrase shards instead of generating fresh ones"
    )
    reader.add_argument("--seed", type=int, default=0)
    reader.add_argument(
        "--out",
        metavar="PATH",
        help="where the reader goes (default: the shipped maple_agent/checkpoints/relations.pt)",
    )
    add_json(reader)
    reader.set_defaults(func=lazy(f"{HANDLERS}:eval_relation_reader"))
    card = evaluations.add_parser(
        "card", help="re-measure a shipped checkpoint's model-card figures with this code (its weights stay)"
    )
    add_checkpoint(card, "maple_agent/checkpoints/maplegrasp.pt")
    card.add_argument("--n", type=int, default=500, help="fresh test samples per split")
    card.set_defaults(func=lazy(f"{HANDLERS}:eval_card"))
