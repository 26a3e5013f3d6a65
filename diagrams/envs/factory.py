"""Batched versions of the registered envs: `make_vector_env(task_id, num_envs)`, a gymnasium vector env (one
process per env by default, or `workers` processes each stepping several envs), and
`make_env_pool(task_id, num_envs, batch_size)`, the same envs in EnvPool's asynchronous style
(diagrams.envs.pool), each batch returned as it finishes."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from diagrams.envs.pool import AsyncEnvPool
from diagrams.envs.vector import DEFAULT_SPIN_S, BatchedVectorEnv

VECTORIZATION_MODES = ("async", "sync")


def _registered_id(task_id: str, num_envs, env_kwargs: dict) -> str:
    """The gymnasium id of `task_id` (an id or a task name), after checking `num_envs`; a `config` in
    `env_kwargs` sets gym.make's TimeLimit to its episode length unless max_episode_steps is given."""
    import diagrams

    env_id = diagrams.ENV_IDS.get(task_id, task_id)
    if env_id not in gym.registry:
        raise ValueError(
            f"task_id: expected a registered id or a task name of {tuple(diagrams.ENV_IDS)}, got {task_id!r}"
        )
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
    config = env_kwargs.get("config")
    if config is not None:
        env_kwargs.setdefault("max_episode_steps", int(config.max_episode_steps))
    return env_id


def make_vector_env(
    task_id: str,
    num_envs: int,
    vectorization_mode: str = "async",
    context: str | None = None,
    autoreset_mode=None,
    *,
    workers: int | None = None,
    spin_s: float | None = None,
    shared_diagram: bool | None = None,
    **env_kwargs,
) -> gym.vector.VectorEnv:
    """`num_envs` copies of a registered env (`task_id`: a gymnasium id or a task name of diagrams.ENV_IDS)
    as a gymnasium vector env; `env_kwargs` go to each env as to gym.make (normalize, mode, config, ...).

    'async' runs each env in its own process (gymnasium AsyncVectorEnv) started with the multiprocessing
    `context` (None: the platform's default, fork on Linux; 'spawn' and 'forkserver' need the calling
    script's `if __name__ == "__main__":` guard). 'sync' steps them in this process. `autoreset_mode`:
    gymnasium's (default next-step). `reset(seed=s)` seeds env i with s + i.

    `workers` (async only; 1 to num_envs): run the envs in that many processes instead, this one included,
    each stepping its block of envs in turn per step (diagrams.vector.BatchedVectorEnv: the same envs,
    seeds and results as gymnasium's sync vector env, one pipe round trip per worker process and step). The
    choice for short env steps (kinematic), e.g. 4 to 8 envs in 2 processes on 2 cores, where one process
    per env in lockstep scales poorly. `spin_s` (with `workers`): how long a process polls its pipe before
    it sleeps on it (None: diagrams.vector.DEFAULT_SPIN_S; 0 when there are more processes than free cores).
    `shared_diagram` (with `workers`; None: True): each process's kinematic envs step as one Drake Diagram
    (diagrams.shared_diagram), bit for bit the same results; False steps them one by one.
    """
    env_id = _registered_id(task_id, num_envs, env_kwargs)
    if vectorization_mode not in VECTORIZATION_MODES:
        raise ValueError(f"vectorization_mode: expected one of {VECTORIZATION_MODES}, got {vectorization_mode!r}")
    if workers is not None:
        if vectorization_mode != "async":
            raise ValueError(f"workers: only with vectorization_mode 'async', got {vectorization_mode!r}")
        if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or not 1 <= workers <= num_envs:
            raise ValueError(f"workers: expected an integer from 1 to num_envs = {num_envs}, got {workers!r}")
        env_fns = [functools.partial(gym.make, env_id, **env_kwargs)] * int(num_envs)
        if shared_diagram is not None and not isinstance(shared_diagram, (bool, np.bool_)):
            raise ValueError(f"shared_diagram: expected True or False, got {shared_diagram!r}")
        return BatchedVectorEnv(
            env_fns,
            int(workers),
            context=context,
            autoreset_mode=autoreset_mode or gym.vector.AutoresetMode.NEXT_STEP,
            spin_s=DEFAULT_SPIN_S if spin_s is None else spin_s,
            shared_diagram=True if shared_diagram is None else bool(shared_diagram),
        )
    if spin_s is not None:
        raise ValueError("spin_s: only with `workers` (diagrams.vector.BatchedVectorEnv)")
    if shared_diagram is not None:
        raise ValueError("shared_diagram: only with `workers` (diagrams.vector.BatchedVectorEnv)")
    vector_kwargs = {} if autoreset_mode is None else {"autoreset_mode": autoreset_mode}
    if vectorization_mode == "async":
        vector_kwargs["context"] = context
    return gym.make_vec(
        env_id, num_envs=int(num_envs), vectorization_mode=vectorization_mode, vector_kwargs=vector_kwargs, **env_kwargs
    )


def make_env_pool(
    task_id: str,
    num_envs: int,
    batch_size: int,
    *,
    workers: int | None = None,
    context: str | None = None,
    autoreset_mode=None,
    spin_s: float | None = None,
    shared_diagram: bool = True,
    local_batches: int | None = None,
    **env_kwargs,
):
    """`num_envs` copies of a registered env (as make_vector_env takes them) in a diagrams.env_pool.AsyncEnvPool:
    batches of `batch_size` returned by `recv()` as they finish (`info["env_id"]`), each restarted by
    `send(actions, env_id)`; `workers` processes, this one included (None: one per CPU core, at most one per
    batch), this one stepping `local_batches` (None: one) and each worker its share of the rest. Two or more
    batches per worker keep every core busy, e.g. 12 envs in batches of 4 on 2 cores."""
    env_id = _registered_id(task_id, num_envs, env_kwargs)
    env_fns = [functools.partial(gym.make, env_id, **env_kwargs)] * int(num_envs)
    return AsyncEnvPool(
        env_fns,
        workers,
        batch_size,
        context=context,
        autoreset_mode=autoreset_mode or gym.vector.AutoresetMode.NEXT_STEP,
        spin_s=DEFAULT_SPIN_S if spin_s is None else spin_s,
        shared_diagram=bool(shared_diagram),
        local_batches=local_batches,
    )
