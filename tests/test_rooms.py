"""Each room knows only the rooms below it: every import of every module, read from its source.

Read with ``ast``, never imported, so an import inside a function counts as much as one at
the top. The order, from the bottom, is the design's (``DESIGN.md``), with ``episode``
below ``skills`` (the Toolbox feeds the recorder). A room's ``commands.py`` holds its verbs
of the shell, which only ``cli`` imports: it counts as part of ``cli``.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "maple_agent"
ORDER = (
    ("errors", "types"),
    ("language",),
    ("world",),
    ("control",),
    ("perception",),
    ("data",),
    ("training",),
    ("episode",),
    ("skills",),
    ("agent",),
    ("bench", "cli", "mcp_server"),
)
LEVEL = {room: level for level, rooms in enumerate(ORDER) for room in rooms}
# Perception is pure: arrays in, arrays and dataclasses out, words from the language layer;
# no simulator, no data generator, no motion, so it runs unchanged on a real camera's frames.
PURE = {"perception": {"errors", "types", "language"}}
# Imports against the order, each with why it stays; an entry no longer needed fails too.
ALLOWED_UPWARD = {
    ("world/profiles.py", "perception"): "the calibration script measures perception's features on the world's renders",
    ("skills/toolbox.py", "agent"): "tools/ holds the plan file's schema beside the tools' manifests",
}


def room_of(path: Path) -> str:
    parts = path.relative_to(PACKAGE).parts
    if len(parts) > 1 and parts[-1] == "commands.py":
        return "cli"
    return parts[0].removesuffix(".py")


def imported_rooms(path: Path) -> set[str]:
    """The rooms of ``maple_agent`` a module imports, anywhere in it."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        if isinstance(node, ast.ImportFrom) and node.level:
            package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[: -node.level])
            names = [package + "." + (node.module or "")]
        found |= {name.split(".")[1] for name in names if name.startswith("maple_agent.")}
    return found


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or p.parent != PACKAGE)


def test_every_module_belongs_to_a_room_of_the_order():
    assert {room_of(p) for p in modules()} <= set(LEVEL)


def test_no_room_imports_a_room_above_it():
    upward, used = [], set()
    for path in modules():
        here, name = room_of(path), path.relative_to(PACKAGE).as_posix()
        for room in imported_rooms(path) - {here}:
            if LEVEL[room] <= LEVEL[here]:
                continue
            if (name, room) in ALLOWED_UPWARD:
                used.add((name, room))
            else:
                upward.append(f"{name} ({here}) imports {room}")
    assert not upward, upward
    assert used == set(ALLOWED_UPWARD), f"no longer needed: {set(ALLOWED_UPWARD) - used}"


def test_perception_imports_neither_the_world_nor_data_nor_control_nor_skills():
    for room, allowed in PURE.items():
        for path in (PACKAGE / room).rglob("*.py"):
            assert imported_rooms(path) - {room} <= allowed, (f"{path.name} imports "
                                                              f"{imported_rooms(path) - {room} - allowed}")
