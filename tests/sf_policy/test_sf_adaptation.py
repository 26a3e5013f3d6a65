"""Reward regression (eq. 9): ridge and RLS recover w for a reward linear in φ; attention learns."""

import numpy as np
import pytest

from sf_policy.adaptation import ModuleAttention, RecursiveLeastSquares, ridge_regression


def _linear_problem(seed=0, n=400, d=6):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n, d))
    w_true = rng.normal(size=d)
    return features, features @ w_true, w_true


def test_ridge_recovers_the_weights_of_an_exactly_linear_reward():
    features, rewards, w_true = _linear_problem()
    np.testing.assert_allclose(ridge_regression(features, rewards, l2=1e-9), w_true, atol=1e-8)
    # With a prior equal to the truth, any l2 still gives the truth.
    np.testing.assert_allclose(ridge_regression(features, rewards, l2=50.0, prior=w_true), w_true, atol=1e-10)
    # A strong l2 around zero shrinks the answer.
    assert np.linalg.norm(ridge_regression(features, rewards, l2=1e4)) < 0.5 * np.linalg.norm(w_true)


def test_rls_converges_to_the_batch_ridge_answer():
    features, rewards, w_true = _linear_problem(seed=1, n=300)
    rewards = rewards + np.random.default_rng(2).normal(scale=0.1, size=rewards.shape)  # not exactly linear
    prior = np.full(features.shape[1], 0.3)
    rls = RecursiveLeastSquares(features.shape[1], l2=2.0, prior=prior)
    for x, r in zip(features, rewards):
        rls.update(x, r)
    batch = ridge_regression(features, rewards, l2=2.0, prior=prior)
    np.testing.assert_allclose(rls.weights[0], batch, atol=1e-9)
    assert np.linalg.norm(batch - w_true) < 0.05
    # and it already matched after a prefix of the data
    rls_prefix = RecursiveLeastSquares(features.shape[1], l2=2.0, prior=prior)
    for x, r in zip(features[:20], rewards[:20]):
        rls_prefix.update(x, r)
    np.testing.assert_allclose(
        rls_prefix.weights[0], ridge_regression(features[:20], rewards[:20], 2.0, prior), atol=1e-9
    )


def test_rls_runs_several_problems_at_once():
    rng = np.random.default_rng(3)
    w_true = rng.normal(size=(3, 4))
    rls = RecursiveLeastSquares(4, count=3, l2=1e-6)
    for _ in range(50):
        x = rng.normal(size=(3, 4))
        rls.update(x, np.einsum("kd,kd->k", x, w_true))
    np.testing.assert_allclose(rls.weights, w_true, atol=1e-5)


def test_forgetting_tracks_a_changed_reward():
    rng = np.random.default_rng(4)
    w_old, w_new = np.array([1.0, -1.0]), np.array([-2.0, 0.5])
    plain = RecursiveLeastSquares(2, l2=1.0)
    forgetful = RecursiveLeastSquares(2, l2=1.0, forgetting=0.9)
    for t in range(400):
        x = rng.normal(size=2)
        w = w_old if t < 200 else w_new
        plain.update(x, x @ w)
        forgetful.update(x, x @ w)
    assert np.linalg.norm(forgetful.weights[0] - w_new) < 1e-3
    assert np.linalg.norm(plain.weights[0] - w_new) > 0.5


def test_rls_refuses_bad_input_and_keeps_its_state():
    rls = RecursiveLeastSquares(3, l2=1.0)
    rls.update([1.0, 0.0, 0.0], 1.0)
    before = rls.state_dict()
    with pytest.raises(ValueError, match="features"):
        rls.update([np.nan, 0.0, 0.0], 1.0)
    with pytest.raises(ValueError, match="rewards"):
        rls.update([1.0, 0.0, 0.0], np.inf)
    after = rls.state_dict()
    np.testing.assert_array_equal(before["weights"], after["weights"])
    np.testing.assert_array_equal(before["covariance"], after["covariance"])
    assert before["samples"] == after["samples"] == 1
    with pytest.raises(ValueError, match="forgetting"):
        RecursiveLeastSquares(3, forgetting=1.5)


def test_attention_moves_to_the_module_whose_value_predicts_the_returns():
    gamma = 0.9
    attention = ModuleAttention(3, learning_rate=2.0, gamma=gamma)
    rewards = -np.ones(30)
    returns = attention.returns(rewards)
    np.testing.assert_allclose(returns[-1], -1.0)
    np.testing.assert_allclose(returns[0], -(1 - gamma**30) / (1 - gamma))
    values = np.stack([returns * 0.2, returns, returns * 3.0], axis=1)  # module 1 is right
    errors = [attention.update(values, rewards) for _ in range(200)]
    assert errors[-1] < errors[0]
    assert np.argmax(attention.weights) == 1
    np.testing.assert_allclose(attention.weights.sum(), 1.0)
    with pytest.raises(ValueError, match="steps"):
        attention.update(values[:5], rewards)
