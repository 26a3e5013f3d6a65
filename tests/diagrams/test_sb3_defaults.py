"""`python -m diagrams.experiments.sb3_defaults`: SB3's SAC with its defaults on gym.make(id) alone."""

import json

import pytest

from diagrams.experiments import sb3_defaults


def test_a_short_first_experiment_trains_and_evaluates_on_the_registered_env(capsys):
    pytest.importorskip("stable_baselines3")
    code = sb3_defaults.main(["dvrk/PsmReach-v0", "--steps", "120", "--episodes", "2", "--max-episode-steps", "20"])
    assert code == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["env"] == "dvrk/PsmReach-v0" and result["steps"] == 120
    assert result["make_options"] == {"max_episode_steps": 20}
    assert 0.0 <= result["success"] <= 1.0 and 1 <= result["mean_length"] <= 20
    assert result["median_final_distance"] > 0.0


def test_it_refuses_a_budget_that_is_not_positive(capsys):
    with pytest.raises(SystemExit) as stop:
        sb3_defaults.main(["dvrk/PsmReach-v0", "--steps", "0"])
    assert stop.value.code == 2 and "--steps" in capsys.readouterr().err


def test_it_refuses_an_episode_length_that_is_not_positive(capsys):
    with pytest.raises(SystemExit) as stop:
        sb3_defaults.main(["dvrk/PsmReach-v0", "--max-episode-steps", "0"])
    assert stop.value.code == 2 and "--max-episode-steps" in capsys.readouterr().err


def test_it_refuses_a_reward_scale_out_of_range(capsys):
    with pytest.raises(SystemExit) as stop:
        sb3_defaults.main(["dvrk/PsmReach-v0", "--reward-scale", "nan"])
    assert stop.value.code == 2 and "--reward-scale" in capsys.readouterr().err


def test_the_normalised_env_scales_its_reward_and_nothing_else():
    import gymnasium as gym
    import numpy as np

    import diagrams

    plain, scaled = (gym.make(diagrams.ENV_IDS["psm-reach"], reward_scale=k) for k in (1.0, 10.0))
    try:
        for env in (plain, scaled):
            env.reset(seed=4)
        action = np.full(plain.action_space.shape, 0.3, dtype=np.float32)
        first, second = plain.step(action), scaled.step(action)
        np.testing.assert_array_equal(first[0], second[0])
        assert second[1] == pytest.approx(10.0 * first[1]) and first[1] < 0.0
        assert second[4]["reward_physical"] == first[4]["reward_physical"]
    finally:
        plain.close()
        scaled.close()
    with pytest.raises(ValueError, match="reward_scale: expected a number"):
        gym.make(diagrams.ENV_IDS["psm-reach"], reward_scale=0.0)
    with pytest.raises(ValueError, match="reward_scale: the physical env"):
        gym.make(diagrams.ENV_IDS["psm-reach"], normalize=False, reward_scale=2.0)
