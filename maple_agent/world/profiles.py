"""How each seen type's top, and each paint colour, looks to the overhead camera.

Perception tells an open cup (the camera sees its floor) from a jar (a lid) or a can by
its "centre drop" (``perception.proposals.centre_drop``), and a wedge (its ridge along an
edge) from a pyramid or a cone (an apex in the middle) by its "top offset"
(``perception.proposals.top_offset``). Their values per type, the tables
``perception.grounding.CENTRE_DROPS`` and ``TOP_OFFSETS``, are measured here from each type
rendered alone on the table at a few places under the camera:
``python -m maple_agent.world.profiles``. Only seen types are measured: these tables must
know nothing of a held-out type.

The same renders in each paint colour give the camera's colour response: the scene is lit
brighter than the paint, so a region's linear colour is about ``gain * paint + offset``,
clipped at 1 (pink reads nearly white, grey as a dim white); ``perception.colour_names``
maps every colour word through it before comparing it with what the camera saw.
"""

from __future__ import annotations

import json

import numpy as np

from maple_agent.perception.colour_names import srgb_to_linear
from maple_agent.perception.proposals import ABOVE_TABLE, centre_drop, regions, table_heights, top_offset
from maple_agent.world.scene import COLOURS, KNOWN_TYPES, ObjectSpec, SceneSpec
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


COLOUR_TYPES = ("box", "can", "ball", "mug")  # seen types with flat, round and hollow tops
CLIPPED = 0.98  # a channel this bright is clipped and says nothing of the gain


def measure_colour(world: World, colour: str) -> np.ndarray:
    """The median linear RGB the second source reads of objects painted ``colour`` (its regions' upper halves)."""
    medians = []
    for kind in COLOUR_TYPES:
        for x, y in PLACES:
            world.reset(seed=0, scene=SceneSpec("all", 0, (ObjectSpec(kind, colour, "medium", 1.0, x, y, 0.3),)))
            view = world.observe(("overhead",)).view("overhead")
            truth = view.instance_ids == world.ground_truth()[0].instance_id
            region = max(regions(view), key=lambda r: (r.mask & truth).sum())
            medians.append(np.median(srgb_to_linear(region.rgb / 255.0), axis=0))
    return np.median(medians, axis=0)


def camera_response(world: World) -> tuple[float, float]:
    """(gain, offset) of seen ≈ gain * paint + offset, fitted on every unclipped channel of every paint colour."""
    paint = np.concatenate([srgb_to_linear(np.array(c.rgb)) for c in COLOURS])
    seen = np.concatenate([measure_colour(world, c.name) for c in COLOURS])
    keep = seen < CLIPPED
    gain, offset = np.polyfit(paint[keep], seen[keep], 1)
    return float(gain), float(offset)


def main() -> None:
    world = World()
    measured = {kind.name: measure(world, kind.name) for kind in KNOWN_TYPES}
    gain, offset = camera_response(world)
    world.close()
    tables = {feature: {name: round(m[feature], 2) for name, m in measured.items()}
              for feature in ("centre_drop", "top_offset")}
    print(json.dumps({**tables, "camera_gain": round(gain, 3), "camera_offset": round(offset, 4)}, indent=1))


if __name__ == "__main__":
    main()
