"""ECM Localizing Static Cube and ECM Tracking Moving Cube (paper C.2) as Drake Diagrams.

Diagram (all controllers tick at the control period):

    action (2) -> Saturation -> [yaw, pitch, 0, 0] gain -> + ecm_position_measured -> SafetyFilter(ecm)
      -> station.ecm_position_command
    station.ecm_position_measured, task.target_pose -> AnalyticTargetVision --(analytic)--> task.centroid
    station.camera_rgb -> RenderedTargetVision (fallback: analytic) --(rendered)--> task.centroid
    task.target_pose -> [x, y, z] -> station.scene_target_position;  PSM parked out of view (reset), held there
      through its own safety filter (diagrams.compose.hold_other_inputs).

The target cube rests on the table (the tray is left out of this scene); distractor cubes of other
colours lie in view. The moving cube follows a closed path (diagrams.tasks.trajectory) inside the
central part of the start view and advances ``points_per_step`` path points per step.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydrake.systems.primitives import MatrixGain, ZeroOrderHold

from diagrams.compose import add_ecm_joint_increment_control, hold_other_inputs
from diagrams.tasks.base import SimTask
from diagrams.tasks.config import EcmTrackConfig
from diagrams.tasks.spec import ecm_camera_pose, task_spec
from diagrams.tasks.systems import EcmTrackTaskSystem
from diagrams.tasks.trajectory import closed_path, view_workspace
from dvrk_drake.camera import CameraModel
from dvrk_drake.plant import PlantConfig, SceneConfig
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver
from dvrk_drake.timing import ControlTiming
from dvrk_drake.vision import AnalyticTargetVision, RenderedTargetVision

# Distractors keep this margin (m) from the table edge.
_TABLE_MARGIN = 0.02
_PLACEMENT_TRIES = 200
# Rendered vision samples the image at this fraction of each control period (after the kinematic
# station's sample at 0.5, so in kinematic mode the image equals the one at the end of the step).
RENDER_SAMPLE_OFFSET = 0.9
# Distractors lie at least this far (px at 640 wide) inside the start image.
_VIEW_MARGIN_PX = 20.0


class EcmTrackTask(SimTask):
    """ECM static (config.moving False) or active (True) tracking task."""

    def __init__(self, config: EcmTrackConfig | None = None, meshcat=None, station_factory=None):
        config = config or EcmTrackConfig()
        config.validate()
        self.name = "ecm-active" if config.moving else "ecm-static"
        super().__init__(config, task_spec(self.name, config), meshcat, station_factory)

    # -- construction -----------------------------------------------------------------------------
    def _build(self, builder):
        c = self.config
        camera_config = replace(c.camera, enabled=(c.vision == "rendered" or c.camera.enabled))
        scene = SceneConfig(target="cube", include_tray=False, distractor_count=int(c.distractor_count))
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene)
        # The filter and the task system tick tick_offset into the step (the first controller stage); no
        # IK here, so the scenario's filter offset is unused: any value between that and the sample at P/2.
        timing = ControlTiming(
            control_period=c.control_period,
            ik_tick_offset=c.tick_offset,
            filter_tick_offset=0.5 * (c.tick_offset + 0.5 * c.control_period),
            measurement_timeout=c.measurement_timeout,
        )
        scenario = DvrkScenario(
            driver=SimulatedDriver(mode=c.mode),
            timing=timing,
            plant=self.plant_config,
            camera=camera_config,
            psm_initial=list(c.park_psm_q),
            ecm_initial=list(c.start_ecm_q),
        )
        station = builder.AddSystem(self.station_factory(scenario, self.meshcat))
        self.station = station
        self.camera = CameraModel(camera_config)

        # The filter ticks tick_offset into the step, on this step's command; the station samples it at P/2.
        control = add_ecm_joint_increment_control(builder, station, c.step_bound)
        self.safety = control.safety
        builder.ExportInput(control.increment_input, "action")

        task = builder.AddSystem(
            EcmTrackTaskSystem(
                self.camera.image_centre,
                c.history,
                c.success_threshold,
                c.control_period,
                c.points_per_step if c.moving else 0,
                tick_offset=c.tick_offset,
            )
        )
        task.set_name("ecm_track_task")
        self.task_system = task
        self.cube_size = float(scene.cube_size)
        analytic = builder.AddSystem(
            AnalyticTargetVision(station.camera_model, station.X_W_ecm_rcm, self.cube_size, c.vision_config)
        )
        analytic.set_name("analytic_vision")
        self.analytic_vision = analytic
        builder.Connect(station.GetOutputPort("ecm_position_measured"), analytic.GetInputPort("ecm_position_measured"))
        builder.Connect(task.GetOutputPort("target_pose"), analytic.GetInputPort("target_pose"))
        if c.vision == "rendered":
            rendered = builder.AddSystem(
                RenderedTargetVision(camera_config.width, camera_config.height, c.vision_config)
            )
            rendered.set_name("rendered_vision")
            builder.Connect(station.GetOutputPort("camera_rgb"), rendered.GetInputPort("color_image"))
            builder.Connect(analytic.GetOutputPort("centroid"), rendered.GetInputPort("fallback_centroid"))
            # Render once per step: sample the centroid late in the period (after the kinematic station's
            # sample), hold it for the step's end and the next tick. A direct evaluation would render
            # twice a step, since the sensor's image depends on time.
            hold = builder.AddSystem(ZeroOrderHold(c.control_period, 3, RENDER_SAMPLE_OFFSET * c.control_period))
            hold.set_name("rendered_centroid_hold")
            builder.Connect(rendered.GetOutputPort("centroid"), hold.get_input_port())
            self.vision, self.centroid_hold = rendered, hold
            centroid_source = hold.get_output_port()
        else:
            self.vision, self.centroid_hold = analytic, None
            centroid_source = analytic.GetOutputPort("centroid")
        builder.Connect(centroid_source, task.GetInputPort("centroid"))
        position = builder.AddSystem(MatrixGain(np.hstack([np.eye(3), np.zeros((3, 1))])))
        position.set_name("target_position")
        builder.Connect(task.GetOutputPort("target_pose"), position.get_input_port())
        builder.Connect(position.get_output_port(), station.GetInputPort("scene_target_position"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(task.GetOutputPort(name), name)
        hold_other_inputs(builder, station)  # the PSM and its jaw held where each reset parks them

        # Reset geometry, fixed for the task: the start view and the table area it covers.
        self.start_ecm_q = np.asarray(c.start_ecm_q, dtype=float)
        self.X_W_camera_start = ecm_camera_pose(self.start_ecm_q, self.camera, self.plant_config)
        self.plane_z = float(scene.table_top_xyz[2]) + 0.5 * self.cube_size
        self.table_limits = self._table_limits(scene)
        self.placement_box = view_workspace(
            self.camera,
            self.X_W_camera_start,
            self.plane_z,
            c.path_fraction if c.moving else c.placement_fraction,
            self.table_limits,
        )

    @staticmethod
    def _table_limits(scene: SceneConfig):
        from dvrk_drake.urdf_builder import TABLE_SIZE

        x, y = float(scene.table_top_xyz[0]), float(scene.table_top_xyz[1])
        half_x, half_y = 0.5 * TABLE_SIZE[0] - _TABLE_MARGIN, 0.5 * TABLE_SIZE[1] - _TABLE_MARGIN
        return (x - half_x, x + half_x, y - half_y, y + half_y)

    # -- reset --------------------------------------------------------------------------------------
    def _reset(self, rng):
        c = self.config
        context = self.context
        self.station.set_arm_positions(context, psm_q=np.asarray(c.park_psm_q, float), ecm_q=self.start_ecm_q, jaw=0.0)
        x_min, x_max, y_min, y_max = self.placement_box
        if c.moving:
            path_xy = closed_path(rng, self.placement_box, int(c.path_points))
            start_index = int(rng.integers(len(path_xy)))
        else:
            path_xy = rng.uniform([x_min, y_min], [x_max, y_max])[None, :]
            start_index = 0
        path = np.column_stack([path_xy, np.full(len(path_xy), self.plane_z)])
        yaw = float(rng.uniform(-np.pi, np.pi))
        self.task_system.set_target(context, path, yaw, start_index)
        distractors = self._place_distractors(rng, path_xy)
        self.station.set_scene_poses(context, target=yaw, distractors=distractors)
        centroid = self.vision.GetOutputPort("centroid").Eval(self.vision.GetMyContextFromRoot(context))
        if self.centroid_hold is not None:
            self.centroid_hold.GetMyMutableContextFromRoot(context).get_mutable_discrete_state_vector().SetFromVector(
                centroid
            )
        self.task_system.fill_history(context, centroid[:2])
        self._successes = 0

    def _in_start_view(self, xy) -> bool:
        uv = self.camera.project(np.r_[xy, self.plane_z], self.X_W_camera_start)
        margin = _VIEW_MARGIN_PX * self.camera.width / 640.0
        return bool(
            np.all(np.isfinite(uv))
            and margin <= uv[0] <= self.camera.width - 1 - margin
            and margin <= uv[1] <= self.camera.height - 1 - margin
        )

    def _place_distractors(self, rng, target_xy):
        """Distractor poses (x, y, z, yaw) in the start view, apart from the target's positions and each other."""
        count = int(self.config.distractor_count)
        keep_out = float(self.config.distractor_min_distance)
        x_min, x_max, y_min, y_max = self.table_limits
        placed, poses = [], []
        for k in range(count):
            for _ in range(_PLACEMENT_TRIES):
                xy = rng.uniform([x_min, y_min], [x_max, y_max])
                if not self._in_start_view(xy):
                    continue
                if np.min(np.linalg.norm(target_xy - xy, axis=1)) < keep_out:
                    continue
                if placed and np.min(np.linalg.norm(np.asarray(placed) - xy, axis=1)) < keep_out:
                    continue
                break
            else:  # no room in view: leave this one on the far table edge, out of the way
                t = self.table_limits
                xy = np.array([t[1], t[2] + keep_out * (k + 1)])
            placed.append(xy)
            poses.append((xy[0], xy[1], self.plane_z, float(rng.uniform(-np.pi, np.pi))))
        return poses

    # -- stepping helpers ------------------------------------------------------------------------------
    def finish_step(self):
        signals = super().finish_step()
        self._successes += int(signals[self._signal_index["success"]] > 0.5)
        return signals

    def info_from(self, signals) -> dict:
        info = super().info_from(signals)
        info["in_view"] = self.in_view(signals)
        return info

    def episode_score(self) -> float:
        """Fraction of the steps so far whose tracking error was below the threshold."""
        return self._successes / self.steps if self.steps else 0.0

    # Privileged state, for oracles and tests (never part of an observation).
    def ecm_position(self) -> np.ndarray:
        return np.array(
            self.station.GetOutputPort("ecm_position_measured").Eval(self.station.GetMyContextFromRoot(self.context))
        )

    def target_pose(self) -> np.ndarray:
        return self.task_system.target_pose(self.context)

    def upcoming_target_position(self) -> np.ndarray:
        """Where the target will be during the next step (after the next tick moves it)."""
        path = self.task_system.path(self.context)
        index = self.task_system.path_index(self.context)
        step = self.task_system.points_per_step
        return np.array(path[(index + step) % len(path)])

    def centroid_for(self, ecm_q, target_pose4) -> np.ndarray:
        """Analytic (u, v, in_view) of a target pose seen from ECM joints ecm_q."""
        return self.analytic_vision.centroid_for(ecm_q, target_pose4)


class EcmTrackOracle:
    """Centres the known target: a step on the image error of its analytic centroid s (for the moving cube:
    where it will be during the next step) seen from the measured ECM joints, through the TaskSpec's image
    Jacobian J (nominal pose): a = clip(-gain * J^-1 (s - c)). Privileged: the true target pose."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)
        self._inverse_jacobian = np.linalg.inv(task.spec.image_jacobian_matrix())

    def act(self, observation) -> np.ndarray:
        task = self.task
        pose = task.target_pose().copy()
        pose[:3] = task.upcoming_target_position()
        uv = task.centroid_for(task.ecm_position(), pose)[:2]
        step = -self.gain * (self._inverse_jacobian @ (uv - task.camera.image_centre))
        return np.clip(step, task.spec.low, task.spec.high)
