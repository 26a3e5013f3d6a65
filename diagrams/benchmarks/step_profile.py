"""Where one env step goes: `step_profile(env, steps, seed)` profiles env.step() (cProfile, seeded random
actions, resets excluded from the timing window) and splits the step's time by the part of the project that
spent it. Each Python function's own time is charged to its source file, and each C function's (numpy, torch,
) to the Python file that called it, proportionally to the calls from each caller, except pydrake's C++
methods (AdvanceTo's own work: scheduling, the plant, its solver), which form a part of their own; files are then grouped into the parts of `PARTS`. Profiling slows the Python
side several fold, so the split is a share, not a timing: the timings are `bench envs` without `--profile`.
"""

from __future__ import annotations

import cProfile
import pstats

import numpy as np

# (label, path fragments of the files it holds), first match wins.
PARTS = (
    ("IK (dvrk_drake.ik)", ("dvrk_drake/ik.py",)),
    ("safety filter (dvrk_drake.safety)", ("dvrk_drake/safety.py",)),
    ("analytic kinematics (dvrk_drake.kinematics, smallvec)", ("dvrk_drake/kinematics.py", "dvrk_drake/smallvec.py")),
    ("contact checks (dvrk_drake.contact)", ("dvrk_drake/contact.py",)),
    ("station and plant (dvrk_drake.station, plant)", ("dvrk_drake/station.py", "dvrk_drake/plant.py")),
    ("task systems (diagrams.tasks)", ("diagrams/tasks/",)),
    ("gymnasium env (diagrams.envs)", ("diagrams/envs/task_env.py",)),
    ("pydrake's Python side", ("pydrake/",)),
    ("numpy", ("numpy/",)),
)
DRAKE = "Drake's C++ (AdvanceTo's own work: scheduling, the plant, its solver, the calls into Python systems)"
OTHER = "other"


def _part(filename: str) -> str:
    path = filename.replace("\\", "/")
    for label, fragments in PARTS:
        if any(fragment in path for fragment in fragments):
            return label
    return OTHER


def step_profile(env, steps: int, seed: int) -> dict:
    """{part label: share of the profiled step time}, plus 'steps' and 'profiled_ms_per_step'."""
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    env.reset(seed=seed)
    profiler = cProfile.Profile()
    episode = 0
    for _ in range(steps):
        action = rng.uniform(low, high)
        profiler.enable()
        _, _, terminated, truncated, _ = env.step(action)
        profiler.disable()
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    stats = pstats.Stats(profiler).stats  # {(file, line, name): (cc, nc, tottime, cumtime, callers)}
    charged: dict[str, float] = {}
    for (filename, _, name), (_, _, own, _, callers) in stats.items():
        if filename == "~" and "pydrake" in name:
            charged[DRAKE] = charged.get(DRAKE, 0.0) + own
            continue
        if filename != "~":
            charged[_part(filename)] = charged.get(_part(filename), 0.0) + own
            continue
        calls = sum(entry[1] for entry in callers.values()) if callers else 0
        for (caller_file, _, _), entry in (callers or {}).items():
            part = _part(caller_file) if caller_file != "~" else OTHER
            charged[part] = charged.get(part, 0.0) + own * (entry[1] / calls if calls else 0.0)
        if not callers:
            charged[OTHER] = charged.get(OTHER, 0.0) + own
    total = sum(charged.values())
    labels = [label for label, _ in PARTS] + [DRAKE, OTHER]
    shares = {label: charged.get(label, 0.0) / total for label in labels} if total > 0 else {}
    return {"shares": shares, "steps": int(steps), "profiled_ms_per_step": 1e3 * total / max(steps, 1)}


def format_profile(task: str, mode_key: str, profile: dict) -> list[str]:
    lines = [
        f"{task:11s} {mode_key:20s} time split of one step ({profile['steps']} profiled steps, "
        f"{profile['profiled_ms_per_step']:.2f} ms per step under the profiler):"
    ]
    for label, share in sorted(profile["shares"].items(), key=lambda item: -item[1]):
        if share >= 0.005:
            lines.append(f"    {100 * share:5.1f} %  {label}")
    return lines
