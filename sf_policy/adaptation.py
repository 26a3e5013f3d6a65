"""Reward adaptation on the surgical task: regress w_Surg on (φ(s, a), r) (eq. 9), and attention.

* `ridge_regression`: the batch answer, w = argmin Σ (r − xᵀw)² + λ‖w − w₀‖².
* `RecursiveLeastSquares`: the same answer online, one sample at a time (eq. 9 updated online),
  for B independent regressions at once (one per module). With forgetting factor 1 and
  P₀ = I/λ, w₀ as prior, it reproduces `ridge_regression` exactly (up to rounding); a forgetting
  factor < 1 discounts old samples geometrically, for a reward that drifts.
* `ModuleAttention`: softmax weights α over modules, learned online from the task's returns.
  Each module's value Q_k(s_t, a_t) is compared with the observed discounted return G_t
  (bootstrapped at a truncated episode's last state); the logits descend the mixture-of-experts
  loss L = Σ_k α_k e_k with e_k = mean_t (Q_k − G_t)² / scale², whose gradient is
  ∂L/∂ℓ_k = α_k (e_k − Σ_j α_j e_j). Modules whose value predicts the task's returns best gain
  weight (each module is judged on its own, so two wrong modules cannot cancel). This is the
  project's simple reading of the paper's "learned attention mechanism" (its form is not given).
"""

from __future__ import annotations

import numpy as np


def _finite(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values, got {array}")
    return array


def ridge_regression(features, rewards, l2: float = 1.0, prior=None) -> np.ndarray:
    """argmin_w Σ_i (r_i − x_iᵀw)² + l2 ‖w − prior‖².  features (N, D), rewards (N,) → (D,)."""
    x = _finite("features", features)
    r = _finite("rewards", rewards).reshape(-1)
    if x.ndim != 2 or x.shape[0] != r.shape[0]:
        raise ValueError(f"features {x.shape} and rewards {r.shape}: expected (N, D) and (N,)")
    if l2 < 0:
        raise ValueError(f"l2: expected a non-negative number, got {l2}")
    dim = x.shape[1]
    w0 = np.zeros(dim) if prior is None else _finite("prior", prior).reshape(dim)
    gram = x.T @ x + l2 * np.eye(dim)
    return np.linalg.solve(gram, x.T @ r + l2 * w0)


class RecursiveLeastSquares:
    """B independent RLS regressions of dimension D, updated together.

    State: w (B, D), P (B, D, D) (the inverse of the regularised, discounted Gram matrix).
    Update for a sample x (B, D), r (B,) — one scalar reward regressed separately per problem:
        k = P x / (λ + xᵀ P x);  w ← w + k (r − xᵀ w);  P ← (P − k xᵀ P) / λ.
    """

    def __init__(self, dim: int, count: int = 1, l2: float = 1.0, forgetting: float = 1.0, prior=None):
        if dim <= 0 or count <= 0:
            raise ValueError(f"RecursiveLeastSquares: expected positive dim and count, got {dim}, {count}")
        if not l2 > 0:
            raise ValueError(f"RecursiveLeastSquares.l2: expected a positive prior strength, got {l2}")
        if not 0 < forgetting <= 1:
            raise ValueError(f"RecursiveLeastSquares.forgetting: expected a value in (0, 1], got {forgetting}")
        self.dim, self.count, self.l2, self.forgetting = int(dim), int(count), float(l2), float(forgetting)
        w0 = np.zeros((count, dim)) if prior is None else _finite("prior", prior).reshape(count, dim)
        self.weights = w0.copy()
        self.covariance = np.tile(np.eye(dim) / l2, (count, 1, 1))
        self.samples = 0

    def update(self, features, rewards) -> np.ndarray:
        """One sample per problem: features (B, D) or (D,) when B = 1, rewards (B,) or scalar.

        Returns the prediction errors before the update. Invalid input leaves the state unchanged.
        """
        x = _finite("features", features).reshape(self.count, self.dim)
        r = _finite("rewards", rewards).reshape(-1)
        if r.shape[0] == 1 and self.count > 1:
            r = np.repeat(r, self.count)
        if r.shape[0] != self.count:
            raise ValueError(f"rewards: expected {self.count} values (one per problem), got {r.shape[0]}")
        px = np.einsum("bij,bj->bi", self.covariance, x)
        gain = px / (self.forgetting + np.einsum("bi,bi->b", x, px))[:, None]
        error = r - np.einsum("bi,bi->b", x, self.weights)
        self.weights = self.weights + gain * error[:, None]
        covariance = (self.covariance - np.einsum("bi,bj->bij", gain, px)) / self.forgetting
        self.covariance = 0.5 * (covariance + np.transpose(covariance, (0, 2, 1)))  # keep it symmetric
        self.samples += 1
        return error

    def state_dict(self) -> dict:
        return {"weights": self.weights.copy(), "covariance": self.covariance.copy(), "samples": self.samples}


class ModuleAttention:
    """Softmax attention α over K modules, trained on episode returns (see the module docstring)."""

    def __init__(self, count: int, learning_rate: float = 0.05, gamma: float = 0.99, max_step: float = 1.0):
        if count <= 0:
            raise ValueError(f"ModuleAttention.count: expected a positive number, got {count}")
        if not learning_rate >= 0:
            raise ValueError(f"ModuleAttention.learning_rate: expected >= 0, got {learning_rate}")
        self.count, self.learning_rate, self.gamma, self.max_step = (
            int(count),
            float(learning_rate),
            float(gamma),
            float(max_step),
        )
        self.logits = np.zeros(count)

    @property
    def weights(self) -> np.ndarray:
        z = self.logits - self.logits.max()
        e = np.exp(z)
        return e / e.sum()

    def returns(self, rewards, bootstrap: float = 0.0) -> np.ndarray:
        rewards = _finite("rewards", rewards).reshape(-1)
        out = np.empty_like(rewards)
        running = float(bootstrap)
        for t in range(len(rewards) - 1, -1, -1):
            running = rewards[t] + self.gamma * running
            out[t] = running
        return out

    def update(self, module_values, rewards, bootstrap_values=None) -> float:
        """One gradient step on the logits from one episode.

        module_values (T, K): Q_k(s_t, a_t) for the executed actions; rewards (T,);
        bootstrap_values (K,) or None: Q_k at the state after the last step when the episode was
        truncated (None when it terminated). Returns the attention-weighted normalised squared return error before the step.
        """
        q = _finite("module_values", module_values).reshape(-1, self.count)
        rewards = _finite("rewards", rewards).reshape(-1)
        if q.shape[0] != rewards.shape[0]:
            raise ValueError(f"module_values has {q.shape[0]} steps but rewards has {rewards.shape[0]}")
        if q.shape[0] == 0:
            return 0.0
        alpha = self.weights
        if bootstrap_values is None:
            bootstrap = np.zeros(self.count)
        else:
            bootstrap = _finite("bootstrap_values", bootstrap_values).reshape(self.count)
        # Per-module returns: each module bootstraps with its own value at the last state.
        target = np.stack([self.returns(rewards, b) for b in bootstrap], axis=1)  # (T, K)
        # Normalise by the return scale so the step size does not depend on the reward units.
        scale = max(float(np.mean(np.abs(target))), 1e-8)
        errors = np.mean((q - target) ** 2, axis=0) / scale**2  # e_k
        grad = alpha * (errors - alpha @ errors)
        self.logits = self.logits - np.clip(self.learning_rate * grad, -self.max_step, self.max_step)
        return float(alpha @ errors)
