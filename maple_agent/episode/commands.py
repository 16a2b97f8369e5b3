"""``maple-agent audit``: the episode log's command line.

Wire into ``cli.build_parser``::

    from maple_agent.episode.commands import add_audit_commands
    add_audit_commands(commands)   # the top-level subparsers

Each command sets ``func``, which ``cli.main`` calls with the parsed arguments.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from maple_agent.errors import ToolInputError


def _cmd_audit(args: argparse.Namespace) -> int:
    from maple_agent.episode import mcap_recover, mcap_scan
    from maple_agent.episode.export import export_frames
    from maple_agent.episode.reader import read_episode
    from maple_agent.episode.replay import replay
    from maple_agent.episode.report import audit_report, folder_table, format_folder, format_report

    target = Path(args.log)
    if not target.exists():
        raise ToolInputError(f"no episode log or folder at {target}")
    if args.recover:
        if not target.is_file():
            raise ToolInputError("--recover takes one log file, not a folder")
        before = mcap_scan.scan(target)
        if before.complete and not before.problems:
            outcome = {"recovered": False, "file": str(target), "detail": "the log is complete and whole; nothing to recover"}
        else:
            result = mcap_recover.recover(target, _free_name(target, ".recovering"))
            backup = _keep_original(target)
            Path(result.output).replace(target)
            outcome = {
                "recovered": True,
                "file": str(target),
                "original_kept_as": str(backup),
                "messages": result.messages,
                "channels": result.channels,
                "lost": result.problems,
            }
            usual = target.with_name(target.name + ".unfinished")
            if backup != usual:
                outcome["note"] = f"{usual.name} already existed and was left as it is; the original is kept as {backup.name}"
        print(json.dumps(outcome) if args.json else "\n".join(f"{k}: {v}" for k, v in outcome.items()))
        return 0
    if target.is_dir():
        rows = folder_table(target)
        print(json.dumps(rows) if args.json else format_folder(rows))
        return 0
    episode = read_episode(target)
    report = audit_report(episode, checkpoint=args.checkpoint)
    if args.export:
        report["export"] = export_frames(episode, args.export)
    if args.replay:
        report["replay"] = replay(episode, checkpoint=args.checkpoint)
    if args.json:
        print(json.dumps(report, default=str))
    else:
        print(format_report(report))
        if "export" in report:
            export = report["export"]
            sheet = f" and the contact sheet {export['contact_sheet']}" if export["contact_sheet"] else ""
            print(f"\nexported {len(export['frames'])} frames to {args.export}{sheet}")
            for reason in export["skipped"]:
                print(f"  warning: not exported: {reason}")
    failed = any(check["ok"] is False for check in report["checks"])
    failed = failed or ("replay" in report and report["replay"]["match"] is not True)  # incomplete is no pass either
    return 1 if failed else 0


def _free_name(target: Path, suffix: str) -> Path:
    """``target`` + ``suffix``, or + ``suffix.2``, ``.3``… : the first name no file has."""
    for number in range(1, 10_000):
        candidate = target.with_name(target.name + suffix + ("" if number == 1 else f".{number}"))
        if not (candidate.exists() or candidate.is_symlink()):
            return candidate
    raise ToolInputError(f"no free name for {target.name}{suffix} in {target.parent}", hint="Move the old copies away.")


def _keep_original(target: Path) -> Path:
    """Link the original log under a free ``.unfinished`` name (never over an existing file)."""
    while True:
        backup = _free_name(target, ".unfinished")
        try:
            os.link(target, backup)
            return backup
        except FileExistsError:  # taken meanwhile: try the next name
            continue


def add_audit_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``maple-agent audit LOG|DIR [--json] [--export DIR] [--replay] [--recover] [--checkpoint PATH]``."""
    parser = subparsers.add_parser(
        "audit",
        help="read an episode log back: timeline, summary, checks; a folder gives a table of its episodes",
        description="Audit an episode log (MCAP): a timeline of its steps, a summary, integrity and schema checks. "
        "Given a folder, a table of its episodes, newest first. Exit status 1 when a check fails "
        "(or a --replay does not match in full).",
    )
    parser.add_argument("log", metavar="LOG|DIR", help="an episode log (.mcap) or a folder of them (e.g. logs/)")
    parser.add_argument("--json", action="store_true", help="print the same as one JSON document")
    parser.add_argument("--export", metavar="DIR", help="write PNG frames with masks and ranked grasps drawn, and a contact sheet")
    parser.add_argument("--replay", action="store_true", help="rebuild the scene, restore logged states, re-run perception and compare")
    parser.add_argument("--recover", action="store_true", help="rewrite an unfinished or damaged log into an indexed one (original kept as .unfinished)")
    parser.add_argument("--checkpoint", metavar="PATH", help="the model to compare hashes with and replay perception with (default: the installed one)")
    parser.set_defaults(func=_cmd_audit)
    return parser


__all__ = ["add_audit_commands"]
