"""The public API as a caller types it: type-checked by mypy in ``.ci/run``, never run.

A change to a public signature that breaks one of these calls fails the check, as it would
show in a caller's IDE. Collected by no test (its name does not start with ``test_``).
"""

from __future__ import annotations

from pathlib import Path

from maple_agent import Toolbox, World, read_episode, run_plan
from maple_agent.agent.runner import RunSummary
from maple_agent.episode.logged import Episode
from maple_agent.types import Observation


def public_api(log_dir: Path) -> None:
    world = World(image_size=(160, 120))
    world.reset(seed=3, split="seen", n_objects=2)
    observation: Observation = world.observe()
    toolbox = Toolbox(world, log_dir=log_dir, episode_id="typed", allow=["observe", "detect_grasp"])
    result: dict = toolbox.call("observe", {})
    summary: RunSummary = run_plan("plans/pick_and_lift.yaml", seed=3, world=world, log_dir=log_dir,
                                   vars={"query": "the red can"}, dry_run=True)
    episode: Episode = read_episode(log_dir / "typed.mcap")
    print(observation, result, summary.outcome, episode.steps)
    world.close()
