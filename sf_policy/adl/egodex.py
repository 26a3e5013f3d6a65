"""Loader (and writer) for EgoDex (Hoque et al. 2025) hand-pose HDF5 files.

Layout (from public EgoDex adapters, docs/sources.md): `<task>/<i>.hdf5` holding `transforms/<joint>` (N×4×4 SE(3)
in the ARKit world frame, 30 Hz), optional `confidences/<joint>` (N values in [0, 1]) and file attributes
(`llm_description`, `llm_description2`, `which_llm_description`, ...). The paper uses only the
`rightThumbTip` position.

Grasp channel (docs/contracts.md "ADL grasp channel"): when a file holds the thumb and index finger tips of
the tracked joint's hand, the loader reads the grip aperture off their distance and infers `held` from it
with `ApertureGraspRule` (EgoDex records no contact, so held is an inference: the closed plateau after an
opening and closing of the hand).
"""

from __future__ import annotations

import pathlib
import warnings
from dataclasses import dataclass

import h5py
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..validation import data_file
from .trial import Dataset, Trial

EGODEX_RATE_HZ = 30.0
LOW_CONFIDENCE_MODES = ("drop", "interpolate")
# EgoDex's skeleton names the finger tips '<side>ThumbTip' and '<side>IndexFingerTip', side 'left' | 'right'.
FINGERTIPS = ("ThumbTip", "IndexFingerTip")
GRASP_MODES = ("auto", True, False)


