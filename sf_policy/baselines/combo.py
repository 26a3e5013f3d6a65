"""COMBO (Yu et al. 2021) pretrained offline on ADL transitions in Z and deployed without adaptation.

Offline: fit the dynamics ensemble on the ADL data; every `rollout_freq` gradient steps branch short
policy rollouts in the model from dataset states into D_model; SAC updates on batches that mix a
`real_ratio` share of ADL data with model data, the critic loss adding the conservative term
  beta * ( T * logsumexp_{a ~ rho}( Q(s, a) / T ) - E_{(s, a) ~ D}[ Q(s, a) ] )
where rho mixes uniform random actions and current-policy actions at s and s' on model states
(importance-weighted by their densities, 10 samples each), as OfflineRL-Kit's combo.py.
Online: act with the policy mean; `observe` only counts steps (no adaptation, as in the paper).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..task_spec import TaskSpec
from .base import BaselineAgent
from .config import COMBOConfig, SACConfig
from .dynamics import DynamicsModel
from .replay import ReplayBuffer
from .sac import SAC
from .spaces import check_transitions


class ConservativeSAC(SAC):
    """SAC whose critic loss adds COMBO's conservative term; batches carry a boolean `real` mask."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        config: SACConfig,
        generator: torch.Generator,
        conservative_weight: float,
        temperature: float,
        action_samples: int,
    ):
        super().__init__(state_dim, action_dim, config, generator)
        self.conservative_weight = conservative_weight
        self.temperature = temperature
        self.action_samples = action_samples

    def conservative_gap(self, rho_states, rho_next_states, data_states, data_actions) -> torch.Tensor:
        """Per critic: soft maximum of Q over rho actions minus mean Q on dataset pairs (summed over critics)."""
        n, da = self.action_samples, self.action_dim
        states = rho_states.repeat_interleave(n, dim=0)
        next_states = rho_next_states.repeat_interleave(n, dim=0)
        random_actions = torch.rand((states.shape[0], da), generator=self.generator) * 2.0 - 1.0
        random_log_density = da * math.log(0.5)
        with torch.no_grad():
            pi_actions, pi_log_prob = self.actor.sample(states, self.generator)
            next_pi_actions, next_pi_log_prob = self.actor.sample(next_states, self.generator)
        # one pass of the twin critic over all rho pairs: [random | pi(s) | pi(s')] actions, all at s
        q_rho = self.critic(states.repeat(3, 1), torch.cat([random_actions, pi_actions, next_pi_actions]))
        log_density = torch.cat([torch.full_like(pi_log_prob, random_log_density), pi_log_prob, next_pi_log_prob])
        q_data = self.critic(data_states, data_actions)
        gap = 0.0
        for q_candidates, q_dataset in zip(q_rho, q_data):
            # (3, B*n) -> (B, 3n): every rho state's 3n importance-weighted candidates
            candidates = (q_candidates - log_density).reshape(3, -1, n).permute(1, 0, 2).reshape(-1, 3 * n)
            soft_max = self.temperature * torch.logsumexp(candidates / self.temperature, dim=1).mean()
            gap = gap + soft_max - q_dataset.mean()
        return gap

    def critic_loss(self, batch: dict) -> tuple[torch.Tensor, dict]:
        loss, stats = super().critic_loss(batch)
        if self.conservative_weight > 0:
            real = batch["real"]
            rho = ~real if (~real).any() else torch.ones_like(real)  # rho_s = model states when there are some
            gap = self.conservative_gap(
                batch["state"][rho], batch["next_state"][rho], batch["state"][real], batch["action"][real]
            )
            loss = loss + self.conservative_weight * gap
            stats["conservative_gap"] = gap.item()
        return loss, stats


def _with_mask(batch: dict, real: bool) -> dict:
    batch = dict(batch)
    batch["real"] = torch.full((batch["state"].shape[0],), real, dtype=torch.bool)
    return batch


