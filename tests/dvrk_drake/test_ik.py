"""PsmCartesianIK on Pinocchio's model of the generated URDF, closed around the real station."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dvrk_drake import kinematics
from dvrk_drake.ik import (
    STATUS_AWAITING_MEASUREMENT,
    STATUS_BAD_INPUT,
    STATUS_NOT_REACHED,
    STATUS_REACHED,
    STATUS_STEP_CAPPED,
    TRUSTED_REACH_ERROR,
    IkConfig,
    PsmCartesianIK,
    PsmPinocchioModel,
)
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver
from dvrk_drake.station import make_station

START = np.array([0.1, -0.2, 0.12, 0.3, -0.4, 0.5])


def test_pinocchio_control_point_equals_analytic_fk():
    model = PsmPinocchioModel()
    rng = np.random.default_rng(11)
    for _ in range(50):
        q = rng.uniform(*kinematics.PSM_LIMITS)
        np.testing.assert_allclose(model.control_point(q), kinematics.psm_forward(q), atol=1e-9)
        np.testing.assert_allclose(model.pose(q).homogeneous, kinematics.psm_jaw_tip(q), atol=1e-9)
        J = model.jacobian(q)
        J_analytic = kinematics.psm_jacobian(q)  # control point, rows [v; omega]
        np.testing.assert_allclose(J[3:], J_analytic[3:], atol=1e-9)  # angular part is point-independent


def test_jacobian_columns_as_fancy_indexing_gives_them():
    """Same numbers and memory layout as J[:, v_index]: the layout picks the BLAS path of the DLS products."""
    import pinocchio as pin

    model = PsmPinocchioModel()
    rng = np.random.default_rng(12)
    for _ in range(20):
        q = rng.uniform(*kinematics.PSM_LIMITS)
        full = pin.computeFrameJacobian(
            model.model, model.data, model._full(q), model.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        expected = full[:, model.v_index]
        for J in (model.jacobian(q), model.pose_and_jacobian(q)[2]):
            assert J.tobytes(order="A") == expected.tobytes(order="A")
            assert J.strides == expected.strides and not np.shares_memory(J, full)


class Loop:
    """Station + IK, increments fixed on an exported port."""

    def __init__(self, mode="kinematic", q0=START, ik_config=None):
        builder = DiagramBuilder()
        self.station = builder.AddSystem(make_station(DvrkScenario(driver=SimulatedDriver(mode=mode))))
        self.ik = builder.AddSystem(PsmCartesianIK(ik_config or IkConfig(), X_W_rcm=self.station.X_W_psm_rcm))
        builder.Connect(
            self.ik.GetOutputPort("psm_position_command"), self.station.GetInputPort("psm_position_command")
        )
        builder.Connect(
            self.station.GetOutputPort("psm_position_measured"), self.ik.GetInputPort("psm_position_measured")
        )
        builder.ExportInput(self.ik.GetInputPort("cartesian_increment"), "increment")
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        station_context = self.station.GetMyMutableContextFromRoot(self.context)
        self.station.GetInputPort("psm_jaw_command").FixValue(station_context, [0.0])
        self.station.GetInputPort("ecm_position_command").FixValue(station_context, kinematics.ECM_HOME)
        self.station.GetInputPort("scene_target_position").FixValue(station_context, [0.55, 0, 0.69])
        self.station.set_arm_positions(self.context, psm_q=q0)
        self.increment([0, 0, 0])
        self.simulator.Initialize()

    def increment(self, value):
        self.diagram.GetInputPort("increment").FixValue(self.context, np.asarray(value, float))

    def step(self, value=None, periods=1):
        if value is not None:
            self.increment(value)
        self.simulator.AdvanceTo(self.context.get_time() + 0.1 * periods)

    def measured(self):
        return self.station.GetOutputPort("psm_position_measured").Eval(self.station.GetMyContextFromRoot(self.context))

    def status(self):
        return self.ik.GetOutputPort("ik_status").Eval(self.ik.GetMyContextFromRoot(self.context))[0]

    def tip_world(self):
        """Jaw tip in world from the Drake plant's frames at the measured joints."""
        plant = self.station.plant
        plant_context = self.station.plant_context(self.context)
        frame = plant.GetFrameByName("psm_jaw_tip_link", self.station.dvrk.psm)
        return plant.CalcRelativeTransform(plant_context, plant.world_frame(), frame)

    def shaft_miss(self):
        plant = self.station.plant
        plant_context = self.station.plant_context(self.context)
        rcm = plant.GetFrameByName("psm_rcm", self.station.dvrk.psm)
        a, b = (
            plant.CalcRelativeTransform(
                plant_context, rcm, plant.GetFrameByName(name, self.station.dvrk.psm)
            ).translation()
            for name in ("psm_insertion_link", "psm_roll_link")
        )
        return np.linalg.norm(np.cross(b - a, a)) / np.linalg.norm(b - a)


