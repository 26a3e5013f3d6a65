"""The registered envs with the ecosystem as it comes: normalised by default, both env checkers silent,
gym.make's spec and TimeLimit, the vector env, stable-baselines3 SAC through gym.make alone, and
diagrams.learners.sb3_runner's episode records."""

from __future__ import annotations

import json
import os
import sys
import warnings
from dataclasses import fields, replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env

import diagrams
from diagrams.envs import DvrkTaskEnv, make_vector_env
from diagrams.envs.task_env import REWARD_SCALE
from diagrams.learners.runner import EpisodeRecord
from diagrams.tasks import default_config

TASKS = list(diagrams.ENV_IDS)


@pytest.fixture(scope="module")
def sb3():
    return pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")


@pytest.mark.parametrize("task", TASKS)
def test_both_env_checkers_pass_without_a_warning(task, sb3):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(diagrams.ENV_IDS[task])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gymnasium_check_env(env.unwrapped)
        sb3_check_env(env)
    assert [str(w.message) for w in caught] == []
    env.close()


@pytest.mark.parametrize("task", TASKS)
def test_spec_carries_the_episode_length_and_the_time_limit_ends_with_the_env(task):
    env = gym.make(diagrams.ENV_IDS[task])
    length = default_config(task).max_episode_steps
    assert env.spec.max_episode_steps == length, (
        f"set {task}'s TaskEntry.max_episode_steps in diagrams/tasks/registry.py"
    )
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)  # stays off the goal: no early termination
    for step in range(1, length + 1):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not terminated and truncated == (step == length)
    assert env.unwrapped._episode_over  # the env's own truncation fell on the wrapper's step


