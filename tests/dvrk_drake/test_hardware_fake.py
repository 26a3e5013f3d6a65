"""The CRTK client against the fake dVRK running in a separate process, over loopback UDP."""

import contextlib
import time

import numpy as np
import pytest

from dvrk_drake import kinematics
from dvrk_drake.hardware.crtk import CrtkArm
from dvrk_drake.hardware.fake_dvrk import FakeDvrkProcess, TrapezoidalMove
from tests.dvrk_drake.fake_rig import free_udp_port

pytestmark = pytest.mark.realtime  # against a fake dVRK on the wall clock


@contextlib.contextmanager
def fake_arm(name="PSM1", *extra_args, rate=100.0):
    arm = CrtkArm.socket_streamer(name, port=0)  # ephemeral port: parallel runs never clash
    fake = FakeDvrkProcess(name, arm.transport.port, extra_args=extra_args, rate=rate)
    try:
        assert arm.transport.wait_until(lambda: arm.operating_state() is not None, 10.0), "fake never streamed"
        yield arm, fake
    finally:
        fake.stop()
        arm.close()


def _ready(arm, timeout=5.0):
    assert arm.enable(2.0), arm.operating_state()
    assert arm.home(timeout), arm.operating_state()


def _record_move(arm, goal, timeout):
    """move_jp to ``goal``; (finished, dVRK timestamps, positions of every measured_js sample until done)."""
    samples = []

    def listener(name, sample):
        if name == "measured_js":
            samples.append(sample)

    arm.transport.add_listener(listener)
    finished = arm.move_jp(goal).wait(timeout=timeout)
    time.sleep(0.03)  # a few samples at rest after the goal
    arm.transport.remove_listener(listener)
    return finished, np.array([s.timestamp for s in samples]), np.array([s.value.position for s in samples])


def test_enable_and_home_from_the_default_start():
    with fake_arm("PSM1") as (arm, fake):
        state, ts = arm.operating_state_info(extra=True)
        assert state.state == "DISABLED" and not state.is_homed and ts > 0
        assert arm.measured_cp() is None, "Cartesian data must be invalid before homing"
        assert arm.enable(2.0) and arm.is_enabled() and not arm.is_homed()
        assert arm.home(5.0)
        q, ts = arm.measured_jp(extra=True)
        np.testing.assert_allclose(q, [0.0, 0.0, 0.12, 0.0, 0.0, 0.0], atol=1e-12)
        pose, ts = arm.local_measured_cp(extra=True)
        assert ts > 0
        np.testing.assert_allclose(pose[:3, 3], [0.0, 0.0, -0.1135], atol=1e-6)  # the PSM home tip pose
        np.testing.assert_allclose(arm.measured_cp(), pose, atol=1e-12)  # base frame = identity
        assert arm.disable(2.0) and arm.operating_state() == "DISABLED"
    assert fake.summary["tracking_faults"] == 0


def test_servo_jp_is_tracked_at_the_next_tick():
    with fake_arm("PSM1", "--initial", 0, 0, 0.119, 0, 0, 0) as (arm, fake):
        _ready(arm)
        home = np.asarray(kinematics.PSM_HOME)
        goals = [home + np.array([0.02, -0.01, 0.002, 0.05, 0.02, -0.02]) * np.sin(0.2 * k) for k in range(25)]
        for goal in goals:
            arm.servo_jp(goal)
            time.sleep(0.01)
        time.sleep(0.05)
        q = arm.measured_jp()
        np.testing.assert_array_equal(q, goals[-1])  # exact: JSON floats round-trip
        assert arm.setpoint_jp().tolist() == goals[-1].tolist()
        arm.jaw.servo_jp([0.3])
        assert arm.transport.wait_until(lambda: abs(arm.jaw.measured_jp()[0] - 0.3) < 1e-12, 1.0)
    assert fake.summary["tracking_faults"] == 0 and fake.summary["state"] == "ENABLED"


