"""diagrams.envs.pool.AsyncEnvPool: batches returned as they finish, each env stepped as in SyncVectorEnv."""

import os
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import diagrams
from diagrams.envs.pool import AsyncEnvPool
from diagrams.tasks import default_config
from tests.diagrams.test_vector import FailOnLargeAction, InfoZoo, assert_same


def env_rows(info: dict, ids) -> dict:
    """The part of a vector info that concerns envs `ids`: their rows of every key that one of them has."""
    rows = {}
    for key, value in info.items():
        if key.startswith("_") and key[1:] in info:
            continue
        mask = info[f"_{key}"][ids]
        if mask.any():
            rows[key] = env_rows(value, ids) if isinstance(value, dict) else value[ids]
            rows[f"_{key}"] = mask
    return rows


def assert_same_info(got: dict, expected: dict, where: str) -> None:
    """assert_same, but key order free: a batch's infos list keys in the order its own envs first have them."""
    assert sorted(got) == sorted(expected), (where, sorted(got), sorted(expected))
    for key in expected:
        if isinstance(expected[key], dict):
            assert_same_info(got[key], expected[key], f"{where}[{key!r}]")
        else:
            assert_same(got[key], expected[key], f"{where}[{key!r}]")


def drive_and_compare(pool, sync, steps: int, seed: int, actions, held=()) -> None:
    """Step every env of `pool` `steps` times with actions[k][env] in the order its batches come back (the
    batches in `held` wait for the others' first half before they go on) and compare each answer with
    the same env's rows of `sync` stepped in lockstep with the same actions."""

    def copied(answer):  # a copy=False sync env reuses its observation array
        return (answer[0].copy(), *answer[1:])

    expected = [copied(sync.reset(seed=seed))] + [copied(sync.step(actions[k])) for k in range(steps)]
    reset_rewards = np.zeros(sync.num_envs), np.zeros(sync.num_envs, bool), np.zeros(sync.num_envs, bool)
    expected[0] = (expected[0][0], *reset_rewards, expected[0][1])
    done = [0] * len(pool.batches)
    parked = []
    pool.async_reset(seed=seed)
    in_flight = len(pool.batches)
    while in_flight:
        observations, rewards, terminated, truncated, info = pool.recv()
        in_flight -= 1
        ids = info.pop("env_id")
        assert info.pop("_env_id").all()
        b = int(ids[0]) // pool.batch_size
        k = done[b]
        where = f"batch {b} step {k}"
        for name, got, want in zip(
            ("obs", "reward", "terminated", "truncated"), (observations, rewards, terminated, truncated), expected[k]
        ):
            assert_same(got, want[ids], f"{where} {name}")
        assert_same_info(info, env_rows(expected[k][4], ids), f"{where} info")
        if k == steps:
            continue
        if b in held and k == steps // 2 and min(done) < steps // 2 + 1:
            parked.append((b, ids))  # the others run on while this batch's results wait with the caller
        else:
            done[b] += 1
            pool.send(actions[k][ids], ids)
            in_flight += 1
        if parked and min(d for i, d in enumerate(done) if i not in held) >= steps:
            for b, ids in parked:
                done[b] += 1
                pool.send(actions[done[b] - 1][ids], ids)
                in_flight += 1
            parked = []
    assert done == [steps] * len(pool.batches)


@pytest.mark.parametrize(
    "num_envs, batch_size, workers, local_batches, autoreset_mode",
    [
        (4, 2, 1, None, AutoresetMode.NEXT_STEP),
        (6, 2, 2, None, AutoresetMode.SAME_STEP),
        (6, 3, 2, None, AutoresetMode.NEXT_STEP),
        (3, 1, 3, None, AutoresetMode.SAME_STEP),
        (8, 2, 2, 2, AutoresetMode.NEXT_STEP),
    ],
)
def test_env_pool_steps_each_env_as_the_sync_vector_env(num_envs, batch_size, workers, local_batches, autoreset_mode):
    """Varied infos and episode ends, the batches in whatever order they finish, one of them held back."""
    sync = SyncVectorEnv([InfoZoo] * num_envs, autoreset_mode=autoreset_mode)
    pool = AsyncEnvPool(
        [InfoZoo] * num_envs, workers, batch_size, autoreset_mode=autoreset_mode, local_batches=local_batches
    )
    try:
        expected_local = (local_batches or 1) if workers > 1 else num_envs // batch_size
        assert len(pool._local) == expected_local and len(pool._processes) == workers
        assert pool.metadata["autoreset_mode"] == autoreset_mode
        assert pool.action_space.shape == (batch_size, 1) and pool.single_action_space == sync.single_action_space
        actions = np.random.default_rng(0).uniform(-1.0, 1.0, (120, num_envs, 1)).astype(np.float32)
        drive_and_compare(pool, sync, 120, 3, actions, held={0})
    finally:
        sync.close()
        pool.close()


