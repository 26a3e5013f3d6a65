"""End to end: the PSM reach task diagram, unchanged, on the hardware station against two fake dVRK
arms (PSM1 and ECM) in separate processes, run in real time."""
import dataclasses

import numpy as np

from diagrams.tasks import psm_reach
from diagrams.tasks.config import PsmReachConfig
from dvrk_drake import kinematics
from dvrk_drake import station as station_module
from dvrk_drake.hardware.fake_dvrk import FakeDvrkProcess
from dvrk_drake.hardware_station import ArmConnection, HardwareConfig, HardwareStation, start_hardware


def test_psm_reach_runs_unchanged_on_the_hardware_station(monkeypatch):
    hardware = HardwareConfig(psm=ArmConnection(name="PSM1", port=0), ecm=ArmConnection(name="ECM", port=0))

    def make_station(config, meshcat=None):  # the task's own StationConfig, switched to hardware
        return station_module.make_station(dataclasses.replace(config, hardware=True, hardware_config=hardware),
                                           meshcat)

    monkeypatch.setattr(psm_reach, "make_station", make_station)
    task = psm_reach.PsmReachTask(PsmReachConfig())
    station = task.station
    assert isinstance(station, HardwareStation)
    fakes = [FakeDvrkProcess("PSM1", station.arms["psm"].transport.port, extra_args=["--initial", *kinematics.PSM_HOME]),
             FakeDvrkProcess("ECM", station.arms["ecm"].transport.port, extra_args=["--initial", *kinematics.ECM_HOME])]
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
        assert counts["stale_measurement"] == 0 and counts["fault"] == 0, counts
        assert station.interventions["psm"].get("held_stale", 0) == 0, station.interventions
    finally:
        summaries = [fake.stop() for fake in fakes]
        station.close()
    assert [s["tracking_faults"] for s in summaries] == [0, 0]
    assert [s["state"] for s in summaries] == ["ENABLED", "ENABLED"]
