"""The controls' parts without Drake: activity rewards, non-human motion, the greedy-z rule, intervals, and the
real human recordings shipped inside packages."""

from dataclasses import replace

import numpy as np
import pytest

from sf_policy.adl import (
    ACTIVITY_REWARDS,
    ADL_SETS,
    NONHUMAN_ACTIVITIES,
    Representation,
    builtin_dataset,
    load_adl,
    nonhuman_dataset,
)
from sf_policy.adl.rewards import check_families, contact_index, trial_rewards
from sf_policy.agents import GreedyZAgent
from sf_policy.gpi import GPIConfig
from sf_policy.metrics import bootstrap_interval, separates
from sf_policy.task_spec import ILLUSTRATIVE_SPECS, TaskSpec

PSM = ILLUSTRATIVE_SPECS["psm"]


def _path_length(trial):
    return float(np.linalg.norm(np.diff(trial.position, axis=0), axis=1).sum())


def test_nonhuman_motion_copies_human_timing_start_and_length_but_not_shape():
    human = builtin_dataset(seed=0, trials_per_activity=4, activities=ADL_SETS["ours"])
    control = nonhuman_dataset(human, seed=0)
    assert control.activities() == list(NONHUMAN_ACTIVITIES)
    assert len(control) == len(human)
    matched = [t for kind in NONHUMAN_ACTIVITIES for t in control.trials(kind)]
    originals = human.all_trials()
    order = [i % 3 for i in range(len(originals))]
    pairs = [
        (originals[i], control.trials(NONHUMAN_ACTIVITIES[k])[sum(1 for j in order[:i] if j == k)])
        for i, k in enumerate(order)
    ]
    for person, other in pairs:
        np.testing.assert_array_equal(other.time, person.time)
        np.testing.assert_allclose(other.position[0], person.position[0])
        # equal path length, up to the corners the sampling cuts at random waypoints
        assert _path_length(other) == pytest.approx(_path_length(person), rel=0.02)
    line = control.trials("straight-line")[0]
    speeds = np.linalg.norm(np.diff(line.position, axis=0), axis=1) / np.diff(line.time)
    assert speeds.std() < 1e-6 * speeds.mean() + 1e-9  # constant velocity
    walk = control.trials("brownian-walk")[0]
    assert np.linalg.norm(walk.position[-1] - walk.position[0]) < 0.9 * _path_length(walk)  # not straight
    assert len(matched) == len(originals)
    again = nonhuman_dataset(human, seed=0)
    np.testing.assert_array_equal(
        again.trials("random-waypoints")[0].position, control.trials("random-waypoints")[0].position
    )


def test_load_adl_nonhuman_is_matched_to_the_named_set():
    data = load_adl("nonhuman:ours", seed=1, trials_per_activity=2)
    assert data.activities() == list(NONHUMAN_ACTIVITIES) and len(data) == 6


