"""`DvrkScenario`: everything one station needs, for simulation and hardware alike (Drake's manipulation
station style): the mounts (``plant``), the camera, the control timing, the initial joints, and the
``driver`` that says what moves the arms:

* ``!SimulatedDriver {mode: kinematic | multibody}``: the simulated station (`dvrk_drake.station.Station`);
* ``!CrtkDriver {...}``: CRTK clients of a real (or fake) dVRK, per arm its client port and its peer (the
  streamer's address), over one transport (`dvrk_drake.hardware_station.HardwareStation`).

A second PSM (PSM2) is in the station when ``plant.psm2_mount`` places it; a ``CrtkDriver`` then needs its
connection, ``driver.psm2``.

The same YAML file drives both; changing the ``driver`` field switches. ``make_station(scenario, meshcat)``
(dvrk_drake.station) builds either. Load with `load_scenario` (pydrake's `yaml_load_typed`); docs/rig.example.yaml
is one, and the ``scenario:`` block of a `dvrk-sf real` config is the same. ``safety`` holds the caps of the
IK and the safety filters that `diagrams.compose` builds on the station.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dvrk_drake import kinematics
from dvrk_drake.camera import CameraConfig
from dvrk_drake.hardware.crtk import arm_kind
from dvrk_drake.hardware.transport import DEFAULT_BIND_ADDRESS
from dvrk_drake.plant import PlantConfig
from dvrk_drake.timing import ControlTiming
from dvrk_drake.yaml_config import load_validated

MODES = ("kinematic", "multibody")
TRANSPORTS = ("socket-streamer", "rosbridge")


@dataclass
class SimulatedDriver:
    """Both arms simulated: ``kinematic`` (sample-and-hold, no physics) or ``multibody`` (SAP plant + PD)."""

    mode: str = "kinematic"


@dataclass
class ArmConnection:
    """One arm on CRTK: its dVRK name, the client port its streamer sends to, and that streamer's address."""

    name: str = "PSM1"
    port: int = 48051
    enabled: bool = True
    # "HOST:PORT" the arm's streamer sends from: the only peer the client accepts datagrams from and sends
    # commands to. Required with the socket-streamer transport, so that no other process (a first sender)
    # can become the arm's peer; `dvrk-sf fake-dvrk` prints its own.
    streamer_address: str = ""
    # Per-tick cap on |goal - measured| per joint (m/rad); empty = 20 % of the PID tolerance in joint space.
    max_step: list[float] = field(default_factory=list)


@dataclass
class Psm2Connection(ArmConnection):
    """The second PSM's connection: an ArmConnection with PSM2's name and client port as defaults."""

    name: str = "PSM2"
    port: int = 48052


@dataclass
class VideoSource:
    """Where the hardware station reads the ECM video (OpenCV VideoCapture); the image size and the
    pinhole model are the scenario's ``camera``."""

    source: str = "0"  # device index, video file or stream URL
    period: float = 1.0 / 30.0  # s between frame reads


