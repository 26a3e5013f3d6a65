"""A user's first experiment: stable-baselines3's SAC with its own defaults on `gym.make(id)` alone, then
deterministic evaluation episodes on reset seeds apart from training's.

    python -m diagrams.experiments.sb3_defaults dvrk/PsmReach-v0 --steps 6000 --seed 0 [--max-episode-steps 50]

prints one JSON line: the success rate over the evaluation episodes, their mean length and the median
final distance to the goal in normalised units (1 = the task's typical start error)."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from diagrams.learners.runner import EPISODE_SEED_STRIDE
from diagrams.learners.sb3_runner import EVALUATION_SEED, require_sb3
from sf_policy.threads import pin_native_threads


def first_experiment(env_id: str, steps: int, seed: int, episodes: int = 20, make_options: dict | None = None) -> dict:
    """Train SB3 SAC (all its defaults, seed `seed`) for `steps` env steps on `gym.make(env_id, **make_options)`
    and evaluate its mean action on `episodes` episodes."""
    import gymnasium as gym

    import diagrams  # noqa: F401  (registers the dvrk/... ids)

    stable_baselines3 = require_sb3()
    pin_native_threads(1)
    env = gym.make(env_id, **(make_options or {}))
    model = stable_baselines3.SAC("MlpPolicy", env, seed=seed, verbose=0)
    started = time.perf_counter()
    model.learn(total_timesteps=steps)
    train_seconds = time.perf_counter() - started
    evaluation = gym.make(env_id, **(make_options or {}))
    successes, lengths, distances = [], [], []
    for episode in range(episodes):
        observation, info = evaluation.reset(seed=EVALUATION_SEED * EPISODE_SEED_STRIDE + episode)
        done, length = False, 0
        while not done:
            action, _ = model.predict(observation, deterministic=True)
            observation, _, terminated, truncated, info = evaluation.step(action)
            done, length = terminated or truncated, length + 1
        successes.append(bool(info.get("success", False)))
        lengths.append(length)
        distances.append(float(np.linalg.norm(observation)))
    return {
        "env": env_id,
        "steps": steps,
        "seed": seed,
        "make_options": make_options or {},
        "success": float(np.mean(successes)),
        "mean_length": float(np.mean(lengths)),
        "median_final_distance": float(np.median(distances)),
        "train_seconds": round(train_seconds, 1),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("env_id")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-episode-steps", type=int, default=None)
    parser.add_argument(
        "--reward-scale", type=float, default=None, help="the normalised env's reward_scale (default: the env's)"
    )
    args = parser.parse_args(argv)
    if args.steps < 1 or args.episodes < 1:
        parser.error(f"--steps and --episodes: expected positive integers, got {args.steps}, {args.episodes}")
    if args.max_episode_steps is not None and args.max_episode_steps < 1:
        parser.error(f"--max-episode-steps: expected a positive integer, got {args.max_episode_steps}")
    if args.reward_scale is not None:
        from diagrams.envs.task_env import checked_reward_scale

        try:
            checked_reward_scale(args.reward_scale)
        except ValueError as error:
            parser.error(f"--reward-scale: {error}")
    options = {} if args.max_episode_steps is None else {"max_episode_steps": args.max_episode_steps}
    if args.reward_scale is not None:
        options["reward_scale"] = args.reward_scale
    print(json.dumps(first_experiment(args.env_id, args.steps, args.seed, args.episodes, options)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
