"""Free phrasing and the held-out paraphrases: every text says its form, and the two word lists never meet."""

from __future__ import annotations

import ast
import re
from itertools import product
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import CSS4_COLORS, XKCD_COLORS, to_rgb

from maple_agent.data.expressions import (
    ANCHORED,
    DENOTATIONS,
    RELATIONS,
    SIZE_WORDS,
    UNSEEN_COLOUR_WORDS,
    VOCABULARY,
    Anchor,
    Description,
    SceneFacts,
    describe,
    tokenize,
)
from maple_agent.data.refgrasp_sim import CATALOG_SPLIT, SPLIT_SEED_OFFSET, compose_scene, scene_samples
from maple_agent.language.paraphrase import HELD_OUT
from maple_agent.language.phrasing import PLAIN_ORDER, TRAIN, VAL, Phrasing, say
from maple_agent.perception.colour_names import delta_e, linear_to_lab, srgb_to_linear
from maple_agent.types import Pose
from maple_agent.world.scene import CATALOG, COLOURS, KNOWN_TYPES
from maple_agent.world.world import ObjectState

PACKAGE = Path(__file__).resolve().parents[1] / "maple_agent"
PHRASINGS = {"train": TRAIN, "val": VAL, "held-out": HELD_OUT}
SHAPES = {t.shape for t in CATALOG if t.shape}
COLOUR_NAMES = {c.name for c in COLOURS}


def states_of(spec) -> list[ObjectState]:
    """A composed scene as ground truth, without physics: objects stay where they were placed."""
    return [ObjectState(i, f"object{i}", o.type_name, o.type.family, o.colour, o.size_label, o.dims,
                        Pose([o.x, o.y, o.dims[2] / 2])) for i, o in enumerate(spec.objects, start=1)]


# -- a reader of what a phrasing says: every way a text can be read, back in the catalog's words --------


def _tokens(text: str) -> list[str]:
    return re.findall(r"\{\w+\}|[\w']+|[^\w\s]", text.lower())


def _inverse(catalog_words, more) -> dict[str, str]:
    """Said words → the catalog word they mean; no word may mean two."""
    meaning = {w: w for w in catalog_words}
    for word, others in more.items():
        for other in others:
            assert meaning.setdefault(other, word) == word, f"{other!r} would mean both {meaning[other]!r} and {word!r}"
    return meaning


