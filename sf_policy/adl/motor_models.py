"""Human motor-control models used to synthesise tool trajectories.

- minimum-jerk point-to-point reaches (Flash & Hogan 1985): s(τ) = 10τ³ − 15τ⁴ + 6τ⁵;
- the two-thirds power law for curved strokes (Lacquaniti et al. 1983): angular speed ∝ curvature^(2/3),
  i.e. tangential speed v ∝ κ^(−1/3);
- ballistic strikes: speed grows until impact and stops abruptly (hammering);
- physiological tremor: small 8–12 Hz oscillation on every axis.

`StrokeBuilder` chains these primitives into one trajectory sampled at a fixed rate.
"""

from __future__ import annotations

import numpy as np


def minimum_jerk_profile(tau: np.ndarray) -> np.ndarray:
    """Normalised minimum-jerk position profile, 0 at tau=0 and 1 at tau=1."""
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def power_law_timing(
    path: np.ndarray, duration: float, rate: float, exponent: float = 1.0 / 3.0, ramp_fraction: float = 0.1
) -> np.ndarray:
    """Re-time a densely sampled geometric path (M, 3) so that its speed follows v = k κ^(−exponent)
    (two-thirds power law for exponent 1/3), with smooth start and stop ramps; returns samples at `rate`."""
    segment = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(segment)])
    if arc[-1] <= 0:
        return np.repeat(path[:1], max(int(round(duration * rate)), 1), axis=0)
    velocity = np.gradient(path, arc, axis=0)
    acceleration = np.gradient(velocity, arc, axis=0)
    curvature = np.linalg.norm(np.cross(velocity, acceleration), axis=1) / np.maximum(
        np.linalg.norm(velocity, axis=1) ** 3, 1e-12
    )
    # straight stretches have zero curvature; bound the speed there to a few times the mean
    curvature = np.maximum(curvature, 0.05 * max(float(np.median(curvature)), 1e-6))
    speed = curvature ** (-exponent)
    u = arc / arc[-1]
    ramp = np.clip(np.minimum(u, 1.0 - u) / ramp_fraction, 0.0, 1.0)
    speed = speed * (0.15 + 0.85 * np.sin(0.5 * np.pi * ramp) ** 2)
    ds = np.diff(arc)
    dt = ds / (0.5 * (speed[1:] + speed[:-1]))
    elapsed = np.concatenate([[0.0], np.cumsum(dt)])
    elapsed *= duration / elapsed[-1]
    n = max(int(round(duration * rate)), 2)
    times = np.linspace(0.0, duration, n)
    return np.stack([np.interp(times, elapsed, path[:, axis]) for axis in range(3)], axis=1)


def tremor(n: int, rate: float, rng: np.random.Generator, amplitude: float) -> np.ndarray:
    """Physiological tremor: per axis, a sum of two sinusoids at 8–12 Hz with random phases, ~`amplitude` m."""
    t = np.arange(n) / rate
    frequencies = rng.uniform(8.0, 12.0, size=(2, 3))
    phases = rng.uniform(0.0, 2 * np.pi, size=(2, 3))
    weights = rng.uniform(0.5, 1.0, size=(2, 3))
    wave = (
        weights[:, None, :] * np.sin(2 * np.pi * frequencies[:, None, :] * t[None, :, None] + phases[:, None, :])
    ).sum(axis=0)
    return amplitude * wave / np.sqrt((weights**2).sum(axis=0) / 2.0)


