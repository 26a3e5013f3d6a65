"""Loader (and writer) for the Daily Interactive Manipulation (DIM) dataset (Huang & Sun, IJRR 2019).

DIM's file layout could not be verified (as described publicly: one folder per motion type, one
text/CSV-like file per trial with time, x, y, z, orientation and Fx..Tz). So the loader is driven by a
small `DimSchema`; its default is that described layout. Every mismatch names the file and line (or
column) that does not fit. The separate pouring subset is loaded by pointing `load_dim` at its own
folder (or skipped with `DimSchema.exclude_folders` when it sits beside the 32 motion folders).
"""

from __future__ import annotations

import math
import pathlib
import re
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..validation import read_data_file
from .trial import Dataset, Trial

LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
TIME_UNITS = {"s": 1.0, "ms": 0.001}
ORIENTATIONS = ("quaternion", "euler", "none")


@dataclass(frozen=True)
class DimSchema:
    """How one DIM trial file is laid out. Columns are 0-based indices or header names (then
    `header_lines` must be >= 1 and the names are read from the last header line)."""

    file_glob: str = "*.csv"
    delimiter: str | None = ","  # None: any whitespace
    header_lines: int = 1
    time_column: int | str = 0
    position_columns: tuple = (1, 2, 3)
    orientation: str = "quaternion"  # 'quaternion' | 'euler' | 'none'
    orientation_columns: tuple = (4, 5, 6, 7)
    quaternion_order: str = "wxyz"  # or 'xyzw'
    euler_sequence: str = "xyz"  # scipy convention: lower case extrinsic, upper case intrinsic
    euler_degrees: bool = False
    force_columns: tuple | None = (8, 9, 10)
    torque_columns: tuple | None = (11, 12, 13)
    length_unit: str = "m"  # 'm' | 'cm' | 'mm' | 'in'
    time_unit: str = "s"  # 's' | 'ms'
    exclude_folders: tuple = ()  # e.g. the separate pouring subset, if it sits in the same root
    max_extent_m: float = 3.0  # a trial wider than this is taken as a unit mistake

    def __post_init__(self):
        if self.length_unit not in LENGTH_UNITS:
            raise ValueError(f"DimSchema.length_unit: expected one of {sorted(LENGTH_UNITS)}, got {self.length_unit!r}")
        if self.time_unit not in TIME_UNITS:
            raise ValueError(f"DimSchema.time_unit: expected one of {sorted(TIME_UNITS)}, got {self.time_unit!r}")
        if self.orientation not in ORIENTATIONS:
            raise ValueError(f"DimSchema.orientation: expected one of {ORIENTATIONS}, got {self.orientation!r}")
        if len(self.position_columns) != 3:
            raise ValueError(f"DimSchema.position_columns: expected 3 columns, got {self.position_columns}")
        expected = {"quaternion": 4, "euler": 3, "none": len(self.orientation_columns)}[self.orientation]
        if len(self.orientation_columns) != expected:
            raise ValueError(
                f"DimSchema.orientation_columns: expected {expected} columns for "
                f"{self.orientation!r}, got {self.orientation_columns}"
            )
        if self.quaternion_order not in ("wxyz", "xyzw"):
            raise ValueError(f"DimSchema.quaternion_order: expected 'wxyz' or 'xyzw', got {self.quaternion_order!r}")
        for name in ("force_columns", "torque_columns"):
            value = getattr(self, name)
            if value is not None and len(value) != 3:
                raise ValueError(f"DimSchema.{name}: expected 3 columns or None, got {value}")
        if self.header_lines < 0:
            raise ValueError(f"DimSchema.header_lines: expected >= 0, got {self.header_lines}")

    def groups(self) -> dict:
        groups = {"time": (self.time_column,), "position": tuple(self.position_columns)}
        if self.orientation != "none":
            groups["orientation"] = tuple(self.orientation_columns)
        if self.force_columns is not None:
            groups["force"] = tuple(self.force_columns)
        if self.torque_columns is not None:
            groups["torque"] = tuple(self.torque_columns)
        return groups


_UNIT_IN_HEADER = re.compile(r"[\[(_ ](mm|cm|m|in)[\])]?$")


def _split(line: str, delimiter):
    return [field.strip() for field in (line.split() if delimiter is None else line.split(delimiter))]


