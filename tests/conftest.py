import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from maple_agent.world.world import World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


@pytest.fixture(scope="session")
def checkpoint_path():
    """The shipped MapleGrasp checkpoint: tests of perception use the real model."""
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint

    path = shipped_checkpoint()
    assert path.is_file(), f"the shipped checkpoint is missing at {path}"
    return path
