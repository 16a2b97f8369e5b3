"""The second mask source, mask ensembling and the zero-shot baseline, on real renders."""

import json
import pickle
from dataclasses import replace
from itertools import product

import cv2
import numpy as np
import pytest

from maple_agent.agent.plan import load_plan, with_vars
from maple_agent.agent.runner import Runner
from maple_agent.bench.episodes import plan_for
from maple_agent.data.refgrasp_sim import RefGraspShards, downsample, generate, grasp_targets
from maple_agent.errors import ToolInputError
from maple_agent.language.colours import find_colour_words
from maple_agent.perception.colour_names import colour, nearest_name, rgb8_to_lab
from maple_agent.perception.detector import MapleDetector
from maple_agent.perception.ensemble import EnsembleConfig, choose, choose_grasps, ensemble_detect
from maple_agent.perception.grounding import CENTRE_DROPS, TOP_OFFSETS, parse
from maple_agent.perception.metrics import angle_difference, grasp_success, rects_to_grasps
from maple_agent.perception.proposals import (
    ABOVE_TABLE,
    Candidate,
    MaskSource,
    ProposalSource,
    absorb_slivers,
    centre_drop,
    describe_region,
    footprint_rect,
    looks_like,
    regions,
    table_heights,
    top_offset,
)
from maple_agent.perception.zero_shot import RAMP_OFFSET, footprint_axis, geometric_grasps
from maple_agent.skills.commands import DEFAULT_PLAN
from maple_agent.skills.toolbox import Toolbox
from maple_agent.training import ensemble_sweep
from maple_agent.training.evaluate import evaluate_shards
from maple_agent.types import CameraIntrinsics, CameraView, Grasp2D, Pose
from maple_agent.world import profiles
from maple_agent.world.scene import KNOWN_TYPES, ObjectSpec, SceneSpec


def build(world, *objects: tuple[str, str, float, float]):
    """A hand-built scene: (type, colour, x, y) at scale 1, no yaw; returns the overhead view and ground truth."""
    spec = SceneSpec("all", 0, tuple(ObjectSpec(t, c, "medium", 1.0, x, y, 0.0) for t, c, x, y in objects))
    world.reset(seed=0, scene=spec)
    return world.observe(("overhead",)).view("overhead"), world.ground_truth()


def picked(view, query: str) -> int:
    """The instance id under the built-in source's best mask (ids are read only to judge)."""
    best = ProposalSource().propose(view, query)[0].mask
    ids, counts = np.unique(view.instance_ids[best], return_counts=True)
    return int(ids[np.argmax(counts)])


def ids_of(truth, label: str) -> int:
    return next(o.instance_id for o in truth if o.label == label)


# -- the colour lexicon -----------------------------------------------------------------------
def test_lexicon_reads_multi_word_and_unusual_colour_names():
    assert ([w.name for *_, w in find_colour_words("the burnt orange and navy blue mug".split())]
            == ["burnt orange", "navy blue"])
    assert nearest_name(np.full((5, 3), (220, 20, 60)), ("red", "blue", "green")) == "red"  # crimson's sRGB
    assert nearest_name(np.full((5, 3), (0, 0, 128))) == "blue"  # navy, in the eleven basic terms a log's label uses
    with pytest.raises(ToolInputError):
        colour("not a colour")


def test_an_8_bit_image_converts_to_cielab_as_its_float_values_do():
    rgb = np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    fast = rgb8_to_lab(rgb)  # the table of 256 linear values, float32
    assert fast.dtype == np.float32 and fast.shape == rgb.shape
    np.testing.assert_allclose(fast, rgb8_to_lab(rgb.astype(float)), atol=1e-3)
    np.testing.assert_allclose(rgb8_to_lab(np.array([[255, 255, 255], [0, 0, 0], [255, 0, 0]], np.uint8)),
                               # textbook Lab; the matrix has 4 decimals
                               [[100.0, 0.0, 0.0], [0.0, 0.0, 0.0], [53.24, 80.09, 67.20]], atol=0.05)