def test_move_jp_profile_respects_the_dvrk_speed_and_acceleration_limits():
    with fake_arm("ECM", "--initial", 0, 0, 0.119, 0, rate=200.0) as (arm, fake):
        _ready(arm)
        goal = np.array([0.4, -0.2, 0.12, 0.3])
        finished, stamps, positions = _record_move(arm, goal, timeout=3.0)
        assert finished
        np.testing.assert_allclose(arm.measured_jp(), goal, atol=1e-12)
        velocity = np.diff(positions, axis=0) / np.diff(stamps)[:, None]
        v_max = np.asarray(kinematics.ECM_MODEL.velocity_max)
        a_max = np.asarray(kinematics.ECM_MODEL.acceleration_max)
        assert np.all(np.abs(velocity) <= v_max * 1.001 + 1e-9), np.abs(velocity).max(axis=0)
        assert np.abs(velocity[:, 0]).max() > 0.97 * v_max[0], "the yaw move is long enough to cruise at v_max"
        # Accelerations from second differences of time-stamped samples (the fake's own clock).
        mid = (stamps[1:] + stamps[:-1]) / 2
        acceleration = np.diff(velocity, axis=0) / np.diff(mid)[:, None]
        assert np.all(np.abs(acceleration) <= a_max * 1.05 + 1e-6), np.abs(acceleration).max(axis=0)
        # Time-synchronised: every joint arrives together at the planned duration.
        plan = TrapezoidalMove(kinematics.ECM_HOME, goal, v_max, a_max, 0.0)
        assert plan.duration == pytest.approx(0.4 / v_max[0] + v_max[0] / a_max[0])
        moving = np.any(np.abs(np.diff(positions, axis=0)) > 0, axis=1)
        moving_time = np.ptp(stamps[1:][moving])
        assert moving_time == pytest.approx(plan.duration, abs=0.05)


def test_jaw_move_is_clipped_to_its_limit():
    with fake_arm("PSM1", "--initial", 0, 0, 0.119, 0, 0, 0) as (arm, fake):
        _ready(arm)
        arm.jaw.move_jp([3.0])  # beyond the 80 deg limit: clipped, as dVRK's clip_jp
        assert arm.transport.wait_until(
            lambda: abs(arm.jaw.measured_jp()[0] - kinematics.PSM_JAW_LIMITS[1]) < 1e-12, 2.0
        )


def test_a_servo_jump_past_the_pid_tolerance_faults_until_disable_enable_home():
    with fake_arm("PSM1", "--initial", 0, 0, 0.119, 0, 0, 0) as (arm, fake):
        _ready(arm)
        jump = np.asarray(kinematics.PSM_HOME) + np.array([0.0, 0.0, 0.051, 0.0, 0.0, 0.0])  # > 0.05 m
        arm.servo_jp(jump)
        assert arm.transport.wait_until(arm.is_fault, 1.0)
        arm.servo_jp(np.asarray(kinematics.PSM_HOME) + 0.001)  # ignored while faulted
        time.sleep(0.05)
        np.testing.assert_allclose(arm.measured_jp(), kinematics.PSM_HOME, atol=1e-12)
        assert not arm.enable(0.2), "enable alone does not leave FAULT"
        assert arm.disable(1.0) and arm.enable(1.0) and arm.home(2.0)
    assert fake.summary["tracking_faults"] == 1 and "insertion" in fake.summary["fault_reasons"][0]