def _resolve_columns(schema: DimSchema, header: list[str] | None, path) -> dict:
    resolved = {}
    for group, columns in schema.groups().items():
        indices = []
        for column in columns:
            if isinstance(column, str):
                if header is None:
                    raise ValueError(
                        f"{path}: column {column!r} ({group}) is a name but the schema has no header "
                        f"line (header_lines=0)"
                    )
                if column not in header:
                    raise ValueError(
                        f"{path}: line {schema.header_lines}: missing column {column!r} ({group}); header has {header}"
                    )
                indices.append(header.index(column))
            else:
                indices.append(int(column))
        resolved[group] = indices
    if header is not None:
        for index in resolved["position"]:
            if index < len(header):
                match = _UNIT_IN_HEADER.search(header[index].lower())
                if match and match.group(1) != schema.length_unit:
                    raise ValueError(
                        f"{path}: line {schema.header_lines}: column {header[index]!r} says "
                        f"{match.group(1)!r} but DimSchema.length_unit is {schema.length_unit!r}"
                    )
    return resolved


def _read_lines(path: pathlib.Path) -> list[str]:
    """The file's lines; ValueError naming the file (and the line of the first byte that is not UTF-8)."""
    data = read_data_file(path, "DIM trial file")
    try:
        return data.decode("utf-8").splitlines()
    except UnicodeDecodeError as error:
        line = data[: error.start].count(b"\n") + 1
        raise ValueError(f"{path}: line {line}: not UTF-8 text (byte {error.start}: {error.reason})") from None


def read_dim_file(path, activity: str, schema: DimSchema = DimSchema()) -> Trial:
    """One trial file → Trial (SI units, quaternion w, x, y, z)."""
    path = pathlib.Path(path)
    lines = _read_lines(path)
    if not any(line.strip() for line in lines[schema.header_lines :]):
        raise ValueError(f"{path}: no data lines after {schema.header_lines} header line(s) (empty or truncated file)")
    header = _split(lines[schema.header_lines - 1], schema.delimiter) if schema.header_lines else None
    columns = _resolve_columns(schema, header, path)
    needed = max(i for indices in columns.values() for i in indices) + 1
    flat = [i for indices in columns.values() for i in indices]
    names = [f"{g}[{k}]" for g, indices in columns.items() for k in range(len(indices))]
    rows = []
    for number, line in enumerate(lines[schema.header_lines :], start=schema.header_lines + 1):
        if not line.strip():
            continue
        fields = _split(line, schema.delimiter)
        if len(fields) < needed:
            raise ValueError(
                f"{path}: line {number}: {len(fields)} fields, expected at least {needed} "
                f"(truncated file or wrong delimiter {schema.delimiter!r}?)"
            )
        values = []
        for index, name in zip(flat, names):
            try:
                value = float(fields[index])
            except ValueError:
                raise ValueError(
                    f"{path}: line {number}: column {index} ({name}) is {fields[index]!r}, expected a number"
                ) from None
            if not math.isfinite(value):
                raise ValueError(f"{path}: line {number}: column {index} ({name}) is {fields[index]!r} (NaN/Inf row)")
            values.append(value)
        rows.append(values)
    if len(rows) == 0:
        raise ValueError(f"{path}: no data lines after {schema.header_lines} header line(s)")
    data = np.array(rows)
    offsets, start = {}, 0
    for group, indices in columns.items():
        offsets[group] = data[:, start : start + len(indices)]
        start += len(indices)
    time = offsets["time"][:, 0] * TIME_UNITS[schema.time_unit]
    bad = np.flatnonzero(np.diff(time) <= 0)
    if bad.size:
        line = schema.header_lines + 2 + int(bad[0])
        raise ValueError(f"{path}: line {line}: time {time[bad[0] + 1]} s does not increase after {time[bad[0]]} s")
    position = offsets["position"] * LENGTH_UNITS[schema.length_unit]
    extent = float(np.max(np.ptp(position, axis=0)))
    if extent > schema.max_extent_m:
        raise ValueError(
            f"{path}: positions span {extent:.3g} m after converting from {schema.length_unit!r}; "
            f"more than DimSchema.max_extent_m={schema.max_extent_m} m (wrong or mixed length unit?)"
        )
    orientation = None
    if schema.orientation == "quaternion":
        q = offsets["orientation"]
        orientation = q if schema.quaternion_order == "wxyz" else q[:, [3, 0, 1, 2]]
        norm = np.linalg.norm(orientation, axis=1)
        if (norm < 1e-9).any():
            line = schema.header_lines + 1 + int(np.argmax(norm < 1e-9))
            raise ValueError(f"{path}: line {line}: zero quaternion")
    elif schema.orientation == "euler":
        xyzw = Rotation.from_euler(
            schema.euler_sequence, offsets["orientation"], degrees=schema.euler_degrees
        ).as_quat()
        orientation = xyzw[:, [3, 0, 1, 2]]
    return Trial(
        time=time,
        position=position,
        orientation=orientation,
        force=offsets.get("force"),
        torque=offsets.get("torque"),
        activity=activity,
        source=str(path),
    )


