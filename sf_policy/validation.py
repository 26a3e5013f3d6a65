"""Input checks shared by the agents: bad numbers are refused with a message naming the argument."""

import numpy as np


def finite_array(name: str, value, shape: tuple | None = None) -> np.ndarray:
    """`value` as a float array, or ValueError naming `name` if it is not finite or not `shape`."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: expected numbers, got {value!r}") from error
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: expected finite values, got {array}")
    return array
