import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from maple_agent.world.world import World


@pytest.fixture(scope="module")
def world():
    """One world per test module (building one takes a while), on a four-object seen scene;
    a test that needs another scene resets it."""
    w = World()
    w.reset(seed=10, split="seen", n_objects=4)
    yield w
    w.close()


@pytest.fixture(scope="session")
def checkpoint_path():
    """The shipped MapleGrasp checkpoint: tests of perception use the real model."""
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint

    path = shipped_checkpoint()
    assert path.is_file(), f"the shipped checkpoint is missing at {path}"
    return path


class FakeRecorder:
    """List-backed stand-in for the episode recorder: every hook appends (name, args)."""

    def __init__(self) -> None:
        self.events: list[tuple[str, tuple]] = []

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args: self.events.append((name, args))

    def of(self, name: str) -> list[tuple]:
        return [args for event, args in self.events if event == name]

    def logs(self, level: str | None = None) -> list[str]:
        return [message for lvl, message in self.of("log") if level in (None, lvl)]
