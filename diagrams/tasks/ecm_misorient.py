"""ECM misorient (SurRoL's MisOrient): the camera starts rolled; roll it back to a level view of its target.

    action (1, rad) -> Saturation -> [0, 0, 0, roll] + ecm_position_measured -> SafetyFilter(ecm)
      -> station.ecm_position_command
    station.ecm_position_measured -> EcmMisorientTaskSystem -> observation (misorientation), reward, signals
    task.target_position (the cube the camera looks at) -> station.scene_target_position;  PSM parked out of view
    (reset), held there through its own safety filter (diagrams.compose.hold_other_inputs).

Misorientation: the in-image rotation between the current view and a level view of the same point, the
point where the optical axis meets the table (the target cube lies there). The level view is a camera
with the orientation of the ECM's home pose (the upright view of the ECM tasks) moved to look at that point. At the image
centre the table's x and y axes appear as B = (R^T)[:2, :2] (R: the camera's world
orientation), up to the common scale focal / depth; the misorientation is the angle of the rotation
nearest B_level B^-1 (its polar part). It depends on the camera's orientation only, and rolling the camera
about its optical axis changes it one for one (positive roll, positive misorientation). SurRoL fits an
affine map to the projected 0.1 m axes instead; their derivative here keeps the angle exact.

Start: SurRoL's joint ranges (half of each joint's range; insertion from the dVRK's 40 mm floor to 0.24 m),
drawn until the camera looks down at a point on the table at least `min_view_distance` away and the
misorientation is at least `min_start_misorientation` (no start is already level).

Observation (1): misorientation (rad). Action: roll increment (1, rad; SurRoL's 'droll', yaw, pitch and
insertion held). Reward: -|misorientation|. Success: |misorientation| < `success_threshold` (0.01 rad,
SurRoL's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import BasicVector

from diagrams.compose import add_ecm_joint_increment_control, hold_other_inputs
from diagrams.tasks.base import SimTask
from diagrams.tasks.config import (
    CONTROL_PERIOD,
    CONTROLLER_TICK_OFFSET,
    ECM_RANGES,
    MEASUREMENT_TIMEOUT,
    MULTIBODY_TIME_STEP,
    _check_common,
)
from diagrams.tasks.ecm_reach import PARK_PSM_Q, check_joints, check_tick_offset, ecm_task_scenario
from diagrams.tasks.spec import ecm_camera_pose, task_spec
from diagrams.tasks.systems import SIGNAL_FIELDS
from dvrk_drake import kinematics
from dvrk_drake.camera import CameraConfig, CameraModel
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import PlantConfig, SceneConfig
from dvrk_drake.urdf_builder import TABLE_SIZE
from dvrk_drake.validation import Range, check_fields
from sf_policy.task_spec import TaskSpec

ROLL = kinematics.ECM_JOINTS.index("roll")
# Per step (rad): under the ECM's 30 deg/s roll limit over the 0.1 s step (SurRoL's 3 deg per unit action is
# that limit exactly), so the safety filter never clips a full step.
ROLL_STEP_BOUND = 0.05
# SurRoL's start ranges: half of each joint's range; the insertion from the dVRK's floor.
_LOWER, _UPPER = kinematics.ECM_LIMITS
START_LOW = (0.5 * _LOWER[0], 0.5 * _LOWER[1], kinematics.ECM_INSERTION_MIN, 0.5 * _LOWER[3])
START_HIGH = (0.5 * _UPPER[0], 0.5 * _UPPER[1], 0.24, 0.5 * _UPPER[3])
# The viewed point keeps this far (m) inside the table's edge.
TABLE_MARGIN = 0.02
_START_TRIES = 1000

MISORIENT_RANGES = {
    "step_bound": ECM_RANGES["step_bound"],
    "success_threshold": Range(1e-4, 0.2, "rad"),
    "state_scale": Range(1e-3, math.pi, "rad"),
    "min_start_misorientation": Range(0.0, 1.0, "rad"),
    "min_view_distance": Range(0.0, 0.5, "m"),
    "tick_offset": Range(0.0, 1.0, "s"),
}


@dataclass
class EcmMisorientConfig:
    """ECM misorient: roll the camera back to a level view, from SurRoL's random ECM joints."""

    mode: str = "kinematic"
    control_period: float = CONTROL_PERIOD
    step_bound: float = ROLL_STEP_BOUND
    max_episode_steps: int = 50  # SurRoL's; the largest start takes the oracle about 25 steps
    success_threshold: float = 0.01  # rad, SurRoL's
    terminate_on_success: bool = True
    # Start joints (yaw, pitch, insertion, roll), uniform in [start_low, start_high].
    start_low: list[float] = field(default_factory=lambda: list(START_LOW))
    start_high: list[float] = field(default_factory=lambda: list(START_HIGH))
    min_start_misorientation: float = 0.05  # rad: five success thresholds
    min_view_distance: float = 0.03  # m along the optical axis to the viewed point
    state_scale: float = 0.4  # rad; about the mean start misorientation
    time_step: float = MULTIBODY_TIME_STEP  # s, multibody plant step
    measurement_timeout: float = MEASUREMENT_TIMEOUT  # s, the safety filter's
    tick_offset: float = CONTROLLER_TICK_OFFSET  # s: the safety filter's tick in each step
    park_psm_q: list[float] = field(default_factory=lambda: list(PARK_PSM_Q))
    # The camera whose view is levelled; rendered only for rgb_array (the angle is computed, not seen).
    camera: CameraConfig = field(default_factory=lambda: CameraConfig(width=320, height=240))

    def validate(self) -> None:
        what = type(self).__name__
        _check_common(self, what)
        check_fields(self, what, MISORIENT_RANGES)
        check_tick_offset(self, what)
        check_joints(f"{what}.park_psm_q", self.park_psm_q, kinematics.PSM_LIMITS)
        low = check_joints(f"{what}.start_low", self.start_low, kinematics.ECM_LIMITS)
        high = check_joints(f"{what}.start_high", self.start_high, kinematics.ECM_LIMITS)
        if not np.all(low <= high):
            raise ValueError(
                f"{what}.start_low / start_high: expected low <= high for every joint, got {self.start_low!r} / "
                f"{self.start_high!r}"
            )
        if low[2] < kinematics.ECM_INSERTION_MIN:
            raise ValueError(
                f"{what}.start_low: expected an insertion at or above the ECM's floor "
                f"{kinematics.ECM_INSERTION_MIN} m, got {self.start_low[2]!r}"
            )
        if self.min_start_misorientation < self.success_threshold:
            raise ValueError(
                f"{what}.min_start_misorientation: expected at least success_threshold "
                f"({self.success_threshold} rad), got {self.min_start_misorientation!r}"
            )
        self.camera.validate()


