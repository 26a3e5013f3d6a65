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


def physical_env(task_name: str, mode: str = "kinematic", vision: str = "analytic", meshcat=None, config=None):
    """The task's env in physical units (normalize=False), the oracles' view; `vision` only where the task
    has a camera."""
    from diagrams.envs import DvrkTaskEnv

    vision = vision if get_task(task_name).vision else None
    return DvrkTaskEnv(task_name, mode=mode, vision=vision, meshcat=meshcat, config=config, normalize=False)


@dataclass
class OracleStep:
    observation: np.ndarray  # before the step
    action: np.ndarray
    reward: float
    info: dict
    done: bool  # terminated or truncated: the episode's last step


def oracle_episode(env, oracle, episode_seed: int):
    """One oracle episode on the physical `env`, reset with `episode_seed`: an OracleStep per env step."""
    observation, _ = env.reset(seed=int(episode_seed))
    while True:
        action = np.asarray(oracle.act(observation), dtype=float)
        next_observation, reward, terminated, truncated, info = env.step(action)
        done = bool(terminated or truncated)
        yield OracleStep(observation, action, float(reward), info, done)
        if done:
            return
        observation = next_observation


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
    """`episodes` oracle episodes, episode i reset with seed `seed + i`. Pass `env` to reuse one;
    `on_step(episode index, steps so far, info)` sees every step."""
    if int(episodes) < 1:
        raise ValueError(f"episodes: expected at least 1, got {episodes!r}")
    if env is None:
        env = physical_env(task_name, mode, vision, meshcat)
    task = env.task
    oracle = make_oracle(task)
    results = []
    for index in range(int(episodes)):
        episode_seed = int(seed) + index
        steps, reached = 0, False
        for step in oracle_episode(env, oracle, episode_seed):
            steps += 1
            reached = reached or step.info["success"]
            if on_step is not None:
                on_step(index, steps, step.info)
        info = step.info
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
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds: expected at least one episode seed")
    env = physical_env(task_name, mode, vision)
    oracle = make_oracle(env.task)
    steps, successes = [], 0
    try:
        for episode_seed in seeds:
            episode = list(oracle_episode(env, oracle, episode_seed))
            steps += episode
            successes += int(any(bool(step.info["success"]) for step in episode))
    finally:
        env.close()
    return OracleTransitions(
        np.array([np.asarray(step.observation, dtype=float) for step in steps]),
        np.array([step.action for step in steps]),
        np.array([step.reward for step in steps]),
        seeds,
        successes,
    )
