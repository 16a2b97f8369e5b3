"""Grasp maps, the paper's metric, the MapleGrasp network, checkpoints and the 6-DoF lifter."""

import json
import shutil

import numpy as np
import pytest
import torch

from maple_agent.errors import GraspFailed, ToolInputError
from maple_agent.perception.grasp_maps import ONE_ANGLE, TWO_ANGLES, extract_grasps, rects_to_maps
from maple_agent.perception.lift6d import lift_to_6dof
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.perception.maplegrasp.model import (
    MapleGrasp,
    ModelConfig,
    normalise_input,
)
from maple_agent.perception.maplegrasp.text import Tokenizer
from maple_agent.perception.metrics import (
    angle_difference,
    grasp_success,
    mask_iou,
    rectangle_iou,
)
from maple_agent.types import Grasp2D
from maple_agent.world.oracle import oracle_grasps


def test_rectangle_to_maps_to_grasp_gives_the_rectangle_back():
    rect = np.array([[80.0, 60.0, np.deg2rad(35.0), 24.0, 6.0]])
    maps = rects_to_maps(rect, (120, 160))
    (grasp,) = extract_grasps(maps, k=1)
    assert (grasp.u, grasp.v) == pytest.approx((80, 60), abs=1.0)
    assert np.rad2deg(grasp.theta) == pytest.approx(35.0, abs=0.5)
    assert grasp.width == pytest.approx(24.0, abs=0.1)


def test_the_angle_map_says_which_angles_are_right_at_each_pixel():
    across_short, across_long = [80.0, 60.0, 0.0, 12.0, 6.0], [80.0, 60.0, np.pi / 2, 30.0, 6.0]
    maps = rects_to_maps(np.array([across_short, across_long]), (120, 160))
    assert (maps[4, 58:63, 78:83] == TWO_ANGLES).all()  # both grasps cover the centre: either angle is right
    assert maps[4, 65, 80] == ONE_ANGLE and np.isclose(np.abs(0.5 * np.arctan2(maps[2, 65, 80], maps[1, 65, 80])),
                                                       np.pi / 2)
    assert maps[4, 5, 5] == 0  # nothing to learn on the background
    single = rects_to_maps(np.array([across_long]), (120, 160))
    np.testing.assert_array_equal(single[4] == ONE_ANGLE, single[0] > 0)
    ball = rects_to_maps(np.array([[80.0, 60.0, a, 20.0, 6.0] for a in np.deg2rad([0, 45, 90, 135])]), (120, 160))
    assert ball[4, 60, 80] == 0  # four angles meet: none is learnt


def test_top_k_peaks_are_ranked_and_suppressed():
    rects = np.array([[40.0, 40.0, 0.0, 20.0, 6.0], [120.0, 80.0, 1.0, 20.0, 6.0]])
    maps = rects_to_maps(rects, (120, 160))
    maps[0, 80, 120] = 1.5
    grasps = extract_grasps(maps, k=5)
    assert len(grasps) == 2
    assert (grasps[0].u, grasps[0].v) == (120, 80)
    only_left = extract_grasps(maps, mask=np.pad(np.ones((60, 80)), ((0, 60), (0, 80))), k=5)
    assert [(g.u, g.v) for g in only_left] == [(40, 40)]


def test_metric_iou_and_angle_wrap_around():
    a = Grasp2D(50, 50, 0.0, 20, 10)
    assert rectangle_iou(a, a) == pytest.approx(1.0, abs=1e-3)
    assert rectangle_iou(a, Grasp2D(60, 50, 0.0, 20, 10)) == pytest.approx(1 / 3, abs=0.01)
    assert rectangle_iou(a, Grasp2D(90, 50, 0.0, 20, 10)) == 0.0
    assert np.rad2deg(angle_difference(np.deg2rad(89), np.deg2rad(-89))) == pytest.approx(2.0)
    # +89° and -89° are nearly the same jaw orientation: a success.
    assert grasp_success(Grasp2D(50, 50, np.deg2rad(89), 20, 10), [Grasp2D(50, 50, np.deg2rad(-89), 20, 10)])
    # +40° against -40° differs by 80°: a mirrored grasp must fail (a public implementation accepts it).
    assert not grasp_success(Grasp2D(50, 50, np.deg2rad(40), 20, 10), [Grasp2D(50, 50, np.deg2rad(-40), 20, 10)])
    assert mask_iou(np.eye(4), np.eye(4)) == 1.0
    assert mask_iou(np.eye(4), np.zeros((4, 4))) == 0.0


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    tokenizer = Tokenizer(["grasp", "the", "red", "blue", "can", "box", "leftmost"])
    return MapleGrasp(ModelConfig(vocabulary_size=len(tokenizer))), tokenizer


