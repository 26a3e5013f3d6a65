"""Loader (and writer) for EgoDex (Hoque et al. 2025) hand-pose HDF5 files.

Layout (reference §8, from public adapters): `<task>/<i>.hdf5` holding `transforms/<joint>` (N×4×4 SE(3)
in the ARKit world frame, 30 Hz), optional `confidences/<joint>` (N values in [0, 1]) and file attributes
(`llm_description`, `llm_description2`, `which_llm_description`, ...). The paper uses only the
`rightThumbTip` position.
"""

from __future__ import annotations

import pathlib
import warnings

import h5py
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .trial import Dataset, Trial

EGODEX_RATE_HZ = 30.0
LOW_CONFIDENCE_MODES = ("drop", "interpolate")


def _description(attributes) -> str:
    def text(key):
        value = attributes.get(key, "")
        value = value.decode() if isinstance(value, bytes) else str(value)
        value.encode("utf-8")  # h5py hands undecodable bytes over as lone surrogates: refuse them here
        return value

    if text("which_llm_description") == "2" and text("llm_description2"):
        return text("llm_description2")
    return text("llm_description")


def read_egodex_file(
    path, activity: str, joint: str = "rightThumbTip", low_confidence: str = "drop", threshold: float = 0.5
) -> Trial | None:
    """One EgoDex file → Trial of `joint` (None if fewer than two frames are usable). A frame is unusable
    when its confidence (if the file has `confidences/<joint>`) is below `threshold` or its transform is
    not finite; unusable frames are dropped or, with low_confidence='interpolate', filled from neighbours."""
    if low_confidence not in LOW_CONFIDENCE_MODES:
        raise ValueError(f"low_confidence: expected one of {LOW_CONFIDENCE_MODES}, got {low_confidence!r}")
    path = pathlib.Path(path)
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise ValueError(f"{path}: not a readable HDF5 file ({error})") from None
    where = "transforms"  # what is being decoded, for the error
    try:
        with handle:
            if not isinstance(handle.get("transforms"), h5py.Group):
                raise ValueError(f"{path}: missing group 'transforms'")
            key = where = f"transforms/{joint}"
            if joint not in handle["transforms"]:
                available = sorted(handle["transforms"].keys())
                raise ValueError(f"{path}: unknown joint {joint!r} (no key {key!r}); available: {', '.join(available)}")
            transforms = np.asarray(handle[key], dtype=float)
            if transforms.ndim != 3 or transforms.shape[1:] != (4, 4):
                raise ValueError(f"{path}: {key} has shape {transforms.shape}, expected (N, 4, 4)")
            confidence = None
            if isinstance(handle.get("confidences"), h5py.Group) and joint in handle["confidences"]:
                where = f"confidences/{joint}"
                confidence = np.asarray(handle[where], dtype=float).reshape(-1)
                if confidence.shape[0] != transforms.shape[0]:
                    raise ValueError(
                        f"{path}: confidences/{joint} has {confidence.shape[0]} values, expected "
                        f"{transforms.shape[0]} like {key}"
                    )
            where = "the description attributes"
            description = _description(handle.attrs)
    except ValueError as error:  # numpy's conversions, and UnicodeError (a ValueError) from the attributes
        if str(error).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot decode {where}: {error}") from None
    except (OSError, TypeError, KeyError) as error:  # a corrupt dataset, a wrong dtype
        raise ValueError(f"{path}: cannot decode {where}: {type(error).__name__}: {error}") from None
    finite = np.isfinite(transforms.reshape(len(transforms), -1)).all(axis=1)
    if confidence is not None:
        finite &= np.nan_to_num(confidence, nan=-1.0) >= threshold
    good = np.flatnonzero(finite)
    if good.size < 2:
        return None
    time = np.arange(len(transforms)) / EGODEX_RATE_HZ
    position = transforms[:, :3, 3]
    rotations = Rotation.from_matrix(transforms[good, :3, :3])
    if low_confidence == "drop":
        time, position = time[good], position[good]
        xyzw = rotations.as_quat()
    else:  # interpolate the untrusted frames from their trusted neighbours (ends held)
        position = np.stack([np.interp(time, time[good], position[good, k]) for k in range(3)], axis=1)
        xyzw = Slerp(time[good], rotations)(np.clip(time, time[good[0]], time[good[-1]])).as_quat()
    return Trial(
        time=time,
        position=position,
        orientation=xyzw[:, [3, 0, 1, 2]],
        force=None,
        torque=None,
        activity=activity,
        source=str(path),
        description=description,
    )


def load_egodex(
    path, joint: str = "rightThumbTip", low_confidence: str = "drop", threshold: float = 0.5, progress=None
) -> Dataset:
    """A folder of `<task>/<i>.hdf5` files (or of splits holding them) → Dataset, activity = task folder.

    Files where fewer than two frames pass `threshold` are skipped with one warning counting them.
    `progress`, if given, wraps the iterable of files (e.g. tqdm)."""
    root = pathlib.Path(path)
    if not root.is_dir():
        raise ValueError(f"load_egodex: {root} is not a folder")
    files = sorted(root.rglob("*.hdf5"))
    if not files:
        raise ValueError(f"load_egodex: no <task>/<i>.hdf5 files under {root}")
    trials: dict[str, list[Trial]] = {}
    skipped = 0
    for file in progress(files) if progress is not None else files:
        trial = read_egodex_file(file, file.parent.name, joint, low_confidence, threshold)
        if trial is None:
            skipped += 1
            continue
        trials.setdefault(file.parent.name, []).append(trial)
    if skipped:
        warnings.warn(
            f"load_egodex: skipped {skipped} of {len(files)} files with fewer than two frames of "
            f"{joint} at confidence >= {threshold}"
        )
    if not trials:
        raise ValueError(f"load_egodex: no usable trial under {root}")
    return Dataset(trials, source=f"egodex:{root}")


def write_egodex_file(
    path, trial: Trial, joint: str = "rightThumbTip", confidence=None, description: str | None = None
) -> pathlib.Path:
    """Write one trial in the EgoDex layout (samples are taken as consecutive 30 Hz frames)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    transforms = np.repeat(np.eye(4)[None], len(trial), axis=0)
    transforms[:, :3, 3] = trial.position
    if trial.orientation is not None:
        transforms[:, :3, :3] = Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]]).as_matrix()
    with h5py.File(path, "w") as handle:
        handle.create_dataset(f"transforms/{joint}", data=transforms)
        handle.create_dataset("transforms/camera", data=np.repeat(np.eye(4)[None], len(trial), axis=0))
        if confidence is not None:
            handle.create_dataset(f"confidences/{joint}", data=np.asarray(confidence, dtype=float))
        handle.attrs["llm_description"] = trial.description if description is None else description
        handle.attrs["which_llm_description"] = "1"
        handle.attrs["task"] = trial.activity
    return path
