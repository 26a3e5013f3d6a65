"""Exact, cheaper stand-ins for numpy calls on the 3- to 6-element vectors of one control tick.

A numpy call costs thousands of instructions of argument handling, far more than the arithmetic on a few
floats, and a control tick makes dozens of them. Each function here returns exactly (bit for bit) what the
numpy expression it names returns, for the inputs it states; tests/dvrk_drake/test_smallvec.py checks them
against numpy, signed zeros and bounds included.
"""

from __future__ import annotations

import math

import numpy as np


def all_finite(values) -> bool:
    """``np.isfinite(values).all()`` for a list of floats."""
    return all(map(math.isfinite, values))


def norm(vector: np.ndarray) -> float:
    """``float(np.linalg.norm(vector))`` for a contiguous 1-D float64 array: numpy's own sqrt(v . v)."""
    return math.sqrt(vector.dot(vector))


def clip(values: np.ndarray, low, high) -> np.ndarray:
    """``np.clip(values, low, high)`` for finite values: np.maximum then np.minimum keep np.clip's choice
    (the bound itself where a value equals it, signed zeros included) at about half the cost."""
    return np.minimum(np.maximum(values, low), high)


def clip_float(value: float, low: float, high: float) -> float:
    """``np.clip`` of one finite float, as a float."""
    value = value if value > low else low
    return value if value < high else high


def rint(value: float) -> float:
    """``np.round`` of one float, as a float: half to even, and a zero keeps the value's sign."""
    return float(round(value)) or math.copysign(0.0, value)
