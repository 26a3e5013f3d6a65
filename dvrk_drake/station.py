"""The simulated dVRK station: PSM + ECM + scene behind the port contract of docs/contracts.md.

With ``plant.psm2_mount`` set the station has a second PSM, its ports named as PSM1's with ``psm2`` for
``psm`` (``psm2_position_command``, ``psm2_jaw_measured``, ``psm2_measured_cp``, ...); without, none of them.

``make_station(scenario, meshcat=None)`` builds the station of a `DvrkScenario` (dvrk_drake.scenario): with a
``SimulatedDriver`` a :class:`Station` (a Drake ``Diagram``) exporting exactly the contract ports
(``camera_rgb`` only when ``scenario.camera.enabled``), with a ``CrtkDriver`` the hardware station
(dvrk_drake.hardware_station). Both also output the PSM's tool pose as CRTK reports it (`PsmMeasuredCp`) and
share the query methods of `StationQueries`.

Modes:

* ``kinematic``: no physics. The plant is built (outside the diagram) only to pose geometry. A
  discrete sample-and-hold samples the commands (clipped to the joint limits) once per
  ``control_period``, at ``sample_offset`` x period after each control tick, so the measurement at
  the end of a control step equals the command its tick produced; mimic joints are computed from
  the held joints (one matrix product) and drive SceneGraph through ``MultibodyPositionToGeometryPose``.
  One Python call per control period, none per query.
* ``multibody``: the plant steps (discrete SAP, ``plant.time_step``), plant-side PD on every active
  joint, gravity off for the arms (perfect compensation), joint limits enforced by SAP. Commands
  pass through C++ saturation and gain blocks; measurements are the plant state.

``measurement_time`` is the context time (kinematic: the arm sits at its held joints at every
instant) or the time of the latest plant step (multibody); ``arm_fault`` is always 0 in simulation.
In both modes ``scene_target_position`` moves the target (gauze or cube, ``plant.scene.target``)
exactly, through a SceneGraph geometry source (no plant dynamics).

Set ``control_period`` to the controller's period upstream (TaskSpec.control_period). Throughput:
``python -m dvrk_drake.station`` prints env-steps per CPU-second per mode, with and without the IK.
"""

import numpy as np
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource, MatrixGain, Multiplexer, Saturation
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from dvrk_drake import kinematics, smallvec
from dvrk_drake.camera import CameraModel, add_ecm_camera
from dvrk_drake.hardware_station import HardwareStation
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import DvrkPlant, PlantConfig, ScenePartsSource, active_joints, build_plant
from dvrk_drake.scenario import MODES, DvrkScenario, SimulatedDriver, check_joints
from dvrk_drake.station_interface import StationQueries, add_psm_measured_cp, command_parts
from dvrk_drake.timing import ControlTiming


def _command_limits(arms=("psm", "ecm")):
    limits = {
        "psm": (kinematics.PSM_LIMITS, kinematics.PSM_JAW_LIMITS),
        "psm2": (kinematics.PSM_LIMITS, kinematics.PSM_JAW_LIMITS),
        "ecm": (kinematics.ECM_LIMITS, None),
    }
    lower, upper = [], []
    for arm in arms:
        joints, jaw = limits[arm]
        lower += [joints[0]] + ([[jaw[0]]] if jaw else [])
        upper += [joints[1]] + ([[jaw[1]]] if jaw else [])
    return np.concatenate(lower), np.concatenate(upper)


