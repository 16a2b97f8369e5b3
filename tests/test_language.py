"""The language layer: what the generator says is read back, new words are read, bad input is typed."""

from __future__ import annotations

import re
import string

import numpy as np
import pytest

from maple_agent.data.expressions import Description, describe, refer
from maple_agent.errors import ToolInputError
from maple_agent.language import vocabulary
from maple_agent.language.catalog import CATALOG, COLOURS, VAL_UNSEEN_TYPES
from maple_agent.language.paraphrase import HELD_OUT
from maple_agent.language.phrasing import GRAMMAR, TRAIN, say
from maple_agent.language.reference import NounPhrase, Reference, parse, wording
from maple_agent.language.vocabulary import EVERY, KNOWN
from maple_agent.perception.grounding import ground
from maple_agent.perception.proposals import Region
from maple_agent.types import Pose
from maple_agent.world.scene import sample_scene
from maple_agent.world.world import ObjectState

TEMPLATE_WORDS = frozenset(w for t in TRAIN.templates for w in re.findall(r"[a-z]+", t.lower().replace("{np}", " ")))


def objects_of(seed: int, split: str) -> list[ObjectState]:
    """A seeded layout's objects as the grammar sees them (as placed; no physics needed)."""
    scene = sample_scene(seed, split, 3 + seed % 6)
    return [ObjectState(i, f"object{i}", o.type_name, o.type.family, o.colour, o.size_label, o.dims,
                        Pose(np.array([o.x, o.y, o.dims[2] / 2])), o.shape_id)
            for i, o in enumerate(scene.objects, start=1)]


def said_colour(phrase: NounPhrase, colour: str | None) -> bool:
    """The phrase's colour word is the scene colour or one the phrasing lists under it ("scarlet": red)."""
    if colour is None:
        return phrase.colour is None
    return phrase.colour is not None and phrase.colour.name in (colour, *TRAIN.colours.get(colour, ()))


def reads_back(reference: Reference, form: Description) -> bool:
    target = reference.target
    anchors_match = len(reference.anchors) == len(form.anchors) and all(
        a.noun == (None if b.noun == "object" else b.noun) and said_colour(a, b.colour) and not a.unread
        for a, b in zip(reference.anchors, form.anchors))
    return (target.noun == form.noun and target.generic == (form.noun is None) and said_colour(target, form.colour)
            and (target.size, target.shape, reference.relation) == (form.size, form.shape, form.relation)
            and target.unknown_noun is None and set(target.unread) <= TEMPLATE_WORDS and anchors_match)


# -- what the generator says is read back ---------------------------------------------------------
@pytest.mark.parametrize("split, words", [("all", EVERY), ("novel", EVERY), ("seen", KNOWN)])
def test_every_generated_expression_reads_back_as_its_form(split, words):
    rng = np.random.default_rng(0)
    said = 0
    for seed in range(40 if split == "all" else 15):
        objects = objects_of(seed, split)
        for obj in objects:
            for expression in refer(objects, obj.instance_id, rng, k=3):
                reference = parse(expression.text, words)
                assert reads_back(reference, expression.form), (expression.text, expression.form, reference)
                assert wording(expression.text, words) == expression.text  # the network reads what it was trained on
                said += 1
    assert said > 100


def test_every_form_reads_back_in_the_first_grammar_and_the_training_phrasing():
    rng = np.random.default_rng(1)
    relations = set()
    for seed in range(25):
        objects = objects_of(seed, "all")
        for obj in objects:
            for form in describe(objects, obj.instance_id)[:12]:
                for phrasing in (GRAMMAR, TRAIN):
                    text = say(form, rng, phrasing)
                    assert reads_back(parse(text, EVERY), form), (text, form)
                relations.add(form.relation)
    assert {"tallest", "largest", "between", "next_to", "leftmost"} <= relations


