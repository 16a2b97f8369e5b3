"""``maple-agent pick "…"``, ``maple-agent do "…"`` and ``maple-agent serve-mcp``: planners from the shell.

Their flags are parsed in ``maple_agent/cli/``; each ``cmd_*`` here takes the parsed arguments.

Exit codes as ``run``: 0 success (the instruction's goal verified: held and matching for a
pick, let go where asked for a place), 1 failed (typed error or unverified goal in the
summary), 2 the instruction could not be read (or a plan was malformed) before anything
moved, 3 refused (nothing matches the query; a gate did not allow it), 4 success but the
episode log failed (``logging`` in the JSON says how many steps it holds; ``serve-mcp``:
the log failed while serving, and each result after the failure said so).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import NoReturn

import yaml

from maple_agent.episode.log_status import exit_code
from maple_agent.errors import PlannerError
from maple_agent.skills.commands import EXIT_CODES, format_summary, run_and_report


def cmd_plan(args: argparse.Namespace) -> int:
    """``pick`` / ``do``: plan the instruction (rules or an LLM) and run it, or show the plan."""
    if args.planner == "llm":
        if args.print_plan:
            raise PlannerError("the LLM planner has no plan before it runs",
                               hint="use --planner rules with --print-plan")
        return _run_llm(args)
    from maple_agent.agent.rules import plan_instruction, plan_pick

    make = plan_pick if args.command == "pick" else plan_instruction
    plan = make(args.instruction, split=args.split, seed=args.seed or 0, n_objects=args.objects)
    if args.print_plan:
        print(yaml.safe_dump(plan.model_dump(mode="json", exclude_unset=True), sort_keys=False, width=120), end="")
        return 0
    return run_and_report(plan, args)


def _run_llm(args: argparse.Namespace) -> int:
    from maple_agent.agent.llm import LLMConfig, LLMPlanner
    from maple_agent.agent.runner import goal_checks, judge, moved_objects
    from maple_agent.skills.toolbox import Toolbox
    from maple_agent.world.world import World

    config = LLMConfig.from_env(provider=args.provider, model=args.model, base_url=args.base_url,
                                max_steps=args.max_steps,
                                timeout_s=args.llm_timeout)
    config.probe()  # a wrong URL fails now, not after the scene is built
    instruction = args.instruction if args.command == "do" else ("Pick up and lift this, then verify the hold: "
                                                                 f"{args.instruction}")
    world = World(getattr(args, "robot", None))
    try:
        world.reset(seed=args.seed or 0, split=args.split, n_objects=args.objects)
        target = world.fork() if args.dry_run else world
        try:
            with Toolbox(target, log_dir=args.log_dir, checkpoint=args.checkpoint, allow=args.allow) as toolbox:
                first = toolbox.last_step
                data = LLMPlanner(config).run(toolbox, instruction).to_dict()
                checks = goal_checks(r for r in toolbox.history if r.step > first)
                outcome, verified, reason = judge(data["error"], checks, require_goal=args.command == "pick")
                toolbox.log("info" if outcome == "success" else "error", f"llm planner: {outcome}: {reason}")
            status = toolbox.log_status()  # after close: a log that failed at its very end counts too
            data.update(success=outcome == "success", outcome=outcome, goal_verified=verified, reason=reason,
                        goal_checks=[c.model_dump(mode="json") for c in checks],
                        logging=status.to_dict() if status else None)
            if args.dry_run:
                data["dry_run"] = {"moved": moved_objects(world, target)}
        finally:
            if target is not world:
                target.close()
    finally:
        world.close()
    if args.json:
        print(json.dumps(data))
    else:
        print(format_summary({**data, "plan": f"llm {config.provider}:{config.model}", "seed": args.seed or 0,
                              "attempts": data["tool_calls"], "retries": []}))
        print(f"model: {data['final_text']}")
    return exit_code(EXIT_CODES[data["outcome"]], status)


def cmd_serve_mcp(args: argparse.Namespace) -> NoReturn:
    """``serve-mcp``: one seeded scene, its Toolbox served over stdio until the client leaves."""
    from maple_agent.mcp_server import McpToolbox
    from maple_agent.skills.toolbox import Toolbox
    from maple_agent.world.world import World

    world = World(getattr(args, "robot", None))
    try:
        world.reset(seed=args.seed, split=args.split, n_objects=args.objects)
        with Toolbox(world, log_dir=args.log_dir, checkpoint=args.checkpoint, allow=args.allow) as toolbox:
            McpToolbox(toolbox, realtime_factor=args.realtime_factor).serve_stdio()
        status = toolbox.log_status()  # after close: a log that failed as it was finished counts too
    finally:
        world.close()
    if status is not None and not status.ok:
        print(status.describe(), file=sys.stderr)
    # The client waits for this process to end once it closes stdin (and kills it after a grace).
    # The log is closed and the world too; the interpreter's teardown (torch's alone takes about a
    # second) would only keep it waiting, so end here.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(exit_code(0, status))
