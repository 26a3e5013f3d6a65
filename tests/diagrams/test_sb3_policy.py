"""A stable-baselines3 learner run leaves its trained policy, which `evaluate_sb3_policy` and `dvrk-sf evaluate`
run on held-out episodes; a missing file, a file that is not a policy or another task's policy is refused."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from diagrams.tasks import default_config

pytest.importorskip("stable_baselines3", reason="the optional extra sb3 (pip install 'dvrk-sf[sb3]')")

from diagrams.learners.sb3_runner import evaluate_sb3_policy, run_sb3_sac  # noqa: E402
from diagrams.signatures import UntrustedFile, write_signature  # noqa: E402

SMALL = {"batch_size": 16, "learning_starts": 20, "buffer_size": 5000, "policy_kwargs": {"net_arch": [16, 16]}}


@pytest.fixture(scope="module")
def reach_policy(tmp_path_factory):
    path = tmp_path_factory.mktemp("policy") / "sb3-policy.zip"
    config = replace(default_config("psm-reach"), max_episode_steps=30)
    run_sb3_sac("psm-reach", 2, seed=0, task_config=config, overrides=SMALL, policy_path=path)
    return path, config


def test_the_saved_policy_runs_on_held_out_episodes_with_its_mean_or_sampled_actions(reach_policy):
    path, config = reach_policy
    mean = evaluate_sb3_policy(path, "psm-reach", 3, task_config=config)
    again = evaluate_sb3_policy(path, "psm-reach", 3, task_config=config)
    sampled = evaluate_sb3_policy(path, "psm-reach", 3, task_config=config, deterministic=False)
    assert mean["episodes"] == 3 and len(mean["scores"]) == len(mean["steps"]) == 3
    assert all(1 <= steps <= 30 for steps in mean["steps"])
    assert 0.0 <= mean["success_rate"] <= 1.0 and mean["deterministic"] and not sampled["deterministic"]
    assert again["scores"] == mean["scores"] and again["steps"] == mean["steps"]  # seeded resets, mean action


def test_a_missing_or_foreign_policy_is_refused_by_name(reach_policy, tmp_path):
    path, config = reach_policy
    with pytest.raises(FileNotFoundError, match=r"nothing\.zip: no saved policy there"):
        evaluate_sb3_policy(tmp_path / "nothing.zip", "psm-reach", 1)
    (tmp_path / "bad.zip").write_text("not a policy")
    with pytest.raises(UntrustedFile, match=r"bad\.zip: refused: .* no signature is beside it .*dvrk-sf trust"):
        evaluate_sb3_policy(tmp_path / "bad.zip", "psm-reach", 1)
    write_signature(tmp_path / "bad.zip", b"not a policy")
    with pytest.raises(ValueError, match=r"bad\.zip: not a saved SB3 SAC policy"):
        evaluate_sb3_policy(tmp_path / "bad.zip", "psm-reach", 1)
    with pytest.raises(ValueError, match=r"sb3-policy\.zip: the policy's spaces .* are not task 'psm-needle-pick'"):
        evaluate_sb3_policy(path, "psm-needle-pick", 1)
    with pytest.raises(ValueError, match="episodes: expected a positive integer, got 0"):
        evaluate_sb3_policy(path, "psm-reach", 0)


def test_dvrk_sf_evaluate_prints_the_success_rate_and_refuses_bad_input(reach_policy, capsys):
    from diagrams.cli import main

    path, _ = reach_policy
    assert main(["evaluate", "--policy", str(path), "--task", "psm-reach", "--episodes", "2", "--json"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert (
        printed[0].startswith("psm-reach: success rate ") and "(mean action, reset seeds 97 * 100003 + i)" in printed[0]
    )
    assert json.loads(printed[-1])["episodes"] == 2
    assert main(["evaluate", "--policy", str(path), "--task", "psm-reach", "--episodes", "0"]) == 2
    assert main(["evaluate", "--policy", str(path) + ".missing", "--task", "psm-reach"]) == 2
    assert "no saved policy there" in capsys.readouterr().out


def test_a_hindsight_policy_is_evaluated_on_the_goal_conditioned_view(tmp_path):
    path = tmp_path / "sb3-policy.zip"
    config = replace(default_config("psm-reach"), max_episode_steps=30)
    overrides = {**SMALL, "learning_starts": 30}
    run_sb3_sac("psm-reach", 2, seed=0, task_config=config, overrides=overrides, her=True, policy_path=path)
    result = evaluate_sb3_policy(path, "psm-reach", 2, task_config=config)
    assert result["episodes"] == 2 and all(1 <= steps <= 30 for steps in result["steps"])
