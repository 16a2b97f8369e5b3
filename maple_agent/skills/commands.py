"""``maple-agent skill``, ``tools export``, ``run`` and ``demo``: the tools from the shell.

Their flags are parsed in ``maple_agent/cli/``; each ``cmd_*`` here takes the parsed arguments.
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

PLANS_DIR = Path(__file__).resolve().parents[1] / "plans"  # package data; the checkout's plans/ links here
DEFAULT_PLAN = PLANS_DIR / "pick_and_lift.yaml"
EXIT_CODES = {"success": 0, "failed": 1, "refused": 3}  # 2: usage and plan errors (cli.main)
WORDS = {"success": "SUCCESS", "failed": "FAILED", "refused": "REFUSED"}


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
        data = {"success": False, "outcome": "refused", "goal_verified": None,
                "reason": f"not allowed — {refused.message}",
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
    """``run PLAN``; ``plans/NAME.yaml`` or ``NAME.yaml`` not found here is the shipped plan of that name."""
    plan = Path(args.plan)
    if not plan.exists() and plan.parent in (Path("."), Path("plans")) and (PLANS_DIR / plan.name).is_file():
        plan = PLANS_DIR / plan.name
    return run_and_report(plan, args)


def format_summary(data: dict) -> str:
    outcome = data.get("outcome") or ("success" if data["success"] else "failed")
    status = _log_status(data)
    failed_log = status is not None and not status.ok
    lines = [
        f"plan {data['plan']}  episode {data['episode_id']}  seed {data['seed']}",
        f"{WORDS[outcome]}{' (LOG FAILED)' if failed_log else ''}  attempts {data['attempts']}  "
        f"{data['duration_s']:.1f} s"
        + (f"  log {data['log_path']}" if data["log_path"] else ""),
        f"{'step':>4}  {'tool':<15} {'try':>3} {'parent':>6}  {'ok':<3} {'s':>6}  error",
    ]
    for step in data["steps"]:
        lines.append(
            f"{step['step']:>4}  {step['tool']:<15} {step['attempt']:>3} {str(step['parent'] or ''):>6}  "
            f"{'ok' if step['ok'] else '--':<3} {step['duration_s']:>6.2f}  {step['error_kind'] or ''}"
        )
    for retry in data["retries"]:
        lines.append(f"retry after attempt {retry['attempt']} ({retry['tool']}: {retry['kind']}): "
                     f"{retry['rung'] or 'gave up'}")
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


def cmd_demo(args: argparse.Namespace) -> int:
    """``maple-agent demo``: run the shipped plan pick_and_lift.yaml (package data)."""
    if not DEFAULT_PLAN.is_file():
        raise ToolInputError(f"the default plan {DEFAULT_PLAN} is missing",
                             hint="reinstall maple-agent; its plans are package data")
    return run_and_report(DEFAULT_PLAN, args)
