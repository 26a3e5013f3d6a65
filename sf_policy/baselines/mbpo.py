"""MBPO (Janner et al. 2019) as an online agent, from scratch or initialised from ADL data (MBPO+ADL).

Per real step: store the transition in D_env; every `model_train_freq` real steps fit the dynamics
ensemble on D_env and branch k-step rollouts of the current policy from states drawn uniformly from
D_env, with a random elite model per row, into D_model; then G SAC updates on batches with a
`real_ratio` share from D_env. Model transitions are counted in `model_steps`, never in `real_steps`.
Model rollouts never terminate (the tasks' success termination is not modelled; own choice).
"""

from __future__ import annotations

import numpy as np
import torch

from ..task_spec import TaskSpec
from .base import BaselineAgent
from .config import MBPOConfig
from .dynamics import DynamicsModel
from .replay import ReplayBuffer, concat_batches
from .sac import SAC
from .spaces import check_transitions

ROLLOUT_CHUNK = 10_000  # rows per ensemble pass, bounds rollout memory


def rollout_length(schedule: tuple, epoch: int) -> int:
    """MBPO's schedule (Janner et al. 2019): k = k_min until e_min, then linear to k_max at e_max."""
    e_min, e_max, k_min, k_max = schedule
    if epoch <= e_min:
        return int(k_min)
    fraction = min(1.0, (epoch - e_min) / (e_max - e_min))
    return int(k_min + fraction * (k_max - k_min))


class MBPOAgent(BaselineAgent):
    name = "mbpo"

    def __init__(
        self,
        task: TaskSpec,
        representation=None,
        config: MBPOConfig | None = None,
        seed: int = 0,
        profile: str = "paper",
    ):
        super().__init__(task, representation, seed)
        self.config = MBPOConfig.for_profile(profile) if config is None else config
        if not isinstance(self.config, MBPOConfig):
            raise ValueError(f"config: expected an MBPOConfig, got {type(self.config).__name__}")
        ds, da = self.state_dim, self.action_dim
        self.sac = SAC(ds, da, self.config.sac, self._train_generator)
        self.model = DynamicsModel(ds, da, self.config.dynamics, self._train_generator)
        self.real_buffer = ReplayBuffer(ds, da, self.config.real_buffer_capacity)
        self.model_buffer = ReplayBuffer(ds, da, self.config.model_buffer_capacity)
        self.model_steps = 0  # model transitions generated (never real interactions)
        self.pretrained = False
        self.last_model_stats: dict | None = None
        self._episode_model_steps = 0
        self._episode_updates = 0
        self._update_credit = 0.0  # accumulates G per real step; each whole unit is one SAC update

    @property
    def sac_updates(self) -> int:
        return self.sac.updates

    def current_rollout_length(self) -> int:
        return rollout_length(self.config.rollout_schedule, self.real_steps // self.config.epoch_length)

    # -- acting and learning -------------------------------------------------------------------
    def _act_unit(self, state: np.ndarray) -> np.ndarray:
        if not self.pretrained and self.real_steps < self.config.init_exploration_steps:
            return self._act_rng.uniform(-1.0, 1.0, self.action_dim)
        return self.sac.act(state, deterministic=False, generator=self._act_generator)[0]

    def _record(self, state, unit_action, reward, next_state, terminated: bool) -> None:
        self.real_buffer.add(state, unit_action, reward, next_state, float(terminated))
        steps = self.real_steps + 1  # this transition included
        if not self.pretrained and steps < self.config.init_exploration_steps:
            # As in mbrl-lib's MBPO: the random warm-up only collects data; model fits and SAC
            # updates start once it is complete (the fit at its last step when it is a multiple of the freq).
            return
        if steps % self.config.model_train_freq == 0 and len(self.real_buffer) >= self.config.dynamics.min_samples:
            self.train_model()
            self.rollout(
                self.config.rollout_batch_size,
                rollout_length(self.config.rollout_schedule, steps // self.config.epoch_length),
            )
        if len(self.real_buffer) >= self.config.min_steps_before_updates:
            self._update_credit += self.config.updates_per_step
            while self._update_credit >= 1.0 - 1e-9:
                self.sac.update(self._batch())
                self._episode_updates += 1
                self._update_credit -= 1.0

    def _batch(self) -> dict:
        size = self.config.sac.batch_size
        if len(self.model_buffer) == 0:
            return self.real_buffer.sample(size, self._rng)
        n_real = int(round(size * self.config.real_ratio))
        real = self.real_buffer.sample(n_real, self._rng)
        return concat_batches(real, self.model_buffer.sample(size - n_real, self._rng))

    def train_model(self) -> dict:
        data = self.real_buffer.arrays()
        self.last_model_stats = self.model.train(
            data["state"], data["action"], data["reward"], data["next_state"], self._rng
        )
        return self.last_model_stats

    def rollout(self, batch_size: int, length: int) -> int:
        """Branch `length`-step policy rollouts in the model from real states; returns transitions added."""
        added = 0
        for start in range(0, batch_size, ROLLOUT_CHUNK):
            states = self.real_buffer.sample_states(min(ROLLOUT_CHUNK, batch_size - start), self._rng)
            for _ in range(length):
                actions = self.sac.act(states, deterministic=False, generator=self._train_generator).astype(np.float32)
                next_states, rewards = self.model.sample_step(states, actions, self._rng)
                keep = np.all(np.isfinite(next_states), axis=1) & np.isfinite(rewards)
                self.model_buffer.add(
                    states[keep], actions[keep], rewards[keep], next_states[keep], np.zeros(int(keep.sum()), np.float32)
                )
                added += int(keep.sum())
                states = next_states[keep]
                if len(states) == 0:
                    break
        self.model_steps += added
        self._episode_model_steps += added
        return added

    # -- MBPO+ADL ------------------------------------------------------------------------------
    def pretrain_on_transitions(self, transitions) -> dict:
        """MBPO+ADL: behaviour-clone the actor and fit the dynamics model on ADL transitions in Z.

        `transitions` is a sf_policy.adl.Transitions (float32 state, action, reward, next_state, done
        in Z). Real-step counters are untouched: ADL data is not environment interaction. After this
        the agent acts with its (pretrained) policy from the first step, skipping random exploration.
        """
        arrays = check_transitions(transitions, self.space)
        model_stats = self.model.train(
            arrays["state"], arrays["action"], arrays["reward"], arrays["next_state"], self._rng
        )
        bc_losses = self.sac.behaviour_clone(
            torch.from_numpy(arrays["state"]),
            torch.from_numpy(arrays["action"]),
            self.config.pretrain_bc_steps,
            self.config.pretrain_bc_lr,
            self._rng,
        )
        self.pretrained = True
        return {
            "transitions": int(arrays["state"].shape[0]),
            "model": model_stats,
            "bc_loss_first": bc_losses[0] if bc_losses else None,
            "bc_loss_last": bc_losses[-1] if bc_losses else None,
        }

    def _episode_extras(self) -> dict:
        extras = {
            "model_steps": self._episode_model_steps,
            "sac_updates": self._episode_updates,
            "total_model_steps": self.model_steps,
            "alpha": self.sac.alpha,
        }
        self._episode_model_steps = 0
        self._episode_updates = 0
        return extras
