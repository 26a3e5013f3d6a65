"""Transports between a `CrtkArm` client and one dVRK arm.

`SocketStreamerTransport` (default, stdlib ``socket`` + ``json``) talks to sawSocketStreamer: it binds
the client port (loopback unless an address is configured), receives the stream with ``recvfrom`` and
sends commands to one peer: the configured streamer address, or else the sender of the first valid
datagram, fixed from then on. Datagrams from any other address are dropped and counted, so another
process on the machine can neither inject measurements nor redirect the commands. A background thread
(or the caller's polls) validates every datagram, keeps the latest value and timestamp per read command
and counts rejects by reason.

`RosbridgeTransport` offers the same interface over rosbridge with roslibpy (the ``ros`` extra).
"""

from __future__ import annotations

import collections
import math
import operator
import select
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from dvrk_drake.hardware import wire

#: Loopback only unless the user names an address: nothing is exposed by default.
DEFAULT_BIND_ADDRESS = "127.0.0.1"
# recvfrom buffer larger than the streamer limit, so oversized datagrams are seen and rejected
# instead of silently truncated.
_RECEIVE_BUFFER = 65536
# How often the receive thread checks for shutdown.
_POLL_SECONDS = 0.05
#: How far (s) a timestamp may run ahead of the dVRK clock as predicted from this host's clock; a sample
#: further ahead is rejected, so one far-future timestamp cannot make every later one look out of order.
DEFAULT_MAX_CLOCK_LEAD = 5.0
#: The clock mapping (host time minus dVRK time) is adopted from CLOCK_SAMPLES consecutive timestamped samples
#: of one read command whose offsets agree within CLOCK_AGREEMENT s and whose timestamps increase (commands of
#: one period may share a stamp, so each command keeps its own run); until then no sample is a
#: measurement. Once adopted, CLOCK_SAMPLES consecutive samples of one read command that it refuses (out of
#: order or too far ahead) but that agree among themselves in the same way replace it: the stream, not one
#: datagram, sets the clock, and a stream whose clock restarted is followed after CLOCK_SAMPLES samples.
CLOCK_SAMPLES = 3
#: Largest deviation of a ROS orientation's norm from 1: rounding of a serialised unit quaternion; a
#: quaternion further off is not normalised but refused.
QUATERNION_TOLERANCE = 1e-3
CLOCK_AGREEMENT = 0.1


@dataclass(frozen=True)
class ReadCommand:
    """A read command (or event) the client subscribes to: cisst type and expected vector length."""

    name: str
    cisst_type: str
    length: int | None = None
    # Events may fire several times within one dVRK tick with the same timestamp.
    is_event: bool = False
    # Joint states: per-joint bounds (limits plus a margin); a position outside them is rejected.
    lower: tuple | None = None
    upper: tuple | None = None

    def check_range(self, position) -> None:
        if self.lower is None:
            return
        values = position.tolist()
        inside = all(map(operator.le, self.lower, values)) and all(map(operator.le, values, self.upper))
        if len(values) == len(self.lower) and inside:
            return
        outside = ~((position >= np.asarray(self.lower)) & (position <= np.asarray(self.upper)))
        if np.any(outside):
            joint = int(np.argmax(outside))
            raise wire.WireError(
                "out_of_limits",
                f"{self.name} joint {joint} = {position[joint]!r} outside "
                f"[{self.lower[joint]:.6g}, {self.upper[joint]:.6g}]",
            )


@dataclass(frozen=True)
class Sample:
    """Latest accepted value of one read command. ``timestamp`` is the dVRK's (0 = invalid);
    ``received_at`` is the client's ``time.monotonic()`` at reception."""

    value: object
    timestamp: float
    received_at: float
    sequence: int
    #: ``timestamp`` on this host's monotonic clock through the transport's clock mapping (0 when invalid)
    host_time: float = 0.0


