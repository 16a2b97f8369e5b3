"""The relation reader: the encoder's reading of relations no table holds, trained on the training phrasing."""

from __future__ import annotations

import torch

from maple_agent.language import reference, relations
from maple_agent.language.phrasing import TRAIN
from maple_agent.language.reference import parse, words_of
from maple_agent.language.relations import LABELS, RelationReader, RelationReading
from maple_agent.language.vocabulary import KNOWN
from maple_agent.training.relations import _save, fit, said_forms


def test_the_shipped_reader_lends_a_relation_no_table_holds():
    assert relations.shipped_reader() is not None, "maple_agent/checkpoints/relations.pt ships with the package"
    said = parse("Could I have the can leftward of the blue box?")
    assert (said.relation, said.target.noun, [a.noun for a in said.anchors]) == ("left_of", "can", ["box"])


def test_a_relation_the_tables_read_stands_whatever_the_reader_says():
    reader = relations.RelationReader.load()
    reader.min_confidence = 0.0  # believe it whenever it reads any relation at all
    with reference.reading_with(reader):
        texts, labels = said_forms("train", TRAIN, 200, seed=3)
        for text, label in zip(texts, labels):
            assert (parse(text).relation or "none") == label, text


def test_an_anchored_relation_needs_an_anchor_with_a_head():
    assert reference._anchored_by_shape(words_of("the can at the far end"), "left_of", KNOWN) is None
    assert reference._anchored_by_shape(words_of("the can leftward of"), "left_of", KNOWN) is None
    words = words_of("the red can wedged between the box and the blue cone")
    shaped = reference._anchored_by_shape(words, "between", KNOWN)
    assert [a.noun for a in shaped.anchors] == ["box", "cone"] and shaped.target.colour.name == "red"


def test_the_reader_trains_saves_and_loads(tmp_path):
    model, figures = fit(n=120, steps=20, seed=1)
    assert 0.0 <= figures["train_accuracy"] <= 1.0
    _save(model, 0.5, figures, tmp_path / "relations.pt")
    reader = RelationReader.load(tmp_path / "relations.pt")
    reading = reader.read("the can to the left of the box")
    assert isinstance(reading, RelationReading) and reading.relation in (None, *LABELS[1:])
    assert reader.min_confidence == 0.5
    assert torch.equal(reader.model.mean, model.mean)