COLOURED = (("block", "red", 0.45, 0.18), ("block", "blue", 0.45, 0.0), ("block", "cyan", 0.45, -0.18),
            ("block", "black", 0.62, 0.1), ("block", "green", 0.62, -0.1))


@pytest.mark.parametrize("word, meant", [("crimson", "red"), ("navy", "blue"), ("teal", "cyan"), ("emerald", "green"),
                                         ("charcoal", "black"), ("red", "red"), ("blue", "blue")])
def test_named_colours_pick_the_right_region_on_a_rendered_scene(world, word, meant):
    view, truth = build(world, *COLOURED)
    assert picked(view, f"Pick up the {word} block.") == ids_of(truth, f"{meant} block")


def test_regions_cover_each_object_once_without_instance_ids(world):
    view, truth = build(world, *COLOURED)
    found = regions(view)
    assert len(found) == len(truth)
    for obj in truth:
        truth_mask = view.instance_ids == obj.instance_id
        best = max(found, key=lambda r: (r.mask & truth_mask).sum())
        assert (best.mask & truth_mask).sum() / (best.mask | truth_mask).sum() > 0.8
        assert abs(best.height - obj.dims[2]) < 0.01
    assert np.nanmedian(np.abs(table_heights(view)[view.instance_ids == 0])) < 0.002
    # no type is both: all still ranked
    assert len(ProposalSource().propose(view, "the small round block")) == len(truth)
    for word in ("red", "blue", "black", "green"):
        # what a log calls it
        assert ProposalSource().propose(view, f"the {word} block")[0].label.startswith(f"{word} ")


@pytest.mark.parametrize("centre", [(5, 5), (120, 160)])
def test_a_regions_measures_are_those_of_the_whole_image_also_where_the_image_cuts_it(world, centre):
    view, _ = build(world, *COLOURED)  # its colours and points; the heights are made up
    vs, us = np.mgrid[: view.depth.shape[0], : view.depth.shape[1]]
    r = np.hypot(vs - centre[0], us - centre[1])
    mask = r < 30
    # a rim around a lower floor; at (5, 5) cut by the image's corner
    cup = np.where(mask, np.where(r < 24, 0.02, 0.08), np.nan)
    region = describe_region(view, mask, cup, view.point_cloud())
    assert region.centre_drop == pytest.approx(centre_drop(mask, cup)) and region.centre_drop > 0.5
    assert region.top_offset == pytest.approx(top_offset(view.point_cloud()[mask], cup[mask])[1])
    assert region.height == pytest.approx(np.percentile(cup[mask], 95)) and region.mask is mask


def test_a_views_point_cloud_and_table_heights_are_derived_once_read_only_and_stay_behind_when_it_is_sent(world):
    view, _ = build(world, *COLOURED)
    heights, cloud = table_heights(view), view.point_cloud()
    # the source, the rule and the grasp share them
    assert table_heights(view) is heights and np.shares_memory(view.point_cloud(), cloud)
    np.testing.assert_array_equal(view.point_cloud(2), cloud[::2, ::2])
    with pytest.raises(ValueError, match="read-only"):
        heights[0, 0] = 1.0  # a caller cannot spoil them for the next
    sent = pickle.loads(pickle.dumps(view))  # as to the log's writer process: the frame, not what was derived from it
    assert sent._derived == {} and len(pickle.dumps(view)) < cloud.nbytes
    np.testing.assert_array_equal(table_heights(sent), heights)
    moved = replace(view, depth=view.depth + 0.01)  # another frame: derived afresh
    assert (not np.shares_memory(moved.point_cloud(), cloud)
            and moved.point_cloud()[..., 2].mean() < cloud[..., 2].mean())


