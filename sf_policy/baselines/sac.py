"""Soft actor-critic in plain PyTorch (Haarnoja et al. 2018): tanh-squashed Gaussian actor, twin Q
critics with Polyak targets, automatic entropy temperature. Actions live in [-1, 1]^da.

Plain PyTorch rather than stable-baselines3 or torchrl: SB3's SAC parts are built on gymnasium spaces
and importing any SB3 module imports gymnasium, which sf_policy must not; torchrl's SAC loss needs its
tensordict module stack and a torchrl build matched to this torch release. All randomness comes from a torch.Generator owned by the caller.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .config import SACConfig


def mlp(in_dim: int, hidden: tuple, out_dim: int, generator: torch.Generator | None = None) -> nn.Sequential:
    layers, width = [], in_dim
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, out_dim))
    net = nn.Sequential(*layers)
    if generator is not None:  # initialise from the caller's generator, not torch's global one
        with torch.no_grad():
            for module in net:
                if isinstance(module, nn.Linear):
                    bound = 1.0 / math.sqrt(module.in_features)
                    module.weight.uniform_(-bound, bound, generator=generator)
                    module.bias.uniform_(-bound, bound, generator=generator)
    return net


class TanhGaussianActor(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, config: SACConfig, generator: torch.Generator):
        super().__init__()
        self.net = mlp(state_dim, tuple(config.actor_hidden), 2 * action_dim, generator)
        self.log_std_min, self.log_std_max = config.log_std_min, config.log_std_max

    def distribution(self, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(states).chunk(2, dim=-1)
        return mean, log_std.clamp(self.log_std_min, self.log_std_max)

    def sample(self, states: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action in (-1, 1) and its log density (tanh change of variables)."""
        mean, log_std = self.distribution(states)
        std = log_std.exp()
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype)
        pre_tanh = mean + std * noise
        log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log |d tanh(x)/dx| = 2 (log 2 - x - softplus(-2x)), numerically stable
        log_prob = log_prob - (2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))).sum(-1)
        return torch.tanh(pre_tanh), log_prob

    def log_prob(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Log density of given unit actions (clipped inside (-1, 1)); used for behaviour cloning."""
        actions = actions.clamp(-0.999, 0.999)
        pre_tanh = torch.atanh(actions)
        mean, log_std = self.distribution(states)
        z = (pre_tanh - mean) / log_std.exp()
        log_prob = (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        return log_prob - torch.log1p(-actions.pow(2)).sum(-1)

    def mode(self, states: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.distribution(states)[0])


class TwinCritic(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, config: SACConfig, generator: torch.Generator):
        super().__init__()
        self.q1 = mlp(state_dim + action_dim, tuple(config.critic_hidden), 1, generator)
        self.q2 = mlp(state_dim + action_dim, tuple(config.critic_hidden), 1, generator)

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([states, actions], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class SAC:
    """SAC learner; `update(batch)` takes torch tensors state, action, reward, next_state, done."""

    def __init__(self, state_dim: int, action_dim: int, config: SACConfig, generator: torch.Generator):
        self.config = config
        self.state_dim, self.action_dim = state_dim, action_dim
        self.generator = generator
        self.actor = TanhGaussianActor(state_dim, action_dim, config, generator)
        self.critic = TwinCritic(state_dim, action_dim, config, generator)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(config.initial_alpha), requires_grad=config.auto_entropy)
        self.target_entropy = -float(action_dim) if config.target_entropy is None else float(config.target_entropy)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr) if config.auto_entropy else None
        self.updates = 0

    @property
    def alpha(self) -> float:
        return self.log_alpha.detach().exp().item()

    def act(self, states: np.ndarray, deterministic: bool, generator: torch.Generator) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(states, np.float32)).reshape(-1, self.state_dim)
            action = self.actor.mode(x) if deterministic else self.actor.sample(x, generator)[0]
        return action.numpy().astype(np.float64)

    # -- losses (COMBO adds its conservative term to the critic loss) ---------------------------
    def bellman_target(self, batch: dict) -> torch.Tensor:
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(batch["next_state"], self.generator)
            q1, q2 = self.critic_target(batch["next_state"], next_action)
            soft_value = torch.min(q1, q2) - self.log_alpha.exp() * next_log_prob
            return batch["reward"] + self.config.gamma * (1.0 - batch["done"]) * soft_value

    def critic_loss(self, batch: dict) -> tuple[torch.Tensor, dict]:
        target = self.bellman_target(batch)
        q1, q2 = self.critic(batch["state"], batch["action"])
        loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        return loss, {"q_loss": loss.item(), "q_mean": q1.mean().item()}

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, parameters) -> None:
        optimizer.zero_grad()
        loss.backward()
        if self.config.clip_grad_norm is not None:
            nn.utils.clip_grad_norm_(parameters, self.config.clip_grad_norm)
        optimizer.step()

    def update(self, batch: dict) -> dict:
        critic_loss, stats = self.critic_loss(batch)
        self._step(self.critic_optimizer, critic_loss, self.critic.parameters())

        self.critic.requires_grad_(False)
        action, log_prob = self.actor.sample(batch["state"], self.generator)
        q1, q2 = self.critic(batch["state"], action)
        actor_loss = (self.log_alpha.exp().detach() * log_prob - torch.min(q1, q2)).mean()
        self._step(self.actor_optimizer, actor_loss, self.actor.parameters())
        self.critic.requires_grad_(True)

        if self.alpha_optimizer is not None:
            alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
            self.alpha_optimizer.zero_grad()
            alpha_loss.backward()
            self.alpha_optimizer.step()

        with torch.no_grad():
            for target, source in zip(self.critic_target.parameters(), self.critic.parameters()):
                target.lerp_(source, self.config.tau)
        self.updates += 1
        stats.update(actor_loss=actor_loss.item(), alpha=self.alpha, entropy=-log_prob.mean().item())
        return stats

    def behaviour_clone(
        self, states: torch.Tensor, actions: torch.Tensor, steps: int, lr: float, rng: np.random.Generator
    ) -> list[float]:
        """Maximise the actor's log-likelihood of dataset unit actions; returns the loss per step."""
        optimizer = torch.optim.Adam(self.actor.parameters(), lr=lr)
        losses = []
        n = states.shape[0]
        for _ in range(steps):
            index = torch.from_numpy(rng.integers(0, n, size=self.config.batch_size))
            loss = -self.actor.log_prob(states[index], actions[index]).mean()
            self._step(optimizer, loss, self.actor.parameters())
            losses.append(loss.item())
        return losses

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
        }
