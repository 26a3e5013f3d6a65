"""Human motor-control models used to synthesise tool trajectories.

- minimum-jerk point-to-point reaches (Flash & Hogan 1985): s(τ) = 10τ³ − 15τ⁴ + 6τ⁵;
- the two-thirds power law for curved strokes (Lacquaniti et al. 1983): angular speed ∝ curvature^(2/3),
  i.e. tangential speed v ∝ κ^(−1/3);
- ballistic strikes: speed grows until impact and stops abruptly (hammering);
- minimum-jerk movements through a via point (Flash & Hogan 1985): two quintics joined at the via point
  with continuous velocity, acceleration, jerk and snap, the via time the one of least total squared jerk;
- physiological tremor: small 8–12 Hz oscillation on every axis;
- reach-to-grasp grip aperture (Jeannerod 1984; the minimum-jerk grasp model of Smeets & Brenner 1999):
  the hand opens during the reach to its widest at about two thirds of the movement time, then closes so
  that the fingers meet the object as the reach ends.

`StrokeBuilder` chains these primitives into one trajectory sampled at a fixed rate.
"""

from __future__ import annotations

import numpy as np

# Fraction of a reach-to-grasp's duration at which the grip aperture is widest ("about 60-70 %" of the
# movement time, Jeannerod 1984).
PEAK_APERTURE_TIME = 0.65
REST_GRIP = 0.2  # grip fraction of a relaxed empty hand (own choice: partly open)


def minimum_jerk_profile(tau: np.ndarray) -> np.ndarray:
    """Normalised minimum-jerk position profile, 0 at tau=0 and 1 at tau=1."""
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _quintic_rows(tau: float, order: int) -> np.ndarray:
    """Row of the `order`-th derivative of (1, t, ..., t^5) at t = tau."""
    row = np.zeros(6)
    for k in range(order, 6):
        row[k] = np.prod(np.arange(k - order + 1, k + 1)) * tau ** (k - order)
    return row


def _via_coefficients(start, via, end, via_time: float) -> tuple[np.ndarray, np.ndarray]:
    """(6, d) coefficients of the two quintics (before and after the via time) of the via-point model."""
    matrix = np.zeros((12, 12))
    rhs = np.zeros((12, np.size(start)))
    for row, (tau, order, piece, value) in enumerate(
        [(0.0, 0, 0, start), (0.0, 1, 0, 0.0), (0.0, 2, 0, 0.0), (via_time, 0, 0, via)]
        + [(1.0, 0, 1, end), (1.0, 1, 1, 0.0), (1.0, 2, 1, 0.0), (via_time, 0, 1, via)]
    ):
        matrix[row, 6 * piece : 6 * piece + 6] = _quintic_rows(tau, order)
        rhs[row] = value
    for row, order in enumerate(range(1, 5), start=8):  # velocity .. snap continuous at the via point
        matrix[row, :6] = _quintic_rows(via_time, order)
        matrix[row, 6:] = -_quintic_rows(via_time, order)
    coefficients = np.linalg.solve(matrix, rhs)
    return coefficients[:6], coefficients[6:]


def _via_jerk_cost(coefficients: tuple, via_time: float) -> float:
    """Integral of the squared jerk over [0, 1] (per unit time, summed over axes)."""
    total = 0.0
    for piece, (low, high) in zip(coefficients, ((0.0, via_time), (via_time, 1.0))):
        for axis in range(piece.shape[1]):
            jerk = np.polynomial.Polynomial(piece[:, axis]).deriv(3)
            integral = (jerk**2).integ()
            total += float(integral(high) - integral(low))
    return total


