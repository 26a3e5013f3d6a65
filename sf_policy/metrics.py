"""Learning-curve metrics of the comparison (paper §6.2.1, Table 2; the working definitions are this module's).

Episodes are numbered from 1. A run is a sequence of per-episode scores s_1..s_n (n = the episode
budget) and the real environment steps taken in each episode, n_1..n_n. With window W (default 10)
and threshold tau (default 0.9):

* episode score: 'success' tasks score 1 if any step of the episode succeeded, else 0; 'fraction'
  tasks (ECM active tracking) score the fraction of the episode's steps that succeeded.
* moving average M_e = mean(s_e, ..., s_{e+W-1}), the forward window that starts at episode e, for
  e = 1..n-W+1.
* convergence episode e* = the first e with M_{e'} >= tau for every e' >= e (reached and sustained
  through the last full window). If no such e exists (or n < W) the run is censored: e* = n (the
  budget) and converged = False.
* data efficiency = n_1 + ... + n_{e*}: real environment steps up to and including the convergence
  episode (model rollouts never count); the "sustained" variant sums to episode min(e* + W, n).
  A censored run reports all real steps of the budget.
* jumpstart = mean(s_1..s_5), the mean score of the first 5 episodes (no baseline subtracted).
* asymptotic success = mean(s_{n-W+1}..s_n), the mean score of the last W episodes.
* area under the learning curve = mean(s_1..s_n), the mean score over the budget.
* interval: a 95 % percentile-bootstrap interval of the mean over runs (seeds), 10,000 resamples with a
  fixed generator; two methods *separate* on a metric when their intervals do not overlap.
* improvement factor = baseline / ours for lower-is-better metrics (episodes, steps), ours / baseline
  for higher-is-better ones (jumpstart, success).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

WINDOW = 10
THRESHOLD = 0.9
JUMPSTART_EPISODES = 5
SCORE_KINDS = ("success", "fraction")

# one line per metric, for command-line help and report legends (the module docstring is the full text)
DEFINITIONS = {
    "episode_score": "success tasks: 1 if any step succeeded, else 0; fraction tasks: share of successful steps",
    "convergence_episode": f"first episode e whose forward {WINDOW}-episode mean score, and every later one, "
    f"is >= {THRESHOLD} (censored at the budget if never; see 'converged')",
    "data_efficiency": "real environment steps of episodes 1..e* (model rollouts never count)",
    "data_efficiency_sustained": f"real environment steps of episodes 1..e*+{WINDOW} (capped at the budget)",
    "jumpstart": f"mean score of episodes 1..{JUMPSTART_EPISODES}",
    "asymptotic_success": f"mean score of the last {WINDOW} episodes",
    "area_under_curve": "mean score over all episodes of the budget",
    "improvement_factor": "baseline/ours for lower-is-better metrics, ours/baseline otherwise",
    "interval": "95 % percentile-bootstrap interval of the mean over seeds (10,000 resamples)",
    "separates": "the two methods' 95 % intervals do not overlap",
}
BOOTSTRAP_RESAMPLES = 10_000
CONFIDENCE = 0.95


def bootstrap_interval(
    values, confidence: float = CONFIDENCE, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of `values` (one value per run); a single value gives a
    zero-width interval (nothing is known about the spread: say so next to it)."""
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.size == 0 or not np.all(np.isfinite(array)):
        raise ValueError(f"values: expected a non-empty sequence of finite numbers, got {array.tolist()}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: expected a value in (0, 1), got {confidence}")
    if array.size == 1:
        return float(array[0]), float(array[0])
    rng = np.random.default_rng(seed)
    means = array[rng.integers(0, array.size, size=(_positive_int("resamples", resamples), array.size))].mean(axis=1)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return float(low), float(high)


def separates(first: tuple, second: tuple) -> bool:
    """True when the intervals (low, high) do not overlap."""
    return bool(first[1] < second[0] or second[1] < first[0])


def _scores(name: str, scores) -> np.ndarray:
    array = np.asarray(scores, dtype=float)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D sequence of episode scores, got shape {array.shape}")
    if not np.all(np.isfinite(array)) or array.min() < 0.0 or array.max() > 1.0:
        raise ValueError(f"{name}: expected finite scores in [0, 1], got min {array.min()} max {array.max()}")
    return array


def _positive_int(name: str, value) -> int:
    if not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def episode_score(step_successes, score: str = "success") -> float:
    """Score of one episode from its per-step success flags: 'success' -> 1.0 if any step succeeded
    else 0.0; 'fraction' -> the fraction of steps that succeeded."""
    if score not in SCORE_KINDS:
        raise ValueError(f"score: expected one of {SCORE_KINDS}, got {score!r}")
    flags = np.asarray(step_successes)
    if flags.ndim != 1 or flags.size == 0:
        raise ValueError(
            f"step_successes: expected a non-empty 1-D sequence of per-step flags, got shape {flags.shape}"
        )
    if flags.dtype != bool and not np.all(np.isin(flags, (0, 1))):
        raise ValueError("step_successes: expected booleans (or 0/1)")
    flags = flags.astype(bool)
    return float(flags.any()) if score == "success" else float(flags.mean())


