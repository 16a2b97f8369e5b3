"""maple-agent: language-driven robotic grasping as typed tools.

The public surface is small: ``World`` (the simulated tabletop), ``Toolbox`` (every skill as
a typed tool), ``run_plan`` (a plan file end to end) and ``read_episode`` (an MCAP log back
as typed steps). They are imported on first use, so ``import maple_agent`` stays cheap.
"""

import importlib as _importlib
import os as _os
import sys as _sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # what type checkers and IDEs see; at run time __getattr__ imports them
    from maple_agent.agent.runner import run_plan as run_plan
    from maple_agent.episode.reader import read_episode as read_episode
    from maple_agent.skills.toolbox import Toolbox as Toolbox
    from maple_agent.world.world import World as World

# Offscreen rendering needs a headless OpenGL: EGL (Mesa works on plain CPUs). MuJoCo reads
# this when it is first imported, so it is set here, before any room imports mujoco.
if _sys.platform.startswith("linux"):
    _os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

_PUBLIC = {
    "World": "maple_agent.world.world",
    "Toolbox": "maple_agent.skills.toolbox",
    "run_plan": "maple_agent.agent.runner",
    "read_episode": "maple_agent.episode.reader",
}
__all__ = list(_PUBLIC)


def __getattr__(name: str):
    if name in _PUBLIC:
        return getattr(_importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'maple_agent' has no attribute {name!r}")