def test_env_pool_of_shared_kinematic_diagrams_matches_the_sync_vector_env():
    """psm-gauze-retrieve, 8 envs in batches of 2 over 2 processes (each batch one shared diagram, two per
    process), 7-step episodes: bit for bit the sync vector env's results."""
    config = replace(default_config("psm-gauze-retrieve"), mode="kinematic", max_episode_steps=7)
    kwargs = {"config": config, "max_episode_steps": 7}
    env_id = diagrams.ENV_IDS["psm-gauze-retrieve"]
    sync = SyncVectorEnv([lambda: gym.make(env_id, **kwargs)] * 8, copy=False)
    pool = AsyncEnvPool([lambda: gym.make(env_id, **kwargs)] * 8, 2, 2)
    try:
        assert all(block.shared is not None for block in pool._local)
        actions = np.random.default_rng(1).uniform(-1.2, 1.2, (16, 8, 4)).astype(np.float32)
        drive_and_compare(pool, sync, 16, 5, actions, held={3})
    finally:
        sync.close()
        pool.close()


def test_make_env_pool_builds_a_pool_of_registered_envs():
    from diagrams.envs import make_env_pool

    config = replace(default_config("psm-reach"), max_episode_steps=5)
    with make_env_pool("psm-reach", 4, 2, mode="kinematic", config=config) as pool:
        assert pool.batch_size == 2 and len(pool.batches) == 2
        assert len(pool._processes) == min(2, os.cpu_count())  # workers=None: one per core, at most one per batch
        assert pool.single_action_space == gym.make("dvrk/PsmReach-v0").action_space
        pool.async_reset(seed=11)
        observations, *_, info = pool.recv()
        single = [gym.make("dvrk/PsmReach-v0").reset(seed=11 + int(i))[0] for i in info["env_id"]]
        np.testing.assert_array_equal(observations, np.stack(single))
        ends = 0
        for _ in range(12):  # 5-step episodes: the config's episode length is the TimeLimit's
            pool.send(np.zeros((2, 3), np.float32), info["env_id"])
            *_, truncated, info = pool.recv()
            ends += int(truncated.sum())
        assert ends >= 2
    with pytest.raises(ValueError, match="task_id: expected a registered id"):
        make_env_pool("psm-nowhere", 4, 2)
    with pytest.raises(ValueError, match="batch_size: expected a positive integer"):
        make_env_pool("psm-reach", 4, 0)


