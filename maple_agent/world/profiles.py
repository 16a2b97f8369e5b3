"""How far each catalog type's middle sits below its top, as the overhead camera sees it.

Perception tells an open cup (the camera sees its floor) from a jar (a lid) or a can by
this "centre drop" (``perception.proposals.centre_drop``); its value per type, the table
``perception.grounding.CENTRE_DROPS``, is measured here from each type rendered alone on
the table at a few places under the camera: ``python -m maple_agent.world.profiles``.
"""

from __future__ import annotations

import json

import numpy as np

from maple_agent.perception.proposals import centre_drop, table_heights
from maple_agent.world.scene import CATALOG, ObjectSpec, SceneSpec
from maple_agent.world.world import World

PLACES = ((0.53, 0.0), (0.45, 0.15), (0.62, -0.15))  # under the camera, and off to two sides


def measure(world: World, type_name: str) -> float:
    """The median centre drop of ``type_name`` at scale 1 over ``PLACES``."""
    drops = []
    for x, y in PLACES:
        world.reset(seed=0, scene=SceneSpec("all", 0, (ObjectSpec(type_name, "grey", "medium", 1.0, x, y, 0.0),)))
        view = world.observe(("overhead",)).view("overhead")
        mask = view.instance_ids == world.ground_truth()[0].instance_id
        drops.append(centre_drop(mask, table_heights(view)))
    return float(np.median(drops))


def main() -> None:
    world = World()
    print(json.dumps({kind.name: round(measure(world, kind.name), 2) for kind in CATALOG}, indent=1))
    world.close()


if __name__ == "__main__":
    main()
