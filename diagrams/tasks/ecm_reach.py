"""ECM reach (SurRoL's ECMReach): move the endoscope's scope tip to a goal drawn in a box in front of the ECM.

    action (3, m, ECM RCM frame) -> Saturation -> EcmTipIncrementIK (closed-form ECM IK, roll held)
      -> SafetyFilter(ecm) -> station.ecm_position_command
    station.ecm_position_measured -> EcmReachTaskSystem -> observation (tip - goal), reward, signals
    task.target_position (the goal marker, a cube) -> station.scene_target_position;  PSM parked out of view
    (reset), held there through its own safety filter (diagrams.compose.hold_other_inputs).

The goal box is SurRoL's, kept where SurRoL has it relative to the ECM's remote centre of motion (this
project's ECM mount is SurRoL's turned half a turn about the vertical, so the box stays axis-aligned in the
world): x 0.396..0.496, y -0.05..0.05, z 0.732..0.832 m. Observation, action and the goal in `info` are in
the RCM frame (DH frame 0), SurRoL's action frame. The start puts the tip at the box's top centre (roll 0), the goal
is uniform in the box at least `min_goal_distance` from the start.

Observation (3): scope tip - goal (m, RCM frame). Action: the tip increment (3, m, RCM frame). Reward:
-|tip - goal|. Success: the tip within `success_threshold` of the goal.

Timing as the ECM tracking tasks: the filter ticks `tick_offset` into the step on this step's command (the
IK is direct feedthrough), the kinematic station samples it at P/2, so a step shows at the step's end.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import BasicVector

from diagrams.compose import add_ecm_cartesian_control, ecm_joints_for_tip, hold_other_inputs
from diagrams.tasks.base import SimTask
from diagrams.tasks.config import (
    CONTROL_PERIOD,
    CONTROLLER_TICK_OFFSET,
    MEASUREMENT_TIMEOUT,
    MULTIBODY_TIME_STEP,
    PSM_RANGES,
    _check_common,
)
from diagrams.tasks.spec import task_spec
from diagrams.tasks.systems import SIGNAL_FIELDS
from dvrk_drake import kinematics, smallvec
from dvrk_drake.camera import CameraConfig
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import PlantConfig, SceneConfig
from dvrk_drake.scenario import DvrkScenario, SimulatedDriver
from dvrk_drake.timing import ControlTiming
from dvrk_drake.validation import Range, check_fields
from sf_policy.task_spec import TaskSpec

# Per axis per step (m): a full diagonal step anywhere in the goal box moves each ECM joint at most 92 % of
# its move_jp speed limit (30 deg/s yaw and pitch, 60 mm/s insertion), so the safety filter never clips it.
ECM_TIP_STEP_BOUND = 0.0025
# Observation bound (m per component): farther than any tip - goal distance (the scope reaches 0.26 m).
OBSERVATION_BOUND = 1.0
# The PSM folded away from the ECM's view and workspace (as the ECM tracking tasks park it).
PARK_PSM_Q = (0.9, -0.6, 0.02, 0.0, 0.0, 0.0)
_GOAL_TRIES = 1000
# Points per axis at which validate() checks that the ECM reaches the goal box.
_REACH_GRID = 5

REACH_RANGES = {
    "step_bound": PSM_RANGES["step_bound"],
    "success_threshold": PSM_RANGES["success_threshold"],
    "state_scale": PSM_RANGES["state_scale"],
    "min_goal_distance": Range(0.0, 0.1, "m"),
    "tick_offset": Range(0.0, 1.0, "s"),
}


@dataclass
class EcmReachConfig:
    """ECM reach: the scope tip to a goal in SurRoL's box (world, m), from the box's top centre."""

    mode: str = "kinematic"
    control_period: float = CONTROL_PERIOD
    step_bound: float = ECM_TIP_STEP_BOUND
    max_episode_steps: int = 50  # SurRoL's; the farthest goal takes the oracle about 40 steps
    success_threshold: float = 0.005  # m, SurRoL's
    terminate_on_success: bool = True
    goal_low: list[float] = field(default_factory=lambda: [0.396, -0.05, 0.732])
    goal_high: list[float] = field(default_factory=lambda: [0.496, 0.05, 0.832])
    min_goal_distance: float = 0.01  # m from the start: no episode starts solved
    state_scale: float = 0.065  # m; about the mean start distance to the goal
    time_step: float = MULTIBODY_TIME_STEP  # s, multibody plant step
    measurement_timeout: float = MEASUREMENT_TIMEOUT  # s, the safety filter's
    tick_offset: float = CONTROLLER_TICK_OFFSET  # s: the safety filter's tick in each step
    park_psm_q: list[float] = field(default_factory=lambda: list(PARK_PSM_Q))
    # The ECM's own view; enabled only for rgb_array rendering (the task needs no image).
    camera: CameraConfig = field(default_factory=lambda: CameraConfig(width=320, height=240))

    def validate(self) -> None:
        what = type(self).__name__
        _check_common(self, what)
        check_fields(self, what, REACH_RANGES)
        check_tick_offset(self, what)
        check_joints(f"{what}.park_psm_q", self.park_psm_q, kinematics.PSM_LIMITS)
        self.camera.validate()
        low, high = (box_corner(f"{what}.{name}", getattr(self, name)) for name in ("goal_low", "goal_high"))
        if not np.all(low < high):
            raise ValueError(
                f"{what}.goal_low / goal_high: expected low < high on every axis, got {self.goal_low!r} / "
                f"{self.goal_high!r}"
            )
        X_W_rcm = ecm_rcm_pose()
        X_rcm_W = X_W_rcm.inverse()
        for point in _box_points(low, high, X_W_rcm.translation()):
            try:
                reach_joints(X_rcm_W @ point)
            except ValueError as error:
                raise ValueError(
                    f"{what}.goal_low / goal_high: the box point {np.round(point, 4).tolist()} (world) is out of "
                    f"the ECM's reach ({error})"
                ) from None
        start = start_tip(low, high)
        farthest = max(np.linalg.norm(np.array(corner) - start) for corner in itertools.product(*zip(low, high)))
        if self.min_goal_distance > 0.5 * farthest:
            raise ValueError(
                f"{what}.min_goal_distance: expected at most half the farthest goal's distance from the start "
                f"({0.5 * farthest:.4f} m), got {self.min_goal_distance!r}"
            )


def check_tick_offset(config, what: str) -> None:
    if not 0.0 < config.tick_offset < min(config.time_step, 0.5 * config.control_period):
        raise ValueError(
            f"{what}.tick_offset: expected a value in (0, min(time_step, control_period / 2)) s, "
            f"got {config.tick_offset!r}"
        )


def check_joints(name: str, value, limits) -> np.ndarray:
    """`value` as joints within `limits` (lower, upper), else ValueError naming `name`."""
    lower, upper = limits
    try:
        q = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        q = None
    if q is None or q.shape != lower.shape or not np.all((q >= lower) & (q <= upper)):
        raise ValueError(
            f"{name}: expected {lower.size} joint values within the limits [{lower.tolist()}, {upper.tolist()}], "
            f"got {value!r}"
        )
    return q


def box_corner(name: str, value) -> np.ndarray:
    """A corner of the goal box: 3 finite numbers (m, world), else ValueError naming `name`."""
    if np.ndim(value) != 1 or len(value) != 3:
        raise ValueError(f"{name}: expected 3 finite numbers (m, world), got {value!r}")
    return np.asarray(Range(-3.0, 3.0, "m").check(name, list(value)), dtype=float)


def start_tip(low, high) -> np.ndarray:
    """The start tip (world): the box's top centre, SurRoL's start."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return np.array([0.5 * (low[0] + high[0]), 0.5 * (low[1] + high[1]), high[2]])