def test_env_pool_api_errors_and_close():
    with pytest.raises(ValueError, match="env_fns: expected a positive multiple of batch_size = 2, got 3"):
        AsyncEnvPool([InfoZoo] * 3, 1, 2)
    with pytest.raises(ValueError, match="workers: expected an integer from 1 to the 2 batches, got 3"):
        AsyncEnvPool([InfoZoo] * 4, 3, 2)
    with pytest.raises(ValueError, match="batch_size: expected a positive integer"):
        AsyncEnvPool([InfoZoo] * 4, 1, 0)
    with pytest.raises(ValueError, match=r"local_batches: expected an integer from 1 to 3, got 4"):
        AsyncEnvPool([InfoZoo] * 8, 2, 2, local_batches=4)
    with pytest.raises(ValueError, match=r"local_batches: expected an integer 2 \(no workers\), got 1"):
        AsyncEnvPool([InfoZoo] * 4, 1, 2, local_batches=1)
    pool = AsyncEnvPool([FailOnLargeAction] * 4, 2, 2)
    try:
        with pytest.raises(RuntimeError, match="recv: no batch is stepping"):
            pool.recv()
        with pytest.raises(RuntimeError, match=r"send: batch 0 \(envs 0-1\) needs async_reset\(\) first"):
            pool.send(np.zeros((2, 1), np.float32), [0, 1])
        pool.async_reset(seed=0)
        with pytest.raises(RuntimeError, match=r"async_reset: batches \[0, 1\] are still stepping"):
            pool.async_reset(seed=0)
        returned = {int(pool.recv()[4]["env_id"][0]) for _ in range(2)}
        assert returned == {0, 2}
        with pytest.raises(ValueError, match=r"env_id: expected the env ids of one batch .* got \[1, 2\]"):
            pool.send(np.zeros((2, 1), np.float32), [1, 2])
        for first in (0, 2):  # an error in a worker's batch and in this process's comes back from recv
            pool.send(np.ones((2, 1), np.float32), [first, first + 1])
            with pytest.raises(ValueError, match="asked to fail"):
                pool.recv()
        pool.send(np.zeros((2, 1), np.float32), [2, 3])
        with pytest.raises(RuntimeError, match=r"send: batch 1 \(envs 2-3\) is stepping"):
            pool.send(np.zeros((2, 1), np.float32), [2, 3])
        *_, info = pool.recv()  # the pool goes on after the errors, the envs as the error left them:
        assert info["env_id"].tolist() == [2, 3] and info["steps"].tolist() == [2, 1]  # env 2 counted its failed step
        pool._processes[1].kill()
        pool._processes[1].join()
        with pytest.raises(RuntimeError, match=r"AsyncEnvPool-batches1-1, a worker of the env pool, has ended"):
            pool.send(np.zeros((2, 1), np.float32), [2, 3])  # or the recv after it, if the pipe takes the send
            pool.recv()
    finally:
        pool.close()
    assert pool.closed
    with pytest.raises(gym.error.ClosedEnvironmentError):
        pool.recv()


def test_env_pool_works_with_the_spawn_start_method():
    sync = SyncVectorEnv([InfoZoo] * 4)
    pool = AsyncEnvPool([InfoZoo] * 4, 2, 1, context="spawn")
    try:
        actions = np.random.default_rng(4).uniform(-1.0, 1.0, (20, 4, 1)).astype(np.float32)
        drive_and_compare(pool, sync, 20, 1, actions)
    finally:
        sync.close()
        pool.close()


def test_env_pool_closes_with_batches_still_stepping():
    import time

    pool = AsyncEnvPool([InfoZoo] * 4, 2, 1)
    pool.async_reset(seed=0)
    pool.send(np.zeros((1, 1), np.float32), pool.recv()[4]["env_id"])  # three resets and one step in flight
    started = time.perf_counter()
    pool.close()
    assert time.perf_counter() - started < 5.0
    assert pool.closed and not any(process.is_alive() for process in pool._processes[1:])
    pool.close()  # a second close does nothing


def broken_env():
    raise ValueError("this env cannot be built")


@pytest.mark.timeout(60)  # closing after the failure used to wait forever for the live worker
def test_env_pool_raises_the_error_of_an_env_that_cannot_be_built_and_leaves_no_worker():
    import multiprocessing

    for env_fns in ([InfoZoo, InfoZoo, broken_env, broken_env], [broken_env, broken_env, InfoZoo, InfoZoo]):
        before = len(multiprocessing.active_children())
        with pytest.raises(ValueError, match="this env cannot be built"):
            AsyncEnvPool(env_fns, 2, 2)
        assert len(multiprocessing.active_children()) == before


class WideZoo(InfoZoo):
    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)


@pytest.mark.parametrize("workers", [1, 2])  # the odd batch in this process, then in a worker
def test_env_pool_refuses_batches_whose_spaces_differ(workers):
    with pytest.raises(ValueError, match="the envs of an AsyncEnvPool must all have the same observation and action"):
        AsyncEnvPool([InfoZoo, InfoZoo, WideZoo, WideZoo], workers, 2)
