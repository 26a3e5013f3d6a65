"""PSM Reaching Gauze (paper C.2) as a Drake Diagram.

    action (3, m, world) -> Saturation -> PsmCartesianIK (Pinocchio DLS, jaw orientation held)
      -> SafetyFilter(psm) -> station.psm_position_command
    station.psm_position_measured -> PsmReachTaskSystem -> observation (tip - goal), reward, signals
    task.target_position (gauze) -> station.scene_target_position;  ECM held at home, jaw closed.

Timing within one control period P (no step of delay between an action and its effect), each stage
once per period and in order: the IK ticks at ``ik_tick_offset`` (1 ms) with the step's action; the
safety filter at ``filter_tick_offset`` (2 ms) filters the IK's new command (at the same instant it would
read the IK's previous one: a step of delay); the kinematic station samples the filtered command at P/2,
so the observation at the end of the step shows the action's effect. No tick sits on a step boundary,
which float rounding could put on either side. Multibody: every plant step after the filter's tick
tracks the new command.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from diagrams.compose import add_psm_cartesian_control, hold_other_inputs
from diagrams.tasks.base import SimTask
from diagrams.tasks.config import PsmReachConfig
from diagrams.tasks.spec import task_spec
from diagrams.tasks.systems import PsmReachTaskSystem
from dvrk_drake import kinematics, urdf_builder
from dvrk_drake.plant import PlantConfig, SceneConfig
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver
from dvrk_drake.timing import ControlTiming

# Pad of SurRoL's tray_pad (docs/sources.md): 0.101 x 0.170 m, centred on the tray.
PAD_SIZE_XY = (0.101, 0.170)


def psm_task_scenario(config: PsmReachConfig, plant_config: PlantConfig, start_q) -> DvrkScenario:
    """The simulated scenario of a PSM task: its mode, every timing field, its scene and camera, the start joints."""
    timing = ControlTiming(
        control_period=config.control_period,
        ik_tick_offset=config.ik_tick_offset,
        filter_tick_offset=config.filter_tick_offset,
        measurement_timeout=config.measurement_timeout,
    )
    return DvrkScenario(
        driver=SimulatedDriver(mode=config.mode),
        timing=timing,
        plant=plant_config,
        psm_initial=list(start_q),
        camera=config.camera,
    )


class PsmReachTask(SimTask):
    name = "psm-reach"

    def __init__(self, config: PsmReachConfig | None = None, meshcat=None, station_factory=None):
        config = config or PsmReachConfig()
        config.validate()
        super().__init__(config, task_spec(self.name, config), meshcat, station_factory)

    def _build(self, builder):
        c = self.config
        scene = SceneConfig(target="gauze", include_tray=True)
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene)
        self.jaw_rotation_W = (
            RollPitchYaw(np.pi, 0.0, 0.0).ToRotationMatrix() @ RollPitchYaw(0.0, 0.0, c.tool_yaw).ToRotationMatrix()
        )
        X_W_psm_rcm = self.plant_config.psm_mount.transform("PlantConfig.psm_mount")
        self.X_W_psm_rcm = X_W_psm_rcm
        start_q = self.start_joints(np.asarray(c.start_tip_xyz, float))
        scenario = psm_task_scenario(c, self.plant_config, start_q)
        station = builder.AddSystem(self.station_factory(scenario, self.meshcat))
        self.station = station

        control = add_psm_cartesian_control(builder, station, step_bound=c.step_bound)
        self.ik, self.safety = control.ik, control.safety
        builder.ExportInput(control.increment_input, "action")
        task = builder.AddSystem(PsmReachTaskSystem(station.X_W_psm_rcm, c.success_threshold))
        task.set_name("psm_reach_task")
        self.task_system = task
        builder.Connect(station.GetOutputPort("psm_position_measured"), task.GetInputPort("psm_position_measured"))
        builder.Connect(task.GetOutputPort("target_position"), station.GetInputPort("scene_target_position"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(task.GetOutputPort(name), name)
        self._feed_jaw(builder, station)
        hold_other_inputs(builder, station)  # the jaw (unless fed) and the ECM held where each episode starts

        # Where the gauze centre may be: the pad, shrunk by the gauze's half size and the margin.
        half_gauze = 0.5 * np.asarray(urdf_builder.GAUZE_SIZE[:2])
        half_range = 0.5 * np.asarray(PAD_SIZE_XY) - half_gauze - c.gauze_margin
        if np.any(half_range <= 0):
            raise ValueError(f"PsmReachConfig.gauze_margin: {c.gauze_margin} m leaves no room on the pad")
        tray = np.asarray(scene.tray_xyz, float)
        self.gauze_low, self.gauze_high = tray[:2] - half_range, tray[:2] + half_range
        self.gauze_z = scene.pad_top_z + 0.5 * urdf_builder.GAUZE_SIZE[2]

    def _feed_jaw(self, builder, station) -> None:
        """Connect the station's ``psm_jaw_command`` for a task that works the jaw; here nothing does, so
        `hold_other_inputs` holds it."""

    def start_joints(self, tip_W: np.ndarray) -> np.ndarray:
        """PSM joints putting the jaw tip at tip_W (world) with the task's fixed jaw orientation."""
        X_W_jaw = RigidTransform(self.jaw_rotation_W, tip_W)
        X_rcm_jaw = (self.X_W_psm_rcm.inverse() @ X_W_jaw).GetAsMatrix4()
        return kinematics.psm_inverse(kinematics.psm_control_point_from_jaw_tip(X_rcm_jaw))

    def _reset(self, rng):
        c = self.config
        start_tip = np.asarray(c.start_tip_xyz, float) + rng.uniform(-c.start_noise, c.start_noise, 3)
        gauze = np.array([*rng.uniform(self.gauze_low, self.gauze_high), self.gauze_z])
        goal = gauze + np.array([0.0, 0.0, c.goal_height])
        self.station.set_arm_positions(
            self.context, psm_q=self.start_joints(start_tip), jaw=0.0, ecm_q=np.asarray(kinematics.ECM_HOME, float)
        )
        self.station.set_scene_poses(self.context, target=float(rng.uniform(-np.pi, np.pi)))
        self.task_system.set_goal(self.context, goal, gauze)
        self._goal = goal

    def _extra_info(self) -> dict:
        return {"goal": self._goal.copy()}

    # Privileged state, for oracles and tests.
    def jaw_tip(self) -> np.ndarray:
        q = self.station.GetOutputPort("psm_position_measured").Eval(self.station.GetMyContextFromRoot(self.context))
        return self.task_system.jaw_tip_in_world(q)

    def goal(self) -> np.ndarray:
        return self.task_system.goal(self.context)


class PsmReachOracle:
    """a = clip(-gain * (tip - goal)): with gain 1 the tip covers the whole error when it is in bound."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        goal_error = self.task.jaw_tip() - self.task.goal()  # privileged: the true tip and goal
        return np.clip(-self.gain * goal_error, self.task.spec.low, self.task.spec.high)
