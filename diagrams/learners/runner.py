"""Online episodes of an agent on a gymnasium task environment, with the per-episode record the metrics use."""

from __future__ import annotations

import json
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
    solver_failure: bool = False  # ended because the contact solver could not take a step (multibody)

    def as_dict(self) -> dict:
        return asdict(self)


def episode_success(task_spec, score: float) -> bool:
    """Whether an episode's score counts as a success: >= 0.9 for fraction (tracking) tasks, 1 otherwise."""
    return score >= (0.9 if task_spec.score == "fraction" else 1.0)


def episode_score(task_spec, infos_success: list[bool], last_info: dict) -> float:
    """Per-episode score as the paper defines it (Table 2): success for PSM/ECM static, fraction for tracking."""
    if task_spec.score == "fraction":
        if "episode_score" in last_info:
            return float(last_info["episode_score"])
        return float(np.mean(infos_success)) if infos_success else 0.0
    return float(any(infos_success))


def run_episode(env, agent, task_spec, seed: int, learn: bool = True, episode: int = 0, on_step=None) -> EpisodeRecord:
    """One episode; `on_step(step, observation, action, reward, next_observation, terminated, truncated,
    info)` after each step, once the agent has observed it."""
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
        if on_step is not None:
            on_step(steps - 1, observation, action, float(reward), next_observation, terminated, truncated, info)
        observation = next_observation
        if terminated or truncated:
            break
    agent.end_episode()
    score = episode_score(task_spec, successes, info)
    return EpisodeRecord(
        episode=episode,
        score=score,
        success=episode_success(task_spec, score),
        steps=steps,
        episode_return=total,
        wall_seconds=time.perf_counter() - start,
        solver_failure="solver_failure" in info,
    )


def _plain_info(info: dict) -> dict:
    """The info's scalar entries as JSON numbers and booleans (arrays and nested dicts left out)."""
    plain = {}
    for key, value in info.items():
        if isinstance(value, (bool, np.bool_)):
            plain[key] = bool(value)
        elif isinstance(value, (int, float, np.integer, np.floating)):
            plain[key] = float(value) if np.isfinite(value) else None
    return plain


class StepTrace:
    """Per-step rows of episodes, for `run_episode(on_step=trace.step_hook(agent, episode))`: episode, step,
    observation, action, reward, flags, the info's scalars and, for an SF-GPI agent, the module that chose
    and |w_Surg| per module after the step's regression. `write(path)` writes JSON lines atomically."""

    def __init__(self):
        self.rows: list[dict] = []

    def step_hook(self, agent, episode: int):
        def record(step, observation, action, reward, next_observation, terminated, truncated, info):
            row = {
                "episode": int(episode),
                "step": int(step),
                "observation": np.asarray(observation, dtype=float).reshape(-1).tolist(),
                "action": np.asarray(action, dtype=float).reshape(-1).tolist(),
                "reward": float(reward),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "info": _plain_info(info),
            }
            if hasattr(agent, "weights") and hasattr(agent, "last_module"):
                row["module"] = int(agent.last_module)
                row["weight_norms"] = np.linalg.norm(agent.weights, axis=1).tolist()
            self.rows.append(row)

        return record

    def write(self, path):
        from dvrk_drake.meshcat_tools import write_text_atomically

        return write_text_atomically(path, "".join(json.dumps(row) + "\n" for row in self.rows))


# Episode i of a run with seed s resets with seed s * EPISODE_SEED_STRIDE + i: runs with different seeds share
# no episode seed while they are shorter than the stride.
EPISODE_SEED_STRIDE = 100_003


def run_episodes(env, agent, task_spec, episodes: int, seed: int, learn: bool = True, on_episode=None):
    """`episodes` episodes; episode i resets with seed `seed * EPISODE_SEED_STRIDE + i` (reproducible runs)."""
    if episodes < 1:
        raise ValueError(f"episodes: expected at least 1, got {episodes}")
    records = []
    for index in range(episodes):
        record = run_episode(env, agent, task_spec, seed=seed * EPISODE_SEED_STRIDE + index, learn=learn, episode=index)
        records.append(record)
        if on_episode is not None:
            on_episode(record)
    return records