# -- new words ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("query, relation", [
    ("the tallest one", "tallest"), ("the highest can", "tallest"), ("the shortest box", "shortest"),
    ("the lowest thing", "shortest"), ("the largest ball", "largest"), ("the biggest object", "largest"),
    ("the smallest block", "smallest"), ("the tiniest red thing", "smallest"),
    ("the can closest to the robot", "nearest"), ("the box nearest to the robot", "nearest"),
    ("the mug nearest you", "nearest"),
    ("the ball furthest from the robot", "furthest"), ("the farthest box", "furthest"),
    ("the can on the far left", "leftmost"),
])
def test_superlatives_are_read_and_leave_no_word_behind(query, relation):
    reference = parse(query)
    assert reference.relation == relation and not reference.anchors
    assert reference.target.unknown_noun is None and not reference.target.unread
    assert not reference.target.says_nothing


@pytest.mark.parametrize("query, relation, anchor", [
    ("the can on the left side of the box", "left_of", "box"),
    ("the can on the right side of the box", "right_of", "box"),
    ("the bowl by the grey canister", "next_to", "canister"), ("the ball near the block", "next_to", "block"),
    ("the mug beside the box", "next_to", "box"), ("the mug next to the box", "next_to", "box"),
    ("the can in back of the mug", "behind", "mug"), ("the can in front of the mug", "in_front_of", "mug"),
    ("the can closest to the box", "next_to", "box"),
])
def test_anchored_phrasings_are_read(query, relation, anchor):
    reference = parse(query)
    assert (reference.relation, [a.noun for a in reference.anchors]) == (relation, [anchor])


def test_post_nominal_modifiers_politeness_and_spoken_words_are_read():
    for query in ("the can that is red", "the can which is red", "the can that's red",
                  "Could you grab the red can, please?"):
        target = parse(query).target
        assert (target.noun, target.colour.name) == ("can", "red"), query
    one = parse("the red one").target
    assert one.generic and one.colour.name == "red" and one.noun is None
    assert parse("the one that is small and cylindrical").target.size == "small"
    assert parse("Could you grab the soda can, please").target.noun == "soda can"
    assert parse("the pointy thing").target.shape == "pointed" and parse("the crate").target.noun == "box"
    assert parse("the coffee mug").target.colour is None  # a noun of the catalog, not the colour coffee


def test_unknown_words_are_kept_or_ignored_never_errors():
    target = parse("pick up the shiny red teapot").target
    assert (target.unknown_noun, target.colour.name, target.unread) == ("teapot", "red", ("pick", "up", "shiny"))
    for kind in sorted(VAL_UNSEEN_TYPES):  # a held-out type is a word perception never learnt, the planners know
        assert parse(f"the {kind}").target.noun != kind and parse(f"the {kind}", EVERY).target.noun == kind
    assert parse("clear the green blocks", EVERY).target.plural


@pytest.mark.parametrize("query, relation, target, anchor, worded", [
    ("the can located on the left side of the box", "left_of", "can", "box", "the can on the left side of the box"),
    ("Fetch the red mug sitting behind the bowl.", "behind", "mug", "bowl", "Fetch the red mug behind the bowl."),
])
def test_a_relation_is_read_past_words_no_table_knows(query, relation, target, anchor, worded):
    reference = parse(query)
    assert reference.relation == relation and [a.noun for a in reference.anchors] == [anchor]
    assert target in (reference.target.noun, reference.target.unknown_noun)
    assert wording(query) == worded
    # a strict reader still sees them
    assert {w for w in ("located", "sitting") if w in query.lower()} <= set(reference.target.unread)


def test_what_could_say_the_opposite_or_a_head_is_never_read_past():
    negated = "the can not located on the left side of the box"
    assert wording(negated) == negated
    # reading past finds no relation: the text stays as said
    for query in ("the most distant can", "Fetch the red can"):
        assert wording(query) == query
    assert parse("the gizmo located on the left side of the box").target.unknown_noun == "gizmo"


# -- bad input ---------------------------------------------------------------------------------------
NOISE = "".join(np.random.default_rng(0).choice(list(string.printable[:94] + " "), 300))
LETTER_NOISE = "".join(np.random.default_rng(1).choice(list(string.ascii_lowercase + "    "), 300))
BAD_QUERIES = ["抓住红色的罐子", "please, now, thanks", NOISE, LETTER_NOISE, "?!", "the can behind the"]


