"""Benchmark: the rule-based planner — how well it reads instructions, and whether ``do`` picks as well as a plan file.

1. **Parsing.** Instructions of the four kinds (pick, place, sequence, clear) are
   generated from seeded scenes: the objects are named by the RefGraspNet grammar
   (``maple_agent.data.expressions``: every band, relations included; in its first words,
   ``language.phrasing.GRAMMAR``, which the rule planner reads) and said in
   varied verb templates. An instruction counts as parsed when the planner's tasks equal
   the ones it was generated from, attribute for attribute. Goal: ≥ 0.95.
2. **Episodes.** The episode benchmark's episodes (``bench episodes``: same seeds, same
   scenes, same instruction, same judge) driven twice: by ``plans/pick_and_lift.yaml``
   with the instruction as its query, and by ``do`` (the rule planner's plan for the
   instruction). Goal: equal within noise.

``maple-agent bench planners --parse-n 600 --trials 10 --json``
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from maple_agent.agent.rules import ObjectPhrase, Task, parse_instruction, plan_instruction
from maple_agent.bench import episodes as episode_bench
from maple_agent.data.expressions import Description, refer
from maple_agent.errors import MapleAgentError
from maple_agent.language.phrasing import GRAMMAR, noun_phrase, say
from maple_agent.types import Pose
from maple_agent.world.scene import sample_scene
from maple_agent.world.world import ObjectState

PARSE_GOAL = 0.95
PLACE_TEMPLATES = ("Put the {a} on the {b}.", "Place the {a} onto the {b}.", "Set the {a} on top of the {b}.",
                   "Could you put the {a} on the {b}?", "Move the {a} onto the {b}.",
                   "Please stack the {a} on the {b}.")
SEQUENCE_TEMPLATES = ("Pick up the {a}, then the {b}.", "Grab the {a} and then the {b}.", "{sa} Then {sb}",
                      "Get the {a}, then pick up the {b}.")
CLEAR_TEMPLATES = ("Clear all the {np}.", "Remove every {one}.", "Clear away the {np}.", "Put away all the {np}.",
                   "Get rid of all the {np}.", "Clear the table of {np}.")
KINDS = ("pick", "place", "sequence", "clear")


def phrase_of(form: Description) -> ObjectPhrase:
    """What the grammar meant, in the planner's terms."""
    anchors = tuple(ObjectPhrase(noun=a.noun, colour=a.colour) for a in form.anchors)
    return ObjectPhrase(form.noun, form.colour, form.size, form.shape, form.relation, anchors)


def _plural(noun: str) -> str:
    return noun + ("es" if noun.endswith(("s", "x", "sh", "ch")) else "s")


def _objects(seed: int, rng: np.random.Generator) -> list[ObjectState]:
    """A seeded layout's objects as the grammar sees them (positions as placed; no physics needed)."""
    scene = sample_scene(seed, "all", int(rng.integers(3, 9)))
    return [ObjectState(i, f"object{i}", o.type_name, o.type.family, o.colour, o.size_label, o.dims,
                        Pose(np.array([o.x, o.y, o.dims[2] / 2]))) for i, o in enumerate(scene.objects, start=1)]


def phrasings(n: int, seed: int = 0) -> list[tuple[str, str, list[Task]]]:
    """``n`` generated instructions: (kind, text, the tasks it means)."""
    rng = np.random.default_rng(seed)
    found: list[tuple[str, str, list[Task]]] = []
    scene_seed = seed * 1_000_003
    while len(found) < n:
        scene_seed += 1
        objects = _objects(scene_seed, rng)
        named = [e for o in objects for e in refer(objects, o.instance_id, rng, k=1, phrasing=GRAMMAR)]
        if len(named) < 2:
            continue
        kind = KINDS[len(found) % len(KINDS)]
        a, b = (named[i] for i in rng.choice(len(named), 2, replace=False))
        pa, pb = phrase_of(a.form), phrase_of(b.form)
        if kind == "pick":
            found.append((kind, a.text, [Task("pick", pa)]))
        elif kind == "place":
            template = PLACE_TEMPLATES[rng.integers(len(PLACE_TEMPLATES))]
            text = template.format(a=noun_phrase(a.form, rng, GRAMMAR), b=noun_phrase(b.form, rng, GRAMMAR))
            found.append((kind, text, [Task("place", pa, pb)]))
        elif kind == "sequence":
            template = SEQUENCE_TEMPLATES[rng.integers(len(SEQUENCE_TEMPLATES))]
            text = template.format(a=noun_phrase(a.form, rng, GRAMMAR), b=noun_phrase(b.form, rng, GRAMMAR),
                                   sa=say(a.form, rng, GRAMMAR), sb=say(b.form, rng, GRAMMAR))
            found.append((kind, text, [Task("pick", pa), Task("pick", pb)]))
        else:
            target = objects[int(rng.integers(len(objects)))]
            noun = None if rng.random() < 0.4 else target.type_name
            head = noun or "object"
            template = CLEAR_TEMPLATES[rng.integers(len(CLEAR_TEMPLATES))]
            text = template.format(np=f"{target.colour} {_plural(head)}", one=f"{target.colour} {head}")
            found.append((kind, text, [Task("clear", ObjectPhrase(noun=noun, colour=target.colour))]))
    return found