def table_axes_in_image(R_W_camera) -> np.ndarray:
    """(2, 2): columns = the world x and y axes seen at the image centre (u right, v down), up to a scale."""
    return np.asarray(R_W_camera, dtype=float)[:2, :2].T


def misorientation(R_W_camera, R_W_level) -> float:
    """Signed in-image rotation (rad) of a camera of orientation R_W_camera from a level one R_W_level looking
    at the same point: the angle of the rotation nearest B_level B^-1 (the module docstring)."""
    M = table_axes_in_image(R_W_level) @ np.linalg.inv(table_axes_in_image(R_W_camera))
    return math.atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])  # the polar rotation of a 2x2 with det > 0


class EcmMisorientTaskSystem(NoWitnessLeafSystem):
    """Input ``ecm_position_measured`` (4). Parameter ``target`` (3, world): the viewed point, set at reset.
    Outputs: ``observation`` (1) = misorientation (rad), ``reward`` (1) = -|misorientation|, ``task_signals``
    (1 + 4), ``target_position`` (3) = the target, for the cube."""

    def __init__(self, X_W_ecm_rcm, X_tip_camera, R_W_level, success_threshold: float):
        super().__init__()
        if not success_threshold > 0:
            raise ValueError(f"success_threshold: expected a positive angle in rad, got {success_threshold!r}")
        self.success_threshold = float(success_threshold)
        self._R_W_rcm = X_W_ecm_rcm.rotation().matrix()
        self._R_tip_camera = X_tip_camera.rotation().matrix()
        self._R_W_level = np.asarray(R_W_level, dtype=float).copy()
        self._q = self.DeclareVectorInputPort("ecm_position_measured", 4)
        self._target = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        depends = {self._q.ticket()}
        self.DeclareVectorOutputPort(
            "observation", 1, lambda c, o: o.SetAtIndex(0, self._misorientation(c)), prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "reward", 1, lambda c, o: o.SetAtIndex(0, -abs(self._misorientation(c))), prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "task_signals", 1 + len(SIGNAL_FIELDS), self._calc_signals, prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "target_position",
            3,
            lambda c, o: o.SetFromVector(c.get_numeric_parameter(self._target).value()),
            prerequisites_of_calc={self.all_parameters_ticket()},
        )

    def misorientation_at(self, q) -> float:
        """Misorientation (rad) at ECM joints q."""
        R_rcm_tip = kinematics.ecm_forward(np.asarray(q, dtype=float))[:3, :3]
        return misorientation(self._R_W_rcm @ R_rcm_tip @ self._R_tip_camera, self._R_W_level)

    def set_target(self, context, target_W) -> None:
        own = self.GetMyMutableContextFromRoot(context)
        own.get_mutable_numeric_parameter(self._target).SetFromVector(np.asarray(target_W, dtype=float))

    def _misorientation(self, context) -> float:
        return self.misorientation_at(self._q.Eval(context))

    def _calc_signals(self, context, output):
        angle = self._misorientation(context)
        distance = abs(angle)
        output.SetFromVector([angle, -distance, distance, float(distance < self.success_threshold), 1.0])


