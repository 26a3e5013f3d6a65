"""`BatchedVectorEnv`: a gymnasium vector env of N envs stepped by W <= N worker processes.

gymnasium's AsyncVectorEnv runs one process per env in lockstep: each step the main process sends every env
its action, waits for them all and merges their info dicts one env at a time while the envs wait, and each
info crosses the pipe as a pickle of small numpy arrays (tens of thousands of instructions each). With a
short env step (about 1 ms kinematic) that overhead is a large share of each step and 2 envs on 2 cores
run barely faster than one. Here W processes step N envs in contiguous blocks (env order is kept): this
process steps the first block while W - 1 worker processes step theirs, one message per worker and step;
results come back as lists of Python numbers, which pickle cheaply and convert back to the same values, an
info's layout (keys, dtypes, shapes) is sent only when it changes, and each batched array is built once.
What is left per step (the pipe round trip, joining the batches: a few tenths of a millisecond) is paid
once per step whatever the block size, so more envs per process amortise it.

A block of kinematic task envs (gym.make's, two or more) steps as subsystems of one Drake Diagram under one
Simulator (diagrams.envs.shared_diagram): one advance per step for the block instead of one per env, which also
spares the cost of one process stepping several diagrams in turn (caches, per-call work).

Env i is the same env, stepped the same way, as env i of gymnasium's SyncVectorEnv of the same env_fns:
`reset(seed=s)` seeds it with s + i, autoreset follows gymnasium's modes, and observations, rewards, flags
and infos (keys, order, masks, dtypes) are the sync vector env's. A step whose envs' infos do not all have
the same keys and value types (an episode end with same-step autoreset, a masked reset) is merged by
gymnasium's own VectorEnv._add_info, env by env.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.reduction
import time
import traceback
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import CloudpickleWrapper, batch_space, concatenate, iterate

from diagrams.envs.shared_diagram import SharedDiagram, shareable

DEFAULT_SPIN_S = 0.002  # covers a kinematic step and the caller's own work between steps


def split(num_envs: int, workers: int) -> list[range]:
    """The contiguous block of env indices of each worker, sizes differing by at most one."""
    if not 1 <= workers <= num_envs:
        raise ValueError(f"workers: expected 1 to num_envs = {num_envs}, got {workers!r}")
    size, extra = divmod(num_envs, workers)
    starts = [w * size + min(w, extra) for w in range(workers + 1)]
    return [range(starts[w], starts[w + 1]) for w in range(workers)]


# -- values as Python numbers ----------------------------------------------------------------------


def poll_soon(pipes, spin_s: float) -> list:
    """The pipes among `pipes` with something to read, polled without sleeping for up to `spin_s` seconds;
    [] when none has by then (the caller then sleeps on them).

    Waking a process that sleeps on a pipe is slow on virtual machines, and lockstep stepping pays it every
    step; a process that expects its answer within a step polls first (docs/history.md, "Envs and the ecosystem", has the measurement)."""
    ready = [pipe for pipe in pipes if pipe.poll(0)]
    if ready or spin_s <= 0:
        return ready
    deadline = time.perf_counter() + spin_s
    while time.perf_counter() < deadline:
        ready = [pipe for pipe in pipes if pipe.poll(0)]
        if ready:
            return ready
    return []


def receive_soon(pipe, spin_s: float):
    """pipe.recv(), first polling the pipe for up to `spin_s` seconds (poll_soon)."""
    poll_soon([pipe], spin_s)
    return pipe.recv()


def listable(dtype: np.dtype) -> bool:
    """Whether tolist() and np.array(..., dtype) give back the same values (bool, integers, floats <= 64 bit)."""
    return dtype.kind in "biuf" and dtype.itemsize <= 8


def nested_array(values: list, dtype: np.dtype, shape: tuple) -> np.ndarray:
    """The (len(values), *shape) array of nested lists (np.array alone drops zero-length trailing axes)."""
    array = np.array(values, dtype=dtype)
    return array if 0 not in shape else array.reshape((len(values), *shape))


def pack_actions(actions: np.ndarray):
    """A block's actions for the pipe: ('L', nested lists, dtype, shape of one) when lists keep their values,
    else ('A', the array)."""
    if listable(actions.dtype):
        return ("L", actions.tolist(), actions.dtype, actions.shape[1:])
    return ("A", actions)


def unpack_actions(packed) -> np.ndarray:
    return packed[1] if packed[0] == "A" else nested_array(*packed[1:])


def _info_spec(key: str, value):
    """How gymnasium's _add_info batches `value` when it starts the key's array: ('s', dtype, numpy scalar?)
    for a scalar, ('a', dtype, shape) for an array; None for anything else (objects, dicts, final_obs)."""
    kind = type(value)
    if key == "final_obs":
        return None
    if kind in (bool, int, float):
        return ("s", np.dtype(kind), False)
    if issubclass(kind, np.number) and listable(np.dtype(kind)):
        return ("s", np.dtype(kind), True)
    if isinstance(value, np.ndarray) and listable(value.dtype):
        return ("a", value.dtype, value.shape)
    return None


def _plain(value, spec):
    if spec[0] == "a":
        return value.tolist()
    return value.item() if spec[2] else value


def _restore(value, spec):
    if spec[0] == "a":
        return nested_array([value], spec[1], spec[2])[0]
    return spec[1].type(value) if spec[2] else value


# -- a worker's envs -------------------------------------------------------------------------------


class EnvBlock:
    """The envs of one worker, reset and stepped as gymnasium's SyncVectorEnv does them (autoreset included),
    each call's results packed for the pipe."""

    def __init__(self, env_fns, autoreset_mode: AutoresetMode, shared_diagram: bool = True, plain: bool = True):
        self.envs = [env_fn() for env_fn in env_fns]
        self.plain = plain  # values as Python numbers, for a pipe; the main process's own block keeps numpy's
        self._layout_cache = {}
        self.mode = autoreset_mode
        self.shared = SharedDiagram(self.envs) if shared_diagram and shareable(self.envs) else None
        self.autoreset = [False] * len(self.envs)
        self.observations = [None] * len(self.envs)
        self._layout = None  # the last info layout sent
        first = self.envs[0]
        for env in self.envs[1:]:
            if env.observation_space != first.observation_space or env.action_space != first.action_space:
                raise ValueError(
                    "env_fns: every env must have the first one's observation and action space "
                    f"({first.observation_space}, {first.action_space}), got ({env.observation_space}, {env.action_space})"
                )
        self.observation_space = first.observation_space
        self.batch_action_space = batch_space(first.action_space, len(self.envs))
        self._box = isinstance(self.observation_space, gym.spaces.Box) and listable(self.observation_space.dtype)

    def description(self):
        first = self.envs[0]
        return first.observation_space, first.action_space, dict(first.metadata), first.render_mode

    def reset(self, seeds, options, mask):
        stages = [None] * len(self.envs)  # per env: the info dicts _add_info takes in turn, or None
        for i, env in enumerate(self.envs):
            if mask is None or mask[i]:
                self.observations[i], info = env.reset(seed=seeds[i], options=options)
                self.autoreset[i] = False
                stages[i] = [info]
        return self._observations(), self._infos(stages)

    def step(self, actions):
        actions = list(iterate(self.batch_action_space, actions))
        resetting = [self.mode == AutoresetMode.NEXT_STEP and ended for ended in self.autoreset]
        stepped = None
        if self.shared is not None:  # all of them in one advance; the resets follow it, which they overwrite
            indices = [i for i in range(len(self.envs)) if not resetting[i]]
            for i in indices:
                self._check_steppable(i)
            stepped = dict(zip(indices, self.shared.step(indices, [actions[i] for i in indices])))
        rewards, terminated, truncated, stages = [], [], [], []
        for i, env in enumerate(self.envs):
            if resetting[i]:
                self.observations[i], info = env.reset()
                reward, ended, cut = 0.0, False, False
            elif stepped is not None:
                self.observations[i], reward, ended, cut, info = stepped[i]
            else:
                self._check_steppable(i)
                self.observations[i], reward, ended, cut, info = env.step(actions[i])
            stage = [info]
            if self.mode == AutoresetMode.SAME_STEP and (ended or cut):
                final = {"final_obs": self.observations[i], "final_info": info}
                self.observations[i], info = env.reset()
                stage = [final, info]
            # As SyncVectorEnv stores them: into float64 and bool arrays.
            rewards.append(float(reward))
            terminated.append(bool(ended))
            truncated.append(bool(cut))
            self.autoreset[i] = bool(ended) or bool(cut)
            stages.append(stage)
        return self._observations(), rewards, terminated, truncated, self._infos(stages)

    def _check_steppable(self, i: int) -> None:
        if self.mode == AutoresetMode.DISABLED and self.autoreset[i]:
            raise AssertionError(f"env {i} stepped after its episode ended (autoreset mode disabled)")

    def call(self, name, args, kwargs):
        results = []
        for env in self.envs:
            function = env.get_wrapper_attr(name)
            results.append(function(*args, **kwargs) if callable(function) else function)
        return results

    def set_attr(self, name, values):
        for env, value in zip(self.envs, values):
            env.set_wrapper_attr(name, value)

    def forget_layout(self) -> None:
        """Send the layout with the next infos (the last ones may not have reached the main process)."""
        self._layout = None

    def _observations(self):
        if self._box:
            dtype = self.observation_space.dtype
            if not self.plain:
                return ("L", [np.array(observation, dtype=dtype) for observation in self.observations])
            return ("L", [np.asarray(observation, dtype=dtype).tolist() for observation in self.observations])
        return ("A", list(self.observations))

    def _infos(self, stages):
        """('L', layout or None (unchanged), columns) when every env has one info with the same keys and value
        types, the columns holding each key's values (as Python numbers when they cross a pipe); else
        ('A', stages)."""
        if all(stage is not None and len(stage) == 1 for stage in stages):
            layouts = [self._layout_of(stage[0]) for stage in stages]
            layout = layouts[0]
            if all(spec is not None for _, spec in layout) and all(other == layout for other in layouts[1:]):
                if self.plain:
                    columns = [[_plain(stage[0][key], spec) for stage in stages] for key, spec in layout]
                else:
                    columns = [[stage[0][key] for stage in stages] for key, _ in layout]
                sent = None if layout == self._layout else layout
                self._layout = layout
                return ("L", sent, columns)
        return ("A", stages)

    def _layout_of(self, info: dict):
        """The (key, _info_spec) pairs of one info, from a cache keyed by its keys and value types; the arrays'
        dtypes and shapes, which their type does not fix, are compared each time."""
        signature = (tuple(info), tuple(map(type, info.values())))
        cached = self._layout_cache.get(signature)
        if cached is not None:
            layout, arrays = cached
            if all(info[key].dtype == dtype and info[key].shape == shape for key, dtype, shape in arrays):
                return layout
        layout = tuple((key, _info_spec(key, value)) for key, value in info.items())
        arrays = tuple((key, spec[1], spec[2]) for key, spec in layout if spec is not None and spec[0] == "a")
        if len(self._layout_cache) >= 64:  # envs whose keys vary from step to step
            self._layout_cache.clear()
        self._layout_cache[signature] = (layout, arrays)
        return layout