def test_cartesian_commands_follow_the_rcm_insertion_rule():
    with fake_arm("PSM1", "--initial", 0, 0, 0.119, 0, 0, 0) as (arm, fake):
        _ready(arm)
        q = np.asarray(kinematics.PSM_HOME, dtype=float).copy()
        for depth in np.arange(0.11, 0.0795, -0.01):  # walk up the shaft in small servo steps
            q[2] = depth
            arm.servo_jp(q)
            time.sleep(0.02)
        shallow = kinematics.psm_forward([0.05, -0.05, 0.05, 0.1, 0.0, 0.0])  # frame-4 distance 34 mm
        arm.servo_cp(shallow)
        assert arm.transport.wait_until(lambda: abs(arm.measured_jp()[2] - kinematics.PSM_INSERTION_MIN) < 1e-9, 1.0)
        np.testing.assert_allclose(arm.measured_jp()[[0, 1, 3]], [0.05, -0.05, 0.1], atol=1e-9)
        q = arm.measured_jp()
        q[2] = 0.055  # joint space may go shallower than the Cartesian floor ...
        arm.servo_jp(q)
        time.sleep(0.05)
        arm.servo_cp(kinematics.psm_forward([0.0, 0.0, 0.1, 0.0, 0.0, 0.0]))  # ... but Cartesian is refused there
        time.sleep(0.05)
        assert arm.measured_jp()[2] == pytest.approx(0.055)
    assert fake.summary["rejects"].get("cartesian_too_shallow") == 1
    assert fake.summary["tracking_faults"] == 0


@pytest.mark.parametrize("how", ["fault-after", "signal", "command"])
def test_forced_fault(how):
    extra = ("--fault-after", 0.4) if how == "fault-after" else ()
    with fake_arm("ECM", "--initial", 0, 0, 0.12, 0, *extra) as (arm, fake):
        _ready(arm, timeout=2.0)
        if how == "signal":
            fake.signal_fault()
        elif how == "command":
            arm.transport.send("fake/fault", "")
        assert arm.transport.wait_until(arm.is_fault, 2.0), arm.operating_state()
        assert arm.move_jp([0.1, 0.0, 0.12, 0.0]).wait(timeout=0.3) is False
    assert fake.summary["tracking_faults"] == 0 and fake.summary["state"] == "FAULT"


def test_pause_resume_and_unhome():
    with fake_arm("ECM", "--initial", 0, 0, 0.12, 0) as (arm, fake):
        _ready(arm, timeout=2.0)
        assert arm.pause(1.0)
        arm.servo_jp([0.01, 0.0, 0.12, 0.0])  # ignored while paused
        time.sleep(0.05)
        assert arm.measured_jp()[0] == 0.0
        assert arm.resume(1.0) and arm.unhome(1.0) and not arm.is_homed()
        assert arm.transport.wait_until(lambda: arm.measured_cp() is None, 1.0)


