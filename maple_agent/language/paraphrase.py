"""Held-out paraphrases: everyday phrasings and words the training grammar never says.

Written apart from ``language.phrasing``: no template, relation phrasing, spoken noun or
colour word here is in ``TRAIN``, and each has a word ``TRAIN`` never says (a test checks
both). Only the split built on it (``test-paraphrase`` in ``data.refgrasp_sim``) reads this
module: nothing trained, hand-set or swept may, or the split would measure nothing. Every
word still means what the catalog's word means, so a text is as true of its target as the
form it says; ``plain = 0`` says these words wherever there are any.
"""

from __future__ import annotations

from maple_agent.language.phrasing import Phrasing

HELD_OUT = Phrasing(
    templates=(
        "Would you mind passing me the {np}?",
        "Fetch the {np}, thanks.",
        "Kindly lift the {np}.",
        "Bring over the {np}.",
        "I want you to collect the {np}.",
        "Mind handing me the {np}?",
        "Let's have the {np}.",
        "Hey, snag the {np} for me.",
    ),
    relations={
        "leftmost": ("{np} at the left end", "{np} way over on the left"),
        "rightmost": ("{np} at the right end", "{np} way over on the right"),
        "nearest": ("{np} at the front of the table", "{np} at the near edge"),
        "furthest": ("{np} at the back of the table", "most distant {np}"),
        "tallest": ("{np} that stands tallest",),
        "shortest": ("stubbiest {np}", "least tall {np}"),
        "largest": ("bulkiest {np}", "chunkiest {np}"),
        "smallest": ("littlest {np}", "most compact {np}"),
        "left_of": ("{np} sitting to the left of {a}", "{np} off to the left of {a}"),
        "right_of": ("{np} sitting to the right of {a}", "{np} off to the right of {a}"),
        "behind": ("{np} tucked behind {a}", "{np} at the rear of {a}"),
        "in_front_of": ("{np} sitting in front of {a}", "{np} placed in front of {a}"),
        "next_to": ("{np} adjacent to {a}", "{np} neighbouring {a}"),
        "between": ("{np} sandwiched between {a} and {b}", "{np} flanked by {a} and {b}"),
    },
    generic_heads=("piece", "bit"),
    orders=("{head} which is {pred}", "{rest} {head} in {colour}"),
    nouns={
        "box": ("shoebox",),
        "block": ("dice",),
        "book": ("paperback",),
        "can": ("beer can", "pop can"),
        "tin": ("biscuit tin",),
        "puck": ("coaster",),
        "mug": ("travel mug",),
        "bottle": ("wine bottle",),
        "bowl": ("salad bowl",),
        "cone": ("safety cone",),
        "pill": ("lozenge",),
        "plate": ("platter",),
    },
    colours={
        "green": ("fern",),
        "blue": ("cornflower",),
        "yellow": ("canary", "sunflower"),
        "orange": ("pumpkin",),
        "pink": ("carnation",),
        "brown": ("cocoa",),
        "cyan": ("aqua",),
    },
    sizes={"small": ("mini",), "large": ("jumbo",)},
    shapes={"cylindrical": ("tubular",), "rectangular": ("oblong",)},
    plain=0.0,
)
