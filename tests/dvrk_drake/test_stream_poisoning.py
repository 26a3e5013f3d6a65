"""Poisoned streams on real loopback UDP and over a stand-in rosbridge: no single datagram sets the dVRK clock
or keeps the honest stream out, no implausible measurement becomes one, and no Cartesian goal leaves the
client that the arm could not reach from where it is."""

from __future__ import annotations

import socket
import sys
import time

import numpy as np
import pytest

from dvrk_drake import kinematics
from dvrk_drake.hardware import wire
from dvrk_drake.hardware.crtk import CARTESIAN_MOVE_RANGE, CARTESIAN_SERVO_STEP, PSM_KIND, CrtkArm, read_commands
from dvrk_drake.hardware.transport import CLOCK_SAMPLES, SocketStreamerTransport

HOME = kinematics.PSM_HOME.tolist()
POSE = kinematics.psm_forward(kinematics.PSM_HOME)


def _joint(ts, position=HOME, **kw) -> bytes:
    return wire.encode("measured_js", wire.joint_state_payload(position, ts, **kw))


def _raw_pose(rotation, translation, ts) -> bytes:
    payload = {"Position": {"Rotation": rotation, "Translation": translation}, "Timestamp": ts, "Valid": True}
    return wire.encode("measured_cp", payload)


class Stream:
    """A streamer socket on loopback, pinned as the client's only peer, sending on a clock of its own."""

    def __init__(self):
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.transport = SocketStreamerTransport(
            read_commands(PSM_KIND), port=0, background=False, streamer_address=self.socket.getsockname()
        )
        self.target = ("127.0.0.1", self.transport.port)
        self.started = time.monotonic()

    def now(self, shift: float = 0.0) -> float:
        """The honest dVRK clock: 100 s at the start, running with this host's."""
        return 100.0 + time.monotonic() - self.started + shift

    def send(self, data: bytes) -> bool:
        """Send one datagram and let the client take it; whether it was accepted."""
        before = self.transport.counters()["accepted"].get("measured_js", 0)
        self.socket.sendto(data, self.target)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            if self.transport.poll(0.05):
                break
        return self.transport.counters()["accepted"].get("measured_js", 0) > before

    def honest(self, count: int, shift: float = 0.0) -> list[bool]:
        accepted = []
        for _ in range(count):
            time.sleep(0.002)
            accepted.append(self.send(_joint(self.now(shift))))
        return accepted

    def close(self):
        self.transport.close()
        self.socket.close()


@pytest.fixture
def stream():
    stream = Stream()
    yield stream
    stream.close()


def _mapped(stream) -> None:
    assert stream.honest(CLOCK_SAMPLES) == [False] * (CLOCK_SAMPLES - 1) + [True]


def test_one_far_future_first_datagram_is_not_adopted_as_the_clock(stream):
    assert not stream.send(_joint(1e9))
    assert stream.honest(CLOCK_SAMPLES) == [False] * (CLOCK_SAMPLES - 1) + [True]
    assert stream.transport.latest("measured_js").timestamp < 1e3
    assert stream.transport.counters()["rejected_total"] == 0  # nothing was a measurement before the clock


def test_commands_stamped_alike_within_a_period_map_the_clock(stream):
    # The streamer may give every command of one period the same stamp: no shared run would ever complete.
    pose = wire.cartesian_get_payload
    for _ in range(CLOCK_SAMPLES):
        stamp = stream.now()
        for data in (
            _joint(stamp),
            wire.encode("setpoint_js", wire.joint_state_payload(HOME, stamp)),
            wire.encode("measured_cp", pose(POSE, stamp, moving_frame="PSM1", reference_frame="PSM1_base")),
        ):
            stream.socket.sendto(data, stream.target)
        time.sleep(0.002)
    time.sleep(0.02)
    stream.transport.poll(0.1)
    assert stream.transport.counters()["clock"]["offset"] is not None
    assert stream.transport.latest("measured_js") is not None, stream.transport.counters()


