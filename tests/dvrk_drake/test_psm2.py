"""The second PSM (PSM2): the plant with it, the simulated station's PSM2 ports and per-arm safety filters, the
scenario's PSM2 fields, and a hardware station with PSM1, PSM2 and ECM against fake dVRKs on loopback."""

from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.compose import add_psm_cartesian_control, add_psm_safety_filter, hold_other_inputs
from dvrk_drake import kinematics
from dvrk_drake.hardware_station import start_hardware
from dvrk_drake.plant import PlantConfig, Psm2MountConfig, build_plant
from dvrk_drake.scenario import (
    ArmConnection,
    CrtkDriver,
    DvrkScenario,
    Psm2Connection,
    SimulatedDriver,
    load_scenario,
)
from dvrk_drake.station import make_station
from tests.dvrk_drake.fake_rig import (
    CONTRACT_INPUTS,
    CONTRACT_OUTPUTS,
    PSM2_INPUTS,
    PSM2_OUTPUTS,
    crtk_scenario,
    pinned_client,
    start_fake,
    station_ports,
)

RIG_EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "rig.example.yaml"
# World-frame jaw-tip increment per control period for the arm that moves (m).
PUSH = np.array([0.002, 0.0, 0.0])
# PSM2's start in the simulated tests: not the home pose, so a hold at the start is not a hold at home.
PSM2_START = [-0.1, 0.05, 0.13, 0.2, -0.1, 0.1]


def two_psm_scenario(mode: str = "kinematic") -> DvrkScenario:
    return DvrkScenario(
        driver=SimulatedDriver(mode=mode), plant=PlantConfig(psm2_mount=Psm2MountConfig()), psm2_initial=PSM2_START
    )


# ----------------------------------------------------------------------------------------------
# plant


def test_the_psm2_mount_is_surrols_bimanual_place():
    # docs/sources.md: SurRoL's PSM2 base at (0.05, -0.24, 0.8524) m turned -70 deg about z, its RCM 0.4864 m
    # along the base's y axis, the same rule that puts PSM1 at the default mount.
    yaw = np.radians(-70.0)
    rcm = np.array([0.05, -0.24, 0.8524]) + 0.4864 * np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    mount = Psm2MountConfig()
    np.testing.assert_allclose(mount.xyz, rcm, atol=1e-4)
    assert mount.rpy_deg == [0.0, 0.0, -70.0]
    psm1 = PlantConfig().psm_mount  # PSM2 is PSM1 mirrored in the xz plane
    np.testing.assert_allclose(mount.xyz, np.array(psm1.xyz) * [1, -1, 1])
    assert PlantConfig().psm2_mount is None  # a single-arm plant unless asked


def test_a_plant_with_psm2_builds_its_rcm_at_the_mount_and_its_fk_is_the_analytic_kinematics():
    mount = Psm2MountConfig(xyz=[0.52, -0.08, 0.86], rpy_deg=[5.0, -3.0, -72.0])
    dvrk = build_plant(PlantConfig(psm2_mount=mount), SceneGraph())
    plant = dvrk.plant
    assert dvrk.arms == ("psm", "ecm", "psm2") and plant.GetModelInstanceName(dvrk.psm2) == "psm2"
    context = plant.CreateDefaultContext()
    rcm = plant.GetFrameByName("psm_rcm", dvrk.psm2)
    X_W_rcm = RigidTransform(RollPitchYaw(np.radians(mount.rpy_deg)), mount.xyz)
    np.testing.assert_allclose(dvrk.X_W_psm2_rcm.GetAsMatrix4(), X_W_rcm.GetAsMatrix4(), atol=1e-12)
    np.testing.assert_allclose(
        plant.CalcRelativeTransform(context, plant.world_frame(), rcm).GetAsMatrix4(),
        X_W_rcm.GetAsMatrix4(),
        atol=1e-12,
    )
    tool, jaw_tip = (plant.GetFrameByName(name, dvrk.psm2) for name in ("psm_tool_tip_link", "psm_jaw_tip_link"))
    psm1_tool = plant.GetFrameByName("psm_tool_tip_link", dvrk.psm)
    psm1_before = plant.CalcRelativeTransform(context, plant.world_frame(), psm1_tool).GetAsMatrix4()
    rng = np.random.default_rng(11)
    for q in [np.array([0.1, -0.2, 0.15, 0.3, -0.4, 0.5])] + [rng.uniform(*kinematics.PSM_LIMITS) for _ in range(4)]:
        dvrk.set_positions(context, psm2_q=q, psm2_jaw=0.3)
        np.testing.assert_allclose(
            plant.CalcRelativeTransform(context, rcm, tool).GetAsMatrix4(), kinematics.psm_forward(q), atol=1e-9
        )
        np.testing.assert_allclose(
            plant.CalcRelativeTransform(context, rcm, jaw_tip).GetAsMatrix4(), kinematics.psm_jaw_tip(q), atol=1e-9
        )
        # PSM2's joints are its own: PSM1 has not moved.
        np.testing.assert_allclose(
            plant.CalcRelativeTransform(context, plant.world_frame(), psm1_tool).GetAsMatrix4(), psm1_before
        )
    assert dvrk.joint("psm2", "jaw_1").GetOnePosition(context) == pytest.approx(0.15)  # its mimic followers too