def _check_units_consistent(trials: list[Trial], activity: str, ratio: float = 50.0):
    """Within an activity, a trial 50x larger or smaller than the median is almost surely in other units."""
    extents = np.array([np.max(np.ptp(t.position, axis=0)) for t in trials])
    median = float(np.median(extents))
    if median <= 0:
        return
    for trial, extent in zip(trials, extents):
        if extent > ratio * median or extent * ratio < median:
            raise ValueError(
                f"{trial.source}: spans {extent:.3g} m while the median trial of {activity!r} spans "
                f"{median:.3g} m (mixed length units?)"
            )


def load_dim(path, schema: DimSchema = DimSchema(), progress=None) -> Dataset:
    """A DIM folder (one sub-folder per motion type, one file per trial) → Dataset.

    `progress`, if given, wraps the iterable of files (e.g. tqdm)."""
    root = pathlib.Path(path)
    if not root.is_dir():
        raise ValueError(f"load_dim: {root} is not a folder")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and p.name not in schema.exclude_folders)
    if not folders:
        raise ValueError(f"load_dim: {root} has no motion-type sub-folders")
    jobs = []
    for folder in folders:
        files = sorted(folder.glob(schema.file_glob))
        if not files:
            raise ValueError(f"load_dim: folder {folder} has no trial files matching {schema.file_glob!r}")
        jobs += [(folder.name, f) for f in files]
    iterable = progress(jobs) if progress is not None else jobs
    trials: dict[str, list[Trial]] = {}
    for activity, file in iterable:
        trials.setdefault(activity, []).append(read_dim_file(file, activity, schema))
    for activity, group in trials.items():
        _check_units_consistent(group, activity)
    return Dataset(trials, source=f"dim:{root}")


def write_dim(dataset: Dataset, path, schema: DimSchema = DimSchema()) -> list[pathlib.Path]:
    """Write a Dataset in the layout `schema` describes (integer columns only), e.g. for tests and exchange."""
    root = pathlib.Path(path)
    groups = schema.groups()
    for group, columns in groups.items():
        if any(isinstance(c, str) for c in columns):
            raise ValueError(f"write_dim: schema column names ({group}) are not supported; use indices")
    width = max(i for columns in groups.values() for i in columns) + 1
    delimiter = " " if schema.delimiter is None else schema.delimiter
    suffix = schema.file_glob.replace("*", "") or ".txt"
    written = []
    for activity in dataset.activities():
        folder = root / activity
        folder.mkdir(parents=True, exist_ok=True)
        for index, trial in enumerate(dataset.trials(activity)):
            table = np.zeros((len(trial), width))
            table[:, groups["time"][0]] = trial.time / TIME_UNITS[schema.time_unit]
            table[:, list(groups["position"])] = trial.position / LENGTH_UNITS[schema.length_unit]
            if "orientation" in groups:
                if trial.orientation is None:
                    raise ValueError(f"write_dim: {trial.source} has no orientation but the schema needs one")
                if schema.orientation == "quaternion":
                    q = trial.orientation if schema.quaternion_order == "wxyz" else trial.orientation[:, [1, 2, 3, 0]]
                else:
                    q = Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]]).as_euler(
                        schema.euler_sequence, degrees=schema.euler_degrees
                    )
                table[:, list(groups["orientation"])] = q
            for name in ("force", "torque"):
                if name in groups:
                    values = getattr(trial, name)
                    table[:, list(groups[name])] = 0.0 if values is None else values
            header = [f"c{k}" for k in range(width)]
            lines = [delimiter.join(header)] * schema.header_lines
            lines += [delimiter.join(repr(float(v)) for v in row) for row in table]
            file = folder / f"trial_{index:04d}{suffix}"
            file.write_text("\n".join(lines) + "\n")
            written.append(file)
    if not written:
        warnings.warn("write_dim: the dataset has no trials; nothing written")
    return written
