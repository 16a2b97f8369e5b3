"""The rule-based planner and the safety gates: instructions become the plans you expect, an
unreadable one is refused saying what was understood, targets outside the workspace are
refused before anything moves, allowlists hold, and a dry run leaves the world untouched."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import FakeRecorder

from maple_agent import cli
from maple_agent.agent.plan import DoStep, ForEachStep, Plan, ToolStep, load_plan
from maple_agent.agent.rules import ObjectPhrase, Task, parse_instruction, plan_instruction, plan_pick
from maple_agent.agent.runner import Runner, moved_objects, run_plan
from maple_agent.bench.planners import parse_accuracy
from maple_agent.errors import InstructionError, PlanError, ToolInputError
from maple_agent.skills.toolbox import Toolbox
from maple_agent.types import Grasp6D, Pose
from maple_agent.world.oracle import oracle_grasps

REPO = Path(__file__).resolve().parents[1]
DOWN = [0.0, 1.0, 0.0, 0.0]  # TCP z axis pointing at the table




def shape(steps: list) -> list:
    """A plan's steps as tool names, blocks and loops as nested lists."""
    out = []
    for step in steps:
        if isinstance(step, ToolStep):
            out.append(step.tool)
        elif isinstance(step, DoStep):
            out.append(shape(step.do))
        elif isinstance(step, ForEachStep):
            out.append({"for_each": shape(step.steps)})
        else:
            out.append("stop_if")
    return out


def tool_args(plan: Plan, tool: str) -> list[dict]:
    found = []

    def walk(steps):
        for step in steps:
            if isinstance(step, ToolStep) and step.tool == tool:
                found.append(step.args)
            for inner in ("do", "steps"):
                if isinstance(getattr(step, inner, None), list):
                    walk(getattr(step, inner))

    walk(plan.steps)
    return found


# -- instructions to plans ---------------------------------------------------------------------------
def test_each_kind_of_instruction_becomes_the_shipped_plans_shape():
    pick = plan_instruction("Pick up the red can.")
    assert shape(pick.steps) == shape(load_plan(REPO / "plans/pick_and_lift.yaml").steps)
    assert tool_args(pick, "ensemble_masks")[0]["query"] == "Pick up the red can."

    place = plan_instruction("put the red can on the blue plate")
    assert shape(place.steps) == shape(load_plan(REPO / "plans/pick_and_place.yaml").steps)
    assert tool_args(place, "segment_target")[0]["query"] == "Pick up the blue plate."
    assert tool_args(place, "place")[0]["mask_id"] == "${destination1.mask_id}"

    clear = plan_instruction("clear all the green blocks")
    assert shape(clear.steps) == shape(load_plan(REPO / "plans/clear_colour.yaml").steps)
    (loop,) = clear.steps
    assert loop.stop_on == ["not_found", "no_grasp"] and len(loop.for_each) == 6
    assert tool_args(clear, "detect_grasp")[0]["query"] == "Pick up the green block."


def test_a_sequence_sets_the_first_object_aside_and_it_refers_back():
    sequence = plan_instruction("pick up the ball, then the mug")
    lift = shape(load_plan(REPO / "plans/pick_and_lift.yaml").steps)
    assert shape(sequence.steps) == [*lift, "place", "move_home", *lift]
    assert [a["query"] for a in tool_args(sequence, "ensemble_masks")] == ["Pick up the ball.", "Pick up the mug."]
    assert tool_args(sequence, "place")[0]["position"][1] == pytest.approx(0.43)  # a drop zone beside the view

    assert parse_instruction("Pick up the ball, then put it on the plate.") == [
        Task("place", ObjectPhrase(noun="ball"), ObjectPhrase(noun="plate"))
    ]
    instruction = "Could you grab the small red can to the left of the blue box and then the golf ball?"
    assert parse_instruction(instruction) == [
        Task("pick", ObjectPhrase("can", "red", "small", relation="left_of", anchors=(ObjectPhrase("box", "blue"),))),
        Task("pick", ObjectPhrase("golf ball")),
    ]
    assert ([t.target.text for t in parse_instruction("get the ball, the mug and the red can")]
            == ["ball", "mug", "red can"])
    place = parse_instruction("put the can on the far left on top of the flat round thing")
    assert place == [Task("place", ObjectPhrase("can", relation="leftmost"), ObjectPhrase(shape="flat round"))]


@pytest.mark.parametrize(
    "instruction, understood, problem",
    [
        ("pick up the frobnicator", "verb 'pick up' (pick)",
         "'frobnicator' is not a colour, size, shape or object noun"),
        ("pick up the red blok", "colour 'red'", "did you mean 'block'"),
        ("put the red can", "object 'red can'", "does not say where to put it"),
        ("pick up the red cans", "colour 'red'", "plural"),
        ("dance a little", "understood nothing", "does not start with a verb"),
        ("pick up the ball, then the zebra", "step 2", "'zebra'"),
    ],
)
def test_an_unreadable_instruction_says_what_was_understood(instruction, understood, problem):
    with pytest.raises(InstructionError) as caught:
        plan_instruction(instruction)
    assert understood in caught.value.message and problem in caught.value.message
    assert caught.value.kind == "unparsed_instruction" and "put the red can on the blue plate" in caught.value.hint


def test_pick_takes_one_object_and_a_bare_phrase():
    assert tool_args(plan_pick("the yellow mug"), "ensemble_masks")[0]["query"] == "Pick up the yellow mug."
    with pytest.raises(InstructionError, match="pick takes one object"):
        plan_pick("put the red can on the blue plate")


def test_generated_phrasings_parse_at_the_goal():
    figures = parse_accuracy(n=80, seed=7)
    assert figures["n"] == 80 and set(figures["by_kind"]) == {"pick", "place", "sequence", "clear"}
    assert figures["accuracy"] >= figures["goal"] == 0.95, figures["misses"]


