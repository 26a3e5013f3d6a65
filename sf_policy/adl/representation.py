"""The transferable space Z (paper App. D.1): f maps human and robot (s, a) into Z, g maps Z actions to the robot.

Z is goal-relative and scaled so that a typical start distance is about 1 on both sides.

Robot side (from the TaskSpec):
  state  z = (observation − observation_offset) / state_scale, per frame (PSM: tip − goal in m; ECM: three
         pixel centroids minus the image centre, oldest first);
  action PSM: z_a = Δp / state_scale (Cartesian increment, m);
         ECM: z_a = J·Δq / state_scale, with J = TaskSpec.image_jacobian = d(pixel)/d(yaw, pitch). Sign
         convention: a Z action is the motion of the target's pixel centroid that the joint increment causes
         (the change of the newest Z frame), the same meaning as a human Z action (the change of the
         goal-relative position). g is the exact inverse: Δq = J⁻¹ (z_a · state_scale) (least squares via the
         pseudo-inverse), then clipped to the task's per-step bound.
Human side (fitted by `Representation.fit` on the ADL trials, saved in `to_dict`):
  state  PSM: (p_t − p_goal) / human_scale with p_goal the trial's end point;
         ECM: the same, after projecting the trial onto its own principal plane (the two directions of
         largest spread; each axis signed so its largest component is positive), `history` frames stacked.
  human_scale: the median over trials of the start distance ‖p_0 − p_goal‖ (after projection for ECM), so
         a typical human start distance is 1 in Z, as the robot's state_scale makes a typical robot start 1.
  human_period_s: trials are resampled in time at this period so that the median human step in Z is
         `step_fraction_of_bound` (default 1/2) times the robot's per-step bound in Z (fitted by a few
         fixed-point iterations, since tremor makes the step length not quite proportional to the period).
Grasp tasks (TaskSpec.grasp: a PSM task with a jaw) add the ADL grasp channel to Z:
  state  (tip − sub-goal) / state_scale, then the grip (jaw aperture / its aperture at jaw command 1) and the
         held flag; the human side uses its own sub-goal, the position at the trial's next grasp or release
         event (Trial.held changing), the end point after the last one, so both sides are relative to what
         the hand or jaw goes for next; human_scale is then the median start distance to the first sub-goal.
  action (Δp / state_scale, grip commanded for the next step): the robot's jaw command c maps to the
         aperture fraction of the jaw angle c · jaw_open_angle (c <= 0: closed), the human's to the grip of
         its next sample; g inverts it.
Obstacle tasks (TaskSpec.obstacle: a PSM task with a no-go volume) add the ADL obstacle channel to Z:
  state  (tip − goal, tip − the obstacle's top centre, tip − its base centre) / state_scale; the human side
         (p − end point, p − top, p − base) / human_scale with the trial's object (Trial.obstacle). The three
         parts move together (an action is the point's displacement); the goal part alone is what the
         goal-distance rules (greedy-z) read.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..task_spec import TaskSpec
from .augment import resample
from .trial import Trial


@dataclass(frozen=True)
class RepresentationConfig:
    step_fraction_of_bound: float = 0.5  # human median step in Z = this × robot step bound in Z
    period_iterations: int = 4  # fixed-point iterations of the resampling period fit
    min_period_s: float = 1e-3
    max_period_s: float = 10.0


def robot_step_bound_z(task_spec: TaskSpec) -> float:
    """Radius of the largest ball (in Z) that every direction of robot step can reach within the bound.

    PSM: min_i bound_i / state_scale. ECM: the bound box maps through J to a parallelogram with half-edges
    c_k = J[:, k] b_k; its inscribed radius is |c_1 × c_2| / max(|c_1|, |c_2|)."""
    z_part = task_spec.action_dim - task_spec.extra_action_dim
    half = np.minimum(np.abs(task_spec.low), np.abs(task_spec.high))[:z_part]
    if task_spec.embodiment == "psm":
        return float(half.min() / task_spec.state_scale)
    jacobian = task_spec.image_jacobian_matrix()
    if jacobian is None or jacobian.shape != (2, 2):
        raise ValueError(
            f"TaskSpec.image_jacobian ({task_spec.name}): an ECM task needs a 2x2 image Jacobian, "
            f"got {task_spec.image_jacobian}"
        )
    c1, c2 = jacobian[:, 0] * half[0], jacobian[:, 1] * half[1]
    area = abs(c1[0] * c2[1] - c1[1] * c2[0])
    if area <= 1e-12:
        raise ValueError(f"TaskSpec.image_jacobian ({task_spec.name}): singular, {task_spec.image_jacobian}")
    return float(area / max(np.linalg.norm(c1), np.linalg.norm(c2)) / task_spec.state_scale)


def principal_plane(points: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal rows spanning the plane of largest spread; each row signed so that its largest
    component is positive (deterministic)."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt[:2].copy()
    if axes.shape[0] < 2:  # fewer than two points: any plane
        axes = np.eye(3)[:2]
    for k in range(2):
        if axes[k][np.argmax(np.abs(axes[k]))] < 0:
            axes[k] = -axes[k]
    return axes


def subgoal_positions(position: np.ndarray, held: np.ndarray) -> np.ndarray:
    """(T, 3): per sample, the position at the trial's next grasp or release event (the first later sample
    whose held flag differs from the one before it), or the end point after the last event."""
    events = np.flatnonzero(np.diff(held) != 0) + 1
    targets = np.append(events, len(position) - 1)
    # sample t aims at the first event index > t (an event sample already aims at the next one)
    which = np.searchsorted(events, np.arange(len(position)), side="right")
    return position[targets[which]]


class Representation:
    """f and g. Fit with `fit(trials, task_spec)` (returns self); save with `to_dict`, restore with `from_dict`."""

    def __init__(self, config: RepresentationConfig = RepresentationConfig()):
        self.config = config
        self.task_spec: TaskSpec | None = None
        self.human_scale: float | None = None
        self.human_period_s: float | None = None
        self.fit_report: dict = {}

    @classmethod
    def robot_side(cls, task_spec: TaskSpec) -> "Representation":
        """f and g on the robot side only (no human data fitted): for agents that never see ADL trials."""
        if not isinstance(task_spec, TaskSpec):
            raise ValueError(f"task_spec: expected a TaskSpec, got {type(task_spec).__name__}")
        representation = cls()
        representation.task_spec = task_spec
        return representation

    # ----- robot side -------------------------------------------------------------------------------
    def _spec(self) -> TaskSpec:
        if self.task_spec is None:
            raise ValueError("Representation: not fitted; call fit(trials, task_spec) or from_dict() first")
        return self.task_spec

    @property
    def grasp(self) -> dict | None:
        return self._spec().grasp

    @property
    def obstacle(self) -> dict | None:
        return self._spec().obstacle

    @property
    def position_dim(self) -> int:
        """Components of one frame's goal-relative position (PSM 3, ECM 2 per frame)."""
        return 3 if self._spec().embodiment == "psm" else 2

    @property
    def state_dim(self) -> int:
        return self._spec().z_observation_dim + (2 if self.grasp else 0) + (6 if self.obstacle else 0)

    @property
    def action_dim(self) -> int:
        return self.position_dim + (1 if self.grasp else 0)

    def newest_goal_offset(self, z_state) -> np.ndarray:
        """(..., position_dim): the newest frame's position relative to the goal (or sub-goal) in Z."""
        z_state = np.asarray(z_state, dtype=float)
        if self.grasp:
            return z_state[..., : self.position_dim]
        spec = self._spec()
        return z_state[..., spec.z_observation_dim - spec.frame_dim : spec.z_observation_dim]

    def _jaw_to_grip(self, command) -> np.ndarray:
        grasp = self.grasp
        half_open = 0.5 * grasp["jaw_open_angle"]
        return np.sin(half_open * np.clip(command, 0.0, 1.0)) / np.sin(half_open)

    def _grip_to_jaw(self, grip) -> np.ndarray:
        half_open = 0.5 * self.grasp["jaw_open_angle"]
        return np.arcsin(np.clip(grip, 0.0, 1.0) * np.sin(half_open)) / half_open

    @property
    def step_bound_z(self) -> float:
        return robot_step_bound_z(self._spec())

    def state_to_z(self, observation) -> np.ndarray:
        """f on robot observations: (..., observation_dim) → (..., z_observation_dim) in Z; a task's trailing
        context components (TaskSpec.context_dim) have no human counterpart and are left out."""
        spec = self._spec()
        observation = np.asarray(observation, dtype=float)
        if observation.shape[-1:] != (spec.observation_dim,):
            raise ValueError(
                f"observation: expected last dimension {spec.observation_dim} for {spec.name}, "
                f"got shape {observation.shape}"
            )
        z_dims = spec.z_observation_dim
        z = (observation[..., :z_dims] - spec.offset[:z_dims]) / spec.state_scale
        if spec.obstacle:
            top = observation[..., spec.obstacle["top_index"] : spec.obstacle["top_index"] + 3]
            base = top - np.asarray(spec.obstacle["base_offset"], dtype=float)
            return np.concatenate([z, top / spec.state_scale, base / spec.state_scale], axis=-1)
        grasp = spec.grasp
        if not grasp:
            return z
        grip = np.clip(observation[..., grasp["aperture_index"]] / grasp["open_aperture"], 0.0, 1.0)
        held = (observation[..., grasp["held_index"]] > 0.5).astype(float)
        return np.concatenate([z, grip[..., None], held[..., None]], axis=-1)

    def action_to_z(self, action) -> np.ndarray:
        """f on robot actions: (..., action_dim) in robot units → (..., Z action dim); trailing extra action
        components (TaskSpec.extra_action_dim: jaw, wrist) are left out."""
        spec = self._spec()
        action = np.asarray(action, dtype=float)
        if action.shape[-1:] != (spec.action_dim,):
            raise ValueError(
                f"action: expected last dimension {spec.action_dim} for {spec.name}, got shape {action.shape}"
            )
        increment = action[..., : spec.action_dim - spec.extra_action_dim]
        if spec.embodiment == "psm":
            z = increment / spec.state_scale
        else:
            z = increment @ spec.image_jacobian_matrix().T / spec.state_scale
        if not spec.grasp:
            return z
        grip = self._jaw_to_grip(action[..., spec.grasp["jaw_action_index"]])
        return np.concatenate([z, grip[..., None]], axis=-1)

    def z_to_action(self, z_action) -> np.ndarray:
        """g: (..., Z action dim) → the Z part of the robot action (the increment, its first action_dim −
        extra_action_dim components, then on a grasp task the jaw command), within the task's bounds."""
        spec = self._spec()
        z_action = np.asarray(z_action, dtype=float)
        if z_action.shape[-1:] != (self.action_dim,):
            raise ValueError(
                f"z_action: expected last dimension {self.action_dim} for {spec.name}, got shape {z_action.shape}"
            )
        if not np.isfinite(z_action).all():
            raise ValueError("z_action: contains NaN or Inf")
        scaled = z_action[..., : self.position_dim] * spec.state_scale
        if spec.embodiment == "psm":
            action = scaled
        else:
            action = scaled @ np.linalg.pinv(spec.image_jacobian_matrix()).T
        z_part = spec.action_dim - spec.extra_action_dim
        action = np.clip(action, spec.low[:z_part], spec.high[:z_part])
        if not spec.grasp:
            return action
        jaw = spec.grasp["jaw_action_index"]
        command = np.clip(self._grip_to_jaw(z_action[..., -1]), spec.low[jaw], spec.high[jaw])
        return np.concatenate([action, command[..., None]], axis=-1)

    def sample_z_actions(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """`count` Z actions of uniformly random robot actions within the bound (GPI candidates)."""
        spec = self._spec()
        z_part = spec.action_dim - spec.extra_action_dim
        extra = np.zeros((count, spec.extra_action_dim))
        if spec.grasp:
            jaw = spec.grasp["jaw_action_index"]
            extra[:, jaw - z_part] = rng.uniform(spec.low[jaw], spec.high[jaw], size=count)
        return self.action_to_z(
            np.concatenate([rng.uniform(spec.low[:z_part], spec.high[:z_part], size=(count, z_part)), extra], axis=1)
        )

    # ----- human side -------------------------------------------------------------------------------
    def _goal_relative_frames(self, position: np.ndarray) -> np.ndarray:
        relative = position - position[-1]
        if self._spec().embodiment == "psm":
            return relative
        return relative @ principal_plane(position).T

    @staticmethod
    def _resample_positions(time: np.ndarray, position: np.ndarray, period: float) -> np.ndarray:
        count = int(np.floor((time[-1] - time[0]) / period + 1e-9)) + 1
        times = time[0] + np.arange(count) * period
        return np.stack([np.interp(times, time, position[:, k]) for k in range(position.shape[1])], axis=1)

    def fit(self, trials, task_spec: TaskSpec) -> "Representation":
        if not isinstance(task_spec, TaskSpec):
            raise ValueError(f"task_spec: expected a TaskSpec, got {type(task_spec).__name__}")
        usable = [t for t in trials if len(t) >= 2]
        if not usable:
            raise ValueError("trials: no trial with at least two samples to fit the representation on")
        self.task_spec = task_spec
        bound = robot_step_bound_z(task_spec)
        if task_spec.grasp:
            self._require_channel(usable, "grasp")
        if task_spec.obstacle:
            self._require_channel(usable, "obstacle")
        frames = [self._goal_relative_frames(t.position) for t in usable]
        if task_spec.grasp:
            start = np.array([np.linalg.norm(t.position[0] - subgoal_positions(t.position, t.held)[0]) for t in usable])
        else:
            start = np.array([np.linalg.norm(f[0]) for f in frames])
        scale = float(np.median(start))
        if not scale > 0:
            raise ValueError("trials: the median start-to-end distance is zero; cannot fit a scale")
        target = self.config.step_fraction_of_bound * bound
        native_dt = float(np.median([t.sample_period for t in usable]))
        period = native_dt
        median_step = float("nan")
        for _ in range(self.config.period_iterations):
            steps = (
                np.concatenate(
                    [
                        np.linalg.norm(np.diff(self._resample_positions(t.time, f, period), axis=0), axis=1)
                        for t, f in zip(usable, frames)
                    ]
                )
                / scale
            )
            median_step = float(np.median(steps)) if steps.size else float("nan")
            if not median_step > 0:
                break
            period = float(np.clip(period * target / median_step, self.config.min_period_s, self.config.max_period_s))
        self.human_scale = scale
        self.human_period_s = period
        steps = (
            np.concatenate(
                [
                    np.linalg.norm(np.diff(self._resample_positions(t.time, f, period), axis=0), axis=1)
                    for t, f in zip(usable, frames)
                ]
            )
            / scale
        )
        self.fit_report = {
            "trials": len(usable),
            "median_start_distance_m": scale,
            "native_sample_period_s": native_dt,
            "robot_step_bound_z": bound,
            "target_median_step_z": target,
            "median_step_z": float(np.median(steps)) if steps.size else float("nan"),
            "fraction_steps_over_bound": float(np.mean(steps > bound)) if steps.size else 0.0,
            "time_scale_robot_over_human": task_spec.control_period / period,
        }
        return self

    # channel: (Trial property that says a trial carries it, what it is, what the task maps it onto, the
    # activities to use)
    _CHANNELS = {
        "grasp": ("has_grasp", "grasp channel (Trial.grip, Trial.held)", "jaw", "that grasp", "pick-place"),
        "obstacle": (
            "has_obstacle",
            "obstacle channel (Trial.obstacle)",
            "no-go volume",
            "that pass over an object",
            "over-object",
        ),
    }

    def _require_channel(self, trials, channel: str) -> None:
        carries, what, onto, activities, set_name = self._CHANNELS[channel]
        missing = [t.source for t in trials if not getattr(t, carries)]
        if missing:
            raise ValueError(
                f"trials: task {self._spec().name!r} maps the ADL {what} onto its {onto}, but {len(missing)} "
                f"trial(s) carry none, e.g. {missing[0]}; use activities {activities} (the built-in set {set_name!r})"
            )

    def human_grasp_frames(self, trial: Trial) -> tuple[np.ndarray, np.ndarray]:
        """A grasp trial in Z, one row per robot step: (frames (T, 5): position − sub-goal (scaled), grip, held;
        offsets (T, 3): (sub-goal − end point) / human_scale, so frames[:, :3] + offsets is end-relative)."""
        self._require_channel([trial], "grasp")
        steps = resample(trial, self.human_period_s) if len(trial) >= 2 else trial
        subgoal = subgoal_positions(steps.position, steps.held)
        frames = np.concatenate(
            [(steps.position - subgoal) / self.human_scale, steps.grip[:, None], steps.held[:, None]], axis=1
        )
        return frames, (subgoal - steps.position[-1]) / self.human_scale

    def human_frames(self, trial: Trial, in_plane_rotation: float = 0.0) -> np.ndarray:
        """A human trial in Z, one row per robot step: resampled at human_period_s, goal-relative to its end
        point (a grasp task: see `human_grasp_frames`; an obstacle task: (p − end, p − top, p − base), 9
        columns), projected (ECM) and scaled; ECM frames optionally rotated in the image plane."""
        spec = self._spec()
        if spec.grasp:
            return self.human_grasp_frames(trial)[0]
        if spec.obstacle:
            self._require_channel([trial], "obstacle")
        if len(trial) < 2:
            return np.zeros((len(trial), self.state_dim if spec.obstacle else spec.frame_dim))
        position = self._resample_positions(trial.time, trial.position, self.human_period_s)
        frames = self._goal_relative_frames(position) / self.human_scale
        if spec.obstacle:  # (p - end, p - top, p - base), all scaled alike
            base, top = trial.obstacle
            return np.concatenate(
                [frames, (position - top) / self.human_scale, (position - base) / self.human_scale], 1
            )
        if in_plane_rotation and spec.embodiment == "ecm":
            c, s = np.cos(in_plane_rotation), np.sin(in_plane_rotation)
            frames = frames @ np.array([[c, -s], [s, c]]).T
        return frames

    # ----- checkpoints ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        spec = self._spec()
        spec_dict = asdict(spec)
        for key, value in spec_dict.items():
            if isinstance(value, tuple):
                spec_dict[key] = list(value)
        return {
            "kind": "dvrk-sf/representation",
            "version": 1,
            "config": asdict(self.config),
            "task_spec": spec_dict,
            "human_scale_m": self.human_scale,
            "human_period_s": self.human_period_s,
            "ecm_projection": "principal-plane per trial",
            "fit": dict(self.fit_report),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "Representation":
        if not isinstance(data, dict) or data.get("kind") != "dvrk-sf/representation":
            raise ValueError(
                "from_dict: expected a dict written by Representation.to_dict (key 'kind' == 'dvrk-sf/representation')"
            )
        for key in ("config", "task_spec", "human_scale_m", "human_period_s"):
            if key not in data:
                raise ValueError(f"from_dict: missing key {key!r}")
        spec_fields = dict(data["task_spec"])
        for key, value in spec_fields.items():
            if isinstance(value, list):
                spec_fields[key] = tuple(value)
        representation = cls(RepresentationConfig(**data["config"]))
        representation.task_spec = TaskSpec(**spec_fields)
        representation.human_scale = float(data["human_scale_m"])
        representation.human_period_s = float(data["human_period_s"])
        representation.fit_report = dict(data.get("fit", {}))
        return representation
