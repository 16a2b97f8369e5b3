"""``maple-agent skill``, ``maple-agent tools export`` and ``maple-agent run``: the tools from the shell.

``add_tool_commands(subparsers)`` adds the three commands to the CLI's subparsers.
Exit codes: 0 success (a plan: it ran through and its goal was verified), 1 failed (the
tool's typed error, or the plan's failure or unverified goal, is in the output), 2 a usage
or plan error raised before anything ran (the CLI's handler), 3 refused (perception found
nothing the query names, or a gate did not allow it), 4 the call or episode succeeded but its
log failed (``logging.ok`` is false in the JSON: how many steps it holds, and why; ``skill``
adds ``logging`` to the tool's result when it writes a log).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from maple_agent.episode.log_status import LogStatus, exit_code
from maple_agent.errors import ToolInputError

PLANS_DIR = Path(__file__).resolve().parents[2] / "plans"
DEFAULT_PLAN = PLANS_DIR / "pick_and_lift.yaml"
EXIT_CODES = {"success": 0, "failed": 1, "refused": 3}  # 2: usage and plan errors (cli.main)
WORDS = {"success": "SUCCESS", "failed": "FAILED", "refused": "REFUSED"}


def _var(text: str) -> tuple[str, object]:
    """``NAME=VALUE`` with VALUE read as a YAML scalar or list (``0.3``, ``[0.4, 0.2, 0]``, ``the red can``),
    within the plan files' bounds: an alias bomb, deep nesting or a huge number is a usage error."""
    from maple_agent.agent.plan import read_var
    from maple_agent.errors import PlanError
    from maple_agent.skills.registry import clip

    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {clip(text, 80)!r}")
    name = name.strip()
    try:
        return name, read_var(value, f"the value of {clip(name, 40)}")
    except PlanError as error:
        raise argparse.ArgumentTypeError(error.message) from None


def _robot(args: argparse.Namespace) -> str | None:
    return getattr(args, "robot", None)


def cmd_skill(args: argparse.Namespace) -> int:
    from maple_agent.skills.toolbox import Toolbox
    from maple_agent.world.world import World

    world = World(_robot(args))
    try:
        world.reset(seed=args.seed, split=args.split, n_objects=args.objects)
        with Toolbox(world, log_dir=args.log_dir, checkpoint=args.checkpoint) as toolbox:
            result = toolbox.call(args.name, args.args)
        status = toolbox.log_status()  # after close: a log that failed as it was finished counts too
    finally:
        world.close()
    print(json.dumps(result if status is None else {**result, "logging": status.to_dict()}, indent=2))
    if status is not None and not status.ok:
        print(status.describe(), file=sys.stderr)
    return exit_code(0 if result["ok"] else 1, status)


def cmd_tools_export(args: argparse.Namespace) -> int:
    from maple_agent.skills.toolbox import check_tools, export_tools

    if args.check:
        drifted = check_tools(args.out)
        if drifted:
            print(f"{args.out}/ drifted from the code; run `maple-agent tools export --out {args.out}`:")
            for name in drifted:
                print(f"  {name}")
            return 1
        print(f"{args.out}/ is up to date")
        return 0
    written = export_tools(args.out)
    print(json.dumps({"written": [str(p) for p in written]}, indent=2))
    return 0


def run_and_report(plan, args: argparse.Namespace) -> int:
    """Run a plan, print its summary (or one line of JSON), return the outcome's exit code."""
    from maple_agent.agent.runner import run_plan
    from maple_agent.errors import NotAllowed

    try:
        summary = run_plan(
            plan,
            seed=args.seed,
            log_dir=args.log_dir,
            checkpoint=getattr(args, "checkpoint", None),
            vars=dict(getattr(args, "var", None) or []),
            robot=_robot(args),
            allow=getattr(args, "allow", None),
            dry_run=getattr(args, "dry_run", False),
        )
    except NotAllowed as refused:  # the allowlist refused the plan whole, before anything moved
        data = {"success": False, "outcome": "refused", "goal_verified": None, "reason": f"not allowed — {refused.message}",
                "error": refused.to_dict()}
        print(json.dumps(data) if args.json else f"REFUSED: {data['reason']}")
        return EXIT_CODES["refused"]
    data = summary.to_dict()
    if args.json:
        print(json.dumps(data))
    else:
        print(format_summary(data))
    return exit_code(EXIT_CODES[summary.outcome], _log_status(data))


def _log_status(data: dict) -> LogStatus | None:
    return LogStatus(**data["logging"]) if data.get("logging") else None


def cmd_run(args: argparse.Namespace) -> int:
    return run_and_report(args.plan, args)