# -- relations on hand-built scenes ---------------------------------------------------------------------
def test_parser_splits_target_relation_and_anchors():
    q = parse("Get the small crimson cylindrical object between the blue box and the teal mug.")
    assert ((q.target.size, q.target.colour.name, q.target.shape, q.relation)
            == ("small", "crimson", "cylindrical", "between"))
    assert [(a.noun, a.colour.name) for a in q.anchors] == [("box", "blue"), ("mug", "teal")]
    assert parse("Grasp the coffee mug on the far left.").target.noun == "coffee mug"
    assert parse("Can you grab the can behind the red block?").relation == "behind"
    with pytest.raises(ToolInputError):
        parse("?!")


ROW = (("block", "yellow", 0.50, 0.16), ("block", "yellow", 0.50, 0.0), ("block", "yellow", 0.50, -0.16),
       ("can", "red", 0.64, 0.0), ("ball", "green", 0.40, 0.0))


@pytest.mark.parametrize("query, meant", [
    ("the leftmost block", 0), ("the block on the far right", 2), ("the block behind the green ball", 1),
    ("the block in front of the red can", 1), ("the nearest object", 4), ("the furthest thing", 3),
    ("the block to the left of the red can", 0), ("the object between the red can and the green ball", 1),
])
def test_relations_pick_the_right_region(world, query, meant):
    view, truth = build(world, *ROW)
    assert picked(view, query) == truth[meant].instance_id


def test_an_open_mug_is_told_from_a_tin_and_a_can_by_its_centre_drop(world):
    for kind in ("mug", "tin", "wedge"):  # the shipped tables are what rendering each type alone measures
        measured = profiles.measure(world, kind)
        assert measured["centre_drop"] == pytest.approx(CENTRE_DROPS[kind], abs=0.05)
        assert measured["top_offset"] == pytest.approx(TOP_OFFSETS[kind], abs=0.05)
    view, truth = build(world, ("mug", "white", 0.50, 0.12), ("tin", "white", 0.50, -0.12), ("can", "white", 0.62, 0.0))
    for kind in ("mug", "tin", "can"):
        assert picked(view, f"grasp the {kind}") == ids_of(truth, f"white {kind}"), kind
    found = regions(view)
    mug = max(found, key=lambda r: (r.mask & (view.instance_ids == ids_of(truth, "white mug"))).sum())
    assert mug.centre_drop > 0.7 and all(r.centre_drop < 0.1 for r in found if r is not mug)


# -- the rule ----------------------------------------------------------------------------------------
def square(u0, v0, size=10, shape=(60, 80)):
    mask = np.zeros(shape, bool)
    mask[v0 : v0 + size, u0 : u0 + size] = True
    return mask


def test_ensemble_rule_on_constructed_masks():
    network = square(20, 20).astype(np.float32)
    a, b = Candidate(square(50, 30), 1.0, "a"), Candidate(square(24, 22), 0.6, "b")
    config = EnsembleConfig(threshold=0.8, top_k=2)
    low = choose(network, 0.5, [a, b], config)
    assert low.candidate is b and low.mask is b.mask and low.iou > 0.3  # the highest overlap, not the source's best
    assert choose(network, 0.9, [a, b], config).mask is None  # confident: the network's own
    assert choose(network, 0.9, [a, b], config, force=True).candidate is b
    unread = choose(network, 0.9, [a, b], config, unread=["crimson"])  # the network never read the word that picks
    assert unread.candidate is a and "crimson" in unread.reason  # so the source's best, whatever the overlap
    assert choose(network, 0.5, [a, b], EnsembleConfig(threshold=0.8, top_k=1)).candidate is a  # b not among the top 1
    apart = Candidate(square(60, 45), 0.9, "far")
    assert choose(network, 0.5, [apart, a], config).candidate is apart  # none overlaps: the source's best
    assert choose(network, 0.5, [], config).mask is None
    with pytest.raises(ToolInputError):
        EnsembleConfig(threshold=2.0)