class _LatestStore:
    """Thread-safe latest-value store with reject counters and a condition for waiting."""

    def __init__(self, read_commands, max_clock_lead: float = DEFAULT_MAX_CLOCK_LEAD):
        if not (isinstance(max_clock_lead, (int, float)) and math.isfinite(max_clock_lead) and max_clock_lead > 0):
            raise ValueError(f"max_clock_lead: expected a positive number of seconds, got {max_clock_lead!r}")
        self.read_commands = {c.name: c for c in read_commands}
        self.max_clock_lead = float(max_clock_lead)
        self._clock_offset = None  # min(received_at - timestamp): host time minus dVRK time, least delay
        # Per command, before adoption: (offset, timestamp) of its latest samples. Per command because the
        # streamer may stamp several commands of one period alike, which would break one shared run.
        self._clock_candidates: dict[str, collections.deque] = {}
        self._contradicting: dict[str, collections.deque] = {}  # per command: refused (offset, timestamp)
        self._latest: dict[str, Sample] = {}
        self._last_timestamp: dict[str, float] = {}
        self._condition = threading.Condition()
        self._sequence = 0
        self.accepted = collections.Counter()
        self.rejected = collections.Counter()
        self.invalid = collections.Counter()  # accepted samples that are no measurement (Valid false / ts 0)
        self.clock = collections.Counter()  # samples before the mapping ('waiting'), mappings replaced ('remapped')
        self.last_reject = ""
        self.listeners = []  # callables (name, Sample) run on the receiving thread for every accepted sample

    def reject(self, reason: str, message: str = "") -> None:
        with self._condition:
            self.rejected[reason] += 1
            message = message.removeprefix(f"{reason}: ")  # a WireError's text already starts with its reason
            self.last_reject = f"{reason}: {message}" if message else reason

    def _refuse(self, reason: str, message: str) -> bool:
        self.rejected[reason] += 1
        self.last_reject = f"{reason}: {message.removeprefix(f'{reason}: ')}"
        return False

    @property
    def clock_offset(self) -> float | None:
        """Host time minus dVRK time as adopted (module constants), or None before adoption."""
        with self._condition:
            return self._clock_offset

    def offer(self, name: str, value, timestamp: float, valid: bool) -> bool:
        """Store a parsed value unless the clock mapping is not yet adopted, it is older than the latest (out
        of order), a repeat, ahead of the mapping by more than ``max_clock_lead``, or (joint states) outside
        the command's bounds. A consistent run of refused samples replaces the mapping (CLOCK_SAMPLES).

        A sample with ``Valid: false`` or timestamp 0 is stored with timestamp 0, the CRTK "invalid" read:
        it is no measurement (the hardware station never uses its value) but still passes the ordering
        checks whenever it carries a timestamp."""
        command = self.read_commands[name]
        received_at = time.monotonic()
        with self._condition:
            if timestamp > 0.0:
                offset = received_at - timestamp
                if self._clock_offset is None:
                    run = self._clock_candidates.setdefault(name, collections.deque(maxlen=CLOCK_SAMPLES))
                    if not self._agreeing(run, offset, timestamp):
                        self.clock["waiting"] += 1  # not bad data: no measurement before the clock is known
                        return False
                    self._adopt(name)
                else:
                    refusal = self._order_refusal(name, command, timestamp, received_at)
                    if refusal is not None:
                        if refusal[0] == "duplicate" or not self._agreeing(
                            self._contradicting.setdefault(name, collections.deque(maxlen=CLOCK_SAMPLES)),
                            offset,
                            timestamp,
                        ):
                            return self._refuse(*refusal)
                        self._adopt(name)  # a consistent stream contradicts the mapping: follow it
                        self.clock["remapped"] += 1
                    else:
                        self._contradicting.pop(name, None)
            try:
                command.check_range(getattr(value, "position", None))
            except wire.WireError as error:
                return self._refuse(error.reason, str(error))
            if timestamp > 0.0:
                self._clock_offset = min(self._clock_offset, received_at - timestamp)
                self._last_timestamp[name] = timestamp
            self._sequence += 1
            stored = timestamp if valid else 0.0
            host_time = stored + self._clock_offset if stored > 0.0 else 0.0
            sample = Sample(value, stored, received_at, self._sequence, host_time)
            self._latest[name] = sample
            self.accepted[name] += 1
            if not valid or timestamp <= 0.0:
                self.invalid[name] += 1
            self._condition.notify_all()
        for listener in list(self.listeners):
            listener(name, sample)
        return True

    def _order_refusal(self, name, command, timestamp, received_at):
        """(reason, message) if the sample breaks the order or the mapped clock, else None."""
        last = self._last_timestamp.get(name, 0.0)
        if timestamp < last:
            return "out_of_order", f"{name} timestamp {timestamp} < {last}"
        if timestamp == last and not command.is_event:
            return "duplicate", f"{name} timestamp {timestamp} repeated"
        lead = timestamp - (received_at - self._clock_offset)
        if lead > self.max_clock_lead:
            return (
                "future",
                f"{name} timestamp {timestamp} is {lead:.3g} s ahead of the dVRK clock (at most {self.max_clock_lead} s)",
            )
        return None

    @staticmethod
    def _agreeing(run: collections.deque, offset: float, timestamp: float) -> bool:
        """Add the sample to `run` (restarted where it breaks the run) and say whether the run is complete:
        CLOCK_SAMPLES samples, timestamps increasing, offsets within CLOCK_AGREEMENT of each other."""
        if run and (timestamp <= run[-1][1] or any(abs(offset - o) > CLOCK_AGREEMENT for o, _ in run)):
            run.clear()
        run.append((offset, timestamp))
        return len(run) == CLOCK_SAMPLES

    def _adopt(self, name: str) -> None:
        """Take the mapping from the completed run that led here (least delay), forgetting `name`'s order."""
        if self._clock_offset is None:
            run = self._clock_candidates[name]
            self._clock_candidates.clear()
        else:
            run = self._contradicting.pop(name)
        self._clock_offset = min(o for o, _ in run)
        self._last_timestamp.pop(name, None)

    def latest(self, name: str) -> Sample | None:
        if name not in self.read_commands:
            raise KeyError(f"'{name}' is not a subscribed read command; known: {sorted(self.read_commands)}")
        with self._condition:
            return self._latest.get(name)

    def wait_until(self, predicate, timeout: float) -> bool:
        """Wait until ``predicate()`` is true (checked after every accepted sample)."""
        deadline = time.monotonic() + timeout
        with self._condition:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._condition.wait(remaining)
            return True

    def counters(self) -> dict:
        with self._condition:
            return {
                "accepted": dict(self.accepted),
                "rejected": dict(self.rejected),
                "invalid": dict(self.invalid),
                "clock": {
                    "waiting": self.clock["waiting"],
                    "remapped": self.clock["remapped"],
                    "offset": self._clock_offset,
                },
                "rejected_total": int(sum(self.rejected.values())),
                "last_reject": self.last_reject,
            }


