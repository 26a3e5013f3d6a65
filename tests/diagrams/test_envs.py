"""Gymnasium environments: registration, env_checker, reproducibility, action errors, info."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import diagrams  # noqa: F401  (registers the ids)
from diagrams.envs import DvrkTaskEnv
from diagrams.tasks import default_config
from dvrk_drake.camera import CameraConfig

IDS = ["dvrk/PsmReach-v0", "dvrk/EcmStaticTrack-v0", "dvrk/EcmActiveTrack-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_registered_envs_pass_the_gymnasium_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    observation, info = env.reset(seed=0)
    assert env.observation_space.contains(observation)
    assert info["action_clipped"] is False and "success" in info and "distance" in info


def test_rendered_vision_env_passes_the_checker():
    config = replace(default_config("ecm-static"), camera=CameraConfig(width=320, height=240))
    env = gym.make("dvrk/EcmStaticTrack-v0", vision="rendered", config=config)
    check_env(env.unwrapped)


@pytest.mark.parametrize("task", ["psm-reach", "ecm-active"])
def test_same_seed_same_episode(task):
    traces = []
    for _ in range(2):
        env = DvrkTaskEnv(task, normalize=False)
        observation, info = env.reset(seed=42)
        rng = np.random.default_rng(7)
        trace = [observation]
        for _ in range(15):
            observation, reward, *_ = env.step(rng.uniform(env.action_space.low, env.action_space.high))
            trace.append(np.r_[observation, reward])
        traces.append(np.concatenate(trace))
    np.testing.assert_array_equal(traces[0], traces[1])
    env = DvrkTaskEnv(task, normalize=False)
    other, _ = env.reset(seed=43)
    assert not np.allclose(other, traces[0][: other.size])


def test_bad_actions_raise_and_large_ones_are_clipped():
    env = DvrkTaskEnv("psm-reach", normalize=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action: expected shape \(3,\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="action"):
        env.step("left")
    bound = env.action_space.high.astype(float)
    tip = env.task.jaw_tip()
    _, _, _, _, info = env.step(np.array([1.0, 0.0, -1.0]))
    assert info["action_clipped"] is True
    np.testing.assert_allclose(env.task.jaw_tip() - tip, [bound[0], 0.0, -bound[2]], atol=2e-5)
    _, _, _, _, info = env.step(np.zeros(3))
    assert info["action_clipped"] is False
    np.testing.assert_allclose(info["goal"], env.task.goal())


def test_psm_episode_terminates_on_success_and_step_after_end_raises():
    env = DvrkTaskEnv("psm-reach", normalize=False)
    observation, _ = env.reset(seed=3)
    for _ in range(100):
        observation, reward, terminated, truncated, info = env.step(-observation)
        if terminated or truncated:
            break
    assert terminated and not truncated and info["success"] and info["distance"] < 0.005
    assert reward == pytest.approx(-info["distance"], rel=1e-6)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_ecm_active_reports_episode_score_at_the_end():
    config = replace(default_config("ecm-active"), max_episode_steps=12)
    env = gym.make("dvrk/EcmActiveTrack-v0", config=config, max_episode_steps=12, normalize=False)
    env.reset(seed=0)
    successes = []
    for step in range(12):
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        successes.append(info["success"])
        assert "in_view" in info and not terminated
        assert ("episode_score" in info) == (step == 11)
    assert truncated and info["episode_score"] == pytest.approx(np.mean(successes))


def test_target_out_of_view_gives_a_defined_observation_and_flag():
    env = DvrkTaskEnv("ecm-static", normalize=False)
    observation, info = env.reset(seed=1)
    assert info["in_view"]
    seen_out = False
    for _ in range(60):
        observation, reward, terminated, truncated, info = env.step(np.array([0.025, 0.025]))
        assert env.observation_space.contains(observation) and np.isfinite(reward)
        if not info["in_view"]:
            seen_out = True
            # The fallback: the clamped projection lies on the image border.
            u, v = observation[-2:]
            assert u in (0.0, env.task.camera.width - 1) or v in (0.0, env.task.camera.height - 1)
            break
    assert seen_out


def test_env_options_are_validated():
    with pytest.raises(ValueError, match="task"):
        DvrkTaskEnv("ecm-moving")
    with pytest.raises(ValueError, match="vision"):
        DvrkTaskEnv("psm-reach", vision="rendered")
    with pytest.raises(ValueError, match="mode"):
        DvrkTaskEnv("ecm-static", mode="rigid")
    with pytest.raises(ValueError, match="render_mode"):
        DvrkTaskEnv("ecm-static", render_mode="human")
