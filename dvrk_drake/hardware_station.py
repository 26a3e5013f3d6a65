"""The hardware station: the contract ports of docs/contracts.md, backed by CRTK clients of a real
(or fake) dVRK instead of a MultibodyPlant.

A diagram built on the simulated station runs on this one unchanged (PSM2's ports too, when the scenario
has a PSM2: ``plant.psm2_mount`` and ``driver.psm2``; every arm is held and stopped on its own). Differences
a user must know:

* Run the simulator in real time (``Simulator.set_target_realtime_rate(1.0)``): commands go out
  and measurements come in on the wall clock. ``measurement_time`` maps each measurement's age
  (from the dVRK timestamp, offset-corrected to this host's clock) onto the context time, so
  ``context_time - measurement_time`` is the data's age and stale data is visible to the safety filter.
  A constant network delay is folded into the clock offset and so cannot be seen (no shared clock).
* The socket is read inside the station's own events (no receive thread): a Simulator pacing to
  real time sleeps holding the GIL, which starved a background thread into stale measurements.
* ``arm_fault`` is 1 while an arm is not ENABLED and homed (FAULT, or disabled/paused after start-up),
  and from the moment sustained staleness stopped it (``stale_stop_after``/``stale_stop_fraction``:
  hold, disable, `HardwareStation.stop_reason`).
* ``scene_target_position`` is accepted and ignored (the real target is physical).
* Start-up (enable, home, wait) is `start_hardware`, a plain function called before simulating.
* Until an arm's first valid measurement the station holds it (sends nothing; its measured outputs are
  NaN, so the IK and the safety filter downstream wait too); when none has arrived ``connect_timeout``
  s after the first control tick, the update event fails and the Simulator stops with an error naming
  the arm, its client port and its peer.
* The station refuses to forward a command that is non-finite, while the arm is not ENABLED and
  homed, or while its measurements are stale; it clips goals to the joint limits and caps the step
  from the latest verified measurement (a backstop below the PID tolerances; the safety filter
  upstream does the real rate limiting), and sends nothing that is outside the limits or over the cap
  after that. Every refusal is counted in the Context (`HardwareStation.interventions_in`).
"""

import time

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus, LeafSystem

from dvrk_drake import kinematics
from dvrk_drake.camera import CameraModel
from dvrk_drake.hardware.crtk import CrtkArm, arm_kind, read_commands
from dvrk_drake.hardware.transport import RosbridgeTransport, SocketStreamerTransport, resolve_address
from dvrk_drake.plant import PlantConfig, build_plant
from dvrk_drake.scenario import ArmConnection, CrtkDriver, DvrkScenario, default_max_step, parse_address
from dvrk_drake.station_interface import StationQueries, add_psm_measured_cp, command_parts

#: What `ArmHardwareInterface` counts (in its Context): every refusal, correction and send.
COUNTS = (
    "sent",
    "held_awaiting_measurement",
    "held_not_ready",
    "held_stale",
    "held_nonfinite",
    "held_unsafe_goal",
    "held_stopped",
    "position_clipped_to_limits",
    "position_step_capped",
    "jaw_clipped_to_limits",
    "jaw_step_capped",
    "jaw_held",
    "send_failed",
    "stopped_stale",
    "ticks_ready",
)
# Bookkeeping slots before the counts: the dVRK clock offset, the sequence and host arrival time of the
# measurements in the state, the current stale streak (ticks) and whether the arm was stopped (1) for
# sustained staleness, and the host time of the first control tick (NaN before it).
_OFFSET, _SEQUENCE, _RECEIVED, _JAW_SEQUENCE, _JAW_RECEIVED, _STREAK, _STOPPED, _FIRST_TICK = range(8)
_FIRST_COUNT = 8