def test_psm2_leaves_the_single_arm_plant_as_it_was():
    single = build_plant(PlantConfig(), SceneGraph())
    double = build_plant(PlantConfig(psm2_mount=Psm2MountConfig()), SceneGraph())
    M1, _ = single.command_to_positions()
    M2, _ = double.command_to_positions()
    n = single.plant.num_positions()
    assert M1.shape == (n, 11) and M2.shape == (n + double.plant.num_positions(double.psm2), 18)
    # PSM1 and the ECM keep their positions and command columns; PSM2's are appended after them.
    np.testing.assert_array_equal(M2[:n, :11], M1)
    assert not M2[:n, 11:].any() and not M2[n:, :11].any()
    with pytest.raises(ValueError, match=r"arm 'psm2'.*psm2_mount"):
        single.joint("psm2", "yaw")
    with pytest.raises(ValueError, match=r"PlantConfig\.psm2_mount\.xyz"):
        build_plant(PlantConfig(psm2_mount=Psm2MountConfig(xyz=[0.5, 0.0, 9.0])))


# ----------------------------------------------------------------------------------------------
# simulated station


def _run_two_psms(scenario, moving: str, duration: float = 1.0):
    """`moving` under its own Cartesian control (PUSH per step), the other PSM commanded NaN through its own
    safety filter; returns (station, context, the moving arm's jaw tip before and after, both filters)."""
    station = make_station(scenario)
    other = "psm2" if moving == "psm" else "psm"
    builder = DiagramBuilder()
    builder.AddSystem(station)
    control = add_psm_cartesian_control(builder, station, arm=moving)
    push = builder.AddSystem(ConstantVectorSource(PUSH))
    builder.Connect(push.get_output_port(), control.increment_input)
    held = add_psm_safety_filter(builder, station, arm=other)
    nan = builder.AddSystem(ConstantVectorSource(np.full(6, np.nan)))
    builder.Connect(nan.get_output_port(), held.GetInputPort("position_command"))
    hold_other_inputs(builder, station)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    context = simulator.get_mutable_context()
    tip = station.X_W_psm_jaw_tip if moving == "psm" else station.X_W_psm2_jaw_tip
    before = tip(context).translation()
    simulator.AdvanceTo(duration)
    return station, context, before, tip(context).translation(), control.safety, held