class Reader:
    """Parses a text the way ``say`` builds it, returning every reading (none lost, none added)."""

    def __init__(self, phrasing: Phrasing) -> None:
        self.phrasing = phrasing
        self.nouns = _inverse(DENOTATIONS, phrasing.nouns)
        self.colours = _inverse(COLOUR_NAMES, phrasing.colours)
        self.sizes = _inverse(SIZE_WORDS, phrasing.sizes)
        self.shapes = _inverse(SHAPES, phrasing.shapes)
        self.heads = set(phrasing.generic_heads)
        self._read: dict[tuple, set[tuple]] = {}
        assert not self.heads & set(self.nouns)

    def _match(self, pattern: str, words: list[str], fields) -> list[dict]:
        """Every way ``words`` fill ``pattern``; ``fields`` reads each field's words (a set of readings)."""
        pieces = _tokens(pattern)

        def walk(i: int, j: int, found: dict) -> list[dict]:
            if i == len(pieces):
                return [found] if j == len(words) else []
            piece = pieces[i]
            if not piece.startswith("{"):
                return walk(i + 1, j + 1, found) if j < len(words) and words[j] == piece else []
            name = piece[1:-1]
            out = []
            for end in range(j, len(words) + 1):
                for reading in fields[name](words[j:end]):
                    out += walk(i + 1, end, {**found, name: reading})
            return out

        return walk(0, 0, {})

    def _modifiers(self, words: list[str], tables: tuple[dict, ...], joiner: str | None = None) -> set[tuple]:
        """Readings of ``words`` as words of some of ``tables``, in their order (``joiner`` between
        two): one entry per table, None where it is not said."""
        if not words:
            return {(None,) * len(tables)}
        out = set()
        for i, table in enumerate(tables):
            for end in range(1, len(words) + 1):
                said, rest = " ".join(words[:end]), words[end:]
                if said not in table:
                    continue
                if rest and joiner is not None:
                    if rest[0] != joiner or len(rest) == 1:
                        continue
                    rest = rest[1:]
                out |= {(None,) * i + (table[said],) + r for r in self._modifiers(rest, tables[i + 1:], joiner)}
        return out

    def noun_phrase(self, words: list[str]) -> set[tuple]:
        """(noun, colour, size, shape) readings of a target's phrase; a generic head reads as noun None."""
        key = tuple(words)
        if key not in self._read:
            self._read[key] = self._noun_phrase(words)
        return self._read[key]

    def _noun_phrase(self, words: list[str]) -> set[tuple]:
        heads = {**self.nouns, **dict.fromkeys(self.heads)}
        modifiers = (self.sizes, self.colours, self.shapes)
        fields = {
            "head": lambda w: {heads[" ".join(w)]} if " ".join(w) in heads else set(),
            "adj": lambda w: self._modifiers(w, modifiers),
            "pred": lambda w: {r for r in self._modifiers(w, modifiers, "and") if any(r)},
            "rest": lambda w: {(s, None, h) for s, h in self._modifiers(w, (self.sizes, self.shapes))},
            "colour": lambda w: {(None, self.colours[" ".join(w)], None)} if " ".join(w) in self.colours else set(),
        }
        out = set()
        for order in (PLAIN_ORDER, *self.phrasing.orders):
            for found in self._match(order, words, fields):
                said = [found[k] for k in ("adj", "pred", "rest", "colour") if k in found]
                size, colour, shape = (next((m[i] for m in said if m[i] is not None), None) for i in range(3))
                out.add((found["head"], colour, size, shape))
        return out

    def anchor(self, words: list[str]) -> set[tuple]:
        """(noun, colour) readings of an anchor, always "the [colour] noun" ("object": a novel one's)."""
        nouns = {**self.nouns, "object": "object"}
        rest = words[1:] if words[:1] == ["the"] else []
        out = set()
        for k in range(len(rest)):
            colour, noun = " ".join(rest[:k]), " ".join(rest[k:])
            if noun in nouns and (k == 0 or colour in self.colours):
                out.add((nouns[noun], self.colours[colour] if k else None))
        return out

    def read(self, text: str) -> set[tuple]:
        """Every (noun, colour, size, shape, relation, anchors) the text can mean."""
        words = _tokens(text)
        out = set()
        for template in self.phrasing.templates:
            for found in self._match(template, words, {"np": lambda w: [w]}):
                out |= {(*np, None, ()) for np in self.noun_phrase(found["np"])}
                for relation, phrases in self.phrasing.relations.items():
                    fields = {"np": self.noun_phrase, "a": self.anchor, "b": self.anchor}
                    for phrase in phrases:
                        for got in self._match(phrase, found["np"], fields):
                            anchors = tuple(got[k] for k in "ab" if k in got)
                            out.add((*got["np"], relation, anchors))
        return out


def meaning(form: Description) -> tuple:
    return (form.noun, form.colour, form.size, form.shape, form.relation,
            tuple((a.noun, a.colour) for a in form.anchors))


READERS = {name: Reader(p) for name, p in PHRASINGS.items()}


# -- every text says its form, and so is true of its target ----------------------------------------------