def _host_time(book, sample) -> float:
    """The sample's time on this host's monotonic clock. The transport's clock mapping (adopted from several
    consistent samples, so one stamped far off cannot shift it) when it has one; otherwise dVRK timestamp +
    offset, with the offset the usual minimum-delay estimate min(received_at - timestamp) kept in ``book``."""
    if sample.host_time > 0.0:
        return sample.host_time
    offset = sample.received_at - sample.timestamp
    if np.isnan(book[_OFFSET]) or offset < book[_OFFSET]:
        book[_OFFSET] = offset
    return sample.timestamp + book[_OFFSET]


class ArmHardwareInterface(LeafSystem):
    """One arm: each control period reads the latest measurement into discrete state, then sends
    ``servo_jp`` (and ``jaw/servo_jp``) computed from that verified measurement.

    Inputs: ``position_command`` (n), ``jaw_command`` (1, PSM). Outputs: ``position_measured`` (n),
    ``jaw_measured`` (1, PSM), ``measurement_time`` (1, context clock), ``arm_fault`` (1).
    With ``arm=None`` (arm not configured) the measured outputs are NaN and nothing is sent.

    Only a valid measurement (``Valid`` true, timestamp > 0, accepted by the client's checks) updates the
    state, and the step cap is taken from it. Staleness that lasts ``stale_stop_after`` s, or covers more
    than ``stale_stop_fraction`` of the ticks once a second of them has passed, stops the arm: hold, then
    disable, ``arm_fault`` stays 1 and `stop_reason` says why. The counters, the clock offset and the stop
    live in the Context (`counts`).
    """

    def __init__(
        self,
        arm: CrtkArm | None,
        kind_name: str,
        control_period: float,
        stale_after: float,
        max_step=None,
        stale_stop_after: float = float("inf"),
        stale_stop_fraction: float = 1.0,
        first_measurement_timeout: float = float("inf"),
    ):
        super().__init__()
        self._arm = arm
        self._first_measurement_timeout = first_measurement_timeout
        self._dof = 6 if kind_name == "PSM" else 4
        self._has_jaw = kind_name == "PSM"
        self._period = control_period
        self._stale_after = stale_after
        self._stale_stop_ticks = stale_stop_after / control_period
        self._stale_stop_fraction = stale_stop_fraction
        model = kinematics.PSM_MODEL if self._has_jaw else kinematics.ECM_MODEL
        self._lower, self._upper = np.asarray(model.lower), np.asarray(model.upper)
        self._jaw_limits = kinematics.PSM_JAW_LIMITS
        self._max_step = np.asarray(max_step if max_step else default_max_step(kind_name), dtype=float)
        n_state = self._dof + (1 if self._has_jaw else 0) + 2
        self._state_index = self.DeclareDiscreteState(np.full(n_state, np.nan))
        book = np.zeros(_FIRST_COUNT + len(COUNTS))
        book[[_OFFSET, _SEQUENCE, _RECEIVED, _JAW_SEQUENCE, _JAW_RECEIVED, _FIRST_TICK]] = (
            np.nan,
            -1,
            -np.inf,
            -1,
            -np.inf,
            np.nan,
        )
        self._book_index = self.DeclareDiscreteState(book)
        self._command = self.DeclareVectorInputPort("position_command", self._dof)
        self._jaw_command = self.DeclareVectorInputPort("jaw_command", 1) if self._has_jaw else None
        self.DeclareVectorOutputPort(
            "position_measured", self._dof, self._output_slice(0, self._dof), prerequisites_of_calc={self.xd_ticket()}
        )
        if self._has_jaw:
            self.DeclareVectorOutputPort(
                "jaw_measured", 1, self._output_slice(self._dof, 1), prerequisites_of_calc={self.xd_ticket()}
            )
        offset = self._dof + (1 if self._has_jaw else 0)
        self.DeclareVectorOutputPort(
            "measurement_time", 1, self._output_slice(offset, 1), prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareVectorOutputPort(
            "arm_fault", 1, self._output_slice(offset + 1, 1), prerequisites_of_calc={self.xd_ticket()}
        )
        self._time_index, self._fault_index = offset, offset + 1
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(control_period, 0.0, self._update)

    @property
    def arm(self) -> CrtkArm | None:
        return self._arm

    @property
    def measurement_timeout(self) -> float:
        """s: an older measurement is stale (the scenario's timing.measurement_timeout)."""
        return self._stale_after

    @property
    def first_measurement_timeout(self) -> float:
        """s after the first control tick without any valid measurement that stop the run (connect_timeout)."""
        return self._first_measurement_timeout

    def _output_slice(self, start, size):
        def calc(context, output):
            output.SetFromVector(context.get_discrete_state(self._state_index).value()[start : start + size])

        return calc

    def counts(self, context) -> dict:
        """This arm's counters in ``context`` (this system's context) by name (`COUNTS`), non-zero only."""
        book = context.get_discrete_state(self._book_index).value()
        return {name: int(book[_FIRST_COUNT + i]) for i, name in enumerate(COUNTS) if book[_FIRST_COUNT + i]}

    def stopped(self, context) -> bool:
        return bool(context.get_discrete_state(self._book_index).value()[_STOPPED])

    def stop_reason(self, context) -> str:
        """Why the arm was stopped, with the counts ('' if it was not)."""
        if not self.stopped(context):
            return ""
        counts = self.counts(context)
        client = self._arm.transport.counters() if self._arm is not None else {}
        return (
            f"{self._arm.name}: measurements stale (older than {self._stale_after} s) for too long "
            f"({counts.get('held_stale', 0)} of {counts.get('ticks_ready', 0)} ready ticks stale); held and "
            f"disabled. Client: rejected {client.get('rejected', {})}, last reject {client.get('last_reject', '')!r}"
        )

    @staticmethod
    def _count(book, name: str, amount: int = 1) -> None:
        book[_FIRST_COUNT + COUNTS.index(name)] += amount

    # -- measurements

    def _read(self, context, values, book, ready: bool | None = None) -> None:
        """The latest measurement into ``values``; ``ready``: the arm's state this tick (read now if None)."""
        if self._arm is None:
            values[:] = np.nan
            values[self._time_index] = context.get_time()  # nothing to be stale
            values[self._fault_index] = 0.0
            return
        sample = self._arm.transport.latest("measured_js")
        if sample is None:
            return
        # One read per tick: the command below is capped from exactly this measurement.
        if sample.timestamp > 0.0 and sample.sequence != book[_SEQUENCE]:
            book[_SEQUENCE], book[_RECEIVED] = sample.sequence, sample.received_at
            age = time.monotonic() - _host_time(book, sample)
            values[: self._dof] = sample.value.position
            values[self._time_index] = context.get_time() - max(age, 0.0)
        if self._has_jaw:
            jaw = self._arm.transport.latest("jaw/measured_js")
            if jaw is not None and jaw.timestamp > 0.0 and jaw.sequence != book[_JAW_SEQUENCE]:
                book[_JAW_SEQUENCE], book[_JAW_RECEIVED] = jaw.sequence, jaw.received_at
                values[self._dof] = jaw.value.position[0]
        # A FAULT, or an arm no longer enabled and homed after start-up, is a fault for the diagram.
        ready = self._ready() if ready is None else ready
        values[self._fault_index] = 0.0 if ready and not book[_STOPPED] else 1.0

    def where(self) -> str:
        """The arm, its client port and its peer, for error messages."""
        return arm_where(self._arm)

    def _ready(self) -> bool:
        state = self._arm.operating_state_info()
        return state is not None and state.valid and state.state == "ENABLED" and state.is_homed

    def _initialize(self, context, discrete_state):
        book = discrete_state.get_mutable_vector(self._book_index).get_mutable_value()
        self._read(context, discrete_state.get_mutable_vector(self._state_index).get_mutable_value(), book)
        return EventStatus.Succeeded()

    def refresh(self, context) -> None:
        """Re-read the latest measurement into this system's state in ``context`` (reset time)."""
        book = context.get_mutable_discrete_state(self._book_index).get_mutable_value()
        book[[_SEQUENCE, _JAW_SEQUENCE]] = -1
        self._read(context, context.get_mutable_discrete_state(self._state_index).get_mutable_value(), book)

    def _update(self, context, discrete_state):
        values = discrete_state.get_mutable_vector(self._state_index).get_mutable_value()
        book = discrete_state.get_mutable_vector(self._book_index).get_mutable_value()
        values[:] = context.get_discrete_state(self._state_index).value()
        book[:] = context.get_discrete_state(self._book_index).value()
        # One read of the operating state per tick: the fault flag and the send decision agree.
        ready = self._arm is not None and self._ready()
        self._read(context, values, book, ready)
        if self._arm is not None and book[_SEQUENCE] < 0:  # nothing measured yet: hold, and wait so long
            self._count(book, "held_awaiting_measurement")
            now = time.monotonic()
            if np.isnan(book[_FIRST_TICK]):
                book[_FIRST_TICK] = now
            if now - book[_FIRST_TICK] > self._first_measurement_timeout:
                return EventStatus.Failed(  # no system pointer: pydrake 1.51 crashes on Failed(self, ...)
                    None,
                    f"{self.get_name()}: {self.where()}: no valid measurement within {self._first_measurement_timeout} s of the "
                    "first control tick (driver.connect_timeout); is the streamer (or `dvrk-sf fake-dvrk`) "
                    "running and sending to this port, and was start_hardware(station) called?",
                )
            return EventStatus.Succeeded()
        if self._arm is not None:
            self._send(context, values, book, ready)
            values[self._fault_index] = 0.0 if ready and not book[_STOPPED] else 1.0
        return EventStatus.Succeeded()

    # -- commands

    def _capped(self, book, goal, measured, max_step, lower, upper, what: str) -> np.ndarray:
        clipped = np.clip(goal, lower, upper)
        if np.any(clipped != goal):
            self._count(book, f"{what}_clipped_to_limits")
        step = np.clip(clipped - measured, -max_step, max_step)
        if np.any(measured + step != clipped):
            self._count(book, f"{what}_step_capped")
        return measured + step

    @staticmethod
    def _safe(goal, measured, max_step, lower, upper) -> bool:
        """The last check before a goal leaves: within the limits and within the cap of the measurement."""
        return bool(
            np.all(goal >= lower)
            and np.all(goal <= upper)
            and np.all(np.abs(goal - measured) <= max_step * (1.0 + 1e-9))
        )

    def _stale(self, book) -> None:
        self._count(book, "held_stale")
        book[_STREAK] += 1
        ticks = book[_FIRST_COUNT + COUNTS.index("ticks_ready")]
        stale = book[_FIRST_COUNT + COUNTS.index("held_stale")]
        if book[_STREAK] >= self._stale_stop_ticks or (
            ticks * self._period >= 1.0 and stale > self._stale_stop_fraction * ticks
        ):
            book[_STOPPED] = 1.0
            self._count(book, "stopped_stale")
            try:  # hold where it is, then disable, as the dVRK expects before anything else happens
                self._arm.hold()
                self._arm.state_command("disable")
            except (OSError, ConnectionError):
                self._count(book, "send_failed")

    def _send(self, context, values, book, ready: bool) -> None:
        arm = self._arm
        if book[_STOPPED]:
            self._count(book, "held_stopped")
            return
        if not ready:
            self._count(book, "held_not_ready")
            return
        self._count(book, "ticks_ready")
        measured = values[: self._dof].copy()
        if time.monotonic() - book[_RECEIVED] > self._stale_after or not np.all(np.isfinite(measured)):
            self._stale(book)
            return
        book[_STREAK] = 0
        command = np.asarray(self._command.Eval(context), dtype=float)
        if not np.all(np.isfinite(command)):
            self._count(book, "held_nonfinite")
            return
        max_step = self._max_step[: self._dof]
        goal = self._capped(book, command, measured, max_step, self._lower, self._upper, "position")
        if not self._safe(goal, measured, max_step, self._lower, self._upper):
            self._count(book, "held_unsafe_goal")  # e.g. a measurement in the margin beyond a limit
            return
        try:
            arm.servo_jp(goal)
            self._count(book, "sent")
            if self._has_jaw:
                self._send_jaw(context, values, book)
        except (OSError, ConnectionError):  # counted; the client's own counters keep the reason
            self._count(book, "send_failed")

    def _send_jaw(self, context, values, book) -> None:
        jaw_command = np.asarray(self._jaw_command.Eval(context), dtype=float)
        jaw_measured = values[self._dof : self._dof + 1].copy()
        if not (
            np.all(np.isfinite(jaw_command))
            and np.all(np.isfinite(jaw_measured))
            and time.monotonic() - book[_JAW_RECEIVED] <= self._stale_after
        ):
            self._count(book, "jaw_held")
            return
        jaw_step = self._max_step[self._dof :]
        goal = self._capped(book, jaw_command, jaw_measured, jaw_step, *self._jaw_limits, "jaw")
        if not self._safe(goal, jaw_measured, jaw_step, *self._jaw_limits):
            self._count(book, "jaw_held")
            return
        self._arm.jaw.servo_jp(goal)


def _check_peer(arm: CrtkArm, connection: ArmConnection, field_name: str) -> None:
    """A ready client handed to the station must talk to the configured streamer and to no one else (a
    rosbridge client has no peer of its own: the bridge routes by topic)."""
    expected = parse_address(connection.streamer_address, field_name)
    if expected is None or not hasattr(arm.transport, "peer"):
        return
    peer = arm.transport.peer
    if peer is not None and tuple(peer) != tuple(resolve_address(expected)):
        raise ValueError(
            f"{field_name}: {connection.streamer_address!r}, but the {arm.name} client's peer is {peer[0]}:{peer[1]}"
        )
    if peer is None:
        raise ValueError(
            f"{field_name}: {connection.streamer_address!r}, but the {arm.name} client handed to the "
            "station accepts the first sender as its peer; build it with that streamer_address"
        )


def arm_where(arm: CrtkArm) -> str:
    """'PSM1 (client port HOST:PORT, peer HOST:PORT)': an arm as error messages name it."""
    transport = arm.transport
    peer = getattr(transport, "peer", None)
    return (
        f"{arm.name} (client port {getattr(transport, 'bind_address', '?')}:{getattr(transport, 'port', '?')}, "
        f"peer {'any first sender' if peer is None else f'{peer[0]}:{peer[1]}'})"
    )


def _near(setpoint, goal: float) -> bool:
    """A jaw setpoint (None before any arrives) within 1 mrad of ``goal``."""
    return setpoint is not None and abs(float(setpoint[0]) - goal) < 1e-3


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
            "measurement_time", 1, lambda c, o: o.SetAtIndex(0, min(p.Eval(c)[0] for p in times))
        )
        self.DeclareVectorOutputPort("arm_fault", 1, lambda c, o: o.SetAtIndex(0, max(p.Eval(c)[0] for p in faults)))


