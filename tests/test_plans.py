"""Plan files: checked whole before anything moves, run with closed-loop retries, loops as data.

Picks that must succeed take their grasp candidates from the test (ground-truth grasps,
one of them displaced) through ``Runner.run(given=...)``, so they do not depend on how
well the probe checkpoint is trained; the shipped plans also run as they are, with
perception, to a typed and logged outcome.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import FakeRecorder

from maple_agent import cli
from maple_agent.agent.plan import (
    Plan,
    check_plan,
    load_plan,
    lookup,
    plan_json_schema,
    resolve,
    validate_plan_document,
    with_vars,
)
from maple_agent.agent.runner import Runner, run_plan
from maple_agent.errors import PlanError, PlanReferenceError
from maple_agent.skills.toolbox import Toolbox
from maple_agent.world.oracle import oracle_grasps

REPO = Path(__file__).resolve().parents[1]
PLANS = sorted((REPO / "plans").glob("*.yaml"))





# -- the plan format ------------------------------------------------------------------------------
@pytest.mark.parametrize("path", PLANS, ids=lambda p: p.stem)
def test_shipped_plans_load_check_and_match_the_plan_schema(path):
    document = yaml.safe_load(path.read_text())
    validate_plan_document(document)
    check_plan(load_plan(path))


def test_the_three_plans_are_shipped():
    assert {p.stem for p in PLANS} >= {"pick_and_lift", "pick_and_place", "clear_colour"}
    assert plan_json_schema()["title"] == "maple-agent plan"


def test_references_are_paths_not_code():
    scope = {"detect": {"grasps": [{"grasp_id": "grasp-a-1", "score": 0.5}], "query": "the can"}, "vars": {"h": 0.1}}
    assert resolve("${detect.grasps[0].grasp_id}", scope) == "grasp-a-1"
    assert resolve({"h": "${vars.h}", "x": ["${detect.grasps[-1].score}"]}, scope) == {"h": 0.1, "x": [0.5]}
    assert resolve("pick ${detect.query} at ${vars.h} m, $${literal}", scope) == "pick the can at 0.1 m, ${literal}"
    for bad in ("${detect.grasps[3].grasp_id}", "${detect.nope}", "${nothing}", "${__import__('os').system('x')}",
                "${detect.grasps[0:1]}", "x ${detect.grasps}"):
        with pytest.raises(PlanReferenceError):
            resolve(bad, scope)
    assert isinstance(lookup(scope, "detect.grasps"), list)


def test_yaml_with_code_tags_is_refused(tmp_path):
    evil = tmp_path / "evil.yaml"
    evil.write_text("name: evil\nsteps: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(PlanError, match="not valid YAML"):
        load_plan(evil)


BAD_PLANS = {
    "unsaved name": [{"tool": "observe"},
                     {"tool": "detect_grasp", "args": {"query": "the can", "observation_id": "${obs.observation_id}"}}],
    "typo in a field": [{"tool": "observe", "save_as": "obs"},
                        {"tool": "detect_grasp", "args": {"query": "x", "observation_id": "${obs.observation_idd}"}}],
    "field of the wrong tool": [{"tool": "observe", "save_as": "obs"},
                                {"tool": "execute_grasp", "args": {"grasp_id": "${obs.grasps[0].grasp_id}"}}],
    "used before saved": [{"tool": "execute_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}},
                          {"tool": "detect_grasp", "args": {"query": "the can"}, "save_as": "detect"}],
    "unknown tool": [{"tool": "teleport"}],
    "bad literal": [{"tool": "lift", "args": {"height_m": 5}}],
    "bad var": [{"tool": "lift", "args": {"height_m": "${vars.too_high}"}}],
    "missing var": [{"tool": "lift", "args": {"height_m": "${vars.nope}"}}],
    "stop_if outside a loop": [{"stop_if": {"value": 1, "lt": 2}}],
    "loop var outside a loop": [{"tool": "lift", "args": {"height_m": "${loop.item}"}}],
    "extra field": [{"tool": "lift", "args": {}, "retry": {"max_attempts": 2, "foo": 1}}],
    "two step kinds": [{"tool": "lift", "do": [{"tool": "lift"}]}],
    "unknown fallback tool": [{"tool": "observe", "fallback": [{"tool": "teleport"}]}],
    "bad fallback argument": [{"tool": "observe", "save_as": "obs"},
                              {"tool": "detect_grasp", "args": {"query": "x"},
                               "fallback": [{"tool": "zero_shot_grasp", "args": {"k": 99}}]}],
    "code as a reference": [{"tool": "observe", "save_as": "obs"},
                            {"tool": "lift", "args": {"height_m": "${obs.__class__}"}}],
}


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_a_bad_plan_is_refused_before_anything_moves(world, case):
    q0, t0 = world.arm_q(), world.time
    plan = {"name": case.replace(" ", "_"), "vars": {"too_high": 3.0},
            "steps": [{"tool": "open_gripper"}, *BAD_PLANS[case], {"tool": "move_home"}]}
    with pytest.raises(PlanError) as refused:
        run_plan(plan, world=world, log_dir=None)
    assert refused.value.kind == "invalid_plan"
    toolbox = Toolbox(world, log_dir=None)
    with pytest.raises(PlanError):
        Runner(toolbox).run(plan)
    assert toolbox.history == []
    assert world.time == t0 and np.array_equal(world.arm_q(), q0), "the robot moved before the plan was refused"


def test_cli_run_refuses_a_bad_plan_and_an_unknown_var(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"name": "bad", "steps": [{"tool": "lift", "args": {"height_m": "${detect.x}"}}]}))
    assert cli.main(["run", str(bad), "--log-dir", str(tmp_path)]) == 2
    assert json.loads(capsys.readouterr().err)["error"]["kind"] == "invalid_plan"
    assert cli.main(["run", str(REPO / "plans/pick_and_lift.yaml"), "--var", "colour=red"]) == 2
    assert "has no var colour" in json.loads(capsys.readouterr().err)["error"]["message"]


# -- loops ----------------------------------------------------------------------------------------------
def test_loops_end_at_stop_if_at_a_stop_on_error_or_after_their_items(world):
    toolbox = Toolbox(world, log_dir=None, recorder=FakeRecorder(), episode_id="loops")
    plan = {
        "name": "loops",
        "vars": {"zones": [[0.4, 0.3, 0.0], [0.5, 0.3, 0.0], [0.6, 0.3, 0.0]]},
        "steps": [
            {"for_each": "${vars.zones}", "steps": [
                {"tool": "observe", "save_as": "look"},
                {"stop_if": {"value": "${loop.index}", "ge": 1}},
            ]},
            {"repeat": 5, "stop_on": ["unknown_handle"], "steps": [
                {"tool": "verify_grasp", "args": {"grasp_id": "grasp-elsewhere-${loop.index}"}},
            ]},
            {"for_each": [1, 2], "steps": [{"tool": "observe", "args": {"cameras": ["overhead"]}}]},
        ],
    }
    summary = Runner(toolbox).run(plan)
    assert summary.success, summary.error
    assert [s.tool for s in summary.steps] == ["observe", "observe", "verify_grasp", "observe", "observe"]
    assert summary.saved["look"]["observation_id"] == f"obs-loops-{toolbox.store.token}-2"
    logs = toolbox.recorder.logs("info")
    assert any("stop_if holds" in m for m in logs) and any("loop ends after 0 iterations" in m for m in logs)
    assert any("loop ran all 2 iterations" in m for m in logs)


# -- the closed loop, green: grasps from the test, one of them displaced ------------------------------
def _scene_grasps(toolbox: Toolbox, label: str, observation_id: str):
    """Test-only grasp source: a ground-truth grasp of the target, and one displaced onto a neighbour."""
    world = toolbox.world
    objects = world.ground_truth()
    target = next(o for o in objects if o.label == label)
    neighbour = max((o for o in objects if o is not target),
                    key=lambda o: np.linalg.norm(o.pose.position - target.pose.position))
    reach = lambda obj: next(g for g in oracle_grasps(obj) if toolbox.motions.reachable(g))  # noqa: E731
    view = toolbox.store.view(observation_id, "overhead")
    mask_id = toolbox.add_mask(observation_id, (view.instance_ids == target.instance_id).astype(np.float32))
    displaced = toolbox.add_grasp(reach(neighbour), observation_id, mask_id, source="test")
    good = toolbox.add_grasp(reach(target), observation_id, mask_id, source="test")
    return target, mask_id, [{"grasp_id": displaced}, {"grasp_id": good}]


def _without_detection(plan: Plan) -> Plan:
    """The plan's own steps after its observe and detect_grasp steps (the test provides those results)."""
    steps = [s for s in plan.steps if getattr(s, "save_as", None) not in ("obs", "detect")]
    return plan.model_copy(update={"steps": steps})