def flat_view(shape=(60, 80)) -> CameraView:
    """A camera 0.5 m above an empty table: enough for geometric grasps on a given mask."""
    height, width = shape
    return CameraView("overhead", np.zeros((height, width, 3), np.uint8), np.full(shape, 0.5, np.float32),
                      np.zeros(shape, np.int32), CameraIntrinsics(width, height, 100.0, 100.0, width / 2, height / 2),
                      Pose(np.array([0.0, 0.0, 0.5])))


def test_grasp_rule_keeps_confident_network_grasps_and_else_takes_the_masks_geometry():
    bar = np.zeros((60, 80), np.float32)
    bar[25:33, 20:60] = 1.0  # 40 px along u, 8 px across: the jaws must close along v
    network = [Grasp2D(40.0, 29.0, 0.0, 12.0, 4.0, 0.8), Grasp2D(30.0, 29.0, 0.0, 12.0, 4.0, 0.3)]
    config = EnsembleConfig(grasp_threshold=0.5)
    kept, why = choose_grasps(flat_view(), bar, network, config)
    assert kept is network and "0.80 >= τ_q 0.50" in why
    unsure, why = choose_grasps(flat_view(), bar, network[1:], config)
    assert unsure is not network[1:] and "geometry" in why
    assert abs(unsure[0].u - 39.5) < 1 and abs(unsure[0].v - 28.5) < 1 and abs(abs(unsure[0].theta) - np.pi / 2) < 0.05
    # confident, but of a shape never learnt
    named, why = choose_grasps(flat_view(), bar, network, config, names=["dumbbell"])
    assert named[0].u == unsure[0].u and "dumbbell" in why
    speck = np.zeros((60, 80), np.float32)
    speck[10, 10] = 1.0
    # no geometry to grasp: the network's
    assert choose_grasps(flat_view(), speck, network[1:], config)[0] == network[1:]
    assert choose_grasps(flat_view(), bar, [], config)[0][0].u == unsure[0].u  # no network grasp at all
    with pytest.raises(ToolInputError):
        EnsembleConfig(grasp_threshold=-0.1)


def test_a_mask_reads_as_the_type_it_looks_like_and_the_table_sends_those_grasps_to_geometry(world):
    view, truth = build(world, ("bottle", "red", 0.5, 0.15), ("can", "blue", 0.5, -0.12), ("wedge", "green", 0.62, 0.0))
    masks = {o.label.split()[-1]: view.instance_ids == o.instance_id for o in truth}
    assert ({kind: looks_like(view, mask) for kind, mask in masks.items()}
            == {"bottle": "bottle", "can": "can", "wedge": "wedge"})
    assert looks_like(view, np.zeros_like(masks["can"])) is None  # nothing above the table to measure
    network = [Grasp2D(10.0, 10.0, 0.0, 12.0, 4.0, 0.9)]  # confident: only the table can overrule it
    config = EnsembleConfig(geometric_types=("bottle", "wedge"))
    for kind, mask in masks.items():
        grasps, why = choose_grasps(view, mask.astype(np.float32), network, config)
        if kind == "can":
            assert grasps is network
        else:
            assert grasps[0] == geometric_grasps(view, mask, 1)[0] and f"looks like a {kind}" in why
    assert choose_grasps(view, masks["bottle"].astype(np.float32), network, EnsembleConfig())[0] is network  # no table
    with pytest.raises(ToolInputError):
        EnsembleConfig(geometric_types=("teapot",))


