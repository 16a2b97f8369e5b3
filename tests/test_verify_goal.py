"""Success means the instruction's goal: what the hand holds is what the query named.

Real simulator and renders, no mocks. Grasps come from the ground-truth oracle so that a
pick of the right object and a deliberate pick of the wrong one are certain; the check
itself reads only what the camera saw (the pixels that vanished from the table between the
grasp's observation and a fresh look). The scene is seed 3's: a blue pyramid, a purple
carton, a purple box and a black tin.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from maple_agent import cli
from maple_agent.agent.runner import GoalCheck, Runner, judge, kind_lineage
from maple_agent.errors import GraspFailed, WrongObject
from maple_agent.skills.store import MaskRecord
from maple_agent.skills.toolbox import Toolbox
from maple_agent.world.oracle import oracle_grasps

QUERY = "Pick up the black tin."


@pytest.fixture
def scene(world):
    world.reset(seed=3, split="seen", n_objects=4)
    return world


def _detection(toolbox: Toolbox, world, label: str, query: str, observation_id: str) -> str:
    """A grasp on ``label`` whose mask (the object's, from the segmentation render) carries ``query``:
    what a detection that segmented ``label`` for ``query`` would have stored."""
    obj = next(o for o in world.ground_truth() if o.label == label)
    view = toolbox.store.view(observation_id, "overhead")
    mask = (view.instance_ids == obj.instance_id).astype(np.float32)
    mask_id = toolbox.store.put_mask(MaskRecord(observation_id, "overhead", mask, 1.0, query, source="test"))
    others = [o for o in world.ground_truth() if o.instance_id != obj.instance_id]
    grasp = next(g for g in oracle_grasps(obj, neighbours=others) if toolbox.motions.reachable(g))
    return toolbox.add_grasp(grasp, observation_id, mask_id, source="test")


def _state(world, label: str):
    return next(o for o in world.ground_truth() if o.label == label)


def _held(world, label: str) -> bool:  # the judge: ground truth, for the test only
    body = world.model.body(_state(world, label).body).id
    left, right = world.finger_contacts()
    return body in left and body in right


def test_a_right_pick_verifies_and_matches_the_query(scene):
    toolbox = Toolbox(scene, log_dir=None, episode_id="right")
    observed = toolbox.observe()
    grasp_id = _detection(toolbox, scene, "black tin", QUERY, observed.observation_id)
    assert toolbox.call("execute_grasp", {"grasp_id": grasp_id})["ok"]
    assert toolbox.call("lift", {"height_m": 0.2})["ok"]

    verdict = toolbox.call("verify_grasp", {"grasp_id": grasp_id})

    assert verdict["ok"] and verdict["held"], verdict
    referent = verdict["referent"]
    assert referent["matches"] is True and referent["query"] == QUERY and referent["confidence"] > 0.5
    assert "black" in referent["saw"] and "colour black" in referent["checked"]
    assert verdict["look"]["taken_pixels"] > 100
    assert _held(scene, "black tin")


def test_a_wrong_object_fails_verify_and_the_ladder_puts_it_back_before_the_next_attempt(scene):
    toolbox = Toolbox(scene, log_dir=None, episode_id="wrong")
    observed = toolbox.observe()
    # perception that segmented the purple carton for "the black tin", and the right grasp next
    wrong = _detection(toolbox, scene, "purple carton", QUERY, observed.observation_id)
    right = _detection(toolbox, scene, "black tin", QUERY, observed.observation_id)
    carton_before = _state(scene, "purple carton").pose.position.copy()

    direct = toolbox.call("execute_grasp", {"grasp_id": wrong}), toolbox.call("lift", {"height_m": 0.2})
    assert all(r["ok"] for r in direct) and _held(scene, "purple carton")
    failed = toolbox.call("verify_grasp", {"grasp_id": wrong})
    assert failed["error"]["kind"] == "wrong_object", failed
    assert "purple" in failed["error"]["message"] and "black tin" in failed["error"]["message"]
    assert failed["error"]["details"]["asked"] == QUERY and "purple" in failed["error"]["details"]["held"]
    report = toolbox.call("verify_grasp", {"grasp_id": wrong, "require_held": False})
    assert report["ok"] and not report["held"] and report["referent"]["matches"] is False
    assert "purple" in report["referent"]["saw"] and report["referent"]["reasons"]
    put = toolbox.call("put_back", {})
    assert put["ok"] and put["put_down"] and put["placed"]["verified"], put
    assert np.linalg.norm(_state(scene, "purple carton").pose.position - carton_before) < 0.02  # where it stood
    assert toolbox.call("move_home", {})["ok"]

    plan = {"name": "pick_checked", "steps": [{"do": [
        {"tool": "execute_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}},
        {"tool": "lift", "args": {"height_m": 0.2}},
        {"tool": "verify_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}},
    ], "retry": {"max_attempts": 2, "ladder": ["next_grasp"]}}]}
    given = {"detect": {"query": QUERY, "grasps": [{"grasp_id": wrong}, {"grasp_id": right}]}}
    summary = Runner(toolbox).run(plan, given=given)

    (retry,) = summary.retries
    assert retry.kind == "wrong_object" and retry.tool == "verify_grasp" and retry.rung == "next_grasp"
    second = [s.tool for s in summary.steps if s.attempt == 2]
    assert second == ["put_back", "open_gripper", "move_home", "execute_grasp", "lift", "verify_grasp"]
    assert np.linalg.norm(_state(scene, "purple carton").pose.position - carton_before) < 0.02
    assert summary.success and summary.outcome == "success" and summary.goal_verified is True, summary.reason
    assert "black" in summary.reason and [c.tool for c in summary.goal_checks] == ["verify_grasp"]
    assert _held(scene, "black tin") and not _held(scene, "purple carton")


def test_kinds_and_outcomes():
    assert issubclass(WrongObject, GraspFailed) and kind_lineage("wrong_object") == {"wrong_object", "grasp_failed"}
    verified = GoalCheck(step=3, tool="verify_grasp", verified=True, what="holds a black tin-like object")
    assert judge(None, [verified]) == ("success", True, "holds a black tin-like object")
    assert judge({"kind": "not_found", "message": "nothing matches 'the red can'"}, [])[0:2] == ("refused", False)
    assert judge({"kind": "not_found", "message": "x"}, [])[2].startswith("not found — ")
    assert judge({"kind": "wrong_object", "message": "x"}, [verified])[0] == "failed"
    assert judge(None, [verified.model_copy(update={"verified": False})])[0] == "failed"
    assert judge(None, [])[0:2] == ("success", None)  # a plan that checks no goal
    assert judge(None, [], require_goal=True)[0] == "failed"


ZERO_SHOT_PICK = {
    "name": "zero_shot_pick",
    "scene": {"split": "seen", "seed": 3, "n_objects": 4},
    "vars": {"query": QUERY},
    "steps": [
        {"tool": "observe", "save_as": "obs"},
        {"tool": "zero_shot_grasp", "args": {"query": "${vars.query}", "observation_id": "${obs.observation_id}"},
         "save_as": "detect"},
        {"do": [{"tool": "execute_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}},
                {"tool": "lift", "args": {"height_m": 0.2}},
                {"tool": "verify_grasp", "args": {"grasp_id": "${detect.grasps[0].grasp_id}"}}],
         "retry": {"max_attempts": 2, "ladder": ["next_grasp"]}},
    ],
}


def _cli(capsys, *argv) -> tuple[int, dict]:
    code = cli.main(list(argv))
    return code, json.loads(capsys.readouterr().out)


def test_the_cli_exit_code_and_word_follow_the_goal(tmp_path, capsys):
    plan = tmp_path / "pick.yaml"
    plan.write_text(yaml.safe_dump(ZERO_SHOT_PICK, sort_keys=False))
    logs = str(tmp_path / "logs")

    code, data = _cli(capsys, "run", str(plan), "--json", "--log-dir", logs)
    assert (code == 0 and data["outcome"] == "success" and data["success"]
            and data["goal_verified"] is True), data["reason"]

    # the case: no red can on the table; whatever is picked must not be reported as success
    code, data = _cli(capsys, "run", str(plan), "--json", "--log-dir", logs, "--var", "query=the red can")
    assert (data["outcome"] in ("failed", "refused") and not data["success"]
            and code == {"failed": 1, "refused": 3}[data["outcome"]])
    assert data["error"]["kind"] in ("wrong_object", "not_found", "no_grasp"), data["error"]

    code = cli.main(["run", str(plan), "--log-dir", logs, "--allow", "observe,zero_shot_grasp"])
    printed = capsys.readouterr().out
    assert code == 3 and printed.startswith("REFUSED: not allowed — ")
