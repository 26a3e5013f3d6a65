"""Grasped starts (diagrams.learners.grasped_starts): every second episode begins from the oracle's grasp, the learner
never sees the oracle's steps, the runner scores only the own-start episodes and counts every env step."""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from diagrams.envs import Normalization
from diagrams.learners.grasped_starts import GraspedStarts
from diagrams.learners.methods import get_method
from diagrams.learners.runner import EpisodeRecord
from diagrams.learners.sb3_runner import make_env
from diagrams.tasks import default_config
from diagrams.tasks.registry import get_task, task_names

GRASP_TASKS = ("psm-gauze-retrieve", "psm-needle-pick", "psm-peg-transfer")


def test_the_grasp_tasks_are_those_whose_object_reaches_the_goal():
    assert tuple(t for t in task_names() if get_task(t).lifts_object) == GRASP_TASKS
    method = get_method("sac-her-sb3-grasped-starts")
    assert [t for t in task_names() if method.runs_on(get_task(t))] == list(GRASP_TASKS)
    from diagrams.experiments import PROFILES, compare

    with pytest.raises(ValueError, match="sac-sb3-grasped-starts.*grasp tasks.*only"):
        compare(tasks=["psm-reach"], methods=["sac-sb3-grasped-starts"], profile=PROFILES["quick"], run_dir="/x")


def test_unit_action_inverts_the_physical_map():
    normalization = Normalization(get_task("psm-needle-pick").task_spec())
    unit = np.array([-1.0, -0.3, 0.0, 0.7, 1.0], dtype=np.float32)[: len(normalization.low)]
    np.testing.assert_allclose(normalization.unit_action(normalization.action(unit)), unit, atol=1e-6)
    beyond = normalization.high + 1.0
    np.testing.assert_array_equal(normalization.unit_action(beyond), np.ones_like(beyond, dtype=np.float32))


@pytest.mark.parametrize("task", GRASP_TASKS)
def test_every_second_episode_starts_held_and_the_others_from_the_task_start(task):
    env = make_env(task, seed=3, grasped_starts=True)
    plain = make_env(task, seed=3)
    for episode in range(4):
        observation, info = env.reset()
        plain_observation, _ = plain.reset()
        aided = episode % 2 == 1
        assert info["aided"] is aided
        held = env.unwrapped.task.task_state()["held"] > 0.5
        if aided:
            assert held and 0 < info["oracle_steps"] <= env.unwrapped.task.config.max_episode_steps // 2
            # the oracle's steps count against the episode's time limit
            assert env.unwrapped.task.steps == info["oracle_steps"]
        else:
            # the own-start episodes are the plain env's (same seeds, nothing stepped)
            assert not held and info["oracle_steps"] == 0
            np.testing.assert_array_equal(observation, plain_observation)
        step_info = env.step(env.action_space.sample())[-1]
        assert step_info["aided"] is aided and step_info["oracle_steps"] == info["oracle_steps"]
    env.close()
    plain.close()


def test_an_aided_reset_without_a_grasp_in_time_hands_over_where_it_is():
    # an oracle that never closes the jaw cannot grasp: after half the episode the learner takes over
    config = replace(default_config("psm-gauze-retrieve"), max_episode_steps=20)
    env = make_env("psm-gauze-retrieve", seed=0, task_config=config, grasped_starts=True)
    env.reset()
    wrapper = env
    while not isinstance(wrapper, GraspedStarts):
        wrapper = wrapper.env
    wrapper.oracle_step_limit = 3
    _, info = env.reset()
    assert info["aided"] and info["oracle_steps"] == 3 and not info.get("held", False)
    env.close()


def test_only_grasp_tasks_on_the_normalised_env_take_grasped_starts():
    with pytest.raises(ValueError, match="psm-reach-around.*no object to grasp"):
        make_env("psm-reach-around", seed=0, grasped_starts=True)
    import gymnasium as gym

    import diagrams

    physical = gym.make(diagrams.ENV_IDS["psm-gauze-retrieve"], normalize=False)
    with pytest.raises(ValueError, match="normalize=True"):
        GraspedStarts(physical)
    physical.close()


def test_the_runner_scores_own_start_episodes_and_counts_the_aided_steps():
    pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")
    from diagrams.learners.sb3_runner import run_sb3_sac

    config = replace(default_config("psm-gauze-retrieve"), max_episode_steps=60)
    records = run_sb3_sac(
        "psm-gauze-retrieve",
        3,
        seed=1,
        task_config=config,
        overrides={"batch_size": 16, "learning_starts": 20, "policy_kwargs": {"net_arch": [16, 16]}},
        grasped_starts=True,
    )
    assert [list(r) for r in records] == [[f.name for f in fields(EpisodeRecord)]] * 3
    assert [r["episode"] for r in records] == [0, 1, 2]
    # no episode of this short run succeeds, so each runs to the limit: episode 0 has no aided episode before
    # it, the others add one (its learner's and its oracle's steps, 60 together)
    assert [r["score"] for r in records] == [0.0] * 3
    assert [r["steps"] for r in records] == [60, 120, 120]
