"""Shared part of the baseline agents: the contract's Agent interface (docs/contracts.md, "Agents").

reset / act / observe / end_episode; every input is checked before anything changes, so a NaN/Inf
observation, action or reward raises ValueError and leaves the agent as it was.
"""

from __future__ import annotations

import numpy as np
import torch

from ..agents import Agent
from ..task_spec import TaskSpec
from .spaces import LearningSpace


class BaselineAgent(Agent):
    name = "baseline"

    def __init__(self, task: TaskSpec, representation=None, seed: int = 0):
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
        self.space = LearningSpace(task, representation)
        self.task = task
        self.seed = int(seed)
        train_seed, act_seed = np.random.SeedSequence(self.seed).generate_state(2)
        # training noise and acting noise use separate generators, so reset(seed) of the acting
        # stream never replays the training stream; torch's global generator is never touched
        self._rng = np.random.default_rng(int(train_seed))
        self._train_generator = torch.Generator().manual_seed(int(train_seed))
        self._seed_acting(int(act_seed))
        self.real_steps = 0
        self.episodes = 0
        self._new_episode_stats()

    @property
    def state_dim(self) -> int:
        return self.space.state_dim

    @property
    def action_dim(self) -> int:
        return self.space.action_dim

    def _seed_acting(self, seed: int) -> None:
        self._act_rng = np.random.default_rng(seed)
        self._act_generator = torch.Generator().manual_seed(seed)

    def _new_episode_stats(self) -> None:
        self._episode_steps = 0
        self._episode_return = 0.0

    # -- the Agent interface -----------------------------------------------------------------
    def reset(self, seed: int | None = None) -> None:
        """Start an episode; a seed re-seeds only the acting noise (exploration), not training."""
        if seed is not None:
            if not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed: expected None or a non-negative integer, got {seed!r}")
            self._seed_acting(int(np.random.SeedSequence([self.seed, int(seed)]).generate_state(1)[0]))
        self._new_episode_stats()

    def act(self, observation) -> np.ndarray:
        """Robot action for `observation`, always within the TaskSpec's [action_low, action_high]."""
        state = self.space.observation("observation", observation)
        return self.space.robot_action(self._act_unit(state))

    def observe(self, observation, action, reward, next_observation, terminated, truncated) -> None:
        """Record one real transition (checked completely before anything is stored)."""
        state = self.space.observation("observation", observation)
        unit_action = self.space.action("action", action)
        scaled_reward = self.space.reward("reward", reward)
        next_state = self.space.observation("next_observation", next_observation)
        for name, flag in (("terminated", terminated), ("truncated", truncated)):
            if not (isinstance(flag, (bool, np.bool_)) or (isinstance(flag, (int, np.integer)) and flag in (0, 1))):
                raise ValueError(f"{name}: expected a bool, got {flag!r}")
        self._record(state, unit_action, scaled_reward, next_state, bool(terminated))
        self.real_steps += 1
        self._episode_steps += 1
        self._episode_return += float(reward)

    def end_episode(self) -> dict:
        stats = {
            "episode": self.episodes,
            "real_steps": self._episode_steps,
            "return": self._episode_return,
            "total_real_steps": self.real_steps,
        }
        stats.update(self._episode_extras())
        self.episodes += 1
        self._new_episode_stats()
        return stats

    # -- for subclasses ----------------------------------------------------------------------
    def _act_unit(self, state: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _record(self, state, unit_action, reward, next_state, terminated: bool) -> None:
        raise NotImplementedError

    def _episode_extras(self) -> dict:
        return {}