def parse_accuracy(n: int = 600, seed: int = 0) -> dict:
    """The share of generated instructions parsed into exactly the tasks they mean, overall and by kind."""
    right: dict[str, list[bool]] = {k: [] for k in KINDS}
    misses = []
    for kind, text, expected in phrasings(n, seed):
        try:
            ok = parse_instruction(text) == expected
            why = None if ok else "parsed differently"
        except MapleAgentError as error:
            ok, why = False, error.message
        right[kind].append(ok)
        if not ok and len(misses) < 8:
            misses.append({"kind": kind, "instruction": text, "why": why})
    every = [v for values in right.values() for v in values]
    return {
        "n": len(every),
        "accuracy": float(np.mean(every)),
        "by_kind": {k: float(np.mean(v)) for k, v in right.items() if v},
        "goal": PARSE_GOAL,
        "misses": misses,
    }


def _interval(p: float, n: int) -> float:
    """Half-width of a 95 % normal interval on a success rate (for 'equal within noise')."""
    return 1.96 * math.sqrt(max(p * (1 - p), 1e-9) / n) if n else float("nan")


def _paired(by_plan: list[dict], by_do: list[dict]) -> dict[str, int]:
    """Episodes (same seed, same instruction) by outcome under each driver."""
    counts = {"both": 0, "plan_file_only": 0, "do_only": 0, "neither": 0}
    for a, b in zip(by_plan, by_do):
        if "skipped" in a or "skipped" in b:
            continue
        key = ("both" if a["success"] and b["success"] else "plan_file_only" if a["success"]
               else "do_only" if b["success"] else "neither")
        counts[key] += 1
    return counts


def run(parse_n: int = 600, trials: int = 10, split: str = "seen", clutter: str = "cluttered", seed: int = 0,
        checkpoint: str | Path | None = None, out_dir: str | Path | None = "bench_out") -> dict:
    """Both figures; writes ``planners.json`` to ``out_dir``."""
    figures: dict = {"benchmark": "planners", "parsing": parse_accuracy(parse_n, seed)}
    if trials > 0:
        common = dict(split=split, clutter=clutter, trials=trials, seed=seed, checkpoint=checkpoint, out_dir=None,
                      with_episodes=True)
        by_plan = episode_bench.run(**common)
        by_do = episode_bench.run(**common, planner=plan_instruction)
        keys = ("trials", "success_rate", "success_rate_first_attempt", "mean_attempts", "sec_per_episode_median",
                "failures")
        figures["episodes"] = {
            "split": split, "clutter": clutter, "seed": seed,
            "plan_file": {k: by_plan[k] for k in keys},
            "do": {k: by_do[k] for k in keys},
            "difference": (by_do["success_rate"] or 0.0) - (by_plan["success_rate"] or 0.0),
            "noise_95": _interval(by_plan["success_rate"] or 0.0, by_plan["trials"]),
            "paired": _paired(by_plan["episodes"], by_do["episodes"]),
        }
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "planners.json").write_text(json.dumps(figures, indent=2) + "\n", encoding="utf-8")
    return figures


def cmd(args: argparse.Namespace) -> int:
    figures = run(parse_n=args.parse_n, trials=args.trials, split=args.split, clutter=args.clutter, seed=args.seed,
                  checkpoint=args.checkpoint, out_dir=args.out)
    print(json.dumps(figures, indent=None if args.json else 2))
    return 0
