"""Actions the registered envs refuse, table-driven: anything but real, finite numbers of the action's shape
raises a ValueError naming the action and the task; a closed env refuses to step or reset."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import diagrams  # noqa: F401 (registers the envs)

BAD_ACTIONS = {  # name: (action, message)
    "strings": (["0.1", "0.2", "0.3"], r"action: expected real numbers, got strings"),
    "a string": ("0.1", r"action: expected real numbers, got strings"),
    "booleans": ([True, False, True], r"action: expected real numbers, got booleans"),
    "complex": (np.array([1j, 0.0, 0.0]), r"action: expected real numbers, got complex numbers"),
    "None": (None, r"action: expected real numbers, got objects"),
    "a dict": ({"x": 0.1}, r"action: expected real numbers, got objects"),
    "NaN": ([np.nan, 0.0, 0.0], r"action: expected finite values"),
    "inf": ([np.inf, 0.0, 0.0], r"action: expected finite values"),
    "two numbers": ([0.1, 0.2], r"action: expected shape \(3,\)"),
    "a matrix": (np.zeros((3, 3)), r"action: expected shape \(3,\)"),
}


@pytest.fixture(scope="module")
def env():
    env = gym.make("dvrk/PsmReach-v0")
    env.reset(seed=0)
    yield env
    env.close()


@pytest.mark.parametrize("name", sorted(BAD_ACTIONS))
def test_an_action_that_is_not_real_finite_numbers_of_its_shape_is_refused(env, name):
    action, message = BAD_ACTIONS[name]
    with pytest.raises(ValueError, match=message) as error:
        env.step(action)
    assert "psm-reach: 3 real numbers" in str(error.value)
    env.step(np.zeros(3))  # the episode goes on: a refused action changed nothing


def test_a_closed_env_refuses_to_step_or_reset():
    env = gym.make("dvrk/PsmReach-v0")
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="step: the env is closed"):
        env.step(np.zeros(3))
    with pytest.raises(RuntimeError, match="reset: the env is closed"):
        env.reset(seed=1)