class _MeasuredToPlantPositions(LeafSystem):
    """Measured joints -> positions of the visual-only plant (mimic joints included); an arm without
    data (NaN) is drawn at home. ``arms``: the arm labels, in command order (the columns of `M`)."""

    def __init__(self, M: np.ndarray, b: np.ndarray, arms=("psm", "ecm")):
        super().__init__()
        self._M, self._b = M, b
        homes = {
            "psm": [kinematics.PSM_HOME, [0.0]],
            "psm2": [kinematics.PSM_HOME, [0.0]],
            "ecm": [kinematics.ECM_HOME],
        }
        self._fallback = np.concatenate([part for arm in arms for part in homes[arm]])
        self._inputs = [self.DeclareVectorInputPort(f"{stem}_measured", size) for stem, size in command_parts(arms)]
        self.DeclareVectorOutputPort("plant_positions", M.shape[0], self._calc)

    def _calc(self, context, output):
        measured = np.concatenate([port.Eval(context) for port in self._inputs])
        measured = np.where(np.isfinite(measured), measured, self._fallback)
        output.SetFromVector(self._M @ measured + self._b)


def connect_arm(
    driver: CrtkDriver, arm: ArmConnection, field_name: str = "streamer_address", wrap_transport=None
) -> CrtkArm:
    """The CRTK client of `arm` over the driver's transport, its peer fixed to the arm's streamer_address;
    `wrap_transport(transport)` may wrap it (e.g. to log every command)."""
    kind = arm_kind(arm.name)
    if driver.transport == "rosbridge":
        transport = RosbridgeTransport(
            read_commands(kind),
            arm_name=arm.name,
            host=driver.rosbridge_host,
            port=driver.rosbridge_port,
            connect_timeout=driver.connect_timeout,
        )
    else:
        transport = SocketStreamerTransport(
            read_commands(kind),
            port=arm.port,
            bind_address=driver.bind_address,
            streamer_address=parse_address(arm.streamer_address, field_name),
            max_clock_lead=driver.max_clock_lead,
        )
    if wrap_transport is not None:
        transport = wrap_transport(transport)
    return CrtkArm(transport, arm.name)