@pytest.mark.parametrize("kind", ["bottle", "flask", "cone", "wedge", "box", "can", "dumbbell", "pill", "carton"])
def test_geometric_grasp_closes_on_the_section_where_the_pads_meet_the_object(world, kind):
    """Against the oracle's rectangles at the dataset's resolution: a bottle or flask by its
    neck, not across its footprint (which fails the flask), a cone across its upper part,
    a wedge across its length, not its slope."""
    full, truth = build(world, (kind, "red", 0.5, 0.05))
    frame = downsample(full)  # the resolution the metric is taken at, as in the dataset
    view = CameraView("overhead", frame.rgb, frame.depth.astype(np.float32), frame.instance_ids.astype(np.int32),
                      frame.intrinsics, frame.camera)
    rects, _ = grasp_targets(truth[0], frame.intrinsics, frame.camera)
    grasp = geometric_grasps(view, view.instance_ids == truth[0].instance_id, 1)[0]
    assert grasp_success(grasp, rects_to_grasps(rects))
    if kind in ("bottle", "flask"):
        vs, us = np.nonzero(view.instance_ids == truth[0].instance_id)
        assert grasp.width < 0.8 * min(np.ptp(us), np.ptp(vs))  # the footprint's rectangle is 1.15 times it


@pytest.mark.parametrize("x, y", [(0.6, -0.15), (0.68, 0.15)])
def test_the_jaws_close_across_the_footprint_on_the_table_not_its_outline_in_perspective(world, x, y):
    """Far off the camera's axis a wedge's high end looms: its outline's narrow axis in the
    image is turned by 90° from its footprint's, which the jaws must close along."""
    full, truth = build(world, ("wedge", "red", x, y))
    frame = downsample(full)
    view = CameraView("overhead", frame.rgb, frame.depth.astype(np.float32), frame.instance_ids.astype(np.int32),
                      frame.intrinsics, frame.camera)
    truths = rects_to_grasps(grasp_targets(truth[0], frame.intrinsics, frame.camera)[0])
    mask = view.instance_ids == truth[0].instance_id
    vs, us = np.nonzero(mask)
    (_, _), (a, b), angle = cv2.minAreaRect(np.column_stack([us, vs]).astype(np.float32))
    outline = -np.deg2rad(angle if a <= b else angle + 90.0)
    assert min(angle_difference(outline, t.theta) for t in truths) > np.deg2rad(60)  # the image would mislead
    theta, _ = footprint_axis(view, mask)
    assert min(angle_difference(theta, t.theta) for t in truths) < np.deg2rad(5)
    assert grasp_success(geometric_grasps(view, mask, 1)[0], truths)


@pytest.mark.parametrize("yaw", [0.4, 1.3, 2.2])
def test_a_ramp_closes_along_its_ridge_even_when_its_mask_misses_its_thin_low_end(world, yaw):
    """A network's mask often misses a wedge's low tip: what is left is shorter along the
    slope than along the ridge, so its footprint's narrow axis turns by 90°. Its top sits at
    one end (a pyramid's in its middle), which says it is a ramp and which way its ridge runs."""
    spec = SceneSpec("all", 0,
                     (ObjectSpec("wedge", "red", "medium", 1.0, 0.5, 0.05, yaw),
                      ObjectSpec("pyramid", "blue", "medium", 1.0, 0.5, -0.15, yaw)))
    world.reset(seed=0, scene=spec)
    wedge, pyramid = world.ground_truth()
    frame = downsample(world.observe(("overhead",)).view("overhead"))
    view = CameraView("overhead", frame.rgb, frame.depth.astype(np.float32), frame.instance_ids.astype(np.int32),
                      frame.intrinsics, frame.camera)
    heights = np.nan_to_num(table_heights(view), nan=0.0)
    masks = {o.label.split()[-1]: (view.instance_ids == o.instance_id) & (heights > ABOVE_TABLE)
             for o in (wedge, pyramid)}
    offsets = {kind: top_offset(view.point_cloud()[m], heights[m]) for kind, m in masks.items()}
    assert offsets["wedge"][1] > RAMP_OFFSET > 0.3 > offsets["pyramid"][1]
    assert looks_like(view, masks["wedge"]) == "wedge" and looks_like(view, masks["pyramid"]) != "wedge"
    cut = masks["wedge"] & (heights > 0.015)
    (_, _), (a, b), angle = footprint_rect(view.point_cloud()[cut])
    narrow = np.deg2rad(angle if a <= b else angle + 90.0)
    slope = offsets["wedge"][0] / np.linalg.norm(offsets["wedge"][0])
    # the cut footprint's narrow axis runs down the slope
    assert abs(np.cos(narrow) * slope[0] + np.sin(narrow) * slope[1]) > 0.9
    truths = rects_to_grasps(grasp_targets(wedge, frame.intrinsics, frame.camera)[0])
    assert grasp_success(geometric_grasps(view, cut, 1)[0], truths)


