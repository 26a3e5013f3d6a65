"""What ``dvrk-sf real`` reads from its YAML file (`RealConfig`, see docs/lab.example.yaml): the rig as a
`DvrkScenario` (driver, timing, mounts, camera), the policy and each real task's protocol options; every
default lives here, every value is checked at load (`load_real_config`) before any arm is enabled."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from diagrams.tasks import ECM_STEP_BOUND, PSM_STEP_BOUND, PsmReachConfig
from diagrams.tasks.psm_reach import PAD_SIZE_XY
from dvrk_drake import kinematics, urdf_builder
from dvrk_drake.camera_input import GAUZE, BlobDetectorConfig
from dvrk_drake.plant import SceneConfig
from dvrk_drake.scenario import CrtkDriver, DvrkScenario, SimulatedDriver
from dvrk_drake.yaml_config import load_validated

GAUZE_SOURCES = ("planned", "operator", "camera")
POLICIES = ("oracle", "sf-gpi")


def _sim_gauze_z() -> float:
    """Height of the gauze centre on the simulated tray pad (world, m)."""
    return SceneConfig(target="gauze", include_tray=True).pad_top_z + 0.5 * urdf_builder.GAUZE_SIZE[2]


def _sim_gauze_area() -> list[float]:
    """[x_min, x_max, y_min, y_max] (world, m) of gauze centres on the simulated pad, 5 mm from its edge."""
    tray = np.asarray(SceneConfig().tray_xyz, float)
    half = 0.5 * np.asarray(PAD_SIZE_XY) - 0.5 * np.asarray(urdf_builder.GAUZE_SIZE[:2]) - 0.005
    return [float(tray[0] - half[0]), float(tray[0] + half[0]), float(tray[1] - half[1]), float(tray[1] + half[1])]


@dataclass
class DetectorOptions:
    """HSV window of a blob detector (OpenCV ranges: H 0-179, S and V 0-255); to be tuned on the real scene."""

    hsv_lower: list[int] = field(default_factory=lambda: list(GAUZE.hsv_lower))
    hsv_upper: list[int] = field(default_factory=lambda: list(GAUZE.hsv_upper))
    min_area: float = GAUZE.min_area
    open_kernel: int = GAUZE.open_kernel

    def detector(self, where: str) -> BlobDetectorConfig:
        try:
            return BlobDetectorConfig(
                tuple(self.hsv_lower), tuple(self.hsv_upper), float(self.min_area), int(self.open_kernel)
            ).validate()
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None


def _blue_label() -> DetectorOptions:
    default = BlobDetectorConfig()
    return DetectorOptions(list(default.hsv_lower), list(default.hsv_upper), default.min_area, default.open_kernel)


@dataclass
class PsmGraspOptions:
    """PSM reach then grasp (C.3); every default in one place."""

    gauze_count: int = 8  # gauze positions (C.3)
    attempts: int = 6  # attempts per position (C.3)
    max_steps: int = 200  # steps per attempt (C.3)
    success_threshold: float = 0.003  # m, jaw tip to gauze centre after the close (Fig. 9 caption)
    grasp_distance: float = 0.003  # m, the "target area suitable for grasping"; C.3 gives no size
    goal_height: float = 0.0  # m above the gauze centre the policy reaches for
    jaw_open: float = math.radians(60.0)  # rad, dvrk_python jaw.open() default
    jaw_closed: float = math.radians(-20.0)  # rad, dvrk_python jaw.close()
    jaw_rest: float = 0.0  # rad, jaw while reaching
    jaw_steps: int = 5  # control steps a jaw motion may go without closing in on its goal
    release_after_grasp: bool = True  # open again after the attempt, so the arm leaves the gauze behind
    gauze_source: str = "planned"  # planned | operator | camera (module docstring)
    gauze_z: float = field(default_factory=_sim_gauze_z)  # m, world height of the gauze centre
    gauze_area: list[float] = field(default_factory=_sim_gauze_area)  # x_min, x_max, y_min, y_max (m) for 'planned'
    prompt_between_attempts: bool = False  # ask the operator to put the gauze back after every attempt
    start_tip_xyz: list[float] = field(default_factory=lambda: list(PsmReachConfig().start_tip_xyz))
    start_noise: float = PsmReachConfig.start_noise
    tool_yaw: float = PsmReachConfig.tool_yaw
    step_bound: float = PSM_STEP_BOUND
    detector: DetectorOptions = field(default_factory=DetectorOptions)  # for gauze_source 'camera'

    def validate(self, where: str = "psm_grasp") -> "PsmGraspOptions":
        _positive_ints(self, where, ("gauze_count", "attempts", "max_steps", "jaw_steps"))
        if self.gauze_source not in GAUZE_SOURCES:
            raise ValueError(f"{where}.gauze_source: expected one of {GAUZE_SOURCES}, got {self.gauze_source!r}")
        low, high = kinematics.PSM_JAW_LIMITS
        for name in ("jaw_open", "jaw_closed", "jaw_rest"):
            if not low <= getattr(self, name) <= high:
                raise ValueError(
                    f"{where}.{name}: expected a jaw angle in [{low:.4g}, {high:.4g}] rad, got {getattr(self, name)!r}"
                )
        if not self.jaw_closed < self.jaw_open:
            raise ValueError(f"{where}.jaw_closed ({self.jaw_closed}) must be below jaw_open ({self.jaw_open})")
        area = np.asarray(self.gauze_area, float)
        if area.shape != (4,) or not np.all(np.abs(area) <= _WORKSPACE) or area[0] > area[1] or area[2] > area[3]:
            raise ValueError(
                f"{where}.gauze_area: expected [x_min, x_max, y_min, y_max] (m, world, each within "
                f"+-{_WORKSPACE} m), got {self.gauze_area!r}"
            )
        tip = np.asarray(self.start_tip_xyz, float)
        if tip.shape != (3,) or not np.all(np.abs(tip) <= _WORKSPACE):
            raise ValueError(
                f"{where}.start_tip_xyz: expected 3 numbers (m, world, each within +-{_WORKSPACE} m), "
                f"got {self.start_tip_xyz!r}"
            )
        _in_range(self, where, "gauze_z", -_WORKSPACE, _WORKSPACE, "m (world height of the gauze centre)")
        _in_range(self, where, "start_noise", 0.0, 0.05, "m")
        _in_range(self, where, "goal_height", 0.0, 0.1, "m")
        _in_range(self, where, "tool_yaw", -math.pi, math.pi, "rad")
        _in_range(self, where, "success_threshold", 1e-4, 0.05, "m")
        _in_range(self, where, "grasp_distance", 1e-4, 0.05, "m")
        _in_range(self, where, "step_bound", 1e-5, 0.01, "m per step")
        self.detector.detector(f"{where}.detector")
        return self

    def reach_config(self, rig: DvrkScenario) -> PsmReachConfig:
        """The simulated task's configuration with this protocol's numbers and the rig's timing (and, on a
        simulated rig, its mode)."""
        timing = rig.timing
        mode = rig.driver.mode if isinstance(rig.driver, SimulatedDriver) else PsmReachConfig.mode
        return PsmReachConfig(
            mode=mode,
            control_period=timing.control_period,
            step_bound=self.step_bound,
            max_episode_steps=self.max_steps,
            success_threshold=self.success_threshold,
            terminate_on_success=False,
            goal_height=self.goal_height,
            start_tip_xyz=list(self.start_tip_xyz),
            start_noise=self.start_noise,
            tool_yaw=self.tool_yaw,
            ik_tick_offset=timing.ik_tick_offset,
            filter_tick_offset=timing.filter_tick_offset,
            measurement_timeout=timing.measurement_timeout,
            time_step=min(PsmReachConfig.time_step, timing.control_period),
        )


@dataclass
class EcmLocalizeOptions:
    """ECM localise gauze (C.3, Fig. 10)."""

    trials: int = 10
    max_steps: int = 150  # the simulated task's episode length; C.3 gives none
    success_threshold: float = 25.0  # px (C.3: <= 25)
    start_ecm_q: list[float] = field(default_factory=lambda: list(kinematics.ECM_HOME))
    start_offset: float = 0.1  # rad: yaw and pitch drawn uniformly +- this around start_ecm_q
    prompt_each_trial: bool = True  # ask the operator to move the gauze before every trial
    step_bound: float = ECM_STEP_BOUND
    # d(pixel)/d(yaw, pitch), 4 numbers row-major; empty = from the camera model at start_ecm_q; calibrate on the rig.
    image_jacobian: list[float] = field(default_factory=list)
    detector: DetectorOptions = field(default_factory=DetectorOptions)

    def validate(self, where: str = "ecm_localize"):
        _positive_ints(self, where, ("trials", "max_steps"))
        _check_ecm_common(self, where)
        return self


@dataclass
class EcmTrackToolOptions:
    """ECM track a moving tool with a coloured label (C.3, Fig. 11)."""

    runs: int = 3
    steps: int = 800  # the simulated tracking task's length; C.3 gives none
    success_threshold: float = 25.0  # px; a frame counts as tracked below it (as in simulation)
    start_ecm_q: list[float] = field(default_factory=lambda: list(kinematics.ECM_HOME))
    start_offset: float = 0.0
    prompt_each_trial: bool = True  # ask the operator to start moving the tool before every run
    step_bound: float = ECM_STEP_BOUND
    image_jacobian: list[float] = field(default_factory=list)
    detector: DetectorOptions = field(default_factory=_blue_label)

    def validate(self, where: str = "ecm_track"):
        _positive_ints(self, where, ("runs", "steps"))
        _check_ecm_common(self, where)
        return self


@dataclass
class PolicyOptions:
    kind: str = "oracle"  # oracle (scripted, observation only) | sf-gpi (pretrained checkpoint)
    checkpoint: str = ""  # sf-gpi: checkpoint path (relative paths: to the config file's folder)
    gain: float = 1.0  # oracle: fraction of the observed error corrected per step
    learn_online: bool = True  # sf-gpi: regress the reward weights online (Algorithm 1)

    def validate(self, where: str = "policy"):
        if self.kind not in POLICIES:
            raise ValueError(f"{where}.kind: expected one of {POLICIES}, got {self.kind!r}")
        if self.kind == "sf-gpi" and not self.checkpoint:
            raise ValueError(f"{where}.checkpoint: the sf-gpi policy needs a checkpoint path")
        _in_range(self, where, "gain", 1e-3, 10.0, "(fraction of the error corrected per step)")
        return self


@dataclass
class RealConfig:
    """What ``dvrk-sf real`` reads from its YAML file; every default in one place."""

    # The rig: driver (CRTK arms, or simulated: the same protocol in simulation), timing, mounts, camera.
    scenario: DvrkScenario = field(default_factory=lambda: DvrkScenario(driver=CrtkDriver()))
    policy: PolicyOptions = field(default_factory=PolicyOptions)
    psm_grasp: PsmGraspOptions = field(default_factory=PsmGraspOptions)
    ecm_localize: EcmLocalizeOptions = field(default_factory=EcmLocalizeOptions)
    ecm_track: EcmTrackToolOptions = field(default_factory=EcmTrackToolOptions)
    seed: int = 0
    realtime_rate: float = 1.0  # Simulator target real-time rate; 1.0 on a real robot
    run_root: str = "runs/real"  # run folders go here (relative paths: to the working directory)
    fsync: bool = True  # fsync the log at each episode end

    def validate(self) -> "RealConfig":
        self.policy.validate()
        self.psm_grasp.validate()
        self.ecm_localize.validate()
        self.ecm_track.validate()
        _in_range(self, "RealConfig", "realtime_rate", 0.01, 10.0, "(1.0 = real time)")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**32:
            raise ValueError(f"seed: expected an integer in [0, 2**32), got {self.seed!r}")
        try:  # last: its final check (the streamers named) must not hide another field's error
            self.scenario.validate()
        except ValueError as error:
            raise ValueError(f"scenario.{error}") from None
        return self


# Largest coordinate (m) a world position in the lab may have; far beyond any dVRK's reach.
_WORKSPACE = 2.0
# Most trials, attempts or steps a protocol may ask for (a typo guard: the paper's largest is 800 steps).
_MAX_COUNT = 100000


def _positive_ints(options, where, names):
    for name in names:
        value = getattr(options, name)
        if not (isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= _MAX_COUNT):
            raise ValueError(f"{where}.{name}: expected an integer in [1, {_MAX_COUNT}], got {value!r}")


def _in_range(options, where, name, low, high, unit):
    """ValueError unless ``options.<name>`` is a finite number in [low, high] (NaN and inf fail)."""
    value = getattr(options, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise ValueError(f"{where}.{name}: expected a finite number in [{low:g}, {high:g}] {unit}, got {value!r}")


def _check_ecm_common(options, where):
    q = np.asarray(options.start_ecm_q, float)
    lower, upper = kinematics.ECM_LIMITS
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.any(q < lower) or np.any(q > upper):
        raise ValueError(f"{where}.start_ecm_q: expected 4 joints within the ECM limits, got {options.start_ecm_q!r}")
    _in_range(options, where, "start_offset", 0.0, 0.5, "rad")
    _in_range(options, where, "success_threshold", 1.0, 1000.0, "px")
    _in_range(options, where, "step_bound", 1e-4, 0.2, "rad per step")
    if options.image_jacobian and (
        len(options.image_jacobian) != 4
        or not np.all(np.isfinite(options.image_jacobian))
        or abs(np.linalg.det(np.reshape(options.image_jacobian, (2, 2)))) < 1e-9
    ):
        raise ValueError(
            f"{where}.image_jacobian: expected empty or 4 numbers of an invertible 2x2, got {options.image_jacobian!r}"
        )
    options.detector.detector(f"{where}.detector")


def load_real_config(path=None, *, data: str | None = None) -> RealConfig:
    """RealConfig from a YAML file (or YAML text); a bad or unknown field raises ValueError naming it."""
    return load_validated(RealConfig, path, data=data)