def test_a_far_future_outlier_in_the_stream_is_refused_and_the_next_honest_sample_taken(stream):
    _mapped(stream)
    assert not stream.send(_joint(stream.now() + 1e6))
    assert stream.honest(3) == [True] * 3
    assert stream.transport.counters()["rejected"] == {"future": 1}


def test_an_outlier_within_the_lead_keeps_the_honest_stream_out_for_at_most_the_clock_samples(stream):
    _mapped(stream)
    assert stream.send(_joint(stream.now(4.0)))  # ahead, but within max_clock_lead (5 s): a measurement
    assert stream.honest(CLOCK_SAMPLES + 2) == [False] * (CLOCK_SAMPLES - 1) + [True] * 3
    assert stream.transport.counters()["clock"]["remapped"] == 1


def test_consistent_forged_samples_before_the_stream_are_replaced_by_the_consistent_honest_stream(stream):
    for k in range(CLOCK_SAMPLES):  # a forged clock, adopted: nothing can tell it from a real one yet
        stream.send(_joint(1e6 + 0.001 * k))
    assert stream.honest(CLOCK_SAMPLES + 1) == [False] * (CLOCK_SAMPLES - 1) + [True] * 2
    assert stream.transport.latest("measured_js").timestamp < 1e3


def test_a_dvrk_whose_clock_restarts_is_followed_after_the_clock_samples(stream):
    _mapped(stream)
    assert stream.honest(CLOCK_SAMPLES + 1, shift=-99.5) == [False] * (CLOCK_SAMPLES - 1) + [True] * 2
    assert stream.transport.latest("measured_js").timestamp < 5.0


def test_forged_samples_interleaved_with_the_honest_stream_never_move_the_clock(stream):
    _mapped(stream)
    for _ in range(2 * CLOCK_SAMPLES):
        assert not stream.send(_joint(stream.now(1e6)))
        assert stream.honest(1) == [True]
    assert stream.transport.counters()["clock"]["remapped"] == 0


ROTATION_Z = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
POISONED = {  # name: (datagram on the mapped clock, the reject reason)
    "measured_cp with determinant -1": (
        lambda t: _raw_pose([[1, 0, 0], [0, 1, 0], [0, 0, -1]], [0, 0, -0.1], t),
        "range",
    ),
    "measured_cp 1e6 m away": (lambda t: _raw_pose(ROTATION_Z, [1e6, 0, 0], t), "range"),
    "measured_cp not orthonormal": (lambda t: _raw_pose([[1.1, 0, 0], [0, 1, 0], [0, 0, 1]], [0, 0, 0], t), "range"),
    "NaN velocity": (
        lambda t: (
            b'{"measured_js":{"Position":%s,"Velocity":[NaN,0,0,0,0,0],"Timestamp":%r,"Valid":true}}'
            % (str(HOME).encode(), t)
        ),
        "nan",
    ),
    "velocity of the wrong length": (
        lambda t: (
            b'{"measured_js":{"Position":%s,"Velocity":[0,0,0],"Timestamp":%r,"Valid":true}}' % (str(HOME).encode(), t)
        ),
        "length",
    ),
    "position as strings": (
        lambda t: b'{"measured_js":{"Position":["0","0","0.12","0","0","0"],"Timestamp":%r,"Valid":true}}' % t,
        "type",
    ),
    "Valid as a string": (
        lambda t: b'{"measured_js":{"Position":%s,"Timestamp":%r,"Valid":"true"}}' % (str(HOME).encode(), t),
        "type",
    ),
    "negative timestamp": (lambda t: _joint(-t), "range"),
    "Position twice": (
        lambda t: (
            b'{"measured_js":{"Position":%s,"Position":[0,0,0.1,0,0,0],"Timestamp":%r,"Valid":true}}'
            % (str(HOME).encode(), t)
        ),
        "duplicate_key",
    ),
    "command twice": (lambda t: _joint(t)[:-1] + b',"measured_js":{}}', "duplicate_key"),
}