class KinematicArms(NoWitnessLeafSystem):
    """Sample-and-hold of the joint commands; outputs the held joints, their time and the plant positions.
    ``arms``: the arm labels, in command order (the columns of `M`)."""

    def __init__(self, M: np.ndarray, initial: np.ndarray, period: float, offset: float, arms=("psm", "ecm")):
        super().__init__()
        self._M = np.asarray(M, float)
        self._lower, self._upper = _command_limits(arms)
        parts = command_parts(arms)
        self._inputs = [self.DeclareVectorInputPort(f"{stem}_command", size) for stem, size in parts]
        initial = np.asarray(initial, float)
        self._slices, start = [], 0
        for _, size in parts:
            self._slices.append(slice(start, start + size))
            start += size
        groups = [self.DeclareDiscreteState(initial[part]) for part in self._slices]
        groups += [self.DeclareDiscreteState(1), self.DeclareDiscreteState(self._M @ initial)]
        names = [f"{stem}_measured" for stem, _ in parts] + ["sample_time", "plant_positions"]
        for name, group in zip(names, groups):
            self.DeclareStateOutputPort(name, group)
        groups = [int(group) for group in groups]  # an index object costs a conversion per call
        self._held_groups, (self._time_group, self._positions_group) = groups[:-2], groups[-2:]
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._sample)

    def _sample(self, context, discrete_state):
        parts = [
            port.Eval(context) if port.HasValue(context) else discrete_state.get_vector(group).get_value()
            for port, group in zip(self._inputs, self._held_groups)
        ]
        self.write(discrete_state, np.concatenate(parts), context.get_time())

    def write(self, discrete_state, held, time) -> np.ndarray:
        if not smallvec.all_finite(held.tolist()):  # keep the held value of any non-finite command
            held = np.where(
                np.isfinite(held),
                held,
                np.concatenate([discrete_state.get_vector(g).get_value() for g in self._held_groups]),
            )
        held = np.minimum(np.maximum(held, self._lower), self._upper)
        for group, part in zip(self._held_groups, self._slices):
            discrete_state.set_value(group, held[part])
        discrete_state.set_value(self._time_group, [time])
        discrete_state.set_value(self._positions_group, self._M @ held)
        return held

    def held(self, context) -> np.ndarray:
        return np.concatenate([context.get_discrete_state(g).get_value() for g in self._held_groups])


