"""Input checks shared by the agents, the envs and the data loaders: bad numbers are refused with a message
naming the argument or field, the value and what is accepted. The learning side's counterpart of
`dvrk_drake.validation` (the layering keeps the two apart)."""

import math
import os
import pathlib
import stat

import numpy as np

DATA_BYTES = 1 << 30  # a data file read whole: ADL recordings, checkpoints

# Kinds numpy gives values that are numbers: signed and unsigned integers and floats. Booleans, complex
# numbers, strings, bytes and objects are refused rather than converted (np.asarray(["0.1"], float) parses).
_NUMBER_KINDS = "iuf"


def finite_array(name: str, value, shape: tuple | None = None) -> np.ndarray:
    """`value` as a float array, or ValueError naming `name` if it is not real numbers, not finite or not
    `shape`."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as error:  # ragged nesting
        raise ValueError(f"{name}: expected numbers, got {_shown(value)}") from error
    if raw.dtype.kind not in _NUMBER_KINDS:
        raise ValueError(f"{name}: expected real numbers, got {_kind_name(raw)} {_shown(value)}")
    array = raw.astype(float, copy=False)
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    # Python's isfinite on a few numbers is several times cheaper than numpy's (an env step's action).
    finite = all(map(math.isfinite, array.ravel().tolist())) if array.size <= 64 else bool(np.isfinite(array).all())
    if not finite:
        raise ValueError(f"{name}: expected finite values, got {_shown(array)}")
    return array


def bounded_array(name: str, value, low: float, high: float, unit: str = "", shape: tuple | None = None):
    """`finite_array` whose entries all lie in [low, high] (a physical range), else ValueError naming the
    first entry outside it."""
    array = finite_array(name, value, shape)
    outside = (array < low) | (array > high)
    if np.any(outside):
        index = tuple(int(i) for i in np.argwhere(outside)[0])
        suffix = f" {unit}" if unit else ""
        raise ValueError(f"{name}{list(index)}: expected values in [{low:g}, {high:g}]{suffix}, got {array[index]!r}")
    return array


def _kind_name(array: np.ndarray) -> str:
    return {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects"}.get(
        array.dtype.kind, str(array.dtype)
    )


def _shown(value, limit: int = 200) -> str:
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= limit else text[:limit] + "..."


def data_file(path, what: str) -> pathlib.Path:
    """`path` if it names a regular file; ValueError naming it otherwise (a FIFO would block the reader, a
    device never ends). For readers that open the file themselves (HDF5, torch)."""
    path = pathlib.Path(path)
    try:
        mode = os.stat(path).st_mode
    except OSError as error:
        raise ValueError(f"{what} {path}: cannot read it ({error.strerror or error})") from None
    if not stat.S_ISREG(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "a device or special file"
        raise ValueError(f"{what} {path}: expected a regular file, got {kind}")
    return path


def read_data_file(path, what: str, limit: int = DATA_BYTES) -> bytes:
    """The bytes of the regular file `path`, at most `limit` (ValueError naming it otherwise); opened
    non-blocking, so a FIFO swapped in after the check is refused too, not waited on."""
    path = data_file(path, what)
    handle = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        if not stat.S_ISREG(os.fstat(handle).st_mode):
            raise ValueError(f"{what} {path}: expected a regular file")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(handle, min(1 << 24, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    finally:
        os.close(handle)
    if size > limit:
        raise ValueError(f"{what} {path}: larger than the {limit:,} bytes accepted")
    return b"".join(chunks)