@pytest.mark.parametrize("mode", ["kinematic", "multibody"])
@pytest.mark.parametrize("moving", ["psm", "psm2"])
def test_each_psm_moves_under_its_own_command_and_the_other_holds_a_nan_command(mode, moving):
    scenario = two_psm_scenario(mode)
    station, context, before, after, moving_filter, held_filter = _run_two_psms(scenario, moving)
    assert station_ports(station) == (CONTRACT_INPUTS | PSM2_INPUTS, CONTRACT_OUTPUTS | PSM2_OUTPUTS)
    other = "psm2" if moving == "psm" else "psm"
    assert (moving_filter.get_name(), held_filter.get_name()) == (f"{moving}_safety", f"{other}_safety")
    steps = round(1.0 / scenario.timing.control_period)
    # The moving arm's jaw tip went PUSH per step (the first step's increment included), nowhere else.
    np.testing.assert_allclose(after - before, steps * PUSH, atol=1e-9 if mode == "kinematic" else 1e-5)
    psm1, _, _ = station.measured_joints(context)
    psm2, _ = station.psm2_measured_joints(context)
    start = {"psm": np.array(scenario.psm_initial), "psm2": np.array(PSM2_START)}
    held_q = psm2 if moving == "psm" else psm1
    np.testing.assert_allclose(held_q, start[other], atol=1e-12 if mode == "kinematic" else 1e-6)
    # Each filter judged its own arm's command: only the NaN one was refused.
    assert held_filter.intervention_counts(context).get("invalid_command", 0) >= steps
    assert moving_filter.intervention_counts(context).get("invalid_command", 0) == 0
    world = station.GetOutputPort("psm2_measured_cp").Eval(station.GetMyContextFromRoot(context))
    np.testing.assert_allclose(
        world.GetAsMatrix4(), (station.X_W_psm2_rcm @ RigidTransform(kinematics.psm_forward(psm2))).GetAsMatrix4()
    )


def test_hold_other_inputs_holds_psm2_at_its_start_through_its_own_filter():
    station = make_station(two_psm_scenario())
    builder = DiagramBuilder()
    builder.AddSystem(station)
    control = add_psm_cartesian_control(builder, station)
    push = builder.AddSystem(ConstantVectorSource(PUSH))
    builder.Connect(push.get_output_port(), control.increment_input)
    sources = hold_other_inputs(builder, station)
    assert {"psm2_position_command", "psm2_jaw_command"} <= set(sources)
    diagram = builder.Build()
    # The hold reaches PSM2 through psm2_safety only: hold -> filter -> station.
    feeds = {
        (system.get_name(), system.get_input_port(index).get_name()): source.get_name()
        for (system, index), (source, _) in diagram.connection_map().items()
    }
    assert feeds[("psm2_safety", "position_command")] == "hold_psm2_position_command"
    assert feeds[(station.get_name(), "psm2_position_command")] == "psm2_safety"
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.5)
    context = simulator.get_context()
    psm2, jaw = station.psm2_measured_joints(context)
    np.testing.assert_allclose(psm2, PSM2_START, atol=1e-12)
    assert jaw == 0.0
    psm1, _, _ = station.measured_joints(context)
    assert np.abs(psm1 - kinematics.PSM_HOME).max() > 1e-3, "PSM1 moved meanwhile"


def test_a_single_arm_station_has_no_psm2_and_says_so():
    station = make_station()
    assert station_ports(station) == (CONTRACT_INPUTS, CONTRACT_OUTPUTS) and not station.has_psm2
    assert station.X_W_psm2_rcm is None
    builder = DiagramBuilder()
    builder.AddSystem(station)
    with pytest.raises(ValueError, match=r"arm: 'psm2', but the station has no PSM2.*plant\.psm2_mount"):
        add_psm_cartesian_control(builder, station, arm="psm2")
    with pytest.raises(ValueError, match=r"arm: expected one of \('psm', 'psm2'\), got 'ecm'"):
        add_psm_safety_filter(builder, station, arm="ecm")
    assert set(hold_other_inputs(builder, station)) == {
        "psm_position_command",
        "psm_jaw_command",
        "ecm_position_command",
        "scene_target_position",
    }
    context = station.CreateDefaultContext()
    with pytest.raises(ValueError, match="no PSM2"):
        station.set_arm_positions(context, psm2_q=kinematics.PSM_HOME)
    with pytest.raises(ValueError, match="no PSM2"):
        station.psm2_measured_joints(context)
    two = make_station(two_psm_scenario())
    with pytest.raises(ValueError, match="psm2_q"):
        two.set_arm_positions(two.CreateDefaultContext(), psm2_q=[0, 0, 0.5, 0, 0, 0])


