"""Grasped starts: an exploration aid for learning the grasp tasks from scratch.

On the grasp tasks the object moves only once the jaw closes within a few millimetres of it, so a learner's
exploration noise (and hindsight replay's relabelled goals, which are then all the object's resting place)
almost never shows it what a lift is worth. The HER paper met the same problem on its pick-and-place task by
starting half of the training episodes with the object already grasped (Andrychowicz et al. 2017).

`GraspedStarts(env)` does that on a registered, normalised env (``gym.make("dvrk/...")``): every second
episode is an *aided* one. After its reset the task's registered oracle (privileged, physical actions) steps
the env until it reports ``held`` (at most half the episode); these steps happen inside ``reset``, so a
learner never sees or stores them, and it takes over from the grasp. Every step's ``info`` says whether its
episode is aided (``info['aided']``) and how many oracle steps its reset took (``info['oracle_steps']``, also
as ``info['aid_steps']``, the key every aid shares), so
a caller can keep the aided episodes out of its results and still count their env steps. An oracle reset
that ends its episode before the grasp (a failure, the time limit) is replaced by a plain reset.

It is a reset distribution only a simulator can give, not a demonstration: no oracle action reaches the
learner.
"""

from __future__ import annotations

import gymnasium as gym


class GraspedStarts(gym.Wrapper):
    """Every second episode (the 2nd, 4th, ...) starts from the oracle's grasp (module docstring)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if not base.task_entry.lifts_object:
            raise ValueError(f"GraspedStarts: task {base.task_name!r} has no object to grasp (TaskEntry.goal)")
        if not base.normalize:
            raise ValueError("GraspedStarts: expected the normalised env (normalize=True)")
        self.oracle_step_limit = int(base.task.config.max_episode_steps) // 2
        self.resets = 0
        self.aided = False
        self.oracle_steps = 0

    def reset(self, *, seed=None, options=None):
        self.aided = self.resets % 2 == 1
        self.resets += 1
        self.oracle_steps = 0
        observation, info = self.env.reset(seed=seed, options=options)
        if self.aided:
            observation, info = self._oracle_grasp(observation, info, seed, options)
        return observation, self._tagged(info)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        return observation, reward, terminated, truncated, self._tagged(info)

    def _oracle_grasp(self, observation, info, seed, options):
        base = self.env.unwrapped
        oracle = base.task_entry.make_oracle(base.task, 1.0)
        while not info.get("held", False):
            if self.oracle_steps >= self.oracle_step_limit:
                return observation, info  # no grasp in time: the learner takes over from here
            physical = oracle.act(info.get("observation_physical"))
            observation, _, terminated, truncated, info = self.env.step(base.normalization.unit_action(physical))
            self.oracle_steps += 1
            if terminated or truncated:
                self.aided = False
                return self.env.reset(seed=seed, options=options)
        return observation, info

    def _tagged(self, info) -> dict:
        return {**info, "aided": self.aided, "oracle_steps": self.oracle_steps, "aid_steps": self.oracle_steps}
