"""SafetyFilter in a small Drake diagram: a kinematic arm that follows the filter's output."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from dvrk_drake import kinematics as kin
from dvrk_drake.safety import INTERVENTION_KINDS, SafetyConfig, SafetyFilter

PERIOD = 0.01
PSM_HOME = np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
ECM_HOME = np.array([0.0, 0.0, 0.12, 0.0])


class KinematicArm(LeafSystem):
    """Measured joints follow the command exactly at each tick and carry the tick's time stamp.

    `freeze` > 0.5 stops the measurement stream (the stamp then ages), like a dead link.
    """

    def __init__(self, q0, period):
        super().__init__()
        n = len(q0)
        self._n = n
        self.command_port = self.DeclareVectorInputPort("position_command", n)
        self.freeze_port = self.DeclareVectorInputPort("freeze", 1)
        self._index = self.DeclareDiscreteState(BasicVector(np.concatenate([q0, [0.0]])))
        ticket = {self.discrete_state_ticket(self._index)}
        self.DeclareVectorOutputPort("position_measured", n, self._measured, prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("measurement_time", 1, self._stamp, prerequisites_of_calc=ticket)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._tick)

    def _measured(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._index).get_value()[: self._n])

    def _stamp(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._index).get_value()[self._n :])

    def _tick(self, context, discrete_state):
        if self.freeze_port.Eval(context)[0] > 0.5:
            return
        command = self.command_port.Eval(context)
        discrete_state.get_mutable_vector(self._index).SetFromVector(np.concatenate([command, [context.get_time()]]))


class Rig:
    """Diagram: command (exported) -> SafetyFilter -> KinematicArm -> measurement back to the filter."""

    def __init__(self, config=SafetyConfig(), q0=PSM_HOME):
        builder = DiagramBuilder()
        self.filter = builder.AddSystem(SafetyFilter(config))
        self.arm = builder.AddSystem(KinematicArm(np.asarray(q0, float), config.control_period))
        builder.Connect(self.filter.GetOutputPort("position_safe"), self.arm.command_port)
        builder.Connect(self.arm.GetOutputPort("position_measured"), self.filter.GetInputPort("position_measured"))
        builder.Connect(self.arm.GetOutputPort("measurement_time"), self.filter.GetInputPort("measurement_time"))
        builder.ExportInput(self.filter.GetInputPort("position_command"), "command")
        builder.ExportInput(self.filter.GetInputPort("arm_fault"), "fault")
        builder.ExportInput(self.arm.freeze_port, "freeze")
        self.diagram = builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.config = config
        self.set(command=q0, fault=0.0, freeze=0.0)
        self.simulator.Initialize()

    def set(self, command=None, fault=None, freeze=None):
        for name, value in (("command", command), ("fault", fault), ("freeze", freeze)):
            if value is not None:
                self.diagram.GetInputPort(name).FixValue(self.context, np.atleast_1d(np.asarray(value, float)))

    def safe(self):
        return self.filter.GetOutputPort("position_safe").Eval(self.filter.GetMyContextFromRoot(self.context)).copy()

    def run(self, ticks):
        """Advance `ticks` control periods; returns the safe output after each (ticks, n)."""
        outputs = []
        period = self.config.control_period
        for _ in range(ticks):
            # Absolute tick times, so float drift never lets an extra event through.
            self.simulator.AdvanceTo((round(self.context.get_time() / period) + 1) * period)
            outputs.append(self.safe())
        return np.array(outputs)

    def counts(self):
        return self.filter.intervention_counts(self.context)

    def log(self):
        return self.filter.intervention_log(self.context)


def test_ports_and_initial_output_is_the_measurement():
    q0 = np.array([0.1, -0.2, 0.15, 0.3, -0.4, 0.5])
    rig = Rig(q0=q0)
    assert [rig.filter.get_input_port(i).get_name() for i in range(4)] == [
        "position_command",
        "position_measured",
        "measurement_time",
        "arm_fault",
    ]
    np.testing.assert_array_equal(rig.safe(), q0)
    assert rig.filter.is_initialized(rig.context)
    # A fresh filter context is NaN, never an arbitrary default position.
    assert np.all(np.isnan(rig.filter.get_output_port(0).Eval(rig.filter.CreateDefaultContext())))
    rig.run(5)
    np.testing.assert_allclose(rig.safe(), q0)
    assert sum(rig.counts().values()) == 0 and rig.log() == []


def test_nan_command_holds_and_is_counted():
    rig = Rig()
    target = PSM_HOME + [0.005, 0.0, 0.0, 0.0, 0.0, 0.0]
    rig.set(command=target)
    rig.run(3)
    before = rig.safe()
    np.testing.assert_allclose(before, target)
    for bad in ([np.nan, 0, 0.12, 0, 0, 0], [0, 0, np.inf, 0, 0, 0]):
        rig.set(command=bad)
        outputs = rig.run(4)
        np.testing.assert_array_equal(outputs, np.tile(before, (4, 1)))
    assert rig.counts()["invalid_command"] == 8
    assert {entry.kind for entry in rig.log()} == {"invalid_command"}


def test_stale_measurement_holds_and_reports():
    config = SafetyConfig(measurement_timeout=0.035)
    rig = Rig(config)
    rig.set(freeze=1.0)
    rig.set(command=PSM_HOME + [0.0, 0.0, 0.01, 0.0, 0.0, 0.0])
    outputs = rig.run(10)
    assert rig.counts()["stale_measurement"] >= 5
    stale = [entry for entry in rig.log() if entry.kind == "stale_measurement"]
    assert stale and "age" in stale[0].detail
    first_stale_time = stale[0].time
    assert first_stale_time - 0.0 > config.measurement_timeout  # the stream froze at t = 0
    # Held: no change after staleness set in.
    held = outputs[-6:]
    np.testing.assert_array_equal(held, np.tile(held[0], (6, 1)))
    rig.set(freeze=0.0)
    rig.run(10)
    assert rig.safe()[2] > held[0][2]  # moves again once the stream is back


def test_fault_holds_then_resynchronises_to_measurement():
    rig = Rig()
    rig.set(command=PSM_HOME + [0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    rig.run(2)
    rig.set(fault=1.0)
    held = rig.safe()
    outputs = rig.run(5)
    np.testing.assert_array_equal(outputs, np.tile(held, (5, 1)))
    assert rig.counts()["fault"] == 5
    rig.set(fault=0.0)
    rig.run(1)
    assert rig.counts()["resync_after_fault"] == 1
    rig.run(20)
    assert rig.safe()[2] == pytest.approx(0.14)


def test_joint_limits_clipped_and_counted():
    rig = Rig(SafetyConfig(cartesian_speed_max=None, workspace_low=None, workspace_high=None))
    command = PSM_HOME.copy()
    command[0] = 3.0  # yaw limit 1.588
    command[4] = -2.0  # wrist pitch limit -1.39626
    rig.set(command=command)
    outputs = rig.run(150)
    lower, upper = kin.PSM_LIMITS
    assert np.all(outputs >= lower) and np.all(outputs <= upper)
    assert outputs[-1][0] == pytest.approx(upper[0]) and outputs[-1][4] == pytest.approx(lower[4])
    assert rig.counts()["joint_limit"] == 150
    detail = rig.log()[0].detail
    assert "yaw 3 -> 1.588" in detail and "wrist_pitch -2 -> -1.39626" in detail


def test_step_caps_respected_and_a_jump_never_passes_through():
    config = SafetyConfig()
    rig = Rig(config)
    target = np.array([0.8, -0.6, 0.2, 2.5, 1.0, -1.0])
    rig.set(command=target)
    outputs = rig.run(120)
    path = np.vstack([PSM_HOME, outputs])
    steps = np.abs(np.diff(path, axis=0))
    assert np.all(steps <= config.joint_step_max() + 1e-12)
    cartesian = np.linalg.norm(np.diff(kin.psm_forward(path)[:, :3, 3], axis=0), axis=-1)
    assert cartesian.max() <= config.cartesian_speed_max * config.control_period + 1e-12
    assert rig.counts()["joint_step"] > 0 and rig.counts()["cartesian_step"] > 0
    # Rate-limited all the way: it got closer every tick and is not there after the first tick.
    distance = np.linalg.norm(outputs - target, axis=-1)
    assert distance[0] > 1.0 and np.all(np.diff(distance) <= 1e-12)
    rig.run(600)
    np.testing.assert_allclose(rig.safe(), target, atol=1e-12)


def test_psm_insertion_floor():
    rig = Rig(SafetyConfig(workspace_low=None, workspace_high=None))
    rig.set(command=PSM_HOME * [1, 1, 0.25, 1, 1, 1])  # insertion 0.03 m < 0.0606 m
    outputs = rig.run(100)
    assert outputs[:, 2].min() >= kin.PSM_INSERTION_MIN - 1e-15
    assert outputs[-1, 2] == pytest.approx(kin.PSM_INSERTION_MIN)
    assert rig.counts()["insertion_floor"] == 100
    # Starting shallower than the floor (dVRK): never shallower than now, deeper allowed.
    shallow = PSM_HOME * [1, 1, 0.4, 1, 1, 1]  # 0.048 m
    rig = Rig(SafetyConfig(workspace_low=None, workspace_high=None), q0=shallow)
    rig.set(command=shallow * [1, 1, 0.5, 1, 1, 1])
    np.testing.assert_allclose(rig.run(10)[:, 2], 0.048)
    rig.set(command=shallow * [1, 1, 1.1, 1, 1, 1])
    assert rig.run(10)[-1, 2] == pytest.approx(0.0528)


def test_workspace_box_hold_and_project():
    box = dict(workspace_low=(-0.02, -0.02, -0.2), workspace_high=(0.02, 0.02, -0.05))
    rig = Rig(SafetyConfig(**box))
    command = PSM_HOME.copy()
    command[0] = 0.4  # control point x ~ 0.044 m, outside the 20 mm box
    rig.set(command=command)
    outputs = rig.run(80)
    x = kin.psm_forward(outputs)[:, 0, 3]
    # Moves toward the goal, then holds at the last step that stays inside the box.
    assert 0.02 - 1e-3 < x.max() <= 0.02
    assert rig.counts()["workspace"] > 0
    np.testing.assert_array_equal(outputs[-1], outputs[-2])
    # Leaving the goal outside: moves back in freely.
    rig.set(command=PSM_HOME)
    rig.run(80)
    np.testing.assert_allclose(rig.safe(), PSM_HOME, atol=1e-12)
    rig = Rig(SafetyConfig(workspace_mode="project", **box))
    rig.set(command=command)
    outputs = rig.run(80)
    p = kin.psm_forward(outputs)[:, :3, 3]
    assert p[:, 0].max() <= 0.02 + 1e-9 and p[-1, 0] == pytest.approx(0.02, abs=1e-6)
    assert any("projected" in entry.detail for entry in rig.log())


def test_before_any_valid_measurement_outputs_the_measurement():
    # A stream that is frozen from the start and carries stamp 0: at t > timeout it is stale.
    config = SafetyConfig(measurement_timeout=0.02)
    rig = Rig(config)
    rig.set(freeze=1.0)
    rig.simulator.AdvanceTo(0.05)
    # Reset the filter state as a fresh context would have it, then tick with a stale stream.
    filter_context = rig.filter.GetMyContextFromRoot(rig.context)
    rig.filter.SetDefaultContext(filter_context)
    assert not rig.filter.is_initialized(rig.context)
    rig.set(command=PSM_HOME + 0.1)
    outputs = rig.run(3)
    np.testing.assert_array_equal(outputs, np.tile(PSM_HOME, (3, 1)))
    assert rig.counts()["no_valid_measurement"] == 3 and not rig.filter.is_initialized(rig.context)
    rig.set(freeze=0.0)
    rig.run(2)
    assert rig.filter.is_initialized(rig.context)


def test_state_lives_in_the_context():
    rig = Rig()
    rig.set(command=[np.nan] * 6)
    rig.run(3)
    assert rig.counts()["invalid_command"] == 3
    clone = rig.context.Clone()
    rig.run(2)
    assert rig.counts()["invalid_command"] == 5
    assert rig.filter.intervention_counts(clone)["invalid_command"] == 3
    assert len(rig.filter.intervention_log(clone)) == 3 and len(rig.log()) == 5
    # Reset as the environments do: default context, then Initialize.
    rig.diagram.SetDefaultContext(rig.context)
    rig.context.SetTime(0.0)
    rig.simulator.Initialize()
    assert sum(rig.counts().values()) == 0 and rig.log() == []
    np.testing.assert_array_equal(rig.safe(), PSM_HOME)


def test_log_capacity_keeps_the_newest():
    rig = Rig(SafetyConfig(log_capacity=4))
    rig.set(command=[np.nan] * 6)
    rig.run(10)
    log = rig.log()
    assert len(log) == 4 and rig.counts()["invalid_command"] == 10
    assert [entry.time for entry in log] == pytest.approx([0.06, 0.07, 0.08, 0.09])


def test_ecm_filter():
    rig = Rig(SafetyConfig(arm="ecm", workspace_low=None, workspace_high=None), q0=ECM_HOME)
    assert rig.filter.get_output_port(0).size() == 4
    rig.set(command=[2.0, 0.0, 0.01, 0.0])  # yaw beyond 1.5708, insertion below 0.040
    outputs = rig.run(400)
    assert outputs[:, 2].min() >= 0.040 - 1e-15 and outputs[-1, 0] == pytest.approx(1.5708)
    counts = rig.counts()
    assert counts["joint_limit"] == 400 and counts["insertion_floor"] == 400


def test_set_initial_output_and_config_errors():
    rig = Rig()
    rig.filter.set_initial_output(rig.context, PSM_HOME + 0.01)
    np.testing.assert_allclose(rig.safe(), PSM_HOME + 0.01)
    with pytest.raises(ValueError, match="6 finite"):
        rig.filter.set_initial_output(rig.context, np.zeros(4))
    for bad in (
        dict(arm="mtm"),
        dict(control_period=0.0),
        dict(measurement_timeout=np.nan),
        dict(joint_velocity_max=(1.0,) * 4),
        dict(cartesian_speed_max=-1.0),
        dict(workspace_low=None),
        dict(workspace_low=(0, 0, 0), workspace_high=(0, 1, 1)),
        dict(workspace_mode="clip"),
        dict(log_capacity=0),
    ):
        with pytest.raises(ValueError, match="SafetyConfig"):
            dataclasses.replace(SafetyConfig(), **bad)
    with pytest.raises(ValueError, match="SafetyConfig"):
        SafetyFilter(config={"arm": "psm"})
    assert set(rig.counts()) == set(INTERVENTION_KINDS)


def test_measurement_exactly_timeout_old_is_not_stale_despite_float_rounding():
    config = SafetyConfig(measurement_timeout=0.03)
    rig = Rig(config)
    rig.run(3)
    rig.set(freeze=1.0)
    rig.run(1)
    stamp = float(rig.arm.GetOutputPort("measurement_time").Eval(rig.arm.GetMyContextFromRoot(rig.context))[0])
    assert stamp == 0.02
    edge_tick = 5 * PERIOD  # the tick at which the frozen measurement is exactly one timeout old
    assert edge_tick - stamp > config.measurement_timeout  # ... and float subtraction says a hair more
    rig.run(4)
    stale = [entry for entry in rig.log() if entry.kind == "stale_measurement"]
    assert stale and stale[0].time == pytest.approx(edge_tick + PERIOD)


def test_tick_offset_delays_the_filter_within_the_period():
    config = SafetyConfig(tick_offset=0.004)
    rig = Rig(config)
    target = PSM_HOME + [0.005, 0.0, 0.0, 0.0, 0.0, 0.0]
    rig.set(command=target)
    rig.simulator.AdvanceTo(0.002)
    np.testing.assert_array_equal(rig.safe(), PSM_HOME)  # no tick at 0: the first is at 0.004
    rig.simulator.AdvanceTo(0.006)
    np.testing.assert_allclose(rig.safe(), target)
    for bad in (-0.001, config.control_period, np.nan):
        with pytest.raises(ValueError, match="SafetyConfig.tick_offset"):
            dataclasses.replace(config, tick_offset=bad)


@pytest.mark.parametrize("arm", ["psm", "ecm"])
@pytest.mark.parametrize("box", [None, "hold", "project"])
def test_a_held_command_gives_what_every_rule_gives_it(arm, box, monkeypatch):
    """The shortcut for a command equal to the last safe output (a hold) returns the full rules' output and
    events, bit for bit, inside and outside the joint limits and the workspace box."""
    extra = {}
    if box is not None:
        extra = dict(workspace_low=(-0.02, -0.02, -0.2), workspace_high=(0.02, 0.02, -0.05), workspace_mode=box)
    safety = SafetyFilter(SafetyConfig(arm=arm, **extra))
    model = kin.PSM_LIMITS if arm == "psm" else kin.ECM_LIMITS
    lower, upper = (np.asarray(bound, float) for bound in model)
    rng = np.random.default_rng(4)
    home = np.asarray(kin.PSM_HOME if arm == "psm" else kin.ECM_HOME, float)
    cases = [home, np.where(home == 0.0, -0.0, home), lower, upper, upper + 0.01, lower - 0.01]
    cases += [lower + rng.uniform(0, 1, lower.shape) * (upper - lower) for _ in range(20)]
    full = SafetyFilter(safety.config)
    monkeypatch.setattr(full, "_is_held_safely", lambda last, previous: False)
    for last in cases:
        shortcut_events, full_events = [], []
        held = safety._filter_command(last.copy(), last.copy(), shortcut_events)
        expected = full._filter_command(last.copy(), last.copy(), full_events)
        assert held.tobytes() == np.asarray(expected, float).tobytes(), (last, held, expected)
        assert shortcut_events == full_events
