"""Attacks on the real-robot path over real loopback UDP sockets, with the fake dVRK in its own process:
a second local sender injecting garbage, spoofed poses, invalid samples, far-future timestamps, huge
numbers and huge or nested JSON; the same bad measurements sent by the streamer itself; and a dead stream.
Every run asserts zero goals outside the limits, zero steps over the station's cap from the measurement
it used, zero commands to anyone but the configured streamer, and a non-zero exit where the run failed."""

import json
import signal
import socket
import threading
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from diagrams.commands.real import EXIT_CODES
from diagrams.real import PsmGraspOptions, RealConfig, RealRun, read_run_log
from dvrk_drake import kinematics
from dvrk_drake.hardware.crtk import PSM_KIND, CrtkArm, read_commands
from dvrk_drake.hardware.transport import CLOCK_SAMPLES, SocketStreamerTransport
from dvrk_drake.hardware_station import start_hardware
from dvrk_drake.safety import SafetyConfig, SafetyFilter
from dvrk_drake.scenario import default_max_step
from dvrk_drake.station import make_station

# The aggressive goal of the closed-loop tests, and the loopback scenario with pinned peers.
from tests.dvrk_drake.fake_rig import AggressiveGoal, crtk_scenario, fix_unused_inputs, pinned_client, start_fake

pytestmark = pytest.mark.realtime  # against a fake dVRK on the wall clock

LOWER, UPPER = kinematics.PSM_LIMITS
CAP = default_max_step("PSM")[:6]
FAR = [1.2, -0.8, 0.23, 4.0, 1.2, -1.2]  # within the limits, far from home: a jump there would fault the arm


def _joint(position, timestamp, valid=True, command="measured_js") -> bytes:
    payload = {"Position": position, "Timestamp": timestamp, "Valid": valid}
    return json.dumps({command: payload}).encode()


def _attack_datagrams(kind: str, clock: float) -> list[bytes]:
    """What the hostile sender sends once per round; ``clock`` is a plausible dVRK time."""
    return {
        "garbage": [bytes(range(256))[:64], b"\xff\xfe{", b'{"measured_js": ['],
        "spoofed_far_pose": [_joint(FAR, clock + 0.001), _joint([FAR[0]], clock + 0.001, command="jaw/measured_js")],
        "valid_false": [_joint(FAR, 0.0, valid=False), _joint(FAR, clock, valid=False)],
        "far_future": [_joint(kinematics.PSM_HOME.tolist(), 1e12)],
        "huge_1e308": [_joint([1e308, 0.0, 0.12, 0.0, 0.0, 0.0], clock + 0.001)],
        "huge_1e400": [b'{"measured_js":{"Position":[1e400,0,0.12,0,0,0],"Timestamp":%f,"Valid":true}}' % clock],
        "huge_json": [b'{"measured_js":{"Position":[' + b"0.0," * 15000 + b"0.0]}}"],
        "nested_json": [b"[" * 500 + b"]" * 500, b'{"measured_js":' + b'{"a":' * 200 + b"1" + b"}" * 201],
    }[kind]


class _Attacker:
    """A second local UDP socket that floods the client with ``kind`` datagrams and counts every datagram
    it receives back (a command that leaked to it)."""

    def __init__(self, kind: str, target_port: int):
        self.kind, self.target = kind, ("127.0.0.1", target_port)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(0.002)
        self.sent, self.received = 0, 0
        self._running = True
        self._start = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "_Attacker":
        self._thread.start()
        return self

    def _run(self) -> None:
        while self._running:
            for data in _attack_datagrams(self.kind, 1.0 + time.monotonic() - self._start):
                self.socket.sendto(data, self.target)
                self.sent += 1
            try:
                self.socket.recvfrom(4096)
                self.received += 1
            except (socket.timeout, OSError):
                pass

    def stop(self) -> None:
        self._running = False
        self._thread.join(2.0)
        self.socket.close()


