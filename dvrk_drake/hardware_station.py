"""The hardware station: the contract ports of docs/contracts.md, backed by CRTK clients of a real
(or fake) dVRK instead of a MultibodyPlant.

A diagram built on the simulated station runs on this one unchanged. Differences a user must know:

* Run the simulator in real time (``Simulator.set_target_realtime_rate(1.0)``): commands go out
  and measurements come in on the wall clock. ``measurement_time`` maps each measurement's age
  (from the dVRK timestamp, offset-corrected to this host's clock) onto the context time, so
  ``context_time - measurement_time`` is the data's age and stale data is visible to the safety filter.
  A constant network delay is folded into the clock offset and so cannot be seen (no shared clock).
* The socket is read inside the station's own events (no receive thread): a Simulator pacing to
  real time sleeps holding the GIL, which starved a background thread into stale measurements.
* ``arm_fault`` is 1 while an arm is not ENABLED and homed (FAULT, or disabled/paused after start-up).
* ``scene_target_position`` is accepted and ignored (the real target is physical).
* Start-up (enable, home, wait) is `start_hardware`, a plain function called before simulating.
* The station refuses to forward a command that is non-finite, while the arm is not ENABLED and
  homed, or while its measurements are stale; it clips goals to the joint limits and caps the step
  from the latest measurement (a backstop below the PID tolerances; the safety filter upstream does
  the real rate limiting). Every refusal is counted (`HardwareStation.interventions`).
"""

import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem

from dvrk_drake import kinematics
from dvrk_drake.camera import CameraConfig, CameraModel
from dvrk_drake.plant import MountConfig, PlantConfig, build_plant
from dvrk_drake.hardware.crtk import CrtkArm, arm_kind, read_commands
from dvrk_drake.hardware.transport import DEFAULT_BIND_ADDRESS, RosbridgeTransport, SocketStreamerTransport


@dataclass
class ArmConnection:
    """One arm: its dVRK name and the client port its streamer sends to."""

    name: str = "PSM1"
    port: int = 48051
    enabled: bool = True
    # "HOST:PORT" to send commands to before the first datagram arrives ("" = learn it from the stream).
    streamer_address: str = ""
    # Per-tick cap on |goal - measured| per joint (m/rad); empty = 20 % of the PID tolerance in joint space.
    max_step: list[float] = field(default_factory=list)


@dataclass
class HardwareCameraConfig:
    """The ECM video feed (OpenCV VideoCapture)."""

    enabled: bool = False
    source: str = "0"          # device index, video file or stream URL
    width: int = 640
    height: int = 480
    period: float = 1.0 / 30.0  # s between frame reads
    # Pinhole model for `camera_model` [sugg: replace with the calibrated intrinsics of the real scope].
    fov_y: float = CameraConfig.fov_y


