"""Contact measured by Drake in multibody mode (dvrk_drake.contact): the plant applies no contact force and
sees no pair, and the measured event agrees with the analytic capsule sweep on scripted motions (the tool
driven into the wall or down onto the pad registers, the oracles' episodes touch nothing)."""

from __future__ import annotations

import numpy as np
import pytest

from diagrams.envs import DvrkTaskEnv
from diagrams.learners.oracles import make_oracle
from diagrams.tasks.psm_scene import box_distance, capsule_sweep
from dvrk_drake.contact import ContactStation
from dvrk_drake.station import GEOMETRY_QUERY


@pytest.fixture(scope="module")
def around():
    return DvrkTaskEnv("psm-reach-around", mode="multibody", normalize=False)


@pytest.fixture(scope="module")
def retrieve():
    return DvrkTaskEnv("psm-gauze-retrieve", mode="multibody", normalize=False)


def run(env, policy, seed, steps=None):
    """Steps `policy(observation)` to the end of the episode (or `steps` steps); returns per step the info
    and whether the analytic capsule, swept from the tip's previous position to its new one, touched a box."""
    task = env.task
    c = task.config
    observation, _ = env.reset(seed=seed)
    tip, rows = task.jaw_tip(), []
    while True:
        observation, _, terminated, truncated, info = env.step(policy(observation))
        previous, tip = tip, task.jaw_tip()
        points = capsule_sweep(previous, tip, c.tool_radius, c.tool_length)
        analytic = any(float(np.min(box_distance(points, box))) < c.tool_radius for box in task.boxes())
        rows.append((info, analytic))
        if terminated or truncated or len(rows) == steps:
            return rows


def test_multibody_scene_tasks_measure_contact_on_the_collision_geometry(around, retrieve):
    for env, bodies in ((around, [1]), (retrieve, [6])):
        task = env.task
        assert isinstance(task.station, ContactStation) and task.station.HasOutputPort(GEOMETRY_QUERY)
        contact = task.task_system.measured_contact
        # Shaft, the wrist's three cylinders... the instrument: roll, wrist-pitch (2), wrist-yaw, two fingers.
        assert len(contact.instrument) == 6
        assert [len(body) for body in contact.bodies] == bodies  # the wall; the tray (plate, pad, four walls)
    kinematic = DvrkTaskEnv("psm-reach-around", normalize=False).task
    assert kinematic.task_system.measured_contact is None and not kinematic.station.HasOutputPort(GEOMETRY_QUERY)


def test_the_tool_driven_into_the_wall_registers_as_the_analytic_check_does(around):
    task = around.task
    for seed in (1, 5):
        rows = run(around, lambda o: np.clip(-o[:3], task.spec.low, task.spec.high), seed)
        assert [info["collision"] for info, _ in rows] == [analytic for _, analytic in rows]
        assert rows[-1][0]["failed"] and rows[-1][0]["contacts"] == 1 and len(rows) < 30


def test_the_tool_driven_down_onto_the_pad_registers_and_the_plant_does_not_stop_it(retrieve):
    task = retrieve.task
    # 18 steps of 4 mm from 64 mm above the pad: the tip ends 8 mm into the tray, the analytic capsule
    # (10 mm tall) still in the pad (deeper, it leaves the pad while the true shaft still pierces it).
    rows = run(retrieve, lambda o: np.array([0.0, 0.0, -0.004, -1.0]), seed=6, steps=18)
    touching = [info["collision"] for info, _ in rows]
    assert touching == [analytic for _, analytic in rows]
    assert any(touching) and rows[-1][0]["contacts"] == sum(touching) and not rows[-1][0]["failed"]
    # No contact force: the tip went on through the pad (the plant holds no collision geometry, so it runs no
    # contact query), and the only pairs SceneGraph reports are the instrument's.
    assert task.jaw_tip()[2] < task.plant_config.scene.pad_top_z - 0.005
    station = task.station
    assert station.plant.num_collision_geometries() == 0
    query = station.GetOutputPort(GEOMETRY_QUERY).Eval(station.GetMyContextFromRoot(task.context))
    assert task.task_system.measured_contact.touched(query).tolist() == [True]
    instrument = set(task.task_system.measured_contact.instrument)
    pairs = query.ComputePointPairPenetration()
    assert pairs and all((pair.id_A in instrument) != (pair.id_B in instrument) for pair in pairs)


def test_the_oracles_touch_nothing_in_multibody_mode(around, retrieve):
    for env, seed in (
        (around, 4),
        (retrieve, 6),
        (DvrkTaskEnv("psm-needle-pick", mode="multibody", normalize=False), 2),
    ):
        rows = run(env, make_oracle(env.task).act, seed)
        assert rows[-1][0]["success"] and rows[-1][0]["contacts"] == 0
        assert not any(analytic for _, analytic in rows)


def test_a_box_after_the_drawn_ones_must_be_one_of_the_trays(retrieve):
    task = retrieve.task
    rng = np.random.default_rng(0)
    start, gauze = np.array(task.config.start_tip_xyz), np.array([0.55, 0.0, task.gauze_z])
    other = np.array([0.55, 0.0, 0.70, 0.01, 0.01, 0.01, 0.0])
    with pytest.raises(ValueError, match="tray"):
        task.start_episode(rng, start, gauze + [0, 0, 0.03], gauze, [other])
