"""Retargeting: one ADL trial mapped onto a robot episode's start and goal (docs/contracts.md, "Retargeting").

A trial's tool path keeps its shape; only where it starts and ends, its size and its heading change:

1. The trial is resampled at the control period (`augment.resample`), its own time kept.
2. Its end anchor is its last sample, unless that lies nearer its start than half the trial's largest
   excursion from the start (a stroke that comes back, a stir), in which case the anchor is the sample of
   the largest excursion and the trial is cut there. A trial with a grasp channel is split at its first
   held sample into a reach (start -> grasp) and a carry (grasp -> its last held sample), each a segment.
3. Each segment gets a similarity map that keeps the vertical axis: rotate about the vertical so that the
   segment's horizontal start -> anchor direction points along the robot's, scale by the ratio of the
   robot's 3-D start -> end distance to the segment's, translate its start onto the robot's.
4. The similarity lands the anchor on the robot's end only when the two elevations agree. End rule
   `"step"` (the default): the robot's end is appended as the segment's last waypoint, so the follower
   goes there from wherever the mapped anchor fell. End rule `"blend"` (a sensitivity variant): what is left
   between the mapped anchor and the robot's end is added in linearly along the mapped arc length, so the
   path itself ends on the robot's end.
5. Points below `floor` (the lowest height the tool may take, in the robot frame) are lifted onto it.

Nothing here reads a reward, the task or the robot; the same rule serves every data set (human, non-human
and recorded alike). `RetargetedPath.jaw` is the trial's grip channel as the PSM jaw command in [-1, 1]
(1 open, -1 closed on the object), None when the trial has none. With end rule "step" the reach's grasp
waypoint is appended after the mapped reach, so the jaw stays open along the reach and takes the trial's grip
at its grasp instant from that waypoint on (the human closes the hand where the object is, and so does the
robot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .augment import resample
from .trial import Trial

# A start -> end distance below this (m) has no direction or scale to map.
MIN_EXTENT = 1e-6
# The end anchor moves to the largest excursion when the last sample is nearer the start than this fraction
# of it.
RETURN_FRACTION = 0.5
END_RULES = ("step", "blend")


@dataclass(frozen=True)
class RetargetedPath:
    """Waypoints in the robot's frame, one per control period (the first is the robot's start), and per
    segment the map that made them."""

    position: np.ndarray  # (N, 3) m
    jaw: np.ndarray | None  # (N,) jaw command in [-1, 1], or None
    grasp_index: int | None  # the waypoint at the grasp point (two-segment paths), or None
    scales: tuple  # per segment: robot distance / trial distance
    yaws: tuple  # per segment: rotation about the vertical (rad)
    source: str

    def __len__(self) -> int:
        return int(self.position.shape[0])


def _end_anchor(points: np.ndarray) -> int:
    """Index of the segment's end anchor (rule 2)."""
    excursion = np.linalg.norm(points - points[0], axis=1)
    largest = int(np.argmax(excursion))
    if excursion[-1] >= RETURN_FRACTION * excursion[largest]:
        return len(points) - 1
    return largest


def grasp_split(held) -> tuple[int, int] | None:
    """(first held sample, last held sample) of a grasp channel that reaches before it holds and holds for more
    than one sample (a reach and a carry to map), else None."""
    samples = np.flatnonzero(np.asarray(held) > 0.5)
    if samples.size == 0 or samples[0] == 0 or samples[-1] <= samples[0]:
        return None
    return int(samples[0]), int(samples[-1])


def _jaw_along(jaw: np.ndarray, count: int) -> np.ndarray:
    """The segment's jaw channel for its `count` waypoints: an appended end waypoint keeps the last value."""
    return np.concatenate([jaw, np.repeat(jaw[-1:], count - len(jaw))])


def _heading(vector: np.ndarray) -> float:
    horizontal = vector[:2]
    return float(np.arctan2(horizontal[1], horizontal[0])) if np.linalg.norm(horizontal) > MIN_EXTENT else 0.0


