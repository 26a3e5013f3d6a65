"""The hardware switch: a real run's rig is a `DvrkScenario`; `rig_station_factory(rig)` builds any task's own
scenario `on_rig` (the rig's driver, mounts and camera), so the simulated task classes build unchanged on
the hardware station, and a rig with a ``SimulatedDriver`` runs a real protocol in simulation."""

from __future__ import annotations

from dataclasses import replace

from diagrams.real.log import LoggedTransport, RunLog
from diagrams.tasks.base import SimTask
from dvrk_drake.hardware.crtk import CrtkArm
from dvrk_drake.hardware_station import connect_arm
from dvrk_drake.scenario import CrtkDriver, DvrkScenario
from dvrk_drake.station import make_station


def open_arms(rig: DvrkScenario, log: RunLog | None = None) -> dict[str, CrtkArm]:
    """CRTK clients of the rig's enabled arms ({'psm': ..., 'ecm': ...}; none on a simulated rig), their sockets
    bound now (port 0: a free one, read back from ``arm.transport.port``); with a log, every command they
    send is logged."""
    rig.validate()
    if not rig.hardware:
        return {}
    arms = {}
    try:
        for label, connection in rig.driver.enabled_arms().items():
            wrap = (
                None if log is None else (lambda transport, name=connection.name: LoggedTransport(transport, name, log))
            )
            arms[label] = connect_arm(rig.driver, connection, f"scenario.driver.{label}.streamer_address", wrap)
    except Exception:
        for arm in arms.values():
            arm.close()
        raise
    return arms


def on_rig(task_scenario: DvrkScenario, rig: DvrkScenario) -> DvrkScenario:
    """The task's scenario (scene, initial joints, timing) on the rig: the rig's driver, mounts (the lab's
    registration; a rig's PSM2 mount too, so a single-arm task runs on a two-PSM rig with its PSM2 held, and
    a rig without one keeps the task's), camera, visualiser rate and safety caps."""
    plant = replace(
        task_scenario.plant,
        psm_mount=rig.plant.psm_mount,
        ecm_mount=rig.plant.ecm_mount,
        psm2_mount=rig.plant.psm2_mount if rig.plant.psm2_mount is not None else task_scenario.plant.psm2_mount,
    )
    return replace(
        task_scenario,
        driver=rig.driver,
        plant=plant,
        camera=rig.camera,
        visualizer_publish_period=rig.visualizer_publish_period,
        safety=rig.safety,
    )


def rig_station_factory(rig: DvrkScenario, arms: dict | None = None):
    """``(DvrkScenario, meshcat) -> station`` for a task's ``station_factory``: the task's scenario `on_rig`.
    ``arms`` may hold ready clients (`open_arms`), e.g. bound to ephemeral ports in tests."""
    rig.validate()

    def factory(task_scenario: DvrkScenario, meshcat=None):
        return make_station(on_rig(task_scenario, rig), meshcat, arms)

    return factory


def make_task_on_hardware(
    name: str, config=None, rig: DvrkScenario | None = None, arms: dict | None = None, meshcat=None
) -> SimTask:
    """Task `name` (a registered simulated task), the same classes as in simulation, built on the rig's
    station (default: a CRTK rig with the default ports). Call `start_hardware(task.station)` and
    ``task.simulator.set_target_realtime_rate(1.0)`` before `task.reset`."""
    from diagrams.tasks import make_task

    factory = rig_station_factory(rig or DvrkScenario(driver=CrtkDriver()), arms)
    return make_task(name, config, meshcat, station_factory=factory)
