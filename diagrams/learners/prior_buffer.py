"""A hindsight replay buffer with a frozen prior (RLPD-style, Ball et al. 2023): `PriorMixedHerBuffer` is
stable-baselines3's HerReplayBuffer whose every batch takes `prior_fraction` of its samples from a second
HerReplayBuffer holding a prior's episodes (`diagrams.learners.adl_replay.prior_episodes`), relabelled by hindsight the
same way, and the rest from the learner's own experience. Imports stable-baselines3 (the optional extra)."""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.type_aliases import DictReplayBufferSamples

PRIOR_FRACTION = 0.5


class PriorMixedHerBuffer(HerReplayBuffer):
    """SB3 builds it as any replay buffer class; `attach_prior` fills its prior before learning starts. Pickled
    with SB3's replay buffer (a resumed run keeps its prior); the prior's env is set with the buffer's."""

    def __init__(self, *args, prior_fraction: float = PRIOR_FRACTION, **kwargs):
        super().__init__(*args, **kwargs)
        if not 0.0 < prior_fraction < 1.0:
            raise ValueError(f"prior_fraction: expected a fraction in (0, 1), got {prior_fraction!r}")
        self.prior_fraction = float(prior_fraction)
        self.prior, self.prior_summary = None, None

    def attach_prior(self, prior) -> None:
        """Store `prior` (a `PriorEpisodes`) in the frozen buffer; every episode is kept."""
        if not prior.episodes:
            raise ValueError("prior: expected at least one episode")
        buffer = HerReplayBuffer(
            max(int(prior.transitions), 1),
            self.observation_space,
            self.action_space,
            env=self.env,
            device=self.device,
            n_sampled_goal=self.n_sampled_goal,
            goal_selection_strategy=self.goal_selection_strategy,
        )
        for rows in prior.episodes:
            for observation, next_observation, action, reward, done, info in rows:
                buffer.add(
                    {k: np.asarray(v)[None] for k, v in observation.items()},
                    {k: np.asarray(v)[None] for k, v in next_observation.items()},
                    np.asarray(action, dtype=np.float32)[None],
                    np.array([reward], dtype=np.float32),
                    np.array([done]),
                    [info],
                )
        self.prior = buffer
        self.prior_summary = prior.summary()

    def set_env(self, env) -> None:
        super().set_env(env)
        if self.prior is not None and self.prior.env is None:
            self.prior.set_env(env)

    def sample(self, batch_size: int, env=None) -> DictReplayBufferSamples:
        if self.prior is None:
            raise RuntimeError("PriorMixedHerBuffer: no prior attached (attach_prior) before sampling")
        from_prior = int(round(self.prior_fraction * batch_size))
        own = super().sample(batch_size - from_prior, env)
        prior = self.prior.sample(from_prior, env)
        return DictReplayBufferSamples(
            observations={k: torch.cat((own.observations[k], prior.observations[k])) for k in own.observations},
            actions=torch.cat((own.actions, prior.actions)),
            next_observations={
                k: torch.cat((own.next_observations[k], prior.next_observations[k])) for k in own.next_observations
            },
            dones=torch.cat((own.dones, prior.dones)),
            rewards=torch.cat((own.rewards, prior.rewards)),
        )
