"""`hold_other_inputs` keeps every arm it holds where the run found it, through that arm's safety filter:
in simulation from a start away from home, and on a (fake) dVRK whose ECM was moved off home before the run."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.compose import MeasuredPositionHold, add_psm_cartesian_control, hold_other_inputs
from dvrk_drake import kinematics
from dvrk_drake.hardware_station import start_hardware
from dvrk_drake.scenario import DvrkScenario
from dvrk_drake.station import fault_monitor, make_station
from tests.dvrk_drake.fake_rig import crtk_scenario, start_fake

ECM_AWAY = np.asarray(kinematics.ECM_HOME, float) + np.array([0.12, -0.08, 0.01, 0.2])
PUSH = np.array([0.002, 0.0, -0.001])


def feeds_of(diagram) -> dict:
    """{(system, input port): feeding system} of a diagram's internal connections."""
    return {
        (system.get_name(), system.get_input_port(index).get_name()): source.get_name()
        for (system, index), (source, _) in diagram.connection_map().items()
    }


def pushed_psm_with_holds(station):
    """A diagram builder with `station`, its PSM pushed at a constant increment and every other input held;
    returns (builder, the holds by input name)."""
    builder = DiagramBuilder()
    builder.AddSystem(station)
    control = add_psm_cartesian_control(builder, station)
    push = builder.AddSystem(ConstantVectorSource(PUSH))
    builder.Connect(push.get_output_port(), control.increment_input)
    return builder, hold_other_inputs(builder, station)


def test_the_ecm_and_the_jaw_are_held_where_they_start_and_the_ecm_through_its_filter():
    station = make_station(DvrkScenario(ecm_initial=ECM_AWAY.tolist(), jaw_initial=0.3))
    builder, holds = pushed_psm_with_holds(station)
    assert set(holds) == {"psm_jaw_command", "ecm_position_command", "scene_target_position"}
    diagram = builder.Build()
    feeds = feeds_of(diagram)
    assert feeds[("ecm_safety", "position_command")] == "hold_ecm_position_command"
    assert feeds[(station.get_name(), "ecm_position_command")] == "ecm_safety"
    assert feeds[(station.get_name(), "psm_jaw_command")] == "hold_psm_jaw_command"
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    psm, jaw, ecm = station.measured_joints(simulator.get_context())
    np.testing.assert_array_equal(ecm, ECM_AWAY)  # not driven towards home
    assert jaw == pytest.approx(0.3, abs=1e-12)
    assert np.abs(psm - kinematics.PSM_HOME).max() > 1e-3, "the PSM moved meanwhile"


def test_a_hold_outputs_nan_until_its_first_finite_measurement_then_keeps_it():
    builder = DiagramBuilder()
    hold = builder.AddSystem(MeasuredPositionHold(2, 0.1, 0.001))
    builder.ExportInput(hold.get_input_port(), "measured")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    measured = diagram.get_input_port(0)
    measured.FixValue(context, [np.nan, 1.0])
    simulator.Initialize()
    simulator.AdvanceTo(0.25)
    assert np.isnan(hold.get_output_port().Eval(hold.GetMyContextFromRoot(context))).all()
    measured.FixValue(context, [0.5, 1.0])
    simulator.AdvanceTo(0.35)
    measured.FixValue(context, [9.0, 9.0])
    simulator.AdvanceTo(0.65)
    np.testing.assert_array_equal(hold.get_output_port().Eval(hold.GetMyContextFromRoot(context)), [0.5, 1.0])
    context.SetTimeStateAndParametersFrom(diagram.CreateDefaultContext())  # a reset: held afresh
    simulator.Initialize()
    np.testing.assert_array_equal(hold.get_output_port().Eval(hold.GetMyContextFromRoot(context)), [9.0, 9.0])


@pytest.mark.realtime
def test_on_a_dvrk_an_ecm_left_off_home_stays_there_while_the_psm_moves():
    rig = crtk_scenario(ecm=True)
    station = make_station(rig)
    builder, _ = pushed_psm_with_holds(station)
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    simulator.set_monitor(fault_monitor(station))
    fakes = [start_fake(rig, label, station.arms[label].transport.port) for label in ("psm", "ecm")]
    try:
        start_hardware(station)
        assert station.arms["ecm"].move_jp(ECM_AWAY).wait(timeout=20.0), "the fake ECM did not reach its pose"
        simulator.Initialize()
        simulator.AdvanceTo(1.5)
        context = simulator.get_context()
        psm, _, ecm = station.measured_joints(context)
        np.testing.assert_allclose(ecm, ECM_AWAY, atol=1e-3)  # a preset hold would drive it towards ECM_HOME
        assert np.abs(psm - kinematics.PSM_HOME).max() > 1e-3, "the PSM did not move"
        assert station.interventions_in(context)["ecm"].get("sent", 0) > 0, "the ECM's hold was never sent"
    finally:
        [fake.stop() for fake in fakes]
        station.close()
