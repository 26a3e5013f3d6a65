"""Scripted controllers that know the target, run on a task's env: they show that each task is well posed.

Each task's oracle class is registered with it (`TaskEntry.oracle`) and lives in its task module, e.g. the
PSM reach's `diagrams.tasks.psm_reach.PsmReachOracle` (a = -gain * observation, clipped to the bound) and
the ECM tracking tasks' `diagrams.tasks.ecm_track.EcmTrackOracle` (a Newton step on the known target's image
error). ``make_oracle`` builds a task's, ``run_oracle`` runs seeded episodes through the gymnasium environment
and returns per-episode results, ``oracle_transitions`` records every step of some episodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diagrams.tasks.registry import TaskEntry, as_task_entry, get_task


def make_oracle(task, gain: float = 1.0):
    """The registered oracle of a built task (diagrams.tasks.make_task or env.unwrapped.task), looked up by its
    name; code that holds the task's entry calls `TaskEntry.make_oracle` instead."""
    return get_task(task.name).make_oracle(task, gain)


@dataclass
class OracleEpisode:
    seed: int
    success: bool  # PSM / ECM static: reached; ECM active: score >= 0.9
    score: float  # 1/0 (success tasks) or the fraction of successful steps (ECM active)
    steps: int
    final_distance: float


def physical_env(task: str | TaskEntry, mode: str = "kinematic", vision: str = "analytic", meshcat=None, config=None):
    """The env of `task` (a name, or the entry a caller resolved it to) in physical units (normalize=False),
    the oracles' view; `vision` only where the task has a camera."""
    from diagrams.envs import DvrkTaskEnv

    entry = as_task_entry(task)
    vision = vision if entry.vision else None
    return DvrkTaskEnv(entry, mode=mode, vision=vision, meshcat=meshcat, config=config, normalize=False)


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
    oracle = env.task_entry.make_oracle(task)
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


def oracle_transitions(
    task: str | TaskEntry, seeds, mode: str = "kinematic", vision: str = "analytic"
) -> OracleTransitions:
    """The registered oracle of `task` (a name or its entry) run once from each reset seed in `seeds`, every
    step recorded."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds: expected at least one episode seed")
    env = physical_env(task, mode, vision)
    oracle = env.task_entry.make_oracle(env.task)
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