def test_a_strip_split_off_an_object_joins_it_and_a_lone_one_stays():
    points = np.zeros((40, 60, 3))
    points[..., 1], points[..., 0] = np.meshgrid(np.arange(60) * 0.002, np.arange(40) * 0.002)  # 2 mm pixels
    labels = np.zeros((40, 60), np.int32)
    labels[5:25, 5:25] = 1  # a 4 cm object
    labels[5:25, 25:28] = 2  # a 6 mm strip on its side
    labels[30:32, 40:58] = 3  # a 4 mm strip alone
    absorbed = absorb_slivers(labels, points)
    assert set(np.unique(absorbed[5:25, 5:28])) == {1} and set(np.unique(absorbed[30:32, 40:58])) == {3}


def test_only_a_noun_no_seen_type_has_makes_the_rule_unsure():
    config = EnsembleConfig()
    assert config.unknown_nouns("the crimson dumbbell") == ["dumbbell"]
    assert config.unknown_nouns("the teapot left of the red flask") == ["teapot", "flask"]
    for query in ("grasp the burnt orange can", "the red can", "could you grab the can that is red, please",
                  "the red one"):
        assert config.unknown_nouns(query) == []
    assert EnsembleConfig(unknown_nouns_unsure=False).unknown_nouns("the dumbbell") == []


def test_the_sweep_picks_the_best_mean_of_both_splits_within_the_budget_on_seen():
    def row(tau, seen, unseen):
        return {"top_k": 1, "threshold": tau, "grasp_threshold": 0.0, "top1": seen, "unseen_top1": unseen}

    rows = [row(0.0, 0.85, 0.60), row(0.9, 0.86, 0.70), row(0.95, 0.852, 0.78), row(1.01, 0.83, 0.90)]
    # 1.01 has the best mean but costs 3 points on seen
    assert ensemble_sweep.best(rows, budget=0.01)["threshold"] == 0.95
    assert ensemble_sweep.best(rows, budget=0.0)["threshold"] == 0.9
    # less unseen, better mean
    assert ensemble_sweep.best(rows + [row(0.97, 0.856, 0.776)], budget=0.01)["threshold"] == 0.97
    # tie: more seen
    assert (ensemble_sweep.best(rows + [row(0.97, 0.856, 0.776), row(0.99, 0.858, 0.774)], budget=0.01)["threshold"]
            == 0.99)


def test_a_type_joins_the_geometric_table_only_when_geometry_wins_it_beyond_chance():
    duels = {"bottle": np.array([11, 1]), "wedge": np.array([10, 4]), "pill": np.array([10, 0]),
             "mug": np.array([12, 42]),
             "tin": np.array([0, 0]), "carton": np.array([1, 0])}
    # wedge's +6 of 14 is under 2·√14; one win is chance
    assert ensemble_sweep.geometric_types(duels) == ("bottle", "pill")