def test_pick_and_lift_retries_a_displaced_grasp_and_holds_the_target(world):
    plan = load_plan(REPO / "plans/pick_and_lift.yaml")
    world.reset(seed=plan.scene.seed, split=plan.scene.split, n_objects=plan.scene.n_objects)
    recorder = FakeRecorder()
    toolbox = Toolbox(world, recorder=recorder, episode_id="green")
    observed = toolbox.call("observe", {})
    target, mask_id, grasps = _scene_grasps(toolbox, "orange can", observed["observation_id"])
    start_z = target.pose.position[2]
    given = {"obs": observed, "detect": {"query": plan.vars["query"], "mask_id": mask_id, "grasps": grasps}}

    summary = Runner(toolbox).run(_without_detection(plan), given=given)

    assert summary.success, summary.error
    assert summary.attempts == 2 and not summary.first_attempt_success
    (retry,) = summary.retries
    assert retry.tool == "verify_grasp" and retry.kind == "grasp_failed" and retry.rung == "next_grasp"
    assert "still stands where it was" in retry.message
    second = [s for s in summary.steps if s.attempt == 2]
    # the neighbour the displaced grasp took is put back where it stood, not dropped from the lift
    assert [s.tool for s in second] == ["put_back", "open_gripper", "move_home", "execute_grasp", "lift",
                                        "verify_grasp"]
    assert all(s.parent == retry.step for s in second)
    assert summary.outcome == "success" and summary.goal_verified is True
    executed = [args[2]["grasp_id"] for args in recorder.of("tool_call") if args[1] == "execute_grasp"]
    assert executed == [grasps[0]["grasp_id"], grasps[1]["grasp_id"]]
    assert any("attempt 1/4 failed" in m and "grasp_failed" in m for m in recorder.logs("warning"))
    assert any("next-ranked grasp" in m for m in recorder.logs("info"))
    now = world.ground_truth()[target.instance_id - 1]  # the judge (ground truth, test only)
    body = world.model.body(target.body).id
    left, right = world.finger_contacts()
    assert now.pose.position[2] - start_z > 0.15 and body in left and body in right