@pytest.mark.parametrize("mode", ["kinematic", "multibody"])
def test_one_millimetre_increment_moves_the_tip_one_millimetre(mode):
    loop = Loop(mode)
    directions = [[1, 0, 0], [0, 1, 0], [0, 0, -1], [0.6, -0.8, 0]] if mode == "kinematic" else [[1, 0, 0], [0, 0, -1]]
    for direction in directions:
        command = 0.001 * np.asarray(direction, float)
        before = loop.tip_world().translation()
        loop.step(command)
        moved = loop.tip_world().translation() - before
        assert np.linalg.norm(moved - command) < 5e-5, (direction, moved)
        assert loop.status() == STATUS_REACHED
        loop.step([0, 0, 0])


def test_rcm_and_orientation_hold_under_ik():
    loop = Loop("kinematic")
    R0 = loop.tip_world().rotation().matrix()
    rng = np.random.default_rng(5)
    for _ in range(40):
        loop.step(rng.uniform(-0.004, 0.004, 3))
        assert loop.shaft_miss() < 1e-6
        assert np.abs(loop.tip_world().rotation().matrix() - R0).max() < 1e-6


def test_rcm_rule_stops_retraction_without_a_jump():
    loop = Loop("kinematic", q0=np.array([0.0, 0.0, 0.07, 0.0, 0.0, 0.0]))
    X_W_rcm = loop.station.X_W_psm_rcm
    out_of_body = X_W_rcm.rotation().matrix() @ np.array([0.0, 0.0, 0.004])  # up the shaft at q = 0
    previous = loop.measured()
    for _ in range(10):
        loop.step(out_of_body)
        q = loop.measured()
        assert q[2] >= kinematics.PSM_INSERTION_MIN - 1e-12
        assert np.abs(q - previous).max() < 0.01
        previous = q
    assert q[2] == pytest.approx(kinematics.PSM_INSERTION_MIN, abs=1e-9)
    assert loop.status() == STATUS_NOT_REACHED
    np.testing.assert_allclose(loop.ik.goal_position(loop.context), loop.tip_world().translation(), atol=1e-9)
    # The goal was pulled back: the first increment down moves the tip at once.
    before = loop.tip_world().translation()
    loop.step(-out_of_body / 4)
    assert np.linalg.norm(loop.tip_world().translation() - before - (-out_of_body / 4)) < 5e-5


def test_large_increment_is_step_capped_and_bad_input_is_ignored():
    loop = Loop("kinematic", ik_config=IkConfig(max_joint_step=[0.01, 0.01, 0.002, 0.05, 0.05, 0.05]))
    q_before = loop.measured()
    loop.step([0.02, 0.0, 0.0])
    q_after = loop.measured()
    assert loop.status() == STATUS_STEP_CAPPED
    assert np.all(np.abs(q_after - q_before) <= np.array([0.01, 0.01, 0.002, 0.05, 0.05, 0.05]) + 1e-12)
    loop.step([np.nan, 0.0, 0.0])
    assert loop.status() == STATUS_BAD_INPUT
    np.testing.assert_array_equal(loop.measured(), q_after)