TEXTS = ["grasp the red can", "the blue box", "the leftmost can", "grasp the zebra"]


def _batch(tokenizer, n=4):
    rng = np.random.default_rng(0)
    rgb = torch.from_numpy(rng.integers(0, 255, (n, 120, 160, 3), dtype=np.uint8))
    depth = torch.from_numpy(rng.uniform(0.8, 0.9, (n, 120, 160)).astype(np.float32))
    ids = tokenizer.encode(TEXTS[:n])
    return normalise_input(rgb, depth), ids


def test_model_shapes_and_external_pooling_mask(tiny_model):
    model, tokenizer = tiny_model
    image, ids = _batch(tokenizer)
    out = model(image, ids)
    assert out.mask_logits.shape == (4, 1, 120, 160)
    assert out.grasp_maps.shape == (4, 4, 120, 160)
    assert out.confidence.shape == (4,)
    with torch.no_grad():
        evaluated = model.eval()(image, ids)
    model.train()
    assert ((evaluated.grasp_maps[:, 0] >= 0) & (evaluated.grasp_maps[:, 0] <= 1)).all(), "eval mode clamps quality"
    empty = model(image, ids, pooling_mask=torch.zeros(4, 1, 120, 160))
    # With nothing to pool, the grasp heads see zeros: the maps no longer depend on the image.
    assert torch.allclose(empty.grasp_maps[0], empty.grasp_maps[1], atol=1e-5)
    assert tokenizer.encode(["grasp the zebra"])[0, 2] == 1  # unknown word → <unk>


def test_a_dilated_grasp_head_sees_the_whole_object_and_warm_starts_from_a_plain_one(tiny_model, tmp_path):
    from maple_agent.training.train import warm_start

    plain, tokenizer = tiny_model
    wide = MapleGrasp(ModelConfig(vocabulary_size=len(tokenizer), head_dilations=(1, 2, 4, 8)))
    reach = {}
    for name, model in (("plain", plain), ("wide", wide)):
        pooled = torch.randn(1, model.config.feature_dim, 60, 80, requires_grad=True)
        model.grasp_head(pooled)[..., 30, 40].abs().sum().backward()  # the maps at one pixel...
        columns = (pooled.grad.abs().sum((0, 1, 2)) > 0).nonzero()  # ...read which pooled pixels
        reach[name] = int(columns.max() - columns.min()) + 1
    assert reach == {"plain": 5, "wide": 31}
    fresh = warm_start(wide, plain)
    assert fresh and all(name.startswith("grasp_head.") for name in fresh)
    torch.testing.assert_close(wide.stem[0].weight, plain.stem[0].weight)
    path = tmp_path / "wide.pt"
    checkpoint.save(path, wide, tokenizer, {})
    assert checkpoint.load(path)[0].config.head_dilations == (1, 2, 4, 8)


def test_a_few_training_steps_lower_the_loss(tiny_model):
    from maple_agent.training.train import losses

    model, tokenizer = tiny_model
    model = MapleGrasp(model.config)
    image, _ = _batch(tokenizer)
    mask = torch.zeros(4, 1, 120, 160)
    mask[:, :, 40:70, 60:90] = 1
    maps = torch.from_numpy(np.stack([rects_to_maps(np.array([[75.0, 55.0, 0.3, 20.0, 6.0]]), (120, 160))] * 4))
    rgb = (image[:, :3].permute(0, 2, 3, 1) * 255).to(torch.uint8)
    batch = {"rgb": rgb, "depth": torch.full((4, 120, 160), 0.85), "mask": mask, "maps": maps, "text": TEXTS}
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(15):
        terms = losses(model, tokenizer, batch, alpha=10.0, grasp=True)
        optimiser.zero_grad()
        terms["total"].backward()
        optimiser.step()
        first = first if first is not None else terms["total"].item()
    assert terms["total"].item() < 0.7 * first


