"""Retargeting one ADL trial onto a robot episode (sf_policy.adl.retarget) and the path follower that executes
it (sf_policy.replay), on trials with known geometry."""

import numpy as np
import pytest

from sf_policy.adl import Trial
from sf_policy.adl.retarget import map_segment, retarget_trial
from sf_policy.replay import PathFollower, ReplayPlanner, scripted_plan
from sf_policy.task_spec import TaskSpec


def _trial(points, period=0.05, grip=None, held=None):
    points = np.asarray(points, dtype=float)
    return Trial(
        time=np.arange(len(points)) * period,
        position=points,
        orientation=None,
        force=None,
        torque=None,
        activity="test",
        source="test",
        grip=grip,
        held=held,
    )


def _arc(count=41, lift=0.1):
    """A 1 m reach along +x that lifts by `lift` in the middle (an arc over an object)."""
    s = np.linspace(0.0, 1.0, count)
    return np.stack([s, np.zeros(count), lift * np.sin(np.pi * s)], axis=1)


def test_the_similarity_keeps_the_vertical_and_the_shape_and_ends_on_the_goal():
    start, goal = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.05, 0.0])  # 5 cm along +y
    path = retarget_trial(_trial(_arc()), start, goal, period=0.05)
    np.testing.assert_allclose(path.position[0], start)
    np.testing.assert_allclose(path.position[-1], goal)
    assert path.scales == pytest.approx((0.05,))
    assert path.yaws == pytest.approx((np.pi / 2,))
    # The lift stays vertical and scales with the reach: 0.1 m over 1 m becomes 5 mm over 5 cm.
    assert path.position[:, 2].max() == pytest.approx(0.005, rel=1e-3)
    np.testing.assert_allclose(path.position[:, 0], 0.0, atol=1e-12)


def test_the_blend_rule_lands_the_path_itself_on_a_goal_below_the_start():
    start, goal = np.zeros(3), np.array([0.05, 0.0, -0.02])
    stepped = retarget_trial(_trial(_arc()), start, goal, period=0.05)
    blended = retarget_trial(_trial(_arc()), start, goal, period=0.05, end_rule="blend")
    assert len(stepped) == len(blended) + 1  # the goal appended as its own waypoint
    np.testing.assert_allclose(blended.position[-1], goal, atol=1e-12)
    assert np.linalg.norm(stepped.position[-2] - goal) > 0.01  # the mapped anchor fell short of the goal
    with pytest.raises(ValueError, match="end_rule"):
        map_segment(_arc(), start, goal, end_rule="nearest")


def test_a_stroke_that_comes_back_is_cut_at_its_largest_excursion():
    out = _arc(21, lift=0.0)
    back = out[::-1][1:]
    path = retarget_trial(_trial(np.concatenate([out, back])), np.zeros(3), np.array([0.02, 0.0, 0.0]), 0.05)
    assert len(path) == 22  # the outward half and the appended goal
    assert path.position[:, 0].max() == pytest.approx(0.02)


def test_a_grasp_trial_maps_its_reach_onto_the_object_and_its_carry_onto_the_goal():
    reach = np.stack([np.linspace(0, 1, 11), np.zeros(11), np.zeros(11)], axis=1)
    carry = np.stack([np.ones(10), np.zeros(10), np.linspace(0.1, 1.0, 10)], axis=1)
    held = np.r_[np.zeros(10), np.ones(11)]
    grip = np.r_[np.ones(10), np.zeros(11)]
    trial = _trial(np.concatenate([reach, carry]), grip=grip, held=held)
    start, goal = np.array([-0.03, 0.0, 0.05]), np.array([0.0, 0.0, 0.04])
    path = retarget_trial(trial, start, goal, 0.05, grasp_point=np.zeros(3))
    np.testing.assert_allclose(path.position[path.grasp_index], 0.0, atol=1e-12)
    np.testing.assert_allclose(path.position[-1], goal)
    assert (path.jaw[: path.grasp_index] == 1.0).all() and (path.jaw[path.grasp_index :] == -1.0).all()
    with pytest.raises(ValueError, match="grasp channel"):
        retarget_trial(_trial(_arc()), start, goal, 0.05, grasp_point=np.zeros(3))


def test_the_floor_lifts_waypoints_below_it():
    dip = _arc(lift=-0.5)
    path = retarget_trial(_trial(dip), np.zeros(3), np.array([0.05, 0, 0]), 0.05, floor=-0.001)
    assert path.position[:, 2].min() == pytest.approx(-0.001)


def _reach_spec(bound=0.004):
    return TaskSpec(
        name="test-reach",
        embodiment="psm",
        observation_dim=3,
        action_dim=3,
        history=1,
        action_low=(-bound,) * 3,
        action_high=(bound,) * 3,
        observation_offset=(0.0,) * 3,
        state_scale=0.05,
        max_episode_steps=300,
        success_threshold=0.005,
    )


def _follow(agent, tip, steps=200, reachable=lambda p: p):
    visited = [tip.copy()]
    agent.reset(seed=0)
    for _ in range(steps):
        action = agent.act(tip)  # the goal is the origin: the observation is the tip
        assert np.abs(action).max() <= 0.004 + 1e-12
        tip = reachable(tip + action)
        visited.append(tip.copy())
    return np.array(visited)


def test_the_follower_keeps_the_path_and_reaches_the_goal_within_the_bound():
    spec = _reach_spec()
    agent = PathFollower(spec, ReplayPlanner([_trial(_arc())], period=0.1))
    visited = _follow(agent, np.array([-0.06, 0.0, 0.0]))
    np.testing.assert_allclose(visited[-1], 0.0, atol=1e-9)
    assert visited[:, 2].max() == pytest.approx(0.006, rel=0.05)  # the arc's lift, 0.1 of the 6 cm reach


def test_the_follower_skips_a_waypoint_the_arm_cannot_reach():
    spec = _reach_spec()
    agent = PathFollower(spec, ReplayPlanner([_trial(_arc(lift=0.5))], period=0.1))
    # A ceiling 1 cm up: the arc's top is out of reach, the follower must pass over it and still arrive.
    visited = _follow(agent, np.array([-0.06, 0.0, 0.0]), reachable=lambda p: np.minimum(p, [1, 1, 0.01]))
    np.testing.assert_allclose(visited[-1], 0.0, atol=1e-9)


def test_the_scripted_reference_stays_high_then_descends():
    spec = _reach_spec()
    start = np.array([-0.04, 0.02, 0.03])
    visited = _follow(PathFollower(spec, scripted_plan(0.004)), start.copy())
    np.testing.assert_allclose(visited[-1], 0.0, atol=1e-9)
    level = visited[np.linalg.norm(visited[:, :2], axis=1) > 1e-6]
    np.testing.assert_allclose(level[:, 2], start[2], atol=1e-9)  # it descends only above the goal


def test_the_follower_refuses_a_task_it_cannot_plan_for():
    spec = _reach_spec()
    ecm = TaskSpec(**{**spec.__dict__, "name": "test-ecm", "embodiment": "ecm"})
    with pytest.raises(ValueError, match="PSM task"):
        PathFollower(ecm, scripted_plan(0.004))
    with pytest.raises(ValueError, match="at least one trial"):
        ReplayPlanner([], 0.1)
