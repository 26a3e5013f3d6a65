"""Scripted oracles show each task is well posed (kinematic mode, analytic vision, seeded episodes)."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams import cli
from diagrams.learners.oracles import oracle_transitions, run_oracle


def test_psm_reach_oracle_succeeds_in_95_percent_of_100_episodes():
    results = run_oracle("psm-reach", episodes=100, seed=0)
    assert [r.seed for r in results] == list(range(100))
    assert np.mean([r.success for r in results]) >= 0.95
    assert max(r.steps for r in results) < 300


def test_ecm_static_oracle_succeeds_in_95_percent_of_100_episodes():
    results = run_oracle("ecm-static", episodes=100, seed=1000)
    assert np.mean([r.success for r in results]) >= 0.95
    assert all(r.final_distance < 10.0 for r in results if r.success)


def test_ecm_active_oracle_tracks_with_score_above_0_9():
    # Full 800-step episodes (10 of them keeps the test short; `dvrk-sf oracle --episodes 100` runs more).
    results = run_oracle("ecm-active", episodes=10, seed=2000)
    scores = [r.score for r in results]
    assert all(r.steps == 800 for r in results)
    assert np.mean(scores) >= 0.90 and min(scores) >= 0.85


def test_oracle_is_reproducible():
    first = run_oracle("ecm-static", episodes=3, seed=5)
    second = run_oracle("ecm-static", episodes=3, seed=5)
    assert first == second


def test_oracle_transitions_record_every_step_of_the_same_episodes_run_oracle_runs():
    episodes = run_oracle("psm-gauze-retrieve", episodes=2, seed=7)
    data = oracle_transitions("psm-gauze-retrieve", [7, 8])
    assert data.episode_seeds == (7, 8) and data.successes == sum(r.success for r in episodes) == 2
    steps = sum(r.steps for r in episodes)
    assert data.observations.shape == (steps, 8) and data.actions.shape == (steps, 4) and data.rewards.shape == (steps,)
    assert np.all(data.rewards <= 0.0) and np.all(np.isfinite(data.observations))  # dense: minus a distance
    assert data.observations[-1, 7] == 1.0  # the last step starts with the gauze held


def test_oracle_transitions_need_a_seed():
    with pytest.raises(ValueError, match="seeds: expected at least one episode seed"):
        oracle_transitions("psm-reach", [])


def test_oracle_command_prints_a_summary_and_records_html(tmp_path, capsys):
    out = tmp_path / "oracle.html"
    assert cli.main(["oracle", "--task", "ecm-static", "--episodes", "2", "--seed", "3", "--record", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "success rate 1.000" in printed and "episode 1 seed 4" in printed
    page = out.read_text()
    assert page.startswith("<!DOCTYPE html>") or "<html" in page[:500]
    assert "meshcat" in page.lower() and len(page) > 100_000