def test_pick_and_place_puts_the_object_on_the_destination(world):
    plan = load_plan(REPO / "plans/pick_and_place.yaml")
    world.reset(seed=plan.scene.seed, split=plan.scene.split, n_objects=plan.scene.n_objects)
    toolbox = Toolbox(world, log_dir=None, episode_id="place")
    observed = toolbox.call("observe", {})
    target, mask_id, grasps = _scene_grasps(toolbox, "black tin", observed["observation_id"])
    box = next(o for o in world.ground_truth() if o.label == "purple box")
    view = toolbox.store.view(observed["observation_id"], "overhead")
    destination = toolbox.add_mask(observed["observation_id"],
                                   (view.instance_ids == box.instance_id).astype(np.float32))
    given = {"obs": observed, "detect": {"query": plan.vars["query"], "mask_id": mask_id, "grasps": grasps[1:]},
             "destination": {"mask_id": destination}}
    steps = [s for s in plan.steps if getattr(s, "save_as", None) not in ("obs", "detect", "destination")]

    summary = Runner(toolbox).run(plan.model_copy(update={"steps": steps}), given=given)

    assert summary.success, summary.error
    assert [s.tool for s in summary.steps] == ["execute_grasp", "lift", "verify_grasp", "place", "move_home"]
    tin = world.ground_truth()[target.instance_id - 1]
    box_now = world.ground_truth()[box.instance_id - 1]
    assert np.linalg.norm(tin.pose.position[:2] - box_now.pose.position[:2]) < 0.04
    assert tin.pose.position[2] > box.dims[2] * 0.8  # it stands on the box, not beside it