def test_the_grasp_loss_takes_either_right_angle_where_two_are():
    from maple_agent.training.train import grasp_loss

    cube = rects_to_maps(np.array([[80.0, 60.0, 0.0, 12.0, 6.0], [80.0, 60.0, np.pi / 2, 12.0, 6.0]]), (120, 160))
    maps = torch.from_numpy(cube)[None]
    centre = (slice(None), slice(None), slice(58, 63), slice(78, 83))

    def loss_at_centre(theta: float) -> float:
        predicted = maps[:, :4].clone()
        predicted[:, 1], predicted[:, 2] = np.cos(2 * theta), np.sin(2 * theta)
        only_centre = torch.zeros_like(maps)
        only_centre[centre] = maps[centre]
        predicted[:, 0], predicted[:, 3] = only_centre[:, 0], only_centre[:, 3]
        return float(grasp_loss(predicted, only_centre, alpha=10.0))

    assert loss_at_centre(0.0) == pytest.approx(0.0, abs=1e-6)
    assert loss_at_centre(np.pi / 2) == pytest.approx(0.0, abs=1e-6)  # the other jaw axis is as right
    assert loss_at_centre(np.pi / 4) > 1e-3  # between them is wrong


def test_checkpoints_round_trip_and_refuse_bad_files(tiny_model, tmp_path):
    model, tokenizer = tiny_model
    path = tmp_path / "model.pt"
    checkpoint.save(path, model, tokenizer, {"note": "test"})
    loaded, loaded_tokenizer, meta = checkpoint.load(path)
    assert meta == {"note": "test"} and loaded_tokenizer.vocabulary == tokenizer.vocabulary
    image, ids = _batch(tokenizer)
    with torch.no_grad():
        torch.testing.assert_close(loaded(image, ids).mask_logits, model.eval()(image, ids).mask_logits)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(checkpoint.CheckpointError, match="not a readable"):
        checkpoint.load(corrupt)
    payload = torch.load(path, weights_only=True)
    payload["config"]["feature_dim"] = 32
    mismatched = tmp_path / "mismatched.pt"
    torch.save(payload, mismatched)
    with pytest.raises(checkpoint.CheckpointError, match="does not match"):
        checkpoint.load(mismatched)
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint"):
        checkpoint.load(tmp_path / "missing.pt")


def _oracle_rect(view, grasp6d):
    centre = view.project_world(grasp6d.pose.position[None])[0]
    tip = view.project_world((grasp6d.pose.position + 0.02 * grasp6d.closing_axis)[None])[0]
    du, dv = tip - centre
    theta = np.arctan2(-dv, du)
    theta = (theta + np.pi / 2) % np.pi - np.pi / 2
    px_per_m = np.hypot(du, dv) / 0.02
    return Grasp2D(centre[0], centre[1], theta, grasp6d.width * px_per_m, 0.02 * px_per_m)


def test_the_model_card_carries_the_run_configs_own_notes(tiny_model, tmp_path):
    from maple_agent.training.model_card import write_model_card

    config = tmp_path / "run.yaml"
    config.write_text("# Why this run: the labels changed.\n#   maple-agent data generate ...\nsteps: 10\n# not a "
                      "note\n")
    meta = {"train_config": {"command": f"maple-agent train --config {config} --ship", "data": []}, "params": 7}
    figures = [{"split": "test-seen", "n": 4, "top1": 0.5, "top5": 0.75, "mask_iou": 0.6, "by_band": {"L1": 1.0},
                "latency_ms_median": 9.0}]
    card = write_model_card(tmp_path / "card.md", meta, figures).read_text()
    assert "Why this run: the labels changed." in card and "maple-agent data generate ..." in card
    assert "not a note" not in card and "| test-seen | maplegrasp | 4 | 0.500 |" in card
    assert "more often" not in card
    meta["train_config"]["type_weights"] = {"wedge": 3.0}
    assert ("these target types more often: {'wedge': 3.0}"
            in write_model_card(tmp_path / "card3.md", meta, figures).read_text())
    config.unlink()  # a card written where the config is gone has no notes, and no error
    assert "## Notes" not in write_model_card(tmp_path / "card2.md", meta, figures).read_text()