def _worker(
    pipe,
    parent_pipe,
    env_fns: CloudpickleWrapper,
    autoreset_mode: AutoresetMode,
    spin_s: float = 0.0,
    shared_diagram: bool = True,
) -> None:
    """A worker process: `env_fns.fn` lists the env_fns of each of its blocks; each command names its block."""
    parent_pipe.close()
    blocks = []
    try:
        for block_fns in env_fns.fn:
            blocks.append(EnvBlock(block_fns, autoreset_mode, shared_diagram))
        pipe.send((True, [block.description() for block in blocks]))
        while True:
            command, index, data = receive_soon(pipe, spin_s)
            if command == "close":
                pipe.send((True, None))
                break
            block = blocks[index]
            try:
                if command == "step":
                    result = block.step(unpack_actions(data))
                elif command == "reset":
                    result = block.reset(**data)
                elif command == "call":
                    result = block.call(*data)
                elif command == "set_attr":
                    result = block.set_attr(*data)
                else:
                    raise ValueError(f"unknown command {command!r}")
                pipe.send((True, result))
            except Exception as error:  # handed to the main process, which raises it
                block.forget_layout()
                pipe.send((False, _portable(error)))
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass
    except Exception as error:  # e.g. the envs failed to build
        pipe.send((False, _portable(error)))
    finally:
        for block in blocks:
            for env in block.envs:
                env.close()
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