def test_activity_rewards_use_the_trial_not_the_surgical_goal():
    frames = np.array(
        [
            [1.0, 0.0, 0.0],
            [0.8, 0.0, 0.0],
            [0.6, 0.0, 0.0],
            [0.595, 0.0, 0.0],
            [0.59, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [0.0, 0.0, 0.0],
        ]
    )
    assert contact_index(frames) == 3  # the interior frame where the tool is slowest
    actions = np.diff(frames, axis=0)
    rewards = trial_rewards(frames, frames[1:], actions, ACTIVITY_REWARDS)
    assert rewards.shape == (6, 3)
    np.testing.assert_allclose(rewards[:, 1:], 0.0, atol=1e-12)  # on the path, at the demonstrated speed
    np.testing.assert_allclose(rewards[:, 0], -np.abs(frames[1:, 0] - 0.595))  # closeness to the contact point
    moved = frames[1:] + np.array([0.0, 0.1, 0.0])
    off = trial_rewards(frames, moved, actions, ("path", "goal-distance"))
    np.testing.assert_allclose(off[:, 0], -0.1)
    np.testing.assert_allclose(off[:, 1], -np.linalg.norm(moved, axis=1))
    with pytest.raises(ValueError, match="reward families"):
        check_families(("contact", "surgical"))


def test_greedy_z_steps_straight_at_the_goal_and_reaches_it():
    agent = GreedyZAgent(Representation.robot_side(PSM), PSM, GPIConfig(candidates=256), seed=0)
    tip = np.array([0.02, -0.015, 0.01])
    for _ in range(40):
        action = agent.act(tip)
        assert np.all(np.abs(action) <= 0.004 + 1e-12)
        assert np.linalg.norm(tip + action) < np.linalg.norm(tip)
        tip = tip + action
        if np.linalg.norm(tip) < PSM.success_threshold:
            break
    assert np.linalg.norm(tip) < PSM.success_threshold
    with pytest.raises(ValueError, match="observation"):
        agent.act(np.array([np.nan, 0.0, 0.0]))


def test_bootstrap_interval_and_separation():
    low, high = bootstrap_interval([0.1, 0.2, 0.3, 0.4, 0.5])
    assert low < 0.3 < high and 0.1 <= low and high <= 0.5
    assert bootstrap_interval([0.1, 0.2, 0.3, 0.4, 0.5]) == (low, high)  # fixed generator
    assert bootstrap_interval([0.7, 0.7, 0.7]) == pytest.approx((0.7, 0.7))
    assert separates((0.0, 0.2), (0.3, 0.5)) and not separates((0.0, 0.35), (0.3, 0.5))
    with pytest.raises(ValueError, match="values"):
        bootstrap_interval([])


def test_lasa_handwriting_is_lifted_to_a_horizontal_sheet_in_metres():
    data = load_adl("lasa")
    assert len(data.activities()) == 30 and len(data) == 210
    trial = data.trials("Angle")[0]
    assert trial.position.shape[1] == 3
    np.testing.assert_array_equal(trial.position[:, 2], 0.0)
    assert 0.01 < np.abs(trial.position[:, :2]).max() < 0.2  # a few centimetres of pen motion
    np.testing.assert_allclose(trial.position[-1], 0.0, atol=1e-4)  # every LASA demonstration ends at the origin
    assert np.all(np.diff(trial.time) > 0)


def test_tool_pose_recordings_load_as_pouring_and_scooping(tmp_path):
    data = load_adl("invariants")
    assert data.activities() == ["pouring", "scooping"]
    trial = data.trials("scooping")[0]
    assert trial.orientation is not None and 50 < 1.0 / trial.sample_period < 70
    np.testing.assert_allclose(np.linalg.norm(trial.orientation, axis=1), 1.0)
    with pytest.raises(ValueError, match="no folder"):
        load_adl(f"invariants:{tmp_path / 'missing'}")
    (tmp_path / "pouring_motion.csv").write_text("0,1,2\n")
    with pytest.raises(ValueError, match="pouring_motion.csv"):
        load_adl(f"invariants:{tmp_path}")


def test_context_and_extra_action_components_are_left_out_of_z():
    """A harder task's observation carries context after tip − goal and its action a jaw command after the
    tip increment; Z (and so the SF modules and greedy-z) sees only the tip parts."""
    spec = TaskSpec(
        name="psm-grasp-like",
        embodiment="psm",
        observation_dim=7,
        action_dim=4,
        history=1,
        action_low=(-0.004,) * 3 + (-1.0,),
        action_high=(0.004,) * 3 + (1.0,),
        observation_offset=(0.0,) * 7,
        state_scale=0.03,
        max_episode_steps=100,
        success_threshold=0.005,
        extras={"context_dim": 4, "extra_action_dim": 1},
    )
    representation = Representation.robot_side(spec)
    assert representation.state_dim == 3 and spec.frame_dim == 3
    observation = np.array([0.03, 0.0, -0.03, 9.0, 9.0, 9.0, 1.0])
    np.testing.assert_allclose(representation.state_to_z(observation), [1.0, 0.0, -1.0])
    np.testing.assert_allclose(representation.action_to_z(np.array([0.003, 0.0, 0.0, -1.0])), [0.1, 0.0, 0.0])
    np.testing.assert_allclose(representation.z_to_action(np.array([1.0, 0.0, 0.0])), [0.004, 0.0, 0.0])
    assert representation.sample_z_actions(np.random.default_rng(0), 5).shape == (5, 3)
    action = GreedyZAgent(representation, spec, GPIConfig(candidates=64), seed=0).act(observation)
    assert action.shape == (4,) and action[0] < 0 < action[2]
    with pytest.raises(ValueError, match="context_dim"):
        replace(PSM, extras={"context_dim": -1})
