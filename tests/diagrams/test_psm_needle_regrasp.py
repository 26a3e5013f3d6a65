"""psm-needle-regrasp: the entry and spec, config validation, seeded resets with the needle held by PSM1, the
handover's order (PSM1, both, PSM2), the grasp's alignment, and the oracle on seeded kinematic episodes."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams.learners.oracles import make_oracle
from diagrams.tasks import default_config, make_task, task_spec
from diagrams.tasks.psm_bi_peg_transfer import TWO_ARM_STATE, TWO_ARM_STATE_SIZE, two_arm_grasp
from diagrams.tasks.psm_needle_regrasp import GRASP_SPACING, NeedleRegraspTaskSystem, PsmNeedleRegraspConfig
from diagrams.tasks.registry import get_task

TASK = "psm-needle-regrasp"


@pytest.fixture(scope="module")
def task():
    return make_task(TASK)


def run_oracle(task, seed):
    """One oracle episode; returns the infos of the reset and of every step after it."""
    oracle = make_oracle(task)
    observation, info = task.reset(np.random.default_rng(seed))
    infos = [info]
    for _ in range(task.config.max_episode_steps):
        signals = task.step(oracle.act(observation))
        observation, info = task.observation(signals), task.info_from(signals)
        infos.append(info)
        if info["success"]:
            break
    return infos


def test_the_entry_and_spec_describe_two_arms_outside_z():
    entry = get_task(TASK)
    assert entry.env_id == "dvrk/PsmNeedleRegrasp-v0" and entry.tier == "extended"
    assert not entry.z_space and entry.goal is None and not entry.lifts_object
    assert entry.max_episode_steps == default_config(TASK).max_episode_steps == 125
    spec = task_spec(TASK)
    bound = default_config(TASK).step_bound
    assert (spec.observation_dim, spec.action_dim, spec.extras["arms"]) == (13, 8, ("psm", "psm2"))
    np.testing.assert_array_equal(spec.high, [bound] * 3 + [1.0] + [bound] * 3 + [1.0])
    np.testing.assert_array_equal(spec.low, -spec.high)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("psm2_start_tip_xyz", [0.5, -0.05], r"psm2_start_tip_xyz: expected 3 finite numbers"),
        ("goal_xyz", [0.5, -0.35, 0.72], r"goal_xyz: .* from PSM2's remote centre"),
        ("start_spread_xyz", [0.0, 0.05, 0.0], r"start_spread_xyz"),
        ("goal_sigma", -0.001, r"goal_sigma"),
        ("tool_yaw", 0.0, r"tool_yaw: expected the jaws along the needle"),
        ("yaw_tolerance", 2.0, r"yaw_tolerance: expected an angle in \(0, pi/2\)"),
        ("jaw_release", 0.05, r"jaw_closed_max / jaw_release"),
    ],
)
def test_config_validation_names_the_field_the_value_and_the_expectation(field, value, message):
    config = PsmNeedleRegraspConfig(**{field: value})
    with pytest.raises(ValueError, match=message):
        config.validate()


def test_a_seeded_reset_repeats_and_starts_with_psm1_holding_the_needle(task):
    first, info = task.reset(np.random.default_rng(3))
    needle, goal, tips = task.needle(), task.goal(), task.jaw_tips()
    again, _ = task.reset(np.random.default_rng(3))
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(needle, task.needle())
    assert task.held() == (True, False) and info["held_psm"] and not info["held_psm2"]
    # PSM1's tip on its grasp point, GRASP_SPACING from the needle's midpoint on PSM1's side (y > 0).
    np.testing.assert_allclose(tips[0], needle + [0.0, GRASP_SPACING, 0.0], atol=1e-9)
    np.testing.assert_allclose(first[0:3], 0.0, atol=1e-9)
    assert needle[1] > 0 > goal[1] and tips[1][1] < 0
    other, _ = task.reset(np.random.default_rng(4))
    assert not np.array_equal(first, other)


def test_the_needle_follows_psm1_until_the_handover(task):
    task.reset(np.random.default_rng(5))
    start_offset = task.needle() - task.jaw_tips()[0]
    action = np.zeros(task.spec.action_dim)
    action[:3] = [0.0, -0.003, 0.002]
    action[3] = action[7] = -1.0  # both jaws stay closed
    for _ in range(3):
        info = task.info_from(task.step(action))
    np.testing.assert_allclose(task.needle() - task.jaw_tips()[0], start_offset, atol=1e-9)
    assert info["held_psm"] and not info["held_psm2"] and not info["success"]


def test_the_needle_goes_from_psm1_to_both_to_psm2_and_onto_the_goal(task):
    infos = run_oracle(task, seed=6)
    holders = [(info["held_psm"], info["held_psm2"]) for info in infos]
    order = [h for k, h in enumerate(holders) if k == 0 or h != holders[k - 1]]
    assert order == [(True, False), (True, True), (False, True)]
    assert infos[-1]["success"] and infos[-1]["contacts"] == 0
    assert not any(info["success"] for info in infos[:-1] if info["held_psm"])


def test_both_arms_hold_the_needle_at_the_handover_with_their_tips_on_their_grasp_points(task):
    oracle = make_oracle(task)
    observation, _ = task.reset(np.random.default_rng(7))
    for _ in range(task.config.max_episode_steps):
        observation = task.observation(task.step(oracle.act(observation)))
        if task.held()[1]:
            break
    assert task.held() == (True, True)
    np.testing.assert_allclose(task.needle(), task.handover, atol=1e-3)
    np.testing.assert_array_equal(observation[-2:], [1.0, 1.0])
    assert np.linalg.norm(observation[0:3]) < task.config.grasp_tolerance
    assert np.linalg.norm(observation[3:6]) < task.config.grasp_tolerance


@pytest.mark.parametrize("aligned", [True, False])
def test_a_closing_jaw_takes_the_needle_only_when_aligned(aligned):
    config = PsmNeedleRegraspConfig()
    state = np.zeros(TWO_ARM_STATE_SIZE)
    state[TWO_ARM_STATE["held"][0]], state[TWO_ARM_STATE["carrier"]] = 1.0, 0.0
    state[TWO_ARM_STATE["previous_jaw"][1]] = config.jaw_open_angle
    needle = [0.575, 0.0, 0.72]
    points = NeedleRegraspTaskSystem.grasp_points(needle)
    tips = [points[0], points[1]]
    two_arm_grasp(config, state, tips, [0.0, 0.0], needle, points, lambda n: 0.0, can_grasp=lambda arm: aligned)
    assert state[TWO_ARM_STATE["held"][1]] == float(aligned)
    assert state[TWO_ARM_STATE["carrier"]] == 0.0  # PSM1 still carries it


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_oracle_succeeds_on_seeded_kinematic_episodes(task, seed):
    infos = run_oracle(task, seed)
    assert infos[-1]["success"] and not infos[-1]["failed"]
    assert not infos[-1]["held_psm"] and infos[-1]["held_psm2"]
    assert len(infos) - 1 < task.config.max_episode_steps