@dataclass
class CrtkDriver:
    """The arms through CRTK clients; every hardware default lives here."""

    psm: ArmConnection = field(default_factory=lambda: ArmConnection(name="PSM1", port=48051))
    ecm: ArmConnection = field(default_factory=lambda: ArmConnection(name="ECM", port=48053))
    # The second PSM, required exactly when plant.psm2_mount places one; None: no PSM2.
    psm2: Psm2Connection | None = None
    transport: str = "socket-streamer"  # or "rosbridge" (needs the 'ros' extra)
    bind_address: str = DEFAULT_BIND_ADDRESS  # never beyond loopback unless configured
    rosbridge_host: str = "127.0.0.1"
    rosbridge_port: int = 9090
    servo_period: float = 0.01  # s: servo_jp rate and measurement sampling (100 Hz)
    connect_timeout: float = 5.0  # s to wait for the first datagram of each arm
    enable_timeout: float = 5.0
    home_timeout: float = 30.0
    # Sustained staleness (older than timing.measurement_timeout) stops the arm (hold, disable) and the run:
    # stale this long in a row (s), or more than this fraction of the ticks once a second of them has passed.
    stale_stop_after: float = 0.5
    stale_stop_fraction: float = 0.3
    max_clock_lead: float = 0.5  # s a dVRK timestamp may run ahead of the clock mapping
    video: VideoSource = field(default_factory=VideoSource)  # read when the scenario's camera is enabled

    def connections(self) -> dict:
        """The configured arms' connections by label ('psm', 'ecm', then 'psm2' when set), enabled or not."""
        arms = {"psm": self.psm, "ecm": self.ecm}
        if self.psm2 is not None:
            arms["psm2"] = self.psm2
        return arms

    def enabled_arms(self) -> dict:
        return {label: arm for label, arm in self.connections().items() if arm.enabled}

    def validate(self, timing: ControlTiming, where: str = "driver") -> "CrtkDriver":
        """Every field checked (finite, in range, in its units); ValueError naming the field and value."""
        for label, arm in self.connections().items():
            expected = "ECM" if label == "ecm" else "PSM"
            if arm_kind(arm.name).name != expected:
                raise ValueError(f"{where}.{label}.name must be a {expected} arm name, got {arm.name!r}")
            if isinstance(arm.port, bool) or not (isinstance(arm.port, int) and 0 <= arm.port <= 65535):
                raise ValueError(f"{where}.{label}.port must be in [0, 65535], got {arm.port!r}")
            parse_address(arm.streamer_address, f"{where}.{label}.streamer_address")
            if arm.max_step:
                size = arm_kind(arm.name).dof + (1 if expected == "PSM" else 0)
                ceiling = 5.0 * default_max_step(expected)  # the PID tracking tolerance per tick
                step = np.asarray(arm.max_step, dtype=float)
                if (
                    step.shape != (size,)
                    or not np.all(np.isfinite(step))
                    or np.any(step <= 0)
                    or np.any(step > ceiling)
                ):
                    raise ValueError(
                        f"{where}.{label}.max_step must be empty or {arm_kind(arm.name).dof}"
                        f"{' + 1 (jaw)' if expected == 'PSM' else ''} finite positive numbers (m/rad per tick) at "
                        f"most the PID tolerance {np.round(ceiling, 6).tolist()}, got {arm.max_step}"
                    )
        if not self.enabled_arms():
            names = " / ".join(f"{label}.enabled" for label in self.connections())
            raise ValueError(f"{where}: at least one of {names} must be true")
        if self.psm2 is not None and self.psm2.name.upper() == self.psm.name.upper():
            # The dVRK (and rosbridge's topics) tell arms apart by name.
            raise ValueError(
                f"{where}.psm.name and {where}.psm2.name: each PSM needs its own dVRK name, got {self.psm.name!r} "
                f"and {self.psm2.name!r}"
            )
        enabled = list(self.enabled_arms().items())
        for i, (first, one) in enumerate(enabled):
            for second, other in enabled[i + 1 :]:
                # Two arms on one client port, or one streamer claimed by both, would read each other's samples.
                if one.port == other.port and one.port != 0:
                    raise ValueError(
                        f"{where}.{first}.port and {where}.{second}.port: each arm needs its own client port, "
                        f"both are {one.port}"
                    )
                peer = parse_address(one.streamer_address)
                if peer is not None and peer == parse_address(other.streamer_address):
                    raise ValueError(
                        f"{where}.{first}.streamer_address and {where}.{second}.streamer_address: each arm has its "
                        f"own streamer, both are {one.streamer_address!r}"
                    )
        if self.transport not in TRANSPORTS:
            raise ValueError(f"{where}.transport must be one of {TRANSPORTS}, got {self.transport!r}")
        if not self.bind_address:
            raise ValueError(f"{where}.bind_address must be an address ('127.0.0.1' for loopback)")
        if isinstance(self.rosbridge_port, bool) or not (
            isinstance(self.rosbridge_port, int) and 1 <= self.rosbridge_port <= 65535
        ):
            raise ValueError(f"{where}.rosbridge_port must be in [1, 65535], got {self.rosbridge_port!r}")
        ranges = {
            "servo_period": (1e-4, 1.0, "s"),
            "connect_timeout": (1e-3, 600.0, "s"),
            "enable_timeout": (1e-3, 600.0, "s"),
            "home_timeout": (1e-3, 600.0, "s"),
            "stale_stop_after": (self.servo_period, 60.0, "s"),
            "stale_stop_fraction": (1e-3, 1.0, ""),
            "max_clock_lead": (1e-3, 60.0, "s"),
        }
        for name, (low, high, unit) in ranges.items():
            check_range(f"{where}.{name}", getattr(self, name), low, high, unit)
        if timing.measurement_timeout < self.servo_period:
            raise ValueError(
                f"timing.measurement_timeout ({timing.measurement_timeout} s) must be at least "
                f"{where}.servo_period ({self.servo_period} s)"
            )
        check_range(f"{where}.video.period", self.video.period, 1e-3, 10.0, "s")
        for label, arm in self.enabled_arms().items():  # last, so that every other field's error comes first
            if self.transport == "socket-streamer" and not arm.streamer_address:
                raise ValueError(
                    f"{where}.{label}.streamer_address: required, HOST:PORT the {arm.name} streamer sends "
                    "from (`dvrk-sf fake-dvrk` prints its own), so that no other process can become "
                    "the arm's peer"
                )
        return self


