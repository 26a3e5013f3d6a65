"""`dvrk-sf bench envs`: environment steps per second per task and mode, and the memory of a rendered env.

Each figure is env.step() calls per second (gymnasium API, seeded uniform random actions within the
bound, resets included when an episode ends, timed after one warm-up episode reset). Modes:
``kinematic`` / ``multibody`` (PSM; no vision), ``kinematic-analytic``, ``multibody-analytic`` and
``kinematic-rendered`` (ECM; rendered at 320x240). The RSS of one process holding one rendered ECM env
(after 50 steps) is measured in a fresh subprocess.

Vector env (``--vector-envs N [N ...]``, default 2; 0 skips it): per task and analytic mode (kinematic,
multibody), the env steps per wall-clock second of `diagrams.envs.make_vector_env` with N envs in W
processes (``--vector-workers``, default min(N, CPU cores): this one and W - 1 workers, each stepping its
block of envs per step, kinematic ones in one shared diagram: diagrams.envs.vector.BatchedVectorEnv), same-step
autoreset so every counted
step is a real env.step, as many vector steps as the mode's single-env figure; and of one env built the
same way (gym.make, normalised) in this process. The one env and the vector envs are timed in 5
interleaved slices each (the machine's speed drifts by tens of per cent within minutes, and so hits them
alike). Their ratio is the vector env's scaling (at most W on W free cores). Process start-up and one
warm-up step are not timed. The processes step in lockstep and this one joins their batches between
steps, a few tenths of a millisecond per step whatever the blocks' size: the ratio falls when the machine
has other load or a block's step is short (1 env of a ~1 ms kinematic step), and more envs per process
amortise it. ``--vector-spin-s`` sets how long each process polls its pipe before sleeping on it
(default diagrams.envs.vector.DEFAULT_SPIN_S). Each line ends with the 1-minute load average.

Controls for the vector env's scaling, timed in the same slices as it and the one env: ``--lockstep K [K ...]``,
K envs in each of W processes (W = ``--vector-workers`` or the CPU cores; each process's envs stepped as the
vector env steps a block, kinematic ones in one shared diagram) stepped round by round in lockstep
through shared counters with nothing else exchanged, the most any lockstep vector env can give on this
machine; ``--free K [K ...]``, the same processes each stepping at its own pace, the machine's throughput
for W processes. A vector env near the lockstep figure loses to the machine's uneven cores, not to its code.
Each ratio is printed with its lowest and highest slice; ``--rounds`` sets the slices (default 5).
``--pool ENVS BATCH`` (repeatable) also times an AsyncEnvPool (diagrams.envs.pool) of ENVS envs in batches of
BATCH in min(ENVS / BATCH, W) processes, each batch resent as soon as it comes back, in the same slices.

Envs in turn (``--in-turn K [K ...]``, default none): per task and analytic mode, the env steps per second of
K gym.make envs stepped one after another in this process, one step each per round, against one such env in
the same interleaved slices: the cost of one process stepping several diagrams; kinematic, also K such envs
stepped together in one shared diagram (diagrams.envs.shared_diagram), as a vector env's block of K envs is.

``--profile`` also splits one step's time by part of the project (IK, safety filter, kinematics, task
systems, station and plant, the env, the simulator's own loop; `diagrams.benchmarks.step_profile`), as
shares of the profiled time, under the key ``MODE-profile``.

With ``--json`` the last line printed is ``{task: {mode: steps_per_second}}``; the vector figures add the
keys ``MODE-gym`` (the one gym.make env), ``MODE-vectorN``, ``MODE-vectorN-ratio`` (a ratio, not steps/s) and
``MODE-vectorN-workers`` (W, a count), ``MODE-vectorN-shared`` (whether this process's block is one shared
diagram), ``MODE-vectorN-ratio-min`` / ``-ratio-max`` (its slices); the same for
``MODE-lockstepK``, ``MODE-freeK`` and ``MODE-poolN-B``; the in-turn figures ``MODE-inturnK``, ``MODE-inturnK-ratio``, ``MODE-sharedK``
and ``MODE-sharedK-ratio``.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

from diagrams.tasks.registry import TASKS
from dvrk_drake.camera import CameraConfig

# Image size of the rendered-vision figures (the bench size).
RENDERED_SIZE = (320, 240)
VECTOR_ROUNDS = 5  # interleaved slices of the vector figures
# Modes per registered task: tasks with a vision option are also timed with rendered vision.
PLAN = {
    name: ("kinematic-analytic", "multibody-analytic", "kinematic-rendered")
    if entry.vision
    else ("kinematic", "multibody")
    for name, entry in TASKS.items()
}

# The peak is the child's own VmHWM: getrusage's ru_maxrss would also count the parent's (bench) memory,
# which Linux folds into a child's maxrss when it execs from the parent's address space.
_RSS_SCRIPT = """
import numpy as np
from diagrams.benchmarks.envs import make_env
env = make_env("ecm-static", "kinematic-rendered")
env.reset(seed=0)
rng = np.random.default_rng(0)
for _ in range(50):
    _, _, terminated, truncated, _ = env.step(rng.uniform(env.action_space.low, env.action_space.high))
    if terminated or truncated:
        env.reset(seed=1)