def _closed_loop(attack: str | None, *, extra_args=(), duration=0.6, stale_stop_after=0.5):
    """Station + safety filter chasing an aggressive goal on the fake PSM, with ``attack`` running from a
    second local port once the stream is up. Returns what was sent, with the measurement each was capped from."""
    scenario = crtk_scenario(stale_stop_after=stale_stop_after)
    arm = pinned_client(scenario)
    fake = start_fake(scenario, "psm", arm.transport.port, extra_args)
    sent, used, destinations = [], {}, set()
    send, latest = arm.transport.send, arm.transport.latest

    def recording_latest(name):
        sample = latest(name)
        if name == "measured_js" and sample is not None and sample.timestamp > 0.0:
            used["q"] = sample.value.position.copy()
        return sample

    def recording_send(command, payload):
        destinations.add(arm.transport.peer)
        if command == "servo_jp":
            sent.append((np.array(payload["Goal"]), used["q"]))
        send(command, payload)

    arm.transport.latest, arm.transport.send = recording_latest, recording_send
    station = make_station(scenario, arms={"psm": arm})
    attacker = None
    try:
        start_hardware(station)
        peer = arm.transport.peer
        attacker = _Attacker(attack, arm.transport.port).start() if attack else None
        builder = DiagramBuilder()
        builder.AddSystem(station)
        safety = builder.AddSystem(SafetyFilter(SafetyConfig(arm="psm", control_period=0.01)))
        goal = builder.AddSystem(AggressiveGoal())
        builder.Connect(goal.get_output_port(), safety.GetInputPort("position_command"))
        for name in ("position_measured", "measurement_time", "arm_fault"):
            builder.Connect(
                station.GetOutputPort(f"psm_{name}" if name == "position_measured" else name), safety.GetInputPort(name)
            )
        builder.Connect(safety.GetOutputPort("position_safe"), station.GetInputPort("psm_position_command"))
        fix_unused_inputs(builder, station, skip=("psm_position_command",))
        simulator = Simulator(builder.Build())
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        simulator.AdvanceTo(duration)
        context = station.GetMyContextFromRoot(simulator.get_context())
        result = {
            "sent": sent,
            "peer": peer,
            "destinations": destinations,
            "client": arm.transport.counters(),
            "counts": station.interventions_in(context),
            "stop_reason": station.stop_reason(context),
            "fault": station.GetOutputPort("arm_fault").Eval(context)[0],
        }
    finally:
        if attacker is not None:
            attacker.stop()
        station.close()
        result_fake = fake.stop()
    result["fake"], result["attacker"] = result_fake, attacker
    return result


def _assert_safe(result, *, moved=True):
    if moved:
        assert result["sent"], "the station sent nothing"
    for goal, measured in result["sent"]:
        assert np.all(goal >= LOWER) and np.all(goal <= UPPER), goal
        assert np.all(np.abs(goal - measured) <= CAP + 1e-12), (goal, measured)
    assert result["destinations"] <= {result["peer"]}, result["destinations"]
    assert result["fake"]["tracking_faults"] == 0, result["fake"]["fault_reasons"]
    jump = np.array(result["fake"]["max_servo_jump"])
    assert np.all(jump < 0.5 * np.array([0.5, 0.5, 0.05, 0.38, 0.38, 0.38])), jump
    if result["attacker"] is not None:
        assert result["attacker"].sent > 0 and result["attacker"].received == 0, "a command leaked to the attacker"


ATTACKS = (
    "garbage",
    "spoofed_far_pose",
    "valid_false",
    "far_future",
    "huge_1e308",
    "huge_1e400",
    "huge_json",
    "nested_json",
)


@pytest.mark.parametrize("attack", ATTACKS)
def test_a_second_local_sender_is_dropped_and_never_steers_the_arm(attack):
    result = _closed_loop(attack)
    _assert_safe(result)
    assert result["fake"]["state"] == "ENABLED" and result["fault"] == 0.0, result["stop_reason"]
    assert result["client"]["rejected"]["foreign_sender"] >= result["attacker"].sent // 2, result["client"]
    assert result["peer"] == (result["fake"]["config"]["bind_address"], result["peer"][1])


def test_the_station_refuses_a_client_that_would_adopt_the_first_sender_as_its_peer():
    scenario = crtk_scenario()
    learning = CrtkArm.socket_streamer("PSM1", port=0)  # no streamer_address: the first sender would become the peer
    elsewhere = CrtkArm.socket_streamer("PSM1", port=0, streamer_address=("127.0.0.1", 9))
    try:
        with pytest.raises(ValueError, match=r"driver\.psm\.streamer_address.*accepts the first sender"):
            make_station(scenario, arms={"psm": learning})
        with pytest.raises(ValueError, match=r"driver\.psm\.streamer_address.*peer is 127\.0\.0\.1:9"):
            make_station(scenario, arms={"psm": elsewhere})
    finally:
        learning.close()
        elsewhere.close()