def test_a_single_arm_task_runs_unchanged_on_a_two_psm_rig_with_psm2_held():
    from diagrams.real import make_task_on_hardware
    from diagrams.real.rig import on_rig
    from diagrams.tasks.config import PsmReachConfig

    rig = two_psm_scenario()
    assert on_rig(DvrkScenario(), rig).plant.psm2_mount == rig.plant.psm2_mount  # the rig's PSM2 comes along
    assert on_rig(rig, DvrkScenario()).plant.psm2_mount == rig.plant.psm2_mount  # a rig without one keeps the task's
    task = make_task_on_hardware("psm-reach", PsmReachConfig(), rig)
    assert task.station.has_psm2
    observation, info = task.reset(np.random.default_rng(0))
    bound = task.config.step_bound
    for _ in range(5):  # a scripted reach: straight at the goal
        signals = task.step(np.clip(-observation, -bound, bound))
        observation = task.observation(signals)
    assert task.info_from(signals)["distance"] < info["distance"] - 0.01
    psm2, _ = task.station.psm2_measured_joints(task.context)
    np.testing.assert_allclose(psm2, kinematics.PSM_HOME, atol=1e-12)  # the task's psm2_initial: its default, home


# ----------------------------------------------------------------------------------------------
# scenario

TWO_PSM_RIG = """
driver: !CrtkDriver
  psm: {name: PSM1, port: 48051, streamer_address: "127.0.0.1:48061"}
  ecm: {name: ECM, port: 48053, streamer_address: "127.0.0.1:48063"}
  psm2: {streamer_address: "127.0.0.1:48062", max_step: [0.001, 0.001, 0.0001, 0.002, 0.002, 0.002, 0.002]}
plant:
  psm2_mount: {xyz: [0.5, -0.08, 0.85]}
psm2_initial: [0.1, 0.0, 0.12, 0.0, 0.0, 0.0]
psm2_jaw_initial: 0.2
"""


def test_the_scenario_yaml_with_psm2_loads_as_written_with_psm2s_defaults():
    scenario = load_scenario(data=TWO_PSM_RIG)
    expected = DvrkScenario(
        driver=CrtkDriver(
            psm=ArmConnection(name="PSM1", port=48051, streamer_address="127.0.0.1:48061"),
            ecm=ArmConnection(name="ECM", port=48053, streamer_address="127.0.0.1:48063"),
            psm2=Psm2Connection(
                streamer_address="127.0.0.1:48062", max_step=[0.001, 0.001, 0.0001, 0.002, 0.002, 0.002, 0.002]
            ),
        ),
        plant=PlantConfig(psm2_mount=Psm2MountConfig(xyz=[0.5, -0.08, 0.85])),
        psm2_initial=[0.1, 0.0, 0.12, 0.0, 0.0, 0.0],
        psm2_jaw_initial=0.2,
    )
    assert scenario == expected
    assert (scenario.driver.psm2.name, scenario.driver.psm2.port) == ("PSM2", 48052)  # PSM2's own defaults
    assert scenario.plant.psm2_mount.rpy_deg == [0.0, 0.0, -70.0]
    assert list(scenario.driver.enabled_arms()) == ["psm", "ecm", "psm2"]
    # Without the driver block, the simulated station of the same PSM2 fields.
    simulated = make_station(load_scenario(data="plant:" + TWO_PSM_RIG.split("plant:", 1)[1]))
    context = simulated.CreateDefaultContext()
    np.testing.assert_allclose(simulated.X_W_psm2_rcm.translation(), [0.5, -0.08, 0.85])
    psm2, jaw = simulated.psm2_measured_joints(context)
    np.testing.assert_allclose(psm2, [0.1, 0.0, 0.12, 0.0, 0.0, 0.0])
    assert jaw == pytest.approx(0.2)


def test_the_rig_examples_commented_psm2_block_is_a_valid_two_psm_rig():
    text = RIG_EXAMPLE.read_text()
    assert "# psm2:" in text and "# psm2_mount:" in text
    single = load_scenario(RIG_EXAMPLE)
    assert single.driver.psm2 is None and single.plant.psm2_mount is None
    double = load_scenario(data=text.replace("  # psm2:", "  psm2:").replace("  # psm2_mount:", "  psm2_mount:"))
    assert double.driver.psm2.name == "PSM2" and double.driver.psm2.port == 48052
    assert double.plant.psm2_mount == Psm2MountConfig()


RIG = "driver: !CrtkDriver {{psm: {{{psm}}}, ecm: {{{ecm}}}, psm2: {{{psm2}}}}}\nplant: {{psm2_mount: {{}}}}"


