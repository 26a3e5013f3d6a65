"""psm-peg-transfer: the peg board and the block in the scene, seeded resets, the grasp point, the block's drop
and its contact with the pegs, success, the goal-conditioned view's height tolerance, and the oracle in both
modes."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams.envs import DvrkTaskEnv
from diagrams.envs.goal import make_goal_env
from diagrams.learners.oracles import make_oracle
from diagrams.tasks import default_config, task_spec
from diagrams.tasks.psm_peg_transfer import (
    BLOCK_HALF_HEIGHT,
    GRASP_HEIGHT,
    SEAT_PLAY,
    WALL_CENTRE,
    PsmPegTransferConfig,
)
from diagrams.tasks.registry import get_task
from dvrk_drake.urdf_builder import PEG_SIZE, PEG_XY, PEGS_PER_SIDE, block_spec

TASK = "psm-peg-transfer"


@pytest.fixture(scope="module")
def env():
    return DvrkTaskEnv(TASK, normalize=False)


def run(env, policy, seed):
    """Steps `policy(observation)` to the end of an episode; returns the infos and the observations."""
    observation, info = env.reset(seed=seed)
    infos, observations = [info], [observation]
    while True:
        observation, _, terminated, truncated, info = env.step(policy(observation))
        infos.append(info), observations.append(observation)
        if terminated or truncated:
            return infos, observations


def grasp(env, seed):
    """Reset with `seed` and step the oracle until the block is held; returns the last observation."""
    oracle = make_oracle(env.task)
    observation, info = env.reset(seed=seed)
    while not info.get("held"):
        observation, _, _, _, info = env.step(oracle.act(observation))
    return observation


def peg_axes(task) -> np.ndarray:
    return np.asarray(task.plant_config.scene.peg_board_xyz[:2]) + np.asarray(PEG_XY)


def test_the_entry_spec_and_config_follow_the_grasp_tasks():
    entry = get_task(TASK)
    assert entry.env_id == "dvrk/PsmPegTransfer-v0" and entry.tier == "extended" and entry.lifts_object
    assert entry.max_episode_steps == default_config(TASK).max_episode_steps
    spec = task_spec(TASK)
    assert (spec.observation_dim, spec.action_dim) == (8, 4)
    assert spec.grasp["aperture_index"] == 6 and spec.grasp["held_index"] == 7 and spec.grasp["jaw_action_index"] == 3


def test_configs_refuse_bad_values_naming_the_field():
    for config, message in (
        (PsmPegTransferConfig(height_tolerance=0.0), "PsmPegTransferConfig.height_tolerance"),
        (PsmPegTransferConfig(height_tolerance=0.01), "height_tolerance"),  # past half the block's height
        (PsmPegTransferConfig(block_yaw_range=1.0), "PsmPegTransferConfig.block_yaw_range"),
        (PsmPegTransferConfig(block_yaw_range=float("nan")), "block_yaw_range"),
        (PsmPegTransferConfig(grasp_tolerance=0.0), "PsmPegTransferConfig.grasp_tolerance"),
        (PsmPegTransferConfig(jaw_release=0.5), "PsmPegTransferConfig.jaw_closed_max / jaw_release"),
        (PsmPegTransferConfig(reward="shaped"), "reward"),
    ):
        with pytest.raises(ValueError, match=message):
            config.validate()
    with pytest.raises(ValueError, match="PsmPegTransferConfig"):
        get_task(TASK).check_config(default_config("psm-gauze-retrieve"))


def test_the_scene_holds_the_peg_board_as_plant_geometry_and_the_block_as_four_walls(env):
    task = env.task
    env.reset(seed=0)
    scene = task.plant_config.scene
    assert scene.include_peg_board and not scene.include_tray and scene.target == "block"
    plant = task.station.plant
    assert plant.HasModelInstanceNamed("peg_board") and not plant.HasModelInstanceNamed("tray_pad")
    walls = block_spec().boxes()
    assert len(walls) == 4 and all(abs(abs(c[0]) + abs(c[1]) - WALL_CENTRE) < 1e-12 for _, c in walls)
    boxes = task.boxes()  # the contact boxes: the board, then the twelve pegs
    assert boxes.shape == (13, 7)
    np.testing.assert_allclose(boxes[1:, :2], peg_axes(task), atol=1e-12)
    np.testing.assert_allclose(boxes[1:, 2] - boxes[1:, 5], scene.peg_board_top_z, atol=1e-12)  # pegs on the board
    np.testing.assert_allclose(2 * boxes[1:, 3:6], np.tile(PEG_SIZE, (12, 1)), atol=1e-12)


def test_a_seeded_reset_puts_the_block_over_a_peg_of_one_side_and_the_goal_over_one_of_the_other(env):
    task = env.task
    axes = peg_axes(task)
    seated_z = task.plant_config.scene.peg_board_top_z + BLOCK_HALF_HEIGHT
    draws = []
    for seed in range(8):
        observation, _ = env.reset(seed=seed)
        block, goal = task.gauze(), task.goal()
        start_peg = int(np.argmin(np.linalg.norm(axes - block[:2], axis=1)))
        goal_peg = int(np.argmin(np.linalg.norm(axes - goal[:2], axis=1)))
        np.testing.assert_allclose(block, [*axes[start_peg], seated_z], atol=1e-12)
        np.testing.assert_allclose(goal, [*axes[goal_peg], seated_z], atol=1e-12)
        assert start_peg >= PEGS_PER_SIDE > goal_peg
        grasp_point = task.grasp_point()
        np.testing.assert_allclose(np.linalg.norm(grasp_point[:2] - block[:2]), WALL_CENTRE, atol=1e-12)
        assert grasp_point[2] - block[2] == pytest.approx(GRASP_HEIGHT)
        # Sub-goal the grasp point, then goal - block, the jaw closed, not held.
        np.testing.assert_allclose(observation[:3], task.jaw_tip() - grasp_point, atol=1e-9)
        np.testing.assert_allclose(observation[3:6], goal - block, atol=1e-9)
        assert observation[6] == pytest.approx(0.0) and observation[7] == 0.0
        draws.append((start_peg, goal_peg, *grasp_point, *task.jaw_tip()))
    assert len({d[:2] for d in draws}) > 4  # the pegs vary
    for seed in (0, 5):  # the same seed, the same episode
        env.reset(seed=seed)
        again = task.grasp_point().tolist() + task.jaw_tip().tolist()
        np.testing.assert_allclose(again, draws[seed][2:], atol=1e-12)


def test_the_oracle_transfers_the_block_without_touching_anything(env):
    task = env.task
    for seed in (0, 4, 7):
        infos, observations = run(env, make_oracle(task).act, seed)
        assert infos[-1]["success"] and infos[-1]["contacts"] == 0 and not infos[-1]["failed"]
        assert len(infos) - 1 < task.config.max_episode_steps // 2
        assert any(i.get("held") for i in infos) and not infos[-1]["held"]  # let go over the goal peg
        np.testing.assert_allclose(task.gauze()[:2], task.goal()[:2], atol=1e-3)
        assert task.gauze()[2] == pytest.approx(task.goal()[2])  # slid down the peg to its seat
        np.testing.assert_allclose(observations[-1][3:6], task.goal() - task.gauze(), atol=1e-9)


def test_the_held_block_never_passes_through_a_peg_dragging_it_off_ends_the_episode(env):
    task = env.task
    axes = peg_axes(task)
    for direction in ([0.004, 0.0, 0.0], [0.0, 0.004, 0.0]):  # the tool itself clears the peg
        observation = grasp(env, seed=3)
        block = task.gauze()
        observation, reward, terminated, _, info = env.step(np.array([*direction, -1.0]))
        # Its own peg meets the wall it was dragged against: a contact that ends the episode as a failure.
        assert terminated and info["failed"] and info["collision"] and info["contacts"] == 1
        assert not info["success"] and info["failure_steps_left"] > 0
        moved = task.gauze() - block
        np.testing.assert_allclose(moved, direction, atol=1e-6)
        assert np.min(np.linalg.norm(axes - block[:2], axis=1)) < 1e-9  # it was seated over a peg
    # Lifted clear of the pegs first, the same drag touches nothing.
    observation = grasp(env, seed=3)
    for _ in range(9):
        observation, _, _, _, info = env.step(np.array([0.0, 0.0, 0.004, -1.0]))
    observation, _, terminated, _, info = env.step(np.array([0.004, 0.0, 0.0, -1.0]))
    assert not terminated and info["held"] and info["contacts"] == 0


def test_pressing_the_held_block_into_the_board_fails():
    env = DvrkTaskEnv(TASK, normalize=False)
    grasp(env, seed=2)
    _, _, terminated, _, info = env.step(np.array([0.0, 0.0, -0.004, -1.0]))
    assert terminated and info["failed"] and info["collision"]


def test_a_released_block_slides_down_a_peg_in_its_hole_else_rests_on_a_peg_top_or_the_board(env):
    task = env.task
    system, context = task.task_system, task.task_system.GetMyContextFromRoot(task.context)
    env.reset(seed=1)
    scene = task.plant_config.scene
    axis = peg_axes(task)[0]
    seated = scene.peg_board_top_z + BLOCK_HALF_HEIGHT
    high = seated + 0.04
    assert system.drop_height(context, [*axis, high]) == pytest.approx(seated)
    assert system.drop_height(context, [axis[0] + 0.9 * SEAT_PLAY, axis[1], high]) == pytest.approx(seated)
    on_peg_top = scene.peg_board_top_z + PEG_SIZE[2] + BLOCK_HALF_HEIGHT
    assert system.drop_height(context, [axis[0] + WALL_CENTRE, axis[1], high]) == pytest.approx(on_peg_top)
    between = 0.5 * (peg_axes(task)[0] + peg_axes(task)[3])  # 15 mm from two pegs: the walls clear them
    assert system.drop_height(context, [*between, high]) == pytest.approx(seated)
    table = float(scene.table_top_xyz[2]) + BLOCK_HALF_HEIGHT
    assert system.drop_height(context, [scene.peg_board_xyz[0] + 0.08, 0.0, high]) == pytest.approx(table)
    # Released straight above its own peg, the block comes back down onto it.
    observation = grasp(env, seed=1)
    start = task.gauze()
    for _ in range(9):
        observation, _, _, _, info = env.step(np.array([0.0, 0.0, 0.004, -1.0]))
    assert task.gauze()[2] > start[2] + 0.03
    _, _, terminated, _, info = env.step(np.array([0.0, 0.0, 0.0, 1.0]))
    assert not info["held"] and not terminated and info["contacts"] == 0
    np.testing.assert_allclose(task.gauze(), start, atol=1e-9)


def test_success_needs_the_block_seated_over_the_goal_peg_not_carried_over_it(env):
    task = env.task
    oracle = make_oracle(task)
    observation, info = env.reset(seed=6)
    while not (info.get("held") and np.linalg.norm(task.gauze()[:2] - task.goal()[:2]) < 1e-3):
        assert not info["success"]
        observation, _, _, _, info = env.step(oracle.act(observation))
    assert not info["success"] and task.gauze()[2] > task.goal()[2] + 0.02  # over the goal peg, lifted
    _, _, terminated, _, info = env.step(oracle.act(observation))  # the jaw opens
    assert terminated and info["success"] and not info["held"]


def test_the_goal_view_scores_with_the_height_tolerance():
    env = make_goal_env(TASK)
    observation, _ = env.reset(seed=0)
    goal, scale = observation["desired_goal"], env.scale
    clean = {"failed": False, "collision": False}

    def shifted(dx, dz):
        return goal + np.array([dx, 0.0, dz], dtype=np.float32) / scale

    assert env.compute_reward(shifted(0.004, 0.0035), goal, clean) == 0.0  # 5.3 mm away, but within both
    assert env.compute_reward(shifted(0.0, 0.0045), goal, clean) == -1.0  # 4.5 mm above the seat
    assert env.compute_reward(shifted(0.0055, 0.0), goal, clean) == -1.0
    batch = env.compute_reward(
        np.stack([shifted(0.004, 0.0035), shifted(0.0, 0.0045)]), np.stack([goal, goal]), [clean] * 2
    )
    assert batch.tolist() == [0.0, -1.0]
    env.close()


def test_the_oracle_succeeds_in_multibody_mode_and_drake_measures_the_board_and_pegs():
    env = DvrkTaskEnv(TASK, mode="multibody", normalize=False)
    task = env.task
    contact = task.task_system.measured_contact
    assert [len(body) for body in contact.bodies] == [13] * 13  # every contact box stands for the whole board
    for seed in (0, 3):
        infos, _ = run(env, make_oracle(task).act, seed)
        assert infos[-1]["success"] and infos[-1]["contacts"] == 0
    # The tool driven down onto the board registers.
    env.reset(seed=0)
    touched = []
    for _ in range(20):
        _, _, terminated, _, info = env.step(np.array([0.0, 0.0, -0.004, -1.0]))
        touched.append(info["collision"])
    assert any(touched) and not info["failed"]