def minimum_jerk_via(start, via, end, samples: int) -> np.ndarray:
    """(samples, d) positions of the minimum-jerk movement from rest at `start` through `via` to rest at
    `end` (Flash & Hogan 1985): each axis is two quintics joined at the via time with continuous derivatives
    up to the fourth, and the via time is the one that minimises the total squared jerk."""
    from scipy.optimize import minimize_scalar

    start, via, end = (np.asarray(p, dtype=float) for p in (start, via, end))
    best = minimize_scalar(
        lambda t: _via_jerk_cost(_via_coefficients(start, via, end, t), t),
        bounds=(0.05, 0.95),
        method="bounded",
        options={"xatol": 1e-4},
    )
    via_time = float(best.x)
    before, after = _via_coefficients(start, via, end, via_time)
    tau = np.linspace(0.0, 1.0, max(int(samples), 2))
    powers = tau[:, None] ** np.arange(6)
    return np.where((tau <= via_time)[:, None], powers @ before, powers @ after)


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
        # grasp channel: grip fraction (1 widest, 0 closed on the object) and held (0/1), one per sample
        self._grips = [np.array([REST_GRIP])]
        self._held = [np.array([0.0])]
        self._grasped = False  # whether any primitive touched the grasp channel
        self._obstacle = None  # (2, 3) base centre, top centre of an object the movement passes over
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

    def _append(self, positions: np.ndarray, angles_to=None, grip=None, held=None):
        """Append a segment; `grip` / `held` (n,) give the grasp channel over it (default: unchanged)."""
        n = positions.shape[0]
        start_angles = self.angles
        if angles_to is None:
            angles = np.repeat(start_angles[None, :], n, axis=0)
        else:
            s = minimum_jerk_profile(np.linspace(0.0, 1.0, n))[:, None]
            angles = start_angles + s * (np.asarray(angles_to, dtype=float) - start_angles)
        grip = np.full(n, self._grips[-1][-1]) if grip is None else np.asarray(grip, dtype=float)
        held = np.full(n, self._held[-1][-1]) if held is None else np.asarray(held, dtype=float)
        # the first sample repeats the current end point
        self._positions.append(positions[1:])
        self._angles.append(angles[1:])
        self._grips.append(grip[1:])
        self._held.append(held[1:])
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

    def reach_via(self, via_point, target, duration: float, angles_to=None):
        """Minimum-jerk movement through a via point (`minimum_jerk_via`), e.g. over an obstacle: the via
        point is passed exactly (it keeps the clearance), the target varies like any reach's."""
        p0, p1, p2 = self.position, np.asarray(via_point, dtype=float), self._vary_point(target)
        samples = self._samples(self._vary_duration(duration))
        return self._append(minimum_jerk_via(p0, p1, p2, samples), angles_to)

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

    # ----- the grasp channel ------------------------------------------------------------------------
    @property
    def grip(self) -> float:
        return float(self._grips[-1][-1])

    def holding(self, held: bool = True):
        """Start the trial already holding the object (grip closed on it), e.g. carrying a cup."""
        if len(self._positions) > 1:
            raise ValueError("holding: call it before the first primitive")
        self._grips, self._held, self._grasped = [np.array([0.0])], [np.array([float(held)])], True
        return self

    def reach_to_grasp(self, target, duration: float, angles_to=None):
        """Minimum-jerk reach whose grip opens to its widest at PEAK_APERTURE_TIME of the movement and closes
        onto the object (grip 0) as the reach ends; the object is held from the last sample on."""
        p0, p1 = self.position, self._vary_point(target)
        tau = np.linspace(0.0, 1.0, self._samples(self._vary_duration(duration)))
        start = self.grip
        opening = start + (1.0 - start) * minimum_jerk_profile(np.clip(tau / PEAK_APERTURE_TIME, 0.0, 1.0))
        closing = 1.0 - minimum_jerk_profile(np.clip((tau - PEAK_APERTURE_TIME) / (1.0 - PEAK_APERTURE_TIME), 0.0, 1.0))
        grip = np.where(tau <= PEAK_APERTURE_TIME, opening, closing)
        held = np.zeros_like(tau)
        held[-1] = 1.0
        self._grasped = True
        return self._append(p0 + minimum_jerk_profile(tau)[:, None] * (p1 - p0), angles_to, grip, held)

    def release(self, duration: float, angles_to=None):
        """Open the grip (minimum-jerk, to its widest) in place; the object is let go as the grip starts to
        open."""
        n = self._samples(self._vary_duration(duration))
        start = self.grip
        grip = start + (1.0 - start) * minimum_jerk_profile(np.linspace(0.0, 1.0, n))
        held = np.zeros(n)
        self._grasped = True
        return self._append(np.repeat(self.position[None, :], n, axis=0), angles_to, grip, held)

    # ----- the obstacle channel ---------------------------------------------------------------------
    def obstacle(self, base, top):
        """Record the object the movement passes over: its base centre and top centre (m)."""
        self._obstacle = np.array([base, top], dtype=float)
        return self

    def obstacle_channel(self) -> np.ndarray | None:
        return None if self._obstacle is None else self._obstacle.copy()

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self._positions), np.concatenate(self._angles)

    def grasp_channel(self) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """(grip, held) per sample, or (None, None) when no primitive used the grasp channel."""
        if not self._grasped:
            return None, None
        return np.concatenate(self._grips), np.concatenate(self._held)
