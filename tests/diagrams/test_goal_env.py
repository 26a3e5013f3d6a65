"""The goal-conditioned view of the PSM tasks (diagrams.envs.goal) and SAC with hindsight replay on it:
stable-baselines3's checker, the sparse reward against the env's own success on oracle episodes, relabelled
batches, goal-free observations, and the `sac-her-sb3` control's place in the method registry."""

from __future__ import annotations

import warnings
from dataclasses import fields, replace

import numpy as np
import pytest

from diagrams.envs.goal import GoalConditionedEnv, make_goal_env
from diagrams.learners.methods import get_method
from diagrams.learners.runner import EpisodeRecord
from diagrams.tasks import default_config
from diagrams.tasks.registry import get_task, task_names

PSM_TASKS = [t for t in task_names() if get_task(t).goal is not None]  # the tasks with a goal-conditioned view


@pytest.fixture(scope="module")
def sb3():
    return pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")


def oracle_episode(env: GoalConditionedEnv, seed: int):
    """One scripted episode through the goal-conditioned env: (observations, rewards, infos)."""
    observation, info = env.reset(seed=seed)
    base = env.unwrapped
    oracle = get_task(base.task_name).make_oracle(base.task)
    normalization = base.normalization
    observations, rewards, infos = [observation], [], []
    physical = info["observation_physical"]
    while True:
        observation, reward, terminated, truncated, info = env.step(normalization.unit_action(oracle.act(physical)))
        observations.append(observation)
        rewards.append(reward)
        infos.append(info)
        physical = info["observation_physical"]
        if terminated or truncated:
            return observations, rewards, infos


@pytest.mark.parametrize("task", PSM_TASKS)
def test_sb3_checker_passes_without_a_warning(task, sb3):
    from stable_baselines3.common.env_checker import check_env

    env = make_goal_env(task)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    assert [str(w.message) for w in caught] == []
    env.close()


@pytest.mark.parametrize("task", PSM_TASKS)
def test_sparse_reward_is_the_envs_success_on_oracle_episodes(task):
    env = make_goal_env(task)
    observations, rewards, infos = oracle_episode(env, seed=5)
    assert infos[-1]["success"] and rewards[-1] == 0.0
    assert all(r == -1.0 for r in rewards[:-1]) and not any(i["success"] for i in infos[:-1])
    assert all(env.observation_space.contains(o) for o in observations)
    # A batch of relabelled goals (the achieved goals of later steps) is scored row by row.
    achieved = np.stack([o["achieved_goal"] for o in observations[1:]])
    future = achieved[np.minimum(np.arange(len(achieved)) + 3, len(achieved) - 1)]
    batch = env.compute_reward(achieved, future, infos)
    assert batch.shape == (len(infos),)
    np.testing.assert_array_equal(batch, [env.compute_reward(a, g, i) for a, g, i in zip(achieved, future, infos)])
    assert batch[-1] == 0.0  # the last step's own achieved goal
    env.close()


def test_touching_the_wall_costs_the_collision_penalty_and_never_succeeds():
    env = make_goal_env("psm-reach-around")
    observation, _ = env.reset(seed=0)
    goal = observation["desired_goal"]
    touched = {"failed": True, "collision": True, "failure_steps_left": 280}
    assert env.compute_reward(goal, goal, touched) == -1.0 - env.collision_penalty - 280
    assert env.compute_reward(goal, goal, {"failed": False, "collision": False}) == 0.0
    env.close()


def test_observation_holds_no_goal_and_the_goal_is_where_the_object_must_go():
    env = make_goal_env("psm-gauze-retrieve")
    task = env.unwrapped.task
    starts = []
    for seed in (1, 2):
        observation, _ = env.reset(seed=seed)
        origin, scale = env.origin, env.scale
        np.testing.assert_allclose(observation["desired_goal"], (task.goal() - origin) / scale, rtol=1e-6)
        np.testing.assert_allclose(observation["achieved_goal"], (task.gauze() - origin) / scale, rtol=1e-6)
        tip, gauze = observation["observation"][:3], observation["observation"][3:6]
        np.testing.assert_allclose(observation["observation"][6:9], tip - gauze, atol=1e-6)
        starts.append(observation)
    # the rest is the jaw's aperture and held flag, not the goal (which differs between the two seeds)
    assert not np.allclose(starts[0]["desired_goal"], starts[1]["desired_goal"])
    np.testing.assert_array_equal(starts[0]["observation"][9:], starts[1]["observation"][9:])
    env.close()


def test_only_the_psm_tasks_are_goal_conditioned():
    with pytest.raises(ValueError, match="ecm-static.*TaskEntry.goal"):
        make_goal_env("ecm-static")
    method = get_method("sac-her-sb3")
    assert method.runs_on(get_task("psm-needle-pick")) and not method.runs_on(get_task("ecm-active"))
    from diagrams.experiments import PROFILES, compare

    with pytest.raises(ValueError, match="sac-her-sb3.*psm tasks only"):
        compare(tasks=["ecm-static"], methods=["sac-her-sb3"], profile=PROFILES["quick"], run_dir="/nonexistent")


def test_sac_with_hindsight_replay_returns_the_experiments_episode_records(sb3):
    from diagrams.learners.sb3_runner import run_sb3_sac

    # Episodes longer than SAC's 100 warm-up steps: HER samples only finished episodes, so the runner warms
    # up for one full episode.
    config = replace(default_config("psm-gauze-retrieve"), max_episode_steps=120)
    records = run_sb3_sac(
        "psm-gauze-retrieve",
        2,
        seed=1,
        task_config=config,
        overrides={"batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}},
        her=True,
    )
    assert [list(r) for r in records] == [[f.name for f in fields(EpisodeRecord)]] * 2
    assert all(1 <= r["steps"] <= 120 and r["score"] in (0.0, 1.0) for r in records)
