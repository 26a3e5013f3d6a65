"""`AsyncEnvPool`: N envs in W processes, stepped one batch at a time as each batch's answer arrives.

A lockstep vector env (gymnasium's, diagrams.envs.vector.BatchedVectorEnv) ends every step when its slowest
process does, and on a shared virtual machine the processes rarely run evenly: the straggler's lead is
lost each step. This pool follows EnvPool's asynchronous mode instead: the envs form batches of
`batch_size`, each process holds one or more batches, and `recv()` returns whichever batch has finished,
with `info["env_id"]` naming its envs; `send(actions, env_id)` starts that batch's next step. With two or
more batches per process, a worker always has the next batch's actions in its pipe while the caller works
on the one it just returned, so no core waits for another (at a price: a process touching two batches'
envs steps each more slowly, docs/history.md "Harder tasks"). This process holds the first run of batches itself, as
BatchedVectorEnv does: `recv()` returns a worker's batch when one has finished, else steps one of its own
batches that has its actions, and only when it has none waits (polling, then sleeping).

Each env is stepped as it would be alone: env i is reset with seed s + i by `async_reset(seed=s)`, its
observations, rewards, flags and infos are those of env i of gymnasium's SyncVectorEnv given the same
actions in the same order (its autoreset modes included), whatever order the batches come back in. Only
the interleaving across batches differs, so it suits callers that keep per-env state by `env_id`: an
off-policy learner filling a replay buffer, a rollout collector.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
from multiprocessing.connection import wait
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import concatenate, iterate

from diagrams.envs.vector import (
    DEFAULT_SPIN_S,
    BatchJoiner,
    EnvBlock,
    adopt_description,
    env_seeds,
    one_description,
    pack_actions,
    poll_soon,
    split,
    start_worker,
    stop_workers,
    unpack_actions,
    worker_ended,
)

_IDLE, _STEPPING, _RETURNED = (
    "idle",
    "stepping",
    "returned",
)  # a batch: not reset yet / sent, not yet returned / with the caller


class AsyncEnvPool:
    """`env_fns` (N, a multiple of `batch_size`) in `workers` processes (1 to N / batch_size; None: one per
    CPU core, at most one per batch), this one included, batches of consecutive envs dealt to them in contiguous runs (this process's first, of
    `local_batches`).
    `async_reset`, `recv` and `send` follow EnvPool's asynchronous API (module docstring); `close` ends the
    workers. `context`: the multiprocessing start method (None: the platform's default); `autoreset_mode`:
    gymnasium's (default next-step), applied to each env as SyncVectorEnv applies it; `spin_s`: how long
    each process polls for its next command or answer before it sleeps (waking a sleeping process is slow
    on virtual machines; 0 for more processes than free cores); `shared_diagram` (default True): a batch of
    kinematic gym.make envs steps as one Drake Diagram (diagrams.envs.shared_diagram), with the same results;
    `local_batches` (None: 1, or all of them with one process): how many batches this process steps itself,
    the rest dealt to the workers. One leaves it time to coordinate: on 2 cores, 12 envs in batches of 4 ran
    faster with one batch here and two in the worker than 16 envs two and two (docs/history.md "Harder tasks").

    `observation_space` and `action_space` are a batch's; `single_observation_space` and
    `single_action_space` one env's.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int | None,
        batch_size: int,
        context: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        spin_s: float = DEFAULT_SPIN_S,
        shared_diagram: bool = True,
        local_batches: int | None = None,
    ):
        self.closed = True  # until the workers run: __del__ then has nothing to close
        if not spin_s >= 0:
            raise ValueError(f"spin_s: expected seconds >= 0, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self.num_envs = len(env_fns)
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"batch_size: expected a positive integer, got {batch_size!r}")
        if self.num_envs == 0 or self.num_envs % batch_size:
            raise ValueError(f"env_fns: expected a positive multiple of batch_size = {batch_size}, got {self.num_envs}")
        self.batch_size = int(batch_size)
        self.batches = [range(start, start + self.batch_size) for start in range(0, self.num_envs, self.batch_size)]
        if workers is None:
            workers = min(len(self.batches), os.cpu_count() or 1)
        if (
            isinstance(workers, bool)
            or not isinstance(workers, (int, np.integer))
            or not 1 <= workers <= len(self.batches)
        ):
            raise ValueError(f"workers: expected an integer from 1 to the {len(self.batches)} batches, got {workers!r}")
        count, workers = len(self.batches), int(workers)
        if local_batches is None:
            local_batches = 1 if workers > 1 else count
        most = count - (workers - 1)  # each worker needs one
        if (
            isinstance(local_batches, bool)
            or not isinstance(local_batches, (int, np.integer))
            or not (1 <= local_batches <= most and (workers > 1 or local_batches == count))
        ):
            expected = f"from 1 to {most}" if workers > 1 else f"{count} (no workers)"
            raise ValueError(f"local_batches: expected an integer {expected}, got {local_batches!r}")
        others = split(count - local_batches, workers - 1) if workers > 1 else []
        runs = [range(0, local_batches)] + [range(local_batches + r.start, local_batches + r.stop) for r in others]
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self._owner = [(w, k) for w, run in enumerate(runs) for k in range(len(run))]  # batch -> (worker, index)
        self._states = [_IDLE] * len(self.batches)
        self._in_flight = [collections.deque() for _ in runs]  # each worker's batches, in the order sent
        self._pending = collections.deque()  # this process's batches with a command: (batch, command, data)
        ctx = multiprocessing.get_context(context)
        self._pipes, self._processes, self._local = [None], [None], []  # indexed by worker; 0 is this process
        self.closed = False
        try:
            for run in runs[1:]:
                name = f"{type(self).__name__}-batches{run.start}-{run.stop - 1}"
                blocks_fns = [[env_fns[i] for i in self.batches[b]] for b in run]
                pipe, process = start_worker(ctx, name, blocks_fns, self.autoreset_mode, self.spin_s, shared_diagram)
                self._pipes.append(pipe)
                self._processes.append(process)
            for b in runs[0]:
                batch_fns = [env_fns[i] for i in self.batches[b]]
                self._local.append(EnvBlock(batch_fns, self.autoreset_mode, bool(shared_diagram), plain=False))
            descriptions = [block.description() for block in self._local]
            for w in range(1, len(runs)):
                ok, value = self._answer(w)
                if not ok:
                    raise value
                descriptions += value
            description = one_description(descriptions, "an AsyncEnvPool")
        except BaseException:
            self.close(terminate=True)
            raise
        adopt_description(self, description, self.batch_size, self.autoreset_mode)
        self._joiners = [BatchJoiner(self.single_observation_space, [self.batch_size]) for _ in self.batches]
        self._next_worker = 0  # where recv looks first, so that no worker's answers wait behind another's

    # -- EnvPool's asynchronous API -------------------------------------------------------------------
    def async_reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None) -> None:
        """Reset every env (env i with seed + i, or seed[i]); each batch's observations come back by recv().
        No batch may be stepping: recv() every answer first."""
        self._check_open()
        stepping = [b for b, state in enumerate(self._states) if state == _STEPPING]
        if stepping:
            raise RuntimeError(f"async_reset: batches {stepping} are still stepping; recv() their answers first")
        seeds = env_seeds(seed, self.num_envs)
        for b, batch in enumerate(self.batches):
            data = {"seeds": seeds[batch.start : batch.stop], "options": options, "mask": None}
            self._send(b, "reset", data)

    def recv(self):
        """The next batch to finish: (observations, rewards, terminated, truncated, info), each batched over
        the batch's envs, whose indices are `info["env_id"]`. After async_reset the rewards are 0 and the flags
        False. Waits for a batch when none has finished. An error raised in a worker is raised here, and its
        batch then waits for send() (its envs as the error left them)."""
        self._check_open()
        waiting = [w for w in range(1, len(self._pipes)) if self._in_flight[w]]
        if not waiting and not self._pending:
            raise RuntimeError("recv: no batch is stepping; async_reset() or send() first")
        ready = [w for w in waiting if self._pipes[w].poll(0)]
        if not ready and self._pending:
            b, value = self._run_local()
        else:
            if not ready:
                ready = self._wait(waiting)
            w = min(ready, key=lambda worker: (worker - self._next_worker) % len(self._pipes))
            self._next_worker = w + 1
            b = self._in_flight[w].popleft()
            self._states[b] = _RETURNED
            ok, value = self._answer(w)
            if not ok:
                raise value
        joiner = self._joiners[b]
        joiner.note_layout(0, value[-1])
        observations = joiner.observations([value[0]])
        if len(value) == 2:  # a reset's answer
            rewards = np.zeros(self.batch_size, dtype=np.float64)
            terminated, truncated = np.zeros(self.batch_size, dtype=np.bool_), np.zeros(self.batch_size, dtype=np.bool_)
        else:
            rewards = np.array(value[1], dtype=np.float64)
            terminated, truncated = np.array(value[2], dtype=np.bool_), np.array(value[3], dtype=np.bool_)
        info = joiner.infos([value[-1]])
        info["env_id"] = np.arange(self.batches[b].start, self.batches[b].stop)
        info["_env_id"] = np.ones(self.batch_size, dtype=np.bool_)
        return observations, rewards, terminated, truncated, info

    def send(self, actions, env_id) -> None:
        """Start the next step of the batch whose envs are `env_id` (as recv() returned them), with `actions`
        (one per env, in env_id's order)."""
        self._check_open()
        ids = np.asarray(env_id).reshape(-1)
        b = int(ids[0]) // self.batch_size if ids.size and 0 <= ids[0] < self.num_envs else -1
        if b < 0 or not np.array_equal(ids, np.arange(self.batches[b].start, self.batches[b].stop)):
            raise ValueError(
                f"env_id: expected the env ids of one batch as recv() returned them (batches of {self.batch_size} "
                f"consecutive envs of {self.num_envs}), got {ids.tolist()!r}"
            )
        if self._states[b] != _RETURNED:
            detail = "is stepping: recv() it first" if self._states[b] == _STEPPING else "needs async_reset() first"
            raise RuntimeError(f"send: batch {b} (envs {ids[0]}-{ids[-1]}) {detail}")
        if not isinstance(actions, np.ndarray) or actions.shape[:1] != (self.batch_size,):
            actions = concatenate(self.single_action_space, list(iterate(self.action_space, actions)), None)
        self._send(b, "step", pack_actions(actions))

    def close(self, timeout: float | None = 10.0, terminate: bool = False) -> None:
        """End the workers once they have answered the steps they were sent (their answers are dropped);
        `terminate` ends them at once."""
        if self.closed:
            return
        self.closed = True
        stop_workers(self._pipes[1:], self._processes[1:], timeout, terminate)
        for block in self._local:
            for env in block.envs:
                env.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    def __del__(self):
        if not getattr(self, "closed", True):
            self.close(terminate=True)

    # -- helpers ------------------------------------------------------------------------------------
    def _send(self, b: int, command: str, data) -> None:
        w, index = self._owner[b]
        if w == 0:
            self._pending.append((b, command, data))
        else:
            try:
                self._pipes[w].send((command, index, data))
            except (BrokenPipeError, ConnectionResetError):
                raise self._ended(w) from None
            self._in_flight[w].append(b)
        self._states[b] = _STEPPING

    def _wait(self, waiting) -> list:
        """The workers among `waiting` with an answer: polled for up to spin_s (poll_soon), then slept on."""
        pipes = [self._pipes[w] for w in waiting]
        ready = set(poll_soon(pipes, self.spin_s) or wait(pipes))
        return [w for w in waiting if self._pipes[w] in ready]

    def _run_local(self):
        """Step (or reset) the first of this process's batches that has a command: (batch, its answer)."""
        b, command, data = self._pending.popleft()
        self._states[b] = _RETURNED
        block = self._local[self._owner[b][1]]
        try:
            if command == "step":
                return b, block.step(unpack_actions(data))
            return b, block.reset(**data)
        except Exception:
            block.forget_layout()
            raise

    def _answer(self, w: int):
        try:
            return self._pipes[w].recv()
        except (EOFError, ConnectionResetError):
            raise self._ended(w) from None

    def _ended(self, w: int) -> RuntimeError:
        return worker_ended(self._processes[w], "a worker of the env pool", "pool")

    def _check_open(self) -> None:
        if self.closed:
            raise gym.error.ClosedEnvironmentError("the AsyncEnvPool is closed")