def start_worker(ctx, name: str, blocks_fns: list, autoreset_mode: AutoresetMode, spin_s: float, shared_diagram: bool):
    """A daemon _worker process holding one EnvBlock per list of env_fns in `blocks_fns`: (our pipe end, process)."""
    parent, child = ctx.Pipe()
    process = ctx.Process(
        target=_worker,
        name=name,
        args=(child, parent, CloudpickleWrapper(blocks_fns), autoreset_mode, spin_s, bool(shared_diagram)),
        daemon=True,
    )
    process.start()
    child.close()
    return parent, process


def stop_workers(pipes, processes, timeout: float | None, terminate: bool) -> None:
    """Ask each worker to close (it first answers what it was sent, answers dropped here), wait `timeout` for
    it and end it if it is still running; `terminate` ends them at once (SIGTERM)."""
    if not terminate:
        for pipe in pipes:
            try:
                pipe.send(("close", 0, None))
                while pipe.poll(timeout):  # until the worker's end closes: its last answer is close's
                    pipe.recv()
            except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
                pass
    for process in processes:
        if terminate:
            process.terminate()
        process.join(None if terminate else timeout)
        if process.is_alive():
            process.terminate()
            process.join()
    for pipe in pipes:
        pipe.close()


def worker_ended(process, who: str, owner: str) -> RuntimeError:
    """The error for a worker process found ended (`who`: what it was for `owner`), with its exit code."""
    process.join(1.0)
    return RuntimeError(
        f"{process.name}, {who}, has ended (exit code {process.exitcode}); close this {owner} and make a new one"
    )