def ecm_rcm_pose(plant_config: PlantConfig | None = None):
    """The ECM's RCM in the world (the station's mount; the default PlantConfig's without one)."""
    return (plant_config or PlantConfig()).ecm_mount.transform("PlantConfig.ecm_mount")


def reach_joints(tip_rcm) -> np.ndarray:
    """ECM joints (roll 0) with the scope tip at `tip_rcm` (RCM frame); ValueError where the ECM cannot put
    it there within its joint limits and above its insertion floor."""
    q = ecm_joints_for_tip(tip_rcm, kinematics.ECM_HOME)
    if q[2] < kinematics.ECM_INSERTION_MIN:
        raise ValueError(f"insertion {q[2]:.4f} m is below the ECM's floor {kinematics.ECM_INSERTION_MIN} m")
    return q


def _box_points(low, high, avoid) -> list:
    """A grid over the box and its point nearest `avoid` (the RCM, where the insertion floor bites)."""
    axes = [np.linspace(lo, hi, _REACH_GRID) for lo, hi in zip(low, high)]
    return [np.array(p) for p in itertools.product(*axes)] + [np.clip(avoid, low, high)]


def ecm_task_scenario(config, plant_config: PlantConfig, start_q) -> DvrkScenario:
    """The simulated scenario of an ECM task with one controller stage: the filter ticks config.tick_offset
    into the step; the scenario's filter offset is unused (any value between that and the sample at P/2)."""
    timing = ControlTiming(
        control_period=config.control_period,
        ik_tick_offset=config.tick_offset,
        filter_tick_offset=0.5 * (config.tick_offset + 0.5 * config.control_period),
        measurement_timeout=config.measurement_timeout,
    )
    return DvrkScenario(
        driver=SimulatedDriver(mode=config.mode),
        timing=timing,
        plant=plant_config,
        camera=config.camera,
        psm_initial=list(config.park_psm_q),
        ecm_initial=list(start_q),
    )