def test_lost_top1_is_split_into_wrong_objects_and_wrong_grasps_by_type(tmp_path):
    from maple_agent.training.evaluate import Scored
    from maple_agent.training.model_card import write_model_card

    mask = np.zeros((40, 60), np.uint8)
    mask[10:20, 10:30] = 1
    elsewhere = np.roll(mask, 30, axis=1).astype(bool)

    def sample(kind):
        return {"rects": np.array([[20.0, 15.0, 0.0, 12.0, 5.0]]), "mask": mask, "band": 1, "n_objects": 3,
                "target_type": kind}

    right, crossed = Grasp2D(20, 15, 0.0, 12, 5, 1.0), Grasp2D(20, 15, np.pi / 2, 12, 5, 1.0)
    scored = Scored()
    scored.add(sample("wedge"), mask.astype(bool), [right])
    scored.add(sample("wedge"), mask.astype(bool), [crossed])  # the right object, the jaws turned 90°
    scored.add(sample("mug"), elsewhere, [])  # another object's mask
    failures = scored.figures()["failures"]
    assert failures["all"] == {"n": 3, "top1": 1 / 3, "wrong_object": 1, "wrong_grasp_on_right_object": 1}
    assert (failures["by_type"]["wedge"]["wrong_grasp_on_right_object"] == 1
            and failures["by_type"]["mug"]["wrong_object"] == 1)
    figures = [{"split": "val", "latency_ms_median": 9.0, **scored.figures()}]
    card = write_model_card(tmp_path / "card.md", {"train_config": {"data": []}}, figures).read_text()
    assert "| val | maplegrasp | 3 | 1 | 1 | wedge 1/2 |" in card


def test_lifting_the_oracle_rectangle_recovers_a_6dof_grasp_on_the_object(world):
    world.reset(seed=2, split="seen", n_objects=6)
    view = world.observe(("overhead",)).view("overhead")
    for obj in world.ground_truth():
        truth = oracle_grasps(obj)[0]
        lifted = lift_to_6dof(view, _oracle_rect(view, truth))
        assert np.linalg.norm(lifted.pose.position[:2] - truth.pose.position[:2]) < 0.015, obj.label
        assert abs(lifted.closing_axis @ truth.closing_axis) > np.cos(np.deg2rad(15)), obj.label
        assert lifted.width >= truth.width - 0.01


def test_lifting_survives_a_rectangle_too_narrow_or_turned_the_wrong_way(world):
    """The network's width and angle may be off; the 6-DoF grasp comes from the object's points."""
    world.reset(seed=2, split="seen", n_objects=6)
    view = world.observe(("overhead",)).view("overhead")
    for obj in world.ground_truth():
        # beside its handle the section is 68 of the hand's 80 mm: no room for a worse rectangle
        if obj.type_name == "mug":
            continue
        truth = oracle_grasps(obj)[0]
        rect = _oracle_rect(view, truth)
        mask = view.instance_ids == obj.instance_id
        narrow = lift_to_6dof(view, Grasp2D(rect.u, rect.v, rect.theta, rect.width * 0.4, rect.height), mask)
        assert narrow.width >= truth.width - 0.01, obj.label  # the jaw clears the whole cross-section
    world.reset(seed=23, split="seen", n_objects=1)  # a box longer than the hand opens
    view = world.observe(("overhead",)).view("overhead")
    (box,) = world.ground_truth()
    assert box.type_name == "box" and max(box.dims[:2]) > 0.08
    truth = oracle_grasps(box)[0]
    rect = _oracle_rect(view, truth)
    turned = lift_to_6dof(view, Grasp2D(rect.u, rect.v, rect.theta + np.pi / 2, rect.width, rect.height),
                          view.instance_ids == box.instance_id)
    assert abs(turned.closing_axis @ truth.closing_axis) > np.cos(np.deg2rad(35))


def test_lifting_a_rectangle_on_the_bare_table_fails_clearly(world):
    world.reset(seed=2, split="seen", n_objects=1)
    view = world.observe(("overhead",)).view("overhead")
    obj = world.ground_truth()[0]
    u, v = view.project_world(np.array([[obj.pose.position[0], -obj.pose.position[1] or 0.2, 0.0]]))[0]
    with pytest.raises(GraspFailed, match="no object points"):
        lift_to_6dof(view, Grasp2D(u, v, 0.0, 20, 5))


