"""The referring-grasp dataset: expressions that single out their target, and shards that round-trip."""

import json

import numpy as np
import pytest
import torch

from maple_agent.data.expressions import (
    DENOTATIONS,
    VOCABULARY,
    Anchor,
    Description,
    describe,
    identifies,
    nouns_for,
    refer,
    referents,
    tokenize,
)
from maple_agent.data.refgrasp_sim import (
    MAX_SEED,
    SAYS_AGAIN,
    SPLIT_SEED_OFFSET,
    SPLITS,
    RefGraspShards,
    compose_scene,
    generate,
    grasp_targets,
    scale_intrinsics,
    scene_seed,
)
from maple_agent.errors import ToolInputError
from maple_agent.language.phrasing import TRAIN
from maple_agent.training.train import TrainConfig, training_sampler
from maple_agent.types import CameraIntrinsics, Pose
from maple_agent.world.scene import SIZES, TYPES, UNSEEN_TYPES
from maple_agent.world.world import ObjectState


def state(instance_id, type_name, colour, size_label, dims, x, y, yaw=0.0):
    pose = Pose([x, y, 0.0], [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    family = TYPES[type_name].family
    return ObjectState(instance_id, f"object{instance_id}", type_name, family, colour, size_label, tuple(dims), pose)


def thing(instance_id, type_name, colour, x, y, size="medium"):
    return state(instance_id, type_name, colour, size, [s * SIZES[size] for s in TYPES[type_name].size], x, y)


def states_of(spec):
    """A composed scene as ground truth, without physics: objects stay where they were placed."""
    return [
        state(i, o.type_name, o.colour, o.size_label, o.dims, o.x, o.y, o.yaw)
        for i, o in enumerate(spec.objects, start=1)
    ]


# -- expressions ---------------------------------------------------------------------------------

TWO_RED_CANS = [thing(1, "can", "red", 0.5, 0.15), thing(2, "can", "red", 0.5, -0.15),
                thing(3, "can", "blue", 0.62, 0.0)]


def test_colour_alone_is_ambiguous_between_two_red_cans_and_leftmost_resolves_it():
    assert referents(Description("can", colour="red"), TWO_RED_CANS) == [1, 2]
    assert not identifies(Description("can", colour="red"), TWO_RED_CANS, 1)
    assert identifies(Description("can", colour="red", relation="leftmost"), TWO_RED_CANS, 1)  # leftmost = largest y
    assert identifies(Description("can", colour="red", relation="rightmost"), TWO_RED_CANS, 2)
    assert identifies(Description("can", colour="blue"), TWO_RED_CANS, 3)
    forms = describe(TWO_RED_CANS, 1)
    assert forms and Description("can", colour="red") not in forms
    assert all(f.relation is not None for f in forms), "only a place tells the red cans apart"


def test_direction_relations_follow_the_world_frame():
    scene = [
        thing(1, "can", "red", 0.50, 0.15),
        thing(2, "can", "red", 0.50, -0.15),
        thing(3, "box", "blue", 0.50, 0.0),
        thing(4, "tin", "green", 0.66, -0.02),
        thing(5, "tin", "green", 0.38, 0.02),
    ]
    box = (Anchor(3, "box"),)
    assert referents(Description("can", relation="left_of", anchors=box), scene) == [1]
    assert referents(Description("can", relation="right_of", anchors=box), scene) == [2]
    assert referents(Description("tin", relation="behind", anchors=box), scene) == [4]  # behind = larger x
    assert referents(Description("tin", relation="in_front_of", anchors=box), scene) == [5]
    assert identifies(Description("tin", relation="furthest"), scene, 4)
    assert identifies(Description("tin", relation="nearest"), scene, 5)
    assert identifies(Description(None, colour="blue"), scene, 3)


def test_between_and_next_to_pick_the_right_object():
    scene = [
        thing(1, "ball", "red", 0.50, 0.0),
        thing(2, "block", "blue", 0.50, 0.18),
        thing(3, "pill", "green", 0.50, -0.13),
        thing(4, "ball", "red", 0.66, 0.20),
    ]
    between = Description("ball", relation="between", anchors=(Anchor(2, "block"), Anchor(3, "pill")))
    assert referents(between, scene) == [1]
    assert identifies(Description("ball", relation="next_to", anchors=(Anchor(3, "pill"),)), scene, 1)


def test_relations_within_the_margin_are_never_said():
    close = [thing(1, "can", "red", 0.50, 0.02), thing(2, "can", "red", 0.60, 0.0), thing(3, "box", "blue", 0.45, -0.2)]
    assert not identifies(Description("can", relation="leftmost"), close, 1), "2 cm is within the 3 cm margin"
    assert referents(Description("can", relation="leftmost"), close) == [1, 2]
    beside = [thing(1, "can", "red", 0.50, 0.03), thing(2, "box", "blue", 0.50, 0.0)]
    # maybe, not false
    assert referents(Description("can", relation="left_of", anchors=(Anchor(2, "box"),)), beside) == [1]
    assert not identifies(Description("can", relation="left_of", anchors=(Anchor(2, "box"),)), beside, 1)
    for form in describe(close, 1) + describe(close, 2):
        assert form.relation not in ("leftmost", "rightmost")


def test_size_words_need_a_visible_difference():
    scene = [
        thing(1, "can", "red", 0.5, 0.15, "small"),
        thing(2, "can", "red", 0.5, -0.15, "large"),
        thing(3, "box", "red", 0.62, 0.0, "small"),
    ]
    assert identifies(Description("can", size="small"), scene, 1)
    assert identifies(Description("can", size="large"), scene, 2)
    assert Description("can", size="small") in describe(scene, 1)
    with pytest.raises(ToolInputError):
        Description(None, colour="red", size="small")  # "the small object" says nothing across types
    medium = [thing(1, "can", "red", 0.5, 0.15, "small"), thing(2, "can", "red", 0.5, -0.15, "medium")]
    assert not identifies(Description("can", size="large"), medium, 2), "'medium' is never said as large"


def test_band_rule_counts_attributes_and_makes_relations_to_objects_l4():
    anchor = (Anchor(3, "box", "blue"),)
    assert Description("can").band == 1 and Description("can").attributes == ("noun",)
    assert Description("can", colour="red").band == 2
    assert Description(None, shape="cylindrical").attributes == ("generic", "shape")
    assert Description(None, shape="cylindrical").band == 2
    assert Description("can", colour="red", relation="leftmost").band == 3
    assert Description("can", colour="red", size="small", relation="leftmost").band == 4
    assert Description("can", relation="left_of", anchors=anchor).band == 4
    assert Description("can", relation="left_of", anchors=anchor).attributes == ("noun", "left_of")
    with pytest.raises(ToolInputError):
        Description("can", relation="left_of")  # a relation to nothing


def test_nouns_are_unambiguous_and_conservative():
    assert "small sphere" not in nouns_for("golf ball") and "flask bottle" not in nouns_for("bottle")
    assert DENOTATIONS["ball"] == {"ball", "golf ball"}
    scene = [thing(1, "ball", "red", 0.5, 0.1), thing(2, "golf ball", "blue", 0.5, -0.1)]
    assert not identifies(Description("ball"), scene, 1), "a golf ball is a ball too"
    assert identifies(Description("golf ball"), scene, 2)
    balls = [thing(1, "ball", "red", 0.5, 0.1, "small"), thing(2, "ball", "red", 0.5, -0.1, "large")]
    assert identifies(Description("sphere", size="small"), balls, 1)
    assert Description("sphere", size="small") not in describe(balls, 1), "'small sphere' names the golf ball"


def test_every_expression_identifies_its_target_on_composed_scenes():
    rng = np.random.default_rng(0)
    bands, starts = set(), set()
    for seed in range(40):
        objects = states_of(compose_scene("train" if seed % 2 else "test-unseen", seed))
        for obj in objects:
            if obj.type_name == "plate":
                continue
            for form in describe(objects, obj.instance_id):
                assert referents(form, objects) == [obj.instance_id], (form, obj)
            for expression in refer(objects, obj.instance_id, rng):
                assert identifies(expression.form, objects, obj.instance_id)
                assert expression.band == expression.form.band
                assert set(tokenize(expression.text)) <= set(VOCABULARY), expression.text
                bands.add(expression.band)
                starts.add(" ".join(tokenize(expression.text)[:2]))
    assert bands == {1, 2, 3, 4}
    assert len(starts) >= len(TRAIN.templates) - 1, starts


def test_tokenize_lowercases_and_splits_on_non_letters():
    words = tokenize("Can you grab the RED can, left-of the box?")
    assert words == ["can", "you", "grab", "the", "red", "can", "left", "of", "the", "box"]
    assert VOCABULARY == sorted(set(VOCABULARY))
    assert {"leftmost", "behind", "between", "small", "cylindrical", "wedge", "grasp"} <= set(VOCABULARY)


# -- rectangles, seeds, composition -----------------------------------------------------------------


def test_rectangles_follow_the_screen_angle_convention():
    camera = Pose.from_matrix([0.53, 0.0, 0.9], np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    intrinsics = CameraIntrinsics(160, 120, 209.2, 209.2, 79.5, 59.5)
    box = thing(1, "box", "red", 0.53, 0.0)  # closes along its x = world x = image up
    rects, poses = grasp_targets(box, intrinsics, camera)
    assert np.count_nonzero(~np.isnan(rects[:, 0])) == 5  # the centre, then slid along its length two steps each way
    cx, cy, theta, w, h = rects[0]
    assert (cx, cy) == pytest.approx((79.5, 59.5), abs=0.05)
    assert theta == pytest.approx(np.pi / 2)
    depth = 0.9 - poses[0, 2]
    assert w == pytest.approx(0.05 * 209.2 / depth, rel=1e-4) and h == pytest.approx(0.02 * 209.2 / depth, rel=1e-4)
    reach = 0.08 / 2 - 0.009 - 0.005  # half its length, less a finger's half breadth and the margin
    slid = rects[1:5]
    assert np.allclose(slid[:, 2], np.pi / 2) and np.allclose(slid[:, 1], 59.5, atol=0.05)  # same angle, along the box
    assert (sorted(np.abs(slid[:, 0] - 79.5))
            == pytest.approx([reach / 2 * 209.2 / depth] * 2 + [reach * 209.2 / depth] * 2, rel=1e-3))
    can_rects, _ = grasp_targets(thing(2, "can", "red", 0.6, 0.1), intrinsics, camera)
    thetas = can_rects[~np.isnan(can_rects[:, 0]), 2]
    assert len(thetas) == 8 and np.all((thetas > -np.pi / 2) & (thetas <= np.pi / 2 + 1e-6))


def test_scaled_intrinsics_project_like_the_full_image_downsampled():
    full = CameraIntrinsics(320, 240, 418.49, 418.49, 159.5, 119.5)
    half = scale_intrinsics(full, 160, 120)
    point = np.array([[0.05, -0.03, 0.85]])
    u_full = full.project(point)[0]
    assert half.project(point)[0] == pytest.approx((u_full + 0.5) / 2 - 0.5)


def test_seed_ranges_never_overlap_between_splits():
    # those say another's scenes
    ordered = sorted((s for s in SPLITS if s not in SAYS_AGAIN), key=SPLIT_SEED_OFFSET.get)
    for lower, upper in zip(ordered, ordered[1:]):
        assert scene_seed(lower, MAX_SEED - 1, 9999, 999) < scene_seed(upper, 0, 0, 0)


def test_composed_scenes_keep_to_their_split_and_share_attributes():
    shared = 0
    for seed in range(60):
        for split in ("test-unseen", "val-unseen"):
            assert {o.type_name for o in compose_scene(split, seed).objects} <= UNSEEN_TYPES | {"plate"}
        train = compose_scene("train", seed).objects
        assert 1 <= len(train) <= 10 and not {o.type_name for o in train} & UNSEEN_TYPES
        labels = [(o.type_name, o.colour) for o in train]
        shared += len({t for t, _ in labels}) < len(labels) or len({c for _, c in labels}) < len(labels)
    assert shared > 30, "most scenes have distractors sharing a type or a colour"


def test_bad_split_and_counts_are_refused(tmp_path):
    for split, n in (("training", 4), ("train", 0), ("train", -3), ("train", 2.5)):
        with pytest.raises(ToolInputError):
            generate(split, n, tmp_path, workers=1)
    with pytest.raises(ToolInputError):
        RefGraspShards(tmp_path, "val")


def test_cli_adds_data_generate():
    from maple_agent.cli import build_parser

    args = build_parser().parse_args(["data", "generate", "--split", "test-unseen", "--n", "5", "--out", "x",
                                      "--workers", "3"])
    assert ((args.split, args.n, args.out, args.seed, args.workers) == ("test-unseen", 5, "x", 0, 3)
            and callable(args.func))


# -- generation -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    dirs = [tmp_path_factory.mktemp(name) for name in ("a", "b", "c")]
    manifests = [generate("train", 24, d, seed=0, workers=w, shard_size=12) for d, w in zip(dirs, (1, 1, 2))]
    return dirs, manifests


def test_generation_is_deterministic_for_any_number_of_workers(runs):
    dirs, manifests = runs
    assert [s["file"] for s in manifests[0]["shards"]] == ["train-00000.npz", "train-00001.npz"]
    for shard in manifests[0]["shards"]:
        first = np.load(dirs[0] / shard["file"])
        for other in dirs[1:]:
            again = np.load(other / shard["file"])
            assert sorted(first.files) == sorted(again.files)
            for key in first.files:
                np.testing.assert_array_equal(first[key], again[key], err_msg=f"{other.name}/{shard['file']}:{key}")


def test_samples_have_the_documented_format(runs):
    dirs, manifests = runs
    manifest = json.loads((dirs[0] / "manifest-train.json").read_text())
    assert manifest["samples"] == 24 and sum(manifest["bands"].values()) == 24 and manifest["samples_per_second"] > 0
    shard = np.load(dirs[0] / "train-00000.npz")
    n = 12
    expected = {
        "rgb": ((n, 120, 160, 3), np.uint8),
        "depth": ((n, 120, 160), np.float16),
        "mask": ((n, 120, 160), np.uint8),
        "rects": ((n, 16, 5), np.float32),
        "grasps6d": ((n, 16, 8), np.float32),
        "band": ((n,), np.int8),
        "intrinsics": ((n, 4), np.float32),
        "camera_pose": ((n, 7), np.float32),
        "scene_seed": ((n,), np.int64),
        "target": ((n,), np.int16),
        "n_objects": ((n,), np.int8),
    }
    for key, (shape, dtype) in expected.items():
        assert shard[key].shape == shape and shard[key].dtype == dtype, key
    assert shard["text"].dtype.kind == "U" and shard["text"].shape == (n,)
    assert np.all((shard["scene_seed"] >= SPLIT_SEED_OFFSET["train"])
                  & (shard["scene_seed"] < SPLIT_SEED_OFFSET["val"]))
    assert set(shard["band"].tolist()) <= {1, 2, 3, 4}
    assert shard["intrinsics"][0] == pytest.approx([209.24, 209.24, 79.5, 59.5], abs=0.01)


def test_masks_are_non_empty_and_rectangle_centres_fall_on_the_target(runs):
    dirs, _ = runs
    inside = []
    for item in RefGraspShards(dirs[0], "train"):
        assert item["mask"].sum() >= 12
        valid = item["rects"][~np.isnan(item["rects"][:, 0])]
        assert len(valid) >= 1 and np.all(~np.isnan(item["grasps6d"][: len(valid)]))
        for cx, cy, *_ in valid:
            inside.append(item["mask"][int(round(cy)), int(round(cx))] == 1)
    assert np.mean(inside) > 0.9


def test_loader_reads_back_what_was_written(runs):
    dirs, _ = runs
    data = RefGraspShards(dirs[0], "train")
    assert len(data) == 24
    shard = np.load(dirs[0] / "train-00001.npz")
    item = data[13]  # second sample of the second shard
    for key in shard.files:
        if shard[key].dtype.kind == "U":
            assert item[key] == str(shard[key][1])
        else:
            np.testing.assert_array_equal(item[key], shard[key][1])
    assert data[-1]["text"] == str(shard["text"][-1])
    with pytest.raises(IndexError):
        data[24]


def test_type_weights_draw_the_named_target_types_more_often(runs, tmp_path):
    dirs, _ = runs
    shards = [RefGraspShards(d, "train") for d in dirs[:2]]
    types = [t for s in shards for t in s.target_types()]
    assert types == [item["target_type"] for s in shards for item in s]
    rare = min(set(types), key=types.count)
    plain = list(training_sampler(shards, {}, torch.Generator().manual_seed(0)))
    assert sorted(plain) == list(range(len(types)))  # an epoch: every sample once
    drawn = list(training_sampler(shards, {rare: 100.0}, torch.Generator().manual_seed(0)))
    assert len(drawn) == len(types)
    assert sum(types[i] == rare for i in drawn) > 0.8 * len(drawn) > 2 * types.count(rare)
    config = tmp_path / "c.yaml"
    config.write_text("type_weights: {teapot: 2.0}\n")
    with pytest.raises(ToolInputError, match="teapot"):
        TrainConfig.from_file(config)
    config.write_text("type_weights: {mug: 0}\n")
    with pytest.raises(ToolInputError, match="positive"):
        TrainConfig.from_file(config)


def test_test_unseen_holds_only_unseen_types(tmp_path):
    manifest = generate("test-unseen", 10, tmp_path, seed=3, workers=1)
    assert set(manifest["target_types"]) <= UNSEEN_TYPES
    data = RefGraspShards(tmp_path, "test-unseen")
    assert {data[i]["target_type"] for i in range(len(data))} <= UNSEEN_TYPES
    assert all(data[i]["scene_seed"] >= SPLIT_SEED_OFFSET["test-unseen"] for i in range(len(data)))


def test_a_chain_trains_its_stages_in_order_each_warm_from_the_last(runs, tmp_path):
    from maple_agent.perception.maplegrasp import checkpoint
    from maple_agent.training.train import load_chain, train_chain

    dirs, _ = runs
    chain = tmp_path / "chain.yaml"
    chain.write_text(
        f"defaults: {{batch_size: 4, threads: 1, log_every: 1, stage1_fraction: 0.0}}\n"
        f"data: {{{tmp_path / 'made'}: {{n: 8, seed: 3}}}}\n"
        "stages:\n"
        f"  - {{out: {tmp_path / 'words'}, data: {dirs[0]}, steps: 2, lr: 0.001}}\n"
        f"  - {{out: {tmp_path / 'minilm'}, data: [{dirs[1]}, {tmp_path / 'made'}], steps: 2, lr: 0.001,\n"
        "     text_encoder: all-minilm-l6-v2, distill_steps: 3, rephrase: 1.0}\n"
    )
    words, minilm = load_chain(chain, threads=1, steps=3)
    assert minilm.init_from == str(tmp_path / "words" / "checkpoint.pt") and (words.steps, minilm.steps) == (2, 3)
    path = train_chain(chain, progress=False)
    model, reader, meta = checkpoint.load(path)
    assert model.config.text_encoder == "all-minilm-l6-v2" and reader.unknown("the teapot") == []
    assert meta["warm_start"]["train_config"]["out"] == str(tmp_path / "words") and len(meta["distilled"]) == 1
    assert meta["train_samples"] == 24 + 8  # the declared folder was generated first
    (tmp_path / "words" / "checkpoint.pt").unlink()
    assert train_chain(chain, progress=False) == path  # the last stage is done: nothing before it is trained again
    bad = tmp_path / "bad.yaml"
    bad.write_text("stages: [{steps: 1, text_encoder: all-minilm-l6-v2, distill_steps: 2}]\n")
    with pytest.raises(ToolInputError, match="distill_steps needs"):
        load_chain(bad)
    bad.write_text("stages: []\nseeds: 3\n")
    with pytest.raises(ToolInputError, match="unknown keys in chain"):
        load_chain(bad)