@pytest.mark.parametrize("name", sorted(POISONED))
def test_a_poisoned_measurement_from_the_streamer_is_refused_by_reason(stream, name):
    make, reason = POISONED[name]
    _mapped(stream)
    stream.socket.sendto(make(stream.now()), stream.target)
    stream.transport.poll(0.2)
    assert stream.transport.counters()["rejected"] == {reason: 1}, stream.transport.counters()
    assert stream.transport.latest("measured_cp") is None or name.startswith("NaN")
    assert stream.honest(1) == [True]


# --- rosbridge --------------------------------------------------------------------------------------------


class _Roslibpy:
    """Just enough of roslibpy for RosbridgeTransport: topics keep their callback and what was published."""

    topics: dict = {}

    class Ros:
        def __init__(self, host, port):
            pass

        def run(self, timeout):
            pass

        def terminate(self):
            pass

    class Topic:
        def __init__(self, ros, name, message_type):
            self.name, self.callback, self.published = name, None, []
            _Roslibpy.topics[name] = self

        def subscribe(self, callback):
            self.callback = callback

        def publish(self, message):
            self.published.append(message)

        def unsubscribe(self):
            pass

        def unadvertise(self):
            pass

    @staticmethod
    def Message(values):
        return dict(values)


def _stamp(t: float) -> dict:
    return {"stamp": {"sec": int(t), "nanosec": int(round((t - int(t)) * 1e9))}}


def _ros_pose(t, position=(0.0, 0.0, -0.1), orientation=(0.0, 0.0, 0.0, 1.0), header=None):
    return {
        "header": _stamp(t) if header is None else header,
        "pose": {"position": dict(zip("xyz", position)), "orientation": dict(zip("xyzw", orientation))},
    }


ROS_POISONED = {  # name: (topic, message at dVRK time t, reject reason)
    "is_homed 'false' (a string)": (
        "operating_state",
        lambda t: {"header": _stamp(t), "state": "ENABLED", "is_homed": "false", "is_busy": False},
        "type",
    ),
    "is_busy 1": (
        "operating_state",
        lambda t: {"header": _stamp(t), "state": "ENABLED", "is_homed": True, "is_busy": 1},
        "type",
    ),
    "NaN velocity": (
        "measured_js",
        lambda t: {"header": _stamp(t), "position": HOME, "velocity": [float("nan")] + [0.0] * 5},
        "nan",
    ),
    "position as strings": ("measured_js", lambda t: {"header": _stamp(t), "position": [str(v) for v in HOME]}, "type"),
    "pose 1e6 m away": ("measured_cp", lambda t: _ros_pose(t, position=(1e6, 0.0, 0.0)), "range"),
    "quaternion of norm 2": ("measured_cp", lambda t: _ros_pose(t, orientation=(0.0, 0.0, 0.0, 2.0)), "range"),
    "header a string": ("measured_js", lambda t: {"header": "stamp", "position": HOME}, "type"),
    "stamp a list": ("measured_js", lambda t: {"header": {"stamp": [1, 2]}, "position": HOME}, "type"),
    "stamp nanoseconds 2e9": (
        "measured_js",
        lambda t: {"header": {"stamp": {"sec": 1, "nanosec": 2e9}}, "position": HOME},
        "range",
    ),
    "message a list": ("measured_js", lambda t: [1, 2, 3], "type"),
    "pose without orientation": ("measured_cp", lambda t: {"header": _stamp(t), "pose": {"position": {}}}, "type"),
}