class COMBOAgent(BaselineAgent):
    name = "combo"

    def __init__(
        self, task: TaskSpec, representation, config: COMBOConfig | None = None, seed: int = 0, profile: str = "paper"
    ):
        if representation is None:
            raise ValueError("representation: COMBO learns on ADL data in Z and needs the representation (f, g)")
        super().__init__(task, representation, seed)
        self.config = COMBOConfig.for_profile(profile) if config is None else config
        if not isinstance(self.config, COMBOConfig):
            raise ValueError(f"config: expected a COMBOConfig, got {type(self.config).__name__}")
        ds, da = self.state_dim, self.action_dim
        c = self.config
        self.sac = ConservativeSAC(
            ds, da, c.sac, self._train_generator, c.conservative_weight, c.temperature, c.action_samples
        )
        self.model = DynamicsModel(ds, da, c.dynamics, self._train_generator)
        self.model_buffer = ReplayBuffer(ds, da, c.model_buffer_capacity)
        self.model_steps = 0
        self.pretrained = False

    def pretrain_on_transitions(self, transitions) -> dict:
        """Offline COMBO on ADL transitions in Z (a sf_policy.adl.Transitions); returns training stats."""
        arrays = check_transitions(transitions, self.space)
        c = self.config
        data = ReplayBuffer(self.state_dim, self.action_dim, arrays["state"].shape[0])
        data.add(arrays["state"], arrays["action"], arrays["reward"], arrays["next_state"], arrays["done"])
        model_stats = self.model.train(
            arrays["state"], arrays["action"], arrays["reward"], arrays["next_state"], self._rng
        )
        n_real = int(round(c.sac.batch_size * c.real_ratio))
        history = []
        for step in range(c.offline_steps):
            if step % c.rollout_freq == 0:
                self._rollout(data)
            parts = [_with_mask(data.sample(n_real, self._rng), True)] if n_real > 0 else []
            if c.sac.batch_size - n_real > 0:
                parts.append(_with_mask(self.model_buffer.sample(c.sac.batch_size - n_real, self._rng), False))
            batch = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
            history.append(self.sac.update(batch))
        self.pretrained = True
        last = history[-min(len(history), 50) :]
        return {
            "transitions": int(arrays["state"].shape[0]),
            "model": model_stats,
            "offline_steps": c.offline_steps,
            "model_steps": self.model_steps,
            "final": {k: float(np.mean([h[k] for h in last])) for k in last[0]} if last else {},
        }

    def _rollout(self, data: ReplayBuffer) -> None:
        states = data.sample_states(self.config.rollout_batch_size, self._rng)
        for _ in range(self.config.rollout_length):
            actions = self.sac.act(states, deterministic=False, generator=self._train_generator).astype(np.float32)
            next_states, rewards = self.model.sample_step(states, actions, self._rng)
            keep = np.all(np.isfinite(next_states), axis=1) & np.isfinite(rewards)
            self.model_buffer.add(
                states[keep], actions[keep], rewards[keep], next_states[keep], np.zeros(int(keep.sum()), np.float32)
            )
            self.model_steps += int(keep.sum())
            states = next_states[keep]
            if len(states) == 0:
                break

    def _act_unit(self, state: np.ndarray) -> np.ndarray:
        if not self.pretrained:
            raise RuntimeError("COMBOAgent.act: call pretrain_on_transitions(transitions) first (offline COMBO)")
        return self.sac.act(state, deterministic=True, generator=self._act_generator)[0]

    def _record(self, state, unit_action, reward, next_state, terminated: bool) -> None:
        """Deployed without adaptation: nothing is stored or learned (the base class counts the step)."""

    def q_values(self, states, unit_actions) -> np.ndarray:
        """min of the twin critics at (state, unit action) pairs in the learning space (for diagnostics)."""
        with torch.no_grad():
            q1, q2 = self.sac.critic(
                torch.as_tensor(np.asarray(states, np.float32)), torch.as_tensor(np.asarray(unit_actions, np.float32))
            )
        return torch.min(q1, q2).numpy()
