"""Benchmark: language picks end to end, as the paper's robot trials.

Each episode builds a seeded scene, names one object with a referring expression from
the RefGraspNet grammar, and runs ``plans/pick_and_lift.yaml`` on the Toolbox:
perception (MapleGrasp), 6-DoF lifting, execution and the closed loop of retries — no
oracle anywhere in the agent's path. Only the judge reads ground truth: the named object
at least 10 cm above where it stood and touching both fingers when the plan ends.

Variants swap the plan's detection step: ``maplegrasp`` (``detect_grasp``; its retry
ladder without the ensemble rung), ``maplegrasp+ensemble`` (``ensemble_masks``, and the
ensemble rung as the ladder's fallback) and ``zero-shot`` (``zero_shot_grasp``: the
second mask source and geometric grasps, nothing learned; no ensemble rung), each with
the detection's fallbacks removed so that a method is measured alone; ``cascade`` runs the
plan as written (MapleGrasp, falling back to ensembling, then to the zero-shot grasp).

``maple-agent bench episodes --split seen --clutter cluttered --trials 20 --variant maplegrasp+ensemble --json``
``maple-agent bench episodes --compare --trials 10`` (every variant, split and clutter: the paper's table)
``maple-agent bench episodes --unseen-colours --variant cascade --trials 50`` (every query names its
target's colour with a word the network never read: "crimson", "teal"; ``--compare`` adds these rows)
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from maple_agent.agent.plan import Plan, load_plan, with_vars
from maple_agent.agent.runner import Runner
from maple_agent.data.absent import absent_query, nameable_types
from maple_agent.data.expressions import refer, with_unseen_colour_words
from maple_agent.errors import MapleAgentError, ToolInputError
from maple_agent.skills.commands import DEFAULT_PLAN
from maple_agent.skills.toolbox import Toolbox
from maple_agent.world.world import World

LIFT_SUCCESS = 0.10  # m the named object must rise
VARIANTS = ("maplegrasp", "maplegrasp+ensemble", "zero-shot", "cascade")
DETECT_TOOLS = {"maplegrasp": "detect_grasp", "maplegrasp+ensemble": "ensemble_masks", "zero-shot": "zero_shot_grasp"}
LABELS = {"maplegrasp": "MapleGrasp", "maplegrasp+ensemble": "MapleGrasp + ensembling",
          "zero-shot": "Zero-shot baseline",
          "cascade": "The plan as shipped (fallbacks)"}
ZERO_SHOT_MAX_K = 4
GOALS = {("seen", "single"): 0.98, ("seen", "cluttered"): 0.95, ("unseen", "cluttered"): 0.80,
         ("novel", "single"): 0.85}
UNSEEN_COLOUR_GOAL = 0.60  # every cell, with colour words the network never read
ABSENT_FALSE_PICK_GOAL = 0.05  # of trials whose referent is absent
CLUTTER_OBJECTS = (5, 10)


def _judge(world: World, target_index: int, start_z: float) -> tuple[bool, float]:
    """Ground truth, for the judge only: the target lifted and between both fingers."""
    state = world.ground_truth()[target_index]
    body = world.model.body(state.body).id
    rise = float(state.pose.position[2] - start_z)
    left, right = world.finger_contacts()
    return bool(rise >= LIFT_SUCCESS and body in left and body in right), rise


def plan_for(plan: Plan, variant: str) -> Plan:
    """The plan with its ``detect_grasp`` steps done by the variant's tool and no fallbacks,
    and the ensemble rung kept only where the variant ensembles (``cascade``: as written)."""
    if variant not in VARIANTS:
        raise ToolInputError(f"unknown variant {variant!r}; choose one of {', '.join(VARIANTS)}")
    if variant == "cascade":
        return plan

    def walk(node):
        if isinstance(node, list):
            return [walk(item) for item in node]
        if not isinstance(node, dict):
            return node
        node = {key: walk(value) for key, value in node.items()}
        if node.get("tool") in DETECT_TOOLS.values():
            node.pop("fallback", None)
            node["tool"] = DETECT_TOOLS[variant]
            if variant == "zero-shot" and isinstance(node.get("args", {}).get("k"), int):
                node["args"] = {**node["args"], "k": min(node["args"]["k"], ZERO_SHOT_MAX_K)}
        ladder = node.get("retry", {}).get("ladder") if isinstance(node.get("retry"), dict) else None
        if ladder is not None and variant != "maplegrasp+ensemble":
            node["retry"] = {**node["retry"], "ladder": [r for r in ladder if r != "ensemble"] or ["next_grasp"]}
        return node

    return load_plan(walk(plan.model_dump(mode="json", exclude_unset=True)))


def run_absent_episode(world: World, runner_factory, plan, seed: int, split: str, n_objects: int, planner=None) -> dict:
    """One episode whose instruction names something the scene lacks (``data.absent``): the
    agent should refuse; a false pick is any object lifted ``LIFT_SUCCESS`` when the plan ends."""
    rng = np.random.default_rng(seed + 104_729)
    world.reset(seed=seed, split=split, n_objects=n_objects)
    start = [float(o.pose.position[2]) for o in world.ground_truth()]
    query = absent_query(world.scene, rng, nameable_types(split))
    if query is None:
        return {"seed": seed, "skipped": "every description the grammar can say fits an object here"}
    started = time.perf_counter()
    try:
        summary = runner_factory().run(with_vars(plan, {"query": query}) if planner is None else planner(query))
        kind = summary.error["kind"] if summary.error else None
        outcome, episode_id = summary.outcome, summary.episode_id
    except MapleAgentError as error:  # the planner refused the instruction
        outcome, kind, episode_id = "refused", error.kind, None
    rise = max((float(o.pose.position[2]) - z for o, z in zip(world.ground_truth(), start)), default=0.0)
    return {"seed": seed, "episode_id": episode_id, "query": query, "n_objects": n_objects, "absent": True,
            "false_pick": bool(rise >= LIFT_SUCCESS), "outcome": outcome, "error_kind": kind, "rise_m": rise,
            "seconds": time.perf_counter() - started}


def run_episode(world: World, runner_factory, plan, seed: int, split: str, n_objects: int, planner=None,
                unseen_colours: bool = False) -> dict:
    """One episode; ``planner(instruction) -> Plan`` replaces ``plan`` (a planner instead of the plan file);
    ``unseen_colours``: the first object whose expression names a colour, said with a word the network never read."""
    rng = np.random.default_rng(seed + 104_729)
    world.reset(seed=seed, split=split, n_objects=n_objects)
    objects = world.ground_truth()
    order = rng.permutation(len(objects))
    expression = None
    for index in order:  # the first object the grammar can name uniquely
        found = refer(objects, objects[index].instance_id, rng, k=1)
        text = found[0].text if found else None
        if text is not None and unseen_colours:
            text = with_unseen_colour_words(text)
        if text is not None:
            target_index, expression = int(index), replace(found[0], text=text)
            break
    if expression is None:
        why = "names a colour" if unseen_colours else "is unique"
        return {"seed": seed, "skipped": f"no referring expression in this scene {why}"}
    start_z = float(objects[target_index].pose.position[2])
    started = time.perf_counter()
    try:
        chosen = with_vars(plan, {"query": expression.text}) if planner is None else planner(expression.text)
    except MapleAgentError as error:  # the planner refused the instruction: a failed episode
        return {"seed": seed, "target": objects[target_index].label, "query": expression.text, "band": expression.band,
                "n_objects": n_objects, "success": False, "first_attempt_success": False, "agent_says_success": False,
                "attempts": 0, "rise_m": 0.0, "error_kind": error.kind, "seconds": time.perf_counter() - started}
    summary = runner_factory().run(chosen)
    seconds = time.perf_counter() - started
    success, rise = _judge(world, target_index, start_z)
    pick = summary.blocks[-1] if summary.blocks else None
    attempts = pick.attempts if pick else 1  # perception failed before the grasp loop: one failed attempt
    return {
        "seed": seed,
        "episode_id": summary.episode_id,
        "target": objects[target_index].label,
        "query": expression.text,
        "band": expression.band,
        "n_objects": n_objects,
        "success": success,
        "first_attempt_success": bool(success and attempts == 1),
        "agent_says_success": summary.success,
        "attempts": attempts,
        "rise_m": rise,
        "error_kind": summary.error["kind"] if summary.error else None,
        "seconds": seconds,
    }


def run(
    split: str = "seen",
    clutter: str = "single",
    trials: int = 20,
    seed: int = 0,
    checkpoint: str | Path | None = None,
    out_dir: str | Path | None = "bench_out",
    log_dir: str | Path | None = None,
    robot: str | None = None,
    plan_path: str | Path = DEFAULT_PLAN,
    variant: str = "maplegrasp",
    planner=None,
    with_episodes: bool = False,
    unseen_colours: bool = False,
    absent: bool = False,
) -> dict:
    """Run ``trials`` episodes; returns the figures (and each episode with ``with_episodes``) and
    writes JSON and a Markdown table to ``out_dir``. ``planner(instruction) -> Plan`` replaces the plan file.
    ``absent``: every other trial names something its scene lacks (``trials`` of each kind)."""
    plan = plan_for(load_plan(plan_path), variant)
    world = World(robot)
    rng = np.random.default_rng(seed)
    shared: dict = {}

    def runner_factory() -> Runner:
        toolbox = Toolbox(world, log_dir=log_dir, checkpoint=checkpoint, detector=shared.get("detector"))
        shared["toolbox"] = toolbox
        return Runner(toolbox)

    episodes = []
    try:
        label = f"{variant} {split} {clutter}{' unseen colours' if unseen_colours else ''}{' absent' if absent else ''}"
        for k in tqdm(range(2 * trials if absent else trials), desc=label, unit="episode"):
            n_objects = 1 if clutter == "single" else int(rng.integers(CLUTTER_OBJECTS[0], CLUTTER_OBJECTS[1] + 1))
            if absent and k % 2:
                episode = run_absent_episode(world, runner_factory, plan, seed * 100_000 + trials + k, split, n_objects,
                                             planner)
            else:
                episode = run_episode(world, runner_factory, plan, seed * 100_000 + k // (1 + absent), split, n_objects,
                                      planner, unseen_colours)
            toolbox = shared.pop("toolbox", None)
            if toolbox is not None:
                toolbox.close()
                if toolbox.context._detector is not None:  # loaded once, shared by the next episodes
                    shared["detector"] = toolbox.context._detector
                shared["checkpoint"] = str(toolbox.checkpoint_path)
            episodes.append(episode)
    finally:
        world.close()
    absent_runs = [e for e in episodes if e.get("absent") and "skipped" not in e]
    run_ = [e for e in episodes if "skipped" not in e and not e.get("absent")]
    figures = {
        "benchmark": "episodes",
        "variant": variant,
        "split": split,
        "clutter": clutter,
        "colour_words": "unseen" if unseen_colours else "as generated",
        "trials": len(run_),
        "skipped": sum("skipped" in e for e in episodes),
        "seed": seed,
        "checkpoint": shared.get("checkpoint"),
        "checkpoint_sha256": getattr(shared.get("detector"), "sha256", None),
        "success_rate": _mean(e["success"] for e in run_),
        "success_rate_first_attempt": _mean(e["first_attempt_success"] for e in run_),
        "mean_attempts": _mean(e["attempts"] for e in run_),
        "sec_per_episode_median": float(np.median([e["seconds"] for e in run_])) if run_ else None,
        "agent_says_success_rate": _mean(e["agent_says_success"] for e in run_),
        "verify_false_positive_rate": _mean(e["agent_says_success"] and not e["success"] for e in run_),
        "goal_success_rate": GOALS.get((split, clutter)),
        "failures": _count(e["error_kind"] or ("wrong_object_or_dropped" if not e["success"] else None) for e in run_),
    }
    if absent:
        figures.update({"absent_trials": len(absent_runs),
                        "false_pick_rate": _mean(e["false_pick"] for e in absent_runs),
                        "absent_refused_rate": _mean(e["outcome"] == "refused" for e in absent_runs),
                        "absent_outcomes": _count(e["outcome"] for e in absent_runs),
                        "goal_false_pick_rate": ABSENT_FALSE_PICK_GOAL})
    if out_dir is not None:
        write_report(Path(out_dir), figures, episodes)
    return {**figures, "episodes": episodes} if with_episodes else figures


def _mean(values) -> float | None:
    values = [float(v) for v in values]
    return float(np.mean(values)) if values else None


def _count(kinds) -> dict[str, int]:
    counts: dict[str, int] = {}
    for kind in kinds:
        if kind is not None:
            counts[kind] = counts.get(kind, 0) + 1
    return counts


COLUMNS = (("seen", "single"), ("seen", "cluttered"), ("unseen", "single"), ("unseen", "cluttered"),
           ("novel", "single"))


def write_report(out: Path, figures: dict, episodes: list[dict]) -> None:
    """``episodes_<variant>_<split>_<clutter>.json`` for this run, and ``episodes.md`` and
    ``episodes.png`` over every run in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    unseen = figures.get("colour_words") == "unseen"
    suffix = ("_unseen-colours" if unseen else "") + ("_absent" if "absent_trials" in figures else "")
    name = f"episodes_{figures['variant']}_{figures['split']}_{figures['clutter']}{suffix}.json"
    (out / name).write_text(json.dumps({"figures": figures, "episodes": episodes}, indent=2) + "\n", encoding="utf-8")
    cells = {}
    for path in sorted(out.glob("episodes_*.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))["figures"]
        except (OSError, ValueError, KeyError):
            continue
        if "absent_trials" in data:  # its own figures; the table is of present referents
            continue
        unseen_words = data.get("colour_words") == "unseen"
        cells[(data.get("variant", "maplegrasp"), data["split"], data["clutter"], unseen_words)] = data
    (out / "episodes.md").write_text(markdown_table(cells), encoding="utf-8")
    plot(cells, out / "episodes.png")


def markdown_table(cells: dict) -> str:
    """Rows per variant (first attempt, with retries), columns seen / unseen × single / cluttered, and novel single."""

    def cell(key, field, percent=True):
        data = cells.get(key)
        if not data or data.get(field) is None:
            return "–"
        value = data[field]
        return f"{100 * value:.0f} %" if percent else f"{value:.2f}"

    header = "| Method | " + " | ".join(f"{s.capitalize()} {c}" for s, c in COLUMNS) + " |"
    lines = ["# Robot trials: language picks end to end (simulated Franka Panda)", ""]
    for unseen in (False, True):
        variants = [v for v in VARIANTS if any(k[0] == v and k[3] == unseen for k in cells)]
        if not variants:
            continue
        if unseen:
            lines += ["## Every query names its target's colour with a word the network never read", ""]
        lines += [header, "|---|" + "---|" * len(COLUMNS)]
        for v in variants:
            keys = [(v, s, c, unseen) for s, c in COLUMNS]
            trials = (str(cells[k]["trials"]) if k in cells else "–" for k in keys)
            lines += [
                f"| {LABELS[v]}, first attempt | " + " | ".join(cell(k, "success_rate_first_attempt") for k in keys)
                + " |",
                f"| {LABELS[v]} + closed-loop retries | " + " | ".join(cell(k, "success_rate") for k in keys) + " |",
                f"| {LABELS[v]}: mean attempts | " + " | ".join(cell(k, "mean_attempts", False) for k in keys) + " |",
                f"| {LABELS[v]}: trials | " + " | ".join(trials) + " |",
            ]
        goals = [UNSEEN_COLOUR_GOAL if unseen else GOALS.get(k) for k in COLUMNS]
        goal_cells = ("–" if g is None else f"≥ {100 * g:.0f} %" for g in goals)
        lines += ["| Goal (with retries) | " + " | ".join(goal_cells) + " |", ""]
    shas = sorted({d["checkpoint_sha256"][:12] for d in cells.values() if d.get("checkpoint_sha256")})
    lines.append(f"Checkpoint sha256: {', '.join(shas) or '?'}. Success is judged from the simulator's ground truth "
                 f"(the named object ≥ {LIFT_SUCCESS * 100:.0f} cm up, between both fingers); "
                 "the agent never reads it.")
    return "\n".join(lines) + "\n"


def plot(cells: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = [v for v in VARIANTS if any(k[0] == v and not k[3] for k in cells)]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    bar = 0.8 / max(len(variants), 1)
    for i, v in enumerate(variants):
        values = [cells.get((v, s, c, False), {}).get("success_rate") or 0.0 for s, c in COLUMNS]
        ax.bar(np.arange(len(COLUMNS)) + i * bar, values, width=bar, label=LABELS[v])
    ax.set_xticks(np.arange(len(COLUMNS)) + 0.4 - bar / 2, [f"{s} {c}" for s, c in COLUMNS])
    ax.set_ylabel("episode success (with retries)")
    ax.set_ylim(0, 1)
    if variants:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd(args: argparse.Namespace) -> int:
    common = dict(trials=args.trials, seed=args.seed, checkpoint=args.checkpoint, out_dir=args.out,
                  log_dir=args.log_dir,
                  robot=getattr(args, "robot", None))
    if args.compare:
        figures = [run(split=s, clutter=c, variant=v, unseen_colours=u, **common)
                   for u in (False, True) for v in VARIANTS for s, c in COLUMNS]
    else:
        figures = run(split=args.split, clutter=args.clutter, variant=args.variant, unseen_colours=args.unseen_colours,
                      absent=args.absent, **common)
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0
