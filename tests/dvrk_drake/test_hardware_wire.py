"""sawSocketStreamer wire format and the client transport's validation, on real loopback UDP."""

import json
import socket
import time

import numpy as np
import pytest

from dvrk_drake.hardware import wire
from dvrk_drake.hardware.crtk import PSM_KIND, CrtkArm, read_commands
from dvrk_drake.hardware.transport import CLOCK_SAMPLES, SocketStreamerTransport


def _joint(position, ts, **kw):
    return wire.encode("measured_js", wire.joint_state_payload(position, ts, **kw))


def _warm_up(sender, target, position, start: float = 1.0) -> float:
    """The CLOCK_SAMPLES samples 1 ms apart that map the dVRK clock (the last is the first measurement); returns
    the last timestamp."""
    stamps = [start + 0.001 * k for k in range(CLOCK_SAMPLES)]
    for stamp in stamps:
        sender.sendto(_joint(position, stamp), target)
    return stamps[-1]


def test_datagrams_are_compact_one_key_objects_and_round_trip():
    data = _joint([0.1, -0.2, 0.12, 0.0, 0.3, -0.4], 2.5, names=("yaw",) * 6)
    assert b" " not in data and len(data) <= wire.MAX_DATAGRAM_BYTES
    command, payload = wire.decode(data)
    assert command == "measured_js" and set(json.loads(data)) == {"measured_js"}
    state = wire.parse_joint_state(payload, 6)
    np.testing.assert_allclose(state.position, [0.1, -0.2, 0.12, 0.0, 0.3, -0.4])
    assert state.timestamp == 2.5 and state.valid
    pose = np.eye(4)
    pose[:3, 3] = [0.01, 0.02, -0.1]
    command, payload = wire.decode(
        wire.encode(
            "measured_cp", wire.cartesian_get_payload(pose, 3.0, moving_frame="PSM1", reference_frame="PSM1_base")
        )
    )
    assert payload["Position"]["Rotation"] == [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # row-major
    np.testing.assert_allclose(wire.parse_cartesian_get(payload).pose, pose)
    assert wire.decode(wire.encode("hold", "")) == ("hold", "")
    assert wire.parse_joint_set(
        wire.decode(wire.encode("servo_jp", wire.joint_set_payload([1, 2, 3, 4])))[1], 4
    ).tolist() == [1, 2, 3, 4]


@pytest.mark.parametrize(
    "data, reason",
    [
        (b'{"measured_js": {"Position": [0.1', "malformed"),
        (b"\xff\xfe\x00garbage", "malformed"),
        (b'["measured_js"]', "malformed"),
        (b'{"measured_js": {}, "setpoint_js": {}}', "malformed"),
        (b'{"measured_js":{"Position":[NaN,0,0,0,0,0],"Timestamp":1.0,"Valid":true}}', "nan"),
        (b'{"measured_js":{"Position":[Infinity,0,0,0,0,0],"Timestamp":1.0,"Valid":true}}', "nan"),
        (b'{"measured_js":' + b" " * 1100 + b'""}', "oversized"),
    ],
)
def test_decode_rejects_bad_datagrams_with_a_reason(data, reason):
    with pytest.raises(wire.WireError) as error:
        command, payload = wire.decode(data)
        wire.parse_joint_state(payload, 6)
    assert error.value.reason == reason


@pytest.mark.parametrize(
    "payload, reason",
    [
        ({"Position": [0.0] * 5, "Timestamp": 1.0, "Valid": True}, "length"),
        ({"Position": "abc", "Timestamp": 1.0, "Valid": True}, "type"),
        ({"Position": [0.0] * 6, "Timestamp": "1", "Valid": True}, "type"),
        ({"Position": [0.0] * 6, "Timestamp": 1.0, "Valid": 1}, "type"),
        ({"Position": [True] * 6, "Timestamp": 1.0, "Valid": True}, "type"),
        ({"Position": [0.0] * 6, "Timestamp": -1.0, "Valid": True}, "range"),
        ({"Position": [0.0] * 6, "Surprise": 1}, "unknown_field"),
        ({"Timestamp": 1.0}, "missing_field"),
    ],
)
def test_joint_state_payload_is_validated_strictly(payload, reason):
    with pytest.raises(wire.WireError) as error:
        wire.parse_joint_state(payload, 6)
    assert error.value.reason == reason


def test_encode_refuses_oversized_and_non_finite_commands():
    with pytest.raises(ValueError, match="1024"):
        wire.encode("servo_jp", wire.joint_set_payload(np.zeros(200) + 0.123456789))
    with pytest.raises(ValueError, match="finite"):
        wire.joint_set_payload([0.0, np.nan])
    with pytest.raises(wire.WireError):
        wire.parse_state_command("explode")
    rotation_not_orthonormal = {"Goal": {"Rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]], "Translation": [0, 0, 0]}}
    with pytest.raises(wire.WireError, match="orthonormal"):
        wire.parse_cartesian_set(rotation_not_orthonormal)


def test_client_counts_bad_udp_datagrams_and_keeps_the_latest_good_value():
    """A raw UDP sender plays a hostile streamer: every bad datagram is counted, none crashes the
    receive thread, out-of-order samples never replace newer ones."""
    with SocketStreamerTransport(read_commands(PSM_KIND), port=0) as transport:
        assert transport.bind_address == "127.0.0.1"
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.bind(("127.0.0.1", 0))
        target = ("127.0.0.1", transport.port)
        good = [0.1, 0.2, 0.12, 0.0, 0.0, 0.0]
        last = _warm_up(sender, target, good)  # the first CLOCK_SAMPLES - 1 are refused: no clock yet
        datagrams = [
            b'{"measured_js": {"Position": [0.1',  # malformed
            b'{"measured_js":' + b"[" + b"0.0," * 400 + b"0.0]}",  # oversized (> 1024)
            b'{"no_such_command": ""}',  # unknown command
            _joint([9.0] * 5, 1.1),  # wrong length
            b'{"measured_js":{"Position":[NaN,0,0,0,0,0],"Timestamp":1.2,"Valid":true}}',
            _joint([0.3] * 6, 0.5),  # out of order (older than the last)
            _joint(good, last),  # duplicate timestamp
            b'{"measured_js":{"Position":[0,0,0,0,0,0],"Timestamp":1.3,"Valid":true,"Extra":1}}',
        ]
        for data in datagrams:
            sender.sendto(data, target)
        assert transport.wait_until(lambda: transport.counters()["rejected_total"] >= 8, 2.0), transport.counters()
        assert transport.counters()["clock"]["waiting"] == CLOCK_SAMPLES - 1
        counters = transport.counters()["rejected"]
        assert counters == {
            "malformed": 1,
            "oversized": 1,
            "unknown_command": 1,
            "length": 1,
            "nan": 1,
            "out_of_order": 1,
            "duplicate": 1,
            "unknown_field": 1,
        }
        sample = transport.latest("measured_js")
        np.testing.assert_allclose(sample.value.position, good)
        assert sample.timestamp == last
        # The thread is alive: a newer sample still gets through, and replies go to the sender.
        sender.sendto(_joint([0.2] * 6, 1.5), target)
        assert transport.wait_until(lambda: transport.latest("measured_js").timestamp == 1.5, 2.0)
        assert transport.peer == sender.getsockname()
        transport.send("hold", "")
        sender.settimeout(1.0)
        assert sender.recvfrom(2048)[0] == b'{"hold":""}'
        sender.close()


def test_crtk_reads_report_invalid_as_zero_timestamp():
    with SocketStreamerTransport(read_commands(PSM_KIND), port=0) as transport:
        arm = CrtkArm(transport, "PSM1")
        assert arm.measured_jp() is None and arm.measured_jp(extra=True) == (None, 0.0)
        assert arm.measured_cp() is None and arm.measured_js() == (None, None, None)
        invalid = wire.encode(
            "measured_cp",
            wire.cartesian_get_payload(np.eye(4), 0.0, moving_frame="PSM1", reference_frame="PSM1_base", valid=False),
        )
        assert transport.handle_datagram(invalid)
        assert transport.latest("measured_cp") is not None
        assert arm.measured_cp() is None and arm.measured_cp(extra=True) == (None, 0.0), "an invalid pose is no pose"
        with pytest.raises(ConnectionError, match="no datagram received"):
            arm.servo_jp(np.zeros(6))
        with pytest.raises(ValueError, match="6 entries"):
            arm.servo_jp(np.zeros(5))


def test_nothing_binds_beyond_loopback_by_default():
    from dvrk_drake.hardware.fake_dvrk import FakeDvrk, FakeDvrkConfig
    from dvrk_drake.scenario import CrtkDriver

    assert CrtkDriver().bind_address == "127.0.0.1"
    arm = CrtkArm.socket_streamer("ECM", port=0)
    fake = FakeDvrk(FakeDvrkConfig(arm="ECM", client_port=arm.transport.port))
    try:
        assert arm.transport.bind_address == "127.0.0.1"
        assert fake.address[0] == "127.0.0.1"
        # The kernel's own table: no UDP socket of ours on a non-loopback address.
        ports = {arm.transport.port, fake.address[1]}
        with open("/proc/net/udp") as table:
            rows = [line.split() for line in table.readlines()[1:]]
        ours = [row[1] for row in rows if int(row[1].split(":")[1], 16) in ports]
        assert ours and all(address.split(":")[0] == "0100007F" for address in ours), ours
    finally:
        fake._socket.close()
        arm.close()


def test_rosbridge_transport_names_the_ros_extra_when_roslibpy_is_missing(monkeypatch):
    import builtins

    from dvrk_drake.hardware.transport import RosbridgeTransport

    real_import = builtins.__import__

    def no_roslibpy(name, *args, **kwargs):
        if name == "roslibpy":
            raise ImportError("No module named 'roslibpy'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_roslibpy)
    with pytest.raises(ImportError, match=r"'ros' extra"):
        RosbridgeTransport(read_commands(PSM_KIND), arm_name="PSM1")


class _FakeRoslibpy:
    """Stands in for roslibpy (not installed): records topics, lets the test deliver messages."""

    class Ros:
        def __init__(self, host, port):
            self.address = (host, port)
            self.running = False

        def run(self, timeout):
            self.running = True

        def terminate(self):
            self.running = False

    class Message(dict):
        pass

    topics = {}

    class Topic:
        def __init__(self, ros, name, message_type):
            self.name, self.message_type, self.published, self.callback = name, message_type, [], None
            _FakeRoslibpy.topics[name] = self

        def subscribe(self, callback):
            self.callback = callback

        def unsubscribe(self):
            self.callback = None

        def publish(self, message):
            self.published.append(dict(message))

        def unadvertise(self):
            pass


def test_rosbridge_transport_converts_crtk_topics(monkeypatch):
    import sys

    from dvrk_drake.hardware.transport import RosbridgeTransport

    monkeypatch.setitem(sys.modules, "roslibpy", _FakeRoslibpy)
    _FakeRoslibpy.topics.clear()
    transport = RosbridgeTransport(read_commands(PSM_KIND), arm_name="PSM1")
    arm = CrtkArm(transport, "PSM1")
    topics = _FakeRoslibpy.topics
    assert topics["/PSM1/measured_js"].message_type == "sensor_msgs/JointState"
    for nanoseconds in range(500000000 - CLOCK_SAMPLES + 1, 500000001):  # the last maps the clock
        topics["/PSM1/measured_js"].callback(
            {
                "header": {"stamp": {"secs": 12, "nsecs": nanoseconds}},
                "position": [0.1, 0.2, 0.12, 0.0, 0.0, 0.0],
                "velocity": [],
                "effort": [],
            }
        )
    q, ts = arm.measured_jp(extra=True)
    assert ts == 12.5 and q.tolist() == [0.1, 0.2, 0.12, 0.0, 0.0, 0.0]
    # crtk_python_client's shapes: the array alone, the timestamp only with extra=True.
    assert isinstance(arm.measured_jp(), np.ndarray) and arm.measured_jp().tolist() == q.tolist()
    position, velocity, effort, stamp = arm.measured_js(extra=True)
    assert position.tolist() == q.tolist() and stamp == 12.5 and len(arm.measured_js()) == 3
    topics["/PSM1/measured_js"].callback({"header": {"stamp": {"sec": 13, "nanosec": 0}}, "position": [0.0] * 5})
    assert transport.counters()["rejected"] == {"length": 1}
    assert transport.counters()["clock"]["waiting"] == CLOCK_SAMPLES - 1
    half = np.sqrt(0.5)
    topics["/PSM1/measured_cp"].callback(
        {
            "header": {"stamp": {"sec": 13, "nanosec": 0}, "frame_id": "PSM1_base"},
            "pose": {
                "position": {"x": 0.01, "y": 0.0, "z": -0.1},
                "orientation": {"x": 0.0, "y": 0.0, "z": half, "w": half},
            },
        }
    )
    pose, ts = arm.measured_cp(extra=True)
    np.testing.assert_allclose(pose[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    topics["/PSM1/operating_state"].callback({"header": {}, "state": "ENABLED", "is_homed": True, "is_busy": False})
    assert arm.is_enabled() and arm.is_homed() and arm.operating_state() == "ENABLED"
    arm.servo_jp([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
    arm.state_command("home")
    arm.hold()
    assert topics["/PSM1/servo_jp"].published == [{"position": [0.0, 0.0, 0.12, 0.0, 0.0, 0.0]}]
    assert topics["/PSM1/state_command"].published == [{"string": "home"}]
    assert topics["/PSM1/hold"].message_type == "std_msgs/Empty"
    transport.close()


def test_polling_wait_returns_at_the_datagram_that_satisfies_it_and_leaves_the_rest_queued():
    """Without a receive thread, wait_until stops decoding as soon as its predicate holds (the
    predicate may read through latest() without deadlocking); latest() later drains the rest."""
    with SocketStreamerTransport(read_commands(PSM_KIND), port=0, background=False) as transport:
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sender.bind(("127.0.0.1", 0))
        target = ("127.0.0.1", transport.port)
        first = _warm_up(sender, target, [0.0] * 6)
        for k in range(1, 4):
            sender.sendto(_joint([0.01 * k] * 6, first + 0.001 * k), target)
        time.sleep(0.05)  # all are queued before the wait starts

        def first_arrived():
            sample = transport.latest("measured_js")
            return sample is not None and sample.timestamp >= 1.0

        assert transport.wait_until(first_arrived, 2.0)
        assert transport.counters()["accepted"] == {"measured_js": 1}
        assert transport.latest("measured_js").timestamp == pytest.approx(first + 0.003)  # draining read
        assert transport.counters()["accepted"] == {"measured_js": 4}
        sender.close()


@pytest.mark.parametrize(
    "psm, ecm, field",
    [
        (dict(port=48051), dict(port=48051), "port"),
        (dict(streamer_address="127.0.0.1:48061"), dict(streamer_address="127.0.0.1:48061"), "streamer_address"),
    ],
    ids=["same-client-port", "same-streamer"],
)
def test_two_arms_on_one_port_or_one_streamer_are_refused_by_name(psm, ecm, field):
    from dvrk_drake.scenario import ArmConnection, CrtkDriver
    from dvrk_drake.timing import ControlTiming

    ports = {
        "psm": dict(port=48051, streamer_address="127.0.0.1:48061"),
        "ecm": dict(port=48053, streamer_address="127.0.0.1:48063"),
    }
    driver = CrtkDriver(
        psm=ArmConnection(name="PSM1", **{**ports["psm"], **psm}),
        ecm=ArmConnection(name="ECM", **{**ports["ecm"], **ecm}),
    )
    with pytest.raises(ValueError, match=f"driver.psm.{field} and driver.ecm.{field}"):
        driver.validate(ControlTiming())
    CrtkDriver(psm=ArmConnection(name="PSM1", **ports["psm"]), ecm=ArmConnection(name="ECM", **ports["ecm"])).validate(
        ControlTiming()
    )  # distinct ports and streamers pass


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]


POSES = [  # (4x4 as nested lists, the reason it is refused or None)
    (np.eye(4).tolist(), None),
    ([*(row + [t] for row, t in zip(_rotation_z(0.7), [0.1, -0.2, 0.3])), [0.0, 0.0, 0.0, 1.0]], None),
    ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], None),  # integers, the rules' own path
    ([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, -1.0, 0], [0, 0, 0, 1.0]], "determinant -1"),
    ([[1.0, 0, 0, 0], [0, 1.00011, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "not orthonormal"),
    ([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 1e-9, 1.0]], "bottom row"),
    ([[1.0, 0, 0, 0], [0, 1.0, 0, -10.5], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "beyond"),
    ([[1.0, 0, 0, 0], [0, 1.0, 0, float("nan")], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "not finite"),
    ([[1.0, 0, 0, 0], [0, 1.0, 0, float("inf")], [0, 0, 1.0, 0], [0, 0, 0, 1.0]], "not finite"),
]


@pytest.mark.parametrize("rows, refused", POSES)
def test_a_pose_is_checked_as_a_proper_rigid_transform_within_reach(rows, refused):
    if refused is None:
        np.testing.assert_array_equal(wire.check_pose(rows, "pose"), np.asarray(rows, float))
    else:
        with pytest.raises(wire.WireError, match=refused):
            wire.check_pose(rows, "pose")


VECTORS = [  # (a joint-state Position as JSON text, the reason it is refused or None)
    ("[0.0, -0.5, 0.12, 1.0, 2.0, -3.0]", None),
    ("[0, -1, 0.12, 1, 2, 3]", None),  # integers
    ("[0.0, 1e400, 0.12, 0.0, 0.0, 0.0]", "nan"),  # a literal beyond a double reads as inf
    ("[0.0, true, 0.12, 0.0, 0.0, 0.0]", "type"),
    ('[0.0, "0.1", 0.12, 0.0, 0.0, 0.0]', "type"),
    ("[0.0, 1" + "0" * 400 + ", 0.12, 0.0, 0.0, 0.0]", "nan"),  # an integer too large for a double
]


@pytest.mark.parametrize("text, refused", VECTORS)
def test_joint_positions_are_real_finite_numbers(text, refused):
    payload = {"Position": json.loads(text), "Timestamp": 1.0, "Valid": True}
    if refused is None:
        state = wire.parse_joint_state(payload, 6)
        np.testing.assert_array_equal(state.position, np.asarray(json.loads(text), float))
        assert state.position.dtype == np.float64
    else:
        with pytest.raises(wire.WireError) as error:
            wire.parse_joint_state(payload, 6)
        assert error.value.reason == refused and "Position[1]" in str(error.value)
