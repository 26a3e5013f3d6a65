"""Non-human motion at human speeds: the `sf-gpi-nonhuman` control's pretraining data.

Every trial copies one built-in human trial's time stamps, start point and mean speed (path length over
duration; at random waypoints the sampling cuts corners, within about 2 %), so the two sets differ only in the shape of the motion, not in its scale or tempo. Three
kinds, one "activity" each, so the control has as many modules as the human set it is compared with:

* ``brownian-walk``: a 3-D Brownian path (independent Gaussian increments), rescaled to the human
  trial's path length;
* ``straight-line``: constant velocity along one random direction;
* ``random-waypoints``: constant speed along straight segments between three uniformly random waypoints.

None has the structure of purposeful human movement (bell-shaped speed profiles, the two-thirds power
law, a pause at contact); that is the point of the control. A human trial's grasp channel (grip and held,
`Trial`) is copied unchanged, so the control closes and opens at the human's times but not where the human
reached for the object; likewise a human trial's obstacle (Trial.obstacle) is copied, so the control's
trials start where the human's did beside the same object but do not move over it. Same seed, same
trajectories.
"""

from __future__ import annotations

import numpy as np

from .trial import Dataset, Trial

NONHUMAN_ACTIVITIES = ("brownian-walk", "straight-line", "random-waypoints")
WAYPOINTS = 3


def _unit(rng: np.random.Generator) -> np.ndarray:
    direction = rng.normal(size=3)
    return direction / np.linalg.norm(direction)


def _constant_speed_along(points: np.ndarray, times: np.ndarray, length: float) -> np.ndarray:
    """Positions at `times` moving at constant speed along the polyline `points`, scaled to path `length`."""
    segment = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(segment)])
    if arc[-1] <= 0:
        return np.repeat(points[:1], len(times), axis=0)
    points = points[0] + (points - points[0]) * (length / arc[-1])
    arc = arc * (length / arc[-1])
    travelled = (times - times[0]) / max(times[-1] - times[0], 1e-12) * arc[-1]
    return np.stack([np.interp(travelled, arc, points[:, k]) for k in range(3)], axis=1)


def nonhuman_trial(kind: str, human: Trial, rng: np.random.Generator) -> Trial:
    """A trial of `kind` with `human`'s time stamps, start point and path length (so its mean speed)."""
    times = human.time
    length = float(np.linalg.norm(np.diff(human.position, axis=0), axis=1).sum())
    start = human.position[0]
    count = len(times)
    if kind == "brownian-walk":
        steps = rng.normal(size=(max(count - 1, 1), 3)) * np.sqrt(np.diff(times) if count > 1 else [1.0])[:, None]
        walked = np.linalg.norm(steps, axis=1).sum()
        path = np.concatenate([[np.zeros(3)], np.cumsum(steps * (length / max(walked, 1e-12)), axis=0)])[:count]
        position = start + path
    elif kind == "straight-line":
        position = start + _constant_speed_along(np.stack([np.zeros(3), _unit(rng)]), times, length)
    elif kind == "random-waypoints":
        points = np.concatenate([[np.zeros(3)], rng.uniform(-1.0, 1.0, size=(WAYPOINTS, 3))])
        position = start + _constant_speed_along(points, times, length)
    else:
        raise ValueError(f"kind: expected one of {NONHUMAN_ACTIVITIES}, got {kind!r}")
    orientation = None if human.orientation is None else np.repeat(human.orientation[:1], count, axis=0)
    return Trial(
        time=times.copy(),
        position=position,
        orientation=orientation,
        force=None,
        torque=None,
        activity=kind,
        source=f"nonhuman:{kind} (timing of {human.source})",
        grip=None if human.grip is None else human.grip.copy(),
        held=None if human.held is None else human.held.copy(),
        obstacle=None if human.obstacle is None else human.obstacle.copy(),
    )


def nonhuman_dataset(human: Dataset, seed: int = 0) -> Dataset:
    """One trial of each non-human kind per trial of `human` (all its activities, in order), matched in
    timing, start and path length; the kinds are spread evenly, so each has as many trials as one human
    activity when `human` has as many activities as there are kinds."""
    rng = np.random.default_rng([seed, 404])
    trials = human.all_trials()
    if not trials:
        raise ValueError(f"human: dataset {human.source} holds no trials to match")
    by_kind = {kind: [] for kind in NONHUMAN_ACTIVITIES}
    for index, trial in enumerate(trials):
        kind = NONHUMAN_ACTIVITIES[index % len(NONHUMAN_ACTIVITIES)]
        by_kind[kind].append(nonhuman_trial(kind, trial, rng))
    return Dataset(by_kind, source=f"nonhuman (matched to {human.source}, seed {seed})")