def test_reset_latches_given_joints_from_the_root_context():
    loop = Loop("kinematic")
    q_new = np.array([-0.1, 0.1, 0.1, 0.0, 0.2, -0.2])
    loop.station.set_arm_positions(loop.context, psm_q=q_new)
    loop.ik.reset(loop.context)  # latches the measured joints
    loop.step([0.0, 0.0, -0.001])
    np.testing.assert_allclose(loop.ik.goal_position(loop.context), loop.tip_world().translation(), atol=1e-9)
    assert np.abs(loop.measured() - q_new).max() < 0.02


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="increment_frame"):
        PsmCartesianIK(IkConfig(increment_frame="camera"))
    with pytest.raises(ValueError, match="X_W_rcm"):
        PsmCartesianIK(IkConfig())
    for bad in (-0.01, 0.1, float("nan")):
        with pytest.raises(ValueError, match="IkConfig.tick_offset"):
            PsmCartesianIK(IkConfig(increment_frame="rcm", tick_offset=bad))
    ik = PsmCartesianIK(IkConfig(increment_frame="rcm"))
    assert ik.GetOutputPort("psm_position_command").size() == 6


def test_closed_form_start_is_taken_without_a_pinocchio_pass_and_matches_the_dls():
    """A closed-form solution within TRUSTED_REACH_ERROR of the goal is taken as Pinocchio's check would take
    it (unchanged, at its first pass), without that pass."""
    loop = Loop("kinematic")
    ik = loop.ik
    calls = []
    original = ik.pin_model.pose_and_jacobian

    def counted(q6):
        calls.append(1)
        return original(q6)

    ik.pin_model.pose_and_jacobian = counted
    rng = np.random.default_rng(8)
    for _ in range(10):
        seed = np.array(loop.measured())
        goal_before = ik.goal_position(loop.context)
        calls.clear()
        loop.step(rng.uniform(-0.004, 0.004, 3))
        assert loop.status() == STATUS_REACHED and not calls  # the closed form needed no Pinocchio pass
        command = np.array(loop.measured())
        p_goal = loop.station.X_W_psm_rcm.inverse() @ ik.goal_position(loop.context)
        R_goal = original(command)[1]
        held_R = ik.GetMyContextFromRoot(loop.context).get_discrete_state(ik._goal_R).get_value().reshape(3, 3)
        start, error = ik.closed_form_with_error(seed, p_goal, held_R)
        assert error <= TRUSTED_REACH_ERROR
        confirmed, position_error, angle_error = ik.solve(seed, p_goal, held_R, start)
        assert confirmed.tobytes() == start.tobytes() and max(position_error, angle_error) < 1e-10
        # Plain DLS from the previous command (no closed-form start) lands on the same joints.
        dls, position_error, _ = ik.solve(seed, p_goal, R_goal)
        np.testing.assert_allclose(dls, command, atol=1e-8)
        assert position_error < 1e-9 and np.linalg.norm(ik.goal_position(loop.context) - goal_before) > 0
    # Out of reach of the closed form within limits (the RCM rule): no start, the DLS handles it.
    assert ik.closed_form(seed, np.array([0.0, 0.0, -0.01]), np.eye(3)) is None


def test_the_ik_starts_from_the_first_valid_measurement_and_commands_nothing_before_it():
    """A hardware station measures NaN until its first datagram: the IK must not latch that, and must not
    hold a goal from the home pose either."""
    ik = PsmCartesianIK(IkConfig(control_period=0.1, tick_offset=0.001), X_W_rcm=RigidTransform())
    simulator = Simulator(ik)
    context = simulator.get_mutable_context()
    ik.GetInputPort("cartesian_increment").FixValue(context, [0.0, 0.0, -0.002])
    measured = ik.GetInputPort("psm_position_measured")
    measured.FixValue(context, np.full(6, np.nan))
    simulator.AdvanceTo(0.25)  # two ticks with nothing measured
    assert np.all(np.isnan(ik.GetOutputPort("psm_position_command").Eval(context)))
    assert ik.GetOutputPort("ik_status").Eval(context)[0] == STATUS_AWAITING_MEASUREMENT
    measured.FixValue(context, START)
    simulator.AdvanceTo(0.35)  # the latching tick: the command is the measurement, no jump
    np.testing.assert_allclose(ik.GetOutputPort("psm_position_command").Eval(context), START, atol=1e-12)
    start_goal = ik.goal_position(context).copy()
    simulator.AdvanceTo(0.45)  # from now on the increments act, from the measured pose
    np.testing.assert_allclose(ik.goal_position(context), start_goal + [0.0, 0.0, -0.002], atol=1e-9)
    assert ik.GetOutputPort("ik_status").Eval(context)[0] == STATUS_REACHED
