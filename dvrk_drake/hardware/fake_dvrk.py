"""A fake dVRK arm behind a fake sawSocketStreamer, on loopback, for tests and benchmarks.

It mimics the dVRK's kinematic simulation (``*_KIN_SIMULATED`` arm files; docs/sources.md,
"dVRK interface"): the operating-state machine, homing as a move to the home position,
joint-limit clipping, trapezoidal ``move_jp`` with the dVRK's velocity/acceleration limits, ``servo_jp``
applied at the next tick, the RCM insertion rule on Cartesian commands, and a FAULT when a servo goal
jumps past the PID tracking-error tolerance. measured = setpoint (no dynamics).

Wire format: exactly the streamer's (see `dvrk_drake.hardware.wire`); one datagram per read command
per period, events on change, a 1024-byte receive buffer. It streams to the configured client only and
takes commands only from it (the client's bound address): a datagram from anyone else is dropped and counted
(``foreign_sender``), so no other process on the machine can steer it, fault it or redirect its stream (the
real streamer replies to the last sender; the fake is stricter). Between ticks
the fake waits on its socket (select until the next deadline) and validates commands as they arrive;
it applies them at the next tick, as the streamer processes received commands once per period.

Fault injection on the outgoing stream (seeded): drop, delay, duplicate, reorder and malformed
datagrams with given probabilities, and a forced FAULT after T seconds, on SIGUSR1, or on the
fake-only void command ``fake/fault`` (real dVRKs do not know it).

Run: ``python -m dvrk_drake.hardware.fake_dvrk --arm PSM1 --client 127.0.0.1:48051``.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np
import yaml

from dvrk_drake import kinematics
from dvrk_drake.hardware import wire
from dvrk_drake.validation import check_output_path, real_number

# The PSM PID tolerances are in actuator space: joint errors go through the tool's inverse coupling.
_PSM_JOINT_TO_ACTUATOR = np.linalg.inv(kinematics.PSM_TOOL_COUPLING)
# Datagrams the streamer's receive buffer can hold.
_RECEIVE_BUFFER = wire.MAX_DATAGRAM_BYTES
# The dVRK clock starts at this value so the first sample's timestamp is never 0 (= invalid).
_CLOCK_START = 1.0


def _jaw_move_limits() -> tuple[float, float]:
    with open(kinematics.MODEL_FILE, encoding="utf-8") as stream:
        move = yaml.safe_load(stream)["psm"]["move_jp"]
    return float(move["jaw_velocity_max"]), float(move["jaw_acceleration_max"])


@dataclass
class FakeDvrkConfig:
    """Everything the fake needs; every default lives here (the CLI exposes each field)."""

    arm: str = "PSM1"
    client_host: str = "127.0.0.1"
    client_port: int = 48051
    bind_address: str = "127.0.0.1"
    port: int = 0  # the port it streams from (the client's streamer_address); 0: a free one
    rate: float = 100.0  # publishing and command-processing rate (Hz)
    initial_position: tuple | None = None  # joints at start-up (zeros when None)
    initial_jaw: float = 0.0
    drop: float = 0.0  # probability an outgoing datagram is dropped
    delay: float = 0.0  # seconds an outgoing datagram is held back ...
    delay_probability: float = 1.0  # ... with this probability
    duplicate: float = 0.0  # probability a datagram is sent twice
    reorder: float = 0.0  # probability a datagram is sent after the next tick's datagrams
    malformed: float = 0.0  # probability a datagram is replaced by a malformed one
    fault_after: float | None = None  # force FAULT this many seconds after start
    seed: int = 0
    operating_state_every_tick: bool = True  # also stream operating_state as a read command
    accept_fault_command: bool = True  # honour the fake-only `fake/fault` void command

    def validate(self) -> "FakeDvrkConfig":
        kinematics_kind(self.arm)
        if not 0 < self.client_port <= 65535:
            raise ValueError(f"client_port must be in [1, 65535], got {self.client_port}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in [0, 65535] (0: a free one), got {self.port}")
        if not 1.0 <= self.rate <= 5000.0:
            raise ValueError(f"rate must be in [1, 5000] Hz, got {self.rate}")
        for name in ("drop", "delay_probability", "duplicate", "reorder", "malformed"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
        real_number("delay", self.delay, 0.0, 60.0, "s")
        if self.fault_after is not None:
            real_number("fault_after", self.fault_after, 0.0, 1e6, "s")
        if self.initial_position is not None:
            for i, value in enumerate(self.initial_position):
                real_number(f"initial_position[{i}]", value)
        real_number("initial_jaw", self.initial_jaw)
        return self


def _resolved(what: str, host: str, port: int) -> tuple[str, int]:
    """(dotted address, port), comparable with the senders recvfrom reports; ValueError naming `what`."""
    try:
        return socket.gethostbyname(host), port
    except (OSError, UnicodeError) as error:
        raise ValueError(f"{what} {host!r}: not an address of this network ({error})") from None


def kinematics_kind(arm: str) -> str:
    upper = str(arm).upper()
    if upper.startswith("PSM"):
        return "psm"
    if upper.startswith("ECM"):
        return "ecm"
    raise ValueError(f"arm must start with PSM or ECM (e.g. PSM1, ECM), got {arm!r}")


class TrapezoidalMove:
    """Time-synchronised trapezoidal profile from rest to rest: every joint starts and ends together,
    each within its velocity and acceleration limit (Reflexxes-like, dVRK move_jp)."""

    def __init__(self, start, goal, velocity_max, acceleration_max, start_time: float):
        self.start = np.asarray(start, dtype=float).copy()
        self.goal = np.asarray(goal, dtype=float).copy()
        self.start_time = start_time
        distance = np.abs(self.goal - self.start)
        self._sign = np.sign(self.goal - self.start)
        v, a = np.asarray(velocity_max, float), np.asarray(acceleration_max, float)
        minimum = np.where(distance > v * v / a, distance / v + v / a, 2.0 * np.sqrt(distance / a))
        self.duration = float(np.max(minimum)) if distance.size else 0.0
        T = self.duration
        # Peak velocity that makes each joint take exactly T with its own acceleration limit.
        self._velocity = (a * T - np.sqrt(np.maximum(a * a * T * T - 4.0 * a * distance, 0.0))) / 2.0
        self._acceleration = a
        self._distance = distance

    def position(self, time_now: float) -> np.ndarray:
        t = np.clip(time_now - self.start_time, 0.0, self.duration)
        a, v, d, T = self._acceleration, self._velocity, self._distance, self.duration
        accel_time = np.where(a > 0, v / a, 0.0)
        s = np.where(
            t < accel_time,
            0.5 * a * t * t,
            np.where(t < T - accel_time, 0.5 * a * accel_time**2 + v * (t - accel_time), d - 0.5 * a * (T - t) ** 2),
        )
        s = np.clip(s, 0.0, d)
        return self.start + self._sign * s

    def done(self, time_now: float) -> bool:
        return time_now - self.start_time >= self.duration


class FakeDvrk:
    """One fake arm. ``run()`` blocks (use ``start()`` for a thread, ``stop()`` to end)."""

    def __init__(self, config: FakeDvrkConfig):
        self.config = config.validate()
        self.kind = kinematics_kind(config.arm)
        model = kinematics.PSM_MODEL if self.kind == "psm" else kinematics.ECM_MODEL
        self.model = model
        self.dof = model.dof
        self.lower, self.upper = np.asarray(model.lower), np.asarray(model.upper)
        self.jaw_lower, self.jaw_upper = kinematics.PSM_JAW_LIMITS
        self.jaw_velocity_max, self.jaw_acceleration_max = _jaw_move_limits() if self.kind == "psm" else (0, 0)
        self.forward = kinematics.psm_forward if self.kind == "psm" else kinematics.ecm_forward
        self.period = 1.0 / config.rate
        self._rng = np.random.default_rng(config.seed)
        self.client = _resolved("client", config.client_host, int(config.client_port))
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.bind((config.bind_address, int(config.port)))
        except (OSError, OverflowError) as error:
            self._socket.close()
            raise ValueError(
                f"bind {config.bind_address}:{config.port}: cannot bind there ({getattr(error, 'strerror', None) or error}); "
                "expected an address of this machine, e.g. 127.0.0.1"
            ) from None
        self._socket.setblocking(False)
        self.address = self._socket.getsockname()[:2]

        initial = np.zeros(self.dof) if config.initial_position is None else np.asarray(config.initial_position, float)
        if initial.shape != (self.dof,):
            raise ValueError(f"initial_position must have {self.dof} entries for {config.arm}, got {initial.shape}")
        self.setpoint = np.clip(initial, self.lower, self.upper)
        self._previous = self.setpoint.copy()
        self.jaw = float(np.clip(config.initial_jaw, self.jaw_lower, self.jaw_upper))
        self._previous_jaw = self.jaw
        self.state, self.is_homed, self.is_busy = "DISABLED", False, False
        self.base_frame = np.eye(4)
        self._move: TrapezoidalMove | None = None
        self._move_is_homing = False
        self._jaw_move: TrapezoidalMove | None = None
        self._servo_goal: np.ndarray | None = None
        self._jaw_servo_goal: float | None = None
        self._held_for_reorder: list = []
        self._received: list = []  # (command, parsed value, sender) validated, not yet applied
        self._delayed: list = []
        self._delay_counter = 0
        self._running = False
        self._thread = None
        self._force_fault = threading.Event()
        self._clock_origin = time.perf_counter() - _CLOCK_START
        self.stats = Counter()
        self.rejects = Counter()
        self.fault_reasons: list[str] = []
        self.last_ik_error = ""
        self.max_servo_jump = np.zeros(self.dof)  # largest accepted |servo goal - setpoint| per joint
        self._state_changed = True

    # -- clock and helpers

    def now(self) -> float:
        return time.perf_counter() - self._clock_origin

    def _tracking_error_exceeded(self, goal: np.ndarray, jaw_goal: float | None) -> str:
        """Name of the first joint/actuator whose jump exceeds the PID tolerance, or ''."""
        tolerance = np.asarray(self.model.pid_tracking_error_tolerance)
        joint_error = goal - self.setpoint
        if self.kind == "ecm":
            over = np.abs(joint_error) > tolerance
            return kinematics.ECM_JOINTS[int(np.argmax(over))] if over.any() else ""
        jaw_error = 0.0 if jaw_goal is None else jaw_goal - self.jaw
        actuator = np.concatenate([joint_error[:3], _PSM_JOINT_TO_ACTUATOR @ np.append(joint_error[3:], jaw_error)])
        over = np.abs(actuator) > tolerance
        names = ("yaw", "pitch", "insertion", "disc_1", "disc_2", "disc_3", "disc_4")
        return names[int(np.argmax(over))] if over.any() else ""

    def _set_state(self, state=None, *, is_homed=None, is_busy=None) -> None:
        before = (self.state, self.is_homed, self.is_busy)
        if state is not None:
            self.state = state
        if is_homed is not None:
            self.is_homed = is_homed
        if is_busy is not None:
            self.is_busy = is_busy
        if (self.state, self.is_homed, self.is_busy) != before:
            if before[2] and not self.is_busy:
                self._state_changed = True  # a finished move is announced after this tick's measurements
            else:
                self._emit_operating_state()  # so a move's busy edge is never lost, even if it ends this tick

    def _fault(self, reason: str) -> None:
        self.fault_reasons.append(reason)
        self.stats["faults"] += 1
        self._move = self._jaw_move = None
        self._servo_goal = self._jaw_servo_goal = None
        self._set_state("FAULT", is_busy=False)

    def _ready_for_motion(self, command: str) -> bool:
        if self.state != "ENABLED" or not self.is_homed or self._move_is_homing:
            self.stats[f"ignored_{command}_{self.state.lower()}"] += 1
            return False
        return True

    def _clip(self, goal: np.ndarray) -> np.ndarray:
        clipped = np.clip(goal, self.lower, self.upper)
        if np.any(clipped != goal):
            self.stats["clipped"] += 1
        return clipped

    # -- incoming commands

    def handle_datagram(self, data: bytes, sender) -> None:
        """Validate one incoming datagram and apply it now (``tick()`` applies the queued ones)."""
        self._receive_datagram(data, sender)
        self._apply_received()

    def _receive_datagram(self, data: bytes, sender) -> None:
        """Validate a datagram on arrival and queue it; the streamer processes commands once per period,
        so `_apply_received` runs them at the next tick (parsing early only takes work off the tick)."""
        if sender is not None and tuple(sender[:2]) != self.client:
            self.rejects["foreign_sender"] += 1
            return
        if len(data) > _RECEIVE_BUFFER:
            self.rejects["oversized"] += 1
            return
        try:
            command, payload = wire.decode(data)
            value = self._parse_command(command, payload)
        except wire.WireError as error:
            self.rejects[error.reason] += 1
            return
        self._received.append((command, value, sender))

    def _apply_received(self) -> None:
        received, self._received = self._received, []
        for command, value, sender in received:
            self._dispatch(command, value)
            self.stats[f"command_{command}"] += 1

    def _parse_command(self, command: str, payload):
        """The validated value of a write or void command (WireError if it is not one of this arm's)."""
        if command == "state_command":
            return wire.parse_state_command(payload)
        if command in ("servo_jp", "move_jp"):
            return wire.parse_joint_set(payload, self.dof)
        if command in ("servo_cp", "move_cp", "set_base_frame"):
            return wire.parse_cartesian_set(payload)
        if command in ("jaw/servo_jp", "jaw/move_jp") and self.kind == "psm":
            return float(wire.parse_joint_set(payload, 1)[0])
        if command in ("hold", "free") or (command == "fake/fault" and self.config.accept_fault_command):
            wire.parse_void(payload)
            return None
        raise wire.WireError("unknown_command", f"'{command}' is not a write or void command of {self.config.arm}")

    def _dispatch(self, command: str, value) -> None:
        """Apply a command parsed by `_parse_command`."""
        if command == "state_command":
            self._state_command(value)
        elif command == "servo_jp":
            self._servo_jp(value)
        elif command == "move_jp":
            self._move_jp(value)
        elif command in ("servo_cp", "move_cp"):
            self._cartesian(command, value)
        elif command == "jaw/servo_jp":
            if self._ready_for_motion(command):
                goal = float(np.clip(value, self.jaw_lower, self.jaw_upper))
                failing = self._tracking_error_exceeded(self.setpoint, goal)
                if failing:
                    self._fault(f"tracking error on {failing} (jaw/servo_jp)")
                else:
                    self._jaw_move, self._jaw_servo_goal = None, goal
        elif command == "jaw/move_jp":
            if self._ready_for_motion(command):
                goal = float(np.clip(value, self.jaw_lower, self.jaw_upper))
                self._jaw_servo_goal = None
                self._jaw_move = TrapezoidalMove(
                    [self.jaw], [goal], [self.jaw_velocity_max], [self.jaw_acceleration_max], self.now()
                )
        elif command in ("hold", "free"):
            if command == "hold" and self.state == "ENABLED" and not self._move_is_homing:
                self._move = self._jaw_move = None
                self._servo_goal = self._jaw_servo_goal = None
                self._set_state(is_busy=False)
        elif command == "set_base_frame":
            self.base_frame = value
        elif command == "fake/fault":
            self._fault("forced by fake/fault command")

    def _state_command(self, command: str) -> None:
        if command == "enable":
            if self.state == "DISABLED":
                self._set_state("ENABLED", is_homed=False)
        elif command == "disable":
            self._move = self._jaw_move = None
            self._servo_goal = self._jaw_servo_goal = None
            self._move_is_homing = False
            self._set_state("DISABLED", is_busy=False)
        elif command == "home":
            if self.state == "ENABLED":
                self._servo_goal = None
                self._move = TrapezoidalMove(
                    self.setpoint,
                    np.asarray(self.model.home),
                    self.model.velocity_max,
                    self.model.acceleration_max,
                    self.now(),
                )
                self._move_is_homing = True
                self._set_state(is_busy=True)
        elif command == "unhome":
            self._set_state(is_homed=False)
        elif command == "pause":
            if self.state == "ENABLED":
                self._move = self._jaw_move = None
                self._servo_goal = self._jaw_servo_goal = None
                self._move_is_homing = False
                self._set_state("PAUSED", is_busy=False)
        elif command == "resume":
            if self.state == "PAUSED":
                self._set_state("ENABLED")

    def _servo_jp(self, goal: np.ndarray) -> None:
        if not self._ready_for_motion("servo_jp"):
            return
        goal = self._clip(goal)
        failing = self._tracking_error_exceeded(goal, None)
        if failing:
            self._fault(f"tracking error on {failing} (servo_jp)")
            return
        jump = np.abs(goal - self.setpoint)
        self.max_servo_jump = np.maximum(self.max_servo_jump, jump)
        self._move = None
        self._servo_goal = goal
        self._set_state(is_busy=False)

    def _move_jp(self, goal: np.ndarray) -> None:
        if not self._ready_for_motion("move_jp"):
            return
        self._servo_goal = None
        self._move = TrapezoidalMove(
            self.setpoint, self._clip(goal), self.model.velocity_max, self.model.acceleration_max, self.now()
        )
        self._set_state(is_busy=True)

    def _cartesian(self, command: str, pose: np.ndarray) -> None:
        if not self._ready_for_motion(command):
            return
        local = np.linalg.inv(self.base_frame) @ pose
        if self.kind == "psm":
            # Cartesian control is refused below the 43 mm frame-4 distance (the dVRK's PSM rule).
            if self.setpoint[2] < kinematics.PSM_CARTESIAN_INSERTION_MIN:
                self.rejects["cartesian_too_shallow"] += 1
                return
            solve = kinematics.psm_inverse
        else:
            solve = lambda X, q_current: kinematics.ecm_inverse(X, q_current, realign=True)  # noqa: E731
        try:
            goal = solve(local, q_current=self.setpoint)  # roll unwrap + insertion rule as dVRK does
        except ValueError as error:
            self.rejects["ik_failed"] += 1
            self.last_ik_error = str(error)
            return
        (self._servo_jp if command == "servo_cp" else self._move_jp)(goal)

    # -- the tick

    def _update_motion(self, now: float) -> None:
        if (
            self.config.fault_after is not None
            and now - _CLOCK_START >= self.config.fault_after
            and not self.stats["fault_after_done"]
        ):
            self.stats["fault_after_done"] = 1
            self._fault(f"forced after {self.config.fault_after} s")
        if self._force_fault.is_set():
            self._force_fault.clear()
            self._fault("forced by signal")
        if self.state != "ENABLED":
            return
        if self._servo_goal is not None:
            self.setpoint, self._servo_goal = self._servo_goal, None
        elif self._move is not None:
            self.setpoint = self._move.position(now)
            if self._move.done(now):
                self.setpoint = self._move.goal.copy()
                homing, self._move, self._move_is_homing = self._move_is_homing, None, False
                self._set_state(is_busy=False, is_homed=True if homing else None)
        if self._jaw_servo_goal is not None:
            self.jaw, self._jaw_servo_goal = self._jaw_servo_goal, None
        elif self._jaw_move is not None:
            self.jaw = float(self._jaw_move.position(now)[0])
            if self._jaw_move.done(now):
                self.jaw, self._jaw_move = float(self._jaw_move.goal[0]), None

    def _emit_operating_state(self) -> None:
        payload = wire.operating_state_payload(
            self.state, is_homed=self.is_homed, is_busy=self.is_busy, timestamp=self.now()
        )
        self._send(wire.encode("operating_state", payload))

    def _publish(self, now: float) -> None:
        names = kinematics.PSM_JOINTS if self.kind == "psm" else kinematics.ECM_JOINTS
        velocity = (self.setpoint - self._previous) / self.period
        self._previous = self.setpoint.copy()
        for command in ("measured_js", "setpoint_js"):
            self._send(
                wire.encode(
                    command,
                    wire.joint_state_payload(
                        self.setpoint, now, names=names, velocity=velocity if command == "measured_js" else None
                    ),
                )
            )
        local = self.forward(self.setpoint)
        # Cartesian data is invalid (ts 0) before homing, as "ts = 0 means invalid" suggests.
        valid = self.is_homed
        stamp = now if valid else 0.0
        arm = self.config.arm
        self._send(
            wire.encode(
                "measured_cp",
                wire.cartesian_get_payload(
                    self.base_frame @ local, stamp, moving_frame=arm, reference_frame=f"{arm}_base", valid=valid
                ),
            )
        )
        self._send(
            wire.encode(
                "local/measured_cp",
                wire.cartesian_get_payload(local, stamp, moving_frame=arm, reference_frame=f"{arm}_RCM", valid=valid),
            )
        )
        if self.kind == "psm":
            jaw_velocity = (self.jaw - self._previous_jaw) / self.period
            self._previous_jaw = self.jaw
            for command in ("jaw/measured_js", "jaw/setpoint_js"):
                self._send(
                    wire.encode(
                        command,
                        wire.joint_state_payload(
                            [self.jaw],
                            now,
                            names=("jaw",),
                            velocity=[jaw_velocity] if command == "jaw/measured_js" else None,
                        ),
                    )
                )
        if self.config.operating_state_every_tick or self._state_changed:
            self._state_changed = False
            self._emit_operating_state()

    # -- outgoing, with fault injection

    def _malformed(self, data: bytes) -> bytes:
        kind = int(self._rng.integers(0, 6))
        self.stats[f"injected_malformed_{kind}"] += 1
        if kind == 0:
            return data[: max(1, len(data) // 2)]  # truncated JSON
        if kind == 1:
            return data.replace(b"[", b"[NaN,", 1) if b"[" in data else b'{"measured_js":NaN}'
        if kind == 2:
            return b'{"no_such_command":' + data[data.index(b":") + 1 :]  # unknown key
        if kind == 3:
            return b'{"measured_js":{"Position":[' + b"0.0," * 300 + b"0.0]}}"  # oversized
        if kind == 4:
            return b'{"measured_js":{"Position":"wrong type","Timestamp":1.0,"Valid":true}}'
        return bytes(self._rng.integers(0, 256, size=32, dtype=np.uint8))  # not UTF-8/JSON

    def _send(self, data: bytes) -> None:
        config, rng = self.config, self._rng
        draws = rng.random(5)  # fixed number of draws per datagram keeps runs reproducible
        if draws[0] < config.drop:
            self.stats["injected_drop"] += 1
            return
        if draws[1] < config.malformed:
            data = self._malformed(data)
        copies = 2 if draws[2] < config.duplicate else 1
        if copies == 2:
            self.stats["injected_duplicate"] += 1
        for _ in range(copies):
            if config.delay > 0.0 and draws[3] < config.delay_probability:
                self._delay_counter += 1
                heapq.heappush(self._delayed, (time.perf_counter() + config.delay, self._delay_counter, data))
                self.stats["injected_delay"] += 1
                continue
            self._send_now(data, reorder=draws[4] < config.reorder)

    def _send_now(self, data: bytes, reorder: bool = False) -> None:
        if reorder:  # overtaken by the next tick's datagrams of the same command
            self._held_for_reorder.append(data)
            self.stats["injected_reorder"] += 1
            return
        self._sendto(data)

    def _release_reordered(self, held: list) -> None:
        for data in held:
            self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        try:
            self._socket.sendto(data, self.client)
            self.stats["sent"] += 1
        except OSError:
            self.stats["send_errors"] += 1

    def _flush_delayed(self) -> None:
        now = time.perf_counter()
        while self._delayed and self._delayed[0][0] <= now:
            self._send_now(heapq.heappop(self._delayed)[2])

    def _drain_incoming(self) -> None:
        while True:
            try:
                data, sender = self._socket.recvfrom(_RECEIVE_BUFFER + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.rejects["socket_error"] += 1
                return
            self._receive_datagram(data, sender)

    def _receive_until(self, deadline: float) -> None:
        """Wait on the socket until ``deadline`` (perf_counter s), validating commands as they arrive."""
        while self._running:
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                return
            try:
                readable, _, _ = select.select([self._socket], [], [], remaining)
            except (OSError, ValueError):
                return
            if readable:
                self._drain_incoming()

    # -- running

    def tick(self) -> None:
        self._drain_incoming()
        self._apply_received()
        now = self.now()
        self._update_motion(now)
        held, self._held_for_reorder = self._held_for_reorder, []
        self._publish(now)
        self._release_reordered(held)
        self._flush_delayed()

    def run(self, duration: float | None = None) -> None:
        self._running = True
        start = time.perf_counter()
        next_tick = start
        while self._running:
            self.tick()
            next_tick += self.period
            now = time.perf_counter()
            if duration is not None and now - start >= duration:
                break
            if next_tick < now - self.period:  # fell behind: skip missed ticks instead of bursting
                self.stats["overruns"] += 1
                next_tick = now
            self._receive_until(next_tick)
        self._socket.close()

    def start(self) -> "FakeDvrk":
        self._thread = threading.Thread(target=self.run, name=f"fake-dvrk-{self.config.arm}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def force_fault(self) -> None:
        """Thread/signal-safe: FAULT at the next tick."""
        self._force_fault.set()

    def summary(self) -> dict:
        return {
            "arm": self.config.arm,
            "state": self.state,
            "is_homed": self.is_homed,
            "setpoint": self.setpoint.tolist(),
            "jaw": self.jaw,
            "stats": dict(self.stats),
            "rejects": dict(self.rejects),
            "max_servo_jump": self.max_servo_jump.tolist(),
            "fault_reasons": list(self.fault_reasons),
            "tracking_faults": sum("tracking error" in r for r in self.fault_reasons),
            "config": asdict(self.config),
        }


# ----------------------------------------------------------------------------------------------
# command line (shared with `dvrk-sf fake-dvrk`)


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:48051), got {text!r}") from None
    if not 1 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"port: expected an integer in [1, 65535], got {number}")
    return host or "127.0.0.1", number


def add_arguments(parser: argparse.ArgumentParser) -> None:
    defaults = FakeDvrkConfig()
    parser.add_argument("--arm", default=defaults.arm, help="PSM1, PSM2, PSM3 or ECM (default %(default)s)")
    parser.add_argument(
        "--client",
        type=_address,
        required=True,
        metavar="HOST:PORT",
        help="where the client listens (the streamer's 'ip'/'port'), e.g. 127.0.0.1:48051",
    )
    parser.add_argument(
        "--bind", default=defaults.bind_address, help="address the fake sends from (default %(default)s)"
    )
    parser.add_argument(
        "--port",
        type=int,
        default=defaults.port,
        help="port the fake sends from: the client's streamer_address (default: a free one, printed)",
    )
    parser.add_argument("--rate", type=float, default=defaults.rate, help="Hz (default %(default)s)")
    parser.add_argument("--initial", type=float, nargs="+", default=None, help="initial joint positions")
    parser.add_argument("--drop", type=float, default=defaults.drop, help="probability to drop a datagram")
    parser.add_argument("--delay", type=float, default=defaults.delay, help="seconds to delay datagrams")
    parser.add_argument("--delay-probability", type=float, default=defaults.delay_probability)
    parser.add_argument("--duplicate", type=float, default=defaults.duplicate, help="probability to duplicate")
    parser.add_argument("--reorder", type=float, default=defaults.reorder, help="probability to reorder")
    parser.add_argument("--malformed", type=float, default=defaults.malformed, help="probability to corrupt")
    parser.add_argument("--fault-after", type=float, default=None, help="force FAULT after S seconds")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: run until killed)")
    parser.add_argument("--stats", default=None, help="write a JSON summary here on exit")


def config_from_args(args) -> FakeDvrkConfig:
    host, port = args.client
    return FakeDvrkConfig(
        arm=args.arm,
        client_host=host,
        client_port=port,
        bind_address=args.bind,
        port=args.port,
        rate=args.rate,
        initial_position=None if args.initial is None else tuple(args.initial),
        drop=args.drop,
        delay=args.delay,
        delay_probability=args.delay_probability,
        duplicate=args.duplicate,
        reorder=args.reorder,
        malformed=args.malformed,
        fault_after=args.fault_after,
        seed=args.seed,
    )


def run_from_args(args) -> int:
    if args.stats:
        check_output_path(args.stats, "--stats")
    fake = FakeDvrk(config_from_args(args))

    def stop(signum, frame):
        fake._running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if hasattr(signal, "SIGUSR1"):
        signal.signal(signal.SIGUSR1, lambda signum, frame: fake.force_fault())
    print(
        f"fake dVRK {fake.config.arm} streaming from {fake.address[0]}:{fake.address[1]} to "
        f"{fake.client[0]}:{fake.client[1]} at {fake.config.rate:g} Hz (the arm's streamer_address: "
        f"{fake.address[0]}:{fake.address[1]})",
        flush=True,
    )
    fake.run(duration=args.duration)
    summary = fake.summary()
    if args.stats:
        with open(args.stats, "w", encoding="utf-8") as stream:
            json.dump(summary, stream)
    print(json.dumps({k: summary[k] for k in ("arm", "state", "tracking_faults", "rejects")}), flush=True)
    return 0


class FakeDvrkProcess:
    """A FakeDvrk in a separate process (``python -m dvrk_drake.hardware.fake_dvrk``), for tests and
    benchmarks. ``stop()`` ends it with SIGTERM and returns its JSON summary."""

    def __init__(self, arm: str, client_port: int, *, extra_args=(), rate: float = 100.0, seed: int = 0, port: int = 0):
        handle, self._stats_path = tempfile.mkstemp(prefix="fake_dvrk_", suffix=".json")
        os.close(handle)
        command = [
            sys.executable,
            "-m",
            "dvrk_drake.hardware.fake_dvrk",
            "--arm",
            arm,
            "--client",
            f"127.0.0.1:{client_port}",
            "--port",
            str(port),
            "--rate",
            str(rate),
            "--seed",
            str(seed),
            "--stats",
            self._stats_path,
            *map(str, extra_args),
        ]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.summary = None

    def signal_fault(self) -> None:
        self.process.send_signal(signal.SIGUSR1)

    def stop(self, timeout: float = 5.0) -> dict:
        if self.summary is not None:
            return self.summary
        if self.process.poll() is None:
            self.process.terminate()
        try:
            _, stderr = self.process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            _, stderr = self.process.communicate()
        try:
            with open(self._stats_path, encoding="utf-8") as stream:
                self.summary = json.load(stream)
        except (OSError, ValueError):
            raise RuntimeError(f"fake dVRK exited with {self.process.returncode} without a summary: {stderr}") from None
        finally:
            os.unlink(self._stats_path)
        return self.summary

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dvrk_drake.hardware.fake_dvrk", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    try:
        return run_from_args(parser.parse_args(argv))
    except ValueError as error:
        print(f"fake_dvrk: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