def test_cli_print_plan_moves_nothing_and_a_bad_instruction_exits_2(tmp_path, capsys):
    assert cli.main(["do", "put the red can on the blue plate", "--print-plan", "--seed", "3",
                     "--log-dir", str(tmp_path)]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert load_plan(printed).scene.seed == 3 and not list(tmp_path.iterdir())
    assert cli.main(["pick", "the flibbertigibbet", "--log-dir", str(tmp_path)]) == 2
    error = json.loads(capsys.readouterr().err)["error"]
    assert error["kind"] == "unparsed_instruction" and "flibbertigibbet" in error["message"]


# -- gates -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "position, quat, why",
    [
        ([0.50, 0.0, 0.78], DOWN, "z 0.780 not in 0.00..0.70"),   # above the box
        ([0.05, 0.0, 0.10], DOWN, "x 0.050 not in 0.15..0.85"),   # behind the workspace, by the base
        ([0.50, 0.0, 0.10], [1.0, 0.0, 0.0, 0.0], "deg from straight down"),  # approaching from below
    ],
)
def test_a_target_outside_the_workspace_is_refused_before_anything_moves(world, position, quat, why):
    world.reset(seed=2, split="seen", n_objects=2)
    recorder = FakeRecorder()
    toolbox = Toolbox(world, recorder=recorder)
    grasp_id = toolbox.add_grasp(Grasp6D(Pose(np.array(position), np.array(quat)), width=0.04))
    before = world.sim_state()

    result = toolbox.call("execute_grasp", {"grasp_id": grasp_id})

    assert result["error"]["kind"] == "outside_workspace" and why in result["error"]["message"]
    np.testing.assert_array_equal(world.sim_state(), before)  # not one tick
    (logged,) = recorder.of("tool_result")
    assert logged[2]["error"]["kind"] == "outside_workspace"


def test_an_allowlist_refuses_other_tools_and_plans_that_need_them(world):
    world.reset(seed=2, split="seen", n_objects=2)
    recorder = FakeRecorder()
    toolbox = Toolbox(world, recorder=recorder, allow=["observe", "detect_grasp"])
    assert [t["name"] for t in toolbox.tools()] == ["observe", "detect_grasp"]
    before = world.sim_state()
    refused = toolbox.call("move_home", {})
    assert refused["error"]["kind"] == "not_allowed" and "observe" in refused["error"]["message"]
    assert recorder.of("tool_result")[0][1] == "move_home"  # logged like every call
    with pytest.raises(PlanError,
                       match="not on the allowlist: ensemble_masks, execute_grasp, lift, move_home, open_gripper, "
                             "verify_grasp, zero_shot_grasp$"):
        Runner(toolbox).run(plan_pick("the red can"))
    np.testing.assert_array_equal(world.sim_state(), before)
    with pytest.raises(ToolInputError, match="unknown tools teleport"):
        Toolbox(world, recorder=FakeRecorder(), allow=["observe", "teleport"])


def test_arguments_sent_as_json_strings_are_parsed(world):
    world.reset(seed=2, split="seen", n_objects=2)
    toolbox = Toolbox(world, recorder=FakeRecorder())
    assert toolbox.call("observe", json.dumps(json.dumps({"cameras": ["overhead"]})))["ok"]  # encoded twice
    assert toolbox.call("observe", {"cameras": '["overhead"]'})["ok"]  # one field as JSON text
    assert toolbox.call("open_gripper", {"width_m": "0.05"})["ok"]
    bad = toolbox.call("open_gripper", {"width_m": "wide"})
    assert bad["error"]["kind"] == "invalid_input" and "width_m" in bad["error"]["message"]


# -- dry runs ------------------------------------------------------------------------------------------------
def test_a_dry_run_moves_a_copy_of_the_world_and_reports_what_would_move(world):
    """The rule planner's pick, on a fork, with ground-truth grasps from the test: the copy's
    object is lifted, the world's is where it was."""
    world.reset(seed=10, split="seen", n_objects=4)
    before = world.sim_state()
    plan = plan_pick("the orange can")
    copy = world.fork()
    np.testing.assert_array_equal(copy.sim_state(), before)
    toolbox = Toolbox(copy, recorder=FakeRecorder())
    observed = toolbox.call("observe", {})
    target = next(o for o in copy.ground_truth() if o.label == "orange can")
    grasp = next(g for g in oracle_grasps(target) if toolbox.motions.reachable(g))
    given = {"obs1": observed,
             "target1": {"query": "the orange can",
                         "grasps": [{"grasp_id": toolbox.add_grasp(grasp, observed["observation_id"])}]}}
    steps = [s for s in plan.steps if getattr(s, "save_as", None) not in given]

    summary = Runner(toolbox).run(plan.model_copy(update={"steps": steps}), given=given)

    assert summary.success, summary.error
    (moved,) = moved_objects(world, copy)
    assert moved["object"] == "orange can" and moved["to"][2] - moved["from"][2] > 0.15
    np.testing.assert_array_equal(world.sim_state(), before)
    copy.close()


def test_run_plan_dry_run_leaves_the_world_untouched(world):
    world.reset(seed=4, split="seen", n_objects=2)
    before = world.sim_state()
    plan = {"name": "wave", "steps": [{"tool": "lift", "args": {"height_m": 0.1}}, {"tool": "move_home"}]}
    summary = run_plan(plan, world=world, log_dir=None, dry_run=True)
    assert summary.success and [s.tool for s in summary.steps] == ["lift", "move_home"]
    assert summary.dry_run == {"moved": []}
    np.testing.assert_array_equal(world.sim_state(), before)