@pytest.mark.parametrize("name", PHRASINGS)
def test_every_said_text_reads_back_as_its_form_alone(name):
    """On many composed scenes: each minimal form of each target, said a few times, has one
    reading, the form itself, which picks out the target and nothing else."""
    phrasing, reader = PHRASINGS[name], READERS[name]
    splits = {"held-out": ("test-seen",), "val": ("val",)}.get(name, ("train", "test-unseen", "test-novel"))
    rng = np.random.default_rng(0)
    said = 0
    for split, seed in product(splits, range(30 // len(splits))):
        objects = states_of(compose_scene(split, SPLIT_SEED_OFFSET[split] + seed))
        facts = SceneFacts(objects)
        for obj in objects:
            forms = describe(objects, obj.instance_id)
            for form in [forms[i] for i in rng.permutation(len(forms))[:6]]:
                assert facts.identifies(form, facts.index(obj.instance_id))
                for _ in range(2):
                    text = say(form, rng, phrasing)
                    assert reader.read(text) == {meaning(form)}, text
                    said += 1
    assert said > 300


@pytest.mark.parametrize("name", PHRASINGS)
def test_say_covers_every_relation_and_every_phrasing_of_it(name):
    phrasing, reader = PHRASINGS[name], READERS[name]
    assert set(phrasing.relations) == set(RELATIONS)
    box, tin = Anchor(2, "box", "blue"), Anchor(3, "tin")
    rng = np.random.default_rng(1)
    for relation in RELATIONS:
        anchors = (box, tin) if relation == "between" else (box,) if relation in ANCHORED else ()
        form = Description("can", colour="red", relation=relation, anchors=anchors)
        texts = {say(form, rng, phrasing) for _ in range(60)}
        assert all(reader.read(t) == {meaning(form)} for t in texts), texts
        for phrase in phrasing.relations[relation]:
            core = re.sub(r"\{np\}|\{a\}.*|\{b\}", "", phrase).strip()
            assert any(core in t for t in texts), (relation, phrase)


def test_a_word_order_never_changes_what_is_said():
    rng = np.random.default_rng(2)
    generic = Description(None, colour="green", shape="round", relation="leftmost")
    texts = {say(generic, rng) for _ in range(80)}
    assert any("that is" in t for t in texts) and any(" one" in t for t in texts), texts
    assert all(READERS["train"].read(t) == {meaning(generic)} for t in texts)


# -- the held-out lists are written apart --------------------------------------------------------------


def _relation_phrases(phrasing: Phrasing) -> set[str]:
    return {p for phrases in phrasing.relations.values() for p in phrases}


def _spoken(table) -> set[str]:
    return {w for words in table.values() for w in words}


@pytest.mark.parametrize("apart, other", [("held-out", "train"), ("val", "train"), ("val", "held-out")])
def test_the_paraphrase_lists_share_no_entry_with_each_other_or_training(apart, other):
    """A failure names only the shared entries: the held-out lists stay unread by whoever runs the tests."""
    held, trained = PHRASINGS[apart], PHRASINGS[other]
    shared = {
        "templates": set(held.templates) & set(trained.templates),
        "relations": _relation_phrases(held) & _relation_phrases(trained),
        "orders": set(held.orders) & {PLAIN_ORDER, *trained.orders},
        "generic heads": set(held.generic_heads) & set(trained.generic_heads),
    }
    for table in ("nouns", "colours", "sizes", "shapes"):
        said = _spoken(getattr(held, table))
        assert said, table
        shared[table] = said & _spoken(getattr(trained, table))
    shared = {table: sorted(entries) for table, entries in shared.items() if entries}
    assert not shared, shared
    assert not _spoken(held.nouns) & set(DENOTATIONS) and not _spoken(held.colours) & COLOUR_NAMES
    assert held.plain == 0.0, "a paraphrase split says its own words wherever it has some"


def test_the_held_out_content_words_appear_nowhere_in_what_training_says():
    """Nouns, colour words, heads, size and shape words: every held-out word (but a catalog noun
    inside one, "can" of "beer can") is one the training data never says; each held-out relation
    phrasing and template has a key word of its own, never said in training either."""
    catalog = {w for noun in DENOTATIONS for w in noun.split()}
    content = {w for table in (HELD_OUT.nouns, HELD_OUT.colours, HELD_OUT.sizes, HELD_OUT.shapes)
               for said in _spoken(table) for w in tokenize(said)} | set(HELD_OUT.generic_heads)
    content -= catalog
    trained_too = sorted(content & set(VOCABULARY))
    assert content and not trained_too, trained_too
    no_own_word = [n for n, said in enumerate((*sorted(_relation_phrases(HELD_OUT)), *HELD_OUT.templates))
                   if not set(tokenize(re.sub(r"\{\w+\}", " ", said))) - set(VOCABULARY)]
    assert not no_own_word, (f"{len(no_own_word)} held-out phrasings say only trained words (their indices: "
                             f"{no_own_word})")
    assert not set(UNSEEN_COLOUR_WORDS.values()) & set(VOCABULARY), ("their benchmark's colour words are never trained "
                                                                     "either")
    assert not set(UNSEEN_COLOUR_WORDS.values()) & _spoken(HELD_OUT.colours)


def test_only_the_split_builder_imports_the_held_out_paraphrases():
    importers = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, (ast.Import, ast.ImportFrom)) else []
            module = node.module if isinstance(node, ast.ImportFrom) and node.module else ""
            if ("maple_agent.language.paraphrase" in {module, *names}
                    or (module == "maple_agent.language" and "paraphrase" in names)):
                importers.add(path.relative_to(PACKAGE).as_posix())
    assert importers == {"data/refgrasp_sim.py"}


def test_no_other_source_lists_a_held_out_phrase_or_word():
    """A parser's table or a swept setting that named a held-out word would make the split measure nothing."""
    words = _spoken(HELD_OUT.nouns) | _spoken(HELD_OUT.colours) | _spoken(HELD_OUT.sizes) | _spoken(HELD_OUT.shapes)
    words |= set(HELD_OUT.generic_heads)
    cores = {max((" ".join(piece.split()) for piece in re.split(r"\{\w+\}", p)), key=len)
             for p in _relation_phrases(HELD_OUT)}
    for path in PACKAGE.rglob("*.py"):
        if path.name == "paraphrase.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                text = " ".join(tokenize(node.value))
                assert text not in words, f"{path.name} lists {text!r}"
                assert not any(f" {c} " in f" {text} " for c in cores), f"{path.name}: {node.value[:60]!r}"


# -- every word means what the catalog's word means ---------------------------------------------------


@pytest.mark.parametrize("name", PHRASINGS)
def test_spoken_nouns_name_exactly_one_seen_type_and_no_other(name):
    known = {t.name for t in KNOWN_TYPES}
    for noun, spoken in PHRASINGS[name].nouns.items():
        (kind,) = DENOTATIONS[noun]
        assert kind in known, f"{noun!r}: spoken nouns are given for seen types only"
        for said in spoken:
            words = set(said.split())
            assert all(DENOTATIONS.get(w, {kind}) == {kind} for w in words), f"{said!r} names another type"
            assert not words & (COLOUR_NAMES | set(SIZE_WORDS) | {w for s in SHAPES for w in s.split()}), said
            assert said not in DENOTATIONS


@pytest.mark.parametrize("name", PHRASINGS)
def test_colour_words_name_their_scene_colour(name):
    """By the xkcd survey (or CSS): each extra colour word is nearest the scene colour it is listed under."""
    lab = {c.name: linear_to_lab(srgb_to_linear(np.array(c.rgb))) for c in COLOURS}
    for colour, words in PHRASINGS[name].colours.items():
        for word in words:
            assert word not in UNSEEN_COLOUR_WORDS.values()
            named = XKCD_COLORS.get(f"xkcd:{word}") or CSS4_COLORS[word]
            said = linear_to_lab(srgb_to_linear(np.array(to_rgb(named))))
            ranked = sorted(lab, key=lambda c: float(delta_e(said, lab[c])))
            assert ranked[0] == colour, (word, ranked[:2])
            assert float(delta_e(said, lab[ranked[1]]) - delta_e(said, lab[colour])) > 5.0, word


# -- the test-paraphrase split ---------------------------------------------------------------------------


def test_test_paraphrase_says_test_seens_samples_in_other_words(world):
    assert CATALOG_SPLIT["test-paraphrase"] == CATALOG_SPLIT["test-seen"]
    assert SPLIT_SEED_OFFSET["test-paraphrase"] == SPLIT_SEED_OFFSET["test-seen"]
    for seed in range(3):
        scene = SPLIT_SEED_OFFSET["test-seen"] + seed
        seen, paraphrased = scene_samples(world, "test-seen", scene), scene_samples(world, "test-paraphrase", scene)
        assert len(seen) == len(paraphrased) > 0
        for a, b in zip(seen, paraphrased):
            assert (a["target"], a["form"], a["band"]) == (b["target"], b["form"], b["band"])
            np.testing.assert_array_equal(a["mask"], b["mask"])
            np.testing.assert_array_equal(a["rects"], b["rects"])
            assert a["text"] != b["text"]  # no template is shared
            assert READERS["held-out"].read(b["text"]) == {meaning(Description.from_json(b["form"]))}, b["text"]
