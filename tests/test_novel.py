"""The novel family: shapes generated per seed, in no table, said with generic heads, lifted by the oracle."""

import json

import numpy as np
import pytest

from maple_agent.control.motions import Motions
from maple_agent.data.expressions import (
    GENERIC_HEADS,
    SIZE_WORDS,
    VOCABULARY,
    describe,
    identifies,
    refer,
    referents,
    tokenize,
)
from maple_agent.data.refgrasp_sim import (
    MAX_SEED,
    SAYS_AGAIN,
    SEED_STRIDE,
    SPLIT_SEED_OFFSET,
    SPLITS,
    RefGraspShards,
    compose_scene,
    generate,
)
from maple_agent.errors import MapleAgentError, ToolInputError
from maple_agent.language.catalog import noun_denotations
from maple_agent.language.phrasing import TRAIN
from maple_agent.types import Pose
from maple_agent.world.novel import KINDS, novel_shape
from maple_agent.world.oracle import oracle_grasps
from maple_agent.world.scene import (
    CATALOG,
    KNOWN_TYPES,
    MAX_GRASP_EXTENT,
    NOVEL,
    SIZES,
    TYPES,
    ObjectSpec,
    SceneSpec,
    sample_scene,
    types_in_split,
)
from maple_agent.world.world import ObjectState

# Words that name a catalog type or shape (a template's "Can you ..." is not the noun "can").
CATALOG_WORDS = ({w for t in CATALOG for phrase in (t.name, *t.synonyms, t.shape) for w in tokenize(phrase)}
                 - set(SIZE_WORDS))
TEMPLATE_WORDS = {w for template in TRAIN.templates for w in tokenize(template.replace("{np}", ""))}


def states_of(spec: SceneSpec) -> list[ObjectState]:
    """A scene as ground truth without physics: objects stay where they were placed."""
    return [ObjectState(i, f"object{i}", o.type_name, o.type.family, o.colour, o.size_label, o.dims,
                        Pose(np.array([o.x, o.y, 0.0]), np.array([np.cos(o.yaw / 2), 0.0, 0.0, np.sin(o.yaw / 2)])),
                        o.shape_id)
            for i, o in enumerate(spec.objects, start=1)]


def test_a_shape_id_always_gives_the_same_shape_and_shapes_fit_the_hand():
    first = [p.points.copy() for p in novel_shape(7).parts]
    novel_shape.cache_clear()
    for a, b in zip(first, [p.points for p in novel_shape(7).parts]):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(novel_shape(7).parts[0].points, novel_shape(8).parts[0].points)
    shapes = [novel_shape(i) for i in range(60)]
    assert {s.kind for s in shapes} == set(KINDS)
    for shape in shapes:
        assert max(shape.size[:2]) * SIZES["large"] <= 0.11 and min(shape.size) * SIZES["small"] >= 0.025, shape.size
        assert min(shape.size[:2]) * SIZES["large"] <= MAX_GRASP_EXTENT
    assert sample_scene(5, "novel", 6) == sample_scene(5, "novel", 6) != sample_scene(6, "novel", 6)
    with pytest.raises(ToolInputError):
        novel_shape(-1)


def test_scene_specs_round_trip_and_logs_without_shape_ids_still_load():
    spec = sample_scene(3, "novel", 4)
    assert {o.type_name for o in spec.objects} == {"novel"} and all(o.shape_id is not None for o in spec.objects)
    assert SceneSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    old = sample_scene(3, "seen", 4).to_dict()
    assert all("shape_id" not in o for o in old["objects"]), "catalog objects are written as before"
    assert SceneSpec.from_dict(old) == sample_scene(3, "seen", 4)
    with pytest.raises(ToolInputError):
        ObjectSpec("novel", "red", "medium", 1.0, 0.5, 0.0, 0.0)  # a novel object needs its shape
    with pytest.raises(ToolInputError):
        ObjectSpec("can", "red", "medium", 1.0, 0.5, 0.0, 0.0, shape_id=3)


