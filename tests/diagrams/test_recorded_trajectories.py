"""The env steps of today's code, recorded: a faster step must give the same trajectories.

`tests/diagrams/data/recorded_trajectories.npz` holds, per task and mode, steps of seeded in-bound actions
(per episode, drawn: uniform random, the task's oracle plus noise, or a greedy step at the observed goal
that runs into the walls; one in ten zero; resets on episode ends and every EPISODE_CAP steps):
observations, rewards, flags, the distance, the measured joints, the safety filter's intervention counts
and the IK's status. Kinematic steps must match to KINEMATIC_TOLERANCE (bit for bit on
the machine that recorded them; the tolerance covers another BLAS's last bits), multibody to
MULTIBODY_TOLERANCE. Regenerate only for a deliberate change of results:
``.venv/bin/python -m tests.diagrams.test_recorded_trajectories``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagrams.learners.oracles import make_oracle
from diagrams.pipeline import make_env

FIXTURE = Path(__file__).parent / "data" / "recorded_trajectories.npz"
# (task, mode, steps): 1,050 kinematic steps over three tasks, and a short multibody run.
RUNS = (
    ("psm-reach", "kinematic", 350),
    ("psm-reach-around", "kinematic", 350),
    ("psm-gauze-retrieve", "kinematic", 350),
    ("psm-reach", "multibody", 40),
)
EPISODE_CAP = 60  # steps before a forced reset, so every run sees several episodes
KINEMATIC_TOLERANCE = 1e-12
MULTIBODY_TOLERANCE = 1e-9
FLAGS = ("terminated", "truncated", "success", "action_clipped", "collision", "failed", "held")


def record(task: str, mode: str, steps: int, seed: int = 0) -> dict:
    """The run's arrays: float ones (observation, reward, distance, joints) and flags (bools)."""
    env = make_env(task, mode=mode)
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low.astype(float), env.action_space.high.astype(float)
    rows = {name: [] for name in ("observation", "reward", "distance", "joints", "interventions", "ik_status", *FLAGS)}
    oracle = make_oracle(env.task)
    episode = 0
    observation, _ = env.reset(seed=seed * 1000 + episode)
    length, kind = 0, rng.integers(3)
    for _ in range(steps):
        if rng.random() < 0.1:
            action = np.zeros_like(low)
        elif kind == 0:
            action = rng.uniform(low, high)
        elif kind == 1:
            action = np.clip(oracle.act(observation) + 0.3 * rng.uniform(low, high), low, high)
        else:
            action = rng.uniform(low, high)
            action[:3] = np.clip(-np.asarray(observation[:3], float), low[:3], high[:3])
        observation, reward, terminated, truncated, info = env.step(action)
        psm, jaw, _ = env.task.station.measured_joints(env.task.context)
        rows["observation"].append(np.asarray(observation, dtype=float))
        rows["reward"].append(float(reward))
        rows["distance"].append(float(info["distance"]))
        rows["joints"].append(np.r_[psm, jaw])
        rows["interventions"].append(list(env.task.safety.intervention_counts(env.task.context).values()))
        ik_context = env.task.ik.GetMyContextFromRoot(env.task.context)
        rows["ik_status"].append(float(env.task.ik.GetOutputPort("ik_status").Eval(ik_context)[0]))
        values = {"terminated": terminated, "truncated": truncated, **info}
        for flag in FLAGS:
            rows[flag].append(bool(values.get(flag, False)))
        length += 1
        if terminated or truncated or length >= EPISODE_CAP:
            episode += 1
            observation, _ = env.reset(seed=seed * 1000 + episode)
            length, kind = 0, rng.integers(3)
    env.close()
    return {name: np.asarray(values) for name, values in rows.items()}


def _key(task, mode, name):
    return f"{task}/{mode}/{name}"


def write_fixture(path: Path = FIXTURE) -> None:
    arrays = {}
    for task, mode, steps in RUNS:
        for name, values in record(task, mode, steps).items():
            arrays[_key(task, mode, name)] = values
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


@pytest.mark.parametrize("task, mode, steps", RUNS, ids=[f"{t}-{m}" for t, m, _ in RUNS])
def test_steps_match_the_recorded_trajectories(task, mode, steps):
    recorded = np.load(FIXTURE)
    now = record(task, mode, steps)
    tolerance = KINEMATIC_TOLERANCE if mode == "kinematic" else MULTIBODY_TOLERANCE
    for name, values in now.items():
        expected = recorded[_key(task, mode, name)]
        assert values.shape == expected.shape, name
        if values.dtype == bool:
            np.testing.assert_array_equal(values, expected, err_msg=name)
        else:
            np.testing.assert_allclose(values, expected, rtol=0, atol=tolerance, err_msg=name)


if __name__ == "__main__":
    write_fixture()
    print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size} bytes)")
