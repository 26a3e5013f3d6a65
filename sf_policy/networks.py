"""Skill modules: cumulant networks φ_k and successor-feature networks ψ_k, stacked into one bank.

Every module k has
  φ_k(s, a) ∈ R^d  an encoder–decoder MLP with two hidden layers of 256 (Table 3),
  ψ_k(s, a) ∈ R^d  an MLP with three hidden layers of 256 (Table 3),
  w_k ∈ R^d        its ADL reward weights (r ≈ φ_kᵀ w_k),
on inputs (s, a) in the shared space Z. The project uses vector SFs (DESIGN.md), so module k's
value is Q_k(s, a) = ψ_k(s, a)ᵀ w.

`ModuleBank` stores the K modules' weights stacked along a leading module axis, so one batched
matmul evaluates all modules at once (no Python loop over modules). That is what makes GPI
(eq. 10) cheap, and it also trains all modules in one optimiser step (Adam is element-wise, so
stacked training is the same as K independent trainings with their own data).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ModuleShape:
    """Dimensions of every module in a bank (all modules share them)."""

    state_dim: int
    action_dim: int
    feature_dim: int = 16  # d; not given by the paper [sugg]
    phi_hidden: tuple = (256, 256)  # Table 3
    psi_hidden: tuple = (256, 256, 256)  # Table 3

    def __post_init__(self):
        for name in ("state_dim", "action_dim", "feature_dim"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise ValueError(f"ModuleShape.{name}: expected a positive integer, got {value!r}")
        for name in ("phi_hidden", "psi_hidden"):
            value = tuple(getattr(self, name))
            if not value or any(int(h) <= 0 for h in value):
                raise ValueError(f"ModuleShape.{name}: expected positive layer sizes, got {value!r}")
            object.__setattr__(self, name, tuple(int(h) for h in value))

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "ModuleShape":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})


class StackedMLP(nn.Module):
    """K independent MLPs with identical layer sizes, evaluated together.

    Weights are (K, in, out), biases (K, 1, out). `forward(x)` takes x of shape (K, M, in), or
    (M, in) shared by all K members (broadcast without copying), and returns (K, M, out).
    Hidden activations are ReLU; the last layer is linear.
    """

    def __init__(self, count: int, in_dim: int, hidden: tuple, out_dim: int, generator=None):
        super().__init__()
        if count <= 0:
            raise ValueError(f"StackedMLP.count: expected a positive number of modules, got {count}")
        sizes = [in_dim, *hidden, out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            # Same scheme as torch.nn.Linear's default initialisation, drawn per member.
            bound = 1.0 / math.sqrt(fan_in)
            weight = (torch.rand(count, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            bias = (torch.rand(count, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))

    @property
    def count(self) -> int:
        return self.weights[0].shape[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            # (M, in) @ (K, in, out) broadcasts to (K, M, out); (K, M, in) uses bmm.
            x = torch.baddbmm(bias, x, weight) if x.dim() == 3 else torch.matmul(x, weight) + bias
            if i < last:
                x = torch.relu(x)
        return x

    def member(self, k: int) -> nn.Sequential:
        """Member k as an ordinary `nn.Sequential` of `nn.Linear` (a copy, for checks and export)."""
        layers = []
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            linear = nn.Linear(weight.shape[1], weight.shape[2])
            with torch.no_grad():
                linear.weight.copy_(weight[k].T)
                linear.bias.copy_(bias[k, 0])
            layers.append(linear)
            if i < last:
                layers.append(nn.ReLU())
        return nn.Sequential(*layers)


class ModuleBank(nn.Module):
    """K skill modules (φ_k, ψ_k, w_k) with stacked weights.

    Shapes: states (…, ds), actions (…, da) in Z. `features(s, a)` with s, a of shape (K, M, ·)
    (each module its own inputs, as in training) or (M, ·) (the same inputs for every module, as
    at decision time) returns φ and ψ of shape (K, M, d).
    """

    def __init__(self, shape: ModuleShape, names, seed: int = 0):
        super().__init__()
        names = [str(n) for n in names]
        if not names:
            raise ValueError("ModuleBank.names: expected at least one module name")
        if len(set(names)) != len(names):
            raise ValueError(f"ModuleBank.names: module names must be unique, got {names}")
        self.shape = shape
        self.names = names
        generator = torch.Generator().manual_seed(int(seed))
        in_dim = shape.state_dim + shape.action_dim
        count = len(names)
        self.phi_net = StackedMLP(count, in_dim, shape.phi_hidden, shape.feature_dim, generator)
        self.psi_net = StackedMLP(count, in_dim, shape.psi_hidden, shape.feature_dim, generator)
        # w_k initialised small, as in SFQL (U(-0.01, 0.01)).
        self.reward_weights = nn.Parameter((torch.rand(count, shape.feature_dim, generator=generator) * 2 - 1) * 0.01)

    @property
    def count(self) -> int:
        return len(self.names)

    def _inputs(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        if states.shape[-1] != self.shape.state_dim:
            raise ValueError(f"states: expected last dimension {self.shape.state_dim}, got shape {tuple(states.shape)}")
        if actions.shape[-1] != self.shape.action_dim:
            raise ValueError(f"actions: expected last dimension {self.shape.action_dim}, got shape {tuple(actions.shape)}")
        if states.shape[:-1] != actions.shape[:-1]:
            raise ValueError(f"states {tuple(states.shape)} and actions {tuple(actions.shape)} disagree in batch shape")
        if states.dim() == 3 and states.shape[0] != self.count:
            raise ValueError(f"states: a leading module axis must have {self.count} entries, got {states.shape[0]}")
        return torch.cat([states, actions], dim=-1)

    def phi(self, states, actions) -> torch.Tensor:
        return self.phi_net(self._inputs(states, actions))

    def psi(self, states, actions) -> torch.Tensor:
        return self.psi_net(self._inputs(states, actions))

    def features(self, states, actions):
        x = self._inputs(states, actions)
        return self.phi_net(x), self.psi_net(x)

    def psi_candidates(self, states: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """ψ for B states × N candidate actions under every module: (K, B, N, d).

        states (B, ds), candidates (B, N, da) or (N, da) shared by all states.
        """
        if states.dim() != 2:
            raise ValueError(f"states: expected (B, ds), got shape {tuple(states.shape)}")
        batch = states.shape[0]
        if candidates.dim() == 2:
            candidates = candidates.unsqueeze(0).expand(batch, -1, -1)
        if candidates.dim() != 3 or candidates.shape[0] != batch:
            raise ValueError(f"candidates: expected (B={batch}, N, da) or (N, da), got shape {tuple(candidates.shape)}")
        n = candidates.shape[1]
        flat_states = states.unsqueeze(1).expand(-1, n, -1).reshape(batch * n, -1)
        psi = self.psi(flat_states, candidates.reshape(batch * n, -1))
        return psi.reshape(self.count, batch, n, -1)

    def select(self, indices) -> "ModuleBank":
        """A new bank with the modules at `indices` (copies of their weights)."""
        indices = [int(i) for i in indices]
        for i in indices:
            if not 0 <= i < self.count:
                raise ValueError(f"indices: module index {i} outside 0..{self.count - 1}")
        bank = ModuleBank(self.shape, [self.names[i] for i in indices])
        with torch.no_grad():
            for name, param in bank.named_parameters():
                param.copy_(dict(self.named_parameters())[name][indices])
        return bank

    def parameter_bytes(self) -> int:
        return sum(p.numel() * p.element_size() for p in self.parameters())