def one_description(descriptions: list, owner: str):
    """The blocks' common (observation space, action space, metadata, render mode), from each block's
    EnvBlock.description(); a ValueError naming `owner` ("a BatchedVectorEnv") when their spaces differ."""
    first = descriptions[0]
    if any(other[:2] != first[:2] for other in descriptions[1:]):
        raise ValueError(f"the envs of {owner} must all have the same observation and action space")
    return first


def adopt_description(target, description, batch_size: int, autoreset_mode) -> None:
    """Give `target` (a BatchedVectorEnv or an AsyncEnvPool) one env's spaces as `single_observation_space` and
    `single_action_space`, a batch of `batch_size` of them as `observation_space` and `action_space`, and the
    metadata (with `autoreset_mode`) and render mode of `description` (one_description's)."""
    observation_space, action_space, metadata, render_mode = description
    target.single_observation_space, target.single_action_space = observation_space, action_space
    target.observation_space = batch_space(observation_space, batch_size)
    target.action_space = batch_space(action_space, batch_size)
    target.metadata = dict(metadata, autoreset_mode=autoreset_mode)
    target.render_mode = render_mode


def env_seeds(seed, num_envs: int) -> list:
    """One seed per env as gymnasium's vector envs take them: None, seed + i, or a list of num_envs seeds."""
    if seed is None:
        return [None] * num_envs
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + i for i in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(
            f"If seeds are passed as a list the length must match num_envs={num_envs} but got length={len(seeds)}."
        )
    return seeds


# -- the vector env --------------------------------------------------------------------------------


