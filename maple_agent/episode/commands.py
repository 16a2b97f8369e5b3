"""``maple-agent audit show|export|replay|recover``: what each mode does with a log.

The flags are parsed in ``maple_agent/cli/``; each ``cmd_*`` here takes the parsed arguments.
``recover`` writes a new file beside the log unless told ``--in-place``, so a reader never
changes what it reads by default.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from maple_agent.errors import ToolInputError


def _existing(log: str) -> Path:
    target = Path(log)
    if not target.exists():
        raise ToolInputError(f"no episode log or folder at {target}")
    return target


def cmd_show(args: argparse.Namespace) -> int:
    """A folder's table of episodes, or one log's timeline, summary and checks (with ``export``/``replay`` if asked)."""
    target = _existing(args.log)  # before the imports: a missing file is said at once
    from maple_agent.episode.export import export_frames
    from maple_agent.episode.reader import read_episode
    from maple_agent.episode.replay import replay
    from maple_agent.episode.report import audit_report, folder_table, format_folder, format_report

    export_dir, do_replay = getattr(args, "export", None), getattr(args, "replay", False)
    if target.is_dir():
        if export_dir or do_replay:
            raise ToolInputError("export and replay take one log file, not a folder")
        rows = folder_table(target)
        print(json.dumps(rows) if args.json else format_folder(rows))
        return 0
    episode = read_episode(target)
    report = audit_report(episode, checkpoint=args.checkpoint)
    if export_dir:
        report["export"] = export_frames(episode, export_dir)
    if do_replay:
        report["replay"] = replay(episode, checkpoint=args.checkpoint)
    if args.json:
        print(json.dumps(report, default=str))
    else:
        print(format_report(report))
        if "export" in report:
            export = report["export"]
            sheet = f" and the contact sheet {export['contact_sheet']}" if export["contact_sheet"] else ""
            print(f"\nexported {len(export['frames'])} frames to {export_dir}{sheet}")
            for reason in export["skipped"]:
                print(f"  warning: not exported: {reason}")
    failed = any(check["ok"] is False for check in report["checks"])
    failed = failed or ("replay" in report and report["replay"]["match"] is not True)  # incomplete is no pass either
    return 1 if failed else 0


def cmd_export(args: argparse.Namespace) -> int:
    return cmd_show(argparse.Namespace(**{**vars(args), "replay": False}))


def cmd_replay(args: argparse.Namespace) -> int:
    return cmd_show(argparse.Namespace(**{**vars(args), "replay": True, "export": None}))


def cmd_recover(args: argparse.Namespace) -> int:
    """Index an unfinished or damaged log: into a new file (``--out``, or ``<name>.recovered.mcap``), or in place."""
    target = _existing(args.log)
    from maple_agent.episode import mcap_recover, mcap_scan

    if not target.is_file():
        raise ToolInputError("recover takes one log file, not a folder")
    if args.in_place and args.out:
        raise ToolInputError("--in-place and --out exclude each other", hint="Pass one of them.")
    before = mcap_scan.scan(target)
    if before.complete and not before.problems:
        outcome = {"recovered": False, "file": str(target),
                   "detail": "the log is complete and whole; nothing to recover"}
    elif args.in_place:
        result = mcap_recover.recover(target, _free_name(target, ".recovering"))
        backup = _keep_original(target)
        Path(result.output).replace(target)
        outcome = {"recovered": True, "file": str(target), "original_kept_as": str(backup),
                   "messages": result.messages, "channels": result.channels, "lost": result.problems}
        usual = target.with_name(target.name + ".unfinished")
        if backup != usual:
            outcome["note"] = (f"{usual.name} already existed and was left as it is; the original is kept as "
                               f"{backup.name}")
    else:
        out = Path(args.out) if args.out else _free_name(target.with_suffix(""), ".recovered", ".mcap")
        result = mcap_recover.recover(target, out)
        outcome = {"recovered": True, "file": str(out), "original": str(target),
                   "messages": result.messages, "channels": result.channels, "lost": result.problems}
    print(json.dumps(outcome) if args.json else "\n".join(f"{k}: {v}" for k, v in outcome.items()))
    return 0


def _free_name(target: Path, suffix: str, ending: str = "") -> Path:
    """``target`` + ``suffix`` (+ ``ending``), or + ``suffix.2``, ``.3``… : the first name no file has."""
    for number in range(1, 10_000):
        candidate = target.with_name(target.name + suffix + ("" if number == 1 else f".{number}") + ending)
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