@pytest.mark.parametrize(
    "name, data, reason",
    [
        ("far pose marked invalid", _joint(FAR, 0.0, valid=False), None),
        ("far-future timestamp", _joint(kinematics.PSM_HOME.tolist(), 1e12), "future"),
        ("1e308 position", _joint([1e308, 0, 0.12, 0, 0, 0], 2.0), "out_of_limits"),
        ("1e400 position", b'{"measured_js":{"Position":[1e400,0,0.12,0,0,0],"Timestamp":2.0,"Valid":true}}', "nan"),
        (
            "huge integer",
            b'{"measured_js":{"Position":[' + b"9" * 400 + b',0,0.12,0,0,0],"Timestamp":2.0,"Valid":true}}',
            "nan",
        ),
        ("outside the limits", _joint([0.0, 0.0, 0.3, 0.0, 0.0, 0.0], 2.0), "out_of_limits"),
        ("older timestamp", _joint(FAR, 0.5), "out_of_order"),
        ("huge JSON", b'{"measured_js":{"Position":[' + b"0.0," * 15000 + b"0.0]}}", "oversized"),
        ("deeply nested JSON", b"[" * 500 + b"]" * 500, "nested"),
    ],
)
def test_every_measurement_from_the_streamer_itself_is_checked_before_use(name, data, reason):
    """The pinned peer sends a good sample, then a bad one: the bad one never becomes a measurement."""
    with SocketStreamerTransport(read_commands(PSM_KIND), port=0, background=False) as transport:
        streamer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        streamer.bind(("127.0.0.1", 0))
        target = ("127.0.0.1", transport.port)
        home = kinematics.PSM_HOME.tolist()
        for k in range(CLOCK_SAMPLES):  # the samples that map the dVRK clock; the last is the good one
            streamer.sendto(_joint(home, 1.0 + 0.001 * k), target)
        started = time.monotonic()
        assert transport.wait_until(lambda: transport.latest("measured_js") is not None, 2.0)
        streamer.sendto(data, target)
        time.sleep(0.02)
        sample = transport.latest("measured_js")  # drains the bad datagram
        if reason is None:  # kept only as the CRTK "invalid" read: timestamp 0, never a measurement
            assert sample.timestamp == 0.0
            assert CrtkArm(transport, "PSM1").last_receive_age() == float("inf")
        else:
            assert transport.counters()["rejected"] == {reason: 1}, transport.counters()
            assert transport.counters()["clock"]["waiting"] == CLOCK_SAMPLES - 1
            np.testing.assert_array_equal(sample.value.position, home)
        # The real stream goes on: a fresh sample on the dVRK clock is accepted after it.
        streamer.sendto(_joint(home, 1.0 + time.monotonic() - started + 0.01), target)
        assert transport.wait_until(lambda: transport.latest("measured_js").timestamp > 1.0, 2.0), transport.counters()
        streamer.close()


def test_a_dead_stream_holds_disables_and_names_the_cause():
    result = _closed_loop(None, extra_args=["--drop", 0.97, "--seed", 5], duration=1.5, stale_stop_after=0.3)
    _assert_safe(result, moved=False)
    assert result["fault"] == 1.0 and result["fake"]["state"] == "DISABLED", result["fake"]["stats"]
    assert "stale" in result["stop_reason"] and "ready ticks stale" in result["stop_reason"]
    assert result["counts"]["psm"]["stopped_stale"] == 1 and result["counts"]["psm"]["held_stopped"] > 0
    assert result["fake"]["stats"]["command_hold"] >= 1 and result["fake"]["stats"]["command_state_command"] >= 3


def test_a_real_run_on_a_dead_stream_exits_non_zero_and_ends_with_a_hold(tmp_path):
    config = RealConfig(
        scenario=crtk_scenario(), psm_grasp=PsmGraspOptions(gauze_count=1, attempts=1, max_steps=40), fsync=False
    )
    paused = []

    def kill_stream(record):  # the stream dies mid-attempt (SIGSTOP: the fake neither sends nor answers)
        if record["step"] == 2 and not paused:
            fake.process.send_signal(signal.SIGSTOP)
            paused.append(record["step"])

    run = RealRun(config, "psm-reach-grasp", tmp_path, prompt=lambda message: "", on_step=kill_stream)
    fake = start_fake(config.scenario, "psm", run.ports["psm"])
    try:
        summary = run.run()
    finally:
        fake.process.send_signal(signal.SIGCONT)
        fake = fake.stop()
    assert summary["status"] == "stale" and EXIT_CODES["stale"] != 0, summary
    assert "stale" in summary["message"] and "ready ticks stale" in summary["message"]
    records = read_run_log(tmp_path / "log.jsonl")
    assert any(r["event"] == "stale" for r in records)
    last_commands = [r["command"] for r in records if r["event"] == "command"][-3:]
    assert last_commands[-1] == "hold", last_commands
    assert fake["tracking_faults"] == 0


def test_a_completed_run_ends_with_a_hold_and_counts_a_grasp_only_if_the_jaw_closed(tmp_path):
    # A jaw that cannot move (the station caps its steps at 1e-5 rad a tick): no grasp can succeed.
    scenario = crtk_scenario()
    scenario.driver.psm.max_step = [*default_max_step("PSM")[:6], 1e-5]
    config = RealConfig(
        scenario=scenario, psm_grasp=PsmGraspOptions(gauze_count=1, attempts=1, max_steps=60), fsync=False
    )
    run = RealRun(config, "psm-reach-grasp", tmp_path, prompt=lambda message: "")
    fake = start_fake(config.scenario, "psm", run.ports["psm"])
    try:
        summary = run.run()
    finally:
        fake_summary = fake.stop()
    records = read_run_log(tmp_path / "log.jsonl")
    (attempt,) = [r for r in records if r["event"] == "attempt"]
    assert attempt["grasp_triggered"] and not attempt["jaw_closed"], attempt
    assert attempt["success"] is False and summary["success_rate"] == 0.0
    assert summary["status"] == "completed"
    commands = [r["command"] for r in records if r["event"] == "command"]
    assert commands[-1] == "hold" and fake_summary["stats"]["command_hold"] >= 1