def test_retries_skip_unavailable_rungs_and_give_up_after_max_attempts(world):
    world.reset(seed=10, split="seen", n_objects=4)
    recorder = FakeRecorder()
    toolbox = Toolbox(world, recorder=recorder, episode_id="giveup")
    observed = toolbox.call("observe", {})
    target = next(o for o in world.ground_truth() if o.label == "orange can")
    good = next(g for g in oracle_grasps(target) if toolbox.motions.reachable(g))
    from maple_agent.types import Grasp6D, Pose

    air = toolbox.add_grasp(Grasp6D(Pose(good.pose.position + [0, 0, 0.12], good.pose.quat), good.width),
                            observed["observation_id"])
    plan = {"name": "give_up",
            "steps": [{"do": [{"tool": "execute_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}}],
                                          "retry": {"max_attempts": 2, "ladder": ["ensemble", "next_grasp"]}}]}
    summary = Runner(toolbox).run(plan, given={"detect": {"grasps": [{"grasp_id": air}]}})

    assert not summary.success and summary.error["kind"] == "grasp_failed" and summary.attempts == 2
    assert [r.rung for r in summary.retries] == ["repeat", None]
    infos = recorder.logs("info")
    assert any("skipping rung ensemble: 'detect' has no query to ensemble" in m for m in infos)
    assert any("skipping rung next_grasp: no more ranked grasps" in m for m in infos)
    assert any("giving up" in m for m in recorder.logs("error"))
    not_retried = Runner(toolbox).run({"name": "once", "vars": {"h": 0.05}, "steps": [
        {"tool": "verify_grasp", "args": {"grasp_id": "grasp-giveup-999"}, "retry": {"max_attempts": 3}}]})
    assert not not_retried.success and not_retried.attempts == 1 and not_retried.error["kind"] == "unknown_handle"


def test_a_failed_step_falls_back_in_order_and_saves_what_worked(world):
    world.reset(seed=10, split="seen", n_objects=4)
    recorder = FakeRecorder()
    toolbox = Toolbox(world, recorder=recorder, episode_id="fallback")
    plan = {"name": "fallback", "steps": [
        {"tool": "observe", "save_as": "obs"},
        {"tool": "detect_grasp", "args": {"query": "the orange can", "observation_id": "obs-fallback-99"},
         "save_as": "detect",
         "fallback_on": ["unknown_handle"],
         "fallback": [{"tool": "ensemble_masks",
                       "args": {"query": "the orange can", "observation_id": "obs-fallback-98"}},
                      {"tool": "zero_shot_grasp",
                       "args": {"query": "the orange can", "observation_id": "${obs.observation_id}"}}]},
        {"tool": "verify_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}}]}
    summary = Runner(toolbox).run(plan)

    calls = [(c.name, c.ok, c.parent) for c in toolbox.history]
    assert calls[:4] == [("observe", True, None), ("detect_grasp", False, None), ("ensemble_masks", False, 2),
                         ("zero_shot_grasp", True, 3)]
    assert summary.saved["detect"]["grasps"], "the zero-shot grasps are saved as detect"
    assert calls[4][0] == "verify_grasp"  # the plan went on with what the fallback found
    assert sum("falling back to" in m for m in recorder.logs("warning")) == 2
    refused = Runner(Toolbox(world, log_dir=None)).run({"name": "no_fallback_kind", "steps": [
        {"tool": "detect_grasp", "args": {"query": "the can", "observation_id": "obs-x-1"},
         "fallback": [{"tool": "zero_shot_grasp", "args": {"query": "the can"}}]}]})
    assert refused.error["kind"] == "unknown_handle"  # not a fallback kind: no fallback ran


# -- the shipped plans as they are, with perception ----------------------------------------------
TYPED_OUTCOMES = {"grasp_failed", "wrong_object", "collision", "timeout", "unreachable", "no_grasp", "not_found",
                  "invalid_state",
                  "invalid_input"}


@pytest.mark.parametrize("name", ["pick_and_lift", "pick_and_place", "clear_colour"])
def test_shipped_plans_run_to_a_typed_logged_outcome(name, checkpoint_path, world):
    recorder = FakeRecorder()
    summary = run_plan(REPO / f"plans/{name}.yaml", world=world, seed=load_plan(REPO / f"plans/{name}.yaml").scene.seed,
                       recorder=recorder, checkpoint=checkpoint_path)
    assert summary.success or summary.error is None or summary.error["kind"] in TYPED_OUTCOMES, summary.error
    assert summary.success == (summary.outcome == "success") and (summary.error is None or not summary.success)
    calls, results = recorder.of("tool_call"), recorder.of("tool_result")
    assert len(calls) == len(results) == len(summary.steps) > 0
    assert [c[0] for c in calls] == [r[0] for r in results] == [s.step for s in summary.steps]
    outcome = "succeeded" if summary.success else "failed"
    assert any(f"plan {name!r} {outcome}" in m for m in recorder.logs())
    assert recorder.events[-1][0] == "close"
    json.dumps(summary.to_dict(), allow_nan=False)


def test_cli_run_prints_a_summary(tmp_path, checkpoint_path, capsys):
    code = cli.main(["run", str(REPO / "plans/pick_and_lift.yaml"), "--seed", "4", "--json",
                          "--log-dir", str(tmp_path), "--checkpoint", str(checkpoint_path),
                          "--var", "query=I need the carton."])
    summary = json.loads(capsys.readouterr().out)
    assert code == {"success": 0, "failed": 1, "refused": 3}[summary["outcome"]] and summary["success"] == (code == 0)
    assert summary["seed"] == 4 and summary["plan"] == "pick_and_lift"
    assert summary["steps"][0]["tool"] == "observe"
    assert with_vars(load_plan(REPO / "plans/pick_and_lift.yaml"), {"query": "x"}).vars["query"] == "x"