def test_the_fake_dvrk_command_streams_the_wire_format_and_rejects_bad_options():
    import json
    import socket
    import subprocess
    import sys

    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(5.0)
    port = client.getsockname()[1]
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "diagrams.cli",
            "fake-dvrk",
            "--arm",
            "ECM",
            "--client",
            f"127.0.0.1:{port}",
            "--rate",
            "200",
            "--duration",
            "0.3",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        names = set()
        while len(names) < 5:
            data, sender = client.recvfrom(2048)
            assert len(data) <= 1024 and b" " not in data
            (name,) = json.loads(data)
            names.add(name)
        assert names == {"measured_js", "setpoint_js", "measured_cp", "local/measured_cp", "operating_state"}
        assert sender[0] == "127.0.0.1"
        out, _ = process.communicate(timeout=10)
        assert process.returncode == 0 and json.loads(out.strip().splitlines()[-1])["arm"] == "ECM"
    finally:
        client.close()
        if process.poll() is None:
            process.kill()
    bad = subprocess.run(
        [sys.executable, "-m", "diagrams.cli", "fake-dvrk", "--client", "127.0.0.1:1", "--drop", "2"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert bad.returncode == 2 and "drop must be a probability" in bad.stdout


def test_the_fake_rejects_and_counts_bad_commands_and_keeps_serving():
    import socket

    from dvrk_drake.hardware import wire

    bad = (
        b'{"servo_jp": {"Goal": [0.1',
        b'{"servo_jp":{"Goal":[' + b"0.0," * 300 + b"0.0]}}",
        b'{"explode": ""}',
        b'{"servo_jp":{"Goal":[0.1,0.0]}}',
        b'{"servo_jp":{"Goal":[NaN,0,0.12,0]}}',
        b'{"state_command":"selfdestruct"}',
    )
    # Valid commands a stranger might send to steer, fault or redirect the fake.
    hostile = (
        wire.encode("fake/fault", ""),
        wire.encode("hold", ""),
        wire.encode("state_command", "disable"),
        wire.encode("set_base_frame", wire.cartesian_set_payload(np.eye(4))),
        wire.encode("servo_jp", wire.joint_set_payload([0.3, 0.0, 0.12, 0.0])),
    )
    with fake_arm("ECM", "--initial", 0, 0, 0.12, 0) as (arm, fake):
        _ready(arm, timeout=2.0)
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(0.2)
        for data in bad + hostile:
            stranger.sendto(data, arm.transport.peer)
        for data in bad:  # the client's own socket: each is refused by its reason
            arm.transport._socket.sendto(data, arm.transport.peer)
        time.sleep(0.05)
        with pytest.raises(socket.timeout):  # the stream never turned to the stranger
            stranger.recvfrom(2048)
        stranger.close()
        arm.servo_jp([0.01, 0.0, 0.12, 0.0])  # the client is still the one served
        assert arm.transport.wait_until(lambda: arm.measured_jp()[0] == 0.01, 1.0)
        assert arm.operating_state() == "ENABLED"
    assert fake.summary["rejects"] == {
        "foreign_sender": len(bad) + len(hostile),
        "malformed": 1,
        "oversized": 1,
        "unknown_command": 1,
        "length": 1,
        "nan": 1,
        "range": 1,
    }
    assert fake.summary["tracking_faults"] == 0 and not fake.summary["fault_reasons"]
    assert fake.summary["state"] == "ENABLED"


def test_commands_are_validated_on_arrival_and_applied_at_the_next_tick():
    """The fake waits on its socket between ticks: a bad datagram is counted when it arrives, a good
    command changes nothing until the next tick (the streamer processes commands once per period)."""
    import socket

    from dvrk_drake.hardware import wire
    from dvrk_drake.hardware.fake_dvrk import FakeDvrk, FakeDvrkConfig

    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    fake = FakeDvrk(FakeDvrkConfig(arm="PSM1", client_port=client.getsockname()[1], rate=1000.0))
    try:
        client.sendto(wire.encode("state_command", "enable"), fake.address)
        client.sendto(b'{"servo_jp": {"Goal": [0.1]}}', fake.address)  # wrong length
        fake._running = True
        fake._receive_until(time.perf_counter() + 0.05)
        assert fake.rejects == {"length": 1}
        assert fake.state == "DISABLED", "a command must wait for the next tick"
        fake.tick()
        assert fake.state == "ENABLED" and fake.stats["command_state_command"] == 1
        assert fake.client == client.getsockname()
    finally:
        fake._socket.close()
        client.close()


def test_the_fake_streams_from_the_port_it_is_given_and_announces_it():
    streamer = free_udp_port()
    arm = CrtkArm.socket_streamer("ECM", port=0, streamer_address=("127.0.0.1", streamer))
    fake = FakeDvrkProcess("ECM", arm.transport.port, port=streamer)
    try:
        banner = fake.process.stdout.readline()
        assert f"streaming from 127.0.0.1:{streamer}" in banner and f"streamer_address: 127.0.0.1:{streamer}" in banner
        assert arm.transport.wait_until(lambda: arm.operating_state() is not None, 10.0), "the pinned peer streams"
        assert arm.transport.counters()["rejected"].get("foreign_sender", 0) == 0
    finally:
        fake.stop()
        arm.close()
