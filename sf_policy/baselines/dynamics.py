"""Probabilistic dynamics ensemble (PETS/MBPO style): each member maps normalised (s, a) to a diagonal
Gaussian over (s' - s, r); trained by Gaussian NLL with soft log-variance bounds, a holdout split,
early stopping on holdout MSE, per-member best snapshots, and an elite set for rollouts."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .config import DynamicsConfig


class EnsembleLinear(nn.Module):
    """E independent linear layers applied to an (E, B, in) batch in one batched matmul."""

    def __init__(self, members: int, in_dim: int, out_dim: int, generator: torch.Generator):
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(members, in_dim, out_dim).uniform_(-bound, bound, generator=generator))
        self.bias = nn.Parameter(torch.zeros(members, 1, out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class GaussianEnsemble(nn.Module):
    def __init__(self, in_dim: int, out_dim: int, config: DynamicsConfig, generator: torch.Generator):
        super().__init__()
        sizes = [in_dim] + [config.hidden] * config.layers + [2 * out_dim]
        self.layers = nn.ModuleList(
            EnsembleLinear(config.ensemble_size, a, b, generator) for a, b in zip(sizes[:-1], sizes[1:])
        )
        self.max_logvar = nn.Parameter(torch.full((out_dim,), 0.5))
        self.min_logvar = nn.Parameter(torch.full((out_dim,), -10.0))
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for layer in self.layers[:-1]:
            x = F.silu(layer(x))
        mean, logvar = self.layers[-1](x).split(self.out_dim, dim=-1)
        logvar = self.max_logvar - F.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + F.softplus(logvar - self.min_logvar)
        return mean, logvar


class DynamicsModel:
    """Learned model of (s, a) -> (s', r) in the learning space; `sample_step` draws from a random elite."""

    def __init__(self, state_dim: int, action_dim: int, config: DynamicsConfig, generator: torch.Generator):
        self.config = config
        self.state_dim, self.action_dim = state_dim, action_dim
        self.generator = generator
        self.network = GaussianEnsemble(state_dim + action_dim, state_dim + 1, config, generator)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=config.lr)
        self.input_mean = torch.zeros(state_dim + action_dim)
        self.input_std = torch.ones(state_dim + action_dim)
        self.elites = np.arange(config.elites)
        self.trainings = 0

    @property
    def trained(self) -> bool:
        return self.trainings > 0

    def _inputs(self, states, actions) -> torch.Tensor:
        x = torch.cat([torch.as_tensor(states, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)], -1)
        return (x - self.input_mean) / self.input_std

    @staticmethod
    def _targets(states, rewards, next_states) -> torch.Tensor:
        states = torch.as_tensor(states, dtype=torch.float32)
        return torch.cat(
            [
                torch.as_tensor(next_states, dtype=torch.float32) - states,
                torch.as_tensor(rewards, dtype=torch.float32).reshape(-1, 1),
            ],
            -1,
        )

    def _loss(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        mean, logvar = self.network(x)
        nll = ((mean - y).pow(2) * torch.exp(-logvar) + logvar).mean(dim=(1, 2)).sum()
        bounds = 0.01 * (self.network.max_logvar.sum() - self.network.min_logvar.sum())
        decay = sum(
            wd * 0.5 * layer.weight.pow(2).sum() for wd, layer in zip(self.config.weight_decays, self.network.layers)
        )
        return nll + bounds + decay

    def gaussian_nll(self, states, actions, rewards, next_states) -> float:
        """Mean per-dimension Gaussian negative log-likelihood over members (nats, with the 2π term)."""
        with torch.no_grad():
            mean, logvar = self.network(
                self._inputs(states, actions).unsqueeze(0).expand(self.config.ensemble_size, -1, -1)
            )
            y = self._targets(states, rewards, next_states)
            nll = 0.5 * ((mean - y).pow(2) * torch.exp(-logvar) + logvar + math.log(2 * math.pi))
        return float(nll.mean())

    def holdout_mse(self, states, actions, rewards, next_states) -> np.ndarray:
        """Mean squared error of each member's mean prediction of (s' - s, r)."""
        with torch.no_grad():
            x = self._inputs(states, actions).unsqueeze(0).expand(self.config.ensemble_size, -1, -1)
            mean, _ = self.network(x)
            return (mean - self._targets(states, rewards, next_states)).pow(2).mean(dim=(1, 2)).numpy()

    def train(self, states, actions, rewards, next_states, rng: np.random.Generator) -> dict:
        """Fit on the given transitions (refits the input normaliser); returns training statistics."""
        states = np.asarray(states, np.float32)
        n = states.shape[0]
        if n < 2:
            raise ValueError(f"DynamicsModel.train: expected at least 2 transitions, got {n}")
        data = [
            states,
            np.asarray(actions, np.float32),
            np.asarray(rewards, np.float32),
            np.asarray(next_states, np.float32),
        ]
        order = rng.permutation(n)
        if self.config.max_samples is not None and n > self.config.max_samples:
            order, n = order[: self.config.max_samples], self.config.max_samples
        n_hold = int(min(max(1, round(n * self.config.holdout_ratio)), self.config.max_holdout, n - 1))
        hold = [d[order[:n_hold]] for d in data]
        train = [d[order[n_hold:]] for d in data]
        x_all = np.concatenate([train[0], train[1]], axis=1)
        self.input_mean = torch.from_numpy(x_all.mean(0))
        self.input_std = torch.from_numpy(np.maximum(x_all.std(0), 1e-6))

        x_train = self._inputs(train[0], train[1])
        y_train = self._targets(train[0], train[2], train[3])
        members, n_train, batch = self.config.ensemble_size, x_train.shape[0], self.config.batch_size
        best = self.holdout_mse(*hold)
        snapshot = [p.detach().clone() for p in self.network.parameters()]
        epochs_since_improvement, losses, epoch = 0, [], 0
        for epoch in range(1, self.config.max_epochs + 1):
            # an independent shuffle per member keeps the members' data orders decorrelated
            permutations = np.argsort(rng.random((members, n_train)), axis=1)
            epoch_loss = []
            for start in range(0, n_train, batch):
                index = torch.from_numpy(permutations[:, start : start + batch])
                loss = self._loss(x_train[index], y_train[index])
                self.optimizer.zero_grad()
                loss.backward()
                if self.config.clip_grad_norm is not None:
                    nn.utils.clip_grad_norm_(self.network.parameters(), self.config.clip_grad_norm)
                self.optimizer.step()
                epoch_loss.append(loss.item())
            losses.append(float(np.mean(epoch_loss)))
            mse = self.holdout_mse(*hold)
            improved = (best - mse) / np.maximum(best, 1e-12) > 0.01
            if improved.any():
                with torch.no_grad():
                    for saved, param in zip(snapshot, self.network.parameters()):
                        if param.dim() == 3:  # per-member weights and biases keep each member's best
                            saved[improved] = param[improved]
                        else:
                            saved.copy_(param)
                best = np.where(improved, mse, best)
                epochs_since_improvement = 0
            else:
                epochs_since_improvement += 1
                if epochs_since_improvement >= self.config.patience:
                    break
        with torch.no_grad():
            for saved, param in zip(snapshot, self.network.parameters()):
                param.copy_(saved)
        final = self.holdout_mse(*hold)
        self.elites = np.argsort(final)[: self.config.elites]
        self.trainings += 1
        return {
            "epochs": epoch,
            "train_loss": losses,
            "holdout_mse": final.tolist(),
            "elites": self.elites.tolist(),
            "samples": n,
        }

    def sample_step(self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator):
        """Next states and rewards drawn from one uniformly chosen elite per row."""
        with torch.no_grad():
            x = self._inputs(states, actions)
            mean, logvar = self.network(x.unsqueeze(0).expand(self.config.ensemble_size, -1, -1))
            pick = torch.from_numpy(rng.choice(self.elites, size=x.shape[0]))
            rows = torch.arange(x.shape[0])
            mean, std = mean[pick, rows], (0.5 * logvar[pick, rows]).exp()
            noise = torch.randn(mean.shape, generator=self.generator)
            out = (mean + std * noise).numpy()
        next_states = np.asarray(states, np.float32) + out[:, : self.state_dim]
        return next_states.astype(np.float32), out[:, self.state_dim].astype(np.float32)

    def predict_mean(self, states, actions) -> tuple[np.ndarray, np.ndarray]:
        """Elite-averaged mean next state and reward."""
        with torch.no_grad():
            x = self._inputs(states, actions)
            mean, _ = self.network(x.unsqueeze(0).expand(self.config.ensemble_size, -1, -1))
            mean = mean[torch.from_numpy(self.elites)].mean(0).numpy()
        return np.asarray(states, np.float32) + mean[:, : self.state_dim], mean[:, self.state_dim]
