"""`CrtkArm`: a CRTK-shaped client of one dVRK arm over any transport.

Method names and return shapes follow crtk_python_client (crtk/utils.py): a read returns the data in SI
units (``q = arm.measured_jp()`` is the array), and with ``extra=True`` the data and the dVRK's timestamp
(``q, t = arm.measured_jp(extra=True)``). Where crtk_python_client raises because nothing valid has
arrived, these return None (timestamp 0.0 with ``extra``): nothing received yet, or the arm marked the
value invalid (e.g. Cartesian data before homing). ``operating_state()`` is the state name, as in
crtk_python_client; `operating_state_info` is the whole record (state, homed, busy). Commands go out as
sawSocketStreamer write/void commands.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from dvrk_drake import kinematics
from dvrk_drake.hardware import wire
from dvrk_drake.hardware.transport import DEFAULT_BIND_ADDRESS, ReadCommand, SocketStreamerTransport


@dataclass(frozen=True)
class ArmKind:
    """What differs between PSM and ECM for the client."""

    name: str
    dof: int
    has_jaw: bool
    lower: np.ndarray
    upper: np.ndarray
    goal_tolerance: float


PSM_KIND = ArmKind("PSM", 6, True, *kinematics.PSM_LIMITS, kinematics.PSM_MODEL.goal_tolerance)
ECM_KIND = ArmKind("ECM", 4, False, *kinematics.ECM_LIMITS, kinematics.ECM_MODEL.goal_tolerance)


def arm_kind(arm_name: str) -> ArmKind:
    """PSM1/PSM2/PSM3 -> PSM, ECM -> ECM (the dVRK's arm names)."""
    upper = str(arm_name).upper()
    if upper.startswith("PSM"):
        return PSM_KIND
    if upper.startswith("ECM"):
        return ECM_KIND
    raise ValueError(f"arm name must start with PSM or ECM (e.g. 'PSM1', 'ECM'), got {arm_name!r}")


#: Measured joints may lie this fraction of each joint's range beyond its limits (encoder noise, the
#: PID's overshoot at a limit); anything further is not a measurement of this arm.
LIMIT_MARGIN = 0.02


def measurement_bounds(lower, upper) -> tuple[tuple, tuple]:
    """(lower, upper) of an accepted measurement: the limits widened by `LIMIT_MARGIN` of the range."""
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    margin = LIMIT_MARGIN * (upper - lower)
    return tuple((lower - margin).tolist()), tuple((upper + margin).tolist())


#: Largest distance (m) of a servo_cp goal from the measured pose: streamed goals are small steps (the arm
#: jumps to each at its next tick).
CARTESIAN_SERVO_STEP = 0.05


def _workspace_diameter(lower, upper, forward) -> float:
    """Twice the farthest tip distance from the RCM over a grid of the joint ranges (m): no reachable goal is
    farther than this from any reachable pose."""
    grid = np.stack(np.meshgrid(*np.linspace(lower, upper, 3).T, indexing="ij"), -1).reshape(-1, len(lower))
    return float(2.0 * np.linalg.norm(forward(grid)[..., :3, 3], axis=-1).max())


#: Largest distance (m) of a move_cp goal from the measured pose, per arm kind (about 0.51 m PSM, 0.56 m ECM).
CARTESIAN_MOVE_RANGE = {
    "PSM": 1.1 * _workspace_diameter(*kinematics.PSM_LIMITS, kinematics.psm_forward),
    "ECM": 1.1 * _workspace_diameter(*kinematics.ECM_LIMITS, kinematics.ecm_forward),
}


def read_commands(kind: ArmKind) -> list[ReadCommand]:
    """The read commands and events a streamer config for this arm lists (streamerPSM1.json style);
    joint states outside `measurement_bounds` are rejected by the transport."""
    joints = measurement_bounds(kind.lower, kind.upper)
    jaw = measurement_bounds(*([limit] for limit in kinematics.PSM_JAW_LIMITS))
    commands = [
        ReadCommand("measured_js", "prmStateJoint", kind.dof, lower=joints[0], upper=joints[1]),
        ReadCommand("setpoint_js", "prmStateJoint", kind.dof, lower=joints[0], upper=joints[1]),
        ReadCommand("measured_cp", "prmPositionCartesianGet"),
        ReadCommand("local/measured_cp", "prmPositionCartesianGet"),
        ReadCommand("operating_state", "prmOperatingState", is_event=True),
    ]
    if kind.has_jaw:
        commands += [
            ReadCommand("jaw/measured_js", "prmStateJoint", 1, lower=jaw[0], upper=jaw[1]),
            ReadCommand("jaw/setpoint_js", "prmStateJoint", 1, lower=jaw[0], upper=jaw[1]),
        ]
    return commands


class MoveHandle:
    """Returned by ``move_*``: ``wait()`` blocks until the arm has started and finished the move."""

    # How long to wait for the arm to report is_busy before judging by the setpoint alone.
    BUSY_START_TIMEOUT = 0.5

    def __init__(self, arm: "CrtkArm", goal: np.ndarray | None, setpoint_name: str, start_sequence: int):
        self._arm = arm
        self._goal = goal
        self._setpoint_name = setpoint_name
        self._start_sequence = start_sequence
        self._seen_busy = False

    def _state_after_start(self):
        sample = self._arm.transport.latest("operating_state")
        if sample is None or sample.sequence <= self._start_sequence:
            return None
        return sample.value

    def is_busy(self) -> bool:
        state = self._state_after_start()
        if state is not None and state.is_busy:
            self._seen_busy = True
        return state is None or state.is_busy

    def _at_goal(self) -> bool:
        if self._goal is None:
            return False
        sample = self._arm.transport.latest(self._setpoint_name)
        return sample is not None and bool(
            np.all(np.abs(sample.value.position - self._goal) <= self._arm.kind.goal_tolerance)
        )

    def wait(self, is_busy: bool = False, timeout: float = 30.0) -> bool:
        """Wait for the move to finish (``is_busy=True``: only for it to start). True on success."""
        deadline = time.monotonic() + timeout
        transport = self._arm.transport

        def started():
            state = self._state_after_start()
            if state is not None and state.is_busy:
                self._seen_busy = True
            return self._seen_busy

        transport.wait_until(started, min(self.BUSY_START_TIMEOUT, timeout))
        if is_busy:
            return self._seen_busy
        if not self._seen_busy:
            return bool(self._at_goal())

        def finished():
            state = self._state_after_start()
            return state is not None and not state.is_busy

        if not transport.wait_until(finished, max(0.0, deadline - time.monotonic())):
            return False
        return self._arm.operating_state() == "ENABLED"


class _Jaw:
    """``arm.jaw``: the PSM jaw as a 1-joint arm (``jaw/measured_js`` etc.)."""

    def __init__(self, arm: "CrtkArm"):
        self._arm = arm

    def measured_js(self, extra: bool = False):
        return self._arm._joint_state("jaw/measured_js", extra)

    def measured_jp(self, extra: bool = False):
        return self._arm._read("jaw/measured_js", "position", extra)

    def setpoint_js(self, extra: bool = False):
        return self._arm._joint_state("jaw/setpoint_js", extra)

    def setpoint_jp(self, extra: bool = False):
        return self._arm._read("jaw/setpoint_js", "position", extra)

    def servo_jp(self, goal) -> None:
        self._arm.transport.send(
            "jaw/servo_jp",
            wire.joint_set_payload(
                _check_goal(goal, 1, "jaw goal", *kinematics.PSM_JAW_LIMITS, self._arm.clipped_goals)
            ),
        )

    def move_jp(self, goal) -> MoveHandle:
        goal = _check_goal(goal, 1, "jaw goal", *kinematics.PSM_JAW_LIMITS, self._arm.clipped_goals)
        return self._arm._move("jaw/move_jp", wire.joint_set_payload(goal), goal, "jaw/setpoint_js")


def _check_goal(goal, length: int, name: str, lower, upper, counts=None) -> np.ndarray:
    """The goal as an array clipped to [lower, upper], as the dVRK's clip_jp would (the last check before
    a joint goal leaves the process; ``counts[name]`` counts the clipped ones); ValueError unless it has
    ``length`` finite entries."""
    array = np.asarray(goal, dtype=float).reshape(-1)
    if array.size != length:
        raise ValueError(f"{name} must have {length} entries, got {array.size}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    clipped = np.clip(array, lower, upper)
    if counts is not None and np.any(clipped != array):
        counts[name] += 1
    return clipped


class CrtkArm:
    """CRTK client of one arm (``PSM1``, ``ECM``, ...) over a transport (`SocketStreamerTransport` default)."""

    def __init__(self, transport, name: str):
        self.name = name
        self.kind = arm_kind(name)
        self.transport = transport
        self.jaw = _Jaw(self) if self.kind.has_jaw else None
        self.clipped_goals = Counter()  # joint goals clipped to the limits before sending, per command

    @classmethod
    def socket_streamer(
        cls,
        name: str,
        *,
        port: int = 0,
        bind_address: str = DEFAULT_BIND_ADDRESS,
        streamer_address: tuple[str, int] | None = None,
        **transport_options,
    ) -> "CrtkArm":
        """Client bound to ``bind_address:port`` (the port the arm's streamer sends to); other keywords go
        to `SocketStreamerTransport`."""
        transport = SocketStreamerTransport(
            read_commands(arm_kind(name)),
            port=port,
            bind_address=bind_address,
            streamer_address=streamer_address,
            **transport_options,
        )
        return cls(transport, name)

    # -- reads

    def _read(self, name: str, part: str, extra: bool):
        """The latest valid sample's ``part`` (a copy; None if none), with its timestamp when ``extra``."""
        sample = self.transport.latest(name)
        valid = sample is not None and sample.timestamp > 0.0  # timestamp 0: the arm marked it invalid
        value = getattr(sample.value, part).copy() if valid else None
        return (value, sample.timestamp if valid else 0.0) if extra else value

    def _joint_state(self, name: str, extra: bool):
        position, stamp = self._read(name, "position", True)
        sample = self.transport.latest(name)
        state = (None, None, None) if position is None else (position, sample.value.velocity, sample.value.effort)
        return (*state, stamp) if extra else state

    def measured_js(self, extra: bool = False):
        """(position, velocity, effort); with ``extra`` (position, velocity, effort, timestamp)."""
        return self._joint_state("measured_js", extra)

    def measured_jp(self, extra: bool = False):
        """Joint positions; with ``extra`` (positions, timestamp)."""
        return self._read("measured_js", "position", extra)

    def setpoint_js(self, extra: bool = False):
        return self._joint_state("setpoint_js", extra)

    def setpoint_jp(self, extra: bool = False):
        return self._read("setpoint_js", "position", extra)

    def measured_cp(self, extra: bool = False):
        """4x4 pose in the arm's base frame; with ``extra`` (pose, timestamp)."""
        return self._read("measured_cp", "pose", extra)

    def local_measured_cp(self, extra: bool = False):
        """4x4 pose in the RCM frame; with ``extra`` (pose, timestamp)."""
        return self._read("local/measured_cp", "pose", extra)

    def operating_state(self, extra: bool = False):
        """The state name ('ENABLED', 'DISABLED', 'PAUSED', 'FAULT'; None before any); with ``extra``
        (name, timestamp)."""
        info, stamp = self.operating_state_info(extra=True)
        name = None if info is None else info.state
        return (name, stamp) if extra else name

    def operating_state_info(self, extra: bool = False):
        """The whole operating state (wire.OperatingState: state, is_homed, is_busy, valid; None before any);
        with ``extra`` (state, timestamp)."""
        sample = self.transport.latest("operating_state")
        info = None if sample is None else sample.value
        return (info, 0.0 if sample is None else sample.timestamp) if extra else info

    def _state_is(self, predicate) -> bool:
        state = self.operating_state_info()
        return state is not None and predicate(state)

    def is_enabled(self) -> bool:
        return self._state_is(lambda s: s.state == "ENABLED")

    def is_homed(self) -> bool:
        return self._state_is(lambda s: s.is_homed)

    def is_busy(self) -> bool:
        return self._state_is(lambda s: s.is_busy)

    def is_fault(self) -> bool:
        return self._state_is(lambda s: s.state == "FAULT")

    def last_receive_age(self, name: str = "measured_js") -> float:
        """Seconds since the latest valid sample of ``name`` arrived (inf if none)."""
        sample = self.transport.latest(name)
        if sample is None or sample.timestamp <= 0.0:
            return float("inf")
        return time.monotonic() - sample.received_at

    # -- state commands

    def state_command(self, command: str) -> None:
        self.transport.send("state_command", wire.parse_state_command(command))

    def _command_and_wait(self, command: str, predicate, timeout: float) -> bool:
        self.state_command(command)
        return self.transport.wait_until(lambda: self._state_is(predicate), timeout)

    def enable(self, timeout: float = 5.0) -> bool:
        return self._command_and_wait("enable", lambda s: s.state == "ENABLED", timeout)

    def disable(self, timeout: float = 5.0) -> bool:
        return self._command_and_wait("disable", lambda s: s.state == "DISABLED", timeout)

    def home(self, timeout: float = 30.0) -> bool:
        """Home and wait until ENABLED, homed and not busy."""
        return self._command_and_wait("home", lambda s: s.state == "ENABLED" and s.is_homed and not s.is_busy, timeout)

    def unhome(self, timeout: float = 5.0) -> bool:
        return self._command_and_wait("unhome", lambda s: not s.is_homed, timeout)

    def pause(self, timeout: float = 5.0) -> bool:
        return self._command_and_wait("pause", lambda s: s.state == "PAUSED", timeout)

    def resume(self, timeout: float = 5.0) -> bool:
        return self._command_and_wait("resume", lambda s: s.state == "ENABLED", timeout)

    # -- motion commands

    def _sequence(self) -> int:
        sample = self.transport.latest("operating_state")
        return 0 if sample is None else sample.sequence

    def _move(self, command, payload, goal, setpoint_name) -> MoveHandle:
        start = self._sequence()
        self.transport.send(command, payload)
        return MoveHandle(self, goal, setpoint_name, start)

    def servo_jp(self, goal) -> None:
        """Stream a joint goal; the arm jumps to it at its next tick (keep steps small)."""
        goal = _check_goal(goal, self.kind.dof, "servo_jp goal", self.kind.lower, self.kind.upper, self.clipped_goals)
        self.transport.send("servo_jp", wire.joint_set_payload(goal))

    def move_jp(self, goal) -> MoveHandle:
        """Joint goal reached through the arm's trapezoidal trajectory; returns a wait handle."""
        goal = _check_goal(goal, self.kind.dof, "move_jp goal", self.kind.lower, self.kind.upper, self.clipped_goals)
        return self._move("move_jp", wire.joint_set_payload(goal), goal, "setpoint_js")

    def _check_pose_goal(self, pose, name: str, max_distance: float) -> np.ndarray:
        """The goal if it is a rigid transform (`wire.check_pose`) within `max_distance` of the latest valid
        measured_cp (the same frame, whatever base frame the arm has); ValueError naming it otherwise."""
        pose = wire.check_pose(pose, f"{name} goal")
        measured = self.measured_cp()
        if measured is None:
            raise ValueError(f"{name} goal: no valid measured_cp yet to check it against; refused")
        distance = float(np.linalg.norm(pose[:3, 3] - measured[:3, 3]))
        if distance > max_distance:
            raise ValueError(f"{name} goal: {distance:.4g} m from the measured pose; at most {max_distance} m accepted")
        return pose

    def servo_cp(self, pose) -> None:
        """Stream a Cartesian goal (base frame), at most CARTESIAN_SERVO_STEP from the measured pose."""
        pose = self._check_pose_goal(pose, "servo_cp", CARTESIAN_SERVO_STEP)
        self.transport.send("servo_cp", wire.cartesian_set_payload(pose))

    def move_cp(self, pose) -> MoveHandle:
        """Cartesian goal reached through the arm's trajectory, within the arm's workspace (CARTESIAN_MOVE_RANGE
        of the measured pose)."""
        pose = self._check_pose_goal(pose, "move_cp", CARTESIAN_MOVE_RANGE[self.kind.name])
        return self._move("move_cp", wire.cartesian_set_payload(pose), None, "setpoint_js")

    def hold(self) -> None:
        self.transport.send("hold", "")

    def free(self) -> None:
        self.transport.send("free", "")

    def close(self) -> None:
        self.transport.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