class PlantMeasurementTime(NoWitnessLeafSystem):
    """Time (s) of the latest measurement: the latest plant step floor(t / dt) * dt, or with no
    time step the context time (the kinematic arm sits exactly at its held joints at every instant,
    so a measurement taken now is fresh). Python only when someone reads it."""

    def __init__(self, time_step: float | None):
        super().__init__()
        self._dt = None if time_step is None else float(time_step)
        self.DeclareVectorOutputPort("measurement_time", 1, self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        t = context.get_time()
        output.SetAtIndex(0, t if self._dt is None else np.floor(t / self._dt + 1e-9) * self._dt)


GEOMETRY_QUERY = "geometry_query"  # the multibody station's SceneGraph query output, when exported


class Station(StationQueries, Diagram):
    """The simulated station Diagram plus reset-time helpers (outside simulation steps)."""

    def __init__(self, scenario: DvrkScenario, meshcat=None, export_geometry_query: bool = False):
        """`export_geometry_query`: in multibody mode, also export SceneGraph's query output as
        GEOMETRY_QUERY, for measured contact (kinematic mode keeps the tasks' analytic contact)."""
        super().__init__()
        if not isinstance(scenario.driver, SimulatedDriver):
            raise ValueError(
                f"Station: the scenario's driver is {type(scenario.driver).__name__}; a simulated "
                "station needs a SimulatedDriver (make_station picks the station for the driver)"
            )
        scenario.validate()
        self.scenario = config = scenario
        self.mode = scenario.driver.mode
        period = scenario.timing.control_period
        self.camera_model = CameraModel(config.camera)
        builder = DiagramBuilder()
        scene_graph = builder.AddSystem(SceneGraph())
        scene_graph.set_name("scene_graph")
        self.scene_graph = scene_graph
        initial = [config.psm_initial, [config.jaw_initial], config.ecm_initial]
        if config.has_psm2:
            initial += [config.psm2_initial, [config.psm2_jaw_initial]]
        initial = np.concatenate(initial)
        arm_labels = config.plant.arms
        self.kinematic_arms = None
        if self.mode == "kinematic":
            self.dvrk: DvrkPlant = build_plant(config.plant, scene_graph)
            plant = self.dvrk.plant
            M, _ = self.dvrk.command_to_positions()
            arms = builder.AddSystem(
                KinematicArms(M, initial, period, scenario.timing.sample_offset * period, arm_labels)
            )
            arms.set_name("kinematic_arms")
            to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
            to_pose.set_name("joints_to_geometry")
            builder.Connect(arms.GetOutputPort("plant_positions"), to_pose.get_input_port())
            builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
            stems = [stem for stem, _ in command_parts(arm_labels)]
            for name in (f"{stem}_command" for stem in stems):
                builder.ExportInput(arms.GetInputPort(name), name)
            measured = {f"{stem}_measured": arms.GetOutputPort(f"{stem}_measured") for stem in stems}
            for name, port in measured.items():
                builder.ExportOutput(port, name)
            clock = builder.AddSystem(PlantMeasurementTime(None))
            clock.set_name("measurement_clock")
            builder.ExportOutput(clock.get_output_port(), "measurement_time")
            self.kinematic_arms = arms
        else:
            self.dvrk = build_plant(config.plant, scene_graph, builder)
            M, b = self.dvrk.command_to_positions()
            # The configured start joints (mimic followers included) are the plant's default state.
            self.dvrk.plant.SetDefaultPositions(M @ initial + b)
            measured = self._wire_multibody(builder)
            if export_geometry_query:
                builder.ExportOutput(scene_graph.get_query_output_port(), GEOMETRY_QUERY)
        plant = self.dvrk.plant
        add_psm_measured_cp(builder, self.dvrk.X_W_psm_rcm, measured["psm_position_measured"])
        if config.has_psm2:
            add_psm_measured_cp(builder, self.dvrk.X_W_psm2_rcm, measured["psm2_position_measured"], "psm2")
        scene = builder.AddSystem(ScenePartsSource(scene_graph, config.plant.scene))
        scene.set_name("scene_parts")
        builder.Connect(scene.GetOutputPort("geometry_pose"), scene_graph.get_source_pose_port(scene.source_id))
        builder.ExportInput(scene.GetInputPort("target_position"), "scene_target_position")
        self.scene_parts = scene
        fault = builder.AddSystem(ConstantVectorSource([0.0]))
        fault.set_name("arm_fault_never")
        builder.ExportOutput(fault.get_output_port(), "arm_fault")
        self.camera_sensor = None
        if config.camera.enabled:
            tip = plant.GetBodyByName("ecm_tool_tip_link", self.dvrk.ecm)
            self.camera_sensor = add_ecm_camera(builder, plant, scene_graph, tip, config.camera)
            builder.ExportOutput(self.camera_sensor.color_image_output_port(), "camera_rgb")
        self.meshcat = meshcat
        self.visualizer = None
        if meshcat is not None:
            self.visualizer = MeshcatVisualizer.AddToBuilder(
                builder,
                scene_graph,
                meshcat,
                MeshcatVisualizerParams(role=Role.kIllustration, publish_period=config.visualizer_publish_period),
            )
        builder.BuildInto(self)
        self.set_name("dvrk_station")

    def _wire_psm_commands(self, builder, arm: str) -> None:
        """PSM `arm` ('psm', 'psm2'): [6 joints, jaw] -> clip -> desired state [q_d (actuator order =
        PSM_ACTIVE), v_d = 0], its two command inputs exported."""
        lower, upper = _command_limits(("psm",))
        mux = builder.AddSystem(Multiplexer([6, 1]))
        clip = builder.AddSystem(Saturation(lower, upper))
        desired = builder.AddSystem(MatrixGain(np.vstack([np.eye(7), np.zeros((7, 7))])))
        builder.Connect(mux.get_output_port(), clip.get_input_port())
        builder.Connect(clip.get_output_port(), desired.get_input_port())
        builder.Connect(desired.get_output_port(), self.plant.get_desired_state_input_port(self.dvrk.instance(arm)))
        builder.ExportInput(mux.get_input_port(0), f"{arm}_position_command")
        builder.ExportInput(mux.get_input_port(1), f"{arm}_jaw_command")

    def _wire_multibody(self, builder) -> dict:
        """The plant's command and measurement blocks; returns the measured-joints outputs by port name."""
        dvrk = self.dvrk
        plant = dvrk.plant
        lower, upper = _command_limits(("ecm",))
        self._wire_psm_commands(builder, "psm")
        ecm_clip = builder.AddSystem(Saturation(lower, upper))
        ecm_desired = builder.AddSystem(MatrixGain(np.vstack([np.eye(4), np.zeros((4, 4))])))
        builder.Connect(ecm_clip.get_output_port(), ecm_desired.get_input_port())
        builder.Connect(ecm_desired.get_output_port(), plant.get_desired_state_input_port(dvrk.ecm))
        builder.ExportInput(ecm_clip.get_input_port(), "ecm_position_command")
        if "psm2" in dvrk.arms:
            self._wire_psm_commands(builder, "psm2")
        for arm in dvrk.arms:
            actuators, instance = active_joints(arm), dvrk.instance(arm)
            order = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(instance)]
            if tuple(order) != tuple(actuators):
                raise RuntimeError(f"actuator order {order} differs from the contract order {actuators}")
        nx = plant.num_multibody_states()
        measured = {}
        selections = [
            ("psm_position_measured", "psm", kinematics.PSM_JOINTS),
            ("psm_jaw_measured", "psm", ("jaw",)),
            ("ecm_position_measured", "ecm", kinematics.ECM_JOINTS),
        ]
        if "psm2" in dvrk.arms:
            selections += [
                ("psm2_position_measured", "psm2", kinematics.PSM_JOINTS),
                ("psm2_jaw_measured", "psm2", ("jaw",)),
            ]
        for name, arm, joints in selections:
            select = np.zeros((len(joints), nx))
            select[np.arange(len(joints)), dvrk.position_indices(arm, joints)] = 1.0
            gain = builder.AddSystem(MatrixGain(select))
            gain.set_name(name)
            builder.Connect(plant.get_state_output_port(), gain.get_input_port())
            builder.ExportOutput(gain.get_output_port(), name)
            measured[name] = gain.get_output_port()
        clock = builder.AddSystem(PlantMeasurementTime(plant.time_step()))
        clock.set_name("measurement_clock")
        builder.ExportOutput(clock.get_output_port(), "measurement_time")
        return measured

    # ------------------------------------------------------------------------------------------
    # helpers

    @property
    def plant(self) -> MultibodyPlant:
        return self.dvrk.plant

    @property
    def X_W_psm_rcm(self) -> RigidTransform:
        return self.dvrk.X_W_psm_rcm

    @property
    def X_W_ecm_rcm(self) -> RigidTransform:
        return self.dvrk.X_W_ecm_rcm

    @property
    def X_W_psm2_rcm(self) -> RigidTransform | None:
        """PSM2's RCM in the world; None without a PSM2."""
        return self.dvrk.X_W_psm2_rcm

    def _subcontext(self, system, context):
        """`system`'s mutable context from the station's context or from a root context containing it."""
        try:
            self.ValidateContext(context)
        except (RuntimeError, ValueError, TypeError):
            return system.GetMyMutableContextFromRoot(context)
        return self.GetMutableSubsystemContext(system, context)

    def plant_context(self, context=None):
        """A plant context holding the station's current joints (kinematic mode: a fresh copy, for queries)."""
        if self.mode == "multibody":
            return self._subcontext(self.plant, context)
        plant_context = self.plant.CreateDefaultContext()
        if context is not None:
            held = self.kinematic_arms.held(self._subcontext(self.kinematic_arms, context))
            psm2 = {"psm2_q": held[11:17], "psm2_jaw": held[17]} if self.has_psm2 else {}
            self.dvrk.set_positions(plant_context, held[0:6], held[6], held[7:11], **psm2)
        return plant_context

    def set_arm_positions(self, context, psm_q=None, ecm_q=None, jaw=None, psm2_q=None, psm2_jaw=None) -> None:
        """Set the measured joints (multibody mode: the plant state, velocities zeroed); None keeps a part.

        `context` is the station's context or the root context of a diagram containing it. Upstream
        commands are not touched: reset the controller too (PsmCartesianIK latches the measured joints
        when the simulator initialises). `psm2_q` / `psm2_jaw` need a PSM2 (ValueError without).
        """
        jaw_limits = ([kinematics.PSM_JAW_LIMITS[0]], [kinematics.PSM_JAW_LIMITS[1]])
        if (psm2_q is not None or psm2_jaw is not None) and not self.has_psm2:
            raise ValueError("psm2_q / psm2_jaw given but this station has no PSM2 (the scenario's plant.psm2_mount)")
        if psm_q is not None:
            psm_q = check_joints("psm_q", psm_q, kinematics.PSM_LIMITS)
        if ecm_q is not None:
            ecm_q = check_joints("ecm_q", ecm_q, kinematics.ECM_LIMITS)
        if jaw is not None:
            jaw = float(check_joints("jaw", [jaw], jaw_limits)[0])
        if psm2_q is not None:
            psm2_q = check_joints("psm2_q", psm2_q, kinematics.PSM_LIMITS)
        if psm2_jaw is not None:
            psm2_jaw = float(check_joints("psm2_jaw", [psm2_jaw], jaw_limits)[0])
        if self.mode == "kinematic":
            arms = self.kinematic_arms
            arms_context = self._subcontext(arms, context)
            held = arms.held(arms_context)
            for value, part in (
                (psm_q, slice(0, 6)),
                (jaw, slice(6, 7)),
                (ecm_q, slice(7, 11)),
                (psm2_q, slice(11, 17)),
                (psm2_jaw, slice(17, 18)),
            ):
                if value is not None:
                    held[part] = value
            arms.write(arms_context.get_mutable_discrete_state(), held, arms_context.get_time())
        else:
            self.dvrk.set_positions(
                self._subcontext(self.plant, context), psm_q, jaw, ecm_q, psm2_q=psm2_q, psm2_jaw=psm2_jaw
            )

    def set_scene_poses(self, context, target=None, distractors=None) -> None:
        """Target yaw (rad, or (x, y, z, yaw) whose yaw is used: the position comes from the
        `scene_target_position` port) and the distractor poses (RigidTransforms, 4x4 matrices,
        (x, y, z) or (x, y, z, yaw); exactly SceneConfig.distractor_count of them)."""
        target_yaw = None
        if target is not None:
            values = np.asarray(target, float).reshape(-1)
            if values.size not in (1, 4) or not np.all(np.isfinite(values)):
                raise ValueError(f"target: expected a yaw (rad) or (x, y, z, yaw), got {target!r}")
            target_yaw = float(values[-1])
        self.scene_parts.set_poses(
            self._subcontext(self.scene_parts, context), target_yaw=target_yaw, distractors=distractors
        )

    def scene_labels(self) -> dict:
        """RenderLabel value of each movable scene part (target first), for the camera's label image."""
        return {part.name: part.label for part in self.scene_parts.parts}


