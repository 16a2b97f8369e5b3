"""maple-agent: language-driven robotic grasping as typed tools."""

import os as _os
import sys as _sys

# Offscreen rendering needs a headless OpenGL: EGL (Mesa works on plain CPUs). MuJoCo reads
# this when it is first imported, so it is set here, before any room imports mujoco.
if _sys.platform.startswith("linux"):
    _os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