@dataclass(frozen=True)
class ApertureGraspRule:
    """How a held object is read off the thumb-index aperture a(t) (m). A grasp is an opening of the hand
    at least `min_opening_m` wider than the closure that follows it (the pre-shaping of prehension, whose
    widest aperture exceeds the object by centimetres: Jeannerod 1984); the object is held from the first
    frame of that closure within `hold_band_m` of its narrowest until the aperture leaves the band again
    (the release opening). The band absorbs hand-tracking jitter of a few millimetres. Own values."""

    min_opening_m: float = 0.015
    hold_band_m: float = 0.01

    def __post_init__(self):
        for name in ("min_opening_m", "hold_band_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"ApertureGraspRule.{name}: expected a positive length (m), got {value!r}")
        if not self.hold_band_m < self.min_opening_m:
            raise ValueError(
                f"ApertureGraspRule.hold_band_m: expected less than min_opening_m ({self.min_opening_m} m) so "
                f"that an accepted opening leaves the band, got {self.hold_band_m!r}"
            )


def aperture_grasp_channel(aperture, rule: ApertureGraspRule = ApertureGraspRule()) -> tuple[np.ndarray, np.ndarray]:
    """(grip, held) per frame from the aperture (m) by `rule`. grip is the Trial convention: 1 at the
    trial's widest, 0 at the aperture on the object (the median over held frames; the narrowest frame when
    nothing is held), clipped to [0, 1]. What the aperture cannot tell apart: an object already in the hand
    at the first frame is not seen, and a hand closing on nothing (to rest, after a release) reads as a
    grasp."""
    aperture = np.asarray(aperture, dtype=float)
    if aperture.ndim != 1 or not np.isfinite(aperture).all():
        raise ValueError(f"aperture: expected finite values of shape (N,), got shape {aperture.shape}")
    n, band = len(aperture), rule.hold_band_m
    held = np.zeros(n)
    grasp_end = 0
    for peak in _local_maxima(aperture):
        if peak < grasp_end:
            continue  # inside the grasp found before
        # Follow the closure down until the aperture rises a band above its narrowest (the release).
        narrowest, end = aperture[peak], peak + 1
        while end < n and aperture[end] <= narrowest + band:
            narrowest = min(narrowest, aperture[end])
            end += 1
        if aperture[peak] - narrowest >= rule.min_opening_m:
            start = peak + int(np.argmax(aperture[peak:end] <= narrowest + band))
            held[start:end] = 1.0
            grasp_end = end
    closed = float(np.median(aperture[held > 0])) if held.any() else float(aperture.min())
    span = float(aperture.max()) - closed
    grip = np.clip((aperture - closed) / span, 0.0, 1.0) if span > 0 else np.ones(n)
    return grip, held


def _local_maxima(aperture: np.ndarray) -> np.ndarray:
    """Frames that start a local maximum: higher than the frame before (or the first frame) and followed,
    after any plateau, by a lower frame."""
    n = len(aperture)
    if n < 2:
        return np.zeros(0, dtype=int)
    changes = np.flatnonzero(aperture[1:] != aperture[:-1]) + 1  # first frame of each later run
    run_ends = np.r_[changes, n]
    next_change = np.repeat(run_ends, np.diff(np.r_[0, run_ends]))
    following = np.where(next_change < n, aperture[np.minimum(next_change, n - 1)], np.inf)
    rises_into = np.r_[True, aperture[1:] > aperture[:-1]]
    return np.flatnonzero(rises_into & (following < aperture))


def _description(attributes) -> str:
    def text(key):
        value = attributes.get(key, "")
        value = value.decode() if isinstance(value, bytes) else str(value)
        value.encode("utf-8")  # h5py hands undecodable bytes over as lone surrogates: refuse them here
        return value

    if text("which_llm_description") == "2" and text("llm_description2"):
        return text("llm_description2")
    return text("llm_description")


def fingertip_joints(joint: str) -> tuple[str, str] | None:
    """The thumb and index finger tips of `joint`'s hand ('rightThumbTip' -> right hand), or None when the
    joint's name names no side."""
    for side in ("right", "left"):
        if joint.startswith(side):
            return tuple(f"{side}{tip}" for tip in FINGERTIPS)
    return None


def read_egodex_file(
    path,
    activity: str,
    joint: str = "rightThumbTip",
    low_confidence: str = "drop",
    threshold: float = 0.5,
    grasp="auto",
    grasp_rule: ApertureGraspRule = ApertureGraspRule(),
) -> Trial | None:
    """One EgoDex file → Trial of `joint` (None if fewer than two frames are usable). A frame is unusable
    when its confidence (if the file has `confidences/<joint>`) is below `threshold` or its transform is
    not finite; unusable frames are dropped or, with low_confidence='interpolate', filled from neighbours.

    `grasp`: fill the grasp channel from the thumb-index aperture of the joint's hand (`grasp_rule`); 'auto'
    when the file holds both finger tips, True requires them, False never. The channel does not change which
    frames are kept (the joint's): where a finger tip is untrusted the aperture is interpolated from its
    trusted frames; with fewer than two of those the trial has no channel ('auto') or is unusable (True)."""
    if low_confidence not in LOW_CONFIDENCE_MODES:
        raise ValueError(f"low_confidence: expected one of {LOW_CONFIDENCE_MODES}, got {low_confidence!r}")
    if not (grasp is True or grasp is False or (isinstance(grasp, str) and grasp == "auto")):
        raise ValueError(f"grasp: expected one of {GRASP_MODES}, got {grasp!r}")
    path = data_file(path, "EgoDex file")  # h5py would block on a FIFO
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise ValueError(f"{path}: not a readable HDF5 file ({error})") from None
    where = "transforms"  # what is being decoded, for the error
    try:
        with handle:
            if not isinstance(handle.get("transforms"), h5py.Group):
                raise ValueError(f"{path}: missing group 'transforms'")
            available = sorted(handle["transforms"].keys())
            if joint not in available:
                raise ValueError(
                    f"{path}: unknown joint {joint!r} (no key 'transforms/{joint}'); available: {', '.join(available)}"
                )
            tips = fingertip_joints(joint) if grasp is not False else None
            if grasp is True and (tips is None or not set(tips) <= set(available)):
                wanted = "the thumb and index finger tips of a 'left…' or 'right…' joint" if tips is None else tips
                raise ValueError(
                    f"{path}: grasp=True needs {wanted} in 'transforms'; available: {', '.join(available)}"
                )
            if tips is not None and not set(tips) <= set(available):
                tips = None
            joints = list(dict.fromkeys([joint, *(tips or ())]))  # the thumb tip may be the tracked joint
            transforms, confidences = {}, {}
            for name in joints:
                key = where = f"transforms/{name}"
                transforms[name] = np.asarray(handle[key], dtype=float)
                if transforms[name].ndim != 3 or transforms[name].shape[1:] != (4, 4):
                    raise ValueError(f"{path}: {key} has shape {transforms[name].shape}, expected (N, 4, 4)")
                if transforms[name].shape[0] != transforms[joint].shape[0]:
                    raise ValueError(
                        f"{path}: {key} has {transforms[name].shape[0]} frames, expected "
                        f"{transforms[joint].shape[0]} like transforms/{joint}"
                    )
                if isinstance(handle.get("confidences"), h5py.Group) and name in handle["confidences"]:
                    where = f"confidences/{name}"
                    confidences[name] = np.asarray(handle[where], dtype=float).reshape(-1)
                    if confidences[name].shape[0] != transforms[joint].shape[0]:
                        raise ValueError(
                            f"{path}: confidences/{name} has {confidences[name].shape[0]} values, expected "
                            f"{transforms[joint].shape[0]} like transforms/{joint}"
                        )
            where = "the description attributes"
            description = _description(handle.attrs)
    except ValueError as error:  # numpy's conversions, and UnicodeError (a ValueError) from the attributes
        if str(error).startswith(str(path)):
            raise
        raise ValueError(f"{path}: cannot decode {where}: {error}") from None
    except (OSError, TypeError, KeyError) as error:  # a corrupt dataset, a wrong dtype
        raise ValueError(f"{path}: cannot decode {where}: {type(error).__name__}: {error}") from None

    frames = len(transforms[joint])

    def trusted(names) -> np.ndarray:
        usable = np.ones(frames, dtype=bool)
        for name in names:
            usable &= np.isfinite(transforms[name].reshape(frames, -1)).all(axis=1)
            if name in confidences:
                usable &= np.nan_to_num(confidences[name], nan=-1.0) >= threshold
        return np.flatnonzero(usable)

    good = trusted([joint])
    tips_good = trusted(tips) if tips is not None else None
    if tips_good is not None and tips_good.size < 2:
        if grasp is True:
            return None
        tips = None
    if good.size < 2:
        return None
    time = np.arange(frames) / EGODEX_RATE_HZ
    position = transforms[joint][:, :3, 3]
    rotations = Rotation.from_matrix(transforms[joint][good, :3, :3])
    if low_confidence == "drop":
        time, position = time[good], position[good]
        xyzw = rotations.as_quat()
    else:  # interpolate the untrusted frames from their trusted neighbours (ends held)
        position = np.stack([np.interp(time, time[good], position[good, k]) for k in range(3)], axis=1)
        xyzw = Slerp(time[good], rotations)(np.clip(time, time[good[0]], time[good[-1]])).as_quat()
    grip = held = None
    if tips is not None:  # on the joint's frames; where a finger tip is untrusted, from its trusted neighbours
        tip_gap = transforms[tips[0]][tips_good, :3, 3] - transforms[tips[1]][tips_good, :3, 3]
        aperture = np.interp(time, tips_good / EGODEX_RATE_HZ, np.linalg.norm(tip_gap, axis=1))
        grip, held = aperture_grasp_channel(aperture, grasp_rule)
    return Trial(
        time=time,
        position=position,
        orientation=xyzw[:, [3, 0, 1, 2]],
        force=None,
        torque=None,
        activity=activity,
        source=str(path),
        description=description,
        grip=grip,
        held=held,
    )


def load_egodex(
    path,
    joint: str = "rightThumbTip",
    low_confidence: str = "drop",
    threshold: float = 0.5,
    progress=None,
    grasp="auto",
    grasp_rule: ApertureGraspRule = ApertureGraspRule(),
) -> Dataset:
    """A folder of `<task>/<i>.hdf5` files (or of splits holding them) → Dataset, activity = task folder.

    Files where fewer than two frames pass `threshold` are skipped with one warning counting them.
    `progress`, if given, wraps the iterable of files (e.g. tqdm); `grasp`, `grasp_rule` as
    `read_egodex_file`."""
    root = pathlib.Path(path)
    if not root.is_dir():
        raise ValueError(f"load_egodex: {root} is not a folder")
    files = sorted(root.rglob("*.hdf5"))
    if not files:
        raise ValueError(f"load_egodex: no <task>/<i>.hdf5 files under {root}")
    trials: dict[str, list[Trial]] = {}
    skipped = 0
    for file in progress(files) if progress is not None else files:
        trial = read_egodex_file(file, file.parent.name, joint, low_confidence, threshold, grasp, grasp_rule)
        if trial is None:
            skipped += 1
            continue
        trials.setdefault(file.parent.name, []).append(trial)
    if skipped:
        warnings.warn(
            f"load_egodex: skipped {skipped} of {len(files)} files with fewer than two frames of "
            f"{joint}{' and its finger tips' if grasp is True else ''} at confidence >= {threshold}"
        )
    if not trials:
        raise ValueError(f"load_egodex: no usable trial under {root}")
    return Dataset(trials, source=f"egodex:{root}")


def write_egodex_file(
    path, trial: Trial, joint: str = "rightThumbTip", confidence=None, description: str | None = None, aperture=None
) -> pathlib.Path:
    """Write one trial in the EgoDex layout (samples are taken as consecutive 30 Hz frames). `aperture`
    (N,) m, with a thumb-tip `joint`: also write the hand's index finger tip that far from the thumb tip
    (along the joint frame's x axis), which the loader reads back as the grasp channel."""
    path = pathlib.Path(path)
    tips = fingertip_joints(joint)
    if aperture is not None:
        aperture = np.asarray(aperture, dtype=float)
        if tips is None or tips[0] != joint:
            raise ValueError(f"aperture: needs a thumb-tip joint ('rightThumbTip' or 'leftThumbTip'), got {joint!r}")
        if aperture.shape != (len(trial),) or not (np.isfinite(aperture).all() and (aperture >= 0).all()):
            raise ValueError(f"aperture: expected {len(trial)} finite distances >= 0 (m), got shape {aperture.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    transforms = np.repeat(np.eye(4)[None], len(trial), axis=0)
    transforms[:, :3, 3] = trial.position
    if trial.orientation is not None:
        transforms[:, :3, :3] = Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]]).as_matrix()
    with h5py.File(path, "w") as handle:
        handle.create_dataset(f"transforms/{joint}", data=transforms)
        if aperture is not None:
            index = transforms.copy()
            index[:, :3, 3] += transforms[:, :3, 0] * aperture[:, None]
            handle.create_dataset(f"transforms/{tips[1]}", data=index)
        handle.create_dataset("transforms/camera", data=np.repeat(np.eye(4)[None], len(trial), axis=0))
        if confidence is not None:
            handle.create_dataset(f"confidences/{joint}", data=np.asarray(confidence, dtype=float))
        handle.attrs["llm_description"] = trial.description if description is None else description
        handle.attrs["which_llm_description"] = "1"
        handle.attrs["task"] = trial.activity
    return path
