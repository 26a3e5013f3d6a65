"""`dvrk-sf bench surrol`: env steps per second of this project's tasks and SurRoL's matching ones, side by side.

This project's side: ``gym.make(id, mode=MODE)`` of each task in this process (gymnasium API, the normalised
action space). SurRoL's side: ``gym.make(id)`` of the matching SurRoL env (its old gym API, headless: pybullet
DIRECT) in a subprocess of the interpreter given by ``--python``, running `diagrams.benchmarks.surrol_worker`,
which imports only the standard library, numpy and SurRoL. Both step with seeded uniform random actions within
their action space and reset when an episode ends.

Only env.step is timed, on each side in its own process: wall time (time.perf_counter) and CPU time of that
process (time.process_time, less sensitive to other load on the machine; it counts every thread of the process,
the renderer's included). Resets are timed apart and reported per reset, because the episodes differ in length
(SurRoL's 50 steps, ActiveTrack 500; this project's 50 to 800) and would otherwise weigh differently per step.
Each task's sides (every mode and SurRoL) take ``--seconds`` of stepping each in turn, ``--rounds`` times, the
order reversed every other round, so the machine's drift and other load fall on all alike; a figure is the
median over rounds with its lowest and highest round, and a ratio (this project over SurRoL, so above 1 means
this project is ahead, CPU included) is taken within each round. Setup (env construction, the first reset and
one step) is not timed.

Modes: ``kinematic``, ``multibody``, and for the tasks with a vision option (ECM static and active tracking)
``kinematic-rendered`` / ``multibody-rendered``: the camera image rendered at SurRoL's ECM camera size
(SURROL_CAMERA) instead of the analytic camera model the plain modes use. SurRoL's StaticTrack and ActiveTrack
render their camera's segmentation mask at every step; the SurRoL figures count those frames per step.

With ``--json`` the last line printed is ``{task: {"surrol-env": ID, "surrol": FIGURES, MODE: FIGURES}}``,
FIGURES holding ``steps_per_s`` / ``cpu_s_per_step`` (median, ``_min``, ``_max``), ``reset_ms``, ``steps``, and
for a mode ``ratio`` / ``cpu_ratio`` (with ``_min``, ``_max``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import statistics
import subprocess
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np


def surrol_matches() -> dict:
    """This project's task -> SurRoL's gym id of the matching task (TaskEntry.surrol_id), read live."""
    from diagrams.tasks.registry import TASKS

    return {name: entry.surrol_id for name, entry in TASKS.items() if entry.surrol_id is not None}


MODES = ("kinematic", "multibody", "kinematic-rendered", "multibody-rendered")
DEFAULT_MODES = "kinematic,multibody"
SURROL_CAMERA = (256, 256)  # SurRoL's ECM camera image (width, height)
WORKER = Path(__file__).with_name("surrol_worker.py")
CHECK_TIMEOUT_S = 120.0
INSTALL_HINT = (
    "install SurRoL in a virtual environment of its own and pass its interpreter: python3.11 -m venv VENV; "
    'VENV/bin/pip install "numpy==1.23.5" "gym==0.23.1" pybullet scipy pandas imageio '
    '"opencv-python==4.11.0.86" roboticstoolbox-python; VENV/bin/pip install -e SURROL_CHECKOUT '
    "(SurRoL's code needs numpy < 1.24 and gym's 4-tuple step API); then --python VENV/bin/python"
)


def register(parser):
    parser.add_argument("--python", help="the interpreter of a virtual environment with SurRoL installed")
    parser.add_argument("--tasks", nargs="+", default=list(surrol_matches()), choices=list(surrol_matches()))
    parser.add_argument(
        "--modes",
        default=DEFAULT_MODES,
        help=f"comma-separated modes of this project's envs, of {', '.join(MODES)} (default {DEFAULT_MODES}); "
        "the rendered ones apply to the tasks with a vision option",
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="seconds of env.step per side per round")
    parser.add_argument("--rounds", type=int, default=5, help="rounds of interleaved slices per task")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object last")


class SurrolUnavailable(Exception):
    """The interpreter given cannot run SurRoL's side; the message says what is missing."""


