"""Augmentation of whole trials by random rotation and translation (paper Appendix C.1), and resampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .trial import Trial


@dataclass(frozen=True)
class AugmentConfig:
    """Defaults of `augment`. The paper gives no ranges; these are own choices."""

    copies: int = 4
    translation_std_m: float = 0.05
    max_rotation_rad: float = np.pi  # pi: uniformly random rotations; smaller: bounded about a random axis
    include_original: bool = True


def _random_rotations(rng: np.random.Generator, count: int, max_angle: float) -> Rotation:
    if max_angle >= np.pi:
        return Rotation.random(count, random_state=rng)
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(-max_angle, max_angle, size=count)
    return Rotation.from_rotvec(axes * angles[:, None])


def _moved_obstacle(trial: Trial, rotation: Rotation, translation) -> np.ndarray | None:
    """The trial's obstacle points rotated about its first point, then translated (None if it has none)."""
    if trial.obstacle is None:
        return None
    pivot = trial.position[0]
    return pivot + rotation.apply(trial.obstacle - pivot) + np.asarray(translation, dtype=float)


def transform_trial(trial: Trial, rotation: Rotation, translation, tag: str) -> Trial:
    """Rotate a whole trial about its first point, then translate it; orientation, force, torque and the
    obstacle's points move with it."""
    pivot = trial.position[0]
    position = pivot + rotation.apply(trial.position - pivot) + np.asarray(translation, dtype=float)
    orientation = None
    if trial.orientation is not None:
        xyzw = (rotation * Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]])).as_quat()
        orientation = xyzw[:, [3, 0, 1, 2]]
    force = None if trial.force is None else rotation.apply(trial.force)
    torque = None if trial.torque is None else rotation.apply(trial.torque)
    return trial.replace(
        position=position,
        orientation=orientation,
        force=force,
        torque=torque,
        obstacle=_moved_obstacle(trial, rotation, translation),
        source=f"{trial.source}#{tag}",
    )


def _stacked(trials, name: str, width: int) -> tuple[np.ndarray, np.ndarray]:
    """All trials' `name` arrays stacked (zeros where a trial has none) and which trials have one."""
    present = np.array([getattr(t, name) is not None for t in trials])
    blank = np.zeros((1, width))
    if name == "orientation":
        blank[0, 0] = 1.0
    stacked = np.concatenate(
        [getattr(t, name) if has else np.repeat(blank, len(t), axis=0) for t, has in zip(trials, present)]
    )
    return stacked, present


def augment(
    trials,
    rng: np.random.Generator,
    copies: int | None = None,
    config: AugmentConfig = AugmentConfig(),
) -> list[Trial]:
    """The originals (if `config.include_original`) followed by `copies` rotated and translated copies of each
    (copy c of trial i is the same as `transform_trial` with the c-th draw; all samples of one copy round are
    transformed in one batched call, which is what makes augmenting thousands of trials fast)."""
    count = config.copies if copies is None else int(copies)
    if count < 0:
        raise ValueError(f"copies: expected >= 0, got {count}")
    trials = [t for t in trials]
    out = list(trials) if config.include_original else []
    if count == 0 or not trials:
        return out
    rotations = _random_rotations(rng, len(trials) * count, config.max_rotation_rad)
    translations = rng.normal(0.0, config.translation_std_m, size=(len(trials) * count, 3))
    lengths = np.array([len(t) for t in trials])
    splits = np.cumsum(lengths)[:-1]
    pivots = np.repeat(np.stack([t.position[0] for t in trials]), lengths, axis=0)
    relative = np.concatenate([t.position for t in trials]) - pivots
    quaternions, has_orientation = _stacked(trials, "orientation", 4)
    rotations_of_tool = Rotation.from_quat(quaternions[:, [1, 2, 3, 0]])
    forces, has_force = _stacked(trials, "force", 3)
    torques, has_torque = _stacked(trials, "torque", 3)
    for copy in range(count):
        per_sample = np.repeat(np.arange(copy * len(trials), (copy + 1) * len(trials)), lengths)
        rotation = rotations[per_sample]
        position = np.split(pivots + rotation.apply(relative) + translations[per_sample], splits)
        orientation = np.split((rotation * rotations_of_tool).as_quat()[:, [3, 0, 1, 2]], splits)
        force = np.split(rotation.apply(forces), splits)
        torque = np.split(rotation.apply(torques), splits)
        for index, trial in enumerate(trials):
            draw = copy * len(trials) + index
            out.append(
                trial.replace(
                    position=position[index],
                    orientation=orientation[index] if has_orientation[index] else None,
                    force=force[index] if has_force[index] else None,
                    torque=torque[index] if has_torque[index] else None,
                    obstacle=_moved_obstacle(trial, rotations[draw], translations[draw]),
                    source=f"{trial.source}#aug{copy}",
                )
            )
    return out


def resample(trial: Trial, period: float) -> Trial:
    """The trial at a uniform `period` (s) from its first time stamp: linear interpolation for position,
    force and torque, spherical linear interpolation for orientation. The last sample is dropped if it
    falls past the end."""
    if not period > 0:
        raise ValueError(f"period: expected a positive number of seconds, got {period}")
    if len(trial) < 2:
        return trial
    times = trial.time[0] + np.arange(int(np.floor(trial.duration / period + 1e-9)) + 1) * period

    def interp(values):
        return np.stack([np.interp(times, trial.time, values[:, k]) for k in range(values.shape[1])], axis=1)

    orientation = None
    if trial.orientation is not None:
        slerp = Slerp(trial.time, Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]]))
        orientation = slerp(np.clip(times, trial.time[0], trial.time[-1])).as_quat()[:, [3, 0, 1, 2]]
    return trial.replace(
        time=times,
        position=interp(trial.position),
        orientation=orientation,
        force=None if trial.force is None else interp(trial.force),
        torque=None if trial.torque is None else interp(trial.torque),
        grip=None if trial.grip is None else np.interp(times, trial.time, trial.grip),
        # held is a state, not a quantity: the sample in force at each new time stamp
        held=None if trial.held is None else trial.held[np.searchsorted(trial.time, times, side="right") - 1],
    )
