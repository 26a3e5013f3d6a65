"""The hardware station: contract ports, configuration, start-up, and a closed loop through the
safety filter against the fake dVRK in a separate process, under each injected fault."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dvrk_drake import kinematics
from dvrk_drake.hardware_station import start_hardware
from dvrk_drake.safety import SafetyConfig, SafetyFilter
from dvrk_drake.scenario import VideoSource, default_max_step, load_scenario
from dvrk_drake.station import make_station
from tests.dvrk_drake.fake_rig import (
    CONTRACT_INPUTS,
    CONTRACT_OUTPUTS,
    AggressiveGoal,
    crtk_scenario,
    fix_unused_inputs,
    pinned_client,
    start_fake,
    station_ports,
)

pytestmark = pytest.mark.realtime  # against a fake dVRK on the wall clock


def test_ports_are_exactly_the_contract_and_the_simulated_stations():
    station = make_station(crtk_scenario(ecm=True))
    try:
        assert station_ports(station) == (CONTRACT_INPUTS, CONTRACT_OUTPUTS)
        for arm in station.arms.values():
            assert arm.transport.bind_address == "127.0.0.1"
    finally:
        station.close()
    assert station_ports(make_station()) == (CONTRACT_INPUTS, CONTRACT_OUTPUTS)


def test_a_configured_camera_adds_camera_rgb(tmp_path):
    import cv2

    video = str(tmp_path / "scope.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(3):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    from dvrk_drake.camera import CameraConfig

    scenario = crtk_scenario(camera=CameraConfig(enabled=True, width=64, height=48), video=VideoSource(source=video))
    station = make_station(scenario)
    try:
        inputs, outputs = station_ports(station)
        assert inputs == CONTRACT_INPUTS and set(outputs) == set(CONTRACT_OUTPUTS) | {"camera_rgb"}
        context = station.CreateDefaultContext()
        image = station.GetOutputPort("camera_rgb").Eval(context)
        assert (image.width(), image.height()) == (64, 48)
    finally:
        station.close()


def test_config_loads_from_yaml_and_rejects_bad_fields(tmp_path):
    path = tmp_path / "hardware.yaml"
    path.write_text(
        "driver: !CrtkDriver\n  psm: {name: PSM2, port: 48055, streamer_address: '127.0.0.1:48065'}\n"
        "  ecm: {enabled: false}\n  servo_period: 0.005\n"
    )
    scenario = load_scenario(path)
    driver = scenario.driver
    assert (driver.psm.name, driver.psm.port, driver.ecm.enabled, driver.servo_period) == ("PSM2", 48055, False, 0.005)
    assert driver.bind_address == "127.0.0.1" and driver.ecm.port == 48053
    with pytest.raises(ValueError, match=r"hardware\.yaml: unknown field 'driver\.psm\.nmae'"):
        path.write_text("driver: !CrtkDriver {psm: {nmae: PSM1}}")
        load_scenario(path)
    with pytest.raises(ValueError, match=r"driver\.psm\.name"):
        load_scenario(data="driver: !CrtkDriver {psm: {name: ECM}}")
    with pytest.raises(ValueError, match=r"timing\.measurement_timeout"):
        load_scenario(data="driver: !CrtkDriver {}\ntiming: {measurement_timeout: 0.001}")
    with pytest.raises(ValueError, match=r"driver\.ecm\.streamer_address: required"):
        load_scenario(data="driver: !CrtkDriver {psm: {streamer_address: '127.0.0.1:48061'}}")
    rosbridge = load_scenario(data="driver: !CrtkDriver {transport: rosbridge}")  # the bridge routes by topic
    assert rosbridge.driver.psm.streamer_address == ""


def test_start_up_times_out_with_a_clear_error_when_no_dvrk_streams():
    station = make_station(crtk_scenario(connect_timeout=0.2))
    try:
        peer = station.driver.psm.streamer_address
        with pytest.raises(TimeoutError, match=rf"PSM1 \(client port 127\.0\.0\.1:\d+, peer {peer}\): no data"):
            start_hardware(station)
        builder = DiagramBuilder()
        builder.AddSystem(station)
        fix_unused_inputs(builder, station)
        simulator = Simulator(builder.Build())
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()  # nothing measured yet: the station holds, and waits connect_timeout
        with pytest.raises(
            RuntimeError, match=rf"PSM1 \(client port 127\.0\.0\.1:\d+, peer {peer}\): no valid measurement"
        ):
            simulator.AdvanceTo(1.0)
        assert 0.2 <= simulator.get_context().get_time() < 1.0
        counts = station.interventions_in(simulator.get_context())["psm"]
        assert counts["held_awaiting_measurement"] > 0 and "sent" not in counts
    finally:
        station.close()


def _closed_loop(extra_args, duration=0.6):
    scenario = crtk_scenario()
    arm = pinned_client(scenario)
    sent, used = [], {}
    send, latest = arm.transport.send, arm.transport.latest

    def recording_latest(name):  # the station reads one measurement a tick and bases its command on it
        sample = latest(name)
        if name == "measured_js" and sample is not None and sample.timestamp > 0.0:
            used["q"] = sample.value.position.copy()
        return sample

    def recording_send(command, payload):  # what actually leaves the client
        if command == "servo_jp":
            sent.append((np.array(payload["Goal"]), used["q"]))
        send(command, payload)

    arm.transport.latest = recording_latest
    arm.transport.send = recording_send
    fake = start_fake(scenario, "psm", arm.transport.port, extra_args)
    station = make_station(scenario, arms={"psm": arm})
    try:
        start_hardware(station)
        builder = DiagramBuilder()
        builder.AddSystem(station)
        safety = builder.AddSystem(SafetyFilter(SafetyConfig(arm="psm", control_period=0.01)))
        goal = builder.AddSystem(AggressiveGoal())
        builder.Connect(goal.get_output_port(), safety.GetInputPort("position_command"))
        builder.Connect(station.GetOutputPort("psm_position_measured"), safety.GetInputPort("position_measured"))
        builder.Connect(station.GetOutputPort("measurement_time"), safety.GetInputPort("measurement_time"))
        builder.Connect(station.GetOutputPort("arm_fault"), safety.GetInputPort("arm_fault"))
        builder.Connect(safety.GetOutputPort("position_safe"), station.GetInputPort("psm_position_command"))
        fix_unused_inputs(builder, station, skip=("psm_position_command",))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        simulator.AdvanceTo(duration)
        context = simulator.get_context()
        station_context = station.GetMyContextFromRoot(context)
        result = {
            "measured": station.GetOutputPort("psm_position_measured").Eval(station_context).copy(),
            "age": context.get_time() - station.GetOutputPort("measurement_time").Eval(station_context)[0],
            "fault": station.GetOutputPort("arm_fault").Eval(station_context)[0],
            "safety": safety.intervention_counts(context),
            "station": station.interventions_in(context)["psm"],
            "client": arm.transport.counters(),
            "sent": sent,
        }
    finally:
        station.close()
        result_fake = fake.stop()
    result["fake"] = result_fake
    return result


def _assert_commands_safe(result):
    lower, upper = kinematics.PSM_LIMITS
    cap = default_max_step("PSM")[:6]
    assert result["sent"], "the station sent nothing"
    for goal, measured in result["sent"]:
        assert np.all(goal >= lower) and np.all(goal <= upper)
        assert np.all(np.abs(goal - measured) <= cap + 1e-12)
        assert goal[2] >= kinematics.PSM_INSERTION_MIN - 1e-12
    assert result["fake"]["tracking_faults"] == 0, result["fake"]["fault_reasons"]
    jump = np.array(result["fake"]["max_servo_jump"])
    assert np.all(jump < 0.5 * np.array([0.5, 0.5, 0.05, 0.38, 0.38, 0.38])), jump


def test_closed_loop_tracks_through_the_safety_filter():
    result = _closed_loop([])
    _assert_commands_safe(result)
    assert result["fault"] == 0.0 and result["fake"]["state"] == "ENABLED"
    # A wrong clock mapping shows as a negative or a huge age; the margin above the 1 kHz stream's period
    # is for scheduling on a loaded 2-core machine (0.11 s seen once while the suite ran).
    assert 0.0 <= result["age"] < 0.3, "fresh data maps to a recent measurement_time"
    assert result["safety"]["joint_step"] > 0, "the goal is aggressive enough that the filter limits it"
    assert result["measured"][2] > kinematics.PSM_HOME[2] + 0.01, "insertion moved toward the 0.2 m goal"
    assert result["client"]["rejected_total"] == 0


@pytest.mark.parametrize(
    "fault, args, reject_reason",
    [
        ("drop", ["--drop", 0.3], None),
        ("delay", ["--delay", 0.03, "--delay-probability", 0.5], "out_of_order"),
        ("duplicate", ["--duplicate", 0.3], "duplicate"),
        ("reorder", ["--reorder", 0.3], "out_of_order"),
        ("malformed", ["--malformed", 0.2], "malformed"),
    ],
)
def test_injected_stream_faults_never_make_the_client_unsafe(fault, args, reject_reason):
    result = _closed_loop(args + ["--seed", 3])
    _assert_commands_safe(result)
    assert result["fake"]["state"] == "ENABLED"
    if reject_reason:
        assert result["client"]["rejected"].get(reject_reason, 0) > 0, result["client"]
    if fault == "drop":
        assert result["fake"]["stats"]["injected_drop"] > 0


def test_forced_fault_stops_the_command_stream():
    result = _closed_loop(["--fault-after", 0.4], duration=0.8)
    assert result["fake"]["state"] == "FAULT" and result["fake"]["tracking_faults"] == 0
    assert result["fault"] == 1.0
    assert result["safety"]["fault"] > 0 and result["station"]["held_not_ready"] > 0
    _assert_commands_safe(result)


def test_reset_helpers_move_the_real_arm_and_reload_the_context():
    from pydrake.geometry import Meshcat

    scenario = crtk_scenario()
    arm = pinned_client(scenario)
    fake = start_fake(scenario, "psm", arm.transport.port)
    station = make_station(scenario, meshcat=Meshcat(port=0), arms={"psm": arm})
    try:
        assert station.X_W_psm_rcm.translation().shape == (3,) and station.camera_model.width == 640
        start_hardware(station)
        builder = DiagramBuilder()
        builder.AddSystem(station)
        fix_unused_inputs(builder, station)
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.Initialize()
        target = np.array([0.1, -0.05, 0.13, 0.2, 0.1, 0.0])
        station.set_arm_positions(simulator.get_mutable_context(), psm_q=target, jaw=0.4, timeout=3.0)
        station_context = station.GetMyContextFromRoot(simulator.get_context())
        np.testing.assert_allclose(
            station.GetOutputPort("psm_position_measured").Eval(station_context), target, atol=1e-12
        )
        assert station.GetOutputPort("psm_jaw_measured").Eval(station_context)[0] == pytest.approx(0.4)
        assert np.all(np.isnan(station.GetOutputPort("ecm_position_measured").Eval(station_context)))
        # The Meshcat copy of the plant shows the measured joints.
        mapper = station.GetSubsystemByName("measured_to_plant_positions")
        positions = mapper.get_output_port().Eval(mapper.GetMyContextFromRoot(simulator.get_context()))
        M, b = station.dvrk.command_to_positions()
        np.testing.assert_allclose(positions, M @ np.concatenate([target, [0.4], kinematics.ECM_HOME]) + b, atol=1e-9)
        with pytest.raises(ValueError, match="ECM is not enabled"):
            station.set_arm_positions(simulator.get_mutable_context(), ecm_q=kinematics.ECM_HOME)
        with pytest.raises(ValueError, match="psm_q"):
            station.set_arm_positions(simulator.get_mutable_context(), psm_q=[0, 0, 0.5, 0, 0, 0])
    finally:
        station.close()
        summary = fake.stop()
    assert summary["tracking_faults"] == 0


def test_timing_and_the_tool_coupling_have_one_source():
    from diagrams.tasks import EcmTrackConfig, PsmReachConfig
    from dvrk_drake.hardware import fake_dvrk
    from dvrk_drake.scenario import DvrkScenario
    from dvrk_drake.timing import ControlTiming

    timing = ControlTiming()
    timeouts = {
        SafetyConfig().measurement_timeout,
        PsmReachConfig().measurement_timeout,
        EcmTrackConfig().measurement_timeout,
        timing.measurement_timeout,
    }
    assert timeouts == {0.1}, "one staleness limit for the safety filter, the tasks and the hardware station"
    reach = PsmReachConfig()
    assert (reach.control_period, reach.ik_tick_offset, reach.filter_tick_offset) == (
        timing.control_period,
        timing.ik_tick_offset,
        timing.filter_tick_offset,
    )
    assert DvrkScenario().timing == timing
    coupling = np.asarray(kinematics.PSM_TOOL_COUPLING)
    assert coupling.shape == (4, 4) and np.max(np.abs(coupling)) == pytest.approx(1.5632)
    np.testing.assert_allclose(fake_dvrk._PSM_JOINT_TO_ACTUATOR @ coupling, np.eye(4), atol=1e-12)
    wrist = default_max_step("PSM")[3]
    assert wrist == pytest.approx(0.2 * min(kinematics.PSM_MODEL.pid_tracking_error_tolerance[3:]) / 1.5632)


def _holding_home(station) -> Simulator:
    """A real-time Simulator of `station` alone, the PSM commanded to stay at home, every other input fixed."""
    builder = DiagramBuilder()
    builder.AddSystem(station)
    fix_unused_inputs(builder, station, skip=("psm_position_command",))
    hold = builder.AddSystem(ConstantVectorSource(np.asarray(kinematics.PSM_HOME, float)))
    builder.Connect(hold.get_output_port(), station.GetInputPort("psm_position_command"))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    return simulator


STATION_METHODS = (
    "measured_joints",
    "X_W_psm_jaw_tip",
    "X_W_ecm_tip",
    "set_arm_positions",
    "set_scene_poses",
    "interventions_in",
    "stop_reason",
    "close",
)
STATION_ATTRIBUTES = ("scenario", "X_W_psm_rcm", "X_W_ecm_rcm", "camera_model", "meshcat", "visualizer")


def test_both_stations_answer_the_same_methods_and_the_same_tool_pose():
    """At the same joints (home) the simulated and the hardware station give the same jaw tip and measured_cp."""
    scenario = crtk_scenario()
    arm = pinned_client(scenario)
    fake = start_fake(scenario, "psm", arm.transport.port)
    hardware = make_station(scenario, arms={"psm": arm})
    simulated = make_station()
    try:
        for station in (hardware, simulated):
            missing = [name for name in STATION_METHODS if not callable(getattr(station, name, None))]
            missing += [name for name in STATION_ATTRIBUTES if not hasattr(station, name)]
            assert not missing, (type(station).__name__, missing)
        start_hardware(hardware)
        poses = {}
        for name, station in (("hardware", hardware), ("simulated", simulated)):
            simulator = _holding_home(station)
            simulator.AdvanceTo(0.1)
            context = simulator.get_context()
            own = station.GetMyContextFromRoot(context)
            psm, _, _ = station.measured_joints(context)
            np.testing.assert_allclose(psm, kinematics.PSM_HOME, atol=1e-9)
            world = station.GetOutputPort("psm_measured_cp").Eval(own)
            local = station.GetOutputPort("psm_local_measured_cp").Eval(own)
            np.testing.assert_allclose(local.GetAsMatrix4(), kinematics.psm_forward(psm), atol=1e-12)
            np.testing.assert_allclose(world.GetAsMatrix4(), (station.X_W_psm_rcm @ local).GetAsMatrix4(), atol=1e-12)
            poses[name] = (world.GetAsMatrix4(), station.X_W_psm_jaw_tip(context).GetAsMatrix4())
            assert station.stop_reason(context) == ""
        for a, b in zip(poses["hardware"], poses["simulated"]):
            np.testing.assert_allclose(a, b, atol=1e-9)
        assert simulated.interventions_in(None) == {}
    finally:
        hardware.close()
        simulated.close()
        fake.stop()


def test_the_tool_pose_is_nan_before_the_first_measurement():
    station = make_station(crtk_scenario(connect_timeout=0.5))
    try:
        context = station.CreateDefaultContext()
        for name in ("psm_measured_cp", "psm_local_measured_cp"):
            assert np.all(np.isnan(station.GetOutputPort(name).Eval(context).translation()))
        assert np.all(np.isnan(station.measured_joints(context)[0]))
    finally:
        station.close()


def test_the_fault_monitor_stops_the_simulator_when_the_arm_faults():
    from dvrk_drake.station import fault_monitor

    scenario = crtk_scenario()
    arm = pinned_client(scenario)
    fake = start_fake(scenario, "psm", arm.transport.port, ["--fault-after", 0.3])
    station = make_station(scenario, arms={"psm": arm})
    try:
        start_hardware(station)
        simulator = _holding_home(station)
        simulator.set_monitor(fault_monitor(station))
        with pytest.raises(RuntimeError, match="arm fault: an arm is not ENABLED and homed"):
            simulator.AdvanceTo(3.0)
        assert simulator.get_context().get_time() < 2.0
        assert station.interventions_in(simulator.get_context())["psm"]["held_not_ready"] >= 1
    finally:
        station.close()
        summary = fake.stop()
    assert summary["state"] == "FAULT" and summary["tracking_faults"] == 0


def test_measurement_ages_use_the_transports_clock_mapping_so_one_far_stamp_cannot_shift_them():
    import numpy as np

    from dvrk_drake.hardware.transport import Sample
    from dvrk_drake.hardware_station import _host_time

    book = np.full(8, np.nan)
    honest = Sample(value=None, timestamp=100.0, received_at=5.0, sequence=1, host_time=4.99)
    far = Sample(value=None, timestamp=1e6, received_at=5.1, sequence=2, host_time=0.0)  # not mapped
    assert _host_time(book, honest) == 4.99 and np.isnan(book[0])  # the mapping, the fallback untouched
    assert _host_time(book, far) == pytest.approx(5.1)  # unmapped: the local minimum-delay estimate