class HardwareStation(StationQueries, Diagram):
    """The station Diagram over real arms, for a `DvrkScenario` with a ``CrtkDriver``; build it with
    ``make_station(scenario, meshcat, arms)``. ``arms`` may supply ready CrtkArm clients by label ('psm',
    'ecm', 'psm2'), e.g. ones bound to ephemeral ports in tests. With ``meshcat`` the measured joints are drawn
    live on a visual-only copy of the simulated arms."""

    def __init__(self, scenario: DvrkScenario, meshcat=None, arms: dict | None = None):
        super().__init__()
        if not isinstance(scenario.driver, CrtkDriver):
            raise ValueError(
                f"HardwareStation: the scenario's driver is {type(scenario.driver).__name__}, expected a CrtkDriver"
            )
        self.scenario = scenario.validate()
        self.driver = driver = scenario.driver
        stale_after = scenario.timing.measurement_timeout
        self.meshcat = meshcat
        builder = DiagramBuilder()
        self.arms: dict[str, CrtkArm] = {}
        interfaces = {}
        for label, connection in driver.connections().items():
            arm = None
            if connection.enabled:
                arm = (arms or {}).get(label) or connect_arm(driver, connection, f"driver.{label}.streamer_address")
                _check_peer(arm, connection, f"driver.{label}.streamer_address")
                if hasattr(arm.transport, "set_background"):
                    arm.transport.set_background(False)  # read in the station's events (module docstring)
                self.arms[label] = arm
            interface = builder.AddNamedSystem(
                f"{label}_hardware",
                ArmHardwareInterface(
                    arm,
                    "ECM" if label == "ecm" else "PSM",
                    driver.servo_period,
                    stale_after,
                    connection.max_step,
                    driver.stale_stop_after,
                    driver.stale_stop_fraction,
                    driver.connect_timeout,
                ),
            )
            interfaces[label] = interface
        for label, interface in interfaces.items():  # the simulated station's port names
            builder.ExportInput(interface.GetInputPort("position_command"), f"{label}_position_command")
            if label != "ecm":
                builder.ExportInput(interface.GetInputPort("jaw_command"), f"{label}_jaw_command")
        target = builder.AddNamedSystem("scene_target_ignored", _IgnoredInput("scene_target_position", 3))
        builder.ExportInput(target.get_input_port(), "scene_target_position")
        for label, interface in interfaces.items():
            builder.ExportOutput(interface.GetOutputPort("position_measured"), f"{label}_position_measured")
            if label != "ecm":
                builder.ExportOutput(interface.GetOutputPort("jaw_measured"), f"{label}_jaw_measured")
        self.X_W_psm_rcm = scenario.plant.psm_mount.transform("plant.psm_mount")
        self.X_W_ecm_rcm = scenario.plant.ecm_mount.transform("plant.ecm_mount")
        self.X_W_psm2_rcm = None if driver.psm2 is None else scenario.plant.psm2_mount.transform("plant.psm2_mount")
        for label in ("psm", "psm2"):
            if label in interfaces:
                X_W_rcm = getattr(self, f"X_W_{label}_rcm")
                add_psm_measured_cp(builder, X_W_rcm, interfaces[label].GetOutputPort("position_measured"), label)
        live = [interfaces[label] for label in driver.enabled_arms()]
        combine = builder.AddNamedSystem("measurement_combine", _Combine(len(live)))
        for i, interface in enumerate(live):
            builder.Connect(interface.GetOutputPort("measurement_time"), combine.get_input_port(i))
            builder.Connect(interface.GetOutputPort("arm_fault"), combine.get_input_port(len(live) + i))
        builder.ExportOutput(combine.GetOutputPort("measurement_time"), "measurement_time")
        builder.ExportOutput(combine.GetOutputPort("arm_fault"), "arm_fault")
        self.camera = None
        if scenario.camera.enabled:
            from dvrk_drake.camera_input import CameraInput, CameraInputConfig

            camera = CameraInput(
                CameraInputConfig(
                    source=driver.video.source,
                    width=scenario.camera.width,
                    height=scenario.camera.height,
                    period=driver.video.period,
                )
            )
            self.camera = builder.AddNamedSystem("camera_input", camera)
            builder.ExportOutput(camera.GetOutputPort("camera_rgb"), "camera_rgb")
        self.interfaces = interfaces
        self.visualizer = None
        if meshcat is not None:
            self.visualizer = self._add_visualizer(builder, interfaces, meshcat)
        self.camera_model = CameraModel(scenario.camera)
        builder.BuildInto(self)

    def _add_visualizer(self, builder, interfaces, meshcat):
        """Meshcat view of the measured joints on a visual-only copy of the simulated plant."""
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
        from pydrake.systems.rendering import MultibodyPositionToGeometryPose

        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        mounts = self.scenario.plant
        dvrk = build_plant(
            PlantConfig(psm_mount=mounts.psm_mount, ecm_mount=mounts.ecm_mount, psm2_mount=mounts.psm2_mount),
            scene_graph,
        )
        M, b = dvrk.command_to_positions()
        mapper = builder.AddNamedSystem("measured_to_plant_positions", _MeasuredToPlantPositions(M, b, dvrk.arms))
        for label in dvrk.arms:
            interface = interfaces[label]
            builder.Connect(
                interface.GetOutputPort("position_measured"), mapper.GetInputPort(f"{label}_position_measured")
            )
            if label != "ecm":
                builder.Connect(interface.GetOutputPort("jaw_measured"), mapper.GetInputPort(f"{label}_jaw_measured"))
        to_pose = builder.AddNamedSystem("joints_to_geometry", MultibodyPositionToGeometryPose(dvrk.plant))
        builder.Connect(mapper.get_output_port(), to_pose.get_input_port())
        builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(dvrk.plant.get_source_id()))
        self.dvrk = dvrk
        return MeshcatVisualizer.AddToBuilder(
            builder,
            scene_graph,
            meshcat,
            MeshcatVisualizerParams(role=Role.kIllustration, publish_period=self.scenario.visualizer_publish_period),
        )

    def _subcontext(self, system, context):
        """The subsystem's context from a root context, or from the station's own context."""
        try:
            return system.GetMyMutableContextFromRoot(context)
        except RuntimeError:
            return self.GetMutableSubsystemContext(system, context)

    def set_arm_positions(
        self, context, psm_q=None, ecm_q=None, jaw=None, psm2_q=None, psm2_jaw=None, timeout: float | None = None
    ) -> None:
        """Move the real arms there with move_jp and wait (reset time, outside simulation steps), then
        load the new measurements into ``context`` (the station's or a root context containing it).
        None keeps a part; an arm that is not configured raises ValueError."""
        timeout = self.driver.home_timeout if timeout is None else timeout
        goals = (
            ("psm", psm_q, kinematics.PSM_LIMITS),
            ("ecm", ecm_q, kinematics.ECM_LIMITS),
            ("psm2", psm2_q, kinematics.PSM_LIMITS),
        )
        moves = []  # every goal is checked before any arm moves
        for label, q, (lower, upper) in goals:
            if q is None:
                continue
            q = np.asarray(q, dtype=float).reshape(-1)
            if q.shape != lower.shape or not np.all(np.isfinite(q)) or np.any(q < lower) or np.any(q > upper):
                raise ValueError(f"{label}_q: expected {lower.size} finite joints within the limits, got {q.tolist()}")
            if label not in self.arms:
                raise ValueError(f"{label}_q given but the {label.upper()} is not enabled in the scenario's driver")
            moves.append((label, q))
        jaws = [(label, name, value) for label, name, value in (("psm", "jaw", jaw), ("psm2", "psm2_jaw", psm2_jaw))]
        jaws = [entry for entry in jaws if entry[2] is not None]
        for label, name, value in jaws:
            low, high = kinematics.PSM_JAW_LIMITS
            if not (np.isfinite(value) and low <= value <= high) or label not in self.arms:
                raise ValueError(
                    f"{name}: expected an angle in [{low}, {high}] with the {label.upper()} enabled, got {value!r}"
                )
        handles = [(label, self.arms[label].move_jp(q)) for label, q in moves]
        for label, _, value in jaws:
            self.arms[label].jaw.move_jp([float(value)])
        for label, handle in handles:
            if not handle.wait(timeout=timeout):
                raise TimeoutError(
                    f"{self.arms[label].name}: move_jp did not finish within {timeout} s "
                    f"(state {self.arms[label].operating_state()})"
                )
        for label, _, value in jaws:
            arm = self.arms[label]
            if not arm.transport.wait_until(lambda: _near(arm.jaw.setpoint_jp(), value), timeout):
                raise TimeoutError(f"{arm.name}: the jaw did not reach {value} rad within {timeout} s")
        for label, interface in self.interfaces.items():
            if label in self.arms:
                arm = self.arms[label]
                fresh = arm.transport.latest("measured_js").sequence
                arm.transport.wait_until(
                    lambda: arm.transport.latest("measured_js").sequence > fresh,
                    self.scenario.timing.measurement_timeout,
                )
                interface.refresh(self._subcontext(interface, context))

    def set_scene_poses(self, context, target=None, distractors=None) -> None:
        """Nothing to do: on hardware the target and distractors are physical objects."""

    def interventions_in(self, context) -> dict:
        """Each arm's counts in ``context`` (the station's or a root context containing it)."""
        return {
            label: interface.counts(self._subcontext(interface, context))
            for label, interface in self.interfaces.items()
        }

    def stop_reason(self, context) -> str:
        """Why an arm was stopped for sustained staleness ('' if none was), with the counts."""
        return "; ".join(
            filter(
                None,
                (interface.stop_reason(self._subcontext(interface, context)) for interface in self.interfaces.values()),
            )
        )

    def close(self) -> None:
        for arm in self.arms.values():
            arm.close()
        if self.camera is not None:
            self.camera.close()


def start_hardware(station: HardwareStation, *, home: bool = True) -> None:
    """Wait for each arm's stream, enable it and home it (outside any simulation step).

    Raises TimeoutError naming the arm, its client port, its peer and the step that did not finish in time.
    """
    config = station.driver
    for label, arm in station.arms.items():
        where = arm_where(arm)

        def streaming():
            sample = arm.transport.latest("measured_js")
            return arm.operating_state() is not None and sample is not None and sample.timestamp > 0.0

        if not arm.transport.wait_until(streaming, config.connect_timeout):
            raise TimeoutError(
                f"{where}: no data from the dVRK within {config.connect_timeout} s; is the streamer "
                f"running and sending to this port?"
            )
        if arm.operating_state() == "FAULT":
            arm.disable(config.enable_timeout)
        if not arm.is_enabled() and not arm.enable(config.enable_timeout):
            raise TimeoutError(f"{where}: not ENABLED within {config.enable_timeout} s (state {arm.operating_state()})")
        if home and not (arm.is_homed() and not arm.is_busy()):
            if not arm.home(config.home_timeout):
                raise TimeoutError(f"{where}: not homed within {config.home_timeout} s (state {arm.operating_state()})")