def test_sweep_scores_the_whole_rule_on_both_val_splits_and_writes_the_setting(tmp_path, checkpoint_path):
    dirs = {split: tmp_path / split for split in ensemble_sweep.SPLITS}
    for split, directory in dirs.items():
        generate(split, 12, directory, seed=1, workers=1)
    summary = ensemble_sweep.run(data_dirs=dirs, checkpoint_path=checkpoint_path, out=tmp_path / "e.json",
                                 progress=False)
    written = json.loads((tmp_path / "e.json").read_text())
    setting = (summary["top_k"], summary["threshold"], summary["grasp_threshold"])
    assert ({(r["top_k"], r["threshold"]) for r in written["mask_table"]}
            == set(product(ensemble_sweep.TOP_KS, ensemble_sweep.THRESHOLDS)))
    assert [r["grasp_threshold"] for r in written["grasp_table"]] == list(ensemble_sweep.GRASP_THRESHOLDS)
    assert {(r["top_k"], r["threshold"], r["grasp_threshold"])
            for r in written["mask_table"] + written["grasp_table"]} >= {setting}
    assert (summary["val_top1"] >= summary["val_top1_best"] - ensemble_sweep.COST_BUDGET
            >= summary["val_top1_network_alone"] - ensemble_sweep.COST_BUDGET)
    # at τ = 0 only unknown nouns make the rule step in: never on val, on val-unseen for every query naming an
    # unseen thing
    unseen = RefGraspShards(dirs["val-unseen"], "val-unseen")
    unread = np.mean([bool(EnsembleConfig().unknown_nouns(str(unseen[i]["text"]))) for i in range(len(unseen))])
    alone = [r for r in written["mask_table"] if r["threshold"] == 0.0]
    assert all(r["ensembled_fraction"] == 0.0 and r["unseen_ensembled_fraction"] == pytest.approx(unread)
               for r in alone) and unread > 0
    # the sweep's figures are the evaluated rule's: the same Top-1 on the same samples
    loaded = EnsembleConfig.load(tmp_path / "e.json")
    assert (loaded.top_k, loaded.threshold, loaded.grasp_threshold) == setting
    detector = MapleDetector(checkpoint_path)
    assert (evaluate_shards(detector, unseen, method="maplegrasp+ensemble", config=loaded, progress=False)["top1"]
            == pytest.approx(summary["val_unseen_top1"]))
    every = tuple(kind.name for kind in KNOWN_TYPES)  # and with a type table that sends every grasp to geometry
    swept = ensemble_sweep.collect(detector, unseen, ProposalSource(), progress=False).score(*setting, every)["top1"]
    every_type = replace(loaded, geometric_types=every)
    assert (evaluate_shards(detector, unseen, method="maplegrasp+ensemble", config=every_type, progress=False)["top1"]
            == pytest.approx(swept))
    assert summary["checkpoint_sha256"] == detector.sha256 and summary["n"] == {"val": 12, "val-unseen": 12}


# -- a plugged-in source, end to end ---------------------------------------------------------------------
class TallestSource:
    """Another MaskSource: only whatever stands tallest, by depth alone (no colour, no words)."""

    name = "tallest"

    def propose(self, view, query):
        heights = np.nan_to_num(table_heights(view), nan=0.0)
        n, labels = cv2.connectedComponents((heights > 0.01).astype(np.uint8))
        found = [labels == k for k in range(1, n) if (labels == k).sum() > 20]
        found.sort(key=lambda m: -np.percentile(heights[m], 95))
        return [Candidate(found[0], 1.0, "tall")] if found else []