def test_a_shipped_cards_figures_are_remeasured_with_this_code_and_keep_its_record(tmp_path):
    from maple_agent.perception.maplegrasp.checkpoint import shipped_checkpoint
    from maple_agent.training.train import CARD_SPLITS, remeasure

    shipped = shipped_checkpoint("standard-l1")
    target = tmp_path / "model.pt"
    shutil.copyfile(shipped, target)
    with pytest.raises(ToolInputError, match="figures file"):
        remeasure(target, eval_n=4)
    shutil.copyfile(shipped.with_suffix(".json"), target.with_suffix(".json"))
    before = json.loads(target.with_suffix(".json").read_text())
    remeasure(target, eval_n=4)
    after = json.loads(target.with_suffix(".json").read_text())
    assert ([(f["split"], f["n"], f["variant"]) for f in after["figures"]]
            == [(split, 4, "standard-l1") for split in CARD_SPLITS])
    assert after["meta"] == before["meta"] and after["last_losses"] == before["last_losses"] is not None
    card = target.with_suffix(".md").read_text()
    assert "| test-seen | standard-l1 | 4 |" in card and json.dumps(before["last_losses"]) in card


def test_eval_says_which_of_a_test_splits_goals_its_figures_meet():
    from maple_agent.training.evaluate import goals_met

    seen = goals_met({"top1": 0.91, "mask_iou": 0.84, "latency_ms_median": 40.0}, "test-seen")
    assert {name: g["met"] for name, g in seen.items()} == {"top1": True, "mask_iou": False, "latency_ms_median": True}
    assert seen["top1"] == {"goal": 0.90, "measured": 0.91, "met": True}
    assert set(goals_met({"top1": 0.7, "latency_ms_median": 41.0}, "test-unseen")) == {"top1", "latency_ms_median"}


def test_the_pretrained_branch_reads_every_word_and_round_trips(tmp_path):
    from maple_agent.perception.maplegrasp.text import PretrainedReader

    torch.manual_seed(0)
    model = MapleGrasp(ModelConfig(vocabulary_size=0, text_encoder="all-minilm-l6-v2")).eval()
    reader = PretrainedReader()
    texts = ["grasp the red can", "could you grab the soda can, please?", "the pointy thing at the right end", "!!!"]
    read = reader.encode(texts)
    assert read.hidden.shape[0] == 4 and read.words[3].sum() == 0 and read.words[1].sum() == 7  # no words in "!!!"
    assert reader.unknown("grasp the teapot") == [] and reader.unknown("grasp the ☃") == ["☃"]
    image, _ = _batch(Tokenizer([]))
    with torch.no_grad():
        out = model(image, read)
    # a text of no words still reads
    assert out.mask_logits.shape == (4, 1, 120, 160) and torch.isfinite(out.mask_logits).all()
    path = tmp_path / "minilm.pt"
    checkpoint.save(path, model, reader, {})
    loaded, loaded_reader, _ = checkpoint.load(path)
    assert loaded.config.text_encoder == "all-minilm-l6-v2" and isinstance(loaded_reader, PretrainedReader)
    with torch.no_grad():
        torch.testing.assert_close(loaded(image, loaded_reader.encode(texts)).mask_logits, out.mask_logits)


def test_distilling_the_adapter_makes_it_read_as_the_word_branch(tiny_model):
    from maple_agent.training.train import TrainConfig, _token_words, distill_text

    assert (_token_words("Grasp the red-can.", [None, (0, 5), (6, 9), (10, 13), (13, 14), (14, 17), (17, 18), None])
            == [-1, 0, 1, 2, -1, 3, -1, -1])
    teacher, tokenizer = tiny_model
    student = MapleGrasp(ModelConfig(vocabulary_size=0, text_encoder="all-minilm-l6-v2"))
    config = TrainConfig(distill_steps=40, distill_lr=3e-3, batch_size=4, log_every=10, text_encoder="all-minilm-l6-v2",
                         init_from="x")
    curve = distill_text(student, teacher, tokenizer, TEXTS, config, progress=False)
    assert [c["distill_step"] for c in curve] == [10, 20, 30, 40]
    assert (curve[-1]["token_mse"] < 0.5 * curve[0]["token_mse"]
            and curve[-1]["sentence_mse"] < 0.5 * curve[0]["sentence_mse"])
