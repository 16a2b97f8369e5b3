"""What feeds an episode log besides the recorder: the episode's id and file, the rate of
robot states, the package versions for its meta, and which line of code a log line came
from. The Toolbox, the writer process and the recorder share these.
"""

from __future__ import annotations

import re
import secrets
import sys
from datetime import datetime, timezone
from pathlib import Path

from maple_agent.errors import ToolInputError

# s of sim time between joint states and /tf during a motion: 10 Hz shows every motion
# (the slowest lasts ~1 s) at half the recorder's cost of 20 Hz, the largest part of it
# (`maple-agent bench logging --state-period 0.05` measures the other).
ROBOT_STATE_PERIOD = 0.1
DEFAULT_LOG_DIR = Path("logs")
_EPISODE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")  # also the middle of handles: obs-<id>-3


def new_episode_id() -> str:
    """A sortable, collision-free id: UTC time to the second plus 6 random hex digits."""
    return datetime.now(timezone.utc).strftime("%Y%m%d-%H%M%S") + "-" + secrets.token_hex(3)


def safe_episode_id(text: str) -> str:
    """``text`` if it is a plain file-name-safe id, else ``ToolInputError``.

    Letters, digits, ``_`` and ``-`` only, starting with a letter or digit, at most 64
    characters: no separators, no dots, no absolute paths, no NUL, so
    ``log_dir / f"{id}.mcap"`` can never leave the log folder. A trailing ``.mcap`` is
    dropped.
    """
    if not isinstance(text, str):
        raise ToolInputError(f"episode id must be a string, got {type(text).__name__}")
    candidate = text[:-5] if text.endswith(".mcap") else text
    if not _EPISODE_ID.match(candidate):
        raise ToolInputError(
            f"episode id {text!r} is not allowed: use 1-64 letters, digits, '_' or '-', "
            "starting with a letter or digit",
            hint="Pass a plain name such as 'pick-red-can-01', or leave it out for a generated one.",
        )
    return candidate


_LOG_PLUMBING: set = set()  # code objects that only pass log lines on


def log_plumbing(function):
    """Mark ``function`` as passing log lines on (``Toolbox.log``): a line's source is the
    code that called it, as ``logging`` skips its own frames."""
    _LOG_PLUMBING.add(function.__code__)
    return function


def caller_source() -> tuple[str, int]:
    """(file, line) of the code that logged: the caller of the function that calls this,
    past any ``log_plumbing``. Taken in the caller's process (a writer sees only its own)."""
    frame = sys._getframe(2)
    while frame.f_code in _LOG_PLUMBING and frame.f_back is not None:
        frame = frame.f_back
    return frame.f_code.co_filename, frame.f_lineno


def package_versions() -> dict[str, str]:
    """Versions of the packages an episode depends on (for ``/episode/meta``)."""
    from importlib.metadata import PackageNotFoundError, version

    names = ("maple-agent", "mujoco", "mink", "torch", "numpy", "pydantic", "jsonschema", "opencv-python-headless",
             "mcap", "foxglove-sdk")
    out = {}
    for name in names:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def episode_path(log_dir: str | Path, episode_id: str) -> Path:
    """Where ``episode_id``'s log goes inside ``log_dir`` (checked to stay inside it)."""
    folder = Path(log_dir).resolve()
    path = (folder / f"{safe_episode_id(episode_id)}.mcap").resolve()
    if path.parent != folder:  # belt and braces: the id check already rules this out
        raise ToolInputError(f"episode id {episode_id!r} would leave the log folder {folder}")
    return path



def claim_log_file(path: Path):
    """Create ``path`` for writing, never over another episode's log."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        return open(path, "xb")
    except FileExistsError:
        raise ToolInputError(f"an episode log already exists at {path}", hint="Use a new episode id.") from None