class StrokeBuilder:
    """Chains motion primitives from a start point; positions in metres, angles (roll, pitch, yaw) in rad."""

    def __init__(
        self,
        start,
        rate: float,
        rng: np.random.Generator | None = None,
        shape_jitter: float = 0.0,
        tempo_jitter: float = 0.0,
    ):
        """`rng` with `shape_jitter` / `tempo_jitter` > 0 perturbs every segment (relative size and direction
        of its displacement, log-normal duration): the trial-to-trial variability of a repeated movement."""
        self.rate = float(rate)
        self._positions = [np.asarray(start, dtype=float)[None, :]]
        self._angles = [np.zeros((1, 3))]
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._shape_jitter = float(shape_jitter) if rng is not None else 0.0
        self._tempo_jitter = float(tempo_jitter) if rng is not None else 0.0

    def _vary_point(self, point) -> np.ndarray:
        p0 = self.position
        displacement = np.asarray(point, dtype=float) - p0
        if self._shape_jitter == 0.0:
            return p0 + displacement
        size = np.linalg.norm(displacement)
        return (
            p0
            + displacement * (1.0 + self._shape_jitter * self._rng.normal(size=3))
            + 0.3 * self._shape_jitter * size * self._rng.normal(size=3)
        )

    def _vary_offsets(self, offsets) -> np.ndarray:
        offsets = np.asarray(offsets, dtype=float)
        if self._shape_jitter == 0.0:
            return offsets
        return offsets * (1.0 + self._shape_jitter * self._rng.normal(size=3))

    def _vary_duration(self, duration: float) -> float:
        if self._tempo_jitter == 0.0:
            return duration
        return duration * float(np.exp(self._tempo_jitter * self._rng.normal()))

    @property
    def position(self) -> np.ndarray:
        return self._positions[-1][-1].copy()

    @property
    def angles(self) -> np.ndarray:
        return self._angles[-1][-1].copy()

    def _samples(self, duration: float) -> int:
        return max(int(round(duration * self.rate)), 2)

    def _append(self, positions: np.ndarray, angles_to=None):
        n = positions.shape[0]
        start_angles = self.angles
        if angles_to is None:
            angles = np.repeat(start_angles[None, :], n, axis=0)
        else:
            s = minimum_jerk_profile(np.linspace(0.0, 1.0, n))[:, None]
            angles = start_angles + s * (np.asarray(angles_to, dtype=float) - start_angles)
        # the first sample repeats the current end point
        self._positions.append(positions[1:])
        self._angles.append(angles[1:])
        return self

    def reach(self, target, duration: float, angles_to=None):
        """Minimum-jerk point-to-point movement."""
        p0, p1 = self.position, self._vary_point(target)
        s = minimum_jerk_profile(np.linspace(0.0, 1.0, self._samples(self._vary_duration(duration))))[:, None]
        return self._append(p0 + s * (p1 - p0), angles_to)

    def via(self, via_point, target, duration: float, angles_to=None):
        """Curved movement through a via point: a quadratic Bezier path re-timed by the two-thirds power law."""
        p0, p1, p2 = self.position, self._vary_point(via_point), self._vary_point(target)
        u = np.linspace(0.0, 1.0, 400)[:, None]
        path = (1 - u) ** 2 * p0 + 2 * u * (1 - u) * p1 + u**2 * p2
        return self._append(power_law_timing(path, self._vary_duration(duration), self.rate), angles_to)

    def curve(self, offsets: np.ndarray, duration: float, angles_to=None):
        """A curved path given as offsets (M, 3) from the current point (offsets[0] should be 0),
        timed by the two-thirds power law."""
        path = self.position + self._vary_offsets(offsets)
        return self._append(power_law_timing(path, self._vary_duration(duration), self.rate), angles_to)

    def strike(self, target, duration: float, exponent: float = 2.5, angles_to=None):
        """Ballistic strike: displacement ∝ τ^exponent, so speed peaks at impact and then stops."""
        p0, p1 = self.position, self._vary_point(target)
        s = np.linspace(0.0, 1.0, self._samples(self._vary_duration(duration)))[:, None] ** exponent
        return self._append(p0 + s * (p1 - p0), angles_to)

    def hold(self, duration: float, angles_to=None):
        return self._append(
            np.repeat(self.position[None, :], self._samples(self._vary_duration(duration)), axis=0), angles_to
        )

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self._positions), np.concatenate(self._angles)