@dataclass
class Slice:
    """One side's figures over one slice of stepping."""

    steps: int
    step_wall_s: float
    step_cpu_s: float
    resets: int = 0
    reset_wall_s: float = 0.0
    reset_cpu_s: float = 0.0
    camera_frames: int = 0

    @property
    def steps_per_s(self) -> float:
        return self.steps / max(self.step_wall_s, 1e-12)

    @property
    def cpu_s_per_step(self) -> float:
        return self.step_cpu_s / max(self.steps, 1)


class ProjectSide:
    """One of this project's registered envs (gym.make of its gym id) stepped in this process; `task` is its
    registry entry."""

    def __init__(self, task, mode_key: str, seed: int):
        import gymnasium as gym

        mode, _, vision = mode_key.partition("-")
        options = {"mode": mode}
        if vision == "rendered":
            config = task.default_config()
            width, height = SURROL_CAMERA
            options.update(
                vision="rendered", config=replace(config, camera=replace(config.camera, width=width, height=height))
            )
        self.env = gym.make(task.env_id, **options)
        self.seed, self.episode = seed, 0
        self.rng = np.random.default_rng(seed)
        self.low, self.high = self.env.action_space.low, self.env.action_space.high
        self.env.reset(seed=seed)
        self._step()  # untimed: the first step builds what the simulator caches

    def _step(self) -> bool:
        _, _, terminated, truncated, _ = self.env.step(self.rng.uniform(self.low, self.high).astype(np.float32))
        return terminated or truncated

    def slice(self, seconds: float) -> Slice:
        figures = Slice(0, 0.0, 0.0)
        while figures.step_wall_s < seconds:
            wall, cpu = time.perf_counter(), time.process_time()
            done = self._step()
            figures.step_wall_s += time.perf_counter() - wall
            figures.step_cpu_s += time.process_time() - cpu
            figures.steps += 1
            if done:
                self.episode += 1
                wall, cpu = time.perf_counter(), time.process_time()
                self.env.reset(seed=self.seed + self.episode)
                figures.reset_wall_s += time.perf_counter() - wall
                figures.reset_cpu_s += time.process_time() - cpu
                figures.resets += 1
        return figures

    def close(self) -> None:
        self.env.close()


def _worker_environment() -> dict:
    environment = dict(os.environ)
    # One BLAS thread, as this process runs (diagrams.cli pins it), so neither side's CPU time counts idle spinners.
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        environment[name] = "1"
    environment.pop("PYTHONPATH", None)  # SurRoL's interpreter must not see this project's packages
    return environment


def _stderr_tail(stream, lines: int = 15) -> str:
    stream.seek(0)
    return "".join(stream.read().decode(errors="replace").splitlines(keepends=True)[-lines:])


