"""`BatchedVectorEnv`: a gymnasium vector env of N envs stepped by W <= N worker processes.

gymnasium's AsyncVectorEnv runs one process per env in lockstep: each step the main process sends every env
its action, waits for them all and merges their info dicts one env at a time, while the envs wait. With a
short env step (about 1 ms kinematic) the pipe round trips and the merge take a large share of each step,
and 2 envs on 2 cores run barely faster than one. Here each worker holds a gymnasium SyncVectorEnv of its
share of the envs (a contiguous block: env order is kept) and steps them in turn: one message per worker and
step, the per-env work (autoreset, info merge, observation batching) done in the workers in parallel, and
the main process only joins W batched results.

Env i is the same env as env i of gymnasium's sync vector env of the same env_fns: `reset(seed=s)` seeds
it with s + i, the autoreset mode is gymnasium's, and observations, rewards, flags and infos (keys, masks,
dtypes) are those the sync vector env returns. One assumption: a given info key holds values of one type
across the envs (as this project's envs do); the batches' dtypes then agree and joining them is exact.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.reduction
import traceback
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import CloudpickleWrapper, batch_space, concatenate, iterate


def split(num_envs: int, workers: int) -> list[range]:
    """The contiguous block of env indices of each worker, sizes differing by at most one."""
    if not 1 <= workers <= num_envs:
        raise ValueError(f"workers: expected 1 to num_envs = {num_envs}, got {workers!r}")
    size, extra = divmod(num_envs, workers)
    starts = [w * size + min(w, extra) for w in range(workers + 1)]
    return [range(starts[w], starts[w + 1]) for w in range(workers)]


def join_infos(parts: Sequence[dict], sizes: Sequence[int]) -> dict:
    """The vector info of all envs from those of consecutive blocks of `sizes` envs (gymnasium's layout:
    key -> batched values, ``_key`` -> bool mask, nested dicts alike), as gymnasium's `_add_info` would
    have built it env by env. A block without a key contributes zeros (None for objects) and False."""
    total = sum(sizes)
    keys = [key for key in dict.fromkeys(key for part in parts for key in part) if not _is_mask(key, parts)]
    joined: dict[str, Any] = {}
    for key in keys:
        present = [part.get(key) for part in parts]
        first = next(value for value in present if value is not None)
        if isinstance(first, dict):
            joined[key] = join_infos([value or {} for value in present], sizes)
        else:
            joined[key] = _join_arrays(present, first, sizes, total)
        joined[f"_{key}"] = np.concatenate(
            [part.get(f"_{key}", np.zeros(size, dtype=np.bool_)) for part, size in zip(parts, sizes)]
        )
    return joined


def _is_mask(key: str, parts: Sequence[dict]) -> bool:
    return key.startswith("_") and any(key[1:] in part for part in parts)


def _join_arrays(present, first: np.ndarray, sizes, total: int) -> np.ndarray:
    if all(value is not None and value.dtype == first.dtype for value in present):
        return np.concatenate(present)
    # Some block lacks the key (or, against the assumption, has another dtype): fill a fresh array as
    # _add_info does, the first block's dtype and shape, zeros (None for objects) where no env had the key.
    if first.dtype == object:
        joined = np.full(total, None, dtype=object)
    else:
        joined = np.zeros((total, *first.shape[1:]), dtype=first.dtype)
    start = 0
    for value, size in zip(present, sizes):
        if value is not None:
            joined[start : start + size] = value
        start += size
    return joined


def _worker(pipe, parent_pipe, env_fns: CloudpickleWrapper, autoreset_mode: AutoresetMode) -> None:
    parent_pipe.close()
    envs = None
    try:
        envs = SyncVectorEnv(env_fns.fn, copy=False, autoreset_mode=autoreset_mode)
        pipe.send((True, (envs.single_observation_space, envs.single_action_space, envs.metadata, envs.render_mode)))
        while True:
            command, data = pipe.recv()
            if command == "close":
                pipe.send((True, None))
                break
            try:
                if command == "step":
                    result = envs.step(data)
                elif command == "reset":
                    result = envs.reset(**data)
                elif command == "call":
                    name, args, kwargs = data
                    result = envs.call(name, *args, **kwargs)
                elif command == "set_attr":
                    result = envs.set_attr(*data)
                else:
                    raise ValueError(f"unknown command {command!r}")
                pipe.send((True, result))
            except Exception as error:  # handed to the main process, which raises it
                pipe.send((False, _portable(error)))
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass
    except Exception as error:  # e.g. the envs failed to build
        pipe.send((False, _portable(error)))
    finally:
        if envs is not None:
            envs.close()
        pipe.close()


def _portable(error: Exception) -> Exception:
    """The worker's exception with its traceback in the message, or a RuntimeError if it cannot be pickled."""
    detail = "".join(traceback.format_exception(error))
    try:
        copy = type(error)(f"{error}\n\nin the vector env's worker process:\n{detail}")
        multiprocessing.reduction.ForkingPickler.dumps(copy)
        return copy
    except Exception:  # not rebuildable or not picklable
        return RuntimeError(f"{type(error).__name__}: {error}\n\nin the vector env's worker process:\n{detail}")