class _StoreBackedTransport:
    """What both transports share: the latest-sample store (``self._store``) and the sent count."""

    def add_listener(self, listener) -> None:
        """Call ``listener(name, sample)`` on the receiving thread for every accepted sample (keep it short)."""
        self._store.listeners.append(listener)

    def remove_listener(self, listener) -> None:
        self._store.listeners.remove(listener)

    def counters(self) -> dict:
        counters = self._store.counters()
        counters["sent"] = self.sent
        return counters


class SocketStreamerTransport(_StoreBackedTransport):
    """UDP client of one sawSocketStreamer.

    ``port`` is the client port the streamer sends to (48051 for PSM1, 48053 for ECM in the dVRK
    examples; 0 picks a free one, read it back from ``.port``). ``streamer_address`` (host, port) is the
    only peer: datagrams from elsewhere are dropped (counted as ``foreign_sender``) and every command
    goes there. Without it the sender of the first valid datagram becomes the peer, fixed from then on.

    With ``background=True`` a daemon thread receives continuously. With ``background=False`` (or
    after ``set_background(False)``) nothing runs behind the caller's back: ``latest()`` first drains
    the socket and ``wait_until()`` polls it. The hardware station uses the latter, because a
    Simulator pacing to real time holds the GIL while it sleeps and would starve a receive thread.
    """

    def __init__(
        self,
        read_commands,
        *,
        port: int = 0,
        bind_address: str = DEFAULT_BIND_ADDRESS,
        streamer_address: tuple[str, int] | None = None,
        background: bool = True,
        max_clock_lead: float = DEFAULT_MAX_CLOCK_LEAD,
    ):
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port must be an integer in [0, 65535], got {port!r}")
        if not bind_address:
            raise ValueError("bind_address must be an address; use '127.0.0.1' for loopback")
        if streamer_address is not None:
            streamer_address = resolve_address(streamer_address)
        self._store = _LatestStore(read_commands, max_clock_lead)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.bind((bind_address, port))
        except OSError as error:
            self._socket.close()
            raise OSError(f"cannot bind the dVRK client socket to {bind_address}:{port}: {error}") from None
        self._socket.settimeout(_POLL_SECONDS)
        self.bind_address, self.port = self._socket.getsockname()[:2]
        self._peer = streamer_address
        self._peer_lock = threading.Lock()
        self._running = True
        # One reader at a time keeps datagrams in arrival order; reentrant because a ``poll(until=...)``
        # predicate reads through latest(), which must then not drain the socket itself.
        self._receive_lock = threading.RLock()
        self._checking_until = False
        self.sent = 0
        self._thread = None
        if background:
            self.set_background(True)

    def set_background(self, enabled: bool) -> None:
        """Start or stop the receive thread (see the class docstring)."""
        if enabled and self._thread is None:
            self._background = True
            self._thread = threading.Thread(target=self._receive_loop, name=f"dvrk-udp-{self.port}", daemon=True)
            self._thread.start()
        elif not enabled and self._thread is not None:
            self._background = False
            self._thread.join(timeout=2 * _POLL_SECONDS + 1.0)
            self._thread = None

    @property
    def background(self) -> bool:
        return self._thread is not None

    # -- receiving

    def _receive_loop(self) -> None:
        while self._running and self._background:
            self.poll(_POLL_SECONDS)

    def poll(self, timeout: float = 0.0, until=None) -> int:
        """Handle every datagram waiting (waiting up to ``timeout`` s for the first); returns how many.

        With ``until`` (a predicate), stop right after the accepted datagram that makes it true, so a
        waiting caller sees a fresh measurement before the rest of the period's datagrams are decoded.
        """
        handled = 0
        with self._receive_lock:
            while self._running:
                try:
                    readable, _, _ = select.select([self._socket], [], [], timeout if handled == 0 else 0.0)
                    if not readable:
                        return handled
                    data, sender = self._socket.recvfrom(_RECEIVE_BUFFER)
                except (socket.timeout, BlockingIOError, InterruptedError):
                    return handled
                except (OSError, ValueError):  # closed under us
                    if self._running:
                        self._store.reject("socket_error")
                    return handled
                accepted = self.handle_datagram(data, sender)
                handled += 1
                if accepted and until is not None and self._predicate_without_draining(until):
                    return handled
        return handled

    def handle_datagram(self, data: bytes, sender=None) -> bool:
        """Validate one datagram and store it; returns whether it was accepted. Never raises on bad data.
        ``sender`` None (a datagram handed in directly, not received) skips the peer check."""
        if sender is not None:
            peer = self.peer
            if peer is not None and tuple(sender[:2]) != peer:
                self._store.reject(
                    "foreign_sender", f"datagram from {sender[0]}:{sender[1]}, not the streamer {peer[0]}:{peer[1]}"
                )
                return False
        try:
            command, payload = wire.decode(data)
            read = self._store.read_commands.get(command)
            if read is None:
                raise wire.WireError("unknown_command", f"'{command}' is not a subscribed read command")
            parser = wire.READ_PARSERS[read.cisst_type]
            value = parser(payload, read.length) if read.cisst_type == "prmStateJoint" else parser(payload)
        except wire.WireError as error:
            self._store.reject(error.reason, str(error))
            return False
        except Exception as error:  # a decoder bug must not kill the receive thread
            self._store.reject("internal", repr(error))
            return False
        accepted = self._store.offer(command, value, value.timestamp, value.valid)
        if accepted and sender is not None and value.valid and value.timestamp > 0.0:
            with self._peer_lock:
                if self._peer is None:
                    self._peer = tuple(sender[:2])
        return accepted

    # -- the common transport interface

    def latest(self, name: str) -> Sample | None:
        if self._thread is None and not self._checking_until:
            self.poll(0.0)
        return self._store.latest(name)

    def wait_until(self, predicate, timeout: float) -> bool:
        if self._thread is not None:
            return self._store.wait_until(predicate, timeout)
        deadline = time.monotonic() + timeout
        wait = 0.0  # first handle what is already queued, then block on the socket
        while True:
            self.poll(wait, until=predicate)
            if self._predicate_without_draining(predicate):
                return True
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            wait = min(remaining, _POLL_SECONDS)

    def _predicate_without_draining(self, predicate) -> bool:
        """``predicate()`` on what is stored, without latest() first decoding the rest of the queue."""
        with self._receive_lock:
            self._checking_until = True
            try:
                return bool(predicate())
            finally:
                self._checking_until = False

    @property
    def peer(self):
        with self._peer_lock:
            return self._peer

    def send(self, command: str, payload) -> None:
        data = wire.encode(command, payload)
        peer = self.peer
        if peer is None:
            raise ConnectionError(
                f"no datagram received yet on {self.bind_address}:{self.port}, so the dVRK streamer's address "
                "is unknown; check that the streamer's 'ip'/'port' point at this client"
            )
        self._socket.sendto(data, peer)
        self.sent += 1

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2 * _POLL_SECONDS + 1.0)
        self._socket.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def resolve_address(address) -> tuple[str, int]:
    """(host, port) with the host as the dotted address datagrams arrive from, so the peer check compares
    like with like ('localhost' and '127.0.0.1' are the same peer)."""
    host, port = address
    if not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"streamer_address port must be an integer in [1, 65535], got {port!r}")
    try:
        return socket.gethostbyname(host), port
    except OSError as error:
        raise ValueError(f"streamer_address host {host!r} cannot be resolved: {error}") from None


