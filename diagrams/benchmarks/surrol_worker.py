"""The SurRoL side of `dvrk-sf bench surrol`: one SurRoL gym env stepped in slices, run by SurRoL's interpreter.

It imports only the standard library, numpy and SurRoL (with the gym SurRoL registers its envs with), never this
project, so it runs in SurRoL's own virtual environment. Protocol, one JSON object per line on stdout:

* ``--check``: {"ok": true, "versions": {...}} when surrol, its gym ids and pybullet import, else
  {"ok": false, "missing": MODULE, "error": TEXT}; exit 0 either way.
* ``--env ID --seed N``: the env is made (gym.make, headless: pybullet DIRECT), reset and stepped once untimed, then
  {"ready": true, ...} is printed; each stdin line ``slice SECONDS`` steps it with uniform random actions in its
  action space until SECONDS of env.step time have passed (resets on episode end, timed apart) and prints that
  slice's figures; ``quit`` or the end of stdin closes it.

pybullet and SurRoL print to the C-level stdout, so the protocol writes to a copy of the original stdout and
fd 1 is sent to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# This file's folder holds the bench's own surrol.py: it must not shadow SurRoL's package.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [entry for entry in sys.path if os.path.abspath(entry or os.curdir) != _HERE]


def _protocol_stream():
    stream = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return stream


def check(out) -> None:
    from importlib import import_module, metadata

    for module in ("surrol", "pybullet", "gym", "numpy", "surrol.gym"):
        try:
            import_module(module)
        except Exception as error:  # any failure to import is what the parent reports
            missing = getattr(error, "name", None) or module
            out.write(json.dumps({"ok": False, "missing": missing, "error": f"{type(error).__name__}: {error}"}) + "\n")
            return
    versions = {}
    for distribution in ("surrol", "pybullet", "gym", "numpy"):
        try:
            versions[distribution] = metadata.version(distribution)
        except metadata.PackageNotFoundError:
            versions[distribution] = "unknown"
    out.write(json.dumps({"ok": True, "versions": versions, "python": sys.version.split()[0]}) + "\n")


def _egl_available(pybullet) -> bool:
    """Whether pybullet's EGL renderer plugin loads here (SurRoL loads it in DIRECT mode; without it a camera
    image is drawn by pybullet's software renderer)."""
    import pkgutil

    loader = pkgutil.get_loader("eglRenderer")
    if loader is None:
        return False
    client = pybullet.connect(pybullet.DIRECT)
    try:
        return pybullet.loadPlugin(loader.get_filename(), "_eglRendererPlugin", physicsClientId=client) >= 0
    finally:
        pybullet.disconnect(client)


class CameraCounter:
    """Counts pybullet.getCameraImage calls (SurRoL's camera frames) without changing what they do."""

    def __init__(self, pybullet):
        self.frames = 0
        original = pybullet.getCameraImage

        def counted(*args, **kwargs):
            self.frames += 1
            return original(*args, **kwargs)

        pybullet.getCameraImage = counted


def serve(env_id: str, seed: int, out) -> None:
    import gym
    import numpy as np
    import pybullet
    import surrol.gym  # noqa: F401  registers SurRoL's ids with gym

    egl = _egl_available(pybullet)
    camera = CameraCounter(pybullet)
    np.random.seed(seed)  # SurRoL samples its scenes from numpy's global generator
    env = gym.make(env_id)
    env.seed(seed)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    env.reset()
    env.step(rng.uniform(low, high).astype(np.float32))
    out.write(
        json.dumps(
            {
                "ready": True,
                "env": env_id,
                "action_dim": int(np.prod(env.action_space.shape)),
                "max_episode_steps": getattr(env.spec, "max_episode_steps", None),
                "egl": egl,
            }
        )
        + "\n"
    )
    for line in sys.stdin:
        words = line.split()
        if not words or words[0] == "quit":
            break
        budget = float(words[1])
        steps = resets = step_frames = 0
        step_wall = step_cpu = reset_wall = reset_cpu = 0.0
        while step_wall < budget:
            action = rng.uniform(low, high).astype(np.float32)
            frames, wall, cpu = camera.frames, time.perf_counter(), time.process_time()
            _, _, done, _ = env.step(action)
            step_wall += time.perf_counter() - wall
            step_cpu += time.process_time() - cpu
            step_frames += camera.frames - frames
            steps += 1
            if done:
                wall, cpu = time.perf_counter(), time.process_time()
                env.reset()
                reset_wall += time.perf_counter() - wall
                reset_cpu += time.process_time() - cpu
                resets += 1
        figures = {
            "steps": steps,
            "step_wall_s": step_wall,
            "step_cpu_s": step_cpu,
            "resets": resets,
            "reset_wall_s": reset_wall,
            "reset_cpu_s": reset_cpu,
            "camera_frames": step_frames,
        }
        out.write(json.dumps(figures) + "\n")
    env.close()


def main() -> int:
    out = _protocol_stream()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true")
    parser.add_argument("--env")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if not args.check and not args.env:
        parser.error("expected --check or --env ID (a SurRoL gym id)")
    if args.check:
        check(out)
    else:
        serve(args.env, args.seed, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