def ecm_misorient_spec(name: str, config: EcmMisorientConfig) -> TaskSpec:
    bound = float(config.step_bound)
    return TaskSpec(
        name=name,
        embodiment="ecm",
        observation_dim=1,
        action_dim=1,
        history=1,
        action_low=(-bound,),
        action_high=(bound,),
        observation_offset=(0.0,),
        state_scale=float(config.state_scale),
        max_episode_steps=int(config.max_episode_steps),
        success_threshold=float(config.success_threshold),
        score="success",
        control_period=float(config.control_period),
        image_jacobian=None,
        extras={"observation": "in-image rotation from the level view of the target (rad)", "action": "roll (rad)"},
    )


class EcmMisorientTask(SimTask):
    name = "ecm-misorient"

    def __init__(self, config: EcmMisorientConfig | None = None, meshcat=None, station_factory=None):
        config = config or EcmMisorientConfig()
        config.validate()
        super().__init__(config, task_spec(self.name, config), meshcat, station_factory)

    def _build(self, builder):
        c = self.config
        scene = SceneConfig(target="cube", include_tray=False, distractor_count=0)
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene)
        self.camera = CameraModel(c.camera)
        home = np.asarray(kinematics.ECM_HOME, dtype=float)
        self.R_W_level = ecm_camera_pose(home, self.camera, self.plant_config)[:3, :3]
        self.plane_z = float(scene.table_top_xyz[2]) + 0.5 * float(scene.cube_size)  # the cube's centre
        x, y = float(scene.table_top_xyz[0]), float(scene.table_top_xyz[1])
        half_x, half_y = 0.5 * TABLE_SIZE[0] - TABLE_MARGIN, 0.5 * TABLE_SIZE[1] - TABLE_MARGIN
        self.table_limits = (x - half_x, x + half_x, y - half_y, y + half_y)
        station = builder.AddSystem(self.station_factory(ecm_task_scenario(c, self.plant_config, home), self.meshcat))
        self.station = station
        control = add_ecm_joint_increment_control(builder, station, c.step_bound, joints=(ROLL,))
        self.safety = control.safety
        builder.ExportInput(control.increment_input, "action")
        task = builder.AddNamedSystem(
            "ecm_misorient_task",
            EcmMisorientTaskSystem(
                station.X_W_ecm_rcm, self.camera.X_ecmtip_camera, self.R_W_level, c.success_threshold
            ),
        )
        self.task_system = task
        builder.Connect(station.GetOutputPort("ecm_position_measured"), task.GetInputPort("ecm_position_measured"))
        builder.Connect(task.GetOutputPort("target_position"), station.GetInputPort("scene_target_position"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(task.GetOutputPort(name), name)
        hold_other_inputs(builder, station)  # the PSM and its jaw held where each reset parks them

    def viewed_point(self, q):
        """(point, depth): where the optical axis at ECM joints q meets the target's plane, and how far along
        it; None when the camera does not look down at the plane."""
        X = ecm_camera_pose(q, self.camera, self.plant_config)
        axis = X[:3, 2]
        if axis[2] >= 0.0:
            return None
        depth = (self.plane_z - X[2, 3]) / axis[2]
        return (X[:3, 3] + depth * axis, depth) if depth > 0 else None

    def _usable_start(self, q) -> tuple | None:
        """(viewed point, misorientation) of a start the task can use, else None (module docstring)."""
        c = self.config
        viewed = self.viewed_point(q)
        if viewed is None or viewed[1] < c.min_view_distance:
            return None
        point = viewed[0]
        x_min, x_max, y_min, y_max = self.table_limits
        if not (x_min <= point[0] <= x_max and y_min <= point[1] <= y_max):
            return None
        angle = self.task_system.misorientation_at(q)
        level_roll = q[ROLL] - angle
        if abs(angle) < c.min_start_misorientation or not _LOWER[ROLL] <= level_roll <= _UPPER[ROLL]:
            return None
        return point, angle

    def _reset(self, rng):
        c = self.config
        for _ in range(_START_TRIES):
            q = rng.uniform(c.start_low, c.start_high)
            start = self._usable_start(q)
            if start is not None:
                break
        else:
            raise RuntimeError(
                f"{self.name}: no start in {_START_TRIES} draws looks down at the table, "
                f"{c.min_view_distance} m away, misoriented by {c.min_start_misorientation} rad or more; widen "
                f"EcmMisorientConfig.start_low / start_high"
            )
        self.start_ecm_q = q
        self.station.set_arm_positions(self.context, psm_q=np.asarray(c.park_psm_q, float), ecm_q=q, jaw=0.0)
        self.task_system.set_target(self.context, start[0])
        self.station.set_scene_poses(self.context, target=0.0)
        self._target = start[0]

    def _extra_info(self) -> dict:
        return {"target": self._target.copy()}  # world

    def observation_bounds(self):
        return np.array([-math.pi]), np.array([math.pi])

    # Privileged state, for oracles and tests.
    def ecm_position(self) -> np.ndarray:
        return np.array(
            self.station.GetOutputPort("ecm_position_measured").Eval(self.station.GetMyContextFromRoot(self.context))
        )

    def misorientation(self) -> float:
        return self.task_system.misorientation_at(self.ecm_position())


class EcmMisorientOracle:
    """a = clip(-gain * misorientation): roll back by the whole angle when it is in bound (SurRoL's oracle
    rolls in proportion to it too)."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        angle = self.task.misorientation()  # privileged: from the measured joints
        return np.clip([-self.gain * angle], self.task.spec.low, self.task.spec.high)
