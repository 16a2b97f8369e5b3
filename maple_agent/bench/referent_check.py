"""Calibration of ``verify_grasp``'s referent check: right picks and deliberately wrong ones.

Each seeded scene of the *seen* split (nothing else: the thresholds are set here) names one
object with the RefGraspNet grammar, as the robot-trial bench does, then picks twice from
the same state with ground-truth (oracle) grasps, so that only the check is measured:

* the **right pick**: the named object's grasp, its mask from the segmentation render, the
  query attached; a "mismatch" here is a *false mismatch*;
* the **wrong pick**: another object's grasp and mask under the same query (perception
  that segmented the wrong thing); a "match" here is a *missed mismatch*. Wrong picks are
  split by what the query's checkable words say about the object taken: its colour
  differs from the one named, its type is not one the noun can mean, or neither (same
  colour and type, told apart only by size or a relation, which no check after the pick
  can see).

A pick that does not hold what it grasped (judged by ground truth) is left out.
Every verify result's measured numbers are kept (``--out``), so thresholds can be swept
offline without simulating again.

``maple-agent bench referent-check --scenes 100 --seed 0`` (rows and rates in bench_out/referent_check.json)
"""

from __future__ import annotations

import numpy as np

from maple_agent.data.expressions import DENOTATIONS, refer
from maple_agent.skills.store import MaskRecord
from maple_agent.skills.toolbox import Toolbox
from maple_agent.world.oracle import oracle_grasps
from maple_agent.world.scene import TYPES
from maple_agent.world.world import World

SPLIT = "seen"  # calibration reads seen-type scenes only
OBJECTS = (2, 6)


def _holds(world: World, obj) -> bool:
    body = world.model.body(obj.body).id
    left, right = world.finger_contacts()
    return body in left and body in right


def _pick(world: World, state: np.ndarray, obj, query: str, episode: str) -> dict | None:
    """Restore ``state``, pick ``obj`` with its oracle grasp under ``query``, and verify."""
    world.restore_state(state)
    with Toolbox(world, log_dir=None, episode_id=episode) as toolbox:
        observed = toolbox.observe()
        view = toolbox.store.view(observed.observation_id, "overhead")
        mask = (view.instance_ids == obj.instance_id).astype(np.float32)
        mask_id = toolbox.store.put_mask(MaskRecord(observed.observation_id, "overhead", mask, 1.0, query,
                                                    source="oracle"))
        others = [o for o in world.ground_truth() if o.instance_id != obj.instance_id]
        grasp = next((g for g in oracle_grasps(obj, neighbours=others) if toolbox.motions.reachable(g)), None)
        if grasp is None:
            return None
        grasp_id = toolbox.add_grasp(grasp, observed.observation_id, mask_id, source="oracle")
        if (not toolbox.call("execute_grasp", {"grasp_id": grasp_id})["ok"]
                or not toolbox.call("lift", {"height_m": 0.2})["ok"]):
            return None
        if not _holds(world, obj):
            return None
        result = toolbox.call("verify_grasp", {"grasp_id": grasp_id, "require_held": False})
    return result if result["ok"] else None


def _differs(form, target, taken) -> str:
    """What the query's checkable words say about the object taken."""
    if form.colour is not None and taken.colour != form.colour:
        return "colour"
    if form.noun is not None and taken.type_name not in DENOTATIONS[form.noun]:
        return "noun"
    if form.shape is not None and not set(form.shape.split()) <= set(TYPES[taken.type_name].shape.split()):
        return "noun"  # a shape word: the same kind of check
    return "neither"


def collect(scenes: int = 100, seed: int = 0, robot: str | None = None) -> list[dict]:
    world = World(robot)
    rng = np.random.default_rng(seed)
    rows = []
    try:
        for k in range(scenes):
            scene_seed = seed * 100_000 + k
            world.reset(seed=scene_seed, split=SPLIT, n_objects=int(rng.integers(OBJECTS[0], OBJECTS[1] + 1)))
            objects = world.ground_truth()
            expression = None
            for index in rng.permutation(len(objects)):
                found = refer(objects, objects[index].instance_id, rng, k=1)
                if found:
                    expression, target = found[0], objects[index]
                    break
            if expression is None:
                continue
            state = world.sim_state()
            others = [o for o in objects if o.instance_id != target.instance_id]
            wrong = others[int(rng.integers(len(others)))] if others else None
            for kind, obj in (("right", target), ("wrong", wrong)):
                if obj is None:
                    continue
                result = _pick(world, state, obj, expression.text, f"ref{scene_seed}{kind}")
                if result is None:
                    rows.append({"seed": scene_seed, "kind": kind, "skipped": "the oracle pick did not hold"})
                    continue
                referent = result["referent"]
                rows.append({
                    "seed": scene_seed, "kind": kind, "query": expression.text, "band": expression.band,
                    "target": target.label, "taken": obj.label,
                    "differs": None if kind == "right" else _differs(expression.form, target, obj),
                    "matches": referent["matches"], "saw": referent["saw"], "checked": referent["checked"],
                    "reasons": referent["reasons"], "skipped": referent["skipped"], "measured": referent["measured"],
                    "target_gone": result["look"]["target_gone"],
                })
    finally:
        world.close()
    return rows


def rates(rows: list[dict]) -> dict:
    """False-mismatch rate on right picks, missed-mismatch rates on wrong ones (by what differs)."""
    right = [r for r in rows if r["kind"] == "right" and r.get("query")]
    wrong = [r for r in rows if r["kind"] == "wrong" and r.get("query")]

    def share(items, test) -> dict:
        n = len(items)
        k = sum(1 for r in items if test(r))
        return {"n": n, "count": k, "rate": round(k / n, 4) if n else None}

    return {
        "split": SPLIT,
        "right_picks": len(right),
        "wrong_picks": len(wrong),
        "skipped_picks": sum(1 for r in rows if "query" not in r),
        "false_mismatch": share(right, lambda r: r["matches"] is False),
        "right_unchecked": share(right, lambda r: r["matches"] is None),
        "missed_mismatch": {
            what: share([r for r in wrong if r["differs"] == what], lambda r: r["matches"] is not False)
            for what in ("colour", "noun", "neither")
        },
        "missed_mismatch_checkable": share([r for r in wrong if r["differs"] != "neither"],
                                           lambda r: r["matches"] is not False),
    }
