"""The checks every value that enters the project passes where it enters: files, YAML and JSON, numbers from
configs and command lines. Each refuses with a ValueError naming the file or field, the value and what is
accepted, so the caller only adds where it came from.

Torch-free and Drake-free (the layering of docs/contracts.md), so `diagrams` and the hardware code share it;
`sf_policy.validation` holds the learning side's counterpart (arrays, actions, data sets).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import stat
from dataclasses import dataclass

import numpy as np
import yaml

CONFIG_BYTES = 1 << 20  # a YAML or JSON config: ours are a few kB
DATA_BYTES = 1 << 30  # a data or model file read whole


def read_bounded(path, what: str, limit: int = CONFIG_BYTES) -> bytes:
    """The bytes of the regular file `path` (at most `limit`). A FIFO, a device, a folder or a larger file is
    refused by name (ValueError); a missing file raises FileNotFoundError. Opened non-blocking, so a FIFO is
    refused, not waited on."""
    path = pathlib.Path(path)
    try:
        handle = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} {path}: no such file") from None
    except OSError as error:
        raise ValueError(f"{what} {path}: cannot read it: {error.strerror or error}") from None
    mode = os.fstat(handle).st_mode
    if not stat.S_ISREG(mode):
        os.close(handle)
        raise ValueError(f"{what} {path}: expected a regular file, got {_file_kind(mode)}")
    with os.fdopen(handle, "rb") as stream:
        data = stream.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"{what} {path}: larger than the {limit:,} bytes accepted")
    return data


def read_text_bounded(path, what: str, limit: int = CONFIG_BYTES) -> str:
    """`read_bounded` decoded as UTF-8; undecodable bytes are refused by name."""
    data = read_bounded(path, what, limit)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise ValueError(f"{what} {path}: not UTF-8 text (byte {error.start}: {error.reason})") from None


def check_regular_input(path, what: str) -> pathlib.Path:
    """`path` if it is a regular file (or a folder of them, checked by the reader), else ValueError naming it:
    for readers that open the file themselves (HDF5, zips)."""
    path = pathlib.Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} {path}: no such file") from None
    except OSError as error:
        raise ValueError(f"{what} {path}: cannot read it: {error.strerror or error}") from None
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise ValueError(f"{what} {path}: expected a regular file, got {_file_kind(mode)}")
    return path


def _file_kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "a special file"


def check_output_path(path, what: str) -> pathlib.Path:
    """`path` if a file can be written there: refused by name, before any work, when it is a folder, when a
    part of its parent is a file, or when the nearest existing folder is not writable."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path}: is a folder; expected a file path")
    # Most outputs are written by atomic replace, which would swap a device or FIFO (even /dev/null) for a file.
    if path.exists() and not (path.is_file() and os.access(path, os.W_OK)):
        raise ValueError(f"{what} {path}: exists and cannot be overwritten (not a writable regular file)")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{what} {path}: {parent} is a file, so no folder can be made there")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {path}: folder {parent} is not writable")
    return path


def check_output_folder(path, what: str) -> pathlib.Path:
    """`path` if it is, or can be made, a writable folder; else ValueError naming it (before any work)."""
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path}: is a file; expected a folder")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise ValueError(f"{what} {path}: folder is not writable")
        return path
    check_output_path(path, what)
    return path


# --- YAML and JSON without duplicate keys -----------------------------------------------------------------


class UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader that refuses a mapping naming a key twice (PyYAML keeps the last silently)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                duplicate = key in seen
            except TypeError:  # an unhashable key: SafeLoader's own error names it
                break
            if duplicate:
                mark = key_node.start_mark
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (line {mark.line + 1}, column {mark.column + 1})", mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def duplicate_yaml_key(text: str) -> str | None:
    """A message naming the first key some mapping of the YAML `text` holds twice, or None (also for text that
    is not YAML: the caller's parser names that)."""
    try:
        yaml.load(text, Loader=UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.constructor.ConstructorError as error:
        if "duplicate key" in str(error.problem):
            return str(error.problem)
    except yaml.YAMLError:
        return None
    return None


def _unique_object(pairs):
    result = {}
    for key, value in pairs:
        if key in result:
            raise ValueError(f"duplicate key {key!r}")
        result[key] = value
    return result


def _no_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def parse_json(text: str, where: str, max_depth: int = 64, allow_nan: bool = False):
    """The JSON `text`, refusing duplicate keys, nesting deeper than `max_depth` and, unless `allow_nan`
    (records Python's json wrote itself), NaN / Infinity (ValueError naming `where`)."""
    depth = deepest = 0
    in_string = escaped = False
    for char in text:  # json's recursion would raise RecursionError on deep nesting; count it first
        if in_string:
            escaped, in_string = (False, True) if escaped else (char == "\\", char != '"')
        elif char == '"':
            in_string = True
        elif char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    if deepest > max_depth:
        raise ValueError(f"{where}: nested {deepest} deep; at most {max_depth} accepted")
    try:
        constants = {"parse_constant": _no_constant} if not allow_nan else {}
        return json.loads(text, object_pairs_hook=_unique_object, **constants)
    except ValueError as error:
        raise ValueError(f"{where}: not valid JSON: {error}") from None


# --- numbers ---------------------------------------------------------------------------------------------


def real_number(name: str, value, low: float = -math.inf, high: float = math.inf, unit: str = "") -> float:
    """`value` as a float if it is a finite real number (not a bool, string or complex) in [low, high]; else
    ValueError naming `name`, the value and the range."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a number{_range(low, high, unit)}, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or not low <= number <= high:
        raise ValueError(f"{name}: expected a finite number{_range(low, high, unit)}, got {value!r}")
    return number


def positive_number(name: str, value, high: float = math.inf, unit: str = "", smallest: float = 1e-9) -> float:
    """`real_number` in [smallest, high]: a size, a time, a scale, where zero, a denormal or a negative value
    would divide by nothing or flip a sign."""
    return real_number(name, value, smallest, high, unit)


def integer(name: str, value, low: int | None = None, high: int | None = None, unit: str = "") -> int:
    """`value` if it is an int (not a bool) in [low, high]; else ValueError naming `name`."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name}: expected an integer{_range(low, high, unit)}, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{name}: expected an integer{_range(low, high, unit)}, got {value!r}")
    return int(value)


def _range(low, high, unit: str = "") -> str:
    suffix = f" {unit}" if unit else ""
    if isinstance(low, int) and isinstance(high, int):  # integers in full: 2147483647, not 2.14748e+09
        return f" in [{low}, {high}]{suffix}"
    low_set = low is not None and low != -math.inf
    high_set = high is not None and high != math.inf
    if low_set and high_set:
        return f" in [{low:g}, {high:g}]{suffix}"
    if low_set:
        return f" >= {low:g}{suffix}"
    if high_set:
        return f" <= {high:g}{suffix}"
    return suffix


@dataclass(frozen=True)
class Range:
    """The values a field may take: a real number (or an integer) in [low, high], in `unit`. A list-valued
    field is checked entry by entry."""

    low: float
    high: float
    unit: str = ""
    integer: bool = False

    def check(self, name: str, value):
        if isinstance(value, (list, tuple, np.ndarray)):
            return [self.check(f"{name}[{i}]", item) for i, item in enumerate(value)]
        if self.integer:
            return integer(name, value, int(self.low), int(self.high), self.unit)
        return real_number(name, value, self.low, self.high, self.unit)


def check_fields(config, what: str, ranges: dict) -> None:
    """Every field named in `ranges` of the dataclass `config` within its Range (ValueError naming
    ``what.field``, the value and the range): one table per config class instead of a check per field."""
    for name, accepted in ranges.items():
        accepted.check(f"{what}.{name}", getattr(config, name))


def port(name: str, value) -> int:
    """A UDP/TCP port, 1–65535."""
    return integer(name, value, 1, 65535)
