"""Learning-curve metrics on hand-made curves with known answers."""

import math

import numpy as np
import pytest

from sf_policy import metrics


def test_episode_score_success_and_fraction():
    assert metrics.episode_score([False, False, True, False], "success") == 1.0
    assert metrics.episode_score([False] * 4, "success") == 0.0
    assert metrics.episode_score([True, False, True, True], "fraction") == 0.75
    with pytest.raises(ValueError, match="score"):
        metrics.episode_score([True], "mean")
    with pytest.raises(ValueError, match="step_successes"):
        metrics.episode_score([], "success")


def test_moving_average_is_the_forward_window():
    averages = metrics.moving_average([0, 0, 1, 1, 1], window=2)
    np.testing.assert_allclose(averages, [0.0, 0.5, 1.0, 1.0])
    assert metrics.moving_average([1, 1], window=3).size == 0


def test_converges_at_the_first_sustained_window():
    scores = [0] * 5 + [1] * 20  # M_4 = 0.8, M_5 = 0.9 (exactly tau), later windows 1.0
    steps = [100] * 25
    summary = metrics.summarize(scores, steps)
    assert (summary.convergence_episode, summary.converged) == (5, True)
    assert summary.data_efficiency == 500
    assert summary.data_efficiency_sustained == 1500  # episodes 1..15
    assert summary.jumpstart == 0.0
    assert summary.asymptotic_success == 1.0
    assert summary.area_under_curve == pytest.approx(20 / 25)
    assert summary.budget == 25 and summary.total_real_steps == 2500


def test_never_converging_run_is_censored_at_the_budget():
    scores = [0, 1] * 20  # every window averages 0.5
    steps = list(range(1, 41))
    summary = metrics.summarize(scores, steps)
    assert summary.converged is False
    assert summary.convergence_episode == 40
    assert summary.data_efficiency == sum(steps)
    assert summary.data_efficiency_sustained == sum(steps)
    assert summary.jumpstart == pytest.approx(0.4)


def test_converging_then_dropping_counts_only_the_final_recovery():
    scores = [1] * 15 + [0] * 10 + [1] * 15  # M_1..M_7 >= 0.9, then a dip, sustained again from e = 25
    e_star, converged = metrics.convergence_episode(scores)
    assert (e_star, converged) == (25, True)
    assert metrics.data_efficiency([10] * 40, e_star) == 250
    assert metrics.data_efficiency([10] * 40, e_star, extra_episodes=10) == 350
    assert metrics.data_efficiency([10] * 40, e_star, extra_episodes=100) == 400  # capped at the budget


def test_dropping_at_the_end_never_converges():
    e_star, converged = metrics.convergence_episode([1] * 20 + [0] * 5)
    assert (e_star, converged) == (25, False)


def test_fewer_episodes_than_the_window_cannot_converge():
    assert metrics.convergence_episode([1] * 9) == (9, False)
    assert metrics.convergence_episode([1] * 10) == (1, True)


def test_fraction_scores_and_threshold():
    scores = [0.5] * 3 + [0.95] * 12
    assert metrics.convergence_episode(scores) == (3, True)  # M_2 = 0.86, M_3 = 0.905
    assert metrics.convergence_episode(scores, threshold=0.96) == (15, False)


def test_jumpstart_asymptotic_and_area():
    scores = [1, 0, 1, 0, 1] + [0] * 5 + [1] * 10
    assert metrics.jumpstart(scores) == pytest.approx(0.6)
    assert metrics.asymptotic_success(scores) == 1.0
    assert metrics.area_under_curve(scores) == pytest.approx(13 / 20)
    assert metrics.jumpstart([1, 1]) == 1.0


def test_improvement_factor_reproduces_table_2_ratios():
    # PSM reach, Table 2: Conv. MBPO 34 vs ours 9 -> 3.8; Jump. 0.88 vs 0.05 -> 17.6; ECM active data 13.5
    assert metrics.improvement_factor(9, 34, lower_is_better=True) == pytest.approx(3.78, abs=0.01)
    assert metrics.improvement_factor(0.88, 0.05, lower_is_better=False) == pytest.approx(17.6)
    assert metrics.improvement_factor(1600, 21600, lower_is_better=True) == pytest.approx(13.5)
    assert metrics.improvement_factor(0.5, 0.0, lower_is_better=False) == math.inf
    assert math.isnan(metrics.improvement_factor(0.0, 0.0, lower_is_better=False))
    with pytest.raises(ValueError, match="baseline"):
        metrics.improvement_factor(1.0, -2.0, lower_is_better=True)
    with pytest.raises(ValueError, match="lower_is_better"):
        metrics.improvement_factor(1.0, 2.0, lower_is_better="yes")


def test_bad_inputs_are_refused_with_the_argument_named():
    with pytest.raises(ValueError, match="scores"):
        metrics.convergence_episode([0.5, np.nan])
    with pytest.raises(ValueError, match="scores"):
        metrics.convergence_episode([1.5])
    with pytest.raises(ValueError, match="steps_per_episode"):
        metrics.summarize([1, 1], [10])
    with pytest.raises(ValueError, match="steps_per_episode"):
        metrics.data_efficiency([1.5, 2.0], 1)
    with pytest.raises(ValueError, match="convergence"):
        metrics.data_efficiency([1, 2], 3)
    with pytest.raises(ValueError, match="window"):
        metrics.moving_average([1, 1], window=0)


def test_every_reported_metric_has_a_definition():
    reported = set(metrics.LearningCurveMetrics.__dataclass_fields__) - {
        "budget",
        "converged",
        "total_real_steps",
        "window",
        "threshold",
    }
    assert reported <= set(metrics.DEFINITIONS)