class BatchedVectorEnv(gym.vector.VectorEnv):
    """N envs (`env_fns`) in `workers` processes, each stepping its block of envs per step (module docstring);
    the first block is this process's: it steps while the worker processes step theirs, so W processes keep
    W cores busy (no process only waits).

    `context`: the multiprocessing start method (None: the platform's default); `autoreset_mode`: gymnasium's
    (default next-step). `spin_s`: how long each process polls its pipe before it sleeps on it (receive_soon;
    a worker between steps, this process for the workers' answers); 0 sleeps at once, for more processes
    than free cores, where polling takes a core from the others. `shared_diagram` (default True): a block of
    two or more kinematic task envs made by gym.make steps as one Drake Diagram (diagrams.envs.shared_diagram), one
    simulator advance per step for the block, with the same results. `reset`, `step`, `call`, `get_attr`,
    `set_attr`, `render` and `close` behave as gymnasium's AsyncVectorEnv's.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        workers: int,
        context: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        spin_s: float = DEFAULT_SPIN_S,
        shared_diagram: bool = True,
    ):
        self.closed = True  # until the workers run: __del__ then has nothing to close
        if not spin_s >= 0:
            raise ValueError(f"spin_s: expected seconds >= 0, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self.num_envs = len(env_fns)
        self.blocks = split(self.num_envs, int(workers))
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        ctx = multiprocessing.get_context(context)
        self._local = None
        self._pipes, self._processes = [None], [None]  # indexed by block; block 0 is stepped here
        for block in self.blocks[1:]:
            name = f"{type(self).__name__}-envs{block.start}-{block.stop - 1}"
            block_fns = [[env_fns[i] for i in block]]
            pipe, process = start_worker(ctx, name, block_fns, self.autoreset_mode, self.spin_s, shared_diagram)
            self._pipes.append(pipe)
            self._processes.append(process)
        self.closed = False
        try:
            self._local = EnvBlock(
                [env_fns[i] for i in self.blocks[0]], self.autoreset_mode, bool(shared_diagram), plain=False
            )
            descriptions = [self._local.description()]
            for answer in self._receive(range(1, len(self.blocks))):
                descriptions += answer
            description = one_description(descriptions, "a BatchedVectorEnv")
        except BaseException:
            self.close(terminate=True)
            raise
        adopt_description(self, description, self.num_envs, self.autoreset_mode)
        self._joiner = BatchJoiner(self.single_observation_space, [len(block) for block in self.blocks])
        self._observations = None  # each block's last packed observations (a masked reset keeps some)

    @property
    def shares_diagram(self) -> bool:
        """Whether this process's block of envs steps as one shared diagram (the workers' blocks are built the
        same way from the same kind of env_fns)."""
        return self._local.shared is not None

    # -- gymnasium API ------------------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        seeds = env_seeds(seed, self.num_envs)
        options = None if options is None else dict(options)  # the envs get the rest, as in SyncVectorEnv
        mask = None if options is None else options.pop("reset_mask", None)
        if mask is not None:
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_):
                raise TypeError(f"`options['reset_mask']` must be a numpy bool array, got {mask!r}")
            if mask.shape != (self.num_envs,) or not mask.any():
                raise ValueError(f"`options['reset_mask']` must have shape ({self.num_envs},) and a True value")
            if self._observations is None and not mask.all():
                raise ValueError("`options['reset_mask']`: the first reset must reset every env")
        asked = [w for w, block in enumerate(self.blocks) if mask is None or mask[block.start : block.stop].any()]
        data = {
            w: {
                "seeds": seeds[block.start : block.stop],
                "options": options,
                "mask": None if mask is None else mask[block.start : block.stop].tolist(),
            }
            for w, block in enumerate(self.blocks)
        }
        answers = dict(zip(asked, self._ask(asked, "reset", data)))
        observations = [answers[w][0] if w in answers else self._observations[w] for w in range(len(self.blocks))]
        infos = [
            answers[w][1] if w in answers else ("A", [None] * len(self.blocks[w])) for w in range(len(self.blocks))
        ]
        self._observations = observations
        return self._joiner.observations(observations), self._joiner.infos(infos)

    def step(self, actions):
        if not isinstance(actions, np.ndarray) or actions.shape[:1] != (self.num_envs,):
            actions = concatenate(self.single_action_space, list(iterate(self.action_space, actions)), None)
        data = {0: actions[: self.blocks[0].stop]}
        for w, block in enumerate(self.blocks[1:], start=1):
            data[w] = pack_actions(actions[block.start : block.stop])
        answers = self._ask(range(len(self.blocks)), "step", data)
        self._observations = [answer[0] for answer in answers]
        return (
            self._joiner.observations(self._observations),
            np.array([reward for answer in answers for reward in answer[1]], dtype=np.float64),
            np.array([flag for answer in answers for flag in answer[2]], dtype=np.bool_),
            np.array([flag for answer in answers for flag in answer[3]], dtype=np.bool_),
            self._joiner.infos([answer[4] for answer in answers]),
        )

    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple[Any, ...]:
        everyone = range(len(self.blocks))
        answers = self._ask(everyone, "call", dict.fromkeys(everyone, (name, args, kwargs)))
        return tuple(value for answer in answers for value in answer)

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
        data = {w: (name, list(values[block.start : block.stop])) for w, block in enumerate(self.blocks)}
        self._ask(range(len(self.blocks)), "set_attr", data)

    def render(self):
        return self.call("render")

    def close_extras(self, timeout: float | None = 10.0, terminate: bool = False) -> None:
        stop_workers(self._pipes[1:], self._processes[1:], timeout, terminate)
        if self._local is not None:
            for env in self._local.envs:
                env.close()

    def __del__(self):
        if not getattr(self, "closed", True):
            self.close(terminate=True)

    # -- helpers ------------------------------------------------------------------------------------
    def _ask(self, blocks, command: str, data: dict) -> list:
        """`command` with data[w] to each block w in `blocks` (the workers first, so they run while this
        process does block 0's); the answers in that order. Every answer is read before an error is raised."""
        if self.closed:
            raise gym.error.ClosedEnvironmentError("the BatchedVectorEnv is closed")
        workers = [w for w in blocks if w > 0]
        for w in workers:
            try:
                self._pipes[w].send((command, 0, data[w]))
            except (BrokenPipeError, ConnectionResetError):
                raise self._ended(w) from None
        local, error = None, None
        if 0 in blocks:
            try:
                if command == "step":
                    local = self._local.step(data[0])
                elif command == "reset":
                    local = self._local.reset(**data[0])
                elif command == "call":
                    local = self._local.call(*data[0])
                else:
                    local = self._local.set_attr(*data[0])
            except Exception as exception:  # raised once the workers' answers are read
                self._local.forget_layout()
                error = exception
        if local is not None and command in ("step", "reset"):
            self._joiner.note_layout(0, local[-1])
        try:
            answers = self._receive(workers, command)
        finally:
            if error is not None:
                raise error
        return [local] + answers if 0 in blocks else answers

    def _ended(self, w: int) -> RuntimeError:
        block = self.blocks[w]
        who = f"the vector env's worker for envs {block.start}-{block.stop - 1}"
        return worker_ended(self._processes[w], who, "vector env")

    def _receive(self, workers, command: str | None = None) -> list:
        answers, error = [], None
        for w in workers:  # read every answer before raising, so no pipe is left with one pending
            try:
                ok, value = receive_soon(self._pipes[w], self.spin_s)
            except (EOFError, ConnectionResetError):
                raise self._ended(w) from None
            if ok and command in ("step", "reset"):
                self._joiner.note_layout(w, value[-1])
            if ok:
                answers.append(value)
            elif error is None:
                error = value
        if error is not None:
            raise error
        return answers


class BatchJoiner:
    """Batched observations and infos from the packets of consecutive blocks of envs (`blocks`: their sizes);
    it keeps each block's last info layout, which a block sends only when it changes."""

    def __init__(self, observation_space, sizes: Sequence[int]):
        self.single_observation_space = observation_space
        self.sizes = list(sizes)
        self.num_envs = sum(self.sizes)  # for gymnasium's _add_info
        self.layouts = [None] * len(self.sizes)

    _add_info = gym.vector.VectorEnv._add_info  # it reads only num_envs

    def note_layout(self, block: int, infos_packet) -> None:
        """Keep the info layout a block sent as soon as it arrives (even when another block's error then stops
        the step): the block sends each layout once and its later packets rely on it."""
        if infos_packet[0] == "L" and infos_packet[1] is not None:
            self.layouts[block] = infos_packet[1]

    def observations(self, packed):
        items = [item for kind, batch in packed for item in batch]
        if all(kind == "L" for kind, _ in packed):
            return nested_array(items, self.single_observation_space.dtype, self.single_observation_space.shape)
        return concatenate(self.single_observation_space, items, None)

    def infos(self, packed) -> dict:
        """The vector info of all envs from the blocks' packets: built key by key when every packet is a
        column packet of one layout, else by gymnasium's _add_info over each env's info dicts in turn."""
        layout = self.layouts[0]
        if all(packet[0] == "L" for packet in packed) and all(other == layout for other in self.layouts):
            info = {}
            every = np.ones(self.num_envs, dtype=np.bool_)
            for k, (key, spec) in enumerate(layout):
                values = [value for packet in packed for value in packet[2][k]]
                info[key] = nested_array(values, spec[1], spec[2] if spec[0] == "a" else ())
                info[f"_{key}"] = every.copy()
            return info
        info, first = {}, 0
        for block, packet in enumerate(packed):
            for i, stage in enumerate(self._stages(block, packet), start=first):
                for part in stage or ():
                    info = self._add_info(info, part, i)
            first += self.sizes[block]
        return info

    def _stages(self, block: int, packet) -> list:
        if packet[0] == "A":
            return packet[1]
        layout, columns = self.layouts[block], packet[2]
        return [
            [{key: _restore(column[j], spec) for (key, spec), column in zip(layout, columns)}]
            for j in range(self.sizes[block])
        ]
