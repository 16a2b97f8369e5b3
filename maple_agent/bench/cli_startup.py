"""Benchmark: how long the command line takes to answer ``--help`` and a missing file.

A user's first contact is ``maple-agent --help`` and a typo; both should answer before
anything heavy loads (goal: ≤ 0.5 s each). Each command runs in a fresh process, the
median of ``runs`` kept, this tree's CLI and the baseline's alternating so they share the
machine's load. The baseline is the CLI before ``maple_agent/cli/`` (the parent of the
commit that removed ``maple_agent/cli.py``, or HEAD while that is uncommitted), extracted
with ``git archive`` (without the weights) into a temporary folder and run the same way:
``python -c 'from maple_agent.cli import main; main()' ARGS`` with PYTHONPATH on that tree,
from a neutral working folder; second-level verbs (``eval perception --help``) are timed in
this tree only. The figures record which files were imported.

``maple-agent bench cli --json``
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GOAL_S = 0.5
CALL = "import sys; from maple_agent.cli import main; sys.exit(main())"
WHERE = "import maple_agent.cli as c; print(c.__file__)"


def _verbs(parser) -> dict:
    return next((a.choices for a in parser._actions if a.choices and hasattr(a, "add_parser")), {})


def commands() -> list[list[str]]:
    """``--help``, each verb's ``--help``, and an audit of a missing file (both trees time these)."""
    from maple_agent.cli import build_parser

    return [["--help"], *([verb, "--help"] for verb in _verbs(build_parser())), ["audit", "/nonexistent"]]


def nested() -> list[list[str]]:
    """Each second-level verb's ``--help`` (``eval perception``, ``audit recover``…): this tree only."""
    from maple_agent.cli import build_parser

    return [[verb, sub, "--help"] for verb, parser in _verbs(build_parser()).items() for sub in _verbs(parser)]


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], check=True, capture_output=True, text=True).stdout.strip()


def baseline_revision(root: Path) -> str:
    """The last commit whose CLI was ``maple_agent/cli.py``."""
    if (
        subprocess.run(
            ["git", "-C", str(root), "cat-file", "-e", "HEAD:maple_agent/cli.py"], capture_output=True
        ).returncode
        == 0
    ):
        return _git(root, "rev-parse", "HEAD")
    removed = _git(root, "rev-list", "-1", "HEAD", "--", "maple_agent/cli.py")
    return _git(root, "rev-parse", f"{removed}^")


def extract(root: Path, revision: str, into: Path) -> Path:
    archive = subprocess.run(
        ["git", "-C", str(root), "archive", revision, "maple_agent", ":(exclude)maple_agent/checkpoints/*.pt"],
        check=True,
        capture_output=True,
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def _time(tree: Path, argv: list[str], cwd: Path) -> tuple[float, int]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", CALL, *argv], cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    return time.perf_counter() - start, done.returncode


def _imported(tree: Path, cwd: Path) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run(
        [sys.executable, "-c", WHERE], cwd=cwd, env=env, capture_output=True, text=True
    ).stdout.strip()


def run(runs: int = 3, baseline: str | None = None, out_dir: str | Path | None = "bench_out") -> dict:
    """Time every command ``runs`` times in this tree and in ``baseline`` (a git revision; None: the
    default one; ``"none"``: skip it); write cli.json and cli.md under ``out_dir``."""
    here = Path(__file__).resolve().parents[2]
    trees = {"this": here}
    revision = None
    with tempfile.TemporaryDirectory(prefix="maple-bench-cli-") as tmp:
        neutral = Path(tmp) / "cwd"
        neutral.mkdir()
        if baseline != "none":
            revision = (
                _git(here, "rev-parse", baseline)
                if baseline and baseline != "HEAD-before-cli"
                else baseline_revision(here)
            )
            trees["baseline"] = extract(here, revision, Path(tmp))
        imported = {name: _imported(tree, neutral) for name, tree in trees.items()}
        times: dict[str, dict[str, list[float]]] = {name: {} for name in trees}
        codes: dict[str, dict[str, int]] = {name: {} for name in trees}
        for _ in range(runs):
            for argv in commands() + nested():
                key = " ".join(argv)
                for name, tree in (
                    trees.items() if len(argv) < 3 else [("this", here)]
                ):  # alternate: both see the same load
                    seconds, code = _time(tree, argv, neutral)
                    times[name].setdefault(key, []).append(seconds)
                    codes[name][key] = code
    rows = []
    for key, seconds in times["this"].items():
        row = {
            "command": f"maple-agent {key}",
            "median_s": round(statistics.median(seconds), 4),
            "exit": codes["this"][key],
            "meets_goal": statistics.median(seconds) <= GOAL_S,
        }
        if key in times.get("baseline", {}):
            old = statistics.median(times["baseline"][key])
            row |= {
                "baseline_median_s": round(old, 4),
                "baseline_exit": codes["baseline"][key],
                "speedup": round(old / max(statistics.median(seconds), 1e-9), 1),
            }
        rows.append(row)
    figures = {
        "benchmark": "cli",
        "runs": runs,
        "goal_s": GOAL_S,
        "python": sys.executable,
        "baseline_revision": revision,
        "imported": imported,
        "max_median_s": max(r["median_s"] for r in rows),
        "meets_goal": all(r["meets_goal"] for r in rows),
        "rows": rows,
    }
    if out_dir is not None:
        write_report(Path(out_dir), figures)
    return figures


def write_report(out_dir: Path, figures: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    base = figures["baseline_revision"]
    lines = [
        "| command | median s | exit | "
        + (f"baseline {base[:10]} s | speed-up | " if base else "")
        + f"≤ {GOAL_S} s |",
        "|---|---|---|" + ("---|---|" if base else "") + "---|",
    ]
    for r in figures["rows"]:
        old = (
            (f" {r['baseline_median_s']:.3f} | {r['speedup']:.0f}× |" if "speedup" in r else " – | – |") if base else ""
        )
        lines.append(
            f"| `{r['command']}` | {r['median_s']:.3f} | {r['exit']} |{old} {'yes' if r['meets_goal'] else 'no'} |"
        )
    lines += [
        "",
        f"Fresh processes, median of {figures['runs']}, this tree and the baseline alternating; "
        f"each `python -c 'from maple_agent.cli import main; main()' ARGS` with PYTHONPATH on its tree. "
        f"Imported: {', '.join(f'{k} {v}' for k, v in figures['imported'].items())}.",
    ]
    (out_dir / "cli.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out_dir / "cli.json").write_text(json.dumps(figures, indent=1) + "\n", encoding="utf-8")