@dataclass
class HardwareConfig:
    """Everything the hardware station needs; every default lives here. Load with `load_hardware_config`."""

    psm: ArmConnection = field(default_factory=lambda: ArmConnection(name="PSM1", port=48051))
    ecm: ArmConnection = field(default_factory=lambda: ArmConnection(name="ECM", port=48053))
    bind_address: str = DEFAULT_BIND_ADDRESS  # never beyond loopback unless configured
    transport: str = "socket-streamer"        # or "rosbridge" (needs the 'ros' extra)
    rosbridge_host: str = "127.0.0.1"
    rosbridge_port: int = 9090
    control_period: float = 0.01              # s: servo_jp rate and measurement sampling (100 Hz)
    visualizer_publish_period: float = 1.0 / 32.0  # s, only with a Meshcat
    connect_timeout: float = 5.0              # s to wait for the first datagram of each arm
    enable_timeout: float = 5.0
    home_timeout: float = 30.0
    stale_after: float = 0.1                  # s: older measurements stop the command stream
    camera: HardwareCameraConfig = field(default_factory=HardwareCameraConfig)
    # World poses of the RCMs (the lab's registration); defaults: the simulated scene's mounts.
    psm_mount: MountConfig = field(default_factory=lambda: PlantConfig().psm_mount)
    ecm_mount: MountConfig = field(default_factory=lambda: PlantConfig().ecm_mount)

    def validate(self) -> "HardwareConfig":
        for label, arm, expected in (("psm", self.psm, "PSM"), ("ecm", self.ecm, "ECM")):
            if arm_kind(arm.name).name != expected:
                raise ValueError(f"HardwareConfig.{label}.name must be a {expected} arm name, got {arm.name!r}")
            if not 0 <= arm.port <= 65535:
                raise ValueError(f"HardwareConfig.{label}.port must be in [0, 65535], got {arm.port}")
            if arm.max_step and (len(arm.max_step) != arm_kind(arm.name).dof + (1 if expected == "PSM" else 0)
                                 or min(arm.max_step) <= 0):
                raise ValueError(f"HardwareConfig.{label}.max_step must be empty or {arm_kind(arm.name).dof}"
                                 f"{' + 1 (jaw)' if expected == 'PSM' else ''} positive numbers, got {arm.max_step}")
        if not self.psm.enabled and not self.ecm.enabled:
            raise ValueError("HardwareConfig: at least one of psm.enabled / ecm.enabled must be true")
        if self.transport not in ("socket-streamer", "rosbridge"):
            raise ValueError(f"HardwareConfig.transport must be 'socket-streamer' or 'rosbridge', got {self.transport!r}")
        for name in ("control_period", "connect_timeout", "enable_timeout", "home_timeout", "stale_after"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HardwareConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.camera.enabled and not self.camera.period > 0:
            raise ValueError(f"HardwareConfig.camera.period must be > 0, got {self.camera.period}")
        self.psm_mount.transform("HardwareConfig.psm_mount")
        self.ecm_mount.transform("HardwareConfig.ecm_mount")
        return self


def load_hardware_config(path=None, *, data: str | None = None) -> HardwareConfig:
    """HardwareConfig from a YAML file (or YAML text); unknown keys raise."""
    try:
        if data is not None:
            config = yaml_load_typed(schema=HardwareConfig, data=data)
        else:
            config = yaml_load_typed(schema=HardwareConfig, filename=str(path))
    except RuntimeError as error:
        raise ValueError(f"hardware config {path or '<text>'}: {error}") from None
    return config.validate()


def default_max_step(kind_name: str) -> np.ndarray:
    """20 % of the PID tracking tolerance per tick, in joint space (PSM wrist/jaw: the smallest
    actuator tolerance divided by the largest coupling gain, about 1.56)."""
    if kind_name == "PSM":
        tolerance = kinematics.PSM_MODEL.pid_tracking_error_tolerance
        wrist = min(tolerance[3:]) / 1.5632
        return 0.2 * np.array([tolerance[0], tolerance[1], tolerance[2], wrist, wrist, wrist, wrist])
    return 0.2 * np.asarray(kinematics.ECM_MODEL.pid_tracking_error_tolerance, dtype=float)


class _ClockMap:
    """Maps dVRK timestamps onto this host's monotonic clock: offset = min(received_at - ts), the
    usual minimum-delay estimate, so a sample's host time is ts + offset."""

    def __init__(self):
        self.offset = None

    def host_time(self, sample) -> float:
        if sample.timestamp <= 0.0:
            return sample.received_at
        offset = sample.received_at - sample.timestamp
        if self.offset is None or offset < self.offset:
            self.offset = offset
        return sample.timestamp + self.offset


class ArmHardwareInterface(LeafSystem):
    """One arm: sends ``servo_jp`` (and ``jaw/servo_jp``) at the control rate and outputs the latest
    measurements as discrete state sampled at the same rate.

    Inputs: ``position_command`` (n), ``jaw_command`` (1, PSM). Outputs: ``position_measured`` (n),
    ``jaw_measured`` (1, PSM), ``measurement_time`` (1, context clock), ``arm_fault`` (1).
    With ``arm=None`` (arm not configured) the measured outputs are NaN and nothing is sent.
    """

    def __init__(self, arm: CrtkArm | None, kind_name: str, control_period: float, stale_after: float,
                 max_step=None):
        super().__init__()
        self._arm = arm
        self._dof = 6 if kind_name == "PSM" else 4
        self._has_jaw = kind_name == "PSM"
        self._stale_after = stale_after
        model = kinematics.PSM_MODEL if self._has_jaw else kinematics.ECM_MODEL
        self._lower, self._upper = np.asarray(model.lower), np.asarray(model.upper)
        self._jaw_limits = kinematics.PSM_JAW_LIMITS
        self._max_step = np.asarray(max_step if max_step else default_max_step(kind_name), dtype=float)
        self._clock = _ClockMap()
        self._last_sequence = -1
        self.interventions = Counter()
        self.sent = 0
        n_state = self._dof + (1 if self._has_jaw else 0) + 2
        self._state_index = self.DeclareDiscreteState(np.full(n_state, np.nan))
        self._command = self.DeclareVectorInputPort("position_command", self._dof)
        self._jaw_command = self.DeclareVectorInputPort("jaw_command", 1) if self._has_jaw else None
        self.DeclareVectorOutputPort("position_measured", self._dof, self._output_slice(0, self._dof),
                                     prerequisites_of_calc={self.xd_ticket()})
        if self._has_jaw:
            self.DeclareVectorOutputPort("jaw_measured", 1, self._output_slice(self._dof, 1),
                                         prerequisites_of_calc={self.xd_ticket()})
        offset = self._dof + (1 if self._has_jaw else 0)
        self.DeclareVectorOutputPort("measurement_time", 1, self._output_slice(offset, 1),
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("arm_fault", 1, self._output_slice(offset + 1, 1),
                                     prerequisites_of_calc={self.xd_ticket()})
        self._time_index, self._fault_index = offset, offset + 1
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(control_period, 0.0, self._sample)
        if arm is not None:
            self.DeclarePeriodicPublishEvent(control_period, 0.0, self._send)

    @property
    def arm(self) -> CrtkArm | None:
        return self._arm

    def _output_slice(self, start, size):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state_index).value()[start:start + size])
        return calc

    # -- measurements

    def _read(self, context, state_vector, *, initial: bool) -> None:
        values = state_vector.get_mutable_value()
        if self._arm is None:
            values[:] = np.nan
            values[self._time_index] = context.get_time()  # nothing to be stale
            values[self._fault_index] = 0.0
            return
        sample = self._arm.transport.latest("measured_js")
        if sample is None:
            if initial:
                raise RuntimeError(f"no measurement from {self._arm.name} yet; call start_hardware(station) "
                                   "before simulating")
            return
        if sample.sequence != self._last_sequence:
            self._last_sequence = sample.sequence
            age = time.monotonic() - self._clock.host_time(sample)
            values[:self._dof] = sample.value.position
            values[self._time_index] = context.get_time() - max(age, 0.0)
        if self._has_jaw:
            jaw = self._arm.transport.latest("jaw/measured_js")
            if jaw is not None:
                values[self._dof] = jaw.value.position[0]
        state, _ = self._arm.operating_state()
        # A FAULT, or an arm no longer enabled and homed after start-up, is a fault for the diagram.
        ok = state is not None and state.state == "ENABLED" and state.is_homed
        values[self._fault_index] = 0.0 if ok else 1.0

    def _initialize(self, context, discrete_state):
        self._read(context, discrete_state.get_mutable_vector(self._state_index), initial=True)
        return EventStatus.Succeeded()

    def refresh(self, context) -> None:
        """Re-read the latest measurement into this system's state in ``context`` (reset time)."""
        self._last_sequence = -1
        self._read(context, context.get_mutable_discrete_state(self._state_index), initial=True)

    def _sample(self, context, discrete_state):
        vector = discrete_state.get_mutable_vector(self._state_index)
        vector.SetFromVector(context.get_discrete_state(self._state_index).value())
        self._read(context, vector, initial=False)

    # -- commands

    def _capped(self, goal, measured, max_step, lower, upper, what: str) -> np.ndarray:
        clipped = np.clip(goal, lower, upper)
        if np.any(clipped != goal):
            self.interventions[f"{what}_clipped_to_limits"] += 1
        step = np.clip(clipped - measured, -max_step, max_step)
        if np.any(measured + step != clipped):
            self.interventions[f"{what}_step_capped"] += 1
        return measured + step

    def _send(self, context):
        arm = self._arm
        command = self._command.Eval(context)
        state, _ = arm.operating_state()
        if state is None or state.state != "ENABLED" or not state.is_homed:
            self.interventions["held_not_ready"] += 1
            return EventStatus.DidNothing()
        if arm.last_receive_age() > self._stale_after:
            self.interventions["held_stale"] += 1
            return EventStatus.DidNothing()
        measured, _ = arm.measured_jp()
        if not np.all(np.isfinite(command)):
            self.interventions["held_nonfinite"] += 1
            return EventStatus.DidNothing()
        goal = self._capped(np.asarray(command), measured, self._max_step[:self._dof], self._lower, self._upper,
                            "position")
        try:
            arm.servo_jp(goal)
            self.sent += 1
            if self._has_jaw:
                jaw_command = self._jaw_command.Eval(context)
                jaw_measured, _ = arm.jaw.measured_jp()
                if np.all(np.isfinite(jaw_command)) and jaw_measured is not None:
                    arm.jaw.servo_jp(self._capped(np.asarray(jaw_command), jaw_measured, self._max_step[self._dof:],
                                                  *self._jaw_limits, "jaw"))
                else:
                    self.interventions["jaw_held"] += 1
        except (OSError, ConnectionError) as error:
            self.interventions["send_failed"] += 1
            self.last_send_error = str(error)
            return EventStatus.DidNothing()
        return EventStatus.Succeeded()