@dataclass
class SafetyCaps:
    """The caps of the control the station gets (`diagrams.compose`: Pinocchio IK, then the safety filter).
    Empty lists and None mean the dVRK's own values (models/dvrk_kinematics.yaml); the hardware station's
    per-servo-tick backstop (the jaw's included) is ``driver.<arm>.max_step``."""

    # Safety filter: per-joint speed caps (rad/s, m/s insertion); empty = dVRK's move_jp velocity limits.
    psm_joint_velocity_max: list[float] = field(default_factory=list)
    ecm_joint_velocity_max: list[float] = field(default_factory=list)
    cartesian_speed_max: float = 0.1  # m/s of the PSM control point
    # The RCM rule: the shallowest insertion the filter lets through (m); at least the dVRK's.
    psm_insertion_floor: float = kinematics.PSM_INSERTION_MIN
    ecm_insertion_floor: float = kinematics.ECM_INSERTION_MIN
    # The IK's cap on its joint change per control tick (rad, rad, m, rad, rad, rad).
    ik_max_joint_step: list[float] = field(default_factory=lambda: [0.2, 0.2, 0.02, 0.6, 0.6, 0.6])

    def validate(self, where: str = "safety") -> "SafetyCaps":
        for name, model in (("psm", kinematics.PSM_MODEL), ("ecm", kinematics.ECM_MODEL)):
            values = getattr(self, f"{name}_joint_velocity_max")
            v = np.asarray(values, dtype=float) if values else None
            if v is not None and (v.shape != (len(model.joint_names),) or not np.all(np.isfinite(v)) or np.any(v <= 0)):
                raise ValueError(
                    f"{where}.{name}_joint_velocity_max: expected empty (dVRK's move_jp limits) or "
                    f"{len(model.joint_names)} positive numbers (rad/s, m/s), got {values!r}"
                )
        check_range(f"{where}.cartesian_speed_max", self.cartesian_speed_max, 1e-4, 1.0, "m/s")
        for name, rule, upper in (
            ("psm", kinematics.PSM_INSERTION_MIN, kinematics.PSM_LIMITS[1][2]),
            ("ecm", kinematics.ECM_INSERTION_MIN, kinematics.ECM_LIMITS[1][2]),
        ):
            check_range(f"{where}.{name}_insertion_floor", getattr(self, f"{name}_insertion_floor"), rule, upper, "m")
        step = np.asarray(self.ik_max_joint_step, dtype=float)
        if step.shape != (6,) or not np.all(np.isfinite(step)) or np.any(step <= 0):
            raise ValueError(
                f"{where}.ik_max_joint_step: expected 6 positive numbers (rad, rad, m, rad, rad, rad), "
                f"got {self.ik_max_joint_step!r}"
            )
        return self


@dataclass
class DvrkScenario:
    """One station: its driver, timing, mounts and scene (``plant``), camera and initial joints.
    Every default lives here or in the nested configs; `validate` names the field and the value."""

    driver: SimulatedDriver | CrtkDriver = field(default_factory=SimulatedDriver)
    timing: ControlTiming = field(default_factory=ControlTiming)
    # The world poses of the RCMs (psm_mount, ecm_mount: on hardware the lab's registration) and the scene.
    plant: PlantConfig = field(default_factory=PlantConfig)
    # The ECM camera (image size, pinhole model, mount); enabled: rendered in simulation, read from
    # driver.video on hardware.
    camera: CameraConfig = field(default_factory=CameraConfig)
    psm_initial: list[float] = field(default_factory=lambda: list(kinematics.PSM_HOME))
    jaw_initial: float = 0.0
    ecm_initial: list[float] = field(default_factory=lambda: list(kinematics.ECM_HOME))
    # PSM2's start, read only when plant.psm2_mount places a PSM2.
    psm2_initial: list[float] = field(default_factory=lambda: list(kinematics.PSM_HOME))
    psm2_jaw_initial: float = 0.0
    visualizer_publish_period: float = 1.0 / 32.0  # s, only with a Meshcat
    safety: SafetyCaps = field(default_factory=SafetyCaps)

    @property
    def hardware(self) -> bool:
        return isinstance(self.driver, CrtkDriver)

    @property
    def has_psm2(self) -> bool:
        return self.plant.psm2_mount is not None

    def validate(self) -> "DvrkScenario":
        self.timing.validate("timing")
        self.safety.validate("safety")
        check_joints("psm_initial", self.psm_initial, kinematics.PSM_LIMITS)
        check_joints("ecm_initial", self.ecm_initial, kinematics.ECM_LIMITS)
        jaw_limits = ([kinematics.PSM_JAW_LIMITS[0]], [kinematics.PSM_JAW_LIMITS[1]])
        check_joints("jaw_initial", [self.jaw_initial], jaw_limits)
        check_joints("psm2_initial", self.psm2_initial, kinematics.PSM_LIMITS)
        check_joints("psm2_jaw_initial", [self.psm2_jaw_initial], jaw_limits)
        check_range("visualizer_publish_period", self.visualizer_publish_period, 1e-3, 10.0, "s")
        try:
            self.plant.validate()
            self.camera.validate()
        except ValueError as error:  # their messages name PlantConfig.x / CameraConfig.x
            raise ValueError(str(error).replace("PlantConfig.", "plant.").replace("CameraConfig.", "camera.")) from None
        if isinstance(self.driver, SimulatedDriver):
            if self.driver.mode not in MODES:
                raise ValueError(f"driver.mode: expected one of {MODES}, got {self.driver.mode!r}")
            if self.driver.mode == "multibody" and self.plant.time_step > self.timing.control_period:
                raise ValueError(
                    f"plant.time_step ({self.plant.time_step}) must not exceed timing.control_period "
                    f"({self.timing.control_period})"
                )
        elif isinstance(self.driver, CrtkDriver):
            self.driver.validate(self.timing)
            if (self.plant.psm2_mount is None) != (self.driver.psm2 is None):
                raise ValueError(
                    "plant.psm2_mount and driver.psm2: a PSM2 needs both, its RCM's world pose and its CRTK "
                    f"connection ({{name: PSM2, port, streamer_address}}); got plant.psm2_mount "
                    f"{'set' if self.plant.psm2_mount is not None else 'None'} and driver.psm2 "
                    f"{'set' if self.driver.psm2 is not None else 'None'}"
                )
        else:
            raise ValueError(f"driver: expected a SimulatedDriver or a CrtkDriver, got {type(self.driver).__name__}")
        return self


