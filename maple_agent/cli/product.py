"""The verbs a user of the robot runs: ``demo``, ``run``, ``skill``, ``tools``, ``pick``, ``do``, ``serve-mcp``.

Handlers live in their rooms (``skills/commands.py``, ``agent/commands.py``) and are
imported when the verb runs.
"""

from __future__ import annotations

import argparse

from maple_agent.cli.vocabulary import (
    SCENE_SPLITS,
    TOOL_NAMES,
    add_checkpoint,
    add_json,
    add_log_dir,
    allowlist,
    lazy,
    plan_var,
)

SKILLS = "maple_agent.skills.commands"
AGENT = "maple_agent.agent.commands"


def _scene(parser: argparse.ArgumentParser, seed_help: str) -> None:
    parser.add_argument("--seed", type=int, default=None, help=seed_help)
    parser.add_argument("--split", default="seen", choices=SCENE_SPLITS)
    parser.add_argument("--objects", type=int, default=4, help="objects on the table (1-12)")


def _allow(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--allow",
        type=allowlist,
        metavar="TOOLS",
        help="only these tools (comma-separated; reads_only: every tool that only reads)",
    )


def _episode(parser: argparse.ArgumentParser, seed_help: str = "scene seed (default: the plan's scene.seed)") -> None:
    """The options of every command that runs an episode: scene seed, log, weights, output, gates."""
    parser.add_argument("--seed", type=int, default=None, help=seed_help)
    add_log_dir(parser)
    add_checkpoint(parser)
    add_json(parser, "the summary")
    _allow(parser)
    parser.add_argument(
        "--dry-run", action="store_true", help="run in a copy of the world and report what would happen; nothing moves"
    )


def _plan_run(parser: argparse.ArgumentParser) -> None:
    _episode(parser)
    parser.add_argument(
        "--var", type=plan_var, action="append", metavar="NAME=VALUE", help="override one of the plan's vars"
    )


def add(commands: argparse._SubParsersAction) -> None:
    demo = commands.add_parser(
        "demo", help="run the shipped plan pick_and_lift.yaml: find, grasp, lift and verify, with retries"
    )
    _plan_run(demo)
    demo.set_defaults(func=lazy(f"{SKILLS}:cmd_demo"))

    run = commands.add_parser("run", help="run a plan file (YAML) in its seeded scene and print a summary")
    run.add_argument("plan", help="a plan file, e.g. plans/pick_and_lift.yaml")
    _plan_run(run)
    run.set_defaults(func=lazy(f"{SKILLS}:cmd_run"))

    skill = commands.add_parser("skill", help="call one tool in a fresh seeded scene and print its JSON result")
    skill.add_argument("name", metavar="NAME", help=f"one of: {', '.join(TOOL_NAMES)}")
    skill.add_argument(
        "--args", default="{}", metavar="JSON", help="the tool's arguments as a JSON object (validated by the tool)"
    )
    _scene(skill, "scene seed (default 0)")
    skill.set_defaults(seed=0)
    add_checkpoint(skill)
    add_log_dir(skill)
    skill.set_defaults(func=lazy(f"{SKILLS}:cmd_skill"))

    tools = commands.add_parser("tools", help="the tools: their names and descriptions, their JSON Schema manifests")
    what = tools.add_subparsers(dest="tools", metavar="WHAT", required=True)
    listing = what.add_parser("list", help="each tool's name, annotations and one-line description")
    add_json(listing, "the list")
    listing.set_defaults(func=lazy("maple_agent.cli.handlers:tools_list"))
    export = what.add_parser("export", help="write tools/: one JSON file per tool, openai.json, anthropic.json")
    export.add_argument("--out", metavar="DIR", default="tools", help="folder to write (default: tools)")
    export.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 listing files that drifted from the code"
    )
    export.set_defaults(func=lazy(f"{SKILLS}:cmd_tools_export"))

    helps = {
        "pick": 'pick up and lift one object named in words: maple-agent pick "the red can"',
        "do": 'plan an instruction and run it: maple-agent do "put the red can on the blue plate"',
    }
    for name, text in helps.items():
        command = commands.add_parser(name, help=text)
        command.add_argument("instruction", help="what to do, in plain words")
        command.add_argument(
            "--planner",
            choices=["rules", "llm"],
            default="rules",
            help="rules (default) or an LLM over MAPLE_LLM_PROVIDER / MAPLE_LLM_BASE_URL / MAPLE_LLM_MODEL",
        )
        command.add_argument("--print-plan", action="store_true", help="print the checked plan (YAML) and move nothing")
        _episode(command, seed_help="scene seed (default 0)")
        command.add_argument("--split", default="seen", choices=SCENE_SPLITS)
        command.add_argument("--objects", type=int, default=4, help="objects on the table (1-12)")
        command.add_argument(
            "--provider", choices=["openai", "anthropic"], help="LLM protocol (default $MAPLE_LLM_PROVIDER or openai)"
        )
        command.add_argument("--model", help="LLM model (default $MAPLE_LLM_MODEL)")
        command.add_argument("--base-url", help="LLM server (default $MAPLE_LLM_BASE_URL or the provider's)")
        command.add_argument("--max-steps", type=int, default=None, help="the LLM's tool-call budget (default 20)")
        command.add_argument(
            "--llm-timeout",
            type=float,
            default=None,
            metavar="S",
            help="seconds one LLM request may take (default $MAPLE_LLM_TIMEOUT or 120)",
        )
        command.set_defaults(func=lazy(f"{AGENT}:cmd_plan"))

    serve = commands.add_parser("serve-mcp", help="serve the tools over MCP (stdio) on one seeded scene")
    _scene(serve, "scene seed (default 0)")
    serve.set_defaults(seed=0)
    add_log_dir(serve)
    add_checkpoint(serve)
    _allow(serve)
    serve.add_argument(
        "--realtime-factor",
        type=float,
        metavar="F",
        help="pace motions at F sim seconds per wall second (1: a real arm's speed; default: as fast as it computes)",
    )
    serve.set_defaults(func=lazy(f"{AGENT}:cmd_serve_mcp"))