class BatchedVectorEnv(gym.vector.VectorEnv):
    """N envs (`env_fns`) in `workers` processes, each stepping its block of envs per step (module docstring).

    `context`: the multiprocessing start method (None: the platform's default); `autoreset_mode`: gymnasium's
    (default next-step). `reset`, `step`, `call`, `get_attr`, `set_attr`, `render` and `close` behave as
    gymnasium's AsyncVectorEnv's.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int,
        context: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ):
        self.num_envs = len(env_fns)
        self.blocks = split(self.num_envs, int(workers))
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.closed = True
        ctx = multiprocessing.get_context(context)
        self._pipes, self._processes = [], []
        for block in self.blocks:
            parent, child = ctx.Pipe()
            process = ctx.Process(
                target=_worker,
                name=f"{type(self).__name__}-envs{block.start}-{block.stop - 1}",
                args=(child, parent, CloudpickleWrapper([env_fns[i] for i in block]), self.autoreset_mode),
                daemon=True,
            )
            process.start()
            child.close()
            self._pipes.append(parent)
            self._processes.append(process)
        self.closed = False
        try:
            spaces = self._receive_all()
            observation_space, action_space, metadata, render_mode = spaces[0]
            if any(other[:2] != (observation_space, action_space) for other in spaces[1:]):
                raise ValueError("the envs of a BatchedVectorEnv must all have the same observation and action space")
        except BaseException:
            self.close(terminate=True)
            raise
        self.single_observation_space, self.single_action_space = observation_space, action_space
        self.observation_space = batch_space(observation_space, self.num_envs)
        self.action_space = batch_space(action_space, self.num_envs)
        self.metadata = dict(metadata, autoreset_mode=self.autoreset_mode)
        self.render_mode = render_mode
        self._sizes = [len(block) for block in self.blocks]
        self._observations = None  # the last batch of each worker (a masked reset keeps the others')

    # -- gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"If seeds are passed as a list the length must match num_envs={self.num_envs} "
                    f"but got length={len(seeds)}."
                )
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is not None and not (isinstance(mask, np.ndarray) and mask.shape == (self.num_envs,) and mask.any()):
            raise ValueError(f"options['reset_mask']: expected a bool array of shape ({self.num_envs},) with a True")
        asked = []
        for w, block in enumerate(self.blocks):
            block_options = dict(options)
            if mask is not None:
                if not mask[block.start : block.stop].any():
                    if self._observations is None:
                        raise ValueError("options['reset_mask']: the first reset must reset every env")
                    continue  # no env of this block resets: it keeps its observations
                block_options["reset_mask"] = mask[block.start : block.stop]
            self._send(w, "reset", {"seed": seeds[block.start : block.stop], "options": block_options or None})
            asked.append(w)
        results = dict(zip(asked, self._receive(asked)))
        observations = [results[w][0] if w in results else self._observations[w] for w in range(len(self.blocks))]
        infos = [results[w][1] if w in results else {} for w in range(len(self.blocks))]
        self._observations = observations
        return self._join_observations(observations), join_infos(infos, self._sizes)

    def step(self, actions):
        if not isinstance(actions, np.ndarray) or actions.shape[:1] != (self.num_envs,):
            actions = concatenate(self.single_action_space, list(iterate(self.action_space, actions)), None)
        for w, block in enumerate(self.blocks):
            self._send(w, "step", actions[block.start : block.stop])
        results = self._receive_all()
        self._observations = [result[0] for result in results]
        return (
            self._join_observations(self._observations),
            np.concatenate([result[1] for result in results]),
            np.concatenate([result[2] for result in results]),
            np.concatenate([result[3] for result in results]),
            join_infos([result[4] for result in results], self._sizes),
        )

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        for w in range(len(self.blocks)):
            self._send(w, "call", (name, args, kwargs))
        return tuple(value for result in self._receive_all() for value in result)

    def get_attr(self, name: str) -> tuple[Any, ...]:
        return self.call(name)

    def set_attr(self, name: str, values: list[Any] | tuple[Any, ...] | object) -> None:
        if not isinstance(values, (list, tuple)):
            values = [values] * self.num_envs
        if len(values) != self.num_envs:
            raise ValueError(
                f"Values must be a list or tuple with length equal to the number of environments. "
                f"Got `{len(values)}` values for {self.num_envs} environments."
            )
        for w, block in enumerate(self.blocks):
            self._send(w, "set_attr", (name, list(values[block.start : block.stop])))
        self._receive_all()

    def render(self):
        return self.call("render")

    def close_extras(self, timeout: float | None = 10.0, terminate: bool = False) -> None:
        if not terminate:
            for pipe in self._pipes:
                try:
                    pipe.send(("close", None))
                    pipe.recv()
                except (EOFError, BrokenPipeError, OSError):
                    pass
        for process in self._processes:
            process.join(None if terminate else timeout)
            if process.is_alive():
                process.terminate()
                process.join()
        for pipe in self._pipes:
            pipe.close()

    def __del__(self):
        if not getattr(self, "closed", True):
            self.close(terminate=True)

    # -- helpers ------------------------------------------------------------------------------------
    def _join_observations(self, observations):
        if isinstance(self.single_observation_space, gym.spaces.Box):
            return np.concatenate(observations)
        items = [item for batch, size in zip(observations, self._sizes) for item in self._items(batch, size)]
        return concatenate(self.single_observation_space, items, None)

    def _items(self, batch, size):
        return iterate(batch_space(self.single_observation_space, size), batch)

    def _send(self, worker: int, command: str, data) -> None:
        if self.closed:
            raise gym.error.ClosedEnvironmentError("the BatchedVectorEnv is closed")
        self._pipes[worker].send((command, data))

    def _receive_all(self) -> list:
        return self._receive(range(len(self.blocks)))

    def _receive(self, workers) -> list:
        results, error = [], None
        for w in workers:  # read every answer before raising, so no pipe is left with one pending
            ok, value = self._pipes[w].recv()
            if ok:
                results.append(value)
            elif error is None:
                error = value
        if error is not None:
            raise error
        return results
