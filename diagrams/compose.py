"""Building blocks for composing dVRK diagrams by hand (the README's example uses them, so do the tasks).

`add_psm_cartesian_control` puts the Pinocchio IK and the safety filter between a Cartesian-increment
input and the station's PSM command, ticking in order within each control period so an increment
acts in the same period; `add_ecm_joint_increment_control` does the same for increments of the ECM's
yaw and pitch (measured joints + increment → safety filter → station); `hold_other_inputs` feeds every station input left unconnected with a
holding value (jaw closed, ECM at home, scene target at rest).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain, Saturation

from dvrk_drake import kinematics
from dvrk_drake.ik import IkConfig, PsmCartesianIK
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


def add_psm_cartesian_control(builder, station, step_bound: float = 0.004) -> PsmCartesianControl:
    """Bound → PsmCartesianIK → SafetyFilter → station, ticking at the station scenario's timing (control
    period, IK and filter tick offsets, staleness limit) with its ``safety`` caps: on hardware the arms
    stream at their own, faster servo rate, while the controllers keep the scenario's period. The IK and
    the filter start from the first valid measurement (a hardware station measures NaN before it)."""
    timing, caps = station.scenario.timing, station.scenario.safety
    period = timing.control_period
    bound = builder.AddSystem(Saturation(np.full(3, -step_bound), np.full(3, step_bound)))
    bound.set_name("action_bound")
    ik = builder.AddSystem(
        PsmCartesianIK(
            IkConfig(
                control_period=period,
                tick_offset=timing.ik_tick_offset,
                increment_frame="world",
                point="jaw_tip",
                max_joint_step=list(caps.ik_max_joint_step),
            ),
            X_W_rcm=station.X_W_psm_rcm,
        )
    )
    ik.set_name("psm_ik")  # latches the start joints (and so the jaw orientation) at Initialize
    safety = builder.AddSystem(
        SafetyFilter(
            SafetyConfig(
                arm="psm",
                control_period=period,
                tick_offset=timing.filter_tick_offset,
                measurement_timeout=timing.measurement_timeout,
                joint_velocity_max=tuple(caps.psm_joint_velocity_max) or None,
                cartesian_speed_max=caps.cartesian_speed_max,
                insertion_min=caps.psm_insertion_floor,
            )
        )
    )
    safety.set_name("psm_safety")
    measured = station.GetOutputPort("psm_position_measured")
    builder.Connect(bound.get_output_port(), ik.GetInputPort("cartesian_increment"))
    builder.Connect(measured, ik.GetInputPort("psm_position_measured"))
    builder.Connect(ik.GetOutputPort("psm_position_command"), safety.GetInputPort("position_command"))
    builder.Connect(measured, safety.GetInputPort("position_measured"))
    builder.Connect(station.GetOutputPort("measurement_time"), safety.GetInputPort("measurement_time"))
    builder.Connect(station.GetOutputPort("arm_fault"), safety.GetInputPort("arm_fault"))
    builder.Connect(safety.GetOutputPort("position_safe"), station.GetInputPort("psm_position_command"))
    return PsmCartesianControl(bound, ik, safety)


@dataclass
class EcmJointIncrementControl:
    bound: Saturation
    safety: SafetyFilter

    @property
    def increment_input(self):
        """Input port: (yaw, pitch) increment per control period (rad), clipped to the step bound."""
        return self.bound.get_input_port()


def add_ecm_joint_increment_control(builder, station, step_bound: float) -> EcmJointIncrementControl:
    """Bound → (measured joints + [Δyaw, Δpitch, 0, 0]) → SafetyFilter → station, ticking at the station
    scenario's period and IK tick offset (no IK here: the first tick of the period). The sum is direct
    feedthrough, so at the filter's tick the command is this period's."""
    timing, caps = station.scenario.timing, station.scenario.safety
    bound = builder.AddNamedSystem("action_bound", Saturation(np.full(2, -step_bound), np.full(2, step_bound)))
    to_joints = builder.AddNamedSystem("yaw_pitch_increment", MatrixGain(np.vstack([np.eye(2), np.zeros((2, 2))])))
    add = builder.AddNamedSystem("increment_plus_measured", Adder(2, 4))
    safety = builder.AddNamedSystem(
        "ecm_safety",
        SafetyFilter(
            SafetyConfig(
                arm="ecm",
                control_period=timing.control_period,
                tick_offset=timing.ik_tick_offset,
                measurement_timeout=timing.measurement_timeout,
                joint_velocity_max=tuple(caps.ecm_joint_velocity_max) or None,
                cartesian_speed_max=caps.cartesian_speed_max,
                insertion_min=caps.ecm_insertion_floor,
            )
        ),
    )
    measured = station.GetOutputPort("ecm_position_measured")
    builder.Connect(bound.get_output_port(), to_joints.get_input_port())
    builder.Connect(to_joints.get_output_port(), add.get_input_port(0))
    builder.Connect(measured, add.get_input_port(1))
    builder.Connect(add.get_output_port(), safety.GetInputPort("position_command"))
    builder.Connect(measured, safety.GetInputPort("position_measured"))
    builder.Connect(station.GetOutputPort("measurement_time"), safety.GetInputPort("measurement_time"))
    builder.Connect(station.GetOutputPort("arm_fault"), safety.GetInputPort("arm_fault"))
    builder.Connect(safety.GetOutputPort("position_safe"), station.GetInputPort("ecm_position_command"))
    return EcmJointIncrementControl(bound, safety)


def hold_other_inputs(builder, station, target_position=None) -> dict:
    """Constant sources for the station inputs nothing feeds yet: jaw closed, ECM at home, target still."""
    if target_position is None:  # a hardware station ignores it (the target is physical)
        target_position = station.scenario.plant.scene.default_target_xyz()
    holds = {
        "psm_jaw_command": np.zeros(1),
        "ecm_position_command": np.asarray(kinematics.ECM_HOME, float),
        "scene_target_position": np.asarray(target_position, float),
    }
    sources = {}
    for name, value in holds.items():
        port = station.GetInputPort(name)
        if builder.IsConnectedOrExported(port):
            continue
        source = builder.AddSystem(ConstantVectorSource(value))
        source.set_name(f"hold_{name}")
        builder.Connect(source.get_output_port(), port)
        sources[name] = source
    return sources
