"""The real-world tasks (paper Appendix C.3, Figs. 9-11) on the hardware station, and the hardware switch
for the simulated task diagrams.

Hardware switch: the rig is a `DvrkScenario` (``RealConfig.scenario``); `rig_station_factory(rig)` is a
``(DvrkScenario, meshcat) -> station`` callable that builds the task's scenario `on_rig` (the rig's driver,
mounts and camera); every task class takes it as ``station_factory`` (`make_task_on_hardware(name, config,
rig)` does that for the simulated tasks), so the same task code builds on the simulated or the hardware
station, and one YAML file runs a protocol on the robot or, with ``driver: !SimulatedDriver {}``, in
simulation.

Real tasks (`REAL_TASKS`), each run by `RealRun` (used by ``dvrk-sf real``):

* ``psm-reach-grasp``: the PSM reach task (observation tip - goal, Cartesian increments) towards a gauze
  pad; when the jaw tip enters the grasp area the jaw opens, then closes. Protocol: ``gauze_count``
  positions x ``attempts`` attempts x at most ``max_steps`` steps; between positions the operator is
  prompted to move the gauze. Success: jaw tip within ``success_threshold`` (3 mm, Fig. 9 caption) of the
  gauze centre after the close. Where the gauze is (``gauze_source``):
  ``planned``: positions drawn uniformly in ``gauze_area`` (seeded); the operator places the pad there and
  confirms (or types the measured centre);  ``operator``: the operator types each centre ("x y [z]",
  world metres);  ``camera``: `detect_gauze` on the ECM image, back-projected onto the plane z = gauze_z
  through the ECM joints, ``scenario.plant.ecm_mount`` and the camera model (needs the ECM and the camera
  enabled, and a registered ``psm_mount`` / ``ecm_mount``).
* ``ecm-localize``: centre a gauze pad in the ECM image (centroid by `detect_gauze`), success
  ||s_t - c|| <= 25 px, ``trials`` trials (Fig. 10: ten) from randomised start joints.
* ``ecm-track-tool``: keep a coloured label on a tool tip (`detect_label`) near the image centre while an
  operator moves the tool; ``runs`` runs (Fig. 11: three); the per-frame normalised pixel distance is logged
  and plotted.

Every run writes ``log.jsonl`` (one JSON object a line, appended with one ``os.write`` each, so a crash
never leaves a torn line; fsync at episode ends): every command sent to an arm, every step (observation,
action, measured joints), every safety intervention (filter and station), operating-state changes, faults,
prompts, and a summary; plus the figures and ``summary.json``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import time
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.systems.primitives import ConstantVectorSource

from dvrk_drake import kinematics, urdf_builder
from dvrk_drake.camera_input import GAUZE, BlobDetectorConfig, LabelDetector, detect_gauze
from dvrk_drake.hardware.crtk import CrtkArm
from dvrk_drake.hardware_station import connect_arm, start_hardware
from dvrk_drake.plant import SceneConfig
from dvrk_drake.safety import SafetyFilter
from dvrk_drake.scenario import CrtkDriver, DvrkScenario, SimulatedDriver
from dvrk_drake.station import StationConfig, make_station
from dvrk_drake.yaml_config import load_validated
from sf_policy.agents import Agent

from diagrams.compose import add_ecm_joint_increment_control
from diagrams.plots import plt, save_figure
from diagrams.tasks import PSM_STEP_BOUND, ECM_STEP_BOUND, EcmTrackConfig, PsmReachConfig
from diagrams.tasks.base import SimTask
from diagrams.tasks.psm_reach import PAD_SIZE_XY, PsmReachTask
from diagrams.tasks.spec import task_spec
from diagrams.tasks.systems import EcmTrackTaskSystem
from diagrams.sweep import write_text_atomic

REAL_TASKS = ("psm-reach-grasp", "ecm-localize", "ecm-track-tool")
GAUZE_SOURCES = ("planned", "operator", "camera")
POLICIES = ("oracle", "sf-gpi")


# ----------------------------------------------------------------------------------------------
# configuration


def _sim_gauze_z() -> float:
    """Height of the gauze centre on the simulated tray pad (world, m)."""
    return SceneConfig(target="gauze", include_tray=True).pad_top_z + 0.5 * urdf_builder.GAUZE_SIZE[2]


def _sim_gauze_area() -> list[float]:
    """[x_min, x_max, y_min, y_max] (world, m) of gauze centres on the simulated pad, 5 mm from its edge."""
    tray = np.asarray(SceneConfig().tray_xyz, float)
    half = 0.5 * np.asarray(PAD_SIZE_XY) - 0.5 * np.asarray(urdf_builder.GAUZE_SIZE[:2]) - 0.005
    return [float(tray[0] - half[0]), float(tray[0] + half[0]), float(tray[1] - half[1]), float(tray[1] + half[1])]


@dataclass
class DetectorOptions:
    """HSV window of a blob detector (OpenCV ranges: H 0-179, S and V 0-255) [sugg: tune on the real scene]."""

    hsv_lower: list[int] = field(default_factory=lambda: list(GAUZE.hsv_lower))
    hsv_upper: list[int] = field(default_factory=lambda: list(GAUZE.hsv_upper))
    min_area: float = GAUZE.min_area
    open_kernel: int = GAUZE.open_kernel

    def detector(self, where: str) -> BlobDetectorConfig:
        try:
            return BlobDetectorConfig(tuple(self.hsv_lower), tuple(self.hsv_upper), float(self.min_area),
                                      int(self.open_kernel)).validate()
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None


def _blue_label() -> DetectorOptions:
    default = BlobDetectorConfig()
    return DetectorOptions(list(default.hsv_lower), list(default.hsv_upper), default.min_area, default.open_kernel)


@dataclass
class PsmGraspOptions:
    """PSM reach then grasp (C.3); every default in one place."""

    gauze_count: int = 8                 # gauze positions (C.3)
    attempts: int = 6                    # attempts per position (C.3)
    max_steps: int = 200                 # steps per attempt (C.3)
    success_threshold: float = 0.003     # m, jaw tip to gauze centre after the close (Fig. 9 caption)
    grasp_distance: float = 0.003        # m, the "target area suitable for grasping" [sugg: C.3 gives no size]
    goal_height: float = 0.0             # m above the gauze centre the policy reaches for
    jaw_open: float = math.radians(60.0)    # rad, dvrk_python jaw.open() default
    jaw_closed: float = math.radians(-20.0)  # rad, dvrk_python jaw.close()
    jaw_rest: float = 0.0                # rad, jaw while reaching
    jaw_steps: int = 5                   # control steps allowed for each jaw motion
    release_after_grasp: bool = True     # open again after the attempt, so the arm leaves the gauze behind
    gauze_source: str = "planned"        # planned | operator | camera (module docstring)
    gauze_z: float = field(default_factory=_sim_gauze_z)          # m, world height of the gauze centre
    gauze_area: list[float] = field(default_factory=_sim_gauze_area)  # x_min, x_max, y_min, y_max (m) for 'planned'
    prompt_between_attempts: bool = False  # ask the operator to put the gauze back after every attempt
    start_tip_xyz: list[float] = field(default_factory=lambda: list(PsmReachConfig().start_tip_xyz))
    start_noise: float = PsmReachConfig.start_noise
    tool_yaw: float = PsmReachConfig.tool_yaw
    step_bound: float = PSM_STEP_BOUND
    detector: DetectorOptions = field(default_factory=DetectorOptions)  # for gauze_source 'camera'

    def validate(self, where: str = "psm_grasp") -> "PsmGraspOptions":
        _positive_ints(self, where, ("gauze_count", "attempts", "max_steps", "jaw_steps"))
        if self.gauze_source not in GAUZE_SOURCES:
            raise ValueError(f"{where}.gauze_source: expected one of {GAUZE_SOURCES}, got {self.gauze_source!r}")
        low, high = kinematics.PSM_JAW_LIMITS
        for name in ("jaw_open", "jaw_closed", "jaw_rest"):
            if not low <= getattr(self, name) <= high:
                raise ValueError(f"{where}.{name}: expected a jaw angle in [{low:.4g}, {high:.4g}] rad, "
                                 f"got {getattr(self, name)!r}")
        if not self.jaw_closed < self.jaw_open:
            raise ValueError(f"{where}.jaw_closed ({self.jaw_closed}) must be below jaw_open ({self.jaw_open})")
        area = np.asarray(self.gauze_area, float)
        if area.shape != (4,) or not np.all(np.abs(area) <= _WORKSPACE) or area[0] > area[1] or area[2] > area[3]:
            raise ValueError(f"{where}.gauze_area: expected [x_min, x_max, y_min, y_max] (m, world, each within "
                             f"+-{_WORKSPACE} m), got {self.gauze_area!r}")
        tip = np.asarray(self.start_tip_xyz, float)
        if tip.shape != (3,) or not np.all(np.abs(tip) <= _WORKSPACE):
            raise ValueError(f"{where}.start_tip_xyz: expected 3 numbers (m, world, each within +-{_WORKSPACE} m), "
                             f"got {self.start_tip_xyz!r}")
        _in_range(self, where, "gauze_z", -_WORKSPACE, _WORKSPACE, "m (world height of the gauze centre)")
        _in_range(self, where, "start_noise", 0.0, 0.05, "m")
        _in_range(self, where, "goal_height", 0.0, 0.1, "m")
        _in_range(self, where, "tool_yaw", -math.pi, math.pi, "rad")
        _in_range(self, where, "success_threshold", 1e-4, 0.05, "m")
        _in_range(self, where, "grasp_distance", 1e-4, 0.05, "m")
        _in_range(self, where, "step_bound", 1e-5, 0.01, "m per step")
        self.detector.detector(f"{where}.detector")
        return self

    def reach_config(self, rig: DvrkScenario) -> PsmReachConfig:
        """The simulated task's configuration with this protocol's numbers and the rig's timing (and, on a
        simulated rig, its mode)."""
        timing = rig.timing
        mode = rig.driver.mode if isinstance(rig.driver, SimulatedDriver) else PsmReachConfig.mode
        return PsmReachConfig(mode=mode, control_period=timing.control_period, step_bound=self.step_bound,
                              max_episode_steps=self.max_steps, success_threshold=self.success_threshold,
                              terminate_on_success=False, goal_height=self.goal_height,
                              start_tip_xyz=list(self.start_tip_xyz), start_noise=self.start_noise,
                              tool_yaw=self.tool_yaw, ik_tick_offset=timing.ik_tick_offset,
                              filter_tick_offset=timing.filter_tick_offset,
                              measurement_timeout=timing.measurement_timeout,
                              time_step=min(PsmReachConfig.time_step, timing.control_period))


@dataclass
class EcmLocalizeOptions:
    """ECM localise gauze (C.3, Fig. 10)."""

    trials: int = 10
    max_steps: int = 150                 # the simulated task's episode length [sugg: C.3 gives none]
    success_threshold: float = 25.0      # px (C.3: <= 25)
    start_ecm_q: list[float] = field(default_factory=lambda: list(kinematics.ECM_HOME))
    start_offset: float = 0.1            # rad: yaw and pitch drawn uniformly +- this around start_ecm_q [sugg]
    prompt_each_trial: bool = True       # ask the operator to move the gauze before every trial
    step_bound: float = ECM_STEP_BOUND
    # d(pixel)/d(yaw, pitch), 4 numbers row-major; empty = from the camera model at start_ecm_q [sugg: calibrate].
    image_jacobian: list[float] = field(default_factory=list)
    detector: DetectorOptions = field(default_factory=DetectorOptions)

    def validate(self, where: str = "ecm_localize"):
        _positive_ints(self, where, ("trials", "max_steps"))
        _check_ecm_common(self, where)
        return self


@dataclass
class EcmTrackToolOptions:
    """ECM track a moving tool with a coloured label (C.3, Fig. 11)."""

    runs: int = 3
    steps: int = 800                     # the simulated tracking task's length [sugg: C.3 gives none]
    success_threshold: float = 25.0      # px; a frame counts as tracked below it (as in simulation)
    start_ecm_q: list[float] = field(default_factory=lambda: list(kinematics.ECM_HOME))
    start_offset: float = 0.0
    prompt_each_trial: bool = True       # ask the operator to start moving the tool before every run
    step_bound: float = ECM_STEP_BOUND
    image_jacobian: list[float] = field(default_factory=list)
    detector: DetectorOptions = field(default_factory=_blue_label)

    def validate(self, where: str = "ecm_track"):
        _positive_ints(self, where, ("runs", "steps"))
        _check_ecm_common(self, where)
        return self


@dataclass
class PolicyOptions:
    kind: str = "oracle"        # oracle (scripted, observation only) | sf-gpi (pretrained checkpoint)
    checkpoint: str = ""        # sf-gpi: checkpoint path (relative paths: to the config file's folder)
    gain: float = 1.0           # oracle: fraction of the observed error corrected per step
    learn_online: bool = True   # sf-gpi: regress the reward weights online (Algorithm 1)

    def validate(self, where: str = "policy"):
        if self.kind not in POLICIES:
            raise ValueError(f"{where}.kind: expected one of {POLICIES}, got {self.kind!r}")
        if self.kind == "sf-gpi" and not self.checkpoint:
            raise ValueError(f"{where}.checkpoint: the sf-gpi policy needs a checkpoint path")
        _in_range(self, where, "gain", 1e-3, 10.0, "(fraction of the error corrected per step)")
        return self


@dataclass
class RealConfig:
    """What ``dvrk-sf real`` reads from its YAML file; every default in one place."""

    # The rig: driver (CRTK arms, or simulated: the same protocol in simulation), timing, mounts, camera.
    scenario: DvrkScenario = field(default_factory=lambda: DvrkScenario(driver=CrtkDriver()))
    policy: PolicyOptions = field(default_factory=PolicyOptions)
    psm_grasp: PsmGraspOptions = field(default_factory=PsmGraspOptions)
    ecm_localize: EcmLocalizeOptions = field(default_factory=EcmLocalizeOptions)
    ecm_track: EcmTrackToolOptions = field(default_factory=EcmTrackToolOptions)
    seed: int = 0
    realtime_rate: float = 1.0      # Simulator target real-time rate; 1.0 on a real robot
    run_root: str = "runs/real"     # run folders go here (relative paths: to the working directory)
    fsync: bool = True              # fsync the log at each episode end

    def validate(self) -> "RealConfig":
        try:
            self.scenario.validate()
        except ValueError as error:
            raise ValueError(f"scenario.{error}") from None
        self.policy.validate()
        self.psm_grasp.validate()
        self.ecm_localize.validate()
        self.ecm_track.validate()
        _in_range(self, "RealConfig", "realtime_rate", 0.01, 10.0, "(1.0 = real time)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**32:
            raise ValueError(f"seed: expected an integer in [0, 2**32), got {self.seed!r}")
        return self


# Largest coordinate (m) a world position in the lab may have; far beyond any dVRK's reach.
_WORKSPACE = 2.0
# Most trials, attempts or steps a protocol may ask for (a typo guard: the paper's largest is 800 steps).
_MAX_COUNT = 100000


def _positive_ints(options, where, names):
    for name in names:
        value = getattr(options, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= _MAX_COUNT):
            raise ValueError(f"{where}.{name}: expected an integer in [1, {_MAX_COUNT}], got {value!r}")


def _in_range(options, where, name, low, high, unit):
    """ValueError unless ``options.<name>`` is a finite number in [low, high] (NaN and inf fail)."""
    value = getattr(options, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ValueError(f"{where}.{name}: expected a finite number in [{low:g}, {high:g}] {unit}, got {value!r}")


def _check_ecm_common(options, where):
    q = np.asarray(options.start_ecm_q, float)
    lower, upper = kinematics.ECM_LIMITS
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.any(q < lower) or np.any(q > upper):
        raise ValueError(f"{where}.start_ecm_q: expected 4 joints within the ECM limits, got {options.start_ecm_q!r}")
    _in_range(options, where, "start_offset", 0.0, 0.5, "rad")
    _in_range(options, where, "success_threshold", 1.0, 1000.0, "px")
    _in_range(options, where, "step_bound", 1e-4, 0.2, "rad per step")
    if options.image_jacobian and (len(options.image_jacobian) != 4 or not np.all(np.isfinite(options.image_jacobian))
                                   or abs(np.linalg.det(np.reshape(options.image_jacobian, (2, 2)))) < 1e-9):
        raise ValueError(f"{where}.image_jacobian: expected empty or 4 numbers of an invertible 2x2, "
                         f"got {options.image_jacobian!r}")
    options.detector.detector(f"{where}.detector")


def load_real_config(path=None, *, data: str | None = None) -> RealConfig:
    """RealConfig from a YAML file (or YAML text); a bad or unknown field raises ValueError naming it."""
    return load_validated(RealConfig, path, data=data)


# ----------------------------------------------------------------------------------------------
# run log


def _plain(value):
    """JSON-ready copy: arrays and dataclasses to lists/dicts, NaN/Inf to null (strict JSON for any reader)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return _plain(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain(dataclasses.asdict(value))
    return str(value)


class RunLog:
    """JSON-lines log. Each record is written with a single ``os.write`` on an O_APPEND descriptor (no torn
    or interleaved lines, and nothing waits in a Python buffer if the process dies); `sync()` fsyncs."""

    def __init__(self, path, fsync: bool = True):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._fsync = fsync
        self._start = time.monotonic()
        self.records = 0

    def write(self, event: str, **fields) -> None:
        if self._fd is None:
            raise ValueError(f"run log {self.path} is closed")
        record = {"event": event, "wall_time": time.time(), "elapsed": time.monotonic() - self._start, **fields}
        line = json.dumps(_plain(record), allow_nan=False, separators=(",", ":")) + "\n"
        os.write(self._fd, line.encode("utf-8"))
        self.records += 1

    def sync(self) -> None:
        if self._fd is not None and self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            self.sync()
            os.close(self._fd)
            self._fd = None


def read_run_log(path) -> list[dict]:
    """The records of a run log, in order."""
    with open(path, encoding="utf-8") as stream:
        return [json.loads(line) for line in stream if line.strip()]


class LoggedTransport:
    """A transport that writes every command it sends into the run log, then forwards it unchanged."""

    def __init__(self, transport, arm_name: str, log: RunLog):
        self._transport, self._arm_name, self._log = transport, arm_name, log

    def send(self, command: str, payload) -> None:
        try:
            self._transport.send(command, payload)
        except (OSError, ConnectionError) as error:
            self._log.write("command_failed", arm=self._arm_name, command=command, payload=payload, error=str(error))
            raise
        self._log.write("command", arm=self._arm_name, command=command, payload=payload)

    def __getattr__(self, name):
        return getattr(self._transport, name)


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
            wrap = None if log is None else (lambda transport, name=connection.name: LoggedTransport(transport, name, log))
            arms[label] = connect_arm(rig.driver, connection, f"scenario.driver.{label}.streamer_address", wrap)
    except Exception:
        for arm in arms.values():
            arm.close()
        raise
    return arms


# ----------------------------------------------------------------------------------------------
# the hardware switch


def on_rig(task_scenario: DvrkScenario, rig: DvrkScenario) -> DvrkScenario:
    """The task's scenario (scene, initial joints, timing) on the rig: the rig's driver, mounts (the lab's
    registration), camera and visualiser rate. A task may still hand over the `StationConfig` shorthand."""
    if isinstance(task_scenario, StationConfig):
        task_scenario = task_scenario.scenario()
    plant = replace(task_scenario.plant, psm_mount=rig.plant.psm_mount, ecm_mount=rig.plant.ecm_mount)
    return replace(task_scenario, driver=rig.driver, plant=plant, camera=rig.camera,
                   visualizer_publish_period=rig.visualizer_publish_period)


def rig_station_factory(rig: DvrkScenario, arms: dict | None = None):
    """``(DvrkScenario, meshcat) -> station`` for a task's ``station_factory``: the task's scenario `on_rig`.
    ``arms`` may hold ready clients (`open_arms`), e.g. bound to ephemeral ports in tests."""
    rig.validate()

    def factory(task_scenario: DvrkScenario, meshcat=None):
        return make_station(on_rig(task_scenario, rig), meshcat, arms)

    return factory


def make_task_on_hardware(name: str, config=None, rig: DvrkScenario | None = None, arms: dict | None = None,
                          meshcat=None) -> SimTask:
    """Task `name` (a registered simulated task), the same classes as in simulation, built on the rig's
    station (default: a CRTK rig with the default ports). Call `start_hardware(task.station)` and
    ``task.simulator.set_target_realtime_rate(1.0)`` before `task.reset`."""
    from diagrams.tasks import make_task

    factory = rig_station_factory(rig or DvrkScenario(driver=CrtkDriver()), arms)
    return make_task(name, config, meshcat, station_factory=factory)


# ----------------------------------------------------------------------------------------------
# task diagrams


def _constant_source_feeding(diagram, station, input_name: str) -> ConstantVectorSource:
    """The ConstantVectorSource connected to ``station``'s input ``input_name`` in ``diagram``."""
    index = station.GetInputPort(input_name).get_index()
    for (system, port), (source, _) in diagram.connection_map().items():
        if system is station and port == index:
            if isinstance(source, ConstantVectorSource):
                return source
            raise ValueError(f"{input_name} is fed by {source.get_name()} ({type(source).__name__}), "
                             "not a constant source the real task can set")
    raise ValueError(f"nothing is connected to the station's {input_name}")


def _set_constant(source: ConstantVectorSource, root_context, value) -> None:
    source.get_mutable_source_value(source.GetMyMutableContextFromRoot(root_context)).SetFromVector(
        np.asarray(value, dtype=float))


class _ContinuingReset:
    """Reset for runs on hardware: restore the built context's state but keep the clock running (so a video
    file or a live camera keeps its place and the log's times increase), and restart real-time pacing after
    the (wall-clock) reset moves."""

    def reset(self, rng: np.random.Generator):
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
        now = self._tick_time(round(self.context.get_time() / self.config.control_period))
        self.context.SetTimeStateAndParametersFrom(self._snapshot)
        self.context.SetTime(now)
        self._action_port.FixValue(self.context, np.zeros(self.spec.action_dim))
        self._reset(rng)
        self.simulator.Initialize()
        self._after_initialize()
        self.simulator.ResetStatistics()  # a long reset must not make the simulator race to catch up
        self.steps = 0
        signals = self.signals()
        return signals[:self._observation_dim].copy(), self.info_from(signals)

    def _after_initialize(self) -> None:
        pass

    def _tick_time(self, ticks: int) -> float:
        return ticks * self.config.control_period

    def station_output(self, name: str) -> np.ndarray:
        return np.array(self.station.GetOutputPort(name).Eval(self.station.GetMyContextFromRoot(self.context)))


def gauze_position_from_image(image, ecm_q, X_W_ecm_rcm, camera_model, plane_z: float,
                              detector: BlobDetectorConfig = GAUZE) -> np.ndarray:
    """World position of the gauze centre: `detect_gauze` centroid, back-projected through the camera model
    at ECM joints ``ecm_q`` onto the plane z = plane_z. Raises ValueError when no gauze is found."""
    uv, found = detect_gauze(image, detector)
    if not found:
        raise ValueError("no gauze found in the ECM image (check the detector's HSV window and min_area)")
    X_W_rcm = X_W_ecm_rcm.GetAsMatrix4() if hasattr(X_W_ecm_rcm, "GetAsMatrix4") else np.asarray(X_W_ecm_rcm)
    X_W_camera = X_W_rcm @ kinematics.ecm_forward(np.asarray(ecm_q, float)) @ camera_model.X_ecmtip_camera.GetAsMatrix4()
    return camera_model.back_project_to_plane(uv, X_W_camera, float(plane_z))


class RealPsmGraspTask(_ContinuingReset, PsmReachTask):
    """The PSM reach task diagram (unchanged) with the grasp: the jaw command source is set by the protocol.
    Set `gauze_position` (world, m) before `reset`; the ECM, if configured, holds where it is."""

    def __init__(self, options: PsmGraspOptions, rig: DvrkScenario, arms: dict | None = None, meshcat=None):
        self.options = options.validate()
        self.gauze_position = None
        super().__init__(options.reach_config(rig), meshcat, station_factory=rig_station_factory(rig, arms))
        self.X_W_psm_rcm = self.station.X_W_psm_rcm  # start poses in the lab's registration
        self._jaw_source = _constant_source_feeding(self.diagram, self.station, "psm_jaw_command")
        self._ecm_source = _constant_source_feeding(self.diagram, self.station, "ecm_position_command")
        self.gauze_detector = options.detector.detector("psm_grasp.detector")

    def _reset(self, rng):
        o = self.options
        if self.gauze_position is None:
            raise ValueError("gauze_position: set the gauze centre (world, m) before reset")
        start_tip = np.asarray(o.start_tip_xyz, float) + rng.uniform(-o.start_noise, o.start_noise, 3)
        _set_constant(self._jaw_source, self.context, [o.jaw_rest])
        # Lift first, then close: a jaw closing on the way up could pick the gauze up again.
        self.station.set_arm_positions(self.context, psm_q=self.start_joints(start_tip))
        self.station.set_arm_positions(self.context, jaw=o.jaw_rest)
        arms = getattr(self.station, "arms", {})
        if "ecm" in arms:  # hold the ECM where it is, never drive it to a pose it is not at
            ecm_q, _ = arms["ecm"].measured_jp()
            if ecm_q is not None:
                _set_constant(self._ecm_source, self.context, ecm_q)
        self.set_gauze(self.gauze_position)

    def set_gauze(self, gauze_W) -> None:
        """Goal = gauze centre + goal_height (world); the task signals use it from now on."""
        gauze = np.asarray(gauze_W, dtype=float).reshape(-1)
        if gauze.shape != (3,) or not np.all(np.isfinite(gauze)):
            raise ValueError(f"gauze_W: expected 3 finite world coordinates (m), got {gauze_W!r}")
        self.gauze_position = gauze
        goal = gauze + np.array([0.0, 0.0, self.options.goal_height])
        self.task_system.set_goal(self.context, goal, gauze)
        self._goal = goal

    def set_jaw(self, angle: float) -> None:
        _set_constant(self._jaw_source, self.context, [angle])

    def jaw(self) -> float:
        return float(self.station_output("psm_jaw_measured")[0])

    def gauze_distance(self) -> float:
        return float(np.linalg.norm(self.jaw_tip() - self.gauze_position))

    def gauze_from_camera(self) -> np.ndarray:
        """The gauze centre measured in the current ECM image (module docstring: 'camera')."""
        if not self.station.HasOutputPort("camera_rgb"):
            raise ValueError("psm_grasp.gauze_source 'camera' needs scenario.camera.enabled: true")
        image = self.station.GetOutputPort("camera_rgb").Eval(self.station.GetMyContextFromRoot(self.context))
        ecm_q = self.station_output("ecm_position_measured")
        if not np.all(np.isfinite(ecm_q)):
            raise ValueError("psm_grasp.gauze_source 'camera' needs the ECM (scenario.driver.ecm.enabled) for the "
                             "registration")
        return gauze_position_from_image(image, ecm_q, self.station.X_W_ecm_rcm, self.station.camera_model,
                                         self.options.gauze_z, self.gauze_detector)


class RealEcmTask(_ContinuingReset, SimTask):
    """ECM centring of a detected blob (gauze or tool label) on the hardware station.

        action (2) -> Saturation -> [yaw, pitch, 0, 0] -> + ecm_position_measured -> SafetyFilter(ecm) -> station
        camera_rgb (station, or ``camera_factory(station)``) -> LabelDetector -> EcmTrackTaskSystem
        PSM and jaw: held at their measured values (set at reset).

    The observation, reward and action are the simulated ECM tasks' (the same TaskSystem and TaskSpec).
    ``camera_factory(station)`` returns a System with output ``camera_rgb`` (and optionally input
    ``ecm_position_measured``), e.g. a synthetic camera in tests.
    """

    def __init__(self, options, moving: bool, rig: DvrkScenario, arms: dict | None = None, camera_factory=None,
                 meshcat=None):
        self.options = options.validate()
        self.moving = bool(moving)
        self.name = "ecm-active" if self.moving else "ecm-static"
        steps = options.steps if self.moving else options.max_steps
        self.timing = rig.timing
        track = EcmTrackConfig(moving=self.moving, control_period=rig.timing.control_period,
                               step_bound=options.step_bound, max_episode_steps=steps,
                               success_threshold=options.success_threshold, terminate_on_success=not self.moving,
                               camera=rig.camera, start_ecm_q=list(options.start_ecm_q),
                               measurement_timeout=rig.timing.measurement_timeout)
        station_factory = rig_station_factory(rig, arms)
        self._camera_factory = camera_factory
        self.detector_config = options.detector.detector("ecm detector")
        self.start_q = np.asarray(options.start_ecm_q, float)
        super().__init__(track, task_spec(self.name, track), meshcat, station_factory)
        if options.image_jacobian:
            self.image_jacobian = np.reshape(np.asarray(options.image_jacobian, float), (2, 2))
        else:
            self.image_jacobian = self.spec.image_jacobian_matrix()

    def _build(self, builder):
        c = self.config
        scenario = DvrkScenario(timing=self.timing, camera=c.camera, ecm_initial=list(c.start_ecm_q))
        station = builder.AddSystem(self.station_factory(scenario, self.meshcat))
        self.station = station
        control = add_ecm_joint_increment_control(builder, station, c.step_bound)
        self.safety = control.safety
        builder.ExportInput(control.increment_input, "action")
        self._psm_hold = builder.AddNamedSystem("psm_hold", ConstantVectorSource(np.asarray(kinematics.PSM_HOME, float)))
        self._jaw_hold = builder.AddNamedSystem("jaw_hold", ConstantVectorSource([0.0]))
        builder.Connect(self._psm_hold.get_output_port(), station.GetInputPort("psm_position_command"))
        builder.Connect(self._jaw_hold.get_output_port(), station.GetInputPort("psm_jaw_command"))
        target = builder.AddNamedSystem("target_unused", ConstantVectorSource(np.zeros(3)))
        builder.Connect(target.get_output_port(), station.GetInputPort("scene_target_position"))

        if self._camera_factory is not None:
            camera = builder.AddNamedSystem("camera_source", self._camera_factory(station))
            if camera.HasInputPort("ecm_position_measured"):
                builder.Connect(station.GetOutputPort("ecm_position_measured"), camera.GetInputPort("ecm_position_measured"))
            image_port = camera.GetOutputPort("camera_rgb")
        elif station.HasOutputPort("camera_rgb"):
            image_port = station.GetOutputPort("camera_rgb")
        else:
            raise ValueError("the ECM tasks need the camera: set scenario.camera.enabled: true (and "
                             "scenario.driver.video.source)")
        self.detector = builder.AddNamedSystem("blob_detector", LabelDetector(self.detector_config))
        builder.Connect(image_port, self.detector.get_input_port())
        self.camera = station.camera_model
        if (self.camera.width, self.camera.height) != (c.camera.width, c.camera.height):
            raise ValueError(f"camera model {self.camera.width}x{self.camera.height} differs from the task's "
                             f"{c.camera.width}x{c.camera.height}")
        self.task_system = builder.AddNamedSystem("ecm_track_task", EcmTrackTaskSystem(
            self.camera.image_centre, c.history, c.success_threshold, c.control_period, 0))
        builder.Connect(self.detector.get_output_port(), self.task_system.GetInputPort("centroid"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(self.task_system.GetOutputPort(name), name)

    def _reset(self, rng):
        self.station.set_arm_positions(self.context, ecm_q=self.start_q)
        arms = getattr(self.station, "arms", {})
        if "psm" in arms:  # hold the PSM (if configured) where it is
            psm_q, _ = arms["psm"].measured_jp()
            jaw, _ = arms["psm"].jaw.measured_jp()
            if psm_q is not None:
                _set_constant(self._psm_hold, self.context, psm_q)
            if jaw is not None:
                _set_constant(self._jaw_hold, self.context, jaw)
        self.task_system.set_target(self.context, np.zeros((1, 3)), 0.0)

    def _after_initialize(self) -> None:
        centroid = self.detector.get_output_port().Eval(self.detector.GetMyContextFromRoot(self.context))
        self.task_system.fill_history(self.context, np.asarray(centroid)[:2])

    def info_from(self, signals) -> dict:
        info = super().info_from(signals)
        info["in_view"] = self.in_view(signals)
        return info

    def normalised_error(self, signals) -> np.ndarray:
        """Current centroid minus the image centre, per axis divided by half the image size ([-1, 1] across
        the image) [sugg: Fig. 11's normalisation is not stated]."""
        current = signals[self._observation_dim - 2:self._observation_dim]
        half = 0.5 * np.array([self.camera.width, self.camera.height], float)
        return (current - self.camera.image_centre) / half


# ----------------------------------------------------------------------------------------------
# policies


class ReachOracle(Agent):
    """a = clip(-gain * observation): the observation is tip - goal, so this steps straight at the goal."""

    def __init__(self, spec, gain: float = 1.0):
        self.spec, self.gain = spec, float(gain)

    def act(self, observation):
        return np.clip(-self.gain * np.asarray(observation, float), self.spec.low, self.spec.high)


class ImageServoOracle(Agent):
    """Image-based visual servoing on the observed centroid: a = clip(-gain * J^-1 (s_t - c))."""

    def __init__(self, spec, image_jacobian, image_centre, gain: float = 1.0):
        self.spec, self.gain = spec, float(gain)
        self.inverse_jacobian = np.linalg.inv(np.asarray(image_jacobian, float))
        self.centre = np.asarray(image_centre, float)

    def act(self, observation):
        current = np.asarray(observation, float)[-2:]
        return np.clip(-self.gain * (self.inverse_jacobian @ (current - self.centre)), self.spec.low, self.spec.high)


def make_policy(options: PolicyOptions, task, seed: int, base_dir=None) -> Agent:
    """The configured policy for a built real task."""
    options.validate()
    if options.kind == "oracle":
        if task.spec.embodiment == "psm":
            return ReachOracle(task.spec, options.gain)
        return ImageServoOracle(task.spec, task.image_jacobian, task.camera.image_centre, options.gain)
    from sf_policy.agents import SFGPIAgent

    return SFGPIAgent(resolve_checkpoint(options, base_dir), task_spec=task.spec, seed=seed)


def resolve_checkpoint(options: PolicyOptions, base_dir=None) -> str | None:
    """The sf-gpi checkpoint's path (relative paths: to ``base_dir``), checked to exist; None for the oracle."""
    if options.kind != "sf-gpi":
        return None
    path = pathlib.Path(options.checkpoint)
    if base_dir is not None and not path.is_absolute():
        path = pathlib.Path(base_dir) / path
    if not path.is_file():
        raise ValueError(f"policy.checkpoint: no checkpoint file at {path}")
    return str(path)


# ----------------------------------------------------------------------------------------------
# running


class RunStopped(Exception):
    """The run ended early: an arm fault, or the operator ended it at a prompt."""

    def __init__(self, status: str, message: str):
        super().__init__(message)
        self.status = status


def station_counts(task) -> dict:
    """The hardware station's counts per arm in the task's Context ({} on a simulated station)."""
    counts = getattr(task.station, "interventions_in", None)
    return {} if counts is None else counts(task.context)


class _Monitor:
    """Logs what changed since the last look: safety interventions (with the filter's details), the
    station's refusals, operating states; reports an arm fault."""

    def __init__(self, task, log: RunLog):
        self.task, self.log = task, log
        self.filters = [s for s in task.diagram.GetSystems() if isinstance(s, SafetyFilter)]
        self._filter_seen = {f.get_name(): 0.0 for f in self.filters}
        self._station_counts = {}
        self._states = {}
        self.interventions = {}

    def check(self, **where) -> bool:
        task = self.task
        for safety in self.filters:
            name = safety.get_name()
            for entry in safety.intervention_log(task.context):
                if entry.time > self._filter_seen[name]:
                    self.log.write("intervention", source=name, kind=entry.kind, time=entry.time,
                                   detail=entry.detail, **where)
                    self.interventions[f"{name}/{entry.kind}"] = self.interventions.get(f"{name}/{entry.kind}", 0) + 1
            entries = safety.intervention_log(task.context)
            if entries:
                self._filter_seen[name] = max(self._filter_seen[name], entries[-1].time)
        for label, counts in station_counts(task).items():
            for kind, count in counts.items():
                key = f"station_{label}/{kind}"
                seen = self._station_counts.get(key, 0)
                new = count - seen if count >= seen else count  # the counts restart with each reset
                self._station_counts[key] = count
                if new > 0 and kind not in ("sent", "ticks_ready"):
                    self.log.write("intervention", source=f"station_{label}", kind=kind, count=new, **where)
                    self.interventions[key] = self.interventions.get(key, 0) + new
        for label, arm in getattr(task.station, "arms", {}).items():
            state, stamp = arm.operating_state()
            summary = None if state is None else {"state": state.state, "is_homed": state.is_homed,
                                                  "is_busy": state.is_busy}
            if summary != self._states.get(label):
                self.log.write("operating_state", arm=arm.name, dvrk_time=stamp, **(summary or {"state": None}), **where)
                self._states[label] = summary
        fault = task.station_output("arm_fault")[0]
        return bool(not fault <= 0.5)


class RealRun:
    """One ``dvrk-sf real`` run: opens the arms (binding their client ports), builds the task on the hardware
    station, starts the hardware, runs the protocol in real time, writes the log, the figures and a summary.

    ``prompt(message) -> str`` asks the operator (default `input`); ``on_step(record)`` sees every step
    record; ``camera_factory`` replaces the station's camera for the ECM tasks (see RealEcmTask).
    """

    def __init__(self, config: RealConfig, task: str, run_dir, *, prompt=None, on_step=None, camera_factory=None,
                 meshcat=None, config_dir=None):
        if task not in REAL_TASKS:
            raise ValueError(f"task: expected one of {REAL_TASKS}, got {task!r}")
        self.config = config.validate()
        self.checkpoint = resolve_checkpoint(config.policy, config_dir)
        self.task_name = task
        self.run_dir = pathlib.Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.prompt = prompt or input
        self.on_step = on_step
        self.camera_factory = camera_factory
        self.meshcat = meshcat
        self.config_dir = config_dir
        self.log = RunLog(self.run_dir / "log.jsonl", fsync=config.fsync)
        self.log.write("run_start", task=task, seed=config.seed, config=dataclasses.asdict(config))
        try:
            self.arms = open_arms(config.scenario, self.log)
        except Exception as error:
            self.log.write("run_end", status="error", error=str(error))
            self.log.close()
            raise
        self.ports = {label: getattr(arm.transport, "port", None) for label, arm in self.arms.items()}
        self.task = None
        self.results: dict = {}

    # -- helpers

    def _ask(self, message: str) -> str:
        self.log.write("prompt", message=message)
        try:
            answer = self.prompt(message)
        except EOFError:
            raise RunStopped("stopped", "the operator ended the run (end of input at a prompt)") from None
        answer = "" if answer is None else str(answer).strip()
        self.log.write("prompt_answer", message=message, answer=answer)
        if answer.lower() in ("q", "quit", "stop"):
            raise RunStopped("stopped", f"the operator ended the run at: {message}")
        return answer

    def _hold_all(self, reason: str) -> None:
        """Stop every arm where it is (dVRK `hold`); errors are logged, never raised."""
        for arm in self.arms.values():
            try:
                arm.hold()
                self.log.write("hold_sent", arm=arm.name, reason=reason)
            except (OSError, ConnectionError) as error:
                self.log.write("hold_failed", arm=arm.name, reason=reason, error=str(error))

    def _arm_state(self) -> dict:
        task, state = self.task, {}
        if "psm" in self.arms:
            state["psm_q"] = task.station_output("psm_position_measured")
            state["jaw"] = float(task.station_output("psm_jaw_measured")[0])
        if "ecm" in self.arms:
            state["ecm_q"] = task.station_output("ecm_position_measured")
        return state

    def _step(self, action, labels: dict, phase: str = "policy"):
        """One control step; logs it and what changed; raises RunStopped on an arm fault."""
        task = self.task
        signals = task.step(np.asarray(action, dtype=float))
        observation, info = task.observation(signals), task.info_from(signals)
        reward = task.reward(signals)
        record = {"phase": phase, "step": task.steps, "sim_time": task.context.get_time(), "action": action,
                  "observation": observation, "reward": reward, "distance": info["distance"],
                  "success": info["success"], **labels, **self._arm_state()}
        if task.spec.embodiment == "psm":
            record["jaw_tip"] = task.jaw_tip()
        else:
            record["in_view"] = info.get("in_view", True)
            record["normalised_error"] = task.normalised_error(signals)
        self.log.write("step", **record)
        if self.on_step is not None:
            self.on_step(record)
        if self.monitor.check(step=task.steps, **labels):
            self._fault(labels)
        return observation, reward, info, record

    def _fault(self, labels: dict):
        details = {}
        for label, arm in self.arms.items():
            state, _ = arm.operating_state()
            details[arm.name] = None if state is None else state.state
        stale = self.task.station.stop_reason(self.task.context) if hasattr(self.task.station, "stop_reason") else ""
        what = stale or ("an arm reported a fault; the station holds every command (no servo goal is sent while "
                         "an arm is not ENABLED and homed) and the run stops")
        self.log.write("stale" if stale else "fault", arms=details, what=what,
                       station_interventions=station_counts(self.task),
                       safety=[{f.get_name(): f.intervention_counts(self.task.context)} for f in self.monitor.filters],
                       **labels, **self._arm_state())
        if stale:
            raise RunStopped("stale", f"stopped, the measurement stream is stale: {stale}")
        raise RunStopped("fault", f"arm fault: {details}")

    def _act(self, agent, observation, labels):
        if not np.all(np.isfinite(observation)):
            self.log.write("target_not_found", what="observation not finite: zero action (hold)", **labels)
            return np.zeros(self.task.spec.action_dim)
        return np.asarray(agent.act(observation), dtype=float)

    def _learn(self, agent, observation, action, reward, next_observation, done):
        if (self.config.policy.kind == "sf-gpi" and self.config.policy.learn_online
                and np.all(np.isfinite(observation)) and np.all(np.isfinite(next_observation))):
            agent.observe(observation, action, reward, next_observation, done, False)

    # -- building

    def _build(self):
        rig = self.config.scenario
        if self.task_name == "psm-reach-grasp":
            task = RealPsmGraspTask(self.config.psm_grasp, rig, self.arms, self.meshcat)
        else:
            moving = self.task_name == "ecm-track-tool"
            options = self.config.ecm_track if moving else self.config.ecm_localize
            task = RealEcmTask(options, moving, rig, self.arms, self.camera_factory, self.meshcat)
        self.task = task
        self.monitor = _Monitor(task, self.log)
        return task

    # -- the protocols

    def _psm_protocol(self, rng, agent):
        o = self.config.psm_grasp
        planned = np.column_stack([rng.uniform(o.gauze_area[0], o.gauze_area[1], o.gauze_count),
                                   rng.uniform(o.gauze_area[2], o.gauze_area[3], o.gauze_count),
                                   np.full(o.gauze_count, o.gauze_z)])
        success = np.full((o.gauze_count, o.attempts), np.nan)
        distance = np.full((o.gauze_count, o.attempts), np.nan)
        self.results = {"success": success, "distance": distance, "gauze": []}
        for g in range(o.gauze_count):
            gauze = self._gauze_position(g, planned[g])
            self.results["gauze"].append(None if gauze is None else gauze.tolist())
            for a in range(o.attempts):
                if a > 0 and o.prompt_between_attempts:
                    self._ask(f"Put gauze {g + 1}/{o.gauze_count} back at its place; press Enter")
                labels = {"gauze_index": g, "attempt": a}
                outcome = self._psm_attempt(rng, agent, gauze, labels)
                success[g, a], distance[g, a] = float(outcome["success"]), outcome["distance"]
                gauze = outcome["gauze"]
                if self.results["gauze"][g] is None:  # measured by the camera in the first attempt
                    self.results["gauze"][g] = gauze
                self.log.write("attempt", **labels, **outcome)
                self.log.sync()

    def _gauze_position(self, index: int, planned: np.ndarray):
        o = self.config.psm_grasp
        n = o.gauze_count
        if o.gauze_source in ("planned", "operator"):
            if o.gauze_source == "planned":
                message = (f"Place gauze {index + 1}/{n} with its centre at x={planned[0]:.4f}, y={planned[1]:.4f} m "
                           f"(world). Press Enter when done, or type the measured centre 'x y [z]'")
            else:
                message = f"Place gauze {index + 1}/{n} on the tray and type its centre 'x y [z]' (world, m)"
            for _ in range(3):
                answer = self._ask(message)
                if not answer and o.gauze_source == "planned":
                    return planned.copy()
                try:
                    return _parse_position(answer, o.gauze_z)
                except ValueError as error:
                    self.log.write("prompt_rejected", error=str(error))
            raise RunStopped("stopped", "no valid gauze position entered in 3 tries")
        self._ask(f"Place gauze {index + 1}/{n} in the camera's view; press Enter")
        return None  # measured in the image after the arm reached its start pose

    def _psm_attempt(self, rng, agent, gauze, labels):
        task, o = self.task, self.config.psm_grasp
        if gauze is None or o.gauze_source == "camera":
            task.gauze_position = gauze if gauze is not None else np.array(
                [np.mean(o.gauze_area[:2]), np.mean(o.gauze_area[2:]), o.gauze_z])
            observation, info = task.reset(rng)
            for attempt in range(3):
                try:
                    gauze = task.gauze_from_camera()
                    break
                except ValueError as error:
                    self.log.write("gauze_not_measured", error=str(error), **labels)
                    if attempt == 2:
                        raise RunStopped("stopped", f"the gauze could not be measured: {error}") from None
                    self._ask("No gauze found in the ECM image; adjust it and press Enter")
            task.set_gauze(gauze)
            observation = task.observation()
        else:
            task.gauze_position = np.asarray(gauze, float)
            observation, info = task.reset(rng)
        self.log.write("attempt_start", gauze=gauze, goal=task.goal(), jaw_tip=task.jaw_tip(), **labels)
        agent.reset(seed=int(rng.integers(2**31)))
        triggered, steps = False, 0
        for _ in range(o.max_steps):
            action = self._act(agent, observation, labels)
            next_observation, reward, info, _ = self._step(action, labels)
            steps += 1
            triggered = info["distance"] < o.grasp_distance
            self._learn(agent, observation, action, reward, next_observation, triggered)
            observation = next_observation
            if triggered:
                break
        outcome = {"steps": steps, "grasp_triggered": triggered, "reach_distance": float(info["distance"]),
                   "gauze": np.asarray(gauze, float).tolist(), "agent": agent.end_episode()}
        if triggered:
            opened = self._move_jaw(o.jaw_open, "grasp_open", labels)
            closed = self._move_jaw(o.jaw_closed, "grasp_close", labels)
            self.log.write("grasp", opened=opened, closed=closed, jaw=task.jaw(), **labels)
            outcome.update(jaw_opened=opened, jaw_closed=closed)
        outcome["distance"] = task.gauze_distance()
        # A grasp counts only if the jaw really closed on the gauze.
        outcome["success"] = bool(triggered and outcome.get("jaw_closed") and outcome["distance"] < o.success_threshold)
        if triggered and o.release_after_grasp:
            self._move_jaw(o.jaw_open, "release", labels)
        return outcome

    def _move_jaw(self, angle: float, phase: str, labels) -> bool:
        """Command the jaw and hold the arm (zero increments) until it gets there or jaw_steps pass."""
        task = self.task
        task.set_jaw(angle)
        for _ in range(self.config.psm_grasp.jaw_steps):
            self._step(np.zeros(task.spec.action_dim), labels, phase=phase)
            if abs(task.jaw() - angle) < kinematics.PSM_MODEL.goal_tolerance:
                return True
        self.log.write("jaw_not_reached", phase=phase, goal=angle, jaw=task.jaw(), **labels)
        return False

    def _ecm_protocol(self, rng, agent):
        task = self.task
        moving = task.moving
        options = self.config.ecm_track if moving else self.config.ecm_localize
        count = options.runs if moving else options.trials
        steps_max = options.steps if moving else options.max_steps
        self.results = {"distance": [], "normalised": [], "time": [], "success": [], "steps": [], "score": []}
        lower, upper = kinematics.ECM_LIMITS
        for trial in range(count):
            if options.prompt_each_trial:
                what = "start moving the labelled tool slowly in view" if moving else "move the gauze to a new place in view"
                self._ask(f"{'Run' if moving else 'Trial'} {trial + 1}/{count}: {what}; press Enter to start")
            offset = rng.uniform(-options.start_offset, options.start_offset, 2)
            task.start_q = np.clip(np.asarray(options.start_ecm_q, float) + np.r_[offset, 0.0, 0.0], lower, upper)
            labels = {"trial": trial}
            observation, info = task.reset(rng)
            start_error = task.normalised_error(task.signals())
            self.log.write("trial_start", start_ecm_q=task.start_q, distance=info["distance"],
                           normalised_error=start_error, in_view=info["in_view"], **labels)
            agent.reset(seed=int(rng.integers(2**31)))
            # The series start with the view at reset (time 0 of the trial's plot).
            distances, normalised, times = [info["distance"]], [float(np.linalg.norm(start_error))], [task.context.get_time()]
            tracked, reached = 0, False
            for _ in range(steps_max):
                action = self._act(agent, observation, labels)
                next_observation, reward, info, record = self._step(action, labels)
                distances.append(info["distance"])
                normalised.append(float(np.linalg.norm(record["normalised_error"])))
                times.append(record["sim_time"])
                success = bool(info["success"] and info.get("in_view", True))
                tracked += int(success)
                reached = reached or success
                self._learn(agent, observation, action, reward, next_observation, success and not moving)
                observation = next_observation
                if success and not moving:
                    break
            agent_stats = agent.end_episode()
            steps = len(distances) - 1
            score = tracked / steps if moving else float(reached)
            for key, value in (("distance", distances), ("normalised", normalised), ("time", times),
                               ("success", reached), ("steps", steps), ("score", score)):
                self.results[key].append(value)
            self.log.write("trial", **labels, success=reached, steps=steps, score=score, final_distance=distances[-1],
                           agent=agent_stats,
                           mean_normalised_distance=float(np.nanmean(normalised[1:])) if steps else None)
            self.log.sync()

    # -- the whole run

    def run(self) -> dict:
        """Build, start the hardware, run the protocol; returns the summary (also in summary.json).
        summary['status']: 'completed', 'fault', 'stale' (the measurements stopped coming: the station held and
        disabled the arm), 'stopped' (operator), 'interrupted' (Ctrl-C) or 'error'."""
        status, message = "completed", ""
        try:
            task = self._build()
            self.log.write("hardware_starting", arms={a.name: self.ports.get(label) for label, a in self.arms.items()})
            if self.config.scenario.hardware:
                start_hardware(task.station)
            self.monitor.check(phase="start")
            self.log.write("hardware_ready")
            task.simulator.set_target_realtime_rate(self.config.realtime_rate)
            rng = np.random.default_rng(self.config.seed)
            agent = make_policy(self.config.policy, task, self.config.seed, self.config_dir)
            self.log.write("policy", kind=self.config.policy.kind, checkpoint=self.checkpoint,
                           learn_online=self.config.policy.learn_online)
            if self.task_name == "psm-reach-grasp":
                self._psm_protocol(rng, agent)
            else:
                self._ecm_protocol(rng, agent)
        except KeyboardInterrupt:
            status, message = "interrupted", "Ctrl-C: every arm told to hold"
        except RunStopped as stop:
            status, message = stop.status, str(stop)
        except Exception as error:
            faulted = {arm.name: arm.operating_state()[0].state for arm in self.arms.values() if arm.is_fault()}
            if faulted:  # e.g. a reset move that timed out because the arm faulted on the way
                status, message = "fault", f"arm fault during {type(error).__name__}: {error}"
                self.log.write("fault", arms=faulted, what=message)
            else:  # log it, stop the arms, then let the caller see it
                status, message = "error", f"{type(error).__name__}: {error}"
                self.log.write("error", what=message)
                self._finish(status, message)
                raise
        return self._finish(status, message)

    def _finish(self, status: str, message: str) -> dict:
        """Hold every arm (whatever the status: a completed run ends still too), then log and summarise."""
        if status == "completed":  # let the arm apply the last goal streamed, which a hold would discard
            time.sleep(2 * self.config.scenario.driver.servo_period if self.config.scenario.hardware else 0.0)
        self._hold_all(f"run end: {status}")
        summary = {"task": self.task_name, "status": status, "message": message, "run_dir": str(self.run_dir),
                   "seed": self.config.seed, "policy": self.config.policy.kind, "figures": []}
        try:
            summary.update(self._summarise())
            summary["figures"] = self._plots()
        except Exception as error:  # a plotting problem must not hide the run's outcome
            summary["plot_error"] = f"{type(error).__name__}: {error}"
        if self.task is not None:
            summary["interventions"] = dict(self.monitor.interventions)
            summary["station_interventions"] = station_counts(self.task)
        self.log.write("run_end", **summary)
        write_text_atomic(self.run_dir / "summary.json", json.dumps(_plain(summary), allow_nan=False, indent=1))
        self.close()
        return summary

    def _summarise(self) -> dict:
        r = self.results
        if not r:
            return {}
        if self.task_name == "psm-reach-grasp":
            success = r["success"]
            done = np.isfinite(success)
            return {"attempts_done": int(done.sum()),
                    "success_rate": float(np.nanmean(success)) if done.any() else None,
                    "successes_per_gauze": [int(np.nansum(row)) for row in success],
                    "gauze_positions": r["gauze"], "final_distance_m": r["distance"].tolist()}
        out = {"trials_done": len(r["success"]), "successes": int(sum(r["success"])),
               "steps": r["steps"], "score": r["score"]}
        if self.task_name == "ecm-track-tool":
            # Per frame of the run (the reset view excluded), as Fig. 11 averages it.
            out["mean_normalised_distance_per_run"] = [float(np.nanmean(n[1:])) if len(n) > 1 else None
                                                       for n in r["normalised"]]
        return out

    def _plots(self) -> list[str]:
        r = self.results
        if not r:
            return []
        if self.task_name == "psm-reach-grasp":
            return [str(plot_grasp_grid(r["success"], r["distance"], self.config.psm_grasp.success_threshold,
                                        self.run_dir / "fig9_psm_grasp.png"))]
        if self.task_name == "ecm-localize":
            return [str(plot_error_over_time(r["time"], r["distance"], self.run_dir / "fig10_ecm_localize.png",
                                             "ECM localise gauze: centroid error per trial", "pixel distance to centre (px)",
                                             "trial", threshold=self.config.ecm_localize.success_threshold))]
        return [str(plot_error_over_time(r["time"], r["normalised"], self.run_dir / "fig11_ecm_track_tool.png",
                                         "ECM track moving tool: normalised pixel distance per frame",
                                         "normalised pixel distance", "run"))]

    def close(self) -> None:
        if self.task is not None:
            self.task.station.close()
            self.task = None
        else:
            for arm in self.arms.values():
                arm.close()
        self.log.close()


def _parse_position(text: str, default_z: float) -> np.ndarray:
    parts = text.replace(",", " ").split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"gauze position: expected 'x y [z]' in metres, got {text!r}") from None
    if len(values) not in (2, 3) or not np.all(np.isfinite(values)):
        raise ValueError(f"gauze position: expected 2 or 3 finite numbers 'x y [z]' (m), got {text!r}")
    return np.array(values if len(values) == 3 else [*values, default_z], float)


# ----------------------------------------------------------------------------------------------
# figures


def plot_grasp_grid(success, distance, threshold: float, path):
    """Fig. 9: success (green) / failure (red) per gauze position (rows) and attempt (columns), with the
    final jaw-tip distance to the gauze centre in mm; grey = not run."""
    success = np.atleast_2d(np.asarray(success, float))
    distance = np.atleast_2d(np.asarray(distance, float))
    gauze_count, attempts = success.shape
    colours = np.ones((gauze_count, attempts, 3)) * 0.85
    colours[success == 1.0] = (0.30, 0.69, 0.31)
    colours[success == 0.0] = (0.90, 0.30, 0.24)
    figure, axes = plt.subplots(figsize=(1.0 + 0.8 * attempts, 1.0 + 0.55 * gauze_count))
    axes.imshow(colours, aspect="auto", interpolation="nearest")
    for g in range(gauze_count):
        for a in range(attempts):
            if np.isfinite(distance[g, a]):
                axes.text(a, g, f"{1000 * distance[g, a]:.1f}", ha="center", va="center", fontsize=7)
    axes.set_xticks(range(attempts))
    axes.set_xticklabels([str(a + 1) for a in range(attempts)])
    axes.set_yticks(range(gauze_count))
    axes.set_yticklabels([f"gauze {g + 1} ({int(np.nansum(success[g]))}/{attempts})" for g in range(gauze_count)])
    axes.set_xlabel("attempt")
    done = np.isfinite(success)
    rate = np.nanmean(success) if done.any() else float("nan")
    axes.set_title(f"PSM reach and grasp: success = jaw tip within {1000 * threshold:.0f} mm (mm shown); "
                   f"rate {rate:.2f}", fontsize=9)
    return save_figure(figure, path)


def plot_error_over_time(times, values, path, title: str, ylabel: str, label: str, threshold: float | None = None):
    """Figs. 10/11: one line per trial/run of an error against time since the trial started (the first point
    is the view at reset; the legend's mean is over the steps after it, as in the summary)."""
    figure, axes = plt.subplots(figsize=(6.4, 4.0))
    for index, (t, v) in enumerate(zip(times, values)):
        if len(t):
            t = np.asarray(t, float) - t[0]
            v = np.asarray(v, float)
            mean = np.nanmean(v[1:]) if len(v) > 1 else float("nan")
            axes.plot(t, v, label=f"{label} {index + 1} (mean over steps {mean:.3g})")
    if threshold is not None:
        axes.axhline(threshold, color="k", linestyle="--", linewidth=1, label=f"threshold {threshold:g}")
    axes.set_xlabel("time in trial (s)")
    axes.set_ylabel(ylabel)
    axes.set_title(title, fontsize=10)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="upper right")
    return save_figure(figure, path)


def default_run_dir(config: RealConfig, task: str) -> pathlib.Path:
    """<run_root>/<task>-<UTC date-time> (a suffix keeps it unique)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    base = pathlib.Path(config.run_root) / f"{task}-{stamp}"
    candidate, k = base, 1
    while candidate.exists():
        candidate, k = base.with_name(f"{base.name}-{k}"), k + 1
    return candidate
