"""The typed tools: schemas, validation, handles, typed errors, the recorder hooks, the closed loop's judge.

Perception tests use the shipped MapleGrasp checkpoint when it exists, else the probe
checkpoint of a short training run; its answers are poor, so tests that need a pick to
succeed feed a ground-truth grasp through ``Toolbox.add_grasp`` (the test stands in for a
grasp source; the oracle is never a tool).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from conftest import FakeRecorder
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maple_agent import cli
from maple_agent.control.motions import Motions
from maple_agent.episode.reader import read_episode
from maple_agent.episode.recorder import EpisodeRecorder
from maple_agent.errors import MapleAgentError, ToolInputError
from maple_agent.skills.registry import (
    REGISTRY,
    Registry,
    ToolInput,
    ToolOutput,
    contains_ref,
    skill,
)
from maple_agent.skills.store import HANDLE_PATTERNS, HandleStore
from maple_agent.skills.toolbox import (
    Toolbox,
    ToolError,
    anthropic_tools,
    check_tools,
    export_tools,
    openai_tools,
)
from maple_agent.types import Grasp6D, Pose
from maple_agent.world.oracle import oracle_grasps
from maple_agent.world.world import World

REPO = Path(__file__).resolve().parents[1]
HANDLE_PREFIXES = {"^obs-": "obs", "^mask-": "mask", "^grasp-": "grasp"}


# -- fixtures ------------------------------------------------------------------------------------




# -- schemas -----------------------------------------------------------------------------------
def test_every_tool_has_a_ref_free_schema_that_validates_its_own_examples():
    assert len(REGISTRY) >= 11
    for tool in REGISTRY:
        for schema in (tool.input_schema, tool.output_schema, tool.result_schema):
            jsonschema.Draft202012Validator.check_schema(schema)
            assert not contains_ref(schema), tool.name
        assert tool.input_schema["type"] == "object" and tool.input_schema["additionalProperties"] is False
        assert tool.examples, f"{tool.name} has no examples"
        for example in tool.examples:
            jsonschema.validate(example, tool.input_schema)
            tool.parse(example)  # pydantic agrees with the schema
            tool.parse(json.dumps(example))  # and a JSON string is parsed, not refused


def test_every_numeric_field_is_bounded():
    """So 'huge numbers' are refused by the schema the caller sees."""

    def walk(node, where):
        if isinstance(node, dict):
            if node.get("type") in ("number", "integer"):
                assert "maximum" in node or "exclusiveMaximum" in node, where
            for key, value in node.items():
                walk(value, f"{where}.{key}")
        elif isinstance(node, list):
            for value in node:
                walk(value, where)

    for tool in REGISTRY:
        walk(tool.input_schema["properties"], tool.name)


def test_annotations_say_what_a_tool_may_do():
    moving = {t.name for t in REGISTRY if t.annotations.moves_robot}
    assert moving == {"execute_grasp", "lift", "place", "put_back", "open_gripper", "move_home"}
    for tool in REGISTRY:
        assert not (tool.annotations.reads_only and tool.annotations.moves_robot)
    assert REGISTRY.get("ensemble_masks").available and REGISTRY.get("zero_shot_grasp").available


def test_llm_formats_and_tools_dir_are_up_to_date(tmp_path):
    for entry in openai_tools():
        assert entry["type"] == "function" and entry["function"]["parameters"]["type"] == "object"
        assert "$schema" not in entry["function"]["parameters"]
    for entry in anthropic_tools():
        assert set(entry) == {"name", "description", "input_schema"}
        # Anthropic refuses these on top
        assert not any(k in entry["input_schema"] for k in ("anyOf", "oneOf", "allOf"))
    assert check_tools(REPO / "tools") == [], "run `maple-agent tools export` and commit tools/"
    assert cli.main(["tools", "export", "--check", "--out", str(REPO / "tools")]) == 0

    out = tmp_path / "tools"
    assert cli.main(["tools", "export", "--out", str(out)]) == 0
    (out / "lift.json").write_text("{}\n")
    (out / "teleport.json").write_text("{}\n")
    (out / "observe.json").unlink()
    assert set(check_tools(out)) == {"lift.json (differs)", "teleport.json (no such tool)", "observe.json (missing)"}
    assert cli.main(["tools", "export", "--check", "--out", str(out)]) == 1
    export_tools(out)
    assert check_tools(out) == [] and not (out / "teleport.json").exists()


# -- validation and typed errors -------------------------------------------------------------------
def test_registry_turns_every_failure_into_a_typed_result():
    private = Registry()

    class In(ToolInput):
        value: int = 0

    class Out(ToolOutput):
        value: float

    @skill(In, Out, "Raise whatever the value asks for.", reads_only=True, registry=private)
    def boom(ctx, args):
        if args.value == 1:
            raise ZeroDivisionError("bad luck")
        if args.value == 2:
            raise ToolInputError("field 'value': two is not allowed")
        if args.value == 3:
            return Out(value=math.nan)  # a NaN in an output is a bug, not a result
        return Out(value=args.value)

    tool = private.get("boom")
    assert tool.run(None, {"value": 5}) == {"ok": True, "value": 5.0}
    internal = tool.run(None, {"value": 1})["error"]
    assert internal["kind"] == "internal" and "ZeroDivisionError" in internal["message"]
    assert tool.run(None, {"value": 2})["error"]["kind"] == "invalid_input"
    assert tool.run(None, {"value": 3})["error"]["kind"] == "internal"
    assert "value" in tool.run(None, '{"value": "five"}')["error"]["message"]
    assert tool.run(None, "{not json")["error"]["kind"] == "invalid_input"
    with pytest.raises(MapleAgentError) as unknown:
        private.get("nope")
    assert unknown.value.kind == "unknown_tool"
    with pytest.raises(ValueError):
        skill(In, Out, "two\nlines", registry=private)(lambda ctx, args: None)


def test_episode_ids_cannot_escape_the_log_folder(world):
    for bad in ("../x", "a/b", "", "x" * 65, "ep 1", "..", "é"):
        with pytest.raises(ToolInputError):
            Toolbox(world, log_dir=None, episode_id=bad)


def _handle_kind(prop: dict) -> str | None:
    for option in [prop, *prop.get("anyOf", [])]:
        for prefix, kind in HANDLE_PREFIXES.items():
            if option.get("pattern", "").startswith(prefix):
                return kind
    return None


def _numeric_paths(prop: dict) -> list[tuple]:
    paths = []
    for option in [prop, *prop.get("anyOf", [])]:
        if option.get("type") in ("number", "integer"):
            paths.append(())
        if option.get("type") == "array" and option.get("items", {}).get("type") in ("number", "integer"):
            paths.append((0,))
    return paths


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**6), 10**6) | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


# Hostile values, built once: each is past a bound of the registry (digits, depth, size, JSON types).
DEEP = json.loads("[" * 900 + "]" * 900)
LOOP: dict = {}
LOOP["again"] = LOOP
HOSTILE_VALUES = [10**4400, -(10**4500), DEEP, LOOP, "x" * 200_000, {"k" * 200_000: 1}, {1: 2}, b"\xff", {1, 2},
                  object(),
                  list(range(20_000))]
HOSTILE_TEXTS = ["[" * 100_000 + "]" * 100_000, '{"k": ' + "[" * 5000 + "]" * 5000 + "}",
                 '{"height_m": 1' + "0" * 4400 + "}",
                 '{"k": ' + "9" * 4500 + "}", '{"position": [1e400, 0, 0]}', "\ufeff{}",
                 '{"query": "' + "q" * 200_000 + '"}']
HOSTILE_RAW = [*HOSTILE_TEXTS, b"\xff\xfe{", "\ud800".encode("utf-8", "surrogatepass"), LOOP, DEEP, 10**4400, object()]
HOSTILE_NAMES = [10**4400, None, ["lift"], "x" * 100_000, "teleport", "LIFT", "lift\x00", ""]
# Handles issued before the fixture's world.reset(): stale in the scene the calls meet.
STALE: dict[str, str] = {}  # kind -> a handle of the fuzz's first scene (filled once it is issued)


@st.composite
def bad_calls(draw):
    """(tool name, raw args): wrong types, missing/extra fields, huge numbers, NaN, unknown or stale handles,
    non-objects, and hostile values past the registry's bounds (4400-digit ints, 900-deep lists, 200 kB strings)."""
    if draw(st.integers(0, 19)) == 0:
        return draw(st.sampled_from(HOSTILE_NAMES)), draw(st.sampled_from([{}, None, "{}"]))
    tool = draw(st.sampled_from(list(REGISTRY)))
    props = tool.input_schema["properties"]
    required = tool.input_schema.get("required", [])
    args = dict(draw(st.sampled_from(tool.examples)))
    numeric = [(name, path) for name, prop in props.items() for path in _numeric_paths(prop)]
    handles = [name for name, prop in props.items() if _handle_kind(prop)]
    kinds = ["extra", "not_object", "hostile_field", "hostile_raw"] + (["wrong_type"] if props else [])
    kinds += ["missing"] if required else []
    kinds += ["huge", "nan"] if numeric else []
    kinds += ["unknown_handle", "stale_handle"] if handles else []
    mutation = draw(st.sampled_from(kinds))
    if mutation == "extra":
        args[draw(st.text(min_size=1, max_size=10).filter(lambda k: k not in props))] = draw(JSON_VALUES)
    elif mutation == "wrong_type":
        name = draw(st.sampled_from(sorted(props)))
        validator = jsonschema.Draft202012Validator(props[name])
        args[name] = draw(JSON_VALUES.filter(lambda v: not validator.is_valid(v)))
    elif mutation == "missing":
        args.pop(draw(st.sampled_from(required)), None)
    elif mutation in ("huge", "nan"):
        name, path = draw(st.sampled_from(numeric))
        huge = st.sampled_from([1e308, -1e308, 10**40, math.inf, -math.inf, 1e12])
        value = draw(huge) if mutation == "huge" else math.nan
        if path:
            args[name] = [value, 0.1, 0.0]
        else:
            args[name] = value
    elif mutation == "unknown_handle":
        name = draw(st.sampled_from(handles))
        kind = _handle_kind(props[name])
        episode = draw(st.from_regex(r"\A[A-Za-z0-9_-]{1,12}\Z"))
        args[name] = f"{kind}-{episode}-{draw(st.integers(1, 10**6))}"
    elif mutation == "stale_handle":
        name = draw(st.sampled_from(handles))
        args[name] = STALE[_handle_kind(props[name])]
    elif mutation == "hostile_field":
        args[draw(st.sampled_from(sorted(props) or ["extra"]))] = draw(st.sampled_from(HOSTILE_VALUES))
        return tool.name, args  # most of these cannot even be printed, let alone sent as JSON
    elif mutation == "hostile_raw":
        return tool.name, draw(st.sampled_from(HOSTILE_RAW))
    elif mutation == "not_object":
        text = st.sampled_from(["[1, 2]", "null", "{oops", "3", '"text"'])
        return tool.name, draw(st.lists(JSON_VALUES, max_size=3) | st.integers() | text)
    if draw(st.booleans()):
        return tool.name, json.dumps(args)  # as an LLM might send it (NaN becomes the literal NaN)
    return tool.name, args