@pytest.mark.parametrize("task", TASKS)
def test_normalised_env_is_the_physical_env_rescaled(task):
    normalised = gym.make(diagrams.ENV_IDS[task])
    physical = DvrkTaskEnv(task, normalize=False)
    spec = physical.task_spec
    low, high, offset, scale = spec.low, spec.high, spec.offset, spec.state_scale
    assert physical.action_space == normalised.unwrapped.physical_action_space
    np.testing.assert_array_equal(normalised.action_space.low, -1.0)
    np.testing.assert_array_equal(normalised.action_space.high, 1.0)
    observation, info = normalised.reset(seed=5)
    physical_observation, _ = physical.reset(seed=5)
    np.testing.assert_array_equal(info["observation_physical"], physical_observation)
    observation_scale = np.asarray(spec.extras.get("observation_scale", scale), float)  # per dimension, if any
    np.testing.assert_allclose(observation, (physical_observation - offset) / observation_scale, rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(0)
    for unit in [*rng.uniform(-1, 1, (4, spec.action_dim)).astype(np.float32), np.full(spec.action_dim, 3.0)]:
        observation, reward, _, _, info = normalised.step(unit)
        expected_action = low + (np.clip(unit.astype(float), -1, 1) + 1.0) * 0.5 * (high - low)
        physical_observation, physical_reward, _, _, _ = physical.step(expected_action)
        np.testing.assert_allclose(info["action_physical"], expected_action, rtol=1e-6)
        assert info["action_clipped"] == bool(np.any(np.abs(unit) > 1.0))
        np.testing.assert_array_equal(info["observation_physical"], physical_observation)
        assert info["reward_physical"] == pytest.approx(physical_reward, rel=1e-5, abs=1e-9)
        assert reward == pytest.approx(REWARD_SCALE * physical_reward / scale, rel=1e-5, abs=1e-9)
        assert normalised.observation_space.contains(observation)
    np.testing.assert_allclose(info["action_physical"], high)  # the clipped action is the bound


@pytest.mark.parametrize("task", TASKS)
def test_normalised_start_observations_are_of_order_one_and_rewards_of_the_reward_scale(task):
    env = gym.make(diagrams.ENV_IDS[task])
    magnitudes, rewards = [], []
    for seed in range(6):
        observation, _ = env.reset(seed=seed)
        _, reward, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        magnitudes.append(np.abs(observation).max())
        rewards.append(abs(reward))
    assert 0.2 < np.mean(magnitudes) < 3.0 and 0.1 < np.mean(rewards) / REWARD_SCALE < 5.0, (magnitudes, rewards)


def test_normalization_takes_per_dimension_observation_scales_from_the_task_spec():
    from diagrams.envs import Normalization
    from sf_policy.task_spec import TaskSpec

    base = dict(
        name="mixed",
        embodiment="psm",
        observation_dim=3,
        action_dim=1,
        history=1,
        action_low=(-0.5,),
        action_high=(1.5,),
        observation_offset=(0.1, 0.0, 0.0),
        state_scale=0.07,
        max_episode_steps=10,
        success_threshold=0.005,
    )
    plain = Normalization(TaskSpec(**base))
    np.testing.assert_allclose(plain.observation([0.17, 0.07, 1.0]), [1.0, 1.0, 1.0 / 0.07], rtol=1e-6)
    mixed = Normalization(TaskSpec(**base, extras={"observation_scale": (0.07, 0.07, 1.0)}))
    np.testing.assert_allclose(mixed.observation([0.17, 0.07, 1.0]), [1.0, 1.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose([mixed.action([u])[0] for u in (-1.0, 0.0, 1.0)], [-0.5, 0.5, 1.5])
    assert mixed.reward(-0.07) == pytest.approx(-1.0)
    with pytest.raises(ValueError, match=r"observation_scale'\] of 'mixed': expected 3 positive numbers"):
        Normalization(TaskSpec(**base, extras={"observation_scale": (0.07, 0.0, 1.0)}))


def test_physical_option_keeps_the_physical_units():
    env = gym.make(diagrams.ENV_IDS["psm-reach"], normalize=False)
    bound = default_config("psm-reach").step_bound
    np.testing.assert_allclose(env.action_space.high, bound, rtol=1e-6)
    observation, info = env.reset(seed=1)
    _, reward, _, _, info = env.step(np.zeros(3))
    assert "observation_physical" not in info and reward == pytest.approx(-info["distance"])
    with pytest.raises(ValueError, match="normalize: expected True or False"):
        DvrkTaskEnv("psm-reach", normalize="yes")


def test_vector_env_steps_the_same_envs_in_processes():
    vector = make_vector_env("psm-reach", 2)
    try:
        observations, infos = vector.reset(seed=10)
        assert observations.shape == (2, 3) and vector.single_action_space == gym.make("dvrk/PsmReach-v0").action_space
        for index in range(2):  # env i is reset with seed 10 + i
            single, _ = gym.make("dvrk/PsmReach-v0").reset(seed=10 + index)
            np.testing.assert_array_equal(observations[index], single)
        observations, rewards, terminated, truncated, infos = vector.step(np.zeros((2, 3), dtype=np.float32))
        assert rewards.shape == (2,) and infos["observation_physical"].shape == (2, 3)
    finally:
        vector.close()
    sync = gym.make_vec("dvrk/EcmStaticTrack-v0", num_envs=2, vectorization_mode="sync")
    assert sync.reset(seed=0)[0].shape == (2, 6)
    sync.close()
    with pytest.raises(ValueError, match="num_envs: expected a positive integer"):
        make_vector_env("psm-reach", 0)
    with pytest.raises(ValueError, match="task_id"):
        make_vector_env("psm-grasp", 2)


@pytest.mark.parametrize("task", TASKS)
def test_sb3_sac_trains_on_each_env_through_gym_make_alone(task, sb3):
    import torch

    torch.set_num_threads(1)  # small batches; a second thread only contends on 2 cores
    env = gym.make(diagrams.ENV_IDS[task])
    # Small networks and batches, for test speed only (the runner uses 256x256, batch 128).
    model = sb3.SAC(
        "MlpPolicy", env, learning_starts=50, batch_size=64, policy_kwargs={"net_arch": [64, 64]}, seed=0, device="cpu"
    )
    before = [p.detach().clone() for p in model.critic.parameters()]
    model.learn(total_timesteps=200)
    assert model.num_timesteps == 200 and model.replay_buffer.size() == 200
    assert any(not torch.equal(a, b) for a, b in zip(before, model.critic.parameters()))
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(action)
    env.close()


@pytest.mark.parametrize("task", ["psm-reach", "ecm-active"])
def test_sb3_runner_returns_the_experiments_episode_records(task, sb3):
    from diagrams.learners.sb3_runner import run_sb3_sac

    config = replace(default_config(task), max_episode_steps=25)
    seen = []
    records = run_sb3_sac(
        task, 2, seed=3, task_config=config, on_episode=seen.append, overrides={"learning_starts": 20, "batch_size": 32}
    )
    assert [list(r) for r in records] == [[f.name for f in fields(EpisodeRecord)]] * 2
    assert [r["episode"] for r in records] == [0, 1] and [r.as_dict() for r in seen] == records
    for record in records:
        assert 1 <= record["steps"] <= 25 and 0.0 <= record["score"] <= 1.0 and record["episode_return"] < 0
        if task == "ecm-active":  # no termination: full episodes, scored by the fraction of successful steps
            assert record["steps"] == 25 and record["success"] == (record["score"] >= 0.9)
        else:
            assert record["success"] == (record["score"] == 1.0) and record["score"] in (0.0, 1.0)


def test_sb3_runner_resets_episode_i_with_the_runner_seed():
    from diagrams.learners.sb3_runner import make_env

    env = make_env("psm-reach", seed=4)
    reference = DvrkTaskEnv("psm-reach")
    for index in range(3):
        observation, _ = env.reset(seed=999)  # the protocol's seed wins over the caller's
        np.testing.assert_array_equal(observation, reference.reset(seed=4 * 100_003 + index)[0])


def test_sb3_runner_names_the_extra_when_sb3_is_missing(monkeypatch):
    from diagrams.learners import sb3_runner

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    with pytest.raises(ImportError, match=r"pip install 'dvrk-sf\[sb3\]'"):
        sb3_runner.run_sb3_sac("psm-reach", 1, seed=0)


def test_bench_envs_prints_the_vector_env_figures(capsys):
    from diagrams.cli import main

    assert (
        main(
            [
                "bench",
                "envs",
                "--tasks",
                "psm-reach",
                "--steps",
                "20",
                "--slow-steps",
                "3",
                "--no-rss",
                "--vector-envs",
                "2",
                "--vector-workers",
                "2",
                "--json",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(printed[-1])["psm-reach"]
    for mode in ("kinematic", "multibody"):
        single, vector = figures[f"{mode}-gym"], figures[f"{mode}-vector2"]
        assert single > 0 and vector > 0
        assert figures[f"{mode}-vector2-ratio"] == pytest.approx(vector / single, rel=0.01)
    assert sum("vector env of 2 envs in 2 processes" in line for line in printed) == 2
    assert figures["kinematic-vector2-workers"] == 2
    assert figures["kinematic-vector2-shared"] is False and figures["multibody-vector2-shared"] is False  # 1 per block
    assert main(["bench", "envs", "--vector-envs", "-1"]) == 2
    assert main(["bench", "envs", "--vector-workers", "0"]) == 2
    assert main(["bench", "envs", "--vector-spin-s", "-1"]) == 2


def test_bench_envs_prints_the_envs_in_turn_figures(capsys):
    from diagrams.cli import main

    command = ["bench", "envs", "--tasks", "psm-reach", "--steps", "10", "--slow-steps", "2", "--no-rss"]
    assert main([*command, "--vector-envs", "0", "--in-turn", "2", "3", "--json"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(printed[-1])["psm-reach"]
    for mode in ("kinematic", "multibody"):
        for count in (2, 3):
            assert figures[f"{mode}-inturn{count}"] > 0 and figures[f"{mode}-inturn{count}-ratio"] > 0
    for count in (2, 3):  # kinematic envs also in one shared diagram; multibody ones are never shared
        assert figures[f"kinematic-shared{count}"] > 0 and figures[f"kinematic-shared{count}-ratio"] > 0
        assert f"multibody-shared{count}" not in figures
    assert sum("3 envs stepped in turn in one process" in line for line in printed) == 2
    assert sum("3 envs stepped in one shared diagram in one process" in line for line in printed) == 1
    assert not any("vector" in key for key in figures)
    assert main([*command, "--in-turn", "0"]) == 2


def test_bench_envs_prints_the_lockstep_free_and_pool_figures_with_their_slice_ranges(capsys):
    from diagrams.cli import main

    command = ["bench", "envs", "--tasks", "psm-reach", "--steps", "12", "--slow-steps", "3", "--no-rss"]
    options = ["--lockstep", "2", "--free", "1", "--pool", "4", "2", "--rounds", "3", "--json"]
    assert main([*command, "--vector-envs", "0", *options]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(printed[-1])["psm-reach"]
    for mode in ("kinematic", "multibody"):
        for key, processes in (
            ("lockstep2", os.cpu_count()),
            ("free1", os.cpu_count()),
            ("pool4-2", min(2, os.cpu_count())),
        ):
            ratio = figures[f"{mode}-{key}-ratio"]
            assert figures[f"{mode}-{key}"] > 0 and figures[f"{mode}-{key}-workers"] == processes
            assert ratio == pytest.approx(figures[f"{mode}-{key}"] / figures[f"{mode}-gym"], rel=0.01)
            assert (
                figures[f"{mode}-{key}-ratio-min"] <= ratio * 1.01
                and ratio <= figures[f"{mode}-{key}-ratio-max"] * 1.01
            )
    assert sum("2 envs in each of" in line and "in lockstep, nothing exchanged" in line for line in printed) == 2
    assert sum("at their own pace" in line for line in printed) == 2
    assert sum("env pool of 4 envs in batches of 2" in line for line in printed) == 2
    assert not any(key.startswith("kinematic-vector") for key in figures)
    assert main([*command, "--lockstep", "0"]) == 2
    assert main([*command, "--free", "-1"]) == 2
    assert main([*command, "--rounds", "0"]) == 2
    assert main([*command, "--pool", "5", "2"]) == 2


def test_bench_envs_in_turn_one_is_the_baseline_itself(capsys):
    from diagrams.cli import main

    command = ["bench", "envs", "--tasks", "psm-reach", "--steps", "6", "--slow-steps", "2", "--no-rss"]
    assert main([*command, "--vector-envs", "0", "--in-turn", "1", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["psm-reach"]
    assert figures["kinematic-inturn1-ratio"] == 1.0 and figures["multibody-inturn1-ratio"] == 1.0
    assert "kinematic-shared1" not in figures  # one env is not shared


def test_paced_processes_name_a_child_whose_envs_fail_to_build():
    import gymnasium as gym

    import diagrams
    from diagrams.benchmarks.envs import _TimedPaced

    parent = os.getpid()

    def env_fn():
        if os.getpid() != parent:
            raise ValueError("no env in the child")
        return gym.make(diagrams.ENV_IDS["psm-reach"])

    with pytest.raises(RuntimeError, match=r"lockstep-child-1: its envs failed to build"):
        _TimedPaced(env_fn, 1, 2, seed=0, spin_s=0.0)
