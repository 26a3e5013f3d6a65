"""End to end: the PSM reach task diagram, unchanged, on the hardware station (through the task's
``station_factory`` switch, `diagrams.real.make_task_on_hardware`) against two fake dVRK arms
(PSM1 and ECM) in separate processes, run in real time."""

import numpy as np
import pytest

from diagrams.real import make_task_on_hardware, open_arms
from diagrams.tasks.config import PsmReachConfig
from diagrams.tasks.psm_reach import PsmReachTask
from dvrk_drake.hardware_station import HardwareStation, start_hardware
from dvrk_drake.station import Station
from tests.dvrk_drake.fake_rig import crtk_scenario, start_fake

pytestmark = pytest.mark.realtime  # against a fake dVRK on the wall clock


def test_psm_reach_runs_unchanged_on_the_hardware_station():
    rig = crtk_scenario(ecm=True)
    assert isinstance(PsmReachTask(PsmReachConfig()).station, Station), "the default stays the simulated station"
    arms = open_arms(rig)  # bound now, so the fakes know where to stream
    task = make_task_on_hardware("psm-reach", PsmReachConfig(), rig, arms=arms)
    station = task.station
    assert isinstance(task, PsmReachTask) and isinstance(station, HardwareStation)
    assert station.arms == arms
    fakes = [start_fake(rig, label, arms[label].transport.port) for label in ("psm", "ecm")]
    try:
        start_hardware(station)
        task.simulator.set_target_realtime_rate(1.0)
        observation, info = task.reset(np.random.default_rng(0))
        start_distance = info["distance"]
        bound = task.config.step_bound
        for _ in range(60):  # a scripted reach: straight at the goal, at the task's step bound
            signals = task.step(np.clip(-observation, -bound, bound))
            observation, info = task.observation(signals), task.info_from(signals)
            if info["success"]:
                break
        assert info["success"], (start_distance, info)
        counts = task.safety.intervention_counts(task.context)
        # Measurements are fresh: a stale one only when a loaded (2-core, shared) test machine stalls the
        # real-time loop for a moment, never on most filter ticks (two per step).
        assert counts["fault"] == 0 and counts["stale_measurement"] <= 0.1 * 2 * task.steps, counts
        counts = station.interventions_in(task.context)
        assert counts["psm"].get("held_stale", 0) <= 0.1 * 10 * task.steps, counts
    finally:
        summaries = [fake.stop() for fake in fakes]
        station.close()
    assert [s["tracking_faults"] for s in summaries] == [0, 0]
    assert [s["state"] for s in summaries] == ["ENABLED", "ENABLED"]


def test_the_ecm_task_classes_take_the_same_switch():
    from diagrams.tasks.config import EcmTrackConfig
    from diagrams.tasks.ecm_track import EcmTrackTask

    task = make_task_on_hardware("ecm-static", EcmTrackConfig(), crtk_scenario(ecm=True))
    try:
        assert isinstance(task, EcmTrackTask) and isinstance(task.station, HardwareStation)
        assert task.diagram.HasInputPort("action") and task.diagram.HasOutputPort("task_signals")
    finally:
        task.station.close()