with open("/proc/self/status") as status:
    kb = {line.split(":")[0]: int(line.split()[1]) for line in status if line.startswith(("VmRSS:", "VmHWM:"))}
print(kb["VmRSS"] / 1024.0, kb["VmHWM"] / 1024.0)
"""


def register(parser):
    parser.add_argument("--json", action="store_true", help="print {task: {mode: steps_per_second}} last")
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per kinematic-analytic figure")
    parser.add_argument("--slow-steps", type=int, default=200, help="timed steps per multibody/rendered figure")
    parser.add_argument("--tasks", nargs="+", default=list(PLAN), choices=list(PLAN))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--task-config",
        metavar="YAML",
        default=None,
        help="task config fields for every task benchmarked (e.g. instrument_contact: distal)",
    )
    parser.add_argument("--no-rss", action="store_true", help="skip the rendered-env memory figure")
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also print where one step's time goes, by part of the project (diagrams.benchmarks.step_profile)",
    )
    parser.add_argument(
        "--vector-envs",
        type=int,
        nargs="+",
        default=[2],
        help="envs of the vector-env figures, one figure per number (0: skip them)",
    )
    parser.add_argument(
        "--vector-workers",
        type=int,
        default=None,
        help="worker processes of a vector env of N envs (default min(N, CPU cores))",
    )
    parser.add_argument(
        "--in-turn",
        type=int,
        nargs="+",
        default=[],
        help="envs stepped in turn in one process, one figure per number (the cost of several diagrams per process)",
    )
    parser.add_argument(
        "--lockstep",
        type=int,
        nargs="+",
        default=[],
        help="envs per process of a lockstep run with nothing exchanged, one figure per number (the vector env's ceiling)",
    )
    parser.add_argument(
        "--free",
        type=int,
        nargs="+",
        default=[],
        help="envs per process of processes stepping at their own pace, one figure per number (the machine's throughput)",
    )
    parser.add_argument(
        "--pool",
        type=int,
        nargs=2,
        action="append",
        default=[],
        metavar=("ENVS", "BATCH"),
        help="an AsyncEnvPool of ENVS envs in batches of BATCH (repeatable): steps/s of envs stepped as each batch returns",
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=VECTOR_ROUNDS,
        help="interleaved slices of the vector, lockstep and in-turn figures",
    )
    parser.add_argument(
        "--vector-spin-s",
        type=float,
        default=None,
        help="seconds each vector-env process polls its pipe before sleeping on it (default: the vector env's)",
    )


def make_env(task: str, mode_key: str, task_config: str | None = None):
    """The benchmark's env of `task` in `mode_key`; `task_config`: a YAML of the task's config fields."""
    from diagrams.envs import DvrkTaskEnv
    from diagrams.pipeline import load_task_config
    from diagrams.tasks import default_config

    mode, _, vision = mode_key.partition("-")
    config = load_task_config(task, task_config) if task_config else default_config(task)
    if vision == "rendered":
        config = replace(config, camera=CameraConfig(width=RENDERED_SIZE[0], height=RENDERED_SIZE[1]))
    return DvrkTaskEnv(task, mode=mode, vision=vision or None, config=config, normalize=False)


def steps_per_second(env, steps: int, seed: int, cpu: bool = False):
    """env.step() calls per wall-clock second; with `cpu`, (wall rate, rate per CPU-second of this process)."""
    runner = _TimedSingle(env, seed)
    cpu_started = time.process_time()
    wall = steps / runner.seconds(steps)
    return (wall, steps / max(time.process_time() - cpu_started, 1e-9)) if cpu else wall


class _TimedSingle:
    """One env stepped with seeded random actions, resets included, timed in slices."""

    def __init__(self, env, seed: int):
        self.env, self.seed, self.episode = env, seed, 0
        self.rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        self.num_envs = 1

    def seconds(self, steps: int) -> float:
        low, high = self.env.action_space.low, self.env.action_space.high
        started = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = self.env.step(self.rng.uniform(low, high))
            if terminated or truncated:
                self.next_episode()
        return time.perf_counter() - started

    def next_episode(self) -> None:
        self.episode += 1
        self.env.reset(seed=self.seed + self.episode)

    def close(self) -> None:
        self.env.close()


class _TimedVector:
    """A vector env (same-step autoreset) stepped with seeded random actions, timed in slices."""

    def __init__(self, vector_env, seed: int):
        self.env, self.num_envs = vector_env, vector_env.num_envs
        self.rng = np.random.default_rng(seed)
        vector_env.reset(seed=seed)
        vector_env.step(self.rng.uniform(vector_env.action_space.low, vector_env.action_space.high))

    def seconds(self, steps: int) -> float:
        low, high = self.env.action_space.low, self.env.action_space.high
        started = time.perf_counter()
        for _ in range(steps):
            self.env.step(self.rng.uniform(low, high))
        return time.perf_counter() - started

    def close(self) -> None:
        self.env.close()


class _TimedPool:
    """An AsyncEnvPool stepped with seeded random actions, each batch resent as soon as it comes back; a slice
    sends `steps` x num_envs env steps' worth of batches and waits for them all, so nothing runs between
    slices."""

    def __init__(self, pool, seed: int):
        self.pool, self.num_envs = pool, pool.num_envs
        self.rng = np.random.default_rng(seed)
        pool.async_reset(seed=seed)
        self.returned = [pool.recv()[4]["env_id"] for _ in pool.batches]

    def seconds(self, steps: int) -> float:
        low, high = self.pool.action_space.low, self.pool.action_space.high
        target, sent, done = steps * self.num_envs, 0, 0
        started = time.perf_counter()
        for env_id in self.returned:
            self.pool.send(self.rng.uniform(low, high), env_id)
            sent += self.pool.batch_size
        self.returned = []
        while done < sent:
            env_id = self.pool.recv()[4]["env_id"]
            done += self.pool.batch_size
            if sent < target:
                self.pool.send(self.rng.uniform(low, high), env_id)
                sent += self.pool.batch_size
            else:
                self.returned.append(env_id)
        return (time.perf_counter() - started) * target / done

    def close(self) -> None:
        self.pool.close()


class _TimedInTurn:
    """Several envs, each stepped as _TimedSingle steps one, one step each in turn per round."""

    def __init__(self, envs, seed: int):
        self.parts = [_TimedSingle(env, seed + 1_000 * k) for k, env in enumerate(envs)]
        self.num_envs = len(self.parts)

    def seconds(self, steps: int) -> float:
        return sum(part.seconds(1) for _ in range(steps) for part in self.parts)

    def close(self) -> None:
        for part in self.parts:
            part.close()


class _TimedShared:
    """The envs of _TimedInTurn (the same seeds, actions and resets), stepped together in one
    diagrams.envs.shared_diagram.SharedDiagram."""

    def __init__(self, envs, seed: int):
        from diagrams.envs.shared_diagram import SharedDiagram

        self.shared = SharedDiagram(envs)  # first: the parts' resets are then its own
        self.parts = _TimedInTurn(envs, seed).parts
        self.num_envs = len(self.parts)

    def seconds(self, steps: int) -> float:
        low, high = self.parts[0].env.action_space.low, self.parts[0].env.action_space.high
        everyone = list(range(self.num_envs))
        started = time.perf_counter()
        for _ in range(steps):
            results = self.shared.step(everyone, [part.rng.uniform(low, high) for part in self.parts])
            for part, (_, _, terminated, truncated, _) in zip(self.parts, results):
                if terminated or truncated:
                    part.next_episode()
        return time.perf_counter() - started

    def close(self) -> None:
        for part in self.parts:
            part.close()


def _block_runner(envs, seed: int):
    """The envs of one process stepped as a vector env's block steps them: in one shared diagram when they
    can be (kinematic), else in turn."""
    from diagrams.envs.shared_diagram import shareable

    return _TimedShared(envs, seed) if shareable(envs) else _TimedInTurn(envs, seed)


_READY, _FAILED = -1, -2  # a child's `done` counter before its first round / after an error


def _paced_child(env_fn, count: int, seed: int, go, done, wake, spin_s: float, free: bool) -> None:
    """A _TimedPaced process: `count` envs stepped once per round (_block_runner), `done` counting the rounds.
    In lockstep round r starts when `go` reaches r; it polls `go` for `spin_s` before it sleeps on `wake`.
    Free, it sleeps on `wake` between slices and runs rounds while `go` is positive. `go` < 0 stops it."""
    try:
        runner = _block_runner([env_fn() for _ in range(count)], seed)
    except BaseException:
        done.value = _FAILED
        raise
    done.value = _READY
    finished = 0
    try:
        while True:
            if not free:
                deadline = time.perf_counter() + spin_s
                while go.value == finished and time.perf_counter() < deadline:
                    pass
            wake.acquire()  # released once per round (lockstep) or slice (free); sleeps here when not yet
            if go.value < 0:
                return
            while True:
                runner.seconds(1)
                finished += 1
                done.value = finished
                if not free or go.value <= 0:
                    break
    except BaseException:
        done.value = _FAILED
        raise
    finally:
        runner.close()


class _TimedPaced:
    """`processes` processes (this one and processes - 1 forked children) each stepping `count` envs per round
    as a vector env's block does (in one shared diagram when kinematic, else in turn); nothing passes between
    them but shared counters.

    Lockstep (`free` False): every process starts round r once this one has set a shared counter, and this
    one ends it when every child has counted it done: what a lockstep vector env of processes x count envs
    with free communication gives here, the ceiling of BatchedVectorEnv's scaling, set by how evenly the
    cores run rather than by the vector env's code. Free: the children run rounds for as long as this one
    takes its slice, each at its own pace: the machine's throughput for that many processes, with no waiting.
    `seconds(steps)` returns the time that steps x num_envs env steps take at the slice's measured rate."""

    def __init__(self, env_fn, count: int, processes: int, seed: int, spin_s: float, free: bool = False):
        context = multiprocessing.get_context("fork")
        self.go = context.RawValue("q", 0)
        self.free = bool(free)
        self.children = []
        self.round = 0
        self.processes = processes
        self.num_envs = count * processes
        self.local = None
        try:
            for child in range(1, processes):
                done, wake = context.RawValue("q", 0), context.Semaphore(0)
                process = context.Process(
                    target=_paced_child,
                    args=(env_fn, count, seed + 1_000_000 * child, self.go, done, wake, spin_s, self.free),
                    name=f"{'free' if self.free else 'lockstep'}-child-{child}",
                    daemon=True,
                )
                process.start()
                self.children.append((process, done, wake))
            self.local = _block_runner([env_fn() for _ in range(count)], seed)
            for process, done, _ in self.children:
                while done.value != _READY:
                    if done.value == _FAILED or not process.is_alive():
                        raise RuntimeError(f"{process.name}: its envs failed to build (its traceback is above)")
                    time.sleep(0.001)
                done.value = 0
        except BaseException:
            self.close()
            raise

    def seconds(self, steps: int) -> float:
        return self._free_seconds(steps) if self.free else self._lockstep_seconds(steps)

    def _lockstep_seconds(self, steps: int) -> float:
        started = time.perf_counter()
        for _ in range(steps):
            self.round += 1
            self.go.value = self.round
            for _, _, wake in self.children:
                wake.release()
            self.local.seconds(1)
            for process, done, _ in self.children:
                self._wait(process, done, lambda: done.value == self.round)
        return time.perf_counter() - started

    def _free_seconds(self, steps: int) -> float:
        before = [done.value for _, done, _ in self.children]
        self.go.value = 1
        started = time.perf_counter()
        for _, _, wake in self.children:
            wake.release()
        self.local.seconds(steps)
        elapsed = time.perf_counter() - started
        rounds = steps + sum(done.value - first for (_, done, _), first in zip(self.children, before))
        self.go.value = 0
        for (process, done, _), first in zip(self.children, before):
            if done.value == _FAILED:
                raise RuntimeError(f"{process.name}: an env step failed (its traceback is above)")
        return elapsed * steps * self.processes / max(rounds, 1)

    @staticmethod
    def _wait(process, done, finished) -> None:
        spins = 0
        while not finished():
            spins += 1
            if done.value == _FAILED or (spins % 65536 == 0 and not process.is_alive()):
                raise RuntimeError(f"{process.name}: an env step failed (its traceback is above)")

    def close(self) -> None:
        self.go.value = -1
        for process, _, wake in self.children:
            wake.release()
            process.join(10.0)
            if process.is_alive():
                process.terminate()
                process.join()
        self.children = []
        if self.local is not None:
            self.local.close()
            self.local = None


