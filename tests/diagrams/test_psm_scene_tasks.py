"""The harder PSM tasks (psm-reach-around, psm-gauze-retrieve): observation layout, measured contact, the
grasp rule, rewards, and that the oracle solves what the straight greedy step does not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from diagrams.envs import DvrkTaskEnv
from diagrams.learners.oracles import make_oracle
from diagrams.tasks import default_config, task_spec
from diagrams.tasks.psm_gauze_retrieve import PsmGauzeRetrieveConfig
from diagrams.tasks.psm_reach_around import GOAL_CLEARANCE, PsmReachAroundConfig
from diagrams.tasks.psm_scene import box_distance, capsule_sweep, capsule_touches_box


@pytest.fixture(scope="module")
def around():
    return DvrkTaskEnv("psm-reach-around", normalize=False)


@pytest.fixture(scope="module")
def retrieve():
    return DvrkTaskEnv("psm-gauze-retrieve", normalize=False)


def run(env, policy, seed):
    """Steps `policy(observation)` to the end of an episode; returns the infos, rewards and observations."""
    observation, info = env.reset(seed=seed)
    infos, rewards, observations = [info], [], [observation]
    while True:
        observation, reward, terminated, truncated, info = env.step(policy(observation))
        infos.append(info), rewards.append(reward), observations.append(observation)
        if terminated or truncated:
            return infos, rewards, observations


def test_specs_put_the_tip_error_first_and_count_the_context_and_extra_actions():
    around, retrieve = task_spec("psm-reach-around"), task_spec("psm-gauze-retrieve")
    assert (around.observation_dim, around.action_dim) == (8, 3)
    assert (around.extras["context_dim"], around.extras["extra_action_dim"]) == (5, 0)
    assert (retrieve.observation_dim, retrieve.action_dim) == (8, 4)
    assert (retrieve.extras["context_dim"], retrieve.extras["extra_action_dim"]) == (5, 1)
    assert retrieve.high.tolist() == [0.004, 0.004, 0.004, 1.0] and retrieve.low[3] == -1.0
    assert task_spec("psm-reach").extras["context_dim"] == 0
    needle = task_spec("psm-needle-pick")
    assert (needle.observation_dim, needle.action_dim) == (9, 5)
    assert (needle.extras["context_dim"], needle.extras["extra_action_dim"]) == (6, 2)
    assert needle.high.tolist() == [0.004, 0.004, 0.004, 1.0, 0.1]


def test_box_distance_is_zero_inside_and_euclidean_outside_a_yawed_box():
    box = np.array([0.0, 0.0, 0.0, 0.01, 0.02, 0.03, np.pi / 2])  # yawed: its x half size lies along world y
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.015, 0.0], [0.025, 0.0, 0.0], [0.0, 0.0, 0.04], [0.03, 0.02, 0.0]])
    np.testing.assert_allclose(box_distance(points, box), [0.0, 0.005, 0.005, 0.01, np.hypot(0.01, 0.01)], atol=1e-12)


def test_capsule_touches_box_is_the_numpy_sweep_test_also_at_grazing_distances():
    rng = np.random.default_rng(0)
    radius, length = 0.003, 0.010
    decided = {True: 0, False: 0}
    for _ in range(3000):
        box = np.concatenate((rng.uniform(-0.05, 0.05, 3), rng.uniform(0.002, 0.03, 3), [rng.uniform(-np.pi, np.pi)]))
        start = box[:3] + rng.uniform(-1.0, 1.0, 3) * (box[3:6] + 0.02)
        end = start + rng.uniform(-0.007, 0.007, 3)
        if rng.uniform() < 0.3:  # graze: the start tip's lowest capsule point `radius` under a box face
            start[2], end[2] = box[2] + box[5] + rng.uniform(-1e-9, 1e-9), start[2] + rng.uniform(-1e-9, 1e-9)
        expected = float(np.min(box_distance(capsule_sweep(start, end, radius, length), box))) < radius
        assert capsule_touches_box(start.tolist(), end.tolist(), radius, length, box.tolist()) == expected
        decided[expected] += 1
    assert min(decided.values()) > 300


def test_the_straight_step_touches_the_wall_and_ends_the_episode_as_a_penalised_failure(around):
    task = around.task
    infos, rewards, observations = run(around, lambda o: np.clip(-o[:3], task.spec.low, task.spec.high), seed=5)
    assert infos[-1]["failed"] and infos[-1]["collision"] and infos[-1]["contacts"] == 1
    assert not infos[-1]["success"] and len(rewards) < 30
    assert rewards[-1] < -task.config.collision_penalty + 1e-9  # -distance - penalty
    wall = task.boxes()[0]
    np.testing.assert_allclose(observations[-1][3:6], task.jaw_tip() - (wall[:3] + [0, 0, wall[5]]), atol=1e-6)
    assert np.linalg.norm(observations[-1][6:8]) == pytest.approx(0.5 * task.config.wall_width, rel=1e-6)


@pytest.mark.parametrize("reward", ["dense", "sparse"])
def test_failing_charges_the_rest_of_the_episode_so_it_never_pays_to_fail_early(reward):
    config = replace(default_config("psm-reach-around"), reward=reward)
    env = DvrkTaskEnv("psm-reach-around", config=config, normalize=False)
    task = env.task
    infos, rewards, observations = run(env, lambda o: np.clip(-o[:3], task.spec.low, task.spec.high), seed=5)
    steps, steps_left = len(rewards), config.max_episode_steps - len(rewards)
    assert infos[-1]["failed"] and infos[-1]["failure_steps_left"] == steps_left > 0
    assert [i["failure_steps_left"] for i in infos[:-1]] == [0] * steps
    # the failing step's own reward, then each remaining step at that reward without the contact penalty
    own = -1.0 if reward == "sparse" else -infos[-1]["distance"]
    assert rewards[-1] == pytest.approx(own - config.collision_penalty + steps_left * own, rel=1e-9)
    if reward == "sparse":  # failing costs more than never succeeding at all
        assert sum(rewards) < -config.max_episode_steps
    assert task.reward(task.signals()) == rewards[-1]  # charged once per step, however often it is read


def test_reach_around_maps_its_wall_onto_the_adl_obstacle_channel(around):
    from sf_policy.adl.representation import Representation

    spec = task_spec("psm-reach-around")
    observation, _ = around.reset(seed=2)
    wall = around.task.boxes()[0]  # centre 3, half sizes 3, yaw
    top, base = wall[:3] + [0.0, 0.0, wall[5]], wall[:3] - [0.0, 0.0, wall[5]]  # the base on the pad
    z = Representation.robot_side(spec).state_to_z(observation)
    tip = around.task.jaw_tip()
    np.testing.assert_allclose(z[:3] * spec.state_scale, tip - around.task.goal(), atol=1e-9)
    np.testing.assert_allclose(z[3:6] * spec.state_scale, tip - top, atol=1e-9)
    np.testing.assert_allclose(z[6:] * spec.state_scale, tip - base, atol=1e-9)


def test_reach_around_goals_keep_the_shaft_off_the_wall_though_some_placements_would_not(around):
    env, task = around, around.task

    def clearance(goal, wall):
        X_W_wall = RigidTransform(RollPitchYaw(0.0, 0.0, wall[6]), wall[:3])
        return task.probe.obstacle_distances(task.start_joints(goal), [X_W_wall])[0]

    goal_height = np.array([0.0, 0.0, task.config.goal_height])
    for seed in range(5):
        env.reset(seed=seed)
        assert clearance(task.goal(), task.boxes()[0]) >= GOAL_CLEARANCE
    # The shaft leans towards the RCM: with the wall between the start and a gauze on the RCM's side, the
    # instrument at the goal would stand in the wall.
    start, low, high = np.array(task.config.start_tip_xyz), task.gauze_low, task.gauze_high
    gauzes = [
        np.array([x, y, task.gauze_z]) for x in np.linspace(low[0], high[0], 5) for y in np.linspace(low[1], high[1], 7)
    ]
    gauzes = [g for g in gauzes if np.linalg.norm(g[:2] - start[:2]) >= task.config.min_goal_distance]
    distances = [clearance(g + goal_height, task.wall_between(start, g)) for g in gauzes]
    assert min(distances) < 0.0 < GOAL_CLEARANCE < max(distances)


def test_the_oracle_goes_over_the_wall_without_touching_it(around):
    task = around.task
    for seed in (3, 4):
        infos, rewards, observations = run(around, make_oracle(task).act, seed)
        assert infos[-1]["success"] and infos[-1]["contacts"] == 0 and not infos[-1]["failed"]
        np.testing.assert_allclose(observations[-1][:3], task.jaw_tip() - task.goal(), atol=1e-6)
        assert rewards[-1] == pytest.approx(-infos[-1]["distance"])


def test_the_gauze_attaches_when_the_jaw_closes_on_it_follows_the_tip_and_drops_when_it_opens(retrieve):
    task = retrieve.task
    oracle = make_oracle(task)
    observation, info = retrieve.reset(seed=5)
    np.testing.assert_allclose(observation[:3], task.jaw_tip() - task.gauze(), atol=1e-6)  # sub-goal: the gauze
    start_gauze = task.gauze()
    while not info.get("held"):
        observation, _, _, _, info = retrieve.step(oracle.act(observation))
    offset = task.gauze() - task.jaw_tip()
    assert np.linalg.norm(offset) <= task.config.grasp_tolerance and observation[7] == 1.0
    for _ in range(3):  # lift with the jaw closed: the gauze keeps its offset to the tip
        observation, _, _, _, info = retrieve.step(np.array([0.0, 0.0, 0.004, -1.0]))
    np.testing.assert_allclose(task.gauze() - task.jaw_tip(), offset, atol=1e-9)
    assert task.gauze()[2] > start_gauze[2] + 0.01
    np.testing.assert_allclose(observation[:3], task.gauze() - task.goal(), atol=1e-6)  # sub-goal: the lift goal
    observation, _, _, _, info = retrieve.step(np.array([0.0, 0.0, 0.0, 1.0]))  # open: released, dropped
    assert not info["held"] and task.gauze()[2] == pytest.approx(start_gauze[2])
    np.testing.assert_allclose(observation[:3], task.jaw_tip() - task.gauze(), atol=1e-6)


def test_the_oracle_retrieves_the_gauze_and_a_closed_jaw_never_grasps(retrieve):
    task = retrieve.task
    infos, rewards, _ = run(retrieve, make_oracle(task).act, seed=6)
    assert infos[-1]["success"] and infos[-1]["held"] and infos[-1]["contacts"] == 0
    closed = lambda o: np.concatenate((np.clip(-o[:3], -0.004, 0.004), [-1.0]))  # noqa: E731
    observation, info = retrieve.reset(seed=6)
    for _ in range(40):
        observation, _, _, _, info = retrieve.step(closed(observation))
    assert info["distance"] < 1e-3 and not info["held"]  # at the gauze, but the jaw never opened around it


def test_sparse_reward_is_minus_one_until_success_and_zero_at_it():
    env = DvrkTaskEnv(
        "psm-reach-around", config=replace(default_config("psm-reach-around"), reward="sparse"), normalize=False
    )
    infos, rewards, _ = run(env, make_oracle(env.task).act, seed=3)
    assert infos[-1]["success"] and rewards[-1] == 0.0 and set(rewards[:-1]) == {-1.0}


def test_configs_refuse_bad_values_naming_the_field():
    for config, message in (
        (PsmReachAroundConfig(reward="shaped"), "reward"),
        (PsmReachAroundConfig(wall_fraction=0.95), "wall_fraction"),
        (PsmReachAroundConfig(wall_height=-0.01), "wall_height"),
        (PsmGauzeRetrieveConfig(jaw_release=0.5), "jaw_release"),
        (PsmGauzeRetrieveConfig(lift_height=[0.05, 0.01]), "lift_height"),
        (PsmGauzeRetrieveConfig(grasp_tolerance=0.0), "grasp_tolerance"),
    ):
        with pytest.raises(ValueError, match=message):
            config.validate()


def test_multibody_mode_measures_the_same_contact_and_the_oracle_still_succeeds():
    from dvrk_drake.meshcat_tools import start_meshcat

    meshcat = start_meshcat()
    env = DvrkTaskEnv("psm-reach-around", mode="multibody", normalize=False, meshcat=meshcat)
    task = env.task
    infos, _, _ = run(env, make_oracle(task).act, seed=3)
    assert infos[-1]["success"] and infos[-1]["contacts"] == 0
    assert meshcat.HasPath("/drake/visualizer/obstacle_0")  # the wall is scene geometry: drawn and recorded
    infos, _, _ = run(env, lambda o: np.clip(-o[:3], task.spec.low, task.spec.high), seed=5)
    assert infos[-1]["failed"]


def test_task_configs_load_from_yaml_with_their_new_fields(tmp_path):
    from diagrams.pipeline import load_task_config

    path = tmp_path / "task.yaml"
    path.write_text("reward: sparse\nlift_height: [0.02, 0.04]\n")
    config = load_task_config("psm-gauze-retrieve", path)
    assert config.reward == "sparse" and list(config.lift_height) == [0.02, 0.04] and config.jaw_open_angle == 0.8
    path.write_text("wall_height: 0.05\n")
    assert load_task_config("psm-reach-around", path).wall_height == 0.05


def test_the_yaw_action_turns_the_jaw_about_the_vertical_and_an_unaligned_jaw_cannot_pick_the_needle():
    env = DvrkTaskEnv("psm-needle-pick", normalize=False)
    task = env.task
    observation, _ = env.reset(seed=2)
    tip, error = task.jaw_tip(), task.heading_error()
    turn = 0.1 if error < 0 else -0.1  # away from the needle
    for _ in range(3):
        observation, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 1.0, turn]))
    assert task.heading_error() == pytest.approx(error - 3 * turn, abs=1e-6)
    np.testing.assert_allclose(task.jaw_tip(), tip, atol=1e-6)  # the tip stays; the jaw still points down
    assert observation[6] == pytest.approx(0.01 * np.sin(task.heading_error()), abs=1e-6)
    for _ in range(30):  # onto the needle's midpoint, misaligned, then close
        observation, _, _, _, info = env.step(np.concatenate((np.clip(-observation[:3], -0.004, 0.004), [1.0, 0.0])))
    observation, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, -1.0, 0.0]))
    assert info["distance"] < 1e-3 and abs(task.heading_error()) > task.config.yaw_tolerance and not info["held"]
    infos, _, _ = run(env, make_oracle(task).act, seed=2)
    assert infos[-1]["success"] and infos[-1]["held"]


def recorded_positions(page: str, path_suffix: str) -> np.ndarray:
    """The recorded positions (N, 3) of the Meshcat path ending in `path_suffix` in a StaticHtml page."""
    import base64
    import re

    msgpack = pytest.importorskip("msgpack")
    for blob in re.findall(r'data:application/octet-binary;base64,([^"]+)"', page):
        command = msgpack.unpackb(base64.b64decode(blob), raw=False, strict_map_key=False)
        for animation in command.get("animations", []) if command.get("type") == "set_animation" else []:
            if animation["path"].endswith(path_suffix):
                track = next(t for t in animation["clip"]["tracks"] if t["name"] == ".position")
                return np.array([key["value"] for key in track["keys"]], dtype=float).reshape(-1, 3)
    raise AssertionError(f"no recorded positions of {path_suffix!r}")


def test_the_recorded_oracle_page_shows_the_lift_and_the_wall(tmp_path, capsys):
    from diagrams.cli import main

    for task in ("psm-gauze-retrieve", "psm-reach-around"):
        page = tmp_path / f"{task}.html"
        assert main(["oracle", "--task", task, "--episodes", "1", "--record", str(page)]) == 0
        assert "success rate 1.000" in capsys.readouterr().out
        if task == "psm-gauze-retrieve":
            gauze = recorded_positions(page.read_text(), "/visualizer/target")
            assert gauze[-1, 2] - gauze[0, 2] > 0.025  # carried up off the pad (lift goal 30-60 mm above it)
        else:
            wall = recorded_positions(page.read_text(), "/visualizer/obstacle_0")
            assert wall[0, 2] > 0.69  # placed on the pad, not left below the table