class _IgnoredInput(LeafSystem):
    """A sink for inputs the hardware cannot act on (the scene target is physical)."""

    def __init__(self, name: str, size: int):
        super().__init__()
        self.DeclareVectorInputPort(name, size)


class _Combine(LeafSystem):
    """measurement_time = the oldest of the arms' latest measurements; arm_fault = any arm's fault."""

    def __init__(self, count: int):
        super().__init__()
        times = [self.DeclareVectorInputPort(f"measurement_time_{i}", 1) for i in range(count)]
        faults = [self.DeclareVectorInputPort(f"arm_fault_{i}", 1) for i in range(count)]
        self.DeclareVectorOutputPort(
            "measurement_time", 1, lambda c, o: o.SetAtIndex(0, min(p.Eval(c)[0] for p in times)))
        self.DeclareVectorOutputPort(
            "arm_fault", 1, lambda c, o: o.SetAtIndex(0, max(p.Eval(c)[0] for p in faults)))


class _MeasuredToPlantPositions(LeafSystem):
    """Measured joints -> positions of the visual-only plant (mimic joints included); an arm without
    data (NaN) is drawn at home."""

    def __init__(self, M: np.ndarray, b: np.ndarray):
        super().__init__()
        self._M, self._b = M, b
        self._fallback = np.concatenate([kinematics.PSM_HOME, [0.0], kinematics.ECM_HOME])
        self._inputs = [self.DeclareVectorInputPort(name, size) for name, size in
                        (("psm_position_measured", 6), ("psm_jaw_measured", 1), ("ecm_position_measured", 4))]
        self.DeclareVectorOutputPort("plant_positions", M.shape[0], self._calc)

    def _calc(self, context, output):
        measured = np.concatenate([port.Eval(context) for port in self._inputs])
        measured = np.where(np.isfinite(measured), measured, self._fallback)
        output.SetFromVector(self._M @ measured + self._b)


