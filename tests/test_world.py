"""The tabletop world: seeded scenes, cameras, ground truth kept apart."""

import numpy as np
import pytest

from maple_agent.errors import ToolInputError
from maple_agent.world.scene import (
    CATALOG,
    COLOURS,
    UNSEEN_TYPES,
    sample_scene,
    types_in_split,
)


def test_catalog_has_the_breadth_the_benchmark_needs():
    graspable = [t for t in CATALOG if t.graspable]
    assert len(graspable) >= 20
    assert len({t.family for t in graspable}) >= 5
    assert len(COLOURS) >= 10
    unseen = [t for t in graspable if t.name in UNSEEN_TYPES]
    assert 0.25 <= len(unseen) / len(graspable) <= 0.35
    seen_names = {t.name for t in types_in_split("seen")}
    assert not seen_names & UNSEEN_TYPES


def test_same_seed_same_scene_and_unseen_split_only_unseen_types():
    assert sample_scene(11, "seen", 8) == sample_scene(11, "seen", 8)
    assert sample_scene(11, "seen", 8) != sample_scene(12, "seen", 8)
    unseen = sample_scene(5, "unseen", 8)
    assert {o.type_name for o in unseen.objects} <= UNSEEN_TYPES


def test_settled_scene_is_reproducible_and_objects_rest_on_the_table(world):
    world.reset(seed=4, split="seen", n_objects=8)
    first = [o.pose.position for o in world.ground_truth()]
    world.reset(seed=4, split="seen", n_objects=8)
    second = [o.pose.position for o in world.ground_truth()]
    np.testing.assert_allclose(first, second, atol=1e-9)
    for obj in world.ground_truth():
        assert -0.003 < obj.pose.position[2] < 0.01, obj  # base frame on the table top
    xy = np.array([o.pose.position[:2] for o in world.ground_truth()])
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert gaps.min() > 0.04


def test_observation_carries_rgbd_ids_intrinsics_and_pose(world):
    world.reset(seed=1, split="seen", n_objects=5)
    obs = world.observe()
    for name in ("overhead", "wrist"):
        view = obs.view(name)
        h, w = view.depth.shape
        assert view.rgb.shape == (h, w, 3) and view.rgb.dtype == np.uint8
        assert view.instance_ids.shape == (h, w)
        assert np.isfinite(view.depth).all()
    overhead = obs.view("overhead")
    assert set(np.unique(overhead.instance_ids)) == {0, 1, 2, 3, 4, 5}, "all objects visible, arm out of view"
    assert obs.joint_positions.shape == (7,)


def test_depth_deprojects_onto_each_objects_geometry(world):
    world.reset(seed=2, split="seen", n_objects=6)
    view = world.observe(("overhead",)).view("overhead")
    cloud = view.point_cloud()
    table = cloud[view.instance_ids == 0]
    assert np.median(np.abs(table[:, 2])) < 0.002, "the table top deprojects to z = 0"
    for obj in world.ground_truth():
        points = cloud[view.instance_ids == obj.instance_id]
        assert len(points) > 20
        centre = obj.pose.position
        radius = 0.5 * np.linalg.norm(obj.dims) + 0.003
        assert np.linalg.norm(points - centre - [0, 0, obj.dims[2] / 2], axis=1).max() < radius, obj.label
        assert points[:, 2].max() == pytest.approx(obj.dims[2], abs=0.006), obj.label


def test_projection_round_trips_deprojection(world):
    world.reset(seed=3, split="seen", n_objects=3)
    view = world.observe(("overhead",)).view("overhead")
    cloud = view.point_cloud()
    v, u = 100, 150
    uv = view.project_world(cloud[v, u][None])[0]
    np.testing.assert_allclose(uv, [u, v], atol=1e-3)


def test_bad_input_gets_clear_errors(world):
    with pytest.raises(ToolInputError, match="unknown split"):
        world.reset(seed=0, split="mystery")
    with pytest.raises(ToolInputError, match="n_objects"):
        world.reset(seed=0, n_objects=40)
    with pytest.raises(ToolInputError, match="seed"):
        world.reset(seed="zero")
    world.reset(seed=0)
    with pytest.raises(ToolInputError, match="unknown camera"):
        world.observe(("ceiling",))