def test_novel_objects_are_in_no_table_and_no_other_split():
    assert NOVEL not in CATALOG and NOVEL.name not in TYPES and NOVEL not in KNOWN_TYPES
    assert not any(NOVEL.name in types for types in noun_denotations().values())
    assert NOVEL.name not in VOCABULARY
    for split in ("seen", "val-unseen", "unseen", "all"):
        assert NOVEL not in types_in_split(split)
    assert {t.name for t in types_in_split("novel") if t.graspable} == {NOVEL.name}
    for seed in range(30):
        for split in SPLITS:
            names = {o.type_name for o in compose_scene(split, seed).objects}
            if split == "test-novel":
                assert names and names <= {NOVEL.name, "plate"} and NOVEL.name in names
            else:
                assert NOVEL.name not in names, split
    ends = sorted((SPLIT_SEED_OFFSET[s], SPLIT_SEED_OFFSET[s] + MAX_SEED * SEED_STRIDE)
                  for s in SPLITS if s not in SAYS_AGAIN)
    assert all(a[1] <= b[0] for a, b in zip(ends, ends[1:])), "test-novel's seeds meet no other split's"


def test_expressions_about_novel_objects_say_only_generic_heads_colour_size_and_place():
    rng = np.random.default_rng(0)
    used = set()
    for seed in range(12):
        objects = states_of(compose_scene("test-novel", seed))
        for obj in objects:
            if obj.type_name != NOVEL.name:
                continue
            for form in describe(objects, obj.instance_id):
                assert form.noun is None and form.shape is None and form.novel, form
                assert referents(form, objects) == [obj.instance_id], form
            for expression in refer(objects, obj.instance_id, rng):
                assert identifies(expression.form, objects, obj.instance_id)
                assert set(tokenize(expression.text)) <= set(VOCABULARY), expression.text
                words = set(tokenize(expression.text)) - TEMPLATE_WORDS
                assert words & set(GENERIC_HEADS) and words & CATALOG_WORDS <= {"plate"}, expression.text
                assert all(a.noun in (*GENERIC_HEADS, "plate") for a in expression.form.anchors)
                used |= set(expression.form.attributes)
    assert {"colour", "size", "leftmost"} <= used and used & {"left_of", "right_of", "behind", "in_front_of", "next_to"}


def test_oracle_grasps_of_novel_shapes_close_across_a_width_the_hand_takes():
    for seed in range(40):
        spec = sample_scene(seed, "novel", 1)
        (target,) = states_of(spec)
        grasps = oracle_grasps(target, slides=2)
        assert grasps and all(0 < g.width <= MAX_GRASP_EXTENT for g in grasps), spec
        assert grasps[0].width <= min(target.dims[:2]) + 1e-6, "the best closes across the narrowest side or narrower"


def test_the_oracle_lifts_novel_objects_in_the_simulator(world):
    seeds = [next(s for s in range(200) if novel_shape(sample_scene(s, "novel", 1).objects[0].shape_id).kind == kind)
             for kind in KINDS]
    seeds += [s for s in range(4) if s not in seeds][: 6 - len(seeds)]
    lifted = 0
    for seed in seeds:
        world.reset(seed=seed, split="novel", n_objects=1)
        target = world.ground_truth()[0]
        motions = Motions(world)
        try:
            motions.grasp(oracle_grasps(target)[0])
            motions.lift()
            motions.hold(0.5)
        except MapleAgentError:
            continue
        body = world.model.body(target.body).id
        left, right = world.finger_contacts()
        lifted += bool(world.data.xpos[body][2] - target.pose.position[2] > 0.10 and body in left and body in right)
    assert lifted >= len(seeds) - 1, f"{lifted} of {len(seeds)} lifted"


def test_test_novel_shards_are_written_and_read_back(tmp_path):
    manifest = generate("test-novel", 6, tmp_path, workers=1)
    assert manifest["split"] == "test-novel" and set(manifest["target_types"]) == {NOVEL.name}
    data = RefGraspShards(tmp_path, "test-novel")
    assert len(data) == 6 and set(data.target_types()) == {NOVEL.name}
    for item in data:
        assert set(tokenize(item["text"])) & set(GENERIC_HEADS), item["text"]
        assert item["mask"].any() and np.isfinite(item["rects"][0]).all()
