"""Fixed-capacity FIFO transition buffer (numpy storage, torch batches)."""

from __future__ import annotations

import numpy as np
import torch

FIELDS = ("state", "action", "reward", "next_state", "done")


class ReplayBuffer:
    def __init__(self, state_dim: int, action_dim: int, capacity: int):
        if capacity < 1:
            raise ValueError(f"capacity: expected a positive integer, got {capacity}")
        self.capacity = int(capacity)
        self._data = {
            "state": np.zeros((capacity, state_dim), np.float32),
            "action": np.zeros((capacity, action_dim), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "next_state": np.zeros((capacity, state_dim), np.float32),
            "done": np.zeros(capacity, np.float32),
        }
        self._next = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(self, state, action, reward, next_state, done) -> None:
        """Add one transition or a batch (leading dimension N)."""
        state = np.asarray(state, np.float32)
        batch = {
            "state": state.reshape(-1, state.shape[-1]),
            "action": np.asarray(action, np.float32).reshape(-1, self._data["action"].shape[1]),
            "reward": np.asarray(reward, np.float32).reshape(-1),
            "next_state": np.asarray(next_state, np.float32).reshape(-1, state.shape[-1]),
            "done": np.asarray(done, np.float32).reshape(-1),
        }
        n = batch["state"].shape[0]
        if n > self.capacity:  # only the newest fit
            batch = {k: v[-self.capacity :] for k, v in batch.items()}
            n = self.capacity
        index = (self._next + np.arange(n)) % self.capacity
        for key, values in batch.items():
            self._data[key][index] = values
        self._next = int((self._next + n) % self.capacity)
        self._size = int(min(self._size + n, self.capacity))

    def arrays(self) -> dict:
        """The stored transitions, oldest first (copies)."""
        if self._size < self.capacity:
            return {k: v[: self._size].copy() for k, v in self._data.items()}
        order = (self._next + np.arange(self.capacity)) % self.capacity
        return {k: v[order] for k, v in self._data.items()}

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        if self._size == 0:
            raise ValueError("ReplayBuffer.sample: the buffer is empty")
        index = rng.integers(0, self._size, size=batch_size)
        return {k: torch.from_numpy(v[index]) for k, v in self._data.items()}

    def sample_states(self, count: int, rng: np.random.Generator) -> np.ndarray:
        if self._size == 0:
            raise ValueError("ReplayBuffer.sample_states: the buffer is empty")
        return self._data["state"][rng.integers(0, self._size, size=count)]


def concat_batches(first: dict, second: dict) -> dict:
    return {k: torch.cat([first[k], second[k]], dim=0) for k in FIELDS}