def timed_in_slices(timed: dict, steps: int, rounds: int, per_slice: dict | None = None) -> dict:
    """{key: env steps per second} of each runner, `steps` steps each taken in `rounds` interleaved slices;
    `per_slice`, when given, gets {key: [env steps per second of each non-empty slice]}."""
    seconds = dict.fromkeys(timed, 0.0)
    slices = [steps // rounds + (1 if r < steps % rounds else 0) for r in range(rounds)]
    for part in slices:
        for key, runner in timed.items():
            taken = runner.seconds(part) if part else 0.0
            seconds[key] += taken
            if part and per_slice is not None:
                per_slice.setdefault(key, []).append(part * runner.num_envs / max(taken, 1e-12))
    return {key: steps * timed[key].num_envs / max(seconds[key], 1e-12) for key in timed}


def slice_ratio_range(per_slice: dict, key, baseline_key) -> tuple[float, float]:
    """(lowest, highest) ratio of runner `key`'s rate to the baseline's over the slices they shared."""
    ratios = [rate / base for rate, base in zip(per_slice[key], per_slice[baseline_key])]
    return min(ratios), max(ratios)


def in_turn_figures(task: str, mode_key: str, counts, steps: int, seed: int, rounds: int = VECTOR_ROUNDS) -> dict:
    """{'MODE-inturnK': env steps/s of K gym.make envs stepped in turn here, 'MODE-inturnK-ratio': that over one
    such env's} for K in `counts`, timed in `rounds` interleaved slices; kinematic, for K >= 2 also
    'MODE-sharedK' and 'MODE-sharedK-ratio': the same K envs' worth stepped together in one shared diagram."""
    import gymnasium as gym

    import diagrams

    mode = mode_key.partition("-")[0]

    def envs(count):
        return [gym.make(diagrams.ENV_IDS[task], mode=mode) for _ in range(count)]

    timed = {}
    try:
        for count in dict.fromkeys((1, *counts)):  # K = 1 is the baseline itself
            timed[("inturn", count)] = _TimedInTurn(envs(count), seed)
            if mode == "kinematic" and count >= 2:
                timed[("shared", count)] = _TimedShared(envs(count), seed)
        rates = timed_in_slices(timed, steps, rounds)
    finally:
        for runner in timed.values():
            runner.close()
    figures = {}
    for kind, count in timed:
        if count in counts:
            figures[f"{mode_key}-{kind}{count}"] = round(rates[(kind, count)], 1)
            figures[f"{mode_key}-{kind}{count}-ratio"] = round(rates[(kind, count)] / rates[("inturn", 1)], 3)
    return figures


def vector_workers(num_envs: int, workers: int | None) -> int:
    return min(num_envs, workers or os.cpu_count() or 1)


def vector_figures(
    task: str,
    mode_key: str,
    counts,
    steps: int,
    seed: int,
    workers: int | None = None,
    spin_s: float | None = None,
    rounds: int = VECTOR_ROUNDS,
    lockstep=(),
    free=(),
    pools=(),
) -> dict:
    """{'MODE-gym': one gym.make env, 'MODE-vectorN': N envs in vector_workers(N, workers) processes,
    'MODE-vectorN-workers', 'MODE-vectorN-ratio' and its lowest and highest slice ('-ratio-min', '-ratio-max')}
    for N in `counts`, and the same figures 'MODE-lockstepK...' and 'MODE-freeK...' of _TimedPaced with K envs
    in each of vector_workers(cores, workers) processes for K in `lockstep` and `free`, and 'MODE-poolN-B...'
    of an AsyncEnvPool of N envs in batches of B in vector_workers(cores, workers) processes for (N, B) in
    `pools`: `steps` steps of each (vector steps, rounds; a pool's worth of env steps), taken in `rounds`
    interleaved slices so that the machine's drift hits all alike."""
    import functools

    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    import diagrams
    from diagrams.envs import make_vector_env
    from diagrams.envs.pool import AsyncEnvPool
    from diagrams.envs.vector import DEFAULT_SPIN_S

    mode = mode_key.partition("-")[0]
    env_fn = functools.partial(gym.make, diagrams.ENV_IDS[task], mode=mode)
    timed, processes, shared = {}, {}, {}
    try:
        timed["gym"] = _TimedSingle(env_fn(), seed)
        for num_envs in counts:
            key = f"vector{num_envs}"
            processes[key] = vector_workers(num_envs, workers)
            vector_env = make_vector_env(
                task,
                num_envs,
                mode=mode,
                autoreset_mode=AutoresetMode.SAME_STEP,
                workers=processes[key],
                spin_s=spin_s,
            )
            timed[key] = _TimedVector(vector_env, seed)
            shared[key] = vector_env.shares_diagram
        for kind, count in [("lockstep", c) for c in lockstep] + [("free", c) for c in free]:
            key = f"{kind}{count}"
            processes[key] = vector_workers(count * (os.cpu_count() or 1), workers)
            timed[key] = _TimedPaced(
                env_fn,
                count,
                processes[key],
                seed,
                DEFAULT_SPIN_S if spin_s is None else spin_s,
                free=kind == "free",
            )
        for num_envs, batch_size in pools:
            key = f"pool{num_envs}-{batch_size}"
            processes[key] = vector_workers(num_envs // batch_size, workers)
            pool = AsyncEnvPool([env_fn] * num_envs, processes[key], batch_size)
            timed[key] = _TimedPool(pool, seed)
        per_slice: dict = {}
        rates = timed_in_slices(timed, steps, rounds, per_slice)
    finally:
        for runner in timed.values():
            runner.close()
    figures = {f"{mode_key}-gym": round(rates["gym"], 1)}
    for key, process_count in processes.items():
        low, high = slice_ratio_range(per_slice, key, "gym")
        figures[f"{mode_key}-{key}"] = round(rates[key], 1)
        figures[f"{mode_key}-{key}-ratio"] = round(rates[key] / rates["gym"], 3)
        figures[f"{mode_key}-{key}-ratio-min"] = round(low, 3)
        figures[f"{mode_key}-{key}-ratio-max"] = round(high, 3)
        figures[f"{mode_key}-{key}-workers"] = process_count
        if key in shared:
            figures[f"{mode_key}-{key}-shared"] = shared[key]
    return figures


def rendered_env_rss_mb() -> tuple[float, float]:
    """(current RSS, peak RSS) in MB of a fresh process holding one rendered ECM env."""
    output = subprocess.run([sys.executable, "-c", _RSS_SCRIPT], capture_output=True, text=True, check=True)
    current, peak = (float(v) for v in output.stdout.split()[-2:])
    return current, peak


def run(args) -> int:
    if args.steps < 1 or args.slow_steps < 1:
        print("bench envs: --steps and --slow-steps must be >= 1")
        return 2
    if any(count < 0 for count in args.vector_envs):
        print(f"bench envs: --vector-envs must be >= 0, got {args.vector_envs}")
        return 2
    if args.vector_workers is not None and args.vector_workers < 1:
        print(f"bench envs: --vector-workers must be >= 1, got {args.vector_workers}")
        return 2
    if args.vector_spin_s is not None and not args.vector_spin_s >= 0:
        print(f"bench envs: --vector-spin-s must be >= 0, got {args.vector_spin_s}")
        return 2
    if any(count < 1 for count in args.in_turn):
        print(f"bench envs: --in-turn must be >= 1, got {args.in_turn}")
        return 2
    for option, counts in (("--lockstep", args.lockstep), ("--free", args.free)):
        if any(count < 1 for count in counts):
            print(f"bench envs: {option} must be >= 1, got {counts}")
            return 2
    if args.rounds < 1:
        print(f"bench envs: --rounds must be >= 1, got {args.rounds}")
        return 2
    for num_envs, batch_size in args.pool:
        if batch_size < 1 or num_envs < 1 or num_envs % batch_size:
            print(
                f"bench envs: --pool ENVS BATCH: expected ENVS a positive multiple of BATCH >= 1, got {num_envs} {batch_size}"
            )
            return 2
    pools = [tuple(pool) for pool in dict.fromkeys(map(tuple, args.pool))]
    vector_counts = [count for count in dict.fromkeys(args.vector_envs) if count > 0]
    in_turn_counts = list(dict.fromkeys(args.in_turn))
    lockstep_counts = list(dict.fromkeys(args.lockstep))
    free_counts = list(dict.fromkeys(args.free))
    results: dict[str, dict[str, float]] = {}
    for task in args.tasks:
        results[task] = {}
        for mode_key in PLAN[task]:
            env = make_env(task, mode_key, args.task_config)
            steps = args.steps if mode_key in ("kinematic", "kinematic-analytic") else args.slow_steps
            rate, cpu_rate = steps_per_second(env, steps, args.seed, cpu=True)
            results[task][mode_key] = round(rate, 1)
            # The CPU figure (this process's CPU time) is less sensitive to other load on the machine.
            print(
                f"{task:11s} {mode_key:20s} {rate:9.1f} steps/s  ({steps} steps; {cpu_rate:.1f} per CPU-second)",
                flush=True,
            )
            if args.profile:
                from diagrams.benchmarks.step_profile import format_profile, step_profile

                profile = step_profile(env, steps, args.seed)
                results[task][f"{mode_key}-profile"] = profile["shares"]
                print("\n".join(format_profile(task, mode_key, profile)), flush=True)
            env.close()
            if (vector_counts or lockstep_counts or free_counts or pools) and not mode_key.endswith("rendered"):
                figures = vector_figures(
                    task,
                    mode_key,
                    vector_counts,
                    steps,
                    args.seed,
                    args.vector_workers,
                    args.vector_spin_s,
                    args.rounds,
                    lockstep_counts,
                    free_counts,
                    pools,
                )
                results[task].update(figures)
                single = figures[f"{mode_key}-gym"]
                kinds = [("vector", c) for c in vector_counts] + [("lockstep", c) for c in lockstep_counts]
                kinds += [("free", c) for c in free_counts] + [("pool", (n, b)) for n, b in pools]
                for kind, count in kinds:
                    key = f"{mode_key}-{kind}{count[0]}-{count[1]}" if kind == "pool" else f"{mode_key}-{kind}{count}"
                    workers = figures[key + "-workers"]
                    if kind == "vector":
                        shared = ", each one shared diagram" if figures.get(key + "-shared") else ""
                        what = f"vector env of {count} envs in {workers} processes{shared} ({steps} steps each)"
                    elif kind == "lockstep":
                        what = f"{count} envs in each of {workers} processes in lockstep, nothing exchanged ({steps} rounds)"
                    elif kind == "free":
                        what = (
                            f"{count} envs in each of {workers} processes at their own pace (this one {steps} rounds)"
                        )
                    else:
                        what = (
                            f"env pool of {count[0]} envs in batches of {count[1]} in {workers} processes, each "
                            f"batch resent as it returns ({steps} steps of every env)"
                        )
                    print(
                        f"{task:11s} {mode_key:20s} {figures[key]:9.1f} steps/s  {what}; one gym.make env "
                        f"{single:.1f} steps/s; ratio {figures[key + '-ratio']:.2f} (slices "
                        f"{figures[key + '-ratio-min']:.2f}-{figures[key + '-ratio-max']:.2f}); "
                        f"load average {os.getloadavg()[0]:.1f}",
                        flush=True,
                    )
            if in_turn_counts and not mode_key.endswith("rendered"):
                figures = in_turn_figures(task, mode_key, in_turn_counts, steps, args.seed, args.rounds)
                results[task].update(figures)
                for count in in_turn_counts:
                    for kind, how in (("inturn", "stepped in turn"), ("shared", "stepped in one shared diagram")):
                        key = f"{mode_key}-{kind}{count}"
                        if key not in figures:
                            continue
                        print(
                            f"{task:11s} {mode_key:20s} {figures[key]:9.1f} steps/s  {count} envs {how} in one "
                            f"process ({steps} steps each); ratio to one env {figures[key + '-ratio']:.2f}; "
                            f"load average {os.getloadavg()[0]:.1f}",
                            flush=True,
                        )
    if not args.no_rss:
        current, peak = rendered_env_rss_mb()
        print(
            f"rss of one ecm-static env with rendered vision ({RENDERED_SIZE[0]}x{RENDERED_SIZE[1]}): "
            f"{current:.0f} MB (peak {peak:.0f} MB)"
        )
    if args.json:
        print(json.dumps(results))
    return 0
