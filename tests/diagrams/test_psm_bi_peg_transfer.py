"""psm-bi-peg-transfer: the entry and spec, config validation, seeded resets, the handover's order (PSM2, both,
PSM1), the oracle on seeded kinematic episodes, and single-arm tasks still built without PSM2."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams.learners.oracles import make_oracle
from diagrams.tasks import default_config, make_task, task_spec
from diagrams.tasks.psm_bi_peg_transfer import HANDOVER_HEIGHT, PsmBiPegTransferConfig
from diagrams.tasks.registry import get_task
from dvrk_drake.urdf_builder import PEG_XY, PEGS_PER_SIDE

TASK = "psm-bi-peg-transfer"


@pytest.fixture(scope="module")
def task():
    return make_task(TASK)


def run_oracle(task, seed):
    """One oracle episode; returns the infos of every step after the reset's."""
    oracle = make_oracle(task)
    observation, _ = task.reset(np.random.default_rng(seed))
    infos = []
    for _ in range(task.config.max_episode_steps):
        signals = task.step(oracle.act(observation))
        observation, info = task.observation(signals), task.info_from(signals)
        infos.append(info)
        if info["success"] or info["failed"]:
            break
    return infos


def test_the_entry_and_spec_describe_two_arms_outside_z():
    entry = get_task(TASK)
    assert entry.env_id == "dvrk/PsmBiPegTransfer-v0" and entry.tier == "extended"
    assert not entry.z_space and entry.goal is None and not entry.lifts_object
    assert entry.max_episode_steps == default_config(TASK).max_episode_steps == 150
    spec = task_spec(TASK)
    bound = default_config(TASK).step_bound
    assert (spec.observation_dim, spec.action_dim, spec.extras["arms"]) == (13, 8, ("psm", "psm2"))
    np.testing.assert_array_equal(spec.high, [bound] * 3 + [1.0] + [bound] * 3 + [1.0])
    np.testing.assert_array_equal(spec.low, -spec.high)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("psm2_start_tip_xyz", [0.5, -0.05], r"psm2_start_tip_xyz: expected 3 finite numbers"),
        ("psm2_start_tip_xyz", [0.5, 0.3, 0.745], r"psm2_start_tip_xyz: .* from PSM2's remote centre"),
        ("height_tolerance", 0.5, r"height_tolerance"),
        ("jaw_release", 0.05, r"jaw_closed_max / jaw_release"),
    ],
)
def test_config_validation_names_the_field_the_value_and_the_expectation(field, value, message):
    config = PsmBiPegTransferConfig(**{field: value})
    with pytest.raises(ValueError, match=message):
        config.validate()


def test_a_seeded_reset_repeats_and_puts_the_block_and_goal_on_opposite_sides(task):
    first, _ = task.reset(np.random.default_rng(3))
    block, goal, tips = task.block(), task.goal(), task.jaw_tips()
    again, _ = task.reset(np.random.default_rng(3))
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(block, task.block())
    pegs = np.asarray(task.plant_config.scene.peg_board_xyz[:2]) + np.asarray(PEG_XY)
    start_peg = int(np.argmin(np.linalg.norm(pegs - block[:2], axis=1)))
    goal_peg = int(np.argmin(np.linalg.norm(pegs - goal[:2], axis=1)))
    assert start_peg >= PEGS_PER_SIDE > goal_peg  # PSM2's side (y < 0) to PSM1's
    assert tips[0][1] > 0 > tips[1][1]
    # Each arm's grasp point is the wall on its own side.
    points = task.grasp_points()
    assert points[0][1] > block[1] > points[1][1]
    other, _ = task.reset(np.random.default_rng(4))
    assert not np.array_equal(first, other)


def test_the_block_goes_from_psm2_to_both_to_psm1_in_the_air_and_onto_the_goal_peg(task):
    infos = run_oracle(task, seed=5)
    holders = [(info["held_psm"], info["held_psm2"]) for info in infos]
    order = [h for k, h in enumerate(holders) if k == 0 or h != holders[k - 1]]
    assert order == [(False, False), (False, True), (True, True), (True, False), (False, False)]
    assert infos[-1]["success"] and not infos[-1]["failed"] and infos[-1]["contacts"] == 0


def test_both_arms_hold_the_block_only_at_the_handover(task):
    oracle = make_oracle(task)
    observation, _ = task.reset(np.random.default_rng(6))
    for _ in range(task.config.max_episode_steps):
        observation = task.observation(task.step(oracle.act(observation)))
        if all(task.held()):
            break
    assert all(task.held())
    # In the air over the board's middle, the handover height above the seat.
    np.testing.assert_allclose(task.block(), task.handover, atol=1e-3)
    assert task.handover[1] == task.plant_config.scene.peg_board_xyz[1]
    assert task.handover[2] == pytest.approx(task.seated_z + HANDOVER_HEIGHT)
    # The observation's held flags and each arm's tip at its grasp point.
    np.testing.assert_array_equal(observation[-2:], [1.0, 1.0])
    assert np.linalg.norm(observation[0:3]) < task.config.grasp_tolerance
    assert np.linalg.norm(observation[3:6]) < task.config.grasp_tolerance


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_oracle_succeeds_on_seeded_kinematic_episodes(task, seed):
    infos = run_oracle(task, seed)
    assert infos[-1]["success"] and not infos[-1]["failed"]
    assert len(infos) < task.config.max_episode_steps


@pytest.mark.parametrize("name", ["psm-peg-transfer", "psm-gauze-retrieve"])
def test_a_single_arm_task_still_builds_without_psm2(name):
    single = make_task(name)
    assert single.plant_config.psm2_mount is None and not single.station.has_psm2
    assert not single.station.HasInputPort("psm2_position_command")
