"""The trajectory model: one recorded trial of a human daily activity, and a dataset of trials by activity."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

# What a recording of a person's daily activity can hold: positions within a kilometre of the recording's
# origin (a motion-capture or site frame; the loaders check the span of one trial against their units), time
# stamps up to epoch seconds, a trial of at most a day, a hand's forces and torques.
LIMITS = {"position": (1e3, "m"), "time": (1e10, "s"), "force": (1e4, "N"), "torque": (1e3, "N m")}
MAX_DURATION = 86_400.0  # s


def _as_array(name: str, value, shape_tail: tuple, source: str, n: int | None) -> np.ndarray:
    raw = np.asarray(value)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"Trial.{name} ({source}): expected real numbers, got dtype {raw.dtype}")
    array = raw.astype(float)
    if array.ndim != 1 + len(shape_tail) or array.shape[1:] != shape_tail:
        raise ValueError(
            f"Trial.{name} ({source}): expected shape (N, {', '.join(map(str, shape_tail))})"
            f"{'' if shape_tail else ' i.e. (N,)'}, got {array.shape}"
        )
    if n is not None and array.shape[0] != n:
        raise ValueError(f"Trial.{name} ({source}): expected {n} rows like Trial.time, got {array.shape[0]}")
    bad = ~np.isfinite(array.reshape(array.shape[0], -1)).all(axis=1)
    if bad.any():
        raise ValueError(f"Trial.{name} ({source}): non-finite value in row {int(np.argmax(bad))}")
    if name in LIMITS:
        limit, unit = LIMITS[name]
        far = (np.abs(array.reshape(array.shape[0], -1)) > limit).any(axis=1)
        if far.any():
            row = int(np.argmax(far))
            raise ValueError(
                f"Trial.{name} ({source}): row {row} is {array[row].tolist()}; expected values within ±{limit:g} "
                f"{unit} (a recording in other units?)"
            )
    return array


@dataclass(frozen=True, eq=False)
class Trial:
    """One trial: time stamps (s), tool-tip position (m), optional orientation (unit quaternion w, x, y, z),
    optional force (N) and torque (N m), the activity name, where it came from (file or generator), an
    optional free-text description (EgoDex's task description), and an optional grasp channel: `grip`, the
    grip aperture as a fraction of the trial's widest (1 open, 0 closed on the object), and `held` (1 while
    the hand or tool holds the object, else 0). The grasp tasks map this channel onto the jaw (docs/contracts.md
    "ADL grasp channel"). An optional obstacle channel, `obstacle` (2, 3), holds the base centre and the top
    centre (m, the trial's frame) of an object the movement passes over; the obstacle tasks map it onto
    their no-go volume (docs/contracts.md "ADL obstacle channel")."""

    time: np.ndarray
    position: np.ndarray
    orientation: np.ndarray | None
    force: np.ndarray | None
    torque: np.ndarray | None
    activity: str
    source: str
    description: str = ""
    grip: np.ndarray | None = None
    held: np.ndarray | None = None
    obstacle: np.ndarray | None = None

    def __post_init__(self):
        time = _as_array("time", self.time, (), self.source, None)
        if time.shape[0] >= 2 and not (np.diff(time) > 0).all():
            row = int(np.argmax(~(np.diff(time) > 0))) + 1
            raise ValueError(
                f"Trial.time ({self.source}): expected strictly increasing time stamps, "
                f"row {row} is {time[row]} after {time[row - 1]}"
            )
        if time.shape[0] >= 2 and time[-1] - time[0] > MAX_DURATION:
            raise ValueError(
                f"Trial.time ({self.source}): the trial lasts {time[-1] - time[0]:.6g} s; at most {MAX_DURATION:g} s "
                "(time stamps in ms or µs?)"
            )
        n = time.shape[0]
        object.__setattr__(self, "time", time)
        object.__setattr__(self, "position", _as_array("position", self.position, (3,), self.source, n))
        if self.orientation is not None:
            quaternion = _as_array("orientation", self.orientation, (4,), self.source, n)
            norm = np.linalg.norm(quaternion, axis=1)
            if (norm < 1e-9).any():
                raise ValueError(f"Trial.orientation ({self.source}): zero quaternion in row {int(np.argmin(norm))}")
            object.__setattr__(self, "orientation", quaternion / norm[:, None])
        for name in ("force", "torque"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _as_array(name, getattr(self, name), (3,), self.source, n))
        if (self.grip is None) != (self.held is None):
            raise ValueError(f"Trial.grip / Trial.held ({self.source}): give both or neither")
        if self.grip is not None:
            grip = _as_array("grip", self.grip, (), self.source, n)
            if ((grip < 0.0) | (grip > 1.0)).any():
                row = int(np.argmax((grip < 0.0) | (grip > 1.0)))
                raise ValueError(f"Trial.grip ({self.source}): expected fractions in [0, 1], row {row} is {grip[row]}")
            held = _as_array("held", self.held, (), self.source, n)
            if not np.isin(held, (0.0, 1.0)).all():
                row = int(np.argmax(~np.isin(held, (0.0, 1.0))))
                raise ValueError(f"Trial.held ({self.source}): expected 0 or 1, row {row} is {held[row]}")
            object.__setattr__(self, "grip", grip)
            object.__setattr__(self, "held", held)
        if self.obstacle is not None:
            obstacle = np.asarray(self.obstacle, dtype=float)
            if obstacle.shape != (2, 3) or not np.isfinite(obstacle).all():
                raise ValueError(
                    f"Trial.obstacle ({self.source}): expected finite (2, 3) rows (base centre, top centre) in m, "
                    f"got shape {obstacle.shape}"
                )
            if not np.linalg.norm(obstacle[1] - obstacle[0]) > 0:
                raise ValueError(f"Trial.obstacle ({self.source}): the top centre equals the base centre")
            object.__setattr__(self, "obstacle", obstacle)
        if not isinstance(self.activity, str) or not self.activity:
            raise ValueError(f"Trial.activity ({self.source}): expected a non-empty name, got {self.activity!r}")

    def __len__(self) -> int:
        return int(self.time.shape[0])

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0]) if len(self) else 0.0

    @property
    def sample_period(self) -> float:
        """Median time between samples (s)."""
        return float(np.median(np.diff(self.time))) if len(self) >= 2 else float("nan")

    @property
    def has_grasp(self) -> bool:
        return self.grip is not None

    @property
    def has_obstacle(self) -> bool:
        return self.obstacle is not None

    def replace(self, **changes) -> "Trial":
        return dataclasses.replace(self, **changes)


class Dataset:
    """Trials grouped by activity, in the order the activities were first seen."""

    def __init__(self, trials_by_activity: dict[str, list[Trial]], source: str):
        self._trials = {name: list(trials) for name, trials in trials_by_activity.items()}
        self.source = source

    def activities(self) -> list[str]:
        return list(self._trials)

    def trials(self, activity: str) -> list[Trial]:
        if activity not in self._trials:
            raise ValueError(
                f"activity {activity!r} is not in dataset {self.source}; "
                f"available: {', '.join(self._trials) or '(none)'}"
            )
        return list(self._trials[activity])

    def all_trials(self) -> list[Trial]:
        return [trial for trials in self._trials.values() for trial in trials]

    def subset(self, activities) -> "Dataset":
        return Dataset({name: self.trials(name) for name in activities}, self.source)

    def __len__(self) -> int:
        return sum(len(trials) for trials in self._trials.values())

    def __repr__(self) -> str:
        return f"Dataset({self.source!r}, {len(self._trials)} activities, {len(self)} trials)"