class SurrolSide:
    """SurRoL's env `env_id`, stepped by surrol_worker.py in a subprocess of `python`."""

    def __init__(self, python: str, env_id: str, seed: int):
        self.env_id = env_id
        self.errors = tempfile.TemporaryFile()  # pybullet's and SurRoL's chatter, shown only on a failure
        self.process = subprocess.Popen(
            [python, str(WORKER), "--env", env_id, "--seed", str(seed)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.errors,
            text=True,
            env=_worker_environment(),
            cwd=tempfile.gettempdir(),
        )
        self.ready = self._reply()

    def _reply(self) -> dict:
        line = self.process.stdout.readline()
        if not line:
            self.process.wait(10.0)
            raise RuntimeError(
                f"SurRoL's {self.env_id} worker exited ({self.process.returncode}); its last output:\n"
                + _stderr_tail(self.errors)
            )
        return json.loads(line)

    def slice(self, seconds: float) -> Slice:
        self.process.stdin.write(f"slice {seconds!r}\n")
        self.process.stdin.flush()
        return Slice(**self._reply())

    def close(self) -> None:
        if self.process.poll() is None:
            try:
                self.process.stdin.write("quit\n")
                self.process.stdin.close()
                self.process.wait(30.0)
            except (BrokenPipeError, subprocess.TimeoutExpired):
                self.process.kill()
                self.process.wait()
        self.errors.close()


def check_surrol(python: str | None) -> dict:
    """The versions SurRoL's interpreter `python` reports; SurrolUnavailable naming what is missing."""
    if not python:
        raise SurrolUnavailable(f"--python is required: {INSTALL_HINT}")
    resolved = shutil.which(python)
    if resolved is None:
        raise SurrolUnavailable(f"--python {python}: no such executable; {INSTALL_HINT}")
    try:
        done = subprocess.run(
            [resolved, str(WORKER), "--check"],
            capture_output=True,
            text=True,
            timeout=CHECK_TIMEOUT_S,
            env=_worker_environment(),
            cwd=tempfile.gettempdir(),
        )
    except subprocess.TimeoutExpired:
        raise SurrolUnavailable(f"--python {python}: importing surrol took over {CHECK_TIMEOUT_S:.0f} s") from None
    except OSError as error:
        raise SurrolUnavailable(f"--python {python}: cannot run it ({error}); {INSTALL_HINT}") from None
    lines = done.stdout.strip().splitlines()
    try:
        report = json.loads(lines[-1])
    except (IndexError, ValueError):
        output = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise SurrolUnavailable(
            f"--python {python}: not a Python interpreter that can run the check (exit {done.returncode}: "
            f"{' | '.join(output) or 'no output'}); {INSTALL_HINT}"
        ) from None
    if not report.get("ok"):
        raise SurrolUnavailable(
            f"--python {python} cannot import {report.get('missing')} ({report.get('error')}); {INSTALL_HINT}"
        )
    return report


def interleaved(sides: dict, seconds: float, rounds: int) -> dict:
    """{key: [Slice of each round]}: every side takes `seconds` of stepping in turn, `rounds` times, the order
    reversed every other round."""
    slices = {key: [] for key in sides}
    for round_index in range(rounds):
        order = list(sides) if round_index % 2 == 0 else list(sides)[::-1]
        for key in order:
            slices[key].append(sides[key].slice(seconds))
    return slices


def _spread(values, name: str) -> dict:
    return {name: statistics.median(values), f"{name}_min": min(values), f"{name}_max": max(values)}


def summary(slices) -> dict:
    """Median and range over rounds of steps/s and CPU seconds per step, and the mean reset time (ms)."""
    resets = sum(s.resets for s in slices)
    figures = {
        **_spread([s.steps_per_s for s in slices], "steps_per_s"),
        **_spread([s.cpu_s_per_step for s in slices], "cpu_s_per_step"),
        "reset_ms": 1e3 * sum(s.reset_wall_s for s in slices) / resets if resets else None,
        "steps": sum(s.steps for s in slices),
    }
    frames = sum(s.camera_frames for s in slices)
    if frames:
        figures["camera_frames_per_step"] = frames / figures["steps"]
    return figures


def ratios(project, surrol) -> dict:
    """This project over SurRoL within each round: steps/s, and CPU seconds per step inverted (above 1: cheaper)."""
    return {
        **_spread([p.steps_per_s / s.steps_per_s for p, s in zip(project, surrol)], "ratio"),
        **_spread([s.cpu_s_per_step / p.cpu_s_per_step for p, s in zip(project, surrol)], "cpu_ratio"),
    }


def parse_modes(text: str) -> list[str]:
    modes = [mode.strip() for mode in text.split(",") if mode.strip()]
    unknown = [mode for mode in modes if mode not in MODES]
    if not modes or unknown:
        raise ValueError(f"--modes: expected a comma-separated list of {', '.join(MODES)}, got {text!r}")
    return list(dict.fromkeys(modes))


def _line(label: str, figures: dict) -> str:
    reset = f"; {figures['reset_ms']:.0f} ms per reset" if figures["reset_ms"] is not None else ""
    frames = figures.get("camera_frames_per_step")
    camera = f"; {frames:.2f} camera frames per step" if frames else ""
    return (
        f"  {label:20s} {figures['steps_per_s']:9.1f} steps/s [{figures['steps_per_s_min']:.1f}-"
        f"{figures['steps_per_s_max']:.1f}]  {1e3 * figures['cpu_s_per_step']:8.3f} ms CPU per step "
        f"[{1e3 * figures['cpu_s_per_step_min']:.3f}-{1e3 * figures['cpu_s_per_step_max']:.3f}]"
        f"  ({figures['steps']} steps{reset}{camera})"
    )


def table(results: dict) -> list[str]:
    """The figures as a Markdown table, one row per task and mode."""
    rows = [
        "| task (SurRoL) | mode | this project steps/s | SurRoL steps/s | ratio | this project CPU ms/step | "
        "SurRoL CPU ms/step | CPU ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, figures in results.items():
        surrol = figures["surrol"]
        for mode in MODES:
            if mode not in figures:
                continue
            mine = figures[mode]
            rows.append(
                f"| {task} ({figures['surrol-env']}) | {mode} | {mine['steps_per_s']:,.1f} "
                f"[{mine['steps_per_s_min']:,.1f}–{mine['steps_per_s_max']:,.1f}] | {surrol['steps_per_s']:,.1f} "
                f"[{surrol['steps_per_s_min']:,.1f}–{surrol['steps_per_s_max']:,.1f}] | {mine['ratio']:.2f} "
                f"[{mine['ratio_min']:.2f}–{mine['ratio_max']:.2f}] | {1e3 * mine['cpu_s_per_step']:.3f} | "
                f"{1e3 * surrol['cpu_s_per_step']:.3f} | {mine['cpu_ratio']:.2f} "
                f"[{mine['cpu_ratio_min']:.2f}–{mine['cpu_ratio_max']:.2f}] |"
            )
    return rows


def compare_task(task: str, modes, python: str, seconds: float, rounds: int, seed: int) -> dict:
    """The figures of `task` in each of `modes` that applies to it and of its SurRoL match, timed interleaved."""
    from diagrams.tasks.registry import get_task

    entry = get_task(task)  # the one lookup of the command line's task name
    applicable = [mode for mode in modes if not mode.endswith("-rendered") or entry.vision]
    sides = {}
    try:
        for mode in applicable:
            sides[mode] = ProjectSide(entry, mode, seed)
        sides["surrol"] = surrol = SurrolSide(python, surrol_matches()[task], seed)
        slices = interleaved(sides, seconds, rounds)
    finally:
        for side in sides.values():
            side.close()
    results = {"surrol-env": surrol_matches()[task], "surrol": summary(slices["surrol"])}
    results["surrol"]["egl"] = surrol.ready.get("egl")
    for mode in applicable:
        results[mode] = {**summary(slices[mode]), **ratios(slices[mode], slices["surrol"])}
    return results


def run(args) -> int:
    try:
        modes = parse_modes(args.modes)
    except ValueError as error:
        print(f"bench surrol: {error}")
        return 2
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        print(f"bench surrol: --seconds: expected a positive number of seconds, got {args.seconds}")
        return 2
    if args.rounds < 1:
        print(f"bench surrol: --rounds: expected an integer >= 1, got {args.rounds}")
        return 2
    try:
        report = check_surrol(args.python)
    except SurrolUnavailable as error:
        print(f"bench surrol: {error}")
        return 2
    versions = ", ".join(f"{name} {version}" for name, version in report["versions"].items())
    print(f"SurRoL side: Python {report['python']} ({versions}); load average {os.getloadavg()[0]:.2f}", flush=True)
    results = {}
    for task in args.tasks:
        results[task] = compare_task(task, modes, args.python, args.seconds, args.rounds, args.seed)
        print(f"{task} against SurRoL's {surrol_matches()[task]} ({args.rounds} rounds of {args.seconds:g} s each):")
        for mode in MODES:
            if mode in results[task]:
                figures = results[task][mode]
                print(
                    _line(mode, figures) + f"  ratio {figures['ratio']:.2f} [{figures['ratio_min']:.2f}-"
                    f"{figures['ratio_max']:.2f}], CPU ratio {figures['cpu_ratio']:.2f}"
                )
        print(_line("SurRoL", results[task]["surrol"]) + f"  load average {os.getloadavg()[0]:.2f}", flush=True)
    print("\n".join(table(results)))
    if args.json:
        print(json.dumps(results))
    return 0
