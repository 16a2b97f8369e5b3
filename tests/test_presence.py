"""Saying "it is not here": absent queries, the presence model, the typed not_found, the benches."""

from __future__ import annotations

import json

import numpy as np
import pytest

from maple_agent.bench import episodes
from maple_agent.data.absent import absent_description, nameable_types
from maple_agent.data.expressions import DENOTATIONS
from maple_agent.data.refgrasp_sim import compose_scene, generate
from maple_agent.perception.grounding import MISFITS, parse
from maple_agent.perception.presence import PresenceModel
from maple_agent.skills.toolbox import Toolbox, ToolError
from maple_agent.training import presence_sweep
from maple_agent.training.evaluate import evaluate_absent
from maple_agent.world.scene import TEST_UNSEEN_TYPES, sample_scene
from maple_agent.world.world import World


def test_an_absent_description_fits_no_object_and_names_only_what_the_split_may():
    rng = np.random.default_rng(0)
    val_types = {t.name for t in nameable_types("val-unseen")}
    assert not val_types & TEST_UNSEEN_TYPES
    for seed in range(40):
        scene = compose_scene("val", 2 * 10**10 + seed)
        form = absent_description(scene, rng, nameable_types("seen"))
        assert form is not None
        types = DENOTATIONS[form.noun] if form.noun else None
        assert not any((types is None or o.type_name in types) and (form.colour is None or o.colour == form.colour)
                       for o in scene.objects)
    novel = sample_scene(3, "novel", 1)  # no noun fits a novel shape, so a type is always absent
    assert absent_description(novel, rng, nameable_types("novel")) is not None


def test_the_presence_model_is_a_monotone_logistic_fit():
    rng = np.random.default_rng(1)
    present = rng.random(2000) < 0.5
    misfits = np.column_stack([np.where(present, 0.2, 3.0) + rng.normal(0, 0.5, 2000),  # colour: informative
                               rng.exponential(1.0, 2000),  # kind: noise
                               np.where(present, 1.0, 0.0)])  # relation: would get a negative weight
    model = PresenceModel.fit(misfits, present)
    assert model.weights[0] > 1.0 and model.weights[2] == 0.0 and all(w >= 0 for w in model.weights)
    p = model.probability(np.array([[0.0, 0, 0], [1.0, 0, 0], [4.0, 0, 0]]))
    assert p[0] > p[1] > p[2] and p[0] > 0.9 and p[2] < 0.1
    shipped = PresenceModel.load()
    assert len(shipped.weights) == len(MISFITS) and 0.0 < shipped.threshold < 1.0


def test_a_noun_no_known_type_has_is_kept_and_no_colour_is_read_from_it():
    phrase = parse("pick up the red apple please").target
    assert (phrase.noun, phrase.colour.name, phrase.unknown_noun) == (None, "red", "apple")
    assert parse("the teapot").target.unknown_noun == "teapot"
    assert parse("the red").target.colour.name == "red" and parse("the red").target.unknown_noun is None


@pytest.fixture(scope="module")
def seed3_tools():
    world = World()
    world.reset(seed=3, split="seen", n_objects=6)  # a blue pyramid, a purple carton and box, a black tin, ...
    with Toolbox(world, log_dir=None) as tools:
        yield tools


@pytest.mark.parametrize("tool", ["detect_grasp", "ensemble_masks", "zero_shot_grasp"])
def test_perception_says_not_found_with_what_it_saw(seed3_tools, tool):
    result = seed3_tools.call(tool, {"query": "the red can"})
    assert not result["ok"] and result["error"]["kind"] == "not_found"
    details = result["error"]["details"]
    assert details["presence"] < details["threshold"] and len(details["seen"]) >= 4
    assert any("tin" in label or "can" in label for label in details["seen"])
    found = getattr(seed3_tools, tool)(query="the black tin")
    assert found.presence >= details["threshold"] and found.grasps


def test_a_typed_method_carries_the_details_of_not_found(seed3_tools):
    with pytest.raises(ToolError) as raised:
        seed3_tools.detect_grasp(query="the green mug")
    assert raised.value.kind == "not_found" and "seen" in raised.value.details


def test_the_sweep_fits_on_val_writes_the_model_and_its_curve(tmp_path):
    dirs = {split: tmp_path / split for split in presence_sweep.SPLITS}
    for split, directory in dirs.items():
        generate(split, 16, directory, seed=2, workers=1)
    figures = presence_sweep.run(n=16, data_dirs={k: str(v) for k, v in dirs.items()}, out=tmp_path / "p.json",
                                 plot_dir=tmp_path)
    written = json.loads((tmp_path / "p.json").read_text())
    assert written["threshold"] == figures["threshold"] and set(written["curves"]) == set(presence_sweep.SPLITS)
    assert (tmp_path / "presence_curve.png").stat().st_size > 0
    model = PresenceModel.load(tmp_path / "p.json")
    assert model.weights == tuple(written["weights"]) and all(w >= 0 for w in model.weights)


def test_eval_absent_and_bench_absent_report_refusals_and_false_picks(tmp_path):
    generate("val", 6, tmp_path / "val", seed=4, workers=1)
    figures = evaluate_absent(split="val", n=6, data_dir=tmp_path / "val", progress=False)
    assert figures["n"] >= 4 and 0.0 <= figures["absent_refused"] <= 1.0
    assert figures["present_top1"] <= figures["present_top1_without_gate"]
    bench = episodes.run(split="seen", clutter="single", trials=1, variant="cascade", absent=True,
                         out_dir=tmp_path / "b")
    assert bench["trials"] + bench["absent_trials"] + bench["skipped"] == 2
    assert (bench["false_pick_rate"] in (0.0, 1.0)
            and (tmp_path / "b" / "episodes_cascade_seen_single_absent.json").is_file())
