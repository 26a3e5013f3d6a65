"""Goal-conditioned views of the PSM tasks, for hindsight experience replay (HER; Andrychowicz et al. 2017,
the learner SurRoL's benchmarks use on the same tasks).

`GoalConditionedEnv(env)` wraps a registered, normalised PSM env (``gym.make("dvrk/...")``) into gymnasium's
goal-conditioned form: a Dict observation ``{"observation", "achieved_goal", "desired_goal"}`` and a
vectorised ``compute_reward(achieved_goal, desired_goal, info)`` that stable-baselines3's
``HerReplayBuffer`` calls to relabel stored transitions with goals reached later.

What reaches the goal is the task's `GoalInterface` (diagrams.tasks.registry): the jaw tip on the reaches,
the scene's object (gauze, needle, block) on the grasp tasks. Positions are world positions relative to the
config's start tip, divided by the task's state_scale (about [-1, 1] over the workspace, as the env's own
observations). The observation must not hold the goal itself (a relabelled goal would contradict it), so
it is built from goal-free parts: the jaw tip, the object and the tip's offset to it on grasp tasks, then
the task's goal-free context (its own normalised observation components: the wall's place, the jaw's
aperture, the held flag, the needle's misalignment).

Reward (sparse, the task's ``reward='sparse'`` variant): -1 on a step that does not succeed, 0 on one that
does, minus the task's ``collision_penalty`` on a step that touches a no-go volume or the pad, and -1 for
each step left on the step that fails (``info['failure_steps_left']``, the task's absorbing failure). A step
succeeds when the achieved goal is within the task's ``success_threshold`` of the desired one (on a task
whose config has a ``height_tolerance``: horizontally, and within that vertically) and the episode has not
failed; with the task's own goal this is the env's ``info['success']`` (the lifting tasks' goals lie at
least 25 mm above the pad, so an object there is held; psm-peg-transfer's block may have been let go).
Termination, truncation and ``info`` are the wrapped env's (``info['reward_physical']`` still the task's
dense reward, for comparable returns).
"""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

GOAL_BOUND = 20.0  # normalised position bound: 1.4 m at the PSM tasks' 0.07 m scale, beyond the workspace


class GoalConditionedEnv(gym.Wrapper):
    """A registered normalised PSM env as a goal-conditioned env (module docstring)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        entry = base.task_entry
        if entry.goal is None:
            raise ValueError(f"task {base.task_name!r} declares no goal interface (TaskEntry.goal); PSM tasks do")
        if not base.normalize:
            raise ValueError("env: expected the normalised env (normalize=True), the units HER's goals are in")
        self.goal_interface = entry.goal
        config = base.task.config
        self.scale = float(base.task_spec.state_scale)
        self.origin = np.asarray(config.start_tip_xyz, dtype=float)
        self.success_threshold = float(config.success_threshold)
        self.collision_penalty = float(getattr(config, "collision_penalty", 0.0))
        self.height_tolerance = getattr(config, "height_tolerance", None)
        start, stop = entry.goal.context
        self._context = slice(start, stop)
        positions = 3 if entry.goal.achieved == "tip" else 9  # tip (, object, tip - object)
        size = positions + (stop - start)
        bound = np.full(size, GOAL_BOUND, dtype=np.float32)
        context_space = env.observation_space
        bound[positions:] = np.maximum(
            np.abs(context_space.low[self._context]), np.abs(context_space.high[self._context])
        )
        goal_space = spaces.Box(-GOAL_BOUND, GOAL_BOUND, shape=(3,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(-bound, bound, dtype=np.float32),
                "achieved_goal": goal_space,
                "desired_goal": goal_space,
            }
        )

    def reset(self, *, seed=None, options=None):
        observation, info = self.env.reset(seed=seed, options=options)
        return self._goal_observation(observation), info

    def step(self, action):
        observation, _, terminated, truncated, info = self.env.step(action)
        goal_observation = self._goal_observation(observation)
        reward = float(self.compute_reward(goal_observation["achieved_goal"], goal_observation["desired_goal"], info))
        return goal_observation, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal, desired_goal, info):
        """Sparse reward of (batches of) achieved and desired goals; `info` one step's dict or a sequence of
        them, one per row (module docstring)."""
        achieved, desired = np.asarray(achieved_goal, dtype=float), np.asarray(desired_goal, dtype=float)
        if self.height_tolerance is None:
            close = np.linalg.norm(achieved - desired, axis=-1) * self.scale < self.success_threshold
        else:
            offset = (achieved - desired) * self.scale
            close = (np.linalg.norm(offset[..., :2], axis=-1) < self.success_threshold) & (
                np.abs(offset[..., 2]) < float(self.height_tolerance)
            )
        infos = [info] if isinstance(info, Mapping) else list(info)
        failed = np.array([bool(i.get("failed", False)) for i in infos])
        collision = np.array([float(i.get("collision", False)) for i in infos])
        steps_left = np.array([float(i.get("failure_steps_left", 0)) for i in infos])
        if np.ndim(close) == 0:
            failed, collision, steps_left = failed[0], collision[0], steps_left[0]
        success = close & ~failed
        return success.astype(float) - 1.0 - self.collision_penalty * collision - steps_left

    def _goal_observation(self, observation) -> dict:
        task = self.env.unwrapped.task
        tip = (task.jaw_tip() - self.origin) / self.scale
        parts = [tip]
        achieved = tip
        if self.goal_interface.achieved == "target":
            achieved = (task.gauze() - self.origin) / self.scale
            parts += [achieved, tip - achieved]
        parts.append(np.asarray(observation, dtype=float)[self._context])
        return {
            "observation": np.concatenate(parts).astype(np.float32),
            "achieved_goal": achieved.astype(np.float32),
            "desired_goal": ((task.goal() - self.origin) / self.scale).astype(np.float32),
        }


def make_goal_env(task_name: str, **make_options) -> GoalConditionedEnv:
    """`gym.make` of the task's registered env, goal-conditioned."""
    import diagrams

    if task_name not in diagrams.ENV_IDS:
        raise ValueError(f"task_name: expected one of {tuple(diagrams.ENV_IDS)}, got {task_name!r}")
    return GoalConditionedEnv(gym.make(diagrams.ENV_IDS[task_name], **make_options))
