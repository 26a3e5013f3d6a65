"""`dvrk-sf bench envs`: environment steps per second per task and mode, and the memory of a rendered env.

Each figure is env.step() calls per second (gymnasium API, seeded uniform random actions within the
bound, resets included when an episode ends, timed after one warm-up episode reset). Modes:
``kinematic`` / ``multibody`` (PSM; no vision), ``kinematic-analytic``, ``multibody-analytic`` and
``kinematic-rendered`` (ECM; rendered at 320x240). The RSS of one process holding one rendered ECM env
(after 50 steps) is measured in a fresh subprocess. With ``--json`` the last line printed is
``{task: {mode: steps_per_second}}``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np

from dvrk_drake.camera import CameraConfig

# Image size of the rendered-vision figures (the bench size).
RENDERED_SIZE = (320, 240)
PLAN = {
    "psm-reach": ("kinematic", "multibody"),
    "ecm-static": ("kinematic-analytic", "multibody-analytic", "kinematic-rendered"),
    "ecm-active": ("kinematic-analytic", "multibody-analytic", "kinematic-rendered"),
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
    parser.add_argument("--no-rss", action="store_true", help="skip the rendered-env memory figure")


def make_env(task: str, mode_key: str):
    from diagrams.envs import DvrkTaskEnv
    from diagrams.tasks import default_config

    mode, _, vision = mode_key.partition("-")
    config = default_config(task)
    if vision == "rendered":
        config = replace(config, camera=CameraConfig(width=RENDERED_SIZE[0], height=RENDERED_SIZE[1]))
    return DvrkTaskEnv(task, mode=mode, vision=vision or None, config=config)


def steps_per_second(env, steps: int, seed: int, cpu: bool = False):
    """env.step() calls per wall-clock second; with `cpu`, (wall rate, rate per CPU-second of this process)."""
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    episode = 0
    env.reset(seed=seed)
    started, cpu_started = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(low, high))
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    wall = steps / (time.perf_counter() - started)
    return (wall, steps / max(time.process_time() - cpu_started, 1e-9)) if cpu else wall


def rendered_env_rss_mb() -> tuple[float, float]:
    """(current RSS, peak RSS) in MB of a fresh process holding one rendered ECM env."""
    output = subprocess.run([sys.executable, "-c", _RSS_SCRIPT], capture_output=True, text=True, check=True)
    current, peak = (float(v) for v in output.stdout.split()[-2:])
    return current, peak


def run(args) -> int:
    if args.steps < 1 or args.slow_steps < 1:
        print("bench envs: --steps and --slow-steps must be >= 1")
        return 2
    results: dict[str, dict[str, float]] = {}
    for task in args.tasks:
        results[task] = {}
        for mode_key in PLAN[task]:
            env = make_env(task, mode_key)
            steps = args.steps if mode_key in ("kinematic", "kinematic-analytic") else args.slow_steps
            rate, cpu_rate = steps_per_second(env, steps, args.seed, cpu=True)
            results[task][mode_key] = round(rate, 1)
            # The CPU figure (this process's CPU time) is less sensitive to other load on the machine.
            print(f"{task:11s} {mode_key:20s} {rate:9.1f} steps/s  ({steps} steps; {cpu_rate:.1f} per CPU-second)",
                  flush=True)
            env.close()
    if not args.no_rss:
        current, peak = rendered_env_rss_mb()
        print(f"rss of one ecm-static env with rendered vision ({RENDERED_SIZE[0]}x{RENDERED_SIZE[1]}): "
              f"{current:.0f} MB (peak {peak:.0f} MB)")
    if args.json:
        print(json.dumps(results))
    return 0