@pytest.fixture
def ros(monkeypatch):
    from dvrk_drake.hardware.transport import RosbridgeTransport

    monkeypatch.setitem(sys.modules, "roslibpy", _Roslibpy)
    _Roslibpy.topics.clear()
    transport = RosbridgeTransport(read_commands(PSM_KIND), arm_name="PSM1")
    started = time.monotonic()
    clock = lambda: 50.0 + time.monotonic() - started  # noqa: E731
    for _ in range(CLOCK_SAMPLES):
        _Roslibpy.topics["/PSM1/measured_js"].callback({"header": _stamp(clock()), "position": HOME})
        time.sleep(0.002)
    assert transport.latest("measured_js") is not None
    yield transport, clock
    transport.close()


@pytest.mark.parametrize("name", sorted(ROS_POISONED))
def test_a_poisoned_rosbridge_message_is_refused_by_reason_and_never_raises(ros, name):
    transport, clock = ros
    topic, make, reason = ROS_POISONED[name]
    _Roslibpy.topics[f"/PSM1/{topic}"].callback(make(clock()))
    assert transport.counters()["rejected"] == {reason: 1}, transport.counters()
    assert topic == "measured_js" or transport.latest(topic) is None
    arm = CrtkArm(transport, "PSM1")
    assert not arm.is_homed()


# --- Cartesian goals ------------------------------------------------------------------------------------------


def _pose_near(distance: float) -> np.ndarray:
    goal = POSE.copy()
    goal[0, 3] += distance
    return goal


def _reflected() -> np.ndarray:
    goal = POSE.copy()
    goal[:3, 2] *= -1.0
    return goal


def _sheared() -> np.ndarray:
    goal = POSE.copy()
    goal[0, 1] += 0.05
    return goal


CARTESIAN_GOALS = {  # name: (command, goal, message)
    "servo_cp 100 m away": ("servo_cp", _pose_near(100.0), r"beyond 10\.0 m"),
    "servo_cp beyond the servo step": (
        "servo_cp",
        _pose_near(2 * CARTESIAN_SERVO_STEP),
        rf"m from the measured pose; at most {CARTESIAN_SERVO_STEP} m",
    ),
    "move_cp beyond the workspace": ("move_cp", _pose_near(1.5 * CARTESIAN_MOVE_RANGE["PSM"]), r"at most 0\.51"),
    "servo_cp a reflection": ("servo_cp", _reflected(), r"determinant -1"),
    "move_cp not orthonormal": ("move_cp", _sheared(), r"not orthonormal"),
    "servo_cp NaN": ("servo_cp", np.full((4, 4), np.nan), r"not finite"),
    "servo_cp 3x3": ("servo_cp", np.eye(3), r"4x4"),
    "servo_cp strings": ("servo_cp", [["a"] * 4] * 4, r"4x4 matrix of numbers"),
}


@pytest.mark.parametrize("name", sorted(CARTESIAN_GOALS))
def test_a_cartesian_goal_the_arm_could_not_reach_from_its_pose_never_leaves_the_client(stream, name):
    command, goal, message = CARTESIAN_GOALS[name]
    arm = CrtkArm(stream.transport, "PSM1")
    stream.socket.settimeout(0.1)
    for _ in range(CLOCK_SAMPLES):
        stream.socket.sendto(
            wire.encode(
                "measured_cp",
                wire.cartesian_get_payload(POSE, stream.now(), moving_frame="PSM1", reference_frame="PSM1_base"),
            ),
            stream.target,
        )
        time.sleep(0.002)
    stream.transport.poll(0.1)
    assert arm.measured_cp() is not None
    with pytest.raises(ValueError, match=message):
        getattr(arm, command)(goal)
    with pytest.raises(socket.timeout):
        stream.socket.recvfrom(2048)
    getattr(arm, command)(_pose_near(0.5 * CARTESIAN_SERVO_STEP))  # a reachable one goes out
    assert wire.decode(stream.socket.recvfrom(2048)[0])[0] == command


def test_a_cartesian_goal_before_any_measured_pose_is_refused(stream):
    arm = CrtkArm(stream.transport, "PSM1")
    with pytest.raises(ValueError, match="no valid measured_cp yet"):
        arm.servo_cp(POSE)
