"""Held out means held out: nothing hand-set, swept or tested names a test-unseen type."""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

from maple_agent.data.expressions import nouns_for
from maple_agent.language import vocabulary
from maple_agent.language.reference import parse
from maple_agent.perception import grounding
from maple_agent.perception.ensemble import SHIPPED as ENSEMBLE_FILE
from maple_agent.perception.presence import SHIPPED as PRESENCE_FILE
from maple_agent.world import profiles
from maple_agent.world.scene import KNOWN_TYPES, TEST_UNSEEN_TYPES, UNSEEN_TYPES, VAL_UNSEEN_TYPES, types_in_split

TESTS = Path(__file__).parent
# Every word a test-unseen type is named by (its names and synonyms, split into words).
FORBIDDEN = frozenset(w for kind in TEST_UNSEEN_TYPES for noun in nouns_for(kind) for w in noun.split()) | {
    w for kind in TEST_UNSEEN_TYPES for w in kind.split()}
SHAPE_WORDS_OF_TEST_TYPES_ONLY = {
    w for t in types_in_split("unseen") if t.graspable for w in t.shape.split()} - {
    w for t in KNOWN_TYPES for w in t.shape.split()}


def _named(words) -> set[str]:
    named = {w for phrase in words for w in re.findall(r"[a-z]+", str(phrase).lower())}
    return named & (FORBIDDEN | SHAPE_WORDS_OF_TEST_TYPES_ONLY)


def test_the_held_out_types_split_into_disjoint_val_and_test_types():
    assert VAL_UNSEEN_TYPES and TEST_UNSEEN_TYPES and not VAL_UNSEEN_TYPES & TEST_UNSEEN_TYPES
    assert {t.name for t in types_in_split("val-unseen") if t.graspable} == VAL_UNSEEN_TYPES
    assert {t.name for t in types_in_split("unseen") if t.graspable} == TEST_UNSEEN_TYPES
    assert not {t.name for t in KNOWN_TYPES} & UNSEEN_TYPES


def test_the_second_sources_tables_and_words_know_no_test_unseen_type():
    known = vocabulary.KNOWN
    names, _, _ = grounding._prototypes()
    assert not _named(known.spoken) and not _named(known.plurals) and not _named(known.shapes) and not _named(names)
    tables = (vocabulary.SUPERLATIVE_PHRASES, vocabulary.ANCHORED_PHRASES, vocabulary.SIZE_ALIASES, vocabulary.HEADS,
              vocabulary.FILLER, vocabulary.TRAILERS, vocabulary.VIEWERS)
    assert not any(_named(table) for table in tables)
    assert not _named(grounding.CENTRE_DROPS) and not _named(grounding.TOP_OFFSETS)
    assert not _named(t.name for t in KNOWN_TYPES)
    for kind in TEST_UNSEEN_TYPES:  # a test type's name is a word the source never learnt
        assert parse(f"the {kind}").target.noun is None


def test_the_swept_settings_name_no_test_unseen_type():
    for path in (ENSEMBLE_FILE, PRESENCE_FILE):
        text = json.loads(path.read_text())
        assert not _named(re.findall(r'"([a-z ]+)"', json.dumps(text))), path.name


def test_the_profiles_script_measures_known_types_only():
    source = Path(profiles.__file__).read_text()
    assert "KNOWN_TYPES" in source and "CATALOG" not in source


def test_no_unit_test_names_a_test_unseen_type():
    for path in TESTS.glob("*.py"):
        strings = [node.value for node in ast.walk(ast.parse(path.read_text()))
                   if isinstance(node, ast.Constant) and isinstance(node.value, str)]
        assert not _named(strings), f"{path.name} names {sorted(_named(strings))}"