@pytest.mark.parametrize(
    "psm, ecm, psm2, message",
    [
        (
            "streamer_address: '127.0.0.1:1'",
            "enabled: false",
            "port: 48051, streamer_address: '127.0.0.1:2'",
            r"driver\.psm\.port and driver\.psm2\.port: each arm needs its own client port, both are 48051",
        ),
        (
            "streamer_address: '127.0.0.1:1'",
            "port: 48052, streamer_address: '127.0.0.1:2'",
            "streamer_address: '127.0.0.1:3'",
            r"driver\.ecm\.port and driver\.psm2\.port: each arm needs its own client port, both are 48052",
        ),
        (
            "streamer_address: '127.0.0.1:1'",
            "streamer_address: '127.0.0.1:2'",
            "streamer_address: '127.0.0.1:2'",
            r"driver\.ecm\.streamer_address and driver\.psm2\.streamer_address: each arm has its own streamer",
        ),
        (
            "streamer_address: '127.0.0.1:1'",
            "streamer_address: '127.0.0.1:2'",
            "name: PSM1, streamer_address: '127.0.0.1:3'",
            r"driver\.psm\.name and driver\.psm2\.name: each PSM needs its own dVRK name",
        ),
        (
            "streamer_address: '127.0.0.1:1'",
            "streamer_address: '127.0.0.1:2'",
            "name: ECM, streamer_address: '127.0.0.1:3'",
            r"driver\.psm2\.name must be a PSM arm name, got 'ECM'",
        ),
        (
            "streamer_address: '127.0.0.1:1'",
            "streamer_address: '127.0.0.1:2'",
            "",
            r"driver\.psm2\.streamer_address: required",
        ),
    ],
)
def test_two_arms_on_one_port_or_streamer_and_other_bad_psm2_fields_are_refused(psm, ecm, psm2, message):
    with pytest.raises(ValueError, match=message):
        load_scenario(data=RIG.format(psm=psm, ecm=ecm, psm2=psm2))


def test_a_psm2_needs_both_its_mount_and_its_connection():
    connection = "psm2: {streamer_address: '127.0.0.1:3'}"
    arms = "psm: {streamer_address: '127.0.0.1:1'}, ecm: {streamer_address: '127.0.0.1:2'}"
    with pytest.raises(ValueError, match=r"plant\.psm2_mount and driver\.psm2: .*psm2_mount None and driver\.psm2 set"):
        load_scenario(data=f"driver: !CrtkDriver {{{arms}, {connection}}}")
    with pytest.raises(ValueError, match=r"plant\.psm2_mount and driver\.psm2: .*psm2_mount set and driver\.psm2 None"):
        load_scenario(data=f"driver: !CrtkDriver {{{arms}}}\nplant: {{psm2_mount: {{}}}}")
    with pytest.raises(ValueError, match=r"psm2_initial: .* outside the joint limits"):
        load_scenario(data="plant: {psm2_mount: {}}\npsm2_initial: [0, 0, 0.5, 0, 0, 0]")
    with pytest.raises(ValueError, match=r"unknown field 'driver\.psm2\.prot'"):
        load_scenario(data=f"driver: !CrtkDriver {{{arms}, psm2: {{prot: 1}}}}")


# ----------------------------------------------------------------------------------------------
# hardware station against fake dVRKs (real UDP on loopback, the wall clock)