def fault_monitor(station):
    """A Simulator monitor (``simulator.set_monitor(fault_monitor(station))``) that stops the simulation with a
    failure status once the station's ``arm_fault`` is set (an arm in FAULT, not ENABLED and homed, or stopped
    for a stale stream), naming why; the station has already held the arm by then."""

    def monitor(root_context):
        fault = station.GetOutputPort("arm_fault").Eval(station.GetMyContextFromRoot(root_context))[0]
        if fault <= 0.5:  # a NaN flag counts as a fault
            return EventStatus.Succeeded()
        reason = station.stop_reason(root_context) or "an arm is not ENABLED and homed; its commands are held"
        return EventStatus.Failed(None, f"arm fault: {reason}")  # no system pointer: pydrake 1.51 crashes on one

    return monitor


def make_station(scenario: DvrkScenario | None = None, meshcat=None, arms: dict | None = None):
    """The station of `scenario`: simulated for a SimulatedDriver, the hardware station for a CrtkDriver
    (``arms``: ready CrtkArm clients by label, e.g. bound to ephemeral ports in tests)."""
    scenario = scenario or DvrkScenario()
    if not isinstance(scenario, DvrkScenario):
        raise ValueError(
            f"scenario: expected a dvrk_drake.scenario.DvrkScenario (e.g. load_scenario('docs/rig.example.yaml') "
            f"or DvrkScenario(driver=SimulatedDriver(mode='multibody'))), got {type(scenario).__name__}"
        )
    if scenario.hardware:
        return HardwareStation(scenario, meshcat, arms)
    return Station(scenario, meshcat)


