"""The command line: every verb parses without loading a room, its choices match the rooms',
the audit modes and their old spellings, ``tools list``, and plans shipped as package data."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from maple_agent.cli import build_parser, main, vocabulary
from maple_agent.cli.audit import legacy

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
HEAVY = ("torch", "mujoco", "mink", "numpy", "matplotlib", "pydantic", "maple_agent.skills", "maple_agent.world")


def _subparsers(parser):
    return next((a.choices for a in parser._actions if a.choices and hasattr(a, "add_parser")), {})


def _every_verb(parser=None, path=()):
    parser = parser or build_parser()
    for name, sub in _subparsers(parser).items():
        yield (*path, name), sub
        yield from _every_verb(sub, (*path, name))


def test_parsing_every_verb_imports_no_room():
    script = (
        "import sys; from maple_agent.cli import build_parser; build_parser()\n"
        "from maple_agent.cli.audit import legacy\n"
        f"heavy = sorted(m for m in sys.modules if m.startswith({HEAVY!r})); print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=REPO).stdout
    assert out.strip() == "[]"


def test_every_verb_has_help_and_a_handler_that_exists():
    import importlib

    for path, parser in _every_verb():
        assert parser.format_help()
        func = parser.get_default("func")
        if func is not None:
            module, _, name = func.target.partition(":")
            assert callable(getattr(importlib.import_module(module), name)), path


def test_the_copied_choices_match_their_rooms():
    import maple_agent.skills.toolbox  # noqa: F401
    from maple_agent.bench.episodes import VARIANTS as EPISODE_VARIANTS
    from maple_agent.bench.latency import COMPARISONS
    from maple_agent.data.refgrasp_sim import MAX_SEED, SPLITS
    from maple_agent.episode.feeding import ROBOT_STATE_PERIOD
    from maple_agent.perception.maplegrasp.model import VARIANTS as MODEL_VARIANTS
    from maple_agent.skills.registry import REGISTRY
    from maple_agent.training.evaluate import VARIANTS
    from maple_agent.world.scene import SPLITS as SCENE_SPLITS

    assert vocabulary.SCENE_SPLITS == tuple(SCENE_SPLITS) and vocabulary.DATA_SPLITS == tuple(SPLITS)
    assert vocabulary.DATA_MAX_SEED == MAX_SEED and set(vocabulary.EVAL_SPLITS) == set(SPLITS) - {"train"}
    assert vocabulary.EVAL_VARIANTS == tuple(VARIANTS) and vocabulary.MODEL_VARIANTS == tuple(MODEL_VARIANTS)
    assert vocabulary.EPISODE_VARIANTS == tuple(EPISODE_VARIANTS) and vocabulary.LATENCY_COMPARISONS == tuple(
        COMPARISONS
    )
    assert vocabulary.TOOL_NAMES == tuple(REGISTRY.names()) and vocabulary.ROBOT_STATE_PERIOD == ROBOT_STATE_PERIOD


def test_checkpoint_and_log_dir_mean_the_same_everywhere():
    for path, parser in _every_verb():
        for action in parser._actions:
            if "--log-dir" in action.option_strings and path != ("bench", "episodes"):  # a bench logs only when asked
                assert action.default == vocabulary.LOG_DIR, path
            if "--checkpoint" in action.option_strings:
                assert action.metavar == "PATH" and action.default is None, path


def test_old_audit_spellings_become_the_modes():
    assert legacy(["audit", "logs/"]) == ["audit", "show", "logs/"]
    assert legacy(["audit", "x.mcap", "--export", "f/"]) == ["audit", "show", "x.mcap", "--export", "f/"]
    assert legacy(["audit", "x.mcap", "--recover", "--json"]) == ["audit", "recover", "x.mcap", "--json", "--in-place"]
    assert legacy(["--robot", "p", "audit", "x.mcap"]) == ["--robot", "p", "audit", "show", "x.mcap"]
    assert legacy(["audit", "export", "x.mcap", "f/"]) == ["audit", "export", "x.mcap", "f/"]
    assert legacy(["run", "audit"]) == ["run", "audit"]


def test_a_missing_log_is_a_typed_error(capsys):
    assert main(["audit", "/nonexistent"]) == 2
    assert "no episode log" in json.loads(capsys.readouterr().err)["error"]["message"]


def test_recover_writes_a_new_file_unless_told_in_place(tmp_path, capsys):
    sys.path.insert(0, str(TESTS))
    from test_episode import META, run_synthetic_episode

    from maple_agent.episode import mcap_scan
    from maple_agent.episode.recorder import EpisodeRecorder

    path = tmp_path / "cut.mcap"
    with EpisodeRecorder(path, META) as recorder:
        run_synthetic_episode(recorder)
    path.write_bytes(cut := path.read_bytes()[: path.stat().st_size // 2])
    capsys.readouterr()
    assert main(["audit", "recover", str(path), "--json"]) == 0
    outcome = json.loads(capsys.readouterr().out)
    assert outcome["file"] == str(tmp_path / "cut.recovered.mcap") and mcap_scan.scan(outcome["file"]).ok
    assert path.read_bytes() == cut  # the log itself is as it was
    assert main(["audit", "recover", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["file"] == str(tmp_path / "cut.recovered.2.mcap")
    assert main(["audit", str(path), "--recover", "--json"]) == 0  # the old spelling: in place, as it was
    assert (
        json.loads(capsys.readouterr().out)["original_kept_as"] == str(path) + ".unfinished" and mcap_scan.scan(path).ok
    )


def test_tools_list_names_every_tool_with_its_description(capsys):
    from maple_agent.skills.registry import REGISTRY

    assert main(["tools", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == REGISTRY.names() and all(r["description"] for r in rows)
    assert next(r for r in rows if r["name"] == "observe")["annotations"] == "reads only"
    assert main(["tools", "list"]) == 0
    assert "execute_grasp" in capsys.readouterr().out


def test_plans_are_package_data_and_found_from_anywhere(tmp_path, monkeypatch):
    from maple_agent.skills import commands

    assert commands.DEFAULT_PLAN.is_file() and commands.PLANS_DIR == REPO / "maple_agent" / "plans"
    assert (REPO / "plans" / "pick_and_lift.yaml").resolve() == commands.DEFAULT_PLAN
    assert '"plans/*.yaml"' in (REPO / "pyproject.toml").read_text()
    ran = []
    monkeypatch.setattr(commands, "run_and_report", lambda plan, args: ran.append(Path(plan)) or 0)
    monkeypatch.chdir(tmp_path)
    assert main(["run", "plans/pick_and_place.yaml"]) == 0 and main(["demo"]) == 0
    assert ran == [commands.PLANS_DIR / "pick_and_place.yaml", commands.DEFAULT_PLAN]


@pytest.mark.parametrize("argv", [["--help"], ["eval", "perception", "--help"], ["audit", "--help"]])
def test_help_answers_without_loading_a_room(argv):
    script = (
        "import sys\nfrom maple_agent.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
        f"print(sorted(m for m in sys.modules if m.startswith({HEAVY!r})))"
    )
    done = subprocess.run([sys.executable, "-c", script, *argv], capture_output=True, text=True, check=True, cwd=REPO)
    assert done.stdout.strip().endswith("[]") and "usage: maple-agent" in done.stdout
