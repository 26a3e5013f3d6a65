"""dvrk_drake.smallvec against the numpy expressions it stands in for, bit for bit."""

import math

import numpy as np
import pytest

from dvrk_drake import smallvec

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 1.5, -1.5, 2.5, -2.5, 0.49999999999999994, 1e-300, -1e-300, 1e300, 4.5e15]


def bits(value) -> bytes:
    return np.asarray(value, dtype=float).tobytes()


def vectors(rng, size, count=2000):
    """Random vectors, some with entries from SPECIAL."""
    for i in range(count):
        v = rng.normal(0.0, 10.0 ** rng.integers(-3, 3), size)
        if i % 3 == 0:
            v[rng.integers(0, size)] = SPECIAL[rng.integers(0, len(SPECIAL))]
        yield v


def test_all_finite_is_numpy_isfinite_all():
    rng = np.random.default_rng(0)
    for v in vectors(rng, 6, 300):
        for bad in (None, np.nan, np.inf, -np.inf):
            w = v.copy()
            if bad is not None:
                w[rng.integers(0, 6)] = bad
            assert smallvec.all_finite(w.tolist()) == bool(np.isfinite(w).all())


def test_norm_is_numpy_norm():
    rng = np.random.default_rng(1)
    with np.errstate(over="ignore"):  # 1e300 squared: inf in both
        for size in (3, 6):
            for v in vectors(rng, size):
                assert bits(smallvec.norm(v)) == bits(np.linalg.norm(v))


def test_clip_is_numpy_clip_signed_zeros_and_bounds_included():
    rng = np.random.default_rng(2)
    low, high = np.array([-1.0, 0.0, -0.0, -2.0, 0.5, -3.0]), np.array([1.0, 0.1, 0.0, -0.0, 0.5, 3.0])
    cases = [rng.uniform(-4.0, 4.0, 6) for _ in range(2000)]
    cases += [np.where(rng.uniform(size=6) < 0.5, low, high) for _ in range(200)]  # exactly on a bound
    cases += [np.array([-0.0, -0.0, 0.0, 0.0, 0.5, -0.0]), np.array([0.0, 0.0, -0.0, -0.0, 0.5, 0.0])]
    for v in cases:
        expected = np.clip(v, low, high)
        assert smallvec.clip(v, low, high).tobytes() == expected.tobytes()
        floats = [smallvec.clip_float(x, lo, hi) for x, lo, hi in zip(v.tolist(), low.tolist(), high.tolist())]
        assert bits(floats) == expected.tobytes()


@pytest.mark.parametrize("value", SPECIAL + [-0.4, 0.4, 3.5, -3.5, 7.499999999999999, -1e-17, 2.0**52 + 1.0])
def test_rint_is_numpy_round(value):
    assert bits(smallvec.rint(value)) == bits(np.round(np.float64(value)))


def test_rint_is_numpy_round_on_random_turns():
    rng = np.random.default_rng(3)
    for value in np.concatenate([rng.uniform(-3.0, 3.0, 5000), np.arange(-6, 7) * 0.5]).tolist():
        assert bits(smallvec.rint(value)) == bits(np.round(np.float64(value)))
        assert math.copysign(1.0, smallvec.rint(value)) == math.copysign(1.0, np.round(np.float64(value)))
