"""Whether an episode's log holds the whole episode: what a command tells its user at the end.

A log that failed mid-episode (its writer died, the disk filled) must not end in a bare
"SUCCESS" and exit status 0: the episode ran, but the record of it is short. The
count of logged steps is read from the file itself, as ``audit --recover`` will find it.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from maple_agent.episode import mcap_scan
from maple_agent.errors import MapleAgentError

LOG_FAILED_EXIT = 4  # the episode's own outcome was success, but its log is incomplete


@dataclass(frozen=True)
class LogStatus:
    """``ok``: every step is in the log. ``steps``: tool calls made; ``steps_logged``: those
    whose results are whole in the file; ``error``: the first logging failure."""

    path: str | None
    ok: bool
    steps: int
    steps_logged: int
    error: str | None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def describe(self) -> str:
        """One line for people; empty when the log is whole."""
        if self.ok:
            return ""
        where = f" in {self.path}" if self.path else ""
        recover = f"; `maple-agent audit {self.path} --recover` indexes what is there" if self.path else ""
        return f"LOG FAILED: {self.steps_logged} of {self.steps} steps are logged{where} ({self.error}){recover}"


def logged_steps(path: str | Path) -> int:
    """How many distinct steps have a whole ``/tool/result`` in the file (0 if it is unreadable)."""
    try:
        contents = mcap_scan.read(path)
    except MapleAgentError:
        return 0
    steps = set()
    for message in contents.messages:
        channel = contents.channels.get(message.channel_id)
        if channel is None or channel.topic != "/tool/result":
            continue
        try:
            step = json.loads(message.data).get("step")
        except (ValueError, AttributeError):
            continue
        if isinstance(step, int):
            steps.add(step)
    return len(steps)


def log_status(path: str | Path | None, steps: int, error: str | None) -> LogStatus:
    """The log's state after ``steps`` calls; the file is read only when logging failed."""
    if error is None:
        return LogStatus(None if path is None else str(path), True, steps, steps, None)
    return LogStatus(None if path is None else str(path), False, steps, 0 if path is None else logged_steps(path),
                     error)


def exit_code(outcome_code: int, status: LogStatus | None) -> int:
    """The outcome's exit status, or ``LOG_FAILED_EXIT`` where it would say success over a failed log."""
    return LOG_FAILED_EXIT if outcome_code == 0 and status is not None and not status.ok else outcome_code