@pytest.mark.parametrize("query", BAD_QUERIES)
def test_what_is_no_referring_expression_is_a_typed_invalid_input(query):
    with pytest.raises(ToolInputError) as caught:
        parse(query)
    assert caught.value.kind == "invalid_input" and caught.value.hint


@pytest.fixture(scope="module")
def tools():
    from maple_agent.skills.toolbox import Toolbox
    from maple_agent.world.world import World

    world = World()
    world.reset(seed=3, split="seen", n_objects=4)
    with Toolbox(world, log_dir=None) as toolbox:
        yield toolbox
    world.close()


@pytest.mark.parametrize("tool", ["detect_grasp", "ensemble_masks", "zero_shot_grasp"])
def test_bad_queries_get_a_typed_error_from_every_perception_tool(tools, tool):
    observation = tools.call("observe", {})["observation_id"]
    for query in BAD_QUERIES[:4]:
        result = tools.call(tool, {"query": query, "observation_id": observation})
        assert not result["ok"] and result["error"]["kind"] in ("invalid_input", "not_found"), (query, result)


# -- grounding the new superlatives -------------------------------------------------------------------
def region(x: float, size: tuple[float, float, float]) -> Region:
    mask = np.zeros((8, 8), bool)
    mask[2:5, 2:5] = True
    rgb = np.full((9, 3), (200, 30, 30), np.uint8)  # all red: only the measures tell them apart
    long, short, height = size
    return Region(mask, rgb, np.array([x, 0.0, height / 2]), height, long, short, 0.9)


def test_tallest_and_largest_are_grounded_on_height_and_bulk():
    regions = [region(0.45, (0.06, 0.06, 0.12)),  # tall and thin
               region(0.55, (0.10, 0.09, 0.06)),  # squat and wide: the most bulk
               region(0.65, (0.04, 0.04, 0.03))]  # small all round
    best = {relation: ground(f"the {word} object", regions).ranked[0][0]
            for relation, word in (("tallest", "tallest"), ("shortest", "lowest"), ("largest", "biggest"),
                                   ("smallest", "smallest"))}
    assert best == {"tallest": 0, "shortest": 2, "largest": 1, "smallest": 2}


# -- the tables ----------------------------------------------------------------------------------------
def test_no_table_holds_a_word_only_the_held_out_paraphrases_say():
    catalog = ({w for t in CATALOG for phrase in (t.name, *t.synonyms, t.shape) for w in phrase.split()}
               | {c.name for c in COLOURS})
    held_out = HELD_OUT.words() - TRAIN.words() - catalog
    tables = (vocabulary.SUPERLATIVE_PHRASES, vocabulary.ANCHORED_PHRASES, vocabulary.SIZE_ALIASES, vocabulary.HEADS,
              vocabulary.FILLER, vocabulary.TRAILERS, vocabulary.VIEWERS, vocabulary.LEADERS, vocabulary.ARTICLES,
              vocabulary.RELATIVES,
              vocabulary.COPULAS, EVERY.spoken, EVERY.plurals, EVERY.shapes)
    read = {w for table in tables for phrase in table for w in phrase.split()}
    assert read & held_out <= {"thanks"}  # filler since before the paraphrases were written (vocabulary's note)


def test_our_relation_words_and_the_training_phrasings_mean_the_same_where_they_meet():
    for own, trained in ((vocabulary.OWN_SUPERLATIVES, vocabulary.TRAINED_SUPERLATIVES),
                         (vocabulary.OWN_ANCHORED, vocabulary.TRAINED_ANCHORED)):
        assert all(own[phrase] == trained[phrase] for phrase in own.keys() & trained.keys())
    said = {**vocabulary.SUPERLATIVE_PHRASES, **vocabulary.ANCHORED_PHRASES}
    assert len(said) == len(vocabulary.SUPERLATIVE_PHRASES) + len(vocabulary.ANCHORED_PHRASES)  # none is both kinds
    assert set(said.values()) == set(vocabulary.RELATIONS)