FUZZ_CALLS = 10_000


def test_ten_thousand_hostile_calls_are_typed_logged_and_move_nothing(world, tmp_path):
    """Seeded adversarial calls across every tool, logged by the real recorder: no call raises, none
    succeeds, every one has its call and result record in the MCAP log, and the robot never moves."""
    world.reset(seed=10, split="seen", n_objects=4)
    toolbox = Toolbox(world, log_dir=None, recorder=EpisodeRecorder(tmp_path / "fuzz.mcap", {"episode_id": "fuzz"}),
                      checkpoint="/nonexistent.pt", episode_id="fuzz")
    observation_id = toolbox.observe(cameras=["overhead"]).observation_id
    toolbox.add_mask(observation_id, np.ones(world.observe(("overhead",)).view("overhead").depth.shape))
    toolbox.add_grasp(Grasp6D(Pose(np.array([0.5, 0.0, 0.1])), 0.04), observation_id)
    STALE.update({kind: handle for kind in ("obs", "mask", "grasp") for handle in toolbox.store.handles(kind)})
    assert len(STALE) == 3 and len(toolbox.store) == 3
    world.reset(seed=10, split="seen", n_objects=4)  # every handle above is now of an earlier scene
    q0, t0, first = world.arm_q(), world.time, toolbox.last_step + 1
    kinds: dict[str, int] = {}

    @settings(max_examples=FUZZ_CALLS, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(bad_calls())
    def check(call):
        name, args = call
        result = toolbox.call(name, args)
        assert result["ok"] is False, (name, args, result)
        error = result["error"]
        assert set(error) == {"kind", "message", "hint"} and error["message"]
        assert error["kind"] in ("invalid_input", "unknown_handle", "unknown_tool"), (name, error)
        assert len(json.dumps(result, allow_nan=False)) < 2000, "an error echoed its input"
        kinds[error["kind"]] = kinds.get(error["kind"], 0) + 1

    check()
    assert world.time == t0 and np.array_equal(world.arm_q(), q0), "bad input moved the robot"
    stale = toolbox.call("verify_grasp", {"grasp_id": STALE["grasp"]})["error"]
    assert stale["kind"] == "unknown_handle" and "stale" in stale["message"]
    assert toolbox.call("observe", {"cameras": ["overhead"]})["ok"]  # and the world is still usable
    toolbox.close()
    steps = {s.step: s for s in read_episode(tmp_path / "fuzz.mcap").steps}
    calls = range(first, toolbox.last_step + 1)
    assert sum(kinds.values()) >= FUZZ_CALLS, kinds
    assert kinds["unknown_handle"] > FUZZ_CALLS // 20 and kinds["unknown_tool"] >= len(HOSTILE_NAMES), kinds
    assert [n for n in calls if n not in steps or steps[n].result is None] == [], "calls missing from the log"


def test_the_reported_attacks_come_back_typed_with_their_call_records(world, tmp_path):
    toolbox = Toolbox(world, log_dir=None, recorder=EpisodeRecorder(tmp_path / "a.mcap", {"episode_id": "attacks"}),
                      checkpoint="/nonexistent.pt", episode_id="attacks")
    attacks = [("lift", {"height_m": 10**4400}), ("lift", '{"height_m": 1' + "0" * 4400 + "}"),
               ("detect_grasp", {"query": "the can", "k": 10**4500}), ("lift", "[" * 100_000 + "]" * 100_000),
               ("observe", {"cameras": DEEP}), ("detect_grasp", {"query": "q" * 10_000_000})]
    for name, args in attacks:
        error = toolbox.call(name, args)["error"]
        assert error["kind"] == "invalid_input" and len(error["message"]) < 700, (name, error)
    toolbox.close()
    steps = read_episode(tmp_path / "a.mcap").steps
    assert [s.tool for s in steps] == [name for name, _ in attacks] and all(s.ok is False for s in steps)
    assert all(len(json.dumps(s.args)) < 5000 for s in steps), "a 10 MB query went into the log whole"


def test_handles_do_not_outlive_a_reset_of_the_world(world):
    world.reset(seed=10, split="seen", n_objects=4)
    toolbox = Toolbox(world, log_dir=None, episode_id="reset")
    observation_id = toolbox.observe(cameras=["overhead"]).observation_id
    grasp_id = toolbox.add_grasp(Grasp6D(Pose(np.array([0.5, 0.0, 0.1])), 0.04), observation_id)
    world.reset(seed=11, split="seen", n_objects=4)
    t0 = world.time
    for name, args in [("execute_grasp", {"grasp_id": grasp_id}),
                       ("detect_grasp", {"query": "the can", "observation_id": observation_id})]:
        error = toolbox.call(name, args)["error"]
        assert error["kind"] == "unknown_handle" and "stale" in error["message"] and "observe again" in error["hint"]
    assert world.time == t0, "a grasp of the previous scene moved the arm"
    fresh = toolbox.observe(cameras=["overhead"]).observation_id
    assert fresh != observation_id and toolbox.store.observation(fresh)


def test_a_quaternion_too_large_to_normalise_is_refused():
    with pytest.raises(ToolInputError, match="too large"):
        Pose(np.zeros(3), np.array([1e200, 0.0, 0.0, 0.0]))
    assert np.allclose(Pose(np.zeros(3), np.array([1e150, 0.0, 0.0, 0.0])).quat, [1, 0, 0, 0])


def test_two_toolboxes_of_one_episode_id_never_share_a_handle(world):
    """Two servers (or a restart) given one episode id: each handle names its own toolbox, and one
    toolbox's handle is a typed error in the other, never the other's observation."""
    first, second = (Toolbox(world, log_dir=None, episode_id="same") for _ in range(2))
    issued = {box: [box.observe(cameras=["overhead"]).observation_id for _ in range(2)] for box in (first, second)}
    issued[first].append(first.add_grasp(Grasp6D(Pose(np.array([0.5, 0.0, 0.1])), 0.04), issued[first][0]))
    issued[second].append(second.add_grasp(Grasp6D(Pose(np.array([0.5, 0.0, 0.1])), 0.04), issued[second][0]))
    assert not set(issued[first]) & set(issued[second])
    for box, other in [(first, second), (second, first)]:
        for handle in issued[box]:
            assert re.fullmatch(HANDLE_PATTERNS[handle.split("-", 1)[0]], handle)  # the format the schemas promise
        error = other.call("verify_grasp", {"grasp_id": issued[box][2]})["error"]
        assert (error["kind"] == "unknown_handle" and "another toolbox" in error["message"]
                and "observe again" in error["hint"])
        error = other.call("detect_grasp", {"query": "the can", "observation_id": issued[box][0]})["error"]
        assert error["kind"] == "unknown_handle"
    assert len({HandleStore("same").token for _ in range(5000)}) == 5000  # never reused in a process
    long_id = Toolbox(world, log_dir=None, episode_id="e" * 64).observe(cameras=["overhead"]).observation_id
    assert re.fullmatch(HANDLE_PATTERNS["obs"], long_id)


def test_handles_are_checked_by_kind_and_episode(world):
    toolbox = Toolbox(world, log_dir=None, episode_id="handles")
    observed = toolbox.call("observe", '{"cameras": ["overhead"]}')
    obs = observed["observation_id"]
    assert observed["ok"] and re.fullmatch(r"obs-handles-[0-9a-f]{6}-1", obs)
    other = Toolbox(world, log_dir=None, episode_id="other")
    foreign = other.call("verify_grasp", {"grasp_id": obs.replace("obs-", "grasp-")})["error"]
    assert foreign["kind"] == "unknown_handle" and "another episode" in foreign["message"]
    lift = {"observation_id": obs, "u": 10, "v": 10, "theta_deg": 0, "width_px": 10}
    never = toolbox.call("grasp_6dof", {**lift, "mask_id": obs.replace("obs-", "mask-")[:-1] + "7"})["error"]
    assert never["kind"] == "unknown_handle" and "never issued" in never["message"]
    wrong_kind = toolbox.call("grasp_6dof", {**lift, "mask_id": obs})["error"]
    assert wrong_kind["kind"] == "invalid_input" and "mask_id" in wrong_kind["message"]  # the schema's pattern
    with pytest.raises(MapleAgentError, match="obs handle where a mask handle"):
        toolbox.store.mask(obs)  # and the store, for Python callers
    assert toolbox.call("place", {"position": [0.4, 0.1, 0.0]})["error"]["kind"] == "invalid_state"
    assert (toolbox.call("place", {"position": [0.4, 0.1, 0.0], "on_query": "the box"})["error"]["kind"]
            == "invalid_input")
    assert (toolbox.call("execute_grasp", {"grasp_id": obs.replace("obs-", "grasp-")[:-1] + "99"})["error"]["kind"]
            == "unknown_handle")
    with pytest.raises(ToolError) as raised:
        toolbox.lift(height_m=3.0)
    assert raised.value.kind == "invalid_input" and "height_m" in raised.value.message


def test_typed_methods_return_output_models(world):
    toolbox = Toolbox(world, log_dir=None, episode_id="typed")
    observed = toolbox.observe(cameras=["overhead", "wrist"])
    assert type(observed).__name__ == "ObserveOutput" and observed.cameras == ["overhead", "wrist"]
    import inspect

    signature = inspect.signature(Toolbox.detect_grasp)
    assert {"query", "observation_id", "k"} <= set(signature.parameters)
    assert signature.parameters["query"].default is inspect.Parameter.empty
    assert [t["name"] for t in toolbox.tools()] == REGISTRY.names()


def test_cli_skill_prints_a_typed_error(capsys):
    assert cli.main(["skill", "lift", "--args", '{"height_m": 9}', "--objects", "1"]) == 1
    result = json.loads(capsys.readouterr().out)
    assert result["error"]["kind"] == "invalid_input" and "height_m" in result["error"]["message"]
    assert cli.main(["skill", "teleport", "--objects", "1"]) == 1
    assert json.loads(capsys.readouterr().out)["error"]["kind"] == "unknown_tool"


# -- perception tools and the recorder ------------------------------------------------------------------
def test_every_call_and_result_reaches_the_recorder(world, checkpoint_path):
    recorder = FakeRecorder()
    world.reset(seed=10, split="seen", n_objects=4)
    toolbox = Toolbox(world, checkpoint=checkpoint_path, recorder=recorder, episode_id="rec")
    observed = toolbox.call("observe", {})
    detected = toolbox.call("detect_grasp",
                            {"query": "Pick up the orange can.", "observation_id": observed["observation_id"]})
    assert detected["ok"] or detected["error"]["kind"] in ("no_grasp", "not_found")
    toolbox.call("lift", '{"height_m": "high"}')  # a JSON string is logged as the object it parses to
    toolbox.call("open_gripper", {"width_m": 0.06})  # a motion: joint states while it runs
    toolbox.close()

    calls, results = recorder.of("tool_call"), recorder.of("tool_result")
    assert [c[0] for c in calls] == [r[0] for r in results] == [1, 2, 3, 4]
    assert [c[1] for c in calls] == ["observe", "detect_grasp", "lift", "open_gripper"]
    for call, (_, _, result, duration, result_schema) in zip(calls, results):
        step, name, args, attempt, parent, schema, annotations = call
        assert attempt == 1 and parent is None and duration >= 0
        jsonschema.validate(args, {"type": "object"})
        jsonschema.validate(result, result_schema)  # every result matches the schema it is logged with
        assert schema == REGISTRY.get(name).input_schema and annotations == REGISTRY.get(name).annotations.to_dict()
    assert results[2][2]["error"]["kind"] == "invalid_input" and calls[2][2] == {"height_m": "high"}
    assert [o[0] for o in recorder.of("observation")] == [observed["observation_id"]]
    if detected["ok"]:
        mask_id, camera, mask, quality, grasps, query, observation_id = recorder.of("perception")[0]
        assert (query, observation_id) == ("Pick up the orange can.", observed["observation_id"])  # the mask's own
        assert mask_id == detected["mask_id"] and mask.shape == (240, 320) and quality.shape == mask.shape
        assert [g["grasp_id"] for g in grasps["grasps_6d"]] == [g["grasp_id"] for g in detected["grasps"]]
        assert grasps["ranked_2d"] and all(toolbox.store.grasp(g["grasp_id"]) for g in detected["grasps"])
        ranks = [(not g["reachable"], g["rank"]) for g in detected["grasps"]]
        assert ranks == sorted(ranks)
    states = recorder.of("robot_state")
    assert len(states) >= 2 and states[-1][0] > states[0][0]
    sim_time, joints, frames, sim_state = states[0]
    position, quat = frames["tcp"]  # (position, quat_wxyz), as World.snapshot gives them
    assert len(joints) == 9 and position.shape == (3,) and quat.shape == (4,) and sim_state.ndim == 1
    assert any("lift failed" in message for level, message in recorder.of("log") if level == "warning")
    assert recorder.events[-1] == ("close", ())


# -- verify_grasp: judged from what a robot senses -------------------------------------------------------
def _target_and_neighbour(world: World, motions: Motions, label: str):
    objects = world.ground_truth()
    target = next(o for o in objects if o.label == label)
    others = sorted((o for o in objects if o is not target),
                    key=lambda o: -np.linalg.norm(o.pose.position - target.pose.position))
    reach = lambda obj: next(g for g in oracle_grasps(obj) if motions.reachable(g))  # noqa: E731
    return target, reach(target), others[0], reach(others[0])


def _held(world: World, obj) -> bool:
    body = world.model.body(obj.body).id
    left, right = world.finger_contacts()
    return body in left and body in right


def test_verify_grasp_catches_a_grasp_displaced_onto_a_neighbour(world):
    world.reset(seed=10, split="seen", n_objects=4)
    toolbox = Toolbox(world, log_dir=None, episode_id="verify")
    observed = toolbox.observe()
    view = toolbox.store.view(observed.observation_id, "overhead")
    target, good, neighbour, wrong = _target_and_neighbour(world, toolbox.motions, "orange can")
    mask_id = toolbox.add_mask(observed.observation_id, (view.instance_ids == target.instance_id).astype(np.float32))
    displaced = toolbox.add_grasp(wrong, observed.observation_id, mask_id)  # perturbed onto the neighbour
    right = toolbox.add_grasp(good, observed.observation_id, mask_id)

    assert toolbox.call("execute_grasp", {"grasp_id": displaced})["ok"]  # the hand closes on *something*
    not_yet = toolbox.call("verify_grasp", {"grasp_id": displaced, "require_held": False})
    assert not_yet["look"]["skipped"] and "lift first" in not_yet["look"]["skipped"]
    assert toolbox.call("lift", {"height_m": 0.15})["ok"]
    assert _held(world, neighbour)  # (ground truth, for the test only)
    failed = toolbox.call("verify_grasp", {"grasp_id": displaced})
    assert failed["error"]["kind"] == "grasp_failed" and "still stands where it was" in failed["error"]["message"]

    for tool in ("open_gripper", "move_home"):
        assert toolbox.call(tool, {})["ok"]
    assert toolbox.call("execute_grasp", {"grasp_id": right})["ok"]
    assert toolbox.call("lift", {"height_m": 0.15})["ok"]
    verdict = toolbox.call("verify_grasp", {"grasp_id": right})
    assert verdict["ok"] and verdict["held"] and verdict["look"]["target_gone"], verdict
    assert verdict["left_force_n"] > 0 and verdict["right_force_n"] > 0 and verdict["jaw_width_now_m"] > 0.003
    assert _held(world, target)
    assert toolbox.call("execute_grasp", {"grasp_id": right})["error"]["kind"] == "invalid_state"  # hand is full
    placed = toolbox.call("place", {"position": [0.4, -0.3, 0.0]})
    assert placed["ok"], placed
    assert np.linalg.norm(world.ground_truth()[target.instance_id - 1].pose.position[:2] - [0.4, -0.3]) < 0.03


def test_a_grasp_beside_the_object_closes_on_nothing(world):
    world.reset(seed=10, split="seen", n_objects=4)
    toolbox = Toolbox(world, log_dir=None, episode_id="air")
    observed = toolbox.observe()
    target, good, _, _ = _target_and_neighbour(world, toolbox.motions, "orange can")
    beside = Grasp6D(Pose(good.pose.position + [0.0, 0.0, 0.12], good.pose.quat), good.width)  # high above it
    handle = toolbox.add_grasp(beside, observed.observation_id)
    failed = toolbox.call("execute_grasp", {"grasp_id": handle})
    assert failed["error"]["kind"] == "grasp_failed" and "jaw closed" in failed["error"]["message"]
    assert toolbox.call("verify_grasp", {})["error"]["kind"] == "invalid_state"  # nothing was held
