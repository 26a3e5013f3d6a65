"""The real tasks' diagrams: the simulated PSM reach task with the grasp (`RealPsmGraspTask`) and ECM centring
of a detected blob (`RealEcmTask`), both built on the rig's station, with a reset that keeps the clock
running on hardware."""

from __future__ import annotations

import numpy as np
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.compose import add_ecm_joint_increment_control, hold_other_inputs
from diagrams.real.config import PsmGraspOptions
from diagrams.real.rig import rig_station_factory
from diagrams.tasks import EcmTrackConfig
from diagrams.tasks.base import SimTask
from diagrams.tasks.psm_reach import PsmReachTask
from diagrams.tasks.spec import task_spec
from diagrams.tasks.systems import EcmTrackTaskSystem
from dvrk_drake import kinematics
from dvrk_drake.camera_input import GAUZE, BlobDetectorConfig, LabelDetector, detect_gauze
from dvrk_drake.scenario import DvrkScenario


def _set_constant(source: ConstantVectorSource, root_context, value) -> None:
    source.get_mutable_source_value(source.GetMyMutableContextFromRoot(root_context)).SetFromVector(
        np.asarray(value, dtype=float)
    )


class _ContinuingReset:
    """Reset for runs on hardware: restore the built context's state but keep the clock running (so a video
    file or a live camera keeps its place and the log's times increase), and restart real-time pacing after
    the (wall-clock) reset moves."""

    def reset(self, rng: np.random.Generator):
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
        now = self._tick_time(round(self.context.get_time() / self.config.control_period))
        if self.shared:  # deployed: only this task's part of the diagram is restored
            self._diagram_context.SetStateAndParametersFrom(self._snapshot)
        else:
            self.context.SetTimeStateAndParametersFrom(self._snapshot)
        self.context.SetTime(now)
        if not self._action_fed:
            self._action_port.FixValue(self.context, np.zeros(self.spec.action_dim))
        self._reset(rng)
        self.simulator.Initialize()
        self._after_initialize()
        self.simulator.ResetStatistics()  # a long reset must not make the simulator race to catch up
        self.steps = 0
        signals = self.signals()
        return signals[: self._observation_dim].copy(), self.info_from(signals)

    def _after_initialize(self) -> None:
        pass

    def _tick_time(self, ticks: int) -> float:
        return ticks * self.config.control_period

    def station_output(self, name: str) -> np.ndarray:
        return np.array(self.station.GetOutputPort(name).Eval(self.station.GetMyContextFromRoot(self.context)))


def gauze_position_from_image(
    image, ecm_q, X_W_ecm_rcm, camera_model, plane_z: float, detector: BlobDetectorConfig = GAUZE
) -> np.ndarray:
    """World position of the gauze centre: `detect_gauze` centroid, back-projected through the camera model
    at ECM joints ``ecm_q`` onto the plane z = plane_z. Raises ValueError when no gauze is found."""
    uv, found = detect_gauze(image, detector)
    if not found:
        raise ValueError("no gauze found in the ECM image (check the detector's HSV window and min_area)")
    X_W_rcm = X_W_ecm_rcm.GetAsMatrix4() if hasattr(X_W_ecm_rcm, "GetAsMatrix4") else np.asarray(X_W_ecm_rcm)
    X_W_camera = (
        X_W_rcm @ kinematics.ecm_forward(np.asarray(ecm_q, float)) @ camera_model.X_ecmtip_camera.GetAsMatrix4()
    )
    return camera_model.back_project_to_plane(uv, X_W_camera, float(plane_z))


