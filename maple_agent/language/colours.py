"""Colour words: the names people use for colours, and the sRGB each one means.

The lexicon is the xkcd colour survey (949 names people actually use, CC0) plus the CSS
named colours, so "crimson", "navy", "teal" or "burnt orange" are words of the language
although the grasp network never read them. What a colour looks like to a camera is
perception's business (``perception.colour_names``); here a colour word is a name and the
paint it names.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

from maple_agent.errors import ToolInputError

BASIC_NAMES = ("black", "white", "red", "green", "yellow", "blue", "brown", "purple", "pink", "orange", "grey")
# Berlin and Kay's eleven basic colour terms: what a reader of a log calls a patch's colour


@dataclass(frozen=True)
class ColourName:
    """A colour word as said (lower case, one space between words, 'gray' spelt 'grey') and its sRGB in [0, 1]."""

    name: str
    rgb: tuple[float, float, float]


def normalise(name: str) -> str:
    return " ".join(re.findall(r"[a-z]+", name.lower().replace("gray", "grey")))


@lru_cache(maxsize=1)
def lexicon() -> dict[str, ColourName]:
    """Every colour name of the lexicon, by its normalised spelling."""
    from matplotlib.colors import CSS4_COLORS, XKCD_COLORS, to_rgb

    names: dict[str, ColourName] = {}
    for table in (CSS4_COLORS, XKCD_COLORS):  # the survey's reading wins over CSS's
        for raw, hex_value in table.items():
            name = normalise(raw.removeprefix("xkcd:"))
            if name:
                names[name] = ColourName(name, tuple(float(c) for c in to_rgb(hex_value)))
    return names


@lru_cache(maxsize=1)
def _longest_name() -> int:
    return max(len(n.split()) for n in lexicon())


def find_colour_words(words: list[str]) -> list[tuple[int, int, ColourName]]:
    """Colour names in a word list, longest first: (start, end, name) spans that do not overlap."""
    names = lexicon()
    found, i = [], 0
    while i < len(words):
        for n in range(min(_longest_name(), len(words) - i), 0, -1):
            phrase = " ".join(words[i : i + n]).replace("gray", "grey")
            if phrase in names:
                found.append((i, i + n, names[phrase]))
                i += n
                break
        else:
            i += 1
    return found


def colour_name(name: str) -> ColourName:
    """The lexicon's entry for ``name``; a typed error for a word that names no colour."""
    word = lexicon().get(normalise(name))
    if word is None:
        raise ToolInputError(f"unknown colour name {name!r}",
                             hint="use a common colour word, e.g. 'red', 'navy', 'teal'")
    return word