def format_summary(data: dict) -> str:
    outcome = data.get("outcome") or ("success" if data["success"] else "failed")
    status = _log_status(data)
    failed_log = status is not None and not status.ok
    lines = [
        f"plan {data['plan']}  episode {data['episode_id']}  seed {data['seed']}",
        f"{WORDS[outcome]}{' (LOG FAILED)' if failed_log else ''}  attempts {data['attempts']}  {data['duration_s']:.1f} s"
        + (f"  log {data['log_path']}" if data["log_path"] else ""),
        f"{'step':>4}  {'tool':<15} {'try':>3} {'parent':>6}  {'ok':<3} {'s':>6}  error",
    ]
    for step in data["steps"]:
        lines.append(
            f"{step['step']:>4}  {step['tool']:<15} {step['attempt']:>3} {str(step['parent'] or ''):>6}  "
            f"{'ok' if step['ok'] else '--':<3} {step['duration_s']:>6.2f}  {step['error_kind'] or ''}"
        )
    for retry in data["retries"]:
        lines.append(f"retry after attempt {retry['attempt']} ({retry['tool']}: {retry['kind']}): {retry['rung'] or 'gave up'}")
    if data.get("reason"):  # "REFUSED: not found — nothing here matches …", "FAILED: wrong_object — …"
        lines.append(f"{WORDS[outcome]}: {data['reason']}")
        if data["error"] and data["error"].get("hint"):
            lines.append(f"hint: {data['error']['hint']}")
    elif data["error"]:
        lines.append(f"error: {data['error']['kind']}: {data['error']['message']}")
    if data.get("dry_run") is not None:
        moved = data["dry_run"]["moved"]
        lines.append("dry run in a copy of the world; the world itself did not move. It would move: "
                     + ("; ".join(f"{m['object']} {m['from']} -> {m['to']}" for m in moved) or "nothing"))
    if failed_log:
        lines.append(status.describe())
    return "\n".join(lines)


def add_tool_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``skill``, ``tools`` and ``run`` to the CLI."""
    from maple_agent.skills.registry import REGISTRY

    import maple_agent.skills.toolbox  # noqa: F401  (registers every tool)

    skill = subparsers.add_parser("skill", help="call one tool in a fresh seeded scene and print its JSON result")
    skill.add_argument("name", metavar="NAME", help=f"one of: {', '.join(REGISTRY.names())}")
    skill.add_argument("--args", default="{}", metavar="JSON", help="the tool's arguments as a JSON object (validated by the tool)")
    skill.add_argument("--seed", type=int, default=0)
    skill.add_argument("--split", default="seen", choices=["seen", "val-unseen", "unseen", "novel", "all"])
    skill.add_argument("--objects", type=int, default=4, help="objects on the table (1-12)")
    skill.add_argument("--checkpoint", help="MapleGrasp weights (default $MAPLE_AGENT_CHECKPOINT or the shipped file)")
    skill.add_argument("--log-dir", default=None, help="write the episode log here (default: none)")
    skill.set_defaults(func=cmd_skill)

    tools = subparsers.add_parser("tools", help="the tools' JSON Schema manifests")
    tool_commands = tools.add_subparsers(dest="tools", metavar="WHAT", required=True)
    export = tool_commands.add_parser("export", help="write tools/: one JSON file per tool, openai.json, anthropic.json")
    export.add_argument("--out", default="tools", help="folder to write (default: tools)")
    export.add_argument("--check", action="store_true", help="write nothing; exit 1 listing files that drifted from the code")
    export.set_defaults(func=cmd_tools_export)

    run = subparsers.add_parser("run", help="run a plan file (YAML) in its seeded scene and print a summary")
    run.add_argument("plan", help="a plan file, e.g. plans/pick_and_lift.yaml")
    add_run_options(run)
    run.set_defaults(func=cmd_run)


def allowlist(text: str) -> frozenset[str]:
    """``--allow observe,detect_grasp``: tool names; ``reads_only`` stands for every tool that only reads."""
    from maple_agent.skills.registry import REGISTRY

    names: set[str] = set()
    for item in (t.strip() for t in text.split(",") if t.strip()):
        if item in ("reads_only", "read-only"):
            names |= {s.name for s in REGISTRY if s.annotations.reads_only}
        elif item in REGISTRY:
            names.add(item)
        else:
            raise argparse.ArgumentTypeError(f"no tool named {item!r}; tools: {', '.join(REGISTRY.names())}, or reads_only")
    return frozenset(names)


def add_episode_options(parser: argparse.ArgumentParser, seed_help: str = "scene seed (default: the plan's scene.seed)") -> None:
    """The options of every command that runs an episode: scene seed, log, weights, output, gates."""
    parser.add_argument("--seed", type=int, default=None, help=seed_help)
    parser.add_argument("--log-dir", default="logs", help="where the episode log goes (default: logs)")
    parser.add_argument("--checkpoint", help="MapleGrasp weights (default $MAPLE_AGENT_CHECKPOINT or the shipped file)")
    parser.add_argument("--json", action="store_true", help="print the summary as one line of JSON")
    parser.add_argument("--allow", type=allowlist, metavar="TOOLS", help="only these tools (comma-separated; reads_only: every tool that only reads)")
    parser.add_argument("--dry-run", action="store_true", help="run in a copy of the world and report what would happen; nothing moves")


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """The options of ``run`` (``demo`` shares them)."""
    add_episode_options(parser)
    parser.add_argument("--var", type=_var, action="append", metavar="NAME=VALUE", help="override one of the plan's vars")


def cmd_demo(args: argparse.Namespace) -> int:
    """``maple-agent demo``: run the default plan (plans/pick_and_lift.yaml)."""
    if not DEFAULT_PLAN.is_file():
        raise ToolInputError(f"the default plan {DEFAULT_PLAN} is missing", hint="run from a checkout of maple-agent")
    return run_and_report(DEFAULT_PLAN, args)