def parse_address(text: str, field_name: str = "streamer_address"):
    """'HOST:PORT' -> (host, port); '' -> None (the streamer's address is learnt from its first datagram)."""
    if not text:
        return None
    host, _, port = text.rpartition(":")
    try:
        return host, int(port)
    except ValueError:
        raise ValueError(f"{field_name}: expected HOST:PORT, got {text!r}") from None


def connect_arm(config: HardwareConfig, arm: ArmConnection, field_name: str = "streamer_address",
                wrap_transport=None) -> CrtkArm:
    """The CRTK client of `arm` over the configured transport; `wrap_transport(transport)` may wrap it
    (e.g. to log every command)."""
    kind = arm_kind(arm.name)
    if config.transport == "rosbridge":
        transport = RosbridgeTransport(read_commands(kind), arm_name=arm.name, host=config.rosbridge_host,
                                       port=config.rosbridge_port, connect_timeout=config.connect_timeout)
    else:
        transport = SocketStreamerTransport(read_commands(kind), port=arm.port, bind_address=config.bind_address,
                                            streamer_address=parse_address(arm.streamer_address, field_name))
    if wrap_transport is not None:
        transport = wrap_transport(transport)
    return CrtkArm(transport, arm.name)


class HardwareStation(Diagram):
    """The station Diagram over real arms. Build with `make_hardware_station`."""

    def __init__(self, config: HardwareConfig, meshcat=None, arms: dict | None = None):
        super().__init__()
        self.config = config.validate()
        self.meshcat = meshcat
        builder = DiagramBuilder()
        self.arms: dict[str, CrtkArm] = {}
        interfaces = {}
        for label in ("psm", "ecm"):
            connection = getattr(config, label)
            arm = None
            if connection.enabled:
                arm = (arms or {}).get(label) or connect_arm(config, connection, f"{label}.streamer_address")
                if hasattr(arm.transport, "set_background"):
                    arm.transport.set_background(False)  # read in the station's events (module docstring)
                self.arms[label] = arm
            interface = builder.AddNamedSystem(f"{label}_hardware", ArmHardwareInterface(
                arm, label.upper(), config.control_period, config.stale_after, connection.max_step))
            interfaces[label] = interface
        psm, ecm = interfaces["psm"], interfaces["ecm"]
        builder.ExportInput(psm.GetInputPort("position_command"), "psm_position_command")
        builder.ExportInput(psm.GetInputPort("jaw_command"), "psm_jaw_command")
        builder.ExportInput(ecm.GetInputPort("position_command"), "ecm_position_command")
        target = builder.AddNamedSystem("scene_target_ignored", _IgnoredInput("scene_target_position", 3))
        builder.ExportInput(target.get_input_port(), "scene_target_position")
        builder.ExportOutput(psm.GetOutputPort("position_measured"), "psm_position_measured")
        builder.ExportOutput(psm.GetOutputPort("jaw_measured"), "psm_jaw_measured")
        builder.ExportOutput(ecm.GetOutputPort("position_measured"), "ecm_position_measured")
        live = [interfaces[label] for label in ("psm", "ecm") if getattr(config, label).enabled]
        combine = builder.AddNamedSystem("measurement_combine", _Combine(len(live)))
        for i, interface in enumerate(live):
            builder.Connect(interface.GetOutputPort("measurement_time"), combine.get_input_port(i))
            builder.Connect(interface.GetOutputPort("arm_fault"), combine.get_input_port(len(live) + i))
        builder.ExportOutput(combine.GetOutputPort("measurement_time"), "measurement_time")
        builder.ExportOutput(combine.GetOutputPort("arm_fault"), "arm_fault")
        self.camera = None
        if config.camera.enabled:
            from dvrk_drake.camera_input import CameraInput, CameraInputConfig

            camera = CameraInput(CameraInputConfig(source=config.camera.source, width=config.camera.width,
                                                   height=config.camera.height, period=config.camera.period))
            self.camera = builder.AddNamedSystem("camera_input", camera)
            builder.ExportOutput(camera.GetOutputPort("camera_rgb"), "camera_rgb")
        self.interfaces = interfaces
        self.visualizer = None
        if meshcat is not None:
            self.visualizer = self._add_visualizer(builder, interfaces, meshcat)
        self.X_W_psm_rcm = config.psm_mount.transform("HardwareConfig.psm_mount")
        self.X_W_ecm_rcm = config.ecm_mount.transform("HardwareConfig.ecm_mount")
        self.camera_model = CameraModel(CameraConfig(width=config.camera.width, height=config.camera.height,
                                                     fov_y=config.camera.fov_y))
        builder.BuildInto(self)

    def _add_visualizer(self, builder, interfaces, meshcat):
        """Meshcat view of the measured joints on a visual-only copy of the simulated plant."""
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
        from pydrake.systems.rendering import MultibodyPositionToGeometryPose

        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        dvrk = build_plant(PlantConfig(psm_mount=self.config.psm_mount, ecm_mount=self.config.ecm_mount), scene_graph)
        M, b = dvrk.command_to_positions()
        mapper = builder.AddNamedSystem("measured_to_plant_positions", _MeasuredToPlantPositions(M, b))
        builder.Connect(interfaces["psm"].GetOutputPort("position_measured"), mapper.get_input_port(0))
        builder.Connect(interfaces["psm"].GetOutputPort("jaw_measured"), mapper.get_input_port(1))
        builder.Connect(interfaces["ecm"].GetOutputPort("position_measured"), mapper.get_input_port(2))
        to_pose = builder.AddNamedSystem("joints_to_geometry", MultibodyPositionToGeometryPose(dvrk.plant))
        builder.Connect(mapper.get_output_port(), to_pose.get_input_port())
        builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(dvrk.plant.get_source_id()))
        self.dvrk = dvrk
        return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, MeshcatVisualizerParams(
            role=Role.kIllustration, publish_period=self.config.visualizer_publish_period))

    def _subcontext(self, system, context):
        """The subsystem's context from a root context, or from the station's own context."""
        try:
            return system.GetMyMutableContextFromRoot(context)
        except RuntimeError:
            return self.GetMutableSubsystemContext(system, context)

    def set_arm_positions(self, context, psm_q=None, ecm_q=None, jaw=None, timeout: float | None = None) -> None:
        """Move the real arms there with move_jp and wait (reset time, outside simulation steps), then
        load the new measurements into ``context`` (the station's or a root context containing it).
        None keeps a part; an arm that is not configured raises ValueError."""
        timeout = self.config.home_timeout if timeout is None else timeout
        goals = (("psm", psm_q, kinematics.PSM_LIMITS), ("ecm", ecm_q, kinematics.ECM_LIMITS))
        handles = []
        for label, q, (lower, upper) in goals:
            if q is None:
                continue
            q = np.asarray(q, dtype=float).reshape(-1)
            if q.shape != lower.shape or not np.all(np.isfinite(q)) or np.any(q < lower) or np.any(q > upper):
                raise ValueError(f"{label}_q: expected {lower.size} finite joints within the limits, got {q.tolist()}")
            if label not in self.arms:
                raise ValueError(f"{label}_q given but the {label.upper()} is not enabled in the HardwareConfig")
            handles.append((label, self.arms[label].move_jp(q)))
        if jaw is not None:
            low, high = kinematics.PSM_JAW_LIMITS
            if not (np.isfinite(jaw) and low <= jaw <= high) or "psm" not in self.arms:
                raise ValueError(f"jaw: expected an angle in [{low}, {high}] with the PSM enabled, got {jaw!r}")
            self.arms["psm"].jaw.move_jp([float(jaw)])
        for label, handle in handles:
            if not handle.wait(timeout=timeout):
                raise TimeoutError(f"{self.arms[label].name}: move_jp did not finish within {timeout} s "
                                   f"(state {self.arms[label].operating_state()[0]})")
        if jaw is not None:
            arm = self.arms["psm"]
            if not arm.transport.wait_until(lambda: abs(arm.jaw.setpoint_jp()[0][0] - jaw) < 1e-3, timeout):
                raise TimeoutError(f"{arm.name}: the jaw did not reach {jaw} rad within {timeout} s")
        for label, interface in self.interfaces.items():
            if label in self.arms:
                arm = self.arms[label]
                fresh = arm.transport.latest("measured_js").sequence
                arm.transport.wait_until(lambda: arm.transport.latest("measured_js").sequence > fresh,
                                         self.config.stale_after)
                interface.refresh(self._subcontext(interface, context))

    def set_scene_poses(self, context, target=None, distractors=None) -> None:
        """Nothing to do: on hardware the target and distractors are physical objects."""

    @property
    def interventions(self) -> dict:
        return {label: dict(interface.interventions) for label, interface in self.interfaces.items()}

    def close(self) -> None:
        for arm in self.arms.values():
            arm.close()
        if self.camera is not None:
            self.camera.close()