def moving_average(scores, window: int = WINDOW) -> np.ndarray:
    """M_e = mean(s_e..s_{e+W-1}) for e = 1..n-W+1 (index 0 holds M_1); empty if n < W."""
    values = _scores("scores", scores)
    window = _positive_int("window", window)
    if values.size < window:
        return np.zeros(0)
    return np.convolve(values, np.ones(window) / window, mode="valid")


def convergence_episode(scores, window: int = WINDOW, threshold: float = THRESHOLD) -> tuple[int, bool]:
    """(e*, converged): e* = first episode e (1-based) with M_{e'} >= threshold for all e' >= e;
    censored at the budget n with converged = False when there is none."""
    values = _scores("scores", scores)
    if not 0.0 < threshold <= 1.0:
        raise ValueError(f"threshold: expected a value in (0, 1], got {threshold}")
    averages = moving_average(values, window)
    # a tiny tolerance so that e.g. nine successes in ten (0.9 in floating point) count as >= 0.9
    below = np.flatnonzero(averages < threshold - 1e-12)
    if averages.size == 0:
        return int(values.size), False
    first_sustained = 0 if below.size == 0 else int(below[-1]) + 1
    if first_sustained >= averages.size:
        return int(values.size), False
    return first_sustained + 1, True


def data_efficiency(steps_per_episode, convergence: int, extra_episodes: int = 0) -> int:
    """Real environment steps of episodes 1..min(convergence + extra_episodes, n)."""
    steps = np.asarray(steps_per_episode)
    if steps.ndim != 1 or steps.size == 0 or not np.issubdtype(steps.dtype, np.integer) or steps.min() < 0:
        raise ValueError("steps_per_episode: expected a non-empty 1-D sequence of non-negative integer step counts")
    convergence = _positive_int("convergence", convergence)
    if convergence > steps.size:
        raise ValueError(f"convergence: episode {convergence} is beyond the {steps.size} episodes given")
    if not isinstance(extra_episodes, (int, np.integer)) or extra_episodes < 0:
        raise ValueError(f"extra_episodes: expected a non-negative integer, got {extra_episodes!r}")
    return int(steps[: min(convergence + extra_episodes, steps.size)].sum())


def jumpstart(scores, episodes: int = JUMPSTART_EPISODES) -> float:
    """Mean score of episodes 1..`episodes` (all of them if fewer were run)."""
    values = _scores("scores", scores)
    return float(values[: _positive_int("episodes", episodes)].mean())


def asymptotic_success(scores, window: int = WINDOW) -> float:
    """Mean score of the last `window` episodes (all of them if fewer were run)."""
    values = _scores("scores", scores)
    return float(values[-_positive_int("window", window) :].mean())


def area_under_curve(scores) -> float:
    """Mean score over the whole budget (the learning curve's area divided by its length)."""
    return float(_scores("scores", scores).mean())


@dataclass(frozen=True)
class LearningCurveMetrics:
    budget: int  # episodes run (n)
    convergence_episode: int  # e* (the budget when censored)
    converged: bool
    data_efficiency: int  # real steps of episodes 1..e*
    data_efficiency_sustained: int  # real steps of episodes 1..min(e* + W, n)
    jumpstart: float
    asymptotic_success: float
    area_under_curve: float
    total_real_steps: int
    window: int = WINDOW
    threshold: float = THRESHOLD

    def to_dict(self) -> dict:
        return asdict(self)


def summarize(
    scores,
    steps_per_episode,
    window: int = WINDOW,
    threshold: float = THRESHOLD,
    jumpstart_episodes: int = JUMPSTART_EPISODES,
) -> LearningCurveMetrics:
    """All metrics of one run (scores and real steps per episode, one entry per episode of the budget)."""
    values = _scores("scores", scores)
    steps = np.asarray(steps_per_episode)
    if steps.shape != values.shape:
        raise ValueError(f"steps_per_episode: expected one count per episode ({values.size}), got shape {steps.shape}")
    e_star, converged = convergence_episode(values, window, threshold)
    return LearningCurveMetrics(
        budget=int(values.size),
        convergence_episode=e_star,
        converged=converged,
        data_efficiency=data_efficiency(steps, e_star),
        data_efficiency_sustained=data_efficiency(steps, e_star, window),
        jumpstart=jumpstart(values, jumpstart_episodes),
        asymptotic_success=asymptotic_success(values, window),
        area_under_curve=area_under_curve(values),
        total_real_steps=int(steps.sum()),
        window=int(window),
        threshold=float(threshold),
    )


def improvement_factor(ours: float, baseline: float, lower_is_better: bool) -> float:
    """How many times better `ours` is than `baseline`: baseline / ours when lower is better
    (episodes, steps), ours / baseline otherwise (jumpstart, success). inf when the divisor is 0 and
    the other value is not; nan when both are 0."""
    if not isinstance(lower_is_better, (bool, np.bool_)):
        raise ValueError(f"lower_is_better: expected a bool, got {lower_is_better!r}")
    for name, value in (("ours", ours), ("baseline", baseline)):
        if not np.isfinite(value) or value < 0:
            raise ValueError(f"{name}: expected a finite non-negative metric value, got {value}")
    numerator, denominator = (baseline, ours) if lower_is_better else (ours, baseline)
    if denominator == 0:
        return float("nan") if numerator == 0 else float("inf")
    return float(numerator) / float(denominator)
