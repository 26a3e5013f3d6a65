"""Generalized policy improvement with sampled actions (eq. 10).

π(s) = argmax_{a ∈ candidates} max_k ψ_k(s, a)ᵀ w_k.

Candidates are drawn in the *robot* action space (uniform over the TaskSpec bound, plus Gaussian
samples around the previous action, plus the previous action itself and zero), then mapped into Z
with the representation's `action_to_z`. So the chosen action is always one of the candidates and
is within the bound by construction; g (`z_to_action`) is not needed at decision time.

All K modules score all N candidates in one batched pass (`ModuleBank.psi_candidates`).
Activations (Section 7.1): a_k = |Q_k(s, a*)| / Σ_j |Q_j(s, a*)| at the chosen action a* [sugg].

Composition rules: 'max' is eq. 10 (max over modules); 'attention' scores each candidate by
Σ_k α_k Q_k(s, a) with the learned attention weights α (see `adaptation.ModuleAttention`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

COMPOSITIONS = ("max", "attention")
PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class GPIConfig:
    candidates: int = 256  # N
    local_fraction: float = 0.25  # share of candidates drawn around the previous action
    local_std: float = 0.2  # std of those samples, as a fraction of the half-range of the bound
    composition: str = "max"
    # 'bfloat16' runs the decision pass on a bfloat16 copy of ψ (≈0.4 % relative error in ψ; 2–7×
    # faster on CPUs with AMX/AVX512-BF16); training and regression stay float32.
    precision: str = "float32"

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise ValueError(f"GPIConfig.precision: expected one of {PRECISIONS}, got {self.precision!r}")
        if self.candidates < 2:
            raise ValueError(f"GPIConfig.candidates: expected at least 2, got {self.candidates}")
        if not 0 <= self.local_fraction <= 1:
            raise ValueError(f"GPIConfig.local_fraction: expected a value in [0, 1], got {self.local_fraction}")
        if not self.local_std > 0:
            raise ValueError(f"GPIConfig.local_std: expected a positive number, got {self.local_std}")
        if self.composition not in COMPOSITIONS:
            raise ValueError(f"GPIConfig.composition: expected one of {COMPOSITIONS}, got {self.composition!r}")


@dataclass
class GPIDecision:
    index: int  # chosen candidate
    module: int  # module whose value was the max at the chosen candidate
    values: np.ndarray  # (K, N) module values Q_k(s, a_n)
    activations: np.ndarray  # (K,) normalised |Q_k| at the chosen candidate


def sample_candidates(rng: np.random.Generator, low, high, count: int, previous=None,
                      local_fraction: float = 0.25, local_std: float = 0.2) -> np.ndarray:
    """(count, da) robot actions within [low, high]: zero, the previous action, local and uniform samples."""
    low = np.asarray(low, dtype=float)
    high = np.asarray(high, dtype=float)
    if low.shape != high.shape or np.any(high < low):
        raise ValueError(f"low/high: expected equal shapes with high >= low, got {low} and {high}")
    fixed = [np.clip(np.zeros_like(low), low, high)]
    local = 0
    if previous is not None:
        previous = np.clip(np.asarray(previous, dtype=float).reshape(low.shape), low, high)
        fixed.append(previous)
        local = int(round(local_fraction * count))
    uniform = max(count - len(fixed) - local, 0)
    local = count - len(fixed) - uniform
    parts = [np.array(fixed)[:count]]
    if local > 0:
        half_range = 0.5 * (high - low)
        parts.append(np.clip(previous + rng.normal(size=(local, low.size)) * local_std * half_range, low, high))
    if uniform > 0:
        parts.append(rng.uniform(low, high, size=(uniform, low.size)))
    return np.concatenate(parts, axis=0)


def module_values(bank, states: torch.Tensor, candidates: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Q_k(s_b, a_bn) = ψ_k(s_b, a_bn)ᵀ w_k for every module: (K, B, N). weights (K, d)."""
    dtype = bank.reward_weights.dtype  # the bank's precision (float32, or a bfloat16 decision copy)
    psi = bank.psi_candidates(states.to(dtype), candidates.to(dtype)).float()
    return torch.einsum("kbnd,kd->kbn", psi, weights.float())


def compose(values: torch.Tensor, composition: str = "max", attention=None) -> torch.Tensor:
    """Scores (B, N) from module values (K, B, N)."""
    if composition == "max":
        return values.max(dim=0).values
    if composition == "attention":
        if attention is None:
            raise ValueError("compose: composition 'attention' needs attention weights")
        alpha = torch.as_tensor(attention, dtype=values.dtype).reshape(-1, 1, 1)
        return (alpha * values).sum(dim=0)
    raise ValueError(f"composition: expected one of {COMPOSITIONS}, got {composition!r}")


def activations_at(values_at_choice: np.ndarray) -> np.ndarray:
    """a_k = |Q_k| / Σ_j |Q_j| (uniform when every Q_k is 0)."""
    magnitude = np.abs(np.asarray(values_at_choice, dtype=float))
    total = magnitude.sum()
    return magnitude / total if total > 0 else np.full(magnitude.shape, 1.0 / magnitude.size)


@torch.inference_mode()
def gpi_select(bank, state_z, candidates_z, weights, composition: str = "max", attention=None) -> GPIDecision:
    """Eq. 10 for one state: state_z (ds,), candidates_z (N, da), weights (K, d)."""
    state = torch.as_tensor(np.asarray(state_z, dtype=np.float32)).reshape(1, -1)
    candidates = torch.as_tensor(np.asarray(candidates_z, dtype=np.float32))
    w = torch.as_tensor(np.asarray(weights, dtype=np.float32))
    if w.shape != (bank.count, bank.shape.feature_dim):
        raise ValueError(f"weights: expected shape ({bank.count}, {bank.shape.feature_dim}), got {tuple(w.shape)}")
    values = module_values(bank, state, candidates, w)  # (K, 1, N)
    scores = compose(values, composition, attention)[0]
    index = int(torch.argmax(scores))
    at_choice = values[:, 0, index].numpy().astype(float)
    return GPIDecision(index=index, module=int(np.argmax(at_choice)), values=values[:, 0, :].numpy().copy(),
                       activations=activations_at(at_choice))


@torch.inference_mode()
def gpi_actions(bank, states_z: torch.Tensor, candidates_z: torch.Tensor, weights: torch.Tensor,
                composition: str = "max", attention=None) -> torch.Tensor:
    """Batched eq. 10: states (B, ds), candidates (B, N, da) → chosen candidates (B, da)."""
    scores = compose(module_values(bank, states_z, candidates_z, weights), composition, attention)
    index = torch.argmax(scores, dim=1)
    if candidates_z.dim() == 2:
        return candidates_z[index]
    return candidates_z[torch.arange(candidates_z.shape[0]), index]