def map_segment(points: np.ndarray, start, end, end_rule: str = "step") -> tuple[np.ndarray, float, float]:
    """`points` (M, 3) mapped with the first on `start`, ending on `end` by `end_rule` (rules 3 and 4);
    returns (waypoints, scale, yaw)."""
    if end_rule not in END_RULES:
        raise ValueError(f"end_rule: expected one of {END_RULES}, got {end_rule!r}")
    points = np.asarray(points, dtype=float)
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    if len(points) < 2:
        return np.stack([start, end]), 1.0, 0.0
    trial_span, robot_span = points[-1] - points[0], end - start
    trial_extent, robot_extent = float(np.linalg.norm(trial_span)), float(np.linalg.norm(robot_span))
    if trial_extent < MIN_EXTENT:
        raise ValueError(f"segment: its start and end anchor are {trial_extent:.2e} m apart; nothing to scale")
    yaw = _heading(robot_span) - _heading(trial_span)
    scale = robot_extent / trial_extent
    c, s = np.cos(yaw), np.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    mapped = start + scale * (points - points[0]) @ rotation.T
    if end_rule == "step":
        return np.concatenate([mapped, end[None]]), float(scale), float(yaw)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(mapped, axis=0), axis=1))])
    fraction = arc / arc[-1] if arc[-1] > MIN_EXTENT else np.linspace(0.0, 1.0, len(mapped))
    mapped = mapped + np.outer(fraction, end - mapped[-1])
    return mapped, float(scale), float(yaw)


def retarget_trial(
    trial: Trial, start, goal, period: float, grasp_point=None, floor: float | None = None, end_rule: str = "step"
):
    """`trial` as a `RetargetedPath` from the robot's `start` to its `goal` (m, one frame), sampled every
    `period` s; `grasp_point`: where the robot grasps (a grasp task), which the trial's first held sample maps
    onto (the trial must have a grasp channel); `floor`: the lowest height a waypoint may have; `end_rule`:
    how a segment ends on the robot's end (rule 4)."""
    if not isinstance(trial, Trial):
        raise ValueError(f"trial: expected a sf_policy.adl.Trial, got {type(trial).__name__}")
    start, goal = np.asarray(start, dtype=float).reshape(3), np.asarray(goal, dtype=float).reshape(3)
    for name, value in (("start", start), ("goal", goal)):
        if not np.isfinite(value).all():
            raise ValueError(f"{name}: expected a finite point (m), got {value.tolist()}")
    sampled = resample(trial, period)
    points = sampled.position
    jaw = None if sampled.grip is None else np.clip(2.0 * sampled.grip - 1.0, -1.0, 1.0)
    if grasp_point is None:
        anchor = _end_anchor(points)
        position, scale, yaw = map_segment(points[: anchor + 1], start, goal, end_rule)
        scales, yaws, grasp_index = (scale,), (yaw,), None
        jaw = None if jaw is None else _jaw_along(jaw[: anchor + 1], len(position))
    else:
        if sampled.held is None:
            raise ValueError(f"trial ({trial.source}): a grasp task needs a trial with a grasp channel (grip, held)")
        split = grasp_split(sampled.held)
        if split is None:
            raise ValueError(
                f"trial ({trial.source}): expected a reach before its first held sample and a carry after it"
            )
        grasp_index, release = split
        grasp_point = np.asarray(grasp_point, dtype=float).reshape(3)
        reach, reach_scale, reach_yaw = map_segment(points[: grasp_index + 1], start, grasp_point, end_rule)
        carry, carry_scale, carry_yaw = map_segment(points[grasp_index : release + 1], grasp_point, goal, end_rule)
        position = np.concatenate([reach, carry[1:]])
        scales, yaws = (reach_scale, carry_scale), (reach_yaw, carry_yaw)
        if end_rule == "step":
            # The grasp waypoint is appended after the mapped reach: the jaw closes there, not on the way.
            reach_jaw = np.append(np.ones(len(reach) - 1), jaw[grasp_index])
        else:
            reach_jaw = jaw[: grasp_index + 1]
        jaw = np.concatenate([reach_jaw, _jaw_along(jaw[grasp_index : release + 1], len(carry))[1:]])
        grasp_index = len(reach) - 1
    if floor is not None:
        position = position.copy()
        position[:, 2] = np.maximum(position[:, 2], float(floor))
    return RetargetedPath(position, jaw, grasp_index, scales, yaws, trial.source)
