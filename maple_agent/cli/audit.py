"""``maple-agent audit show|export|replay|recover``: the episode log's modes, one subcommand each.

``audit LOG`` (and the older ``audit LOG --export DIR``, ``--replay``, ``--recover``) still
work: ``legacy`` rewrites them to the subcommands before parsing, ``--recover`` as
``recover --in-place``, which is what it did.
"""

from __future__ import annotations

import argparse

from maple_agent.cli.vocabulary import add_checkpoint, add_json, lazy

EPISODE = "maple_agent.episode.commands"
MODES = ("show", "export", "replay", "recover")
REPORT_CHECKPOINT = "the installed one; compared with the log's hash, and replay's perception"


def legacy(argv: list[str]) -> list[str]:
    """``audit LOG [--export DIR] [--replay] [--recover] …`` as the subcommand that does the same."""
    at = 0
    while at < len(argv) and argv[at].startswith("-"):  # the top-level options before the verb
        at += 2 if argv[at] == "--robot" else 1
    if len(argv) < at + 2 or argv[at] != "audit" or argv[at + 1] in (*MODES, "-h", "--help"):
        return argv
    head, rest = argv[: at + 1], argv[at + 1 :]
    if "--recover" in rest:
        return [*head, "recover", *[a for a in rest if a != "--recover"], "--in-place"]
    return [*head, "show", *rest]


def _log(parser: argparse.ArgumentParser, what: str = "an episode log (.mcap)") -> None:
    parser.add_argument("log", metavar="LOG", help=what)


def add(commands: argparse._SubParsersAction) -> None:
    audit = commands.add_parser(
        "audit",
        help="read an episode log back: timeline, summary, checks; export frames; replay; recover",
        description="Audit an episode log (MCAP). `audit LOG` is `audit show LOG`. Exit status 1 when a check fails "
        "(or a replay does not match in full).",
    )
    modes = audit.add_subparsers(dest="audit", metavar="MODE", required=True)

    show = modes.add_parser(
        "show", help="a log's timeline, summary and checks; a folder: a table of its episodes, newest first"
    )
    _log(show, "an episode log (.mcap) or a folder of them (e.g. logs/)")
    add_json(show, "the same")
    add_checkpoint(show, REPORT_CHECKPOINT)
    show.add_argument("--export", metavar="DIR", help="also export frames, as `audit export`")
    show.add_argument("--replay", action="store_true", help="also replay, as `audit replay`")
    show.set_defaults(func=lazy(f"{EPISODE}:cmd_show"))

    export = modes.add_parser(
        "export", help="the report, and PNG frames with masks and ranked grasps drawn, and a contact sheet"
    )
    _log(export)
    export.add_argument("export", metavar="DIR", help="folder for the frames")
    add_json(export, "the report")
    add_checkpoint(export, REPORT_CHECKPOINT)
    export.set_defaults(func=lazy(f"{EPISODE}:cmd_export"))

    replay = modes.add_parser(
        "replay", help="the report, and the scene rebuilt, logged states restored, perception re-run and compared"
    )
    _log(replay)
    add_json(replay, "the report")
    add_checkpoint(replay, REPORT_CHECKPOINT)
    replay.set_defaults(func=lazy(f"{EPISODE}:cmd_replay"))

    recover = modes.add_parser(
        "recover", help="index an unfinished or damaged log into a new file (LOG.recovered.mcap)"
    )
    _log(recover)
    recover.add_argument(
        "--out", metavar="PATH", help="the new file (default: <log>.recovered.mcap beside it); never overwritten"
    )
    recover.add_argument(
        "--in-place", action="store_true", help="replace the log itself; the original is kept as <log>.unfinished"
    )
    add_json(recover, "the outcome")
    recover.set_defaults(func=lazy(f"{EPISODE}:cmd_recover"))
