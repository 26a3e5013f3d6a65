"""Typed configuration of the paper's three simulated tasks; every default lives here (a task's default
config: diagrams.tasks.registry).

Geometry comes from the station's defaults (dvrk_drake.plant): the PSM reaches over SurRoL's tray pad,
the ECM looks down at the table in front of it from about 0.15 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dvrk_drake.camera import CameraConfig
from dvrk_drake.kinematics import ECM_LIMITS, PSM_LIMITS
from dvrk_drake.plant import PlantConfig
from dvrk_drake.timing import ControlTiming
from dvrk_drake.validation import Range, check_fields
from dvrk_drake.vision import VisionConfig

MODES = ("kinematic", "multibody")
VISIONS = ("analytic", "rendered")

# Per-step bounds from the dVRK's move_jp speed limits (docs/sources.md):
# PSM: 4 mm per axis per 0.1 s step, 40 mm/s per axis and 69 mm/s for a full diagonal step (6.9 mm),
# inside the safety filter's 0.1 m/s tip cap (10 mm per tick, one tick per step, see
# psm_reach.py), so no step is ever clipped or split.
# ECM: 0.25 rad/s (SurRoL's effective 0.025 rad per 0.1 s step), under the ECM's 30 deg/s = 0.52 rad/s.
PSM_STEP_BOUND = 0.004  # m per step per axis
ECM_STEP_BOUND = 0.025  # rad per step, yaw and pitch
CONTROL_PERIOD = ControlTiming.control_period  # s per environment step
# Multibody plant step (SAP, implicit PD): 5 steps per control period, half the cost of 0.01 s.
# Measured: a full action step is tracked to 0.5 % (PSM tip, 6.9 mm diagonal) / 1.1 % (ECM, 0.025 rad)
# by the end of the step that commanded it (0.01 s: 0.02 % / 0.03 %).
MULTIBODY_TIME_STEP = 0.02
# Staleness limit of the safety filter, and tick offsets of the controllers: dvrk_drake.timing.
MEASUREMENT_TIMEOUT = ControlTiming.measurement_timeout
# Most distractor cubes: about as many 12 mm cubes, 30 mm apart, as the start view's table holds.
MAX_DISTRACTORS = 20
CONTROLLER_TICK_OFFSET = ControlTiming.ik_tick_offset


@dataclass
class PsmReachConfig:
    """PSM Reaching Gauze (paper C.2): put the jaw tip 5 mm above a gauze placed at random on the tray pad."""

    mode: str = "kinematic"
    control_period: float = CONTROL_PERIOD
    step_bound: float = PSM_STEP_BOUND
    max_episode_steps: int = 300
    success_threshold: float = 0.005  # m (paper C.2; the real protocol uses 0.003)
    terminate_on_success: bool = True
    goal_height: float = 0.005  # m above the gauze centre (SurRoL's 5 mm)
    gauze_margin: float = 0.005  # m kept between the gauze and the pad edge
    # Jaw-tip start (world, m): above the pad centre, 58 mm above the goal height like SurRoL's NeedleReach.
    start_tip_xyz: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.745])
    start_noise: float = 0.005  # m, uniform per axis around the start
    tool_yaw: float = 0.0  # rad; jaw frame = Rx(pi) Rz(tool_yaw): pointing straight down
    state_scale: float = 0.07  # m; about the mean start distance to the goal
    time_step: float = MULTIBODY_TIME_STEP  # s, multibody plant step
    # Once per control period each, in order: the IK (reads the action), then the safety filter (reads the
    # IK's new command), then the kinematic station's sample at P/2. Below time_step, so every multibody
    # plant step of the period but the first (at its start) tracks the filtered command.
    ik_tick_offset: float = CONTROLLER_TICK_OFFSET  # s
    filter_tick_offset: float = ControlTiming.filter_tick_offset  # s
    measurement_timeout: float = MEASUREMENT_TIMEOUT  # s, the safety filter's (see above)
    # The ECM camera looks at the tray; enabled only for rgb_array rendering (the task needs no image).
    camera: CameraConfig = field(default_factory=lambda: CameraConfig(width=320, height=240))

    def validate(self) -> None:
        _check_common(self, "PsmReachConfig")
        self.camera.validate()
        check_fields(self, "PsmReachConfig", PSM_RANGES)
        if not 0.0 < self.ik_tick_offset < self.filter_tick_offset < min(self.time_step, 0.5 * self.control_period):
            raise ValueError(
                f"PsmReachConfig.ik_tick_offset / filter_tick_offset: expected 0 < ik < filter < "
                f"min(time_step, control_period / 2) (the station samples at P/2), got "
                f"{self.ik_tick_offset!r} / {self.filter_tick_offset!r}"
            )
        if len(self.start_tip_xyz) != 3:
            raise ValueError(f"PsmReachConfig.start_tip_xyz: expected 3 finite numbers, got {self.start_tip_xyz!r}")
        start = np.asarray(Range(-3.0, 3.0, "m").check("PsmReachConfig.start_tip_xyz", self.start_tip_xyz))
        distance = float(np.linalg.norm(start - PSM_RCM))
        if distance > PSM_REACH:
            raise ValueError(
                f"PsmReachConfig.start_tip_xyz: {self.start_tip_xyz!r} is {distance:.3f} m from the PSM's remote "
                f"centre of motion {PSM_RCM.tolist()}; the instrument reaches {PSM_REACH:.3f} m at most"
            )
        if not -np.pi <= self.tool_yaw <= np.pi:
            raise ValueError(f"PsmReachConfig.tool_yaw: expected an angle in [-pi, pi] rad, got {self.tool_yaw!r}")


@dataclass
class EcmTrackConfig:
    """ECM Localizing Static Cube (moving=False) and Tracking Moving Cube (moving=True), paper C.2."""

    mode: str = "kinematic"
    vision: str = "analytic"  # 'analytic' (camera model) | 'rendered' (VTK + OpenCV)
    moving: bool = False
    control_period: float = CONTROL_PERIOD
    step_bound: float = ECM_STEP_BOUND
    max_episode_steps: int = 150
    success_threshold: float = 10.0  # px, in the image of `camera` (640x480 by default)
    terminate_on_success: bool = True
    history: int = 3  # frames in the observation (paper C.2)
    camera: CameraConfig = field(default_factory=CameraConfig)  # rendered when vision is 'rendered' or enabled
    vision_config: VisionConfig = field(default_factory=VisionConfig)
    start_ecm_q: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.12, 0.0])  # yaw, pitch, insertion, roll: home
    park_psm_q: list[float] = field(default_factory=lambda: [0.9, -0.6, 0.02, 0.0, 0.0, 0.0])  # PSM out of view
    distractor_count: int = 6  # green, yellow, blue, orange, purple, cyan
    distractor_min_distance: float = (
        0.03  # m between cube centres, so the 12 mm cubes do not hide each other in the start view
    )
    # Target placement: uniform on the table in the central `placement_fraction` of the start view.
    placement_fraction: float = 0.7
    # Moving target: closed path (SurRoL's ActiveTrack recipe, `trajectory.py`) inside the central `path_fraction` of the view.
    path_fraction: float = 0.6
    path_points: int = 2000
    points_per_step: int = 2  # "the cube advances twice" per environment step
    state_scale: float = 100.0  # px; about the mean start error at 640x480
    time_step: float = MULTIBODY_TIME_STEP  # s, multibody plant step
    measurement_timeout: float = MEASUREMENT_TIMEOUT  # s, the safety filter's (see above)
    # The safety filter and the task system (frame history, target motion) tick this long after each step
    # starts; the kinematic station samples at P/2 and rendered vision at 0.9 P.
    tick_offset: float = CONTROLLER_TICK_OFFSET  # s

    def validate(self) -> None:
        _check_common(self, "EcmTrackConfig")
        if not 0.0 < self.tick_offset < min(self.time_step, 0.5 * self.control_period):
            raise ValueError(
                f"EcmTrackConfig.tick_offset: expected a value in (0, min(time_step, control_period / 2)) "
                f"s, got {self.tick_offset!r}"
            )
        if self.vision not in VISIONS:
            raise ValueError(f"EcmTrackConfig.vision: expected one of {VISIONS}, got {self.vision!r}")
        check_fields(self, "EcmTrackConfig", ECM_RANGES)
        for name in ("placement_fraction", "path_fraction"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"EcmTrackConfig.{name}: expected a fraction in (0, 1], got {getattr(self, name)!r}")
        self.camera.validate()
        # In pixels of the configured image: a threshold past a quarter of it is met from the start.
        short_side, long_side = min(self.camera.width, self.camera.height), max(self.camera.width, self.camera.height)
        Range(0.5, 0.25 * short_side, "px").check("EcmTrackConfig.success_threshold", self.success_threshold)
        Range(1.0, float(long_side), "px").check("EcmTrackConfig.state_scale", self.state_scale)
        for name, (lower, upper) in (("start_ecm_q", ECM_LIMITS), ("park_psm_q", PSM_LIMITS)):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != lower.shape or not np.all((value >= lower) & (value <= upper)):
                raise ValueError(
                    f"EcmTrackConfig.{name}: expected {lower.size} joint values within the limits "
                    f"[{lower.tolist()}, {upper.tolist()}], got {getattr(self, name)!r}"
                )
        self.camera.validate()
        self.vision_config.validate()


# The physical ranges of the task fields (the safety filter's and the dVRK's limits, the pad's size); one table
# per embodiment, checked by dvrk_drake.validation.check_fields.
COMMON_RANGES = {
    "control_period": Range(1e-3, 1.0, "s"),
    "time_step": Range(1e-4, 0.1, "s"),
    "measurement_timeout": Range(1e-3, 10.0, "s"),
    "max_episode_steps": Range(1, 100_000, integer=True),
}
PSM_RANGES = {
    # Per axis per step; a step of 10 mm is the safety filter's tip cap (0.1 m/s over a 0.1 s tick).
    "step_bound": Range(1e-5, 0.01, "m"),
    # 0.1 mm (below the dVRK's repeatability nothing is met) to 30 mm (past that a reach is met at the start).
    "success_threshold": Range(1e-4, 0.03, "m"),
    "state_scale": Range(1e-3, 1.0, "m"),
    "goal_height": Range(0.0, 0.05, "m"),
    "gauze_margin": Range(0.0, 0.05, "m"),
    "start_noise": Range(0.0, 0.05, "m"),
    "ik_tick_offset": Range(0.0, 1.0, "s"),
    "filter_tick_offset": Range(0.0, 1.0, "s"),
}
ECM_RANGES = {
    "step_bound": Range(1e-5, 0.052, "rad"),  # the ECM's 30 deg/s over a 0.1 s step
    "history": Range(1, 3, integer=True),
    "path_points": Range(16, 100_000, integer=True),
    "points_per_step": Range(0, 1000, integer=True),
    "distractor_count": Range(0, MAX_DISTRACTORS, integer=True),
    "distractor_min_distance": Range(0.0, 0.1, "m"),
    "tick_offset": Range(0.0, 1.0, "s"),
}
# The PSM's remote centre of motion in the default station (dvrk_drake.plant) and the farthest its jaw tip
# gets from it over the joint limits (m).
PSM_RCM = np.asarray(PlantConfig().psm_mount.xyz, dtype=float)
PSM_REACH = 0.245  # 0.244 m sampled over the limits (kinematics.psm_jaw_tip)


def _check_common(config, what: str) -> None:
    if config.mode not in MODES:
        raise ValueError(f"{what}.mode: expected one of {MODES}, got {config.mode!r}")
    check_fields(config, what, COMMON_RANGES)
    if config.time_step > config.control_period:
        raise ValueError(
            f"{what}.time_step: {config.time_step} s is longer than control_period {config.control_period} s"
        )
