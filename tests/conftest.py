import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from maple_agent.world.world import World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()