# ----------------------------------------------------------------------------------------------
# rosbridge


def _ros_fields(value, field: str) -> dict:
    if not isinstance(value, dict):
        raise wire.WireError("type", f"{field} must be an object, got {type(value).__name__}")
    return value


def _ros_stamp(message) -> float:
    """The header stamp (s) of a ROS 1 (secs/nsecs) or ROS 2 (sec/nanosec) message; 0 when absent."""
    header = _ros_fields(message.get("header") or {}, "header")
    stamp = _ros_fields(header.get("stamp") or {}, "header.stamp")
    seconds = wire._number(stamp.get("secs", stamp.get("sec", 0)), "header.stamp.sec")
    nanoseconds = wire._number(stamp.get("nsecs", stamp.get("nanosec", 0)), "header.stamp.nanosec")
    if seconds < 0.0 or not 0.0 <= nanoseconds < 1e9:
        raise wire.WireError("range", f"header.stamp {seconds} s {nanoseconds} ns is not a time")
    return seconds + 1e-9 * nanoseconds


def _ros_joint_state(message, length):
    position = wire._vector(message.get("position", []), "JointState.position", length)
    velocity = wire._optional_vector(message.get("velocity") or None, "JointState.velocity", position.size)
    effort = wire._optional_vector(message.get("effort") or None, "JointState.effort", position.size)
    names = message.get("name", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise wire.WireError("type", "JointState.name must be an array of strings")
    stamp = _ros_stamp(message)
    return wire.JointState(
        position=position, velocity=velocity, effort=effort, timestamp=stamp, valid=stamp > 0.0, names=tuple(names)
    )


def _ros_pose(message):
    from scipy.spatial.transform import Rotation

    pose_message = _ros_fields(message.get("pose"), "PoseStamped.pose")
    p = _ros_fields(pose_message.get("position"), "PoseStamped.pose.position")
    o = _ros_fields(pose_message.get("orientation"), "PoseStamped.pose.orientation")
    quaternion = np.array([wire._number(o.get(k), f"PoseStamped.pose.orientation.{k}") for k in "xyzw"])
    if abs(np.linalg.norm(quaternion) - 1.0) > QUATERNION_TOLERANCE:
        raise wire.WireError(
            "range", f"PoseStamped orientation {quaternion.tolist()} is not a unit quaternion (±{QUATERNION_TOLERANCE})"
        )
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    pose[:3, 3] = [wire._number(p.get(k), f"PoseStamped.pose.position.{k}") for k in "xyz"]
    pose = wire.check_pose(pose, "PoseStamped.pose")
    frame = _ros_fields(message.get("header") or {}, "header").get("frame_id", "")
    if not isinstance(frame, str):
        raise wire.WireError("type", "header.frame_id must be a string")
    stamp = _ros_stamp(message)
    return wire.CartesianPose(pose=pose, timestamp=stamp, valid=stamp > 0.0, reference_frame=frame)


def _ros_operating_state(message):
    state = message.get("state")
    if state not in wire.OPERATING_STATES:
        raise wire.WireError("range", f"OperatingState.state must be one of {wire.OPERATING_STATES}, got {state!r}")
    return wire.OperatingState(
        state=state,
        # Strict booleans: bool("false") is True, and "is_homed" gates motion.
        is_homed=wire._bool(message.get("is_homed"), "OperatingState.is_homed"),
        is_busy=wire._bool(message.get("is_busy"), "OperatingState.is_busy"),
        timestamp=_ros_stamp(message),
    )


_ROS_READ_TYPES = {
    "prmStateJoint": ("sensor_msgs/JointState", _ros_joint_state),
    "prmPositionCartesianGet": ("geometry_msgs/PoseStamped", _ros_pose),
    "prmOperatingState": ("crtk_msgs/OperatingState", _ros_operating_state),
}


class RosbridgeTransport(_StoreBackedTransport):
    """The same interface over a rosbridge v2 WebSocket (roslibpy), topics ``/<arm>/<command>``.

    Needs ``pip install 'dvrk-sf[ros]'`` and ``rosbridge_server`` beside the dVRK ROS node.
    """

    def __init__(
        self,
        read_commands,
        *,
        arm_name: str,
        host: str = DEFAULT_BIND_ADDRESS,
        port: int = 9090,
        connect_timeout: float = 5.0,
    ):
        try:
            import roslibpy
        except ImportError:
            raise ImportError(
                "RosbridgeTransport needs roslibpy: install the 'ros' extra (pip install 'dvrk-sf[ros]')"
            ) from None
        self._roslibpy = roslibpy
        self._store = _LatestStore(read_commands)
        self._arm = arm_name.strip("/")
        self._ros = roslibpy.Ros(host=host, port=port)
        self._ros.run(timeout=connect_timeout)
        self._subscriptions = []
        self._publishers = {}
        self.sent = 0
        for command in read_commands:
            message_type, converter = _ROS_READ_TYPES[command.cisst_type]
            topic = roslibpy.Topic(self._ros, f"/{self._arm}/{command.name}", message_type)
            topic.subscribe(self._callback(command, converter))
            self._subscriptions.append(topic)

    def _callback(self, command, converter):
        def on_message(message):
            if not isinstance(message, dict):
                self._store.reject("type", f"{command.name} message must be an object, got {type(message).__name__}")
                return
            try:
                value = (
                    converter(message, command.length) if command.cisst_type == "prmStateJoint" else converter(message)
                )
            except wire.WireError as error:
                self._store.reject(error.reason, str(error))
                return
            except Exception as error:  # noqa: BLE001 - a converter bug must not kill roslibpy's thread
                self._store.reject("malformed", repr(error))
                return
            self._store.offer(command.name, value, value.timestamp, value.valid)

        return on_message

    def latest(self, name: str) -> Sample | None:
        return self._store.latest(name)

    def wait_until(self, predicate, timeout: float) -> bool:
        return self._store.wait_until(predicate, timeout)

    def _publisher(self, command: str, message_type: str):
        if command not in self._publishers:
            self._publishers[command] = self._roslibpy.Topic(self._ros, f"/{self._arm}/{command}", message_type)
        return self._publishers[command]

    def send(self, command: str, payload) -> None:
        """Translate a streamer-style (command, payload) into the CRTK ROS message."""
        if command == "state_command":
            message_type, message = "crtk_msgs/StringStamped", {"string": wire.parse_state_command(payload)}
        elif command in ("hold", "free"):
            wire.parse_void(payload)
            message_type, message = "std_msgs/Empty", {}
        elif command in ("servo_jp", "move_jp", "jaw/servo_jp", "jaw/move_jp"):
            goal = wire.parse_joint_set(payload, len(payload.get("Goal", [])) if isinstance(payload, dict) else 0)
            message_type, message = "sensor_msgs/JointState", {"position": goal.tolist()}
        elif command in ("servo_cp", "move_cp"):
            from scipy.spatial.transform import Rotation

            pose = wire.parse_cartesian_set(payload)
            x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
            message_type = "geometry_msgs/PoseStamped"
            message = {
                "pose": {
                    "position": dict(zip("xyz", pose[:3, 3].tolist())),
                    "orientation": {"x": x, "y": y, "z": z, "w": w},
                }
            }
        else:
            raise ValueError(f"RosbridgeTransport cannot send command '{command}'")
        self._publisher(command, message_type).publish(self._roslibpy.Message(message))
        self.sent += 1

    def close(self) -> None:
        for topic in self._subscriptions + list(self._publishers.values()):
            topic.unsubscribe() if topic in self._subscriptions else topic.unadvertise()
        self._ros.terminate()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
