"""How each catalog type's top looks to the overhead camera: its centre drop and top offset.

Perception tells an open cup (the camera sees its floor) from a jar (a lid) or a can by
its "centre drop" (``perception.proposals.centre_drop``), and a wedge (its ridge along an
edge) from a pyramid or a cone (an apex in the middle) by its "top offset"
(``perception.proposals.top_offset``). Their values per type, the tables
``perception.grounding.CENTRE_DROPS`` and ``TOP_OFFSETS``, are measured here from each type
rendered alone on the table at a few places under the camera:
``python -m maple_agent.world.profiles``.
"""

from __future__ import annotations

import json

import numpy as np

from maple_agent.perception.proposals import ABOVE_TABLE, centre_drop, table_heights, top_offset
from maple_agent.world.scene import CATALOG, ObjectSpec, SceneSpec
from maple_agent.world.world import World

PLACES = ((0.53, 0.0), (0.45, 0.15), (0.62, -0.15))  # under the camera, and off to two sides


def measure(world: World, type_name: str) -> dict[str, float]:
    """The median centre drop and top offset of ``type_name`` at scale 1 over ``PLACES``."""
    drops, offsets = [], []
    for x, y in PLACES:
        world.reset(seed=0, scene=SceneSpec("all", 0, (ObjectSpec(type_name, "grey", "medium", 1.0, x, y, 0.0),)))
        view = world.observe(("overhead",)).view("overhead")
        heights = table_heights(view)
        mask = view.instance_ids == world.ground_truth()[0].instance_id
        drops.append(centre_drop(mask, heights))
        raised = mask & (np.nan_to_num(heights, nan=-1.0) > ABOVE_TABLE)  # as the source's regions are
        offsets.append(top_offset(view.point_cloud()[raised], heights[raised])[1])
    return {"centre_drop": float(np.median(drops)), "top_offset": float(np.median(offsets))}


def main() -> None:
    world = World()
    measured = {kind.name: measure(world, kind.name) for kind in CATALOG}
    world.close()
    print(json.dumps({feature: {name: round(m[feature], 2) for name, m in measured.items()} for feature in ("centre_drop", "top_offset")}, indent=1))


if __name__ == "__main__":
    main()