class EcmReachTaskSystem(NoWitnessLeafSystem):
    """Input ``ecm_position_measured`` (4). Parameter: ``goal`` (3, RCM frame), set at reset. Outputs:
    ``observation`` (3) = scope tip - goal (m, RCM frame), ``reward`` (1) = -|tip - goal|, ``task_signals``
    (3 + 4), ``target_position`` (3, world) = the goal, for its marker."""

    def __init__(self, X_W_ecm_rcm, success_threshold: float):
        super().__init__()
        if not success_threshold > 0:
            raise ValueError(f"success_threshold: expected a positive distance in m, got {success_threshold!r}")
        self.success_threshold = float(success_threshold)
        self._X_W_rcm = X_W_ecm_rcm.GetAsMatrix4()
        self._q = self.DeclareVectorInputPort("ecm_position_measured", 4)
        self._goal = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        depends = {self._q.ticket(), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort(
            "observation", 3, lambda c, o: o.SetFromVector(self._error(c)), prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "reward", 1, lambda c, o: o.SetAtIndex(0, -smallvec.norm(self._error(c))), prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "task_signals", 3 + len(SIGNAL_FIELDS), self._calc_signals, prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "target_position",
            3,
            lambda c, o: o.SetFromVector(self.to_world(c.get_numeric_parameter(self._goal).value())),
            prerequisites_of_calc={self.all_parameters_ticket()},
        )

    @staticmethod
    def tip(q) -> np.ndarray:
        """Scope-tip position (m, RCM frame) at ECM joints q."""
        return kinematics.ecm_forward(np.asarray(q, dtype=float))[:3, 3]

    def to_world(self, p_rcm) -> np.ndarray:
        return self._X_W_rcm[:3, :3] @ np.asarray(p_rcm, dtype=float) + self._X_W_rcm[:3, 3]

    def set_goal(self, context, goal_rcm) -> None:
        own = self.GetMyMutableContextFromRoot(context)
        own.get_mutable_numeric_parameter(self._goal).SetFromVector(np.asarray(goal_rcm, dtype=float))

    def goal(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_numeric_parameter(self._goal).value())

    def _error(self, context):
        return self.tip(self._q.Eval(context)) - context.get_numeric_parameter(self._goal).value()

    def _calc_signals(self, context, output):
        error = self._error(context)
        distance = smallvec.norm(error)
        output.SetFromVector(
            np.concatenate((error, (-distance, distance, float(distance < self.success_threshold), 1.0)))
        )


def ecm_reach_spec(name: str, config: EcmReachConfig) -> TaskSpec:
    bound = float(config.step_bound)
    return TaskSpec(
        name=name,
        embodiment="ecm",
        observation_dim=3,
        action_dim=3,
        history=1,
        action_low=(-bound,) * 3,
        action_high=(bound,) * 3,
        observation_offset=(0.0,) * 3,
        state_scale=float(config.state_scale),
        max_episode_steps=int(config.max_episode_steps),
        success_threshold=float(config.success_threshold),
        score="success",
        control_period=float(config.control_period),
        image_jacobian=None,
        extras={"frame": "ecm_rcm", "observation": "scope tip - goal (m, ECM RCM frame)"},
    )


class EcmReachTask(SimTask):
    name = "ecm-reach"

    def __init__(self, config: EcmReachConfig | None = None, meshcat=None, station_factory=None):
        config = config or EcmReachConfig()
        config.validate()
        super().__init__(config, task_spec(self.name, config), meshcat, station_factory)

    def _build(self, builder):
        c = self.config
        scene = SceneConfig(target="cube", include_tray=False, distractor_count=0)
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene)
        self.X_rcm_W = ecm_rcm_pose(self.plant_config).inverse()
        self.goal_low, self.goal_high = np.asarray(c.goal_low, float), np.asarray(c.goal_high, float)
        self.start_tip_W = start_tip(self.goal_low, self.goal_high)
        self.start_ecm_q = reach_joints(self.X_rcm_W @ self.start_tip_W)
        station = builder.AddSystem(
            self.station_factory(ecm_task_scenario(c, self.plant_config, self.start_ecm_q), self.meshcat)
        )
        self.station = station
        control = add_ecm_cartesian_control(builder, station, c.step_bound)
        self.ik, self.safety = control.ik, control.safety
        builder.ExportInput(control.increment_input, "action")
        task = builder.AddNamedSystem("ecm_reach_task", EcmReachTaskSystem(station.X_W_ecm_rcm, c.success_threshold))
        self.task_system = task
        builder.Connect(station.GetOutputPort("ecm_position_measured"), task.GetInputPort("ecm_position_measured"))
        builder.Connect(task.GetOutputPort("target_position"), station.GetInputPort("scene_target_position"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(task.GetOutputPort(name), name)
        hold_other_inputs(builder, station)  # the PSM and its jaw held where each reset parks them

    def _reset(self, rng):
        c = self.config
        for _ in range(_GOAL_TRIES):
            goal_W = rng.uniform(self.goal_low, self.goal_high)
            if np.linalg.norm(goal_W - self.start_tip_W) >= c.min_goal_distance:
                break
        else:  # validate() keeps most of the box beyond min_goal_distance
            raise RuntimeError(f"{self.name}: no goal {c.min_goal_distance} m from the start in {_GOAL_TRIES} draws")
        goal = self.X_rcm_W @ goal_W
        self.station.set_arm_positions(
            self.context, psm_q=np.asarray(c.park_psm_q, float), ecm_q=self.start_ecm_q, jaw=0.0
        )
        self.station.set_scene_poses(self.context, target=0.0)
        self.task_system.set_goal(self.context, goal)
        self._goal = goal

    def _extra_info(self) -> dict:
        return {"goal": self._goal.copy()}  # RCM frame, as the observation

    def observation_bounds(self):
        return np.full(3, -OBSERVATION_BOUND), np.full(3, OBSERVATION_BOUND)

    # Privileged state, for oracles and tests (RCM frame).
    def ecm_position(self) -> np.ndarray:
        return np.array(
            self.station.GetOutputPort("ecm_position_measured").Eval(self.station.GetMyContextFromRoot(self.context))
        )

    def tip(self) -> np.ndarray:
        return self.task_system.tip(self.ecm_position())

    def goal(self) -> np.ndarray:
        return self.task_system.goal(self.context)


class EcmReachOracle:
    """a = clip(-gain * (tip - goal)) per axis (SurRoL's oracle steps toward the goal too)."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        goal_error = self.task.tip() - self.task.goal()  # privileged: the true tip and goal
        return np.clip(-self.gain * goal_error, self.task.spec.low, self.task.spec.high)
