"""Queries whose referent is not in the scene: "the red can" where no can is red.

Three kinds, drawn equally often: a type the scene lacks ("the mug"), a present type in a colour
none of its instances has ("the green can" beside a red can), and a colour nothing has ("the
pink object"). Nouns come from the types a split may name, so a val query never says a
test-unseen type's name. Truth is read from the scene's spec, which is what the objects are.
"""

from __future__ import annotations

import numpy as np

from maple_agent.data.expressions import DENOTATIONS, Description, nouns_for
from maple_agent.language.phrasing import GRAMMAR, say
from maple_agent.world.scene import COLOURS, KNOWN_TYPES, TYPES, ObjectType, SceneSpec, types_in_split

KINDS = ("type", "colour", "generic")


def nameable_types(catalog_split: str) -> tuple[ObjectType, ...]:
    """What a query on a scene of ``catalog_split`` may name: the known types and the split's own named ones."""
    own = tuple(t for t in types_in_split(catalog_split) if t.name in TYPES)
    return tuple({t.name: t for t in (*KNOWN_TYPES, *own)}.values())


def _matches(form: Description, scene: SceneSpec) -> bool:
    """Whether any object of the scene fits the description's noun and colour."""
    types = DENOTATIONS[form.noun] if form.noun is not None else None
    return any((types is None or o.type_name in types) and (form.colour is None or o.colour == form.colour)
               for o in scene.objects)


def absent_description(scene: SceneSpec, rng: np.random.Generator, types: tuple[ObjectType, ...]) -> Description | None:
    """A noun and/or colour description that fits no object of ``scene``: of a kind drawn at
    random, or of the next kind when that one has none here; None when no kind has one."""
    colours = [c.name for c in COLOURS]
    nameable = [t for t in types if t.graspable]
    present = {o.type_name for o in scene.objects}
    first = int(rng.integers(len(KINDS)))
    for kind in KINDS[first:] + KINDS[:first]:
        if kind == "generic":
            options = [Description(None, colour=c) for c in colours]
        else:
            pool = [t for t in nameable if (t.name in present) == (kind == "colour")]
            options = [Description(noun, colour=c) for t in pool for noun in nouns_for(t.name)
                       for c in (colours if kind == "colour" else (None, *colours))]
        options = [f for f in options if not _matches(f, scene)]
        if options:
            return options[rng.integers(len(options))]
    return None


def absent_query(scene: SceneSpec, rng: np.random.Generator, types: tuple[ObjectType, ...]) -> str | None:
    """An instruction about something the scene does not hold, said in the first grammar
    (the presence model's settings were swept on it)."""
    form = absent_description(scene, rng, types)
    return say(form, rng, GRAMMAR) if form is not None else None
