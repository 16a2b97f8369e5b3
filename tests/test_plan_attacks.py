"""Hostile plan files: each is refused with a typed, clear ``PlanError`` in well under a second,
before a world is built, and without a traceback at the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

import maple_agent.skills.toolbox  # noqa: F401  (registers the tools the plans name)
from maple_agent import cli
from maple_agent.agent.plan import MAX_LOOP_ITEMS, check_plan, load_plan, with_vars
from maple_agent.agent.runner import run_plan
from maple_agent.errors import PlanError
from maple_agent.world.world import World

MOTION = "  - tool: move_home\n"
PLANS = Path(__file__).resolve().parents[1] / "plans"


def _nested_do(depth: int) -> str:
    return "name: deep\nsteps: " + "[{do: " * depth + "[{tool: move_home}]" + "}]" * depth + "\n"


def _laughs() -> str:
    """Billion laughs in ``vars``: nine levels of nine aliases, 9**9 strings once expanded."""
    lines = ["name: laughs", "vars:", "  l0: &l0 [" + ", ".join(['"lol"'] * 9) + "]"]
    lines += [f"  l{n}: &l{n} [{', '.join([f'*l{n - 1}'] * 9)}]" for n in range(1, 9)]
    return "\n".join([*lines, "steps: [{tool: move_home}]"]) + "\n"


def _steps_bomb() -> str:
    """The 400-byte bomb: 4**12 (16 million) steps from twelve lines of aliases."""
    lines = ["name: bomb", "x0: &x0 [{tool: move_home}, {tool: move_home}, {tool: move_home}, {tool: move_home}]"]
    lines += [f"x{n}: &x{n} [*x{n - 1}, *x{n - 1}, *x{n - 1}, *x{n - 1}]" for n in range(1, 12)]
    return "\n".join([*lines, "steps: *x11"]) + "\n"


ATTACKS = {
    "billion laughs in vars": (_laughs(), "more than"),
    "400-byte alias bomb": (_steps_bomb(), "more than"),
    "recursive alias": ("name: loop\nvars: &v {self: *v}\nsteps:\n  - tool: move_home\n", ""),
    "recursive args": ("name: loop\nsteps:\n  - &s {tool: lift, args: {height_m: 0.1, again: *s}}\n", ""),
    "3000 nested do": (_nested_do(3000), "deeper than"),
    "5000-digit index": ("name: index\nsteps:\n  - tool: observe\n    save_as: obs\n  - tool: lift\n"
                         "    args: {height_m: '${obs.cameras[" + "9" * 5000 + "]}'}\n", "9 digits"),
    "5000-digit number": ("name: digits\nsteps:\n  - repeat: " + "9" * 5000 + "\n    steps: [{tool: move_home}]\n",
                          "digits"),
    "10,000 motion steps": ("name: long\nsteps:\n" + MOTION * 10_000, "tool calls"),
    "10,000 for_each items": ("name: items\nsteps:\n  - for_each: [" + ", ".join(["1"] * 10_000) + "]\n"
                              "    steps: [{tool: move_home}]\n", "at most"),
    "repeat 100 cubed": ("name: cube\nsteps:\n  - repeat: 100\n    steps:\n    - repeat: 100\n      steps:\n"
                         "      - repeat: 100\n        steps: [{tool: move_home}]\n", "tool calls"),
    "two tool keys": ("name: two\nsteps:\n  - tool: observe\n    tool: move_home\n", "given twice"),
    "huge file": ("name: big\ndescription: '" + "x" * 300_000 + "'\nsteps: [{tool: move_home}]\n", "bytes"),
}


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_a_hostile_plan_is_refused_before_a_world_is_built(attack, tmp_path):
    text, words = ATTACKS[attack]
    path = tmp_path / "attack.yaml"
    path.write_text(text, encoding="utf-8")
    world = World()  # no scene: run_plan must refuse before resetting it
    with pytest.raises(PlanError) as refused:  # a plan that ran would hang here: 43 million steps, 100³ repeats
        run_plan(path, world=world, log_dir=None)
    assert world.model is None, "the world was built for a plan that cannot run"
    assert words in refused.value.message and len(refused.value.message) < 2500, refused.value.message


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-le", "utf-32", "latin-1"])
def test_a_plan_not_in_utf8_is_refused_with_what_to_do(encoding, tmp_path):
    path = tmp_path / "plan.yaml"
    path.write_bytes("name: café\nsteps: [{tool: move_home}]\n".encode(encoding))
    with pytest.raises(PlanError) as refused:
        load_plan(path)
    assert "UTF-8" in refused.value.hint and ("UTF-16" in refused.value.message or "not UTF-8" in refused.value.message)


def test_the_cli_refuses_a_hostile_plan_with_exit_code_2(tmp_path, capsys):
    path = tmp_path / "bomb.yaml"
    path.write_text(ATTACKS["3000 nested do"][0], encoding="utf-8")
    assert cli.main(["run", str(path), "--json"]) == 2
    printed = capsys.readouterr()
    assert "deeper than" in printed.out + printed.err and "Traceback" not in printed.err


def test_a_for_each_over_a_var_is_bounded_by_the_var_it_gets(tmp_path):
    plan = load_plan({"name": "zones", "vars": {"zones": [[0.4, 0.4, 0.0]]},
                      "steps": [{"for_each": "${vars.zones}", "steps": [{"tool": "move_home"}]}]})
    check_plan(plan)
    with pytest.raises(PlanError, match=f"at most {MAX_LOOP_ITEMS}"):
        check_plan(with_vars(plan, {"zones": [[0.4, 0.4, 0.0]] * (MAX_LOOP_ITEMS + 1)}))
    with pytest.raises(PlanError, match="more than"):
        laughs: list = ["lol"] * 10
        for _ in range(8):
            laughs = [laughs] * 10
        with_vars(plan, {"zones": laughs})


def test_shipped_plans_stay_well_inside_the_bounds():
    for path in sorted(Path(__file__).resolve().parents[1].glob("plans/*.yaml")):
        check_plan(load_plan(path))


def _flow_laughs() -> str:
    """Billion laughs on one line, as a --var value: nine levels of nine aliases."""
    levels = [f"&l{n} [" + ", ".join([f"*l{n - 1}" if n else "lol"] * 9) + "]" for n in range(9)]
    return "[" + ", ".join(levels) + "]"


VAR_ATTACKS = {
    "billion laughs": (_flow_laughs(), "more than"),
    "200 aliases": ("[&a x, " + ", ".join(["*a"] * 200) + "]", "aliases"),
    "recursive alias": ("&a [*a]", ""),
    "70 deep": ("[" * 70 + "]" * 70, "deeper than"),
    "100,000 deep": ("[" * 100_000 + "]" * 100_000, "deeper than"),
    "5000-digit number": ("9" * 5000, "digits"),
    "5000 digits with underscores": ("1_" + "0" * 5000, "digits"),
    "5000 digits in base 16": ("0x" + "f" * 5000, "digits"),
}


@pytest.mark.parametrize("attack", sorted(VAR_ATTACKS))
def test_a_hostile_var_is_a_usage_error_before_anything_runs(attack, capsys):
    value, words = VAR_ATTACKS[attack]
    with pytest.raises(SystemExit) as refused:
        cli.main(["run", str(PLANS / "pick_and_lift.yaml"), "--var", f"query={value}"])
    err = capsys.readouterr().err
    assert refused.value.code == 2 and "--var: the value of query" in err and words in err and "Traceback" not in err
    assert len(err) < 1000, "the error echoed the value"


def test_ordinary_vars_are_still_read_as_yaml_or_kept_as_text():
    from maple_agent.cli.vocabulary import plan_var as _var

    assert _var("h=0.3") == ("h", 0.3) and _var("p=[0.4, 0.2, 0]") == ("p", [0.4, 0.2, 0])
    assert _var("query=the red can") == ("query", "the red can") and _var("q=[oops") == ("q", "[oops")
    assert _var("n=" + "9" * 50) == ("n", int("9" * 50))  # long, but a number the bounds admit
