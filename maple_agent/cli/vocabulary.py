"""The flags every verb shares, and the choices they offer, as plain literals.

Parsing must not import the rooms (torch, mujoco, the Toolbox), so the choices the rooms
define are copied here; ``tests/test_cli.py`` fails when a copy drifts from its room.
One flag means one thing everywhere: ``--checkpoint PATH``, ``--log-dir DIR`` (default
``logs``), ``--seed``, ``--json``, ``--out DIR``.
"""

from __future__ import annotations

import argparse

# world.scene.SPLITS: which catalog types a scene draws from
SCENE_SPLITS = ("seen", "val-unseen", "unseen", "novel", "all")
# data.refgrasp_sim.SPLITS and MAX_SEED: the dataset's splits
DATA_SPLITS = (
    "train",
    "val",
    "val-paraphrase",
    "val-unseen",
    "test-seen",
    "test-paraphrase",
    "test-unseen",
    "test-novel",
)
DATA_MAX_SEED = 1000
EVAL_SPLITS = ("test-seen", "test-paraphrase", "test-unseen", "val", "val-paraphrase", "val-unseen", "test-novel")
# training.evaluate.VARIANTS, perception.maplegrasp.model.VARIANTS, bench.episodes.VARIANTS
EVAL_VARIANTS = ("maplegrasp", "maplegrasp+ensemble", "zero-shot", "no-pooling", "standard-l1")
MODEL_VARIANTS = ("maplegrasp", "no-pooling", "standard-l1")
EPISODE_VARIANTS = ("maplegrasp", "maplegrasp+ensemble", "zero-shot", "cascade")
# bench.latency.COMPARISONS
LATENCY_COMPARISONS = ("layouts", "ensembling", "text")
# the registry's tool names, in registration order (skills.registry.REGISTRY.names())
TOOL_NAMES = (
    "observe",
    "segment_target",
    "detect_grasp",
    "grasp_6dof",
    "ensemble_masks",
    "zero_shot_grasp",
    "execute_grasp",
    "lift",
    "verify_grasp",
    "place",
    "put_back",
    "open_gripper",
    "move_home",
)
ROBOT_STATE_PERIOD = 0.1  # episode.feeding.ROBOT_STATE_PERIOD
LOG_DIR = "logs"
BENCH_OUT = "bench_out"


def add_checkpoint(
    parser: argparse.ArgumentParser, default: str = "$MAPLE_AGENT_CHECKPOINT or the shipped file"
) -> None:
    parser.add_argument("--checkpoint", metavar="PATH", help=f"MapleGrasp weights (default: {default})")


def add_log_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log-dir", metavar="DIR", default=LOG_DIR, help=f"where episode logs go (default: {LOG_DIR})")


def add_json(parser: argparse.ArgumentParser, what: str = "the figures") -> None:
    parser.add_argument("--json", action="store_true", help=f"print {what} as one line of JSON")


def add_out(parser: argparse.ArgumentParser, what: str, default: str = BENCH_OUT) -> None:
    parser.add_argument("--out", metavar="DIR", default=default, help=f"folder for {what} (default: {default})")


def pair(text: str) -> tuple[float, float]:
    """``CM,DEG``: two numbers."""
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers 'CM,DEG', got {text!r}") from None
    return a, b


def size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT``."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    return w, h


def plan_var(text: str) -> tuple[str, object]:
    """``NAME=VALUE`` with VALUE read as a YAML scalar or list (``0.3``, ``[0.4, 0.2, 0]``, ``the red can``),
    within the plan files' bounds: an alias bomb, deep nesting or a huge number is a usage error."""
    from maple_agent.agent.plan import read_var
    from maple_agent.errors import PlanError
    from maple_agent.skills.registry import clip

    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {clip(text, 80)!r}")
    name = name.strip()
    try:
        return name, read_var(value, f"the value of {clip(name, 40)}")
    except PlanError as error:
        raise argparse.ArgumentTypeError(error.message) from None


def allowlist(text: str) -> frozenset[str]:
    """``--allow observe,detect_grasp``: tool names; ``reads_only`` stands for every tool that only reads."""
    import maple_agent.skills.toolbox  # noqa: F401  (registers every tool)
    from maple_agent.skills.registry import REGISTRY

    names: set[str] = set()
    for item in (t.strip() for t in text.split(",") if t.strip()):
        if item in ("reads_only", "read-only"):
            names |= {s.name for s in REGISTRY if s.annotations.reads_only}
        elif item in REGISTRY:
            names.add(item)
        else:
            raise argparse.ArgumentTypeError(
                f"no tool named {item!r}; tools: {', '.join(REGISTRY.names())}, or reads_only"
            )
    return frozenset(names)


def lazy(target: str):
    """A verb's handler, ``"module:function"``, imported only when the verb runs."""

    def handler(args: argparse.Namespace) -> int:
        import importlib

        module, _, name = target.partition(":")
        return getattr(importlib.import_module(module), name)(args)

    handler.target = target
    return handler