def benchmark(mode: str, with_ik: bool, steps: int, seed: int = 0) -> float:
    """Env-steps per CPU-second of a station (+ PsmCartesianIK) stepped one control period at a time
    with a bounded motion (2 cm circle of the jaw tip, or a joint ramp without the IK)."""
    import time

    from pydrake.systems.analysis import Simulator

    from dvrk_drake.ik import IkConfig, PsmCartesianIK

    rng = np.random.default_rng(seed)
    config = DvrkScenario(driver=SimulatedDriver(mode=mode))
    period = config.timing.control_period
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(config))
    if with_ik:
        ik = builder.AddSystem(PsmCartesianIK(IkConfig(control_period=period), X_W_rcm=station.X_W_psm_rcm))
        builder.Connect(ik.GetOutputPort("psm_position_command"), station.GetInputPort("psm_position_command"))
        builder.Connect(station.GetOutputPort("psm_position_measured"), ik.GetInputPort("psm_position_measured"))
        builder.ExportInput(ik.GetInputPort("cartesian_increment"), "action")
    else:
        builder.ExportInput(station.GetInputPort("psm_position_command"), "action")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station_context = station.GetMyMutableContextFromRoot(context)
    for name, value in (
        ("psm_jaw_command", [0.0]),
        ("ecm_position_command", kinematics.ECM_HOME),
        ("scene_target_position", config.plant.scene.default_target_xyz()),
    ):
        station.GetInputPort(name).FixValue(station_context, value)
    q = np.array([0.1, -0.2, 0.12, 0.3, -0.4, 0.5])
    station.set_arm_positions(context, psm_q=q)
    action = diagram.GetInputPort("action")
    action.FixValue(context, np.zeros(3) if with_ik else q)
    simulator.Initialize()
    phase = rng.uniform(0, 2 * np.pi)
    start = time.process_time()
    for k in range(steps):
        if with_ik:
            action.FixValue(context, [0.002 * np.cos(k / 10 + phase), 0.002 * np.sin(k / 10 + phase), 0.0])
        else:
            q[0] = 0.1 + 0.2 * np.sin(k / 10 + phase)
            action.FixValue(context, q)
        simulator.AdvanceTo(context.get_time() + period)
        station.GetOutputPort("psm_position_measured").Eval(station_context)
    return steps / (time.process_time() - start)


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="Print station throughput (env-steps per CPU-second).")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not 1 <= args.steps <= 1_000_000:
        parser.error(f"--steps: expected an integer in [1, 1000000], got {args.steps}")  # exits 2
    if not 0 <= args.seed < 2**32:
        parser.error(f"--seed: expected an integer in [0, 2**32), got {args.seed}")
    for mode in MODES:
        for with_ik in (False, True):
            rate = benchmark(mode, with_ik, args.steps if mode == "kinematic" else max(args.steps // 3, 1), args.seed)
            print(
                f"{mode:10s} {'station + IK' if with_ik else 'station     '}  {rate:8.0f} env-steps/s "
                f"(control period {ControlTiming.control_period} s, plant dt {PlantConfig.time_step} s)"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
