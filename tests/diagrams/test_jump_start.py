"""Jump starts: every second episode a guide's path rolls the learner in over the curriculum's fraction of
it, inside reset; the curriculum shortens the roll-in as the learner succeeds; the state resumes exactly."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import diagrams
from diagrams.learners.adl_replay import ReplayData
from diagrams.learners.jump_start import (
    ADVANCE_SUCCESS,
    ADVANCE_WINDOW,
    JUMP_START_FRACTIONS,
    JumpStart,
    make_guide,
)
from diagrams.learners.methods import OURS_SET  # noqa: E402

TASK = "psm-reach-around"


def _jump_started(kind="scripted", seed=3):
    env = gym.make(diagrams.ENV_IDS[TASK])
    data = ReplayData("builtin", OURS_SET) if kind == "replay" else None
    guide = make_guide(kind, env.unwrapped.task_entry, env.unwrapped.task_spec, seed, data)
    return JumpStart(env, guide, seed), guide


def test_every_second_episode_is_rolled_in_along_the_first_part_of_the_guides_path():
    env, guide = _jump_started()
    try:
        observation, info = env.reset(seed=11)
        assert not info["aided"] and info["aid_steps"] == 0 and env.unwrapped.task.steps == 0
        observation, info = env.reset(seed=11)
        assert info["aided"] and info["aid_steps"] == env.unwrapped.task.steps > 0
        # It stopped at the stage's fraction of the guide's own path, before the guide's next step.
        assert guide.index >= JUMP_START_FRACTIONS[0] * len(guide.path)
        # The learner's steps are tagged with the aid that began the episode.
        _, _, _, _, step_info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        assert step_info["aided"] and step_info["aid_steps"] == info["aid_steps"]
        # The rolled-in start is nearer the goal than the task's own start.
        _, plain = env.reset(seed=11)
        assert not plain["aided"]
        assert np.linalg.norm(info["observation_physical"][:3]) < np.linalg.norm(plain["observation_physical"][:3])
    finally:
        env.close()


def test_a_human_guide_rolls_in_too_and_its_trials_are_seeded():
    first, _ = _jump_started("replay")
    second, _ = _jump_started("replay")
    try:
        starts = []
        for env in (first, second):
            env.reset(seed=5)
            _, info = env.reset(seed=5)
            starts.append(np.asarray(info["observation_physical"]))
            assert info["aided"] or info["aid_steps"] > 0  # a roll-in that ended its episode was replaced
        np.testing.assert_array_equal(starts[0], starts[1])
    finally:
        first.close()
        second.close()


def test_the_curriculum_shortens_the_roll_in_once_the_learner_succeeds_and_then_ends():
    env, _ = _jump_started()
    try:
        assert env.fraction == JUMP_START_FRACTIONS[0]
        for _ in range(2 * ADVANCE_WINDOW):
            env._score_aided_episode(False)
        assert env.stage == 0  # no success: the stage stays
        below = int(np.ceil(ADVANCE_SUCCESS * ADVANCE_WINDOW)) - 1
        for success in [True] * below:
            env._score_aided_episode(success)
        assert env.stage == 0  # the last window holds fewer successes than the advance rate
        env._score_aided_episode(True)
        assert env.stage == 1 and env.fraction == JUMP_START_FRACTIONS[1] and env.window == []
        env.stage = len(JUMP_START_FRACTIONS)
        env.reset(seed=1)
        _, info = env.reset(seed=1)
        assert env.fraction == 0.0 and not info["aided"] and info["aid_steps"] == 0  # no aid after the last stage
    finally:
        env.close()


def test_its_state_round_trips_and_a_bad_state_or_guide_is_refused():
    env, guide = _jump_started()
    try:
        env.reset(seed=2)
        env.reset(seed=2)
        env.window = [True, False, True]
        state = env.resume_state()
        other, _ = _jump_started()
        other.restore_state(state)
        assert other.resume_state() == state
        other.close()
        with pytest.raises(ValueError, match="jump-start state: expected 4 to"):
            env.restore_state([1, 2])
        with pytest.raises(ValueError, match="the guide must follow a path"):
            JumpStart(env.env, object(), 0)
        with pytest.raises(ValueError, match="guide 'replay': expected its data"):
            make_guide("replay", env.unwrapped.task_entry, env.unwrapped.task_spec, 0)
        with pytest.raises(ValueError, match="jump-start guide: expected one of"):
            make_guide("oracle", env.unwrapped.task_entry, env.unwrapped.task_spec, 0)
    finally:
        env.close()
