"""IK and motions on the real simulator: reach, refuse, pick."""

import numpy as np
import pytest

from maple_agent.control.ik import DifferentialIK, pose_error
from maple_agent.control.motions import Motions
from maple_agent.errors import GraspFailed, ToolInputError, Unreachable
from maple_agent.types import Grasp6D, Pose
from maple_agent.world.oracle import oracle_grasps
from maple_agent.world.robot import embedded_panda
from maple_agent.world.scene import sample_scene


@pytest.fixture(scope="module")
def ik():
    return DifferentialIK(embedded_panda())


def test_ik_reaches_random_reachable_poses(ik):
    robot = embedded_panda()
    rng = np.random.default_rng(0)
    home = np.asarray(robot.q_home)
    reached = 0
    for _ in range(10):
        q_goal = np.clip(home + rng.uniform(-0.6, 0.6, 7), ik.q_min + 0.05, ik.q_max - 0.05)
        target = ik.fk(q_goal)
        q = ik.solve(target, home)
        error = pose_error(ik.fk(q), target)
        assert error.position <= 0.002 and np.rad2deg(error.rotation) <= 1.0
        reached += 1
    assert reached == 10


def test_ik_reports_unreachable_poses(ik):
    home = np.asarray(embedded_panda().q_home)
    with pytest.raises(Unreachable, match="reaches"):
        ik.solve(Pose(np.array([1.5, 0.0, 0.3])), home)
    with pytest.raises(Unreachable, match="cannot reach"):
        # Inside the reach sphere but behind the base pointing up through the body: out of limits.
        ik.solve(Pose(np.array([-0.05, 0.0, 0.05]), np.array([0.0, 1.0, 0.0, 0.0])), home)


def _pick_and_hold(world, motions, target, grasp):
    """Grasp, lift and hold; returns the grasp report after asserting the target rose between both fingers."""
    start_z = target.pose.position[2]
    report = motions.grasp(grasp)
    motions.lift()
    motions.hold(1.0)
    body = world.model.body(target.body).id
    assert world.data.xpos[body][2] - start_z > 0.15
    left, right = world.finger_contacts()
    assert body in left and body in right
    return report


def test_pick_one_object_with_the_oracle(world):
    world.reset(seed=0, split="seen", n_objects=1)
    target = world.ground_truth()[0]
    assert _pick_and_hold(world, Motions(world), target, oracle_grasps(target)[0]).holding


def test_a_grasp_slid_to_the_end_of_a_book_still_lifts_it(world):
    """The ground truth slides boxes' grasps along their length: the farthest must work."""
    seed = next(s for s in range(100) if sample_scene(s, "seen", 1).objects[0].type_name == "book")
    world.reset(seed=seed, split="seen", n_objects=1)
    target = world.ground_truth()[0]
    centre, *_, farthest = oracle_grasps(target, slides=2)
    assert np.linalg.norm(farthest.pose.position - centre.pose.position) > 0.02
    _pick_and_hold(world, Motions(world), target, farthest)


def test_grasping_air_fails_with_grasp_failed(world):
    world.reset(seed=0, split="seen", n_objects=1)
    motions = Motions(world)
    empty = Pose.from_matrix(np.array([0.45, 0.2, 0.05]), np.diag([1.0, -1.0, -1.0]))
    if np.linalg.norm(world.ground_truth()[0].pose.position[:2] - empty.position[:2]) < 0.1:
        empty = Pose(empty.position * [1, -1, 1], empty.quat)
    with pytest.raises(GraspFailed, match="jaw closed"):
        motions.grasp(Grasp6D(empty, width=0.04))


def test_bad_grasps_are_refused_before_moving(world):
    world.reset(seed=0, split="seen", n_objects=1)
    motions = Motions(world)
    q_before = world.arm_q()
    with pytest.raises(ToolInputError, match="finite"):
        Pose(np.array([np.nan, 0.0, 0.1]))
    with pytest.raises(ToolInputError, match="exceeds"):
        motions.pregrasp(Grasp6D(Pose(np.array([0.5, 0.0, 0.05])), width=0.12))
    with pytest.raises(Unreachable):
        motions.pregrasp(Grasp6D(Pose(np.array([1.4, 0.0, 0.05])), width=0.04))
    np.testing.assert_allclose(world.arm_q(), q_before, atol=1e-6)


def test_oriented_grasp_tilted_30_degrees_picks_in_clutter(world):
    world.reset(seed=7, split="seen", n_objects=6)
    motions = Motions(world)
    objects = world.ground_truth()
    target = next(o for o in objects if o.type_name not in ("pyramid",))
    candidates = oracle_grasps(target, tilt=np.deg2rad(30))
    grasp = next(g for g in candidates if motions.reachable(g))
    assert np.rad2deg(np.arccos(-grasp.approach[2])) == pytest.approx(30, abs=0.5)
    motions.grasp(grasp)
    motions.lift()
    motions.hold(0.5)
    body = world.model.body(target.body).id
    assert world.data.xpos[body][2] - target.pose.position[2] > 0.15


def test_oracle_ranks_grasps_that_keep_the_hand_off_neighbours_first(world):
    from maple_agent.world.oracle import hand_hits

    world.reset(seed=24, split="unseen", n_objects=8)
    objects = world.ground_truth()
    mixed = 0
    for target in objects:
        ranked = oracle_grasps(target, n_round=8, neighbours=objects)
        hits = [any(hand_hits(g, o) for o in objects if o is not target) for g in ranked]
        assert hits == sorted(hits), target.label  # every free grasp before every blocked one
        mixed += True in hits and False in hits
    assert mixed, "this clutter should block some grasps of some object and not others"