def load_scenario(path=None, *, data: str | None = None) -> DvrkScenario:
    """DvrkScenario from a YAML file (or text), validated; errors name the file, the field and the value."""
    try:
        return load_validated(DvrkScenario, path, data=data)
    except ValueError as error:
        text = data if data is not None else _text_or_empty(path)
        if re.search(r"^scenario\s*:", text, re.M):  # the block a `dvrk-sf real` config embeds, not a scenario
            raise ValueError(
                f"{error}; {path or 'this text'} looks like a `dvrk-sf real` config, whose `scenario:` block is the "
                "DvrkScenario (diagrams.real.load_real_config(path).scenario); a scenario file has that block's "
                "fields at the top, as docs/rig.example.yaml"
            ) from None
        raise


def _text_or_empty(path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, TypeError, UnicodeDecodeError):
        return ""


def check_range(field_name: str, value, low: float, high: float, unit: str = "") -> None:
    """ValueError unless ``value`` is a finite number in [low, high] (bool is not a number)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or not low <= value <= high
    ):
        raise ValueError(
            f"{field_name} must be a finite number in [{low:g}, {high:g}]{' ' + unit if unit else ''}, got {value!r}"
        )


def check_joints(name, values, limits) -> np.ndarray:
    """`values` as an array, checked finite, of the limits' size and within them (ValueError naming `name`)."""
    q = np.asarray(values, float).reshape(-1)
    lower, upper = np.asarray(limits[0], float), np.asarray(limits[1], float)
    if q.shape != lower.shape or not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: expected {lower.size} finite joint values, got {values!r}")
    if np.any(q < lower - 1e-12) or np.any(q > upper + 1e-12):
        raise ValueError(f"{name}: {q.tolist()} outside the joint limits [{lower.tolist()}, {upper.tolist()}]")
    return q


def parse_address(text: str, field_name: str = "streamer_address"):
    """'HOST:PORT' -> (host, port); '' -> None."""
    if not text:
        return None
    host, _, port = str(text).rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not host or not 1 <= number <= 65535:
        raise ValueError(f"{field_name}: expected HOST:PORT with a port in [1, 65535], got {text!r}")
    return host, number


def default_max_step(kind_name: str) -> np.ndarray:
    """20 % of the PID tracking tolerance per tick, in joint space (PSM wrist/jaw: the smallest actuator
    tolerance divided by the largest gain of the tool's coupling, models/dvrk_kinematics.yaml)."""
    if kind_name == "PSM":
        tolerance = kinematics.PSM_MODEL.pid_tracking_error_tolerance
        wrist = min(tolerance[3:]) / float(np.max(np.abs(kinematics.PSM_TOOL_COUPLING)))
        return 0.2 * np.array([tolerance[0], tolerance[1], tolerance[2], wrist, wrist, wrist, wrist])
    return 0.2 * np.asarray(kinematics.ECM_MODEL.pid_tracking_error_tolerance, dtype=float)