class RealPsmGraspTask(_ContinuingReset, PsmReachTask):
    """The PSM reach task diagram (unchanged) with the grasp: the jaw command source is set by the protocol.
    Set `gauze_position` (world, m) before `reset`; the ECM, if configured, holds where it is."""

    def __init__(self, options: PsmGraspOptions, rig: DvrkScenario, arms: dict | None = None, meshcat=None):
        self.options = options.validate()
        self.gauze_position = None
        super().__init__(options.reach_config(rig), meshcat, station_factory=rig_station_factory(rig, arms))
        self.X_W_psm_rcm = self.station.X_W_psm_rcm  # start poses in the lab's registration
        self.gauze_detector = options.detector.detector("psm_grasp.detector")

    def _feed_jaw(self, builder, station) -> None:
        self._jaw_source = builder.AddNamedSystem("jaw_command", ConstantVectorSource([self.options.jaw_rest]))
        builder.Connect(self._jaw_source.get_output_port(), station.GetInputPort("psm_jaw_command"))

    def _reset(self, rng):
        o = self.options
        if self.gauze_position is None:
            raise ValueError("gauze_position: set the gauze centre (world, m) before reset")
        start_tip = np.asarray(o.start_tip_xyz, float) + rng.uniform(-o.start_noise, o.start_noise, 3)
        _set_constant(self._jaw_source, self.context, [o.jaw_rest])
        # Lift first, then close: a jaw closing on the way up could pick the gauze up again.
        self.station.set_arm_positions(self.context, psm_q=self.start_joints(start_tip))
        self.station.set_arm_positions(self.context, jaw=o.jaw_rest)
        self.set_gauze(self.gauze_position)

    def set_gauze(self, gauze_W) -> None:
        """Goal = gauze centre + goal_height (world); the task signals use it from now on."""
        gauze = np.asarray(gauze_W, dtype=float).reshape(-1)
        if gauze.shape != (3,) or not np.all(np.isfinite(gauze)):
            raise ValueError(f"gauze_W: expected 3 finite world coordinates (m), got {gauze_W!r}")
        self.gauze_position = gauze
        goal = gauze + np.array([0.0, 0.0, self.options.goal_height])
        self.task_system.set_goal(self.context, goal, gauze)
        self._goal = goal

    def set_jaw(self, angle: float) -> None:
        _set_constant(self._jaw_source, self.context, [angle])

    def jaw(self) -> float:
        return float(self.station_output("psm_jaw_measured")[0])

    def gauze_distance(self) -> float:
        return float(np.linalg.norm(self.jaw_tip() - self.gauze_position))

    def gauze_from_camera(self) -> np.ndarray:
        """The gauze centre measured in the current ECM image (module docstring: 'camera')."""
        if not self.station.HasOutputPort("camera_rgb"):
            raise ValueError("psm_grasp.gauze_source 'camera' needs scenario.camera.enabled: true")
        image = self.station.GetOutputPort("camera_rgb").Eval(self.station.GetMyContextFromRoot(self.context))
        ecm_q = self.station_output("ecm_position_measured")
        if not np.all(np.isfinite(ecm_q)):
            raise ValueError(
                "psm_grasp.gauze_source 'camera' needs the ECM (scenario.driver.ecm.enabled) for the registration"
            )
        return gauze_position_from_image(
            image, ecm_q, self.station.X_W_ecm_rcm, self.station.camera_model, self.options.gauze_z, self.gauze_detector
        )


