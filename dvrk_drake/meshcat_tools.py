"""Meshcat on localhost: start it, pose both arms with sliders, record a motion to a static HTML page.

Drake's JointSliders set every joint on its own (drake issue #18917), so mimic links would not follow;
here one slider per *active* joint feeds the kinematic station, which computes the mimic joints.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import Simulator

from dvrk_drake import kinematics
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver
from dvrk_drake.station import make_station

# Slider name -> (arm, index in that arm's command); jaw is its own command.
SLIDERS = tuple(
    [(f"psm {n}", "psm", i) for i, n in enumerate(kinematics.PSM_JOINTS)]
    + [("psm jaw", "jaw", 0)]
    + [(f"ecm {n}", "ecm", i) for i, n in enumerate(kinematics.ECM_JOINTS)]
)
# Looks at the tray from the front left, about 1 m away.
DEFAULT_CAMERA = (np.array([1.25, -0.75, 1.25]), np.array([0.5, 0.0, 0.75]))


def start_meshcat(port: int | None = None) -> Meshcat:
    """Meshcat bound to localhost only (Drake's default binds every interface)."""
    if port is not None and not (0 < int(port) < 65536):
        raise ValueError(f"port: expected 1-65535, got {port!r}")
    return Meshcat(MeshcatParams(host="localhost", port=None if port is None else int(port)))


def viewing_station(meshcat: Meshcat, control_period: float = 1.0 / 32.0, config: DvrkScenario | None = None):
    """A kinematic station drawing into `meshcat`, sampling commands every `control_period` (the rest of
    `config`, a simulated scenario, kept)."""
    config = config or DvrkScenario()
    config = dataclasses.replace(
        config,
        driver=SimulatedDriver(mode="kinematic"),
        timing=dataclasses.replace(config.timing, control_period=control_period),
    )
    station = make_station(config, meshcat)
    meshcat.SetCameraPose(*DEFAULT_CAMERA)
    return station


def _limits(arm: str):
    if arm == "psm":
        return kinematics.PSM_LIMITS
    if arm == "ecm":
        return kinematics.ECM_LIMITS
    return ([kinematics.PSM_JAW_LIMITS[0]], [kinematics.PSM_JAW_LIMITS[1]])


def add_joint_sliders(meshcat: Meshcat, psm_q=None, jaw: float = 0.0, ecm_q=None) -> tuple[str, ...]:
    """One slider per active joint, starting at the given joints (default: home)."""
    start = {
        "psm": np.asarray(kinematics.PSM_HOME if psm_q is None else psm_q, float),
        "jaw": np.array([jaw], float),
        "ecm": np.asarray(kinematics.ECM_HOME if ecm_q is None else ecm_q, float),
    }
    for name, arm, i in SLIDERS:
        lower, upper = _limits(arm)
        step = 0.0005 if name.endswith("insertion") else 0.005
        meshcat.AddSlider(name, float(lower[i]), float(upper[i]), step, float(start[arm][i]))
    return tuple(name for name, _, _ in SLIDERS)


def read_joint_sliders(meshcat: Meshcat) -> dict[str, np.ndarray]:
    values = {"psm": np.zeros(6), "jaw": np.zeros(1), "ecm": np.zeros(4)}
    for name, arm, i in SLIDERS:
        values[arm][i] = meshcat.GetSliderValue(name)
    return values


def _apply(station, context, psm, jaw, ecm, target):
    station.GetInputPort("psm_position_command").FixValue(context, psm)
    station.GetInputPort("psm_jaw_command").FixValue(context, [jaw])
    station.GetInputPort("ecm_position_command").FixValue(context, ecm)
    station.GetInputPort("scene_target_position").FixValue(context, target)


def scripted_motion(t: float, target_home) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """A smooth demo motion inside the joint limits: PSM sweep + wrist + jaw, ECM pan, target circle."""
    s = np.sin(2 * np.pi * t / 4.0)
    c = np.cos(2 * np.pi * t / 4.0)
    psm = np.array(kinematics.PSM_HOME) + [0.35 * s, 0.25 * c - 0.25, 0.04 * (1 - c), 0.8 * s, 0.6 * s, 0.5 * c]
    jaw = 0.6 + 0.5 * np.sin(2 * np.pi * t / 1.5)
    ecm = np.array(kinematics.ECM_HOME) + [0.2 * s, 0.15 * (1 - c), 0.0, 0.0]
    target = np.asarray(target_home, float) + [0.015 * c, 0.015 * s, 0.0]
    return psm, float(jaw), ecm, target


def write_text_atomically(path, text: str) -> Path:
    """Write via a temporary file in the same folder and os.replace, so readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600: a page for colleagues must be readable
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def record_html(
    path, duration: float = 4.0, port: int | None = None, seed: int = 0, config: DvrkScenario | None = None
) -> Path:
    """Simulate the scripted motion for `duration` s in a kinematic station and write a self-contained
    Meshcat page (StaticHtml: meshcat.js inlined, no server needed) to `path`. `seed` is accepted for
    the CLI's uniform interface; the scripted motion is deterministic."""
    if not duration > 0:
        raise ValueError(f"duration: expected a positive number of seconds, got {duration!r}")
    del seed
    meshcat = start_meshcat(port)
    station = viewing_station(meshcat, config=config)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    target_home = station.scenario.plant.scene.default_target_xyz()
    psm, jaw, ecm, target = scripted_motion(0.0, target_home)
    _apply(station, context, psm, jaw, ecm, target)
    station.set_arm_positions(context, psm_q=psm, ecm_q=ecm, jaw=jaw)
    simulator.Initialize()
    station.visualizer.StartRecording(set_transforms_while_recording=False)
    frame = 1.0 / 32.0
    for k in range(1, int(np.ceil(duration / frame)) + 1):
        _apply(station, context, *scripted_motion(k * frame, target_home))
        simulator.AdvanceTo(k * frame)
    station.visualizer.StopRecording()
    station.visualizer.PublishRecording()
    return write_text_atomically(path, meshcat.StaticHtml())


def run_live(port: int | None = None, duration: float | None = None, period: float = 1.0 / 30.0) -> None:
    """Serve the arms with sliders until Ctrl-C (or for `duration` s)."""
    meshcat = start_meshcat(port)
    station = viewing_station(meshcat, control_period=period)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    add_joint_sliders(meshcat)
    target = station.scenario.plant.scene.default_target_xyz()
    print(f"Meshcat: {meshcat.web_url()}  (Ctrl-C to stop)", flush=True)
    values = read_joint_sliders(meshcat)
    _apply(station, context, values["psm"], values["jaw"][0], values["ecm"], target)
    simulator.Initialize()
    simulator.set_target_realtime_rate(1.0)
    start = time.monotonic()
    try:
        while duration is None or time.monotonic() - start < duration:
            values = read_joint_sliders(meshcat)
            _apply(station, context, values["psm"], values["jaw"][0], values["ecm"], target)
            simulator.AdvanceTo(context.get_time() + period)
    except KeyboardInterrupt:
        pass
    finally:
        meshcat.DeleteAddedControls()
