"""Scripted controllers that know the target: they show that each task is well posed.

* PSM reach: a proportional step toward the goal (a = -gain * observation, clipped to the bound).
* ECM static / active: a step on the image error of the *known* target: its analytic centroid s (for
  the moving cube: where it will be during the next step) seen from the measured ECM joints, through the
  TaskSpec's image Jacobian J (nominal pose), a = -gain * J^-1 (s - c).

``run_oracle`` runs seeded episodes through the gymnasium environment and returns per-episode results.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diagrams.task_registry import get_task


class PsmReachOracle:
    """a = clip(-gain * (tip - goal)): with gain 1 the tip covers the whole error when it is in bound."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        goal_error = self.task.jaw_tip() - self.task.goal()  # privileged: the true tip and goal
        return np.clip(-self.gain * goal_error, self.task.spec.low, self.task.spec.high)


class EcmTrackOracle:
    """Centres the known target: a Newton step on its analytic centroid (see the module docstring)."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)
        self._inverse_jacobian = np.linalg.inv(task.spec.image_jacobian_matrix())

    def act(self, observation) -> np.ndarray:
        task = self.task
        pose = task.target_pose().copy()
        pose[:3] = task.upcoming_target_position()
        uv = task.centroid_for(task.ecm_position(), pose)[:2]
        step = -self.gain * (self._inverse_jacobian @ (uv - task.camera.image_centre))
        return np.clip(step, task.spec.low, task.spec.high)


def make_oracle(task, gain: float = 1.0):
    """The registered oracle of a built task (diagrams.tasks.make_task or env.unwrapped.task)."""
    return get_task(task.name).make_oracle(task, gain)


@dataclass
class OracleEpisode:
    seed: int
    success: bool  # PSM / ECM static: reached; ECM active: score >= 0.9
    score: float  # 1/0 (success tasks) or the fraction of successful steps (ECM active)
    steps: int
    final_distance: float


def run_oracle(
    task_name: str,
    episodes: int = 10,
    seed: int = 0,
    mode: str = "kinematic",
    vision: str = "analytic",
    meshcat=None,
    env=None,
    on_step=None,
) -> list[OracleEpisode]:
    """`episodes` oracle episodes, episode i reset with seed `seed + i`. Pass `env` to reuse one."""
    from diagrams.envs import DvrkTaskEnv

    entry = get_task(task_name)
    if int(episodes) < 1:
        raise ValueError(f"episodes: expected at least 1, got {episodes!r}")
    if env is None:
        env = DvrkTaskEnv(
            task_name, mode=mode, vision=vision if entry.vision else None, meshcat=meshcat, normalize=False
        )
    task = env.task
    oracle = make_oracle(task)
    results = []
    for index in range(int(episodes)):
        episode_seed = int(seed) + index
        observation, info = env.reset(seed=episode_seed)
        steps, reached = 0, False
        while True:
            observation, _, terminated, truncated, info = env.step(oracle.act(observation))
            steps += 1
            reached = reached or info["success"]
            if on_step is not None:
                on_step(index, steps, info)
            if terminated or truncated:
                break
        if task.spec.score == "fraction":
            score = float(info["episode_score"])
            success = score >= 0.9
        else:
            score = float(reached)
            success = reached
        results.append(OracleEpisode(episode_seed, bool(success), score, steps, float(info["distance"])))
    return results


@dataclass
class OracleTransitions:
    """Every step of some oracle episodes on the physical env: observation before the step, action, reward."""

    observations: np.ndarray  # (N, observation_dim)
    actions: np.ndarray  # (N, action_dim)
    rewards: np.ndarray  # (N,)
    episode_seeds: tuple
    successes: int  # episodes in which the env reported success at some step


def oracle_transitions(task_name: str, seeds, mode: str = "kinematic", vision: str = "analytic") -> OracleTransitions:
    """The task's registered oracle run once from each reset seed in `seeds`, every step recorded."""
    from diagrams.envs import DvrkTaskEnv

    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds: expected at least one episode seed")
    entry = get_task(task_name)
    env = DvrkTaskEnv(task_name, mode=mode, vision=vision if entry.vision else None, normalize=False)
    oracle = make_oracle(env.task)
    observations, actions, rewards, successes = [], [], [], 0
    try:
        for episode_seed in seeds:
            observation, _ = env.reset(seed=episode_seed)
            reached = False
            while True:
                action = np.asarray(oracle.act(observation), dtype=float)
                next_observation, reward, terminated, truncated, info = env.step(action)
                observations.append(np.asarray(observation, dtype=float))
                actions.append(action)
                rewards.append(float(reward))
                reached = reached or bool(info["success"])
                observation = next_observation
                if terminated or truncated:
                    break
            successes += int(reached)
    finally:
        env.close()
    return OracleTransitions(np.array(observations), np.array(actions), np.array(rewards), seeds, successes)
