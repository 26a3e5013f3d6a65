"""Online episodes of an agent on a gymnasium task environment, with the per-episode record the metrics use."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np


@dataclass
class EpisodeRecord:
    episode: int
    score: float  # success 0/1, or the fraction of successful steps (ECM tracking)
    success: bool
    steps: int  # real environment interactions in this episode
    episode_return: float
    wall_seconds: float

    def as_dict(self) -> dict:
        return asdict(self)


def episode_score(task_spec, infos_success: list[bool], last_info: dict) -> float:
    """Per-episode score as the paper defines it (Table 2): success for PSM/ECM static, fraction for tracking."""
    if task_spec.score == "fraction":
        if "episode_score" in last_info:
            return float(last_info["episode_score"])
        return float(np.mean(infos_success)) if infos_success else 0.0
    return float(any(infos_success))


def run_episode(env, agent, task_spec, seed: int, learn: bool = True, episode: int = 0) -> EpisodeRecord:
    start = time.perf_counter()
    observation, _ = env.reset(seed=seed)
    agent.reset(seed=seed)
    successes, total, steps, info = [], 0.0, 0, {}
    while True:
        action = agent.act(observation)
        next_observation, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += float(reward)
        successes.append(bool(info.get("success", False)))
        if learn:
            agent.observe(
                observation,
                np.asarray(action, dtype=float),
                float(reward),
                next_observation,
                bool(terminated),
                bool(truncated),
            )
        observation = next_observation
        if terminated or truncated:
            break
    agent.end_episode()
    score = episode_score(task_spec, successes, info)
    return EpisodeRecord(
        episode=episode,
        score=score,
        success=score >= (0.9 if task_spec.score == "fraction" else 1.0),
        steps=steps,
        episode_return=total,
        wall_seconds=time.perf_counter() - start,
    )


def run_episodes(env, agent, task_spec, episodes: int, seed: int, learn: bool = True, on_episode=None):
    """`episodes` episodes; episode i resets with seed `seed * 100_003 + i` so runs are reproducible."""
    if episodes < 1:
        raise ValueError(f"episodes: expected at least 1, got {episodes}")
    records = []
    for index in range(episodes):
        record = run_episode(env, agent, task_spec, seed=seed * 100_003 + index, learn=learn, episode=index)
        records.append(record)
        if on_episode is not None:
            on_episode(record)
    return records