def make_hardware_station(config: HardwareConfig, meshcat=None, arms: dict | None = None) -> HardwareStation:
    """The hardware station for ``config``. ``arms`` may supply ready CrtkArm clients by label
    ('psm', 'ecm'), e.g. ones bound to ephemeral ports in tests. With ``meshcat`` the measured joints
    are drawn live on a visual-only copy of the simulated arms."""
    return HardwareStation(config, meshcat, arms)


def start_hardware(station: HardwareStation, *, home: bool = True) -> None:
    """Wait for each arm's stream, enable it and home it (outside any simulation step).

    Raises TimeoutError naming the arm, the port and the step that did not finish in time.
    """
    config = station.config
    for label, arm in station.arms.items():
        where = f"{arm.name} (client {getattr(arm.transport, 'bind_address', '?')}:{getattr(arm.transport, 'port', '?')})"
        if not arm.transport.wait_until(lambda: arm.operating_state()[0] is not None
                                        and arm.transport.latest("measured_js") is not None, config.connect_timeout):
            raise TimeoutError(f"{where}: no data from the dVRK within {config.connect_timeout} s; is the streamer "
                               f"running and sending to this port?")
        state, _ = arm.operating_state()
        if state.state == "FAULT":
            arm.disable(config.enable_timeout)
        if not arm.is_enabled() and not arm.enable(config.enable_timeout):
            raise TimeoutError(f"{where}: not ENABLED within {config.enable_timeout} s "
                               f"(state {arm.operating_state()[0]})")
        if home and not (arm.is_homed() and not arm.is_busy()):
            if not arm.home(config.home_timeout):
                raise TimeoutError(f"{where}: not homed within {config.home_timeout} s "
                                   f"(state {arm.operating_state()[0]})")
