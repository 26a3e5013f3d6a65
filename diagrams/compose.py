"""Building blocks for composing dVRK diagrams by hand (the README's example uses them, so do the tasks).

`add_psm_cartesian_control` puts the Pinocchio IK and the safety filter between a Cartesian-increment
input and the station's PSM command (``arm='psm2'``: the second PSM's, with its own IK and filter), ticking
in order within each control period so an increment acts in the same period (`add_psm_safety_filter`: the
filter alone, for joint goals); `add_ecm_joint_increment_control` does the same for increments of some of
the ECM's joints (yaw and pitch by default; measured joints + increment → safety filter → station), and
`add_ecm_cartesian_control` for increments of the ECM's scope tip (closed-form ECM IK → safety filter →
station); `hold_other_inputs` feeds every station input left unconnected with a holding value: each arm
and jaw where it was first validly measured (`MeasuredPositionHold`), each arm through its own safety
filter, the scene target at rest. A hold never drives an arm towards a preset pose: on a dVRK it
keeps the arm where the run found it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain, Saturation

from dvrk_drake import kinematics, smallvec
from dvrk_drake.ik import IkConfig, PsmCartesianIK
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import PSM_LABELS
from dvrk_drake.safety import SafetyConfig, SafetyFilter


@dataclass
class PsmCartesianControl:
    bound: Saturation
    ik: PsmCartesianIK
    safety: SafetyFilter

    @property
    def increment_input(self):
        """Input port: jaw-tip increment per control period (m, world frame), clipped to the step bound."""
        return self.bound.get_input_port()


def add_psm_cartesian_control(builder, station, step_bound: float = 0.004, arm: str = "psm") -> PsmCartesianControl:
    """Bound → PsmCartesianIK → SafetyFilter → station, ticking at the station scenario's timing (control
    period, IK and filter tick offsets, staleness limit) with its ``safety`` caps: on hardware the arms
    stream at their own, faster servo rate, while the controllers keep the scenario's period. The IK and
    the filter start from the first valid measurement (a hardware station measures NaN before it).

    ``arm``: 'psm' (systems action_bound, psm_ik, psm_safety) or 'psm2' (the station's second PSM:
    psm2_action_bound, psm2_ik, psm2_safety, on the psm2_* ports), each PSM with its own IK and safety filter."""
    _check_psm(station, arm, "arm")
    timing, caps = station.scenario.timing, station.scenario.safety
    period = timing.control_period
    bound = builder.AddSystem(Saturation(np.full(3, -step_bound), np.full(3, step_bound)))
    bound.set_name("action_bound" if arm == "psm" else f"{arm}_action_bound")
    ik = builder.AddSystem(
        PsmCartesianIK(
            IkConfig(
                control_period=period,
                tick_offset=timing.ik_tick_offset,
                increment_frame="world",
                point="jaw_tip",
                max_joint_step=list(caps.ik_max_joint_step),
            ),
            X_W_rcm=station.X_W_psm_rcm if arm == "psm" else station.X_W_psm2_rcm,
        )
    )
    ik.set_name(f"{arm}_ik")  # latches the start joints (and so the jaw orientation) at Initialize
    safety = add_psm_safety_filter(builder, station, arm)
    builder.Connect(bound.get_output_port(), ik.GetInputPort("cartesian_increment"))
    builder.Connect(station.GetOutputPort(f"{arm}_position_measured"), ik.GetInputPort("psm_position_measured"))
    builder.Connect(ik.GetOutputPort("psm_position_command"), safety.GetInputPort("position_command"))
    return PsmCartesianControl(bound, ik, safety)


def _check_psm(station, arm: str, field_name: str) -> None:
    if arm not in PSM_LABELS:
        raise ValueError(f"{field_name}: expected one of {PSM_LABELS}, got {arm!r}")
    if arm == "psm2" and not station.has_psm2:
        raise ValueError(f"{field_name}: 'psm2', but the station has no PSM2 (its scenario's plant.psm2_mount is None)")


def add_psm_safety_filter(builder, station, arm: str = "psm") -> SafetyFilter:
    """PSM `arm`'s own safety filter ('<arm>_safety') on `station` (its scenario's timing and PSM caps, ticking
    after the IK), fed the arm's measurement and feeding its command: connect a joint goal (6) to its
    ``position_command``."""
    _check_psm(station, arm, "arm")
    timing, caps = station.scenario.timing, station.scenario.safety
    safety = builder.AddNamedSystem(
        f"{arm}_safety",
        SafetyFilter(
            SafetyConfig(
                arm="psm",  # the kinematic model: PSM2 is the same arm
                control_period=timing.control_period,
                tick_offset=timing.filter_tick_offset,
                measurement_timeout=timing.measurement_timeout,
                joint_velocity_max=tuple(caps.psm_joint_velocity_max) or None,
                cartesian_speed_max=caps.cartesian_speed_max,
                insertion_min=caps.psm_insertion_floor,
            )
        ),
    )
    builder.Connect(station.GetOutputPort(f"{arm}_position_measured"), safety.GetInputPort("position_measured"))
    builder.Connect(station.GetOutputPort("measurement_time"), safety.GetInputPort("measurement_time"))
    builder.Connect(station.GetOutputPort("arm_fault"), safety.GetInputPort("arm_fault"))
    builder.Connect(safety.GetOutputPort("position_safe"), station.GetInputPort(f"{arm}_position_command"))
    return safety


@dataclass
class EcmJointIncrementControl:
    bound: Saturation
    safety: SafetyFilter

    @property
    def increment_input(self):
        """Input port: increments of the controlled joints per control period (rad, m for insertion), clipped
        to the step bound."""
        return self.bound.get_input_port()


def add_ecm_joint_increment_control(builder, station, step_bound: float, joints=(0, 1)) -> EcmJointIncrementControl:
    """Bound → (measured joints + the increments of `joints`, indices in the ECM's joint order (yaw, pitch,
    insertion, roll), the others 0) → SafetyFilter → station, ticking at the station scenario's period and
    IK tick offset (no IK here: the first tick of the period). The sum is direct feedthrough, so at the
    filter's tick the command is this period's."""
    joints = tuple(joints)
    dof = len(kinematics.ECM_JOINTS)
    if not joints or len(set(joints)) != len(joints) or not all(j in range(dof) for j in joints):
        raise ValueError(f"joints: expected distinct ECM joint indices in [0, {dof}), got {joints!r}")
    count = len(joints)
    name = "_".join(kinematics.ECM_JOINTS[j] for j in joints)
    bound = builder.AddNamedSystem("action_bound", Saturation(np.full(count, -step_bound), np.full(count, step_bound)))
    to_joints = builder.AddNamedSystem(f"{name}_increment", MatrixGain(np.eye(dof)[:, list(joints)]))
    add = builder.AddNamedSystem("increment_plus_measured", Adder(2, dof))
    safety = _add_ecm_safety(builder, station)
    builder.Connect(bound.get_output_port(), to_joints.get_input_port())
    builder.Connect(to_joints.get_output_port(), add.get_input_port(0))
    builder.Connect(station.GetOutputPort("ecm_position_measured"), add.get_input_port(1))
    builder.Connect(add.get_output_port(), safety.GetInputPort("position_command"))
    return EcmJointIncrementControl(bound, safety)


def ecm_joints_for_tip(tip, q_reference) -> np.ndarray:
    """ECM joints putting the scope tip at `tip` (m, RCM frame), roll that of `q_reference` (the roll does
    not move a straight scope's tip): kinematics.ecm_inverse of q_reference's pose moved to `tip` and
    realigned along the scope. Raises ValueError where the ECM cannot reach it within its joint limits."""
    q_reference = np.asarray(q_reference, dtype=float)
    X = kinematics.ecm_forward(q_reference)
    X[:3, 3] = np.asarray(tip, dtype=float)
    q = kinematics.ecm_inverse(X, q_current=q_reference, realign=True)
    q[3] = q_reference[3]
    return q


class EcmTipIncrementIK(NoWitnessLeafSystem):
    """Inputs ``tip_increment`` (3, m, ECM RCM frame) and ``ecm_position_measured`` (4); output
    ``ecm_position_command`` (4) = `ecm_joints_for_tip`(measured tip + increment, measured roll). Direct
    feedthrough, so the safety filter downstream reads this period's command at its tick. Where the ECM
    cannot reach the new tip (past a joint limit, above the RCM) or an input is not finite, the command is
    the measured joints: the arm holds."""

    def __init__(self):
        super().__init__()
        self._increment = self.DeclareVectorInputPort("tip_increment", 3)
        self._measured = self.DeclareVectorInputPort("ecm_position_measured", len(kinematics.ECM_JOINTS))
        self.DeclareVectorOutputPort(
            "ecm_position_command",
            len(kinematics.ECM_JOINTS),
            self._calc_command,
            prerequisites_of_calc={self._increment.ticket(), self._measured.ticket()},
        )

    def _calc_command(self, context, output):
        q = np.asarray(self._measured.Eval(context), dtype=float)
        increment = np.asarray(self._increment.Eval(context), dtype=float)
        command = q
        if np.all(np.isfinite(q)) and np.all(np.isfinite(increment)):
            try:
                command = ecm_joints_for_tip(kinematics.ecm_forward(q)[:3, 3] + increment, q)
            except ValueError:  # out of the ECM's reach: hold
                command = q
        output.SetFromVector(command)


@dataclass
class EcmCartesianControl:
    bound: Saturation
    ik: EcmTipIncrementIK
    safety: SafetyFilter

    @property
    def increment_input(self):
        """Input port: scope-tip increment per control period (m, ECM RCM frame), clipped to the step bound."""
        return self.bound.get_input_port()


def add_ecm_cartesian_control(builder, station, step_bound: float) -> EcmCartesianControl:
    """Bound → EcmTipIncrementIK (measured joints) → SafetyFilter → station, the filter ticking at the station
    scenario's period and IK tick offset (the IK is direct feedthrough, so at that tick the command is this
    period's)."""
    bound = builder.AddNamedSystem("action_bound", Saturation(np.full(3, -step_bound), np.full(3, step_bound)))
    ik = builder.AddNamedSystem("ecm_tip_ik", EcmTipIncrementIK())
    safety = _add_ecm_safety(builder, station)
    builder.Connect(bound.get_output_port(), ik.GetInputPort("tip_increment"))
    builder.Connect(station.GetOutputPort("ecm_position_measured"), ik.GetInputPort("ecm_position_measured"))
    builder.Connect(ik.GetOutputPort("ecm_position_command"), safety.GetInputPort("position_command"))
    return EcmCartesianControl(bound, ik, safety)


def _add_ecm_safety(builder, station, tick_offset=None) -> SafetyFilter:
    """The ECM's safety filter on `station` (its scenario's timing and caps), its command input left open;
    it ticks at `tick_offset` (default the IK's tick: the ECM controls here have no IK state)."""
    timing, caps = station.scenario.timing, station.scenario.safety
    safety = builder.AddNamedSystem(
        "ecm_safety",
        SafetyFilter(
            SafetyConfig(
                arm="ecm",
                control_period=timing.control_period,
                tick_offset=timing.ik_tick_offset if tick_offset is None else tick_offset,
                measurement_timeout=timing.measurement_timeout,
                joint_velocity_max=tuple(caps.ecm_joint_velocity_max) or None,
                cartesian_speed_max=caps.cartesian_speed_max,
                insertion_min=caps.ecm_insertion_floor,
            )
        ),
    )
    builder.Connect(station.GetOutputPort("ecm_position_measured"), safety.GetInputPort("position_measured"))
    builder.Connect(station.GetOutputPort("measurement_time"), safety.GetInputPort("measurement_time"))
    builder.Connect(station.GetOutputPort("arm_fault"), safety.GetInputPort("arm_fault"))
    builder.Connect(safety.GetOutputPort("position_safe"), station.GetInputPort("ecm_position_command"))
    return safety


class MeasuredPositionHold(NoWitnessLeafSystem):
    """Input ``measured`` (n); output ``hold`` (n): the first finite measurement, latched at initialisation
    and, with ``latch_until_measured``, at the first periodic tick that sees one; NaN before (a hardware
    station measures NaN until its first datagram, and a NaN goal makes the filter and the station hold).
    Restoring the context's default state (a task's reset) unlatches it, so each episode holds where it
    starts. A simulated station always measures at initialisation, so it needs no periodic tick."""

    def __init__(self, size: int, control_period: float, tick_offset: float, latch_until_measured: bool = True):
        super().__init__()
        self._size = int(size)
        self._measured = self.DeclareVectorInputPort("measured", self._size)
        held = self.DeclareDiscreteState(BasicVector(np.full(self._size, np.nan)))
        self.DeclareStateOutputPort("hold", held)
        self._held = int(held)
        self.DeclareInitializationDiscreteUpdateEvent(self._latch)
        if latch_until_measured:
            self.DeclarePeriodicDiscreteUpdateEvent(control_period, tick_offset, self._latch)

    def _latch(self, context, discrete_state):
        if smallvec.all_finite(context.get_discrete_state(self._held).value().tolist()):
            return  # latched: the state is left as it is
        measured = self._measured.Eval(context).tolist()
        if smallvec.all_finite(measured):
            discrete_state.get_mutable_vector(self._held).SetFromVector(measured)


def hold_other_inputs(builder, station, target_position=None) -> dict:
    """Holds for the station inputs nothing feeds yet, by input name: each arm's joints and each jaw where
    they were first validly measured (a `MeasuredPositionHold` of the matching ``*_measured`` port), each
    arm's joints through its own safety filter (``psm_safety``, ``ecm_safety``, ``psm2_safety``, ticking after
    the hold latches), the jaws straight to the station (its jaw clip and, on hardware, its jaw step cap);
    the scene target at rest (a constant source; a hardware station ignores it, the target is physical)."""
    if target_position is None:
        target_position = station.scenario.plant.scene.default_target_xyz()
    timing = station.scenario.timing
    held = ["psm_position", "psm_jaw", "ecm_position"] + (["psm2_position", "psm2_jaw"] if station.has_psm2 else [])
    systems = {}
    for stem in held:
        name = f"{stem}_command"
        if builder.IsConnectedOrExported(station.GetInputPort(name)):
            continue
        measured = station.GetOutputPort(f"{stem}_measured")
        hold = builder.AddNamedSystem(
            f"hold_{name}",
            MeasuredPositionHold(
                measured.size(),
                timing.control_period,
                timing.ik_tick_offset,
                latch_until_measured=station.scenario.hardware,
            ),
        )
        builder.Connect(measured, hold.get_input_port())
        if stem == "ecm_position":
            port = _add_ecm_safety(builder, station, timing.filter_tick_offset).GetInputPort("position_command")
        elif stem in ("psm_position", "psm2_position"):
            arm = stem.removesuffix("_position")
            port = add_psm_safety_filter(builder, station, arm).GetInputPort("position_command")
        else:
            port = station.GetInputPort(name)
        builder.Connect(hold.get_output_port(), port)
        systems[name] = hold
    target = station.GetInputPort("scene_target_position")
    if not builder.IsConnectedOrExported(target):
        source = builder.AddNamedSystem(
            "hold_scene_target_position", ConstantVectorSource(np.asarray(target_position, float))
        )
        builder.Connect(source.get_output_port(), target)
        systems["scene_target_position"] = source
    return systems