class RealEcmTask(_ContinuingReset, SimTask):
    """ECM centring of a detected blob (gauze or tool label) on the hardware station.

        action (2) -> Saturation -> [yaw, pitch, 0, 0] -> + ecm_position_measured -> SafetyFilter(ecm) -> station
        camera_rgb (station, or ``camera_factory(station)``) -> LabelDetector -> EcmTrackTaskSystem
        PSM and jaw: held where each reset finds them, the PSM through its own safety filter.

    The observation, reward and action are the simulated ECM tasks' (the same TaskSystem and TaskSpec).
    ``camera_factory(station)`` returns a System with output ``camera_rgb`` (and optionally input
    ``ecm_position_measured``), e.g. a synthetic camera in tests.
    """

    def __init__(
        self, options, moving: bool, rig: DvrkScenario, arms: dict | None = None, camera_factory=None, meshcat=None
    ):
        self.options = options.validate()
        self.moving = bool(moving)
        self.name = "ecm-active" if self.moving else "ecm-static"
        steps = options.steps if self.moving else options.max_steps
        self.timing = rig.timing
        track = EcmTrackConfig(
            moving=self.moving,
            control_period=rig.timing.control_period,
            step_bound=options.step_bound,
            max_episode_steps=steps,
            success_threshold=options.success_threshold,
            terminate_on_success=not self.moving,
            camera=rig.camera,
            start_ecm_q=list(options.start_ecm_q),
            measurement_timeout=rig.timing.measurement_timeout,
        )
        station_factory = rig_station_factory(rig, arms)
        self._camera_factory = camera_factory
        self.detector_config = options.detector.detector("ecm detector")
        self.start_q = np.asarray(options.start_ecm_q, float)
        super().__init__(track, task_spec(self.name, track), meshcat, station_factory)
        if options.image_jacobian:
            self.image_jacobian = np.reshape(np.asarray(options.image_jacobian, float), (2, 2))
        else:
            self.image_jacobian = self.spec.image_jacobian_matrix()

    def _build(self, builder):
        c = self.config
        scenario = DvrkScenario(timing=self.timing, camera=c.camera, ecm_initial=list(c.start_ecm_q))
        station = builder.AddSystem(self.station_factory(scenario, self.meshcat))
        self.station = station
        control = add_ecm_joint_increment_control(builder, station, c.step_bound)
        self.safety = control.safety
        builder.ExportInput(control.increment_input, "action")
        hold_other_inputs(builder, station)  # the PSM and its jaw held where each reset finds them

        if self._camera_factory is not None:
            camera = builder.AddNamedSystem("camera_source", self._camera_factory(station))
            if camera.HasInputPort("ecm_position_measured"):
                builder.Connect(
                    station.GetOutputPort("ecm_position_measured"), camera.GetInputPort("ecm_position_measured")
                )
            image_port = camera.GetOutputPort("camera_rgb")
        elif station.HasOutputPort("camera_rgb"):
            image_port = station.GetOutputPort("camera_rgb")
        else:
            raise ValueError(
                "the ECM tasks need the camera: set scenario.camera.enabled: true (and scenario.driver.video.source)"
            )
        self.detector = builder.AddNamedSystem("blob_detector", LabelDetector(self.detector_config))
        builder.Connect(image_port, self.detector.get_input_port())
        self.camera = station.camera_model
        if (self.camera.width, self.camera.height) != (c.camera.width, c.camera.height):
            raise ValueError(
                f"camera model {self.camera.width}x{self.camera.height} differs from the task's "
                f"{c.camera.width}x{c.camera.height}"
            )
        self.task_system = builder.AddNamedSystem(
            "ecm_track_task",
            EcmTrackTaskSystem(self.camera.image_centre, c.history, c.success_threshold, c.control_period, 0),
        )
        builder.Connect(self.detector.get_output_port(), self.task_system.GetInputPort("centroid"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(self.task_system.GetOutputPort(name), name)

    def _reset(self, rng):
        self.station.set_arm_positions(self.context, ecm_q=self.start_q)
        self.task_system.set_target(self.context, np.zeros((1, 3)), 0.0)

    def _after_initialize(self) -> None:
        centroid = self.detector.get_output_port().Eval(self.detector.GetMyContextFromRoot(self.context))
        self.task_system.fill_history(self.context, np.asarray(centroid)[:2])

    def info_from(self, signals) -> dict:
        info = super().info_from(signals)
        info["in_view"] = self.in_view(signals)
        return info

    def normalised_error(self, signals) -> np.ndarray:
        """Current centroid minus the image centre, per axis divided by half the image size ([-1, 1] across
        the image); Fig. 11 does not state its normalisation."""
        current = signals[self._observation_dim - 2 : self._observation_dim]
        half = 0.5 * np.array([self.camera.width, self.camera.height], float)
        return (current - self.camera.image_centre) / half
