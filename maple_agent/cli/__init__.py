"""The ``maple-agent`` command line: every verb and flag, parsed without importing a room.

``--help`` and a mistyped flag must answer at once, so building the parser imports only
argparse and the literals in ``vocabulary``; each verb's handler is named as a string and
imported when the verb runs (torch, mujoco and the Toolbox load then, not before).
``maple-agent bench cli`` measures it.
"""

from __future__ import annotations

import argparse
import json
import sys

from maple_agent.errors import MapleAgentError


def build_parser() -> argparse.ArgumentParser:
    from maple_agent.cli import audit, bench, product, research

    parser = argparse.ArgumentParser(
        prog="maple-agent",
        description="Language-driven robotic grasping (MapleGrasp) as typed tools, on a simulated Franka Panda.",
    )
    parser.add_argument(
        "--robot",
        metavar="PATH",
        default=None,
        help="a Menagerie franka_emika_panda folder (default: the embedded Panda)",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    product.add(commands)
    audit.add(commands)
    research.add(commands)
    bench.add(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    from maple_agent.cli.audit import legacy

    args = build_parser().parse_args(legacy(list(sys.argv[1:] if argv is None else argv)))
    try:
        return args.func(args)
    except MapleAgentError as error:
        print(json.dumps({"ok": False, "error": error.to_dict()}), file=sys.stderr)
        return 2


__all__ = ["build_parser", "main"]