@pytest.mark.realtime
def test_a_hardware_station_with_psm1_psm2_and_ecm_moves_psm2_through_its_own_ik_and_filter():
    scenario = crtk_scenario(ecm=True, psm2=True)
    clients = {label: pinned_client(scenario, label) for label in ("psm", "ecm", "psm2")}
    assert clients["psm2"].name == "PSM2"
    # 50 Hz: three fakes at 100 Hz (some 2400 datagrams/s) outran the station's receive path on a loaded
    # 2-core machine, and the real-time loop fell minutes behind.
    fakes = {label: start_fake(scenario, label, client.transport.port, rate=50.0) for label, client in clients.items()}
    station = make_station(scenario, arms=clients)
    try:
        assert station_ports(station) == (CONTRACT_INPUTS | PSM2_INPUTS, CONTRACT_OUTPUTS | PSM2_OUTPUTS)
        start_hardware(station)
        builder = DiagramBuilder()
        builder.AddSystem(station)
        control = add_psm_cartesian_control(builder, station, arm="psm2")
        push = builder.AddSystem(ConstantVectorSource(PUSH))
        builder.Connect(push.get_output_port(), control.increment_input)
        psm1 = add_psm_safety_filter(builder, station)  # PSM1 told to stay at home, through its own filter
        home = builder.AddSystem(ConstantVectorSource(np.asarray(kinematics.PSM_HOME, float)))
        builder.Connect(home.get_output_port(), psm1.GetInputPort("position_command"))
        hold_other_inputs(builder, station)
        simulator = Simulator(builder.Build())
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        context = simulator.get_mutable_context()
        before = station.X_W_psm2_jaw_tip(context).translation()
        simulator.AdvanceTo(1.0)
        moved = station.X_W_psm2_jaw_tip(context).translation() - before
        # Ten control steps of PUSH; a loaded machine may lose a step or two to staleness.
        assert 0.01 < moved[0] < 0.025 and np.abs(moved[1:]).max() < 0.003, moved
        psm, _, ecm = station.measured_joints(context)
        np.testing.assert_allclose(psm, kinematics.PSM_HOME, atol=1e-9)
        np.testing.assert_allclose(ecm, kinematics.ECM_HOME, atol=1e-9)
        counts = station.interventions_in(context)
        assert counts["psm2"]["sent"] > 0 and station.stop_reason(context) == ""
        # The reset helper moves PSM2 (and its jaw) and reloads the context.
        target = np.array([0.1, -0.05, 0.13, 0.2, 0.1, 0.0])
        station.set_arm_positions(context, psm2_q=target, psm2_jaw=0.3, timeout=3.0)
        psm2, jaw = station.psm2_measured_joints(context)
        np.testing.assert_allclose(psm2, target, atol=1e-12)
        assert jaw == pytest.approx(0.3)
        with pytest.raises(ValueError, match="psm2_jaw"):
            station.set_arm_positions(context, psm2_jaw=2.0)
    finally:
        station.close()
        summaries = {label: fake.stop() for label, fake in fakes.items()}
    assert summaries["psm2"]["arm"] == "PSM2"
    assert {label: s["tracking_faults"] for label, s in summaries.items()} == {"psm": 0, "ecm": 0, "psm2": 0}
    assert {s["state"] for s in summaries.values()} == {"ENABLED"}


@pytest.mark.realtime
def test_the_hardware_station_holds_psm2_on_a_nan_command_while_psm1_moves():
    scenario = crtk_scenario(psm2=True)  # PSM1 and PSM2, no ECM
    clients = {label: pinned_client(scenario, label) for label in ("psm", "psm2")}
    fakes = {label: start_fake(scenario, label, client.transport.port) for label, client in clients.items()}
    station = make_station(scenario, arms=clients)
    try:
        start_hardware(station)
        builder = DiagramBuilder()
        builder.AddSystem(station)
        psm1 = add_psm_safety_filter(builder, station)
        goal = builder.AddSystem(ConstantVectorSource(np.asarray(kinematics.PSM_HOME, float) + [0.05, 0, 0, 0, 0, 0]))
        builder.Connect(goal.get_output_port(), psm1.GetInputPort("position_command"))
        # Straight to the station: its own check (not the filter's) is what holds PSM2 here.
        nan = builder.AddSystem(ConstantVectorSource(np.full(6, np.nan)))
        builder.Connect(nan.get_output_port(), station.GetInputPort("psm2_position_command"))
        hold_other_inputs(builder, station)
        simulator = Simulator(builder.Build())
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        simulator.AdvanceTo(0.5)
        context = simulator.get_context()
        counts = station.interventions_in(context)
        assert counts["psm2"]["held_nonfinite"] > 0 and "sent" not in counts["psm2"], counts
        assert counts["psm"]["sent"] > 0, counts
        psm, _, _ = station.measured_joints(context)
        psm2, _ = station.psm2_measured_joints(context)
        assert psm[0] > kinematics.PSM_HOME[0] + 0.01, "PSM1 moved toward its goal"
        np.testing.assert_allclose(psm2, kinematics.PSM_HOME, atol=1e-9)
    finally:
        station.close()
        summaries = {label: fake.stop() for label, fake in fakes.items()}
    assert "command_servo_jp" not in summaries["psm2"]["stats"], summaries["psm2"]["stats"]
    assert summaries["psm"]["stats"].get("command_servo_jp", 0) > 0
