"""The audit in words and tables: one episode's report (summary, timeline, warnings,
checks) and a folder's table of episodes, as JSON-ready dicts and as text.
"""

from __future__ import annotations

from pathlib import Path

from maple_agent.episode.checks import run_checks
from maple_agent.episode.logged import Episode
from maple_agent.episode.reader import read_episode
from maple_agent.errors import MapleAgentError


def folder_table(folder: str | Path) -> list[dict]:
    """One row per episode log in ``folder``, newest first."""
    rows = []
    for path in sorted(Path(folder).glob("*.mcap")):
        try:
            episode = read_episode(path)
        except MapleAgentError as error:
            rows.append({"file": path.name, "episode_id": path.stem, "started_at": None, "task": None, "success": None,
                         "attempts": None, "duration_s": None, "problem": error.message})
            continue
        rows.append(
            {
                "file": path.name,
                "episode_id": episode.episode_id,
                "started_at": episode.started_at.isoformat(),
                "task": episode.task,
                "success": episode.success,
                "attempts": episode.attempts,
                "duration_s": round(episode.duration_s, 3),
                "problem": "; ".join([*episode.scan.problems, *episode.malformed])[:200] or None,
            }
        )
    rows.sort(key=lambda row: row["started_at"] or "", reverse=True)
    return rows


def format_folder(rows: list[dict]) -> str:
    header = f"{'time':25s} {'episode':28s} {'task':30s} {'success':7s} {'attempts':8s} {'duration':>9s}"
    lines = [header, "-" * len(header)]
    for row in rows:
        success = {True: "yes", False: "no", None: "?"}[row["success"]]
        duration = "" if row["duration_s"] is None else f"{row['duration_s']:.2f} s"
        lines.append(
            f"{(row['started_at'] or '')[:25]:25s} {row['episode_id'][:28]:28s} {(row['task'] or '')[:30]:30s} "
            f"{success:7s} {str(row['attempts'] if row['attempts'] is not None else ''):8s} {duration:>9s}"
            + (f"  ! {row['problem'][:80]}" if row.get("problem") else "")
        )
    if not rows:
        lines.append("(no .mcap episode logs here)")
    return "\n".join(lines)


def audit_report(episode: Episode, checkpoint: str | Path | None = None) -> dict:
    return {
        "file": str(episode.path),
        "summary": episode.summary(),
        "timeline": episode.timeline(),
        "logs": [line.__dict__ for line in episode.logs if line.level != "info"],
        "checks": run_checks(episode, checkpoint),
        "integrity": episode.scan.to_dict(),
    }


def format_report(report: dict) -> str:
    s = report["summary"]
    lines = [f"episode {s['episode_id']}  ({s['started_at']})", f"task: {s['task'] or '?'}", ""]
    lines.append(f"{'step':>4s}  {'tool':16s} {'try':>3s}  {'ok':3s} {'duration':>9s}  result")
    for row in report["timeline"]:
        ok = {True: "ok", False: "ERR", None: "…"}[row["ok"]]
        duration = "" if row["duration_s"] is None else f"{row['duration_s']:.3f} s"
        lines.append(f"{row['step']:>4d}  {row['tool'][:16]:16s} {row['attempt']:>3d}  {ok:3s} {duration:>9s}  "
                     f"{row['key']}")
    success = {True: "yes", False: "no", None: "?"}[s["success"]]
    lines += [
        "",
        f"success: {success}   attempts: {s['attempts']}   steps: {s['steps']} ({s['failed_steps']} failed)",
        f"time: perception {s['perception_s']:.2f} s, motion {s['motion_s']:.2f} s, other {s['other_s']:.2f} s, wall "
        f"{s['wall_s']:.2f} s",
        f"logged: {s['observations']} observations, {s['perceptions']} masks, {s['robot_states']} sim states",
    ]
    for retry in s["retries"]:
        lines.append(f"retry: step {retry['step']} {retry['tool']} attempt {retry['attempt']} because "
                     f"{retry['why'] or 'no failure recorded'}")
    for log in report["logs"]:
        lines.append(f"{log['level']}: {log['message']}")
    lines.append("")
    lines.append("checks:")
    for check in report["checks"]:
        mark = {True: "PASS", False: "FAIL", None: "skip"}[check["ok"]]
        lines.append(f"  [{mark}] {check['name']}: {check['detail']}")
    if "replay" in report:
        r = report["replay"]
        lines.append("")
        lines.append(f"replay: {'MATCH' if r['match'] else 'MISMATCH' if r['match'] is False else 'incomplete'}")
        for note in r["notes"]:
            lines.append(f"  {note}")
    return "\n".join(lines)