def test_a_plugged_in_mask_source_is_used_end_to_end(world, checkpoint_path):
    assert isinstance(TallestSource(), MaskSource)
    build(world, ("carton", "green", 0.52, 0.12), ("puck", "orange", 0.52, -0.12))
    carton = ids_of(world.ground_truth(), "green carton")
    with Toolbox(world, log_dir=None, checkpoint=checkpoint_path, mask_source=TallestSource()) as toolbox:
        result = toolbox.call("ensemble_masks", {"query": "the orange puck", "force": True})
        assert (result["ok"] and result["ensembled"] and result["mask_source"] == "tallest"
                and result["candidate_label"] == "tall")
        assert (result["geometric_types"] == list(EnsembleConfig.load().geometric_types)
                and "carton" in result["geometric_types"])
        # the tallest thing, read by its geometry
        assert result["geometric_grasps"] and "looks like a carton" in result["grasp_reason"]
        record = toolbox.store.mask(result["mask_id"])
        view = toolbox.store.view(result["observation_id"], "overhead")
        assert record.source == "tallest" and np.median(view.instance_ids[record.binary]) == carton
        detected = toolbox.call("detect_grasp",
                                {"query": "the orange puck", "observation_id": result["observation_id"]})
        given = toolbox.call("ensemble_masks",
                             {"query": "the orange puck", "observation_id": detected["observation_id"],
                                                # against MapleGrasp's stored mask
                                                "mask_id": detected["mask_id"], "force": True})
        assert given["ok"] and given["mask_source"] == "tallest" and given["mask_id"] != detected["mask_id"]
        assert toolbox.call("ensemble_masks", {"query": "the orange puck", "observation_id": given["observation_id"],
                                               # not MapleGrasp's
                                               "mask_id": given["mask_id"]})["error"]["kind"] == "invalid_input"
        other = toolbox.call("observe", {})
        wrong = toolbox.call("ensemble_masks", {"query": "the orange puck", "observation_id": other["observation_id"],
                                                "mask_id": result["mask_id"]})
        assert wrong["error"]["kind"] == "invalid_input" and "was made from" in wrong["error"]["message"]
        _, read = ensemble_detect(toolbox.detector, TallestSource(), view, "the vermilion puck",
                                  EnsembleConfig(threshold=0.0))
        assert read.mask is None  # a colour word it never trained on is no sign it is lost
        _, untrained = ensemble_detect(toolbox.detector, TallestSource(), view, "the dumbbell",
                                       EnsembleConfig(threshold=0.0))
        assert "dumbbell" in untrained.reason  # an unseen type's noun: in the vocabulary, never trained
        assert untrained.geometric and "dumbbell" in untrained.grasp_reason  # and a shape the grasp heads never saw
        summary = Runner(toolbox).run(with_vars(plan_for(load_plan(DEFAULT_PLAN), "zero-shot"),
                                                {"query": "the carton"}))
    lifted = next(o for o in world.ground_truth() if o.instance_id == carton)
    # the tallest thing was picked, whatever the words said; they name it, since verify_grasp checks the words
    assert summary.success and lifted.pose.position[2] > 0.12
    assert any(s.tool == "zero_shot_grasp" for s in summary.steps)


def test_pooling_a_second_mask_reuses_the_first_pass_and_changes_nothing(world):
    detector = MapleDetector()
    world.reset(seed=3, split="seen", n_objects=5)
    view = world.observe(("overhead",)).view("overhead")
    first = detector.detect(view, "the red can")
    other = (view.instance_ids == world.ground_truth()[0].instance_id).astype(np.float32)
    fresh = detector.detect(view, "the red can", pooling_mask=other)
    reused = detector.detect(view, "the red can", pooling_mask=other, reuse=first)
    assert reused.features is first.features
    np.testing.assert_allclose(reused.quality, fresh.quality, atol=1e-5)
    np.testing.assert_allclose(reused.mask, fresh.mask, atol=1e-5)
    assert ([(g.u, g.v, round(g.theta, 5)) for g in reused.grasps]
            == [(g.u, g.v, round(g.theta, 5)) for g in fresh.grasps])
    # another query: computed afresh
    assert detector.detect(view, "the blue ball", reuse=first).features is not first.features
    bare = detector.detect(view, "the red can", grasps=False)  # what ensembling asks first: the mask and its confidence
    assert bare.grasps == [] and bare.quality is None and bare.confidence == pytest.approx(first.confidence)
    completed = detector.detect(view, "the red can", reuse=bare)  # the grasp heads alone, on the network's own mask
    np.testing.assert_allclose(completed.quality, first.quality, atol=1e-6)
    assert ([(g.u, g.v, round(g.theta, 5)) for g in completed.grasps]
            == [(g.u, g.v, round(g.theta, 5)) for g in first.grasps])
