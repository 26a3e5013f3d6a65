"""Hand-centred copies of built-in tool trials in the EgoDex layout: the hand-centred ADL source of the
dataset-source ablation (paper 7.5), read back with the EgoDex loader (`sf_policy.adl.egodex`)."""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

import h5py
import numpy as np
from scipy.spatial.transform import Rotation

from .augment import resample
from .builtin import builtin_dataset


@dataclass(frozen=True)
class HandPostureConfig:
    """How the EgoDex-style hand-centred copy of a built-in tool trajectory is made (7.5; own model: the paper
    gives none). Offsets are in the tool frame (the trial's orientation), metres: the hand holds
    the tool, so each joint sits at a fixed offset from the tool tip that rotates with the tool, with a
    per-trial grip change and per-frame tracking noise on top (ARKit hand tracking is noisier than a
    tool-mounted tracker)."""

    joint_offsets: tuple = (
        ("rightThumbTip", (-0.09, 0.015, 0.02)),
        ("rightIndexFingerTip", (-0.08, -0.01, 0.025)),
        ("rightHand", (-0.14, 0.0, 0.04)),
    )
    grip_jitter_m: float = 0.01  # per-trial change of the offsets (s.d. per axis)
    noise_m: float = 0.003  # per-frame tracking noise (s.d. per axis)
    low_confidence_fraction: float = 0.02  # frames marked low confidence (the loader drops them)
    rate_hz: float = 30.0  # EgoDex frame rate


def write_egodex_style(
    out_dir, activities, trials_per_activity: int, seed: int = 0, config: HandPostureConfig = HandPostureConfig()
) -> dict:
    """Hand-joint copies of built-in trials in the EgoDex HDF5 layout (`<task>/<i>.hdf5`: transforms/<joint>
    N x 4 x 4 in a world frame, confidences/<joint>, transforms/camera, description attributes), at 30 Hz."""
    out = pathlib.Path(out_dir)
    dataset = builtin_dataset(seed=seed, trials_per_activity=trials_per_activity, activities=list(activities))
    rng = np.random.default_rng([seed, 7_5])
    written = 0
    for activity in dataset.activities():
        for index, trial in enumerate(dataset.trials(activity)):
            trial = resample(trial, 1.0 / config.rate_hz)
            count = len(trial)
            rotation = Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]])
            folder = out / activity
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{index}.hdf5"
            with h5py.File(path, "w") as handle:
                camera = np.repeat(np.eye(4)[None], count, axis=0)
                camera[:, :3, 3] = trial.position.mean(axis=0) + np.array([0.0, -0.4, 0.4])
                handle.create_dataset("transforms/camera", data=camera)
                confidence_mask = rng.random(count) < config.low_confidence_fraction
                confidence_mask[[0, -1]] = False
                for joint, offset in config.joint_offsets:
                    grip = np.asarray(offset) + rng.normal(0.0, config.grip_jitter_m, 3)
                    transforms = np.repeat(np.eye(4)[None], count, axis=0)
                    transforms[:, :3, :3] = rotation.as_matrix()
                    transforms[:, :3, 3] = (
                        trial.position + rotation.apply(grip) + rng.normal(0.0, config.noise_m, (count, 3))
                    )
                    handle.create_dataset(f"transforms/{joint}", data=transforms)
                    handle.create_dataset(
                        f"confidences/{joint}", data=np.where(confidence_mask, 0.2, 0.95).astype(float)
                    )
                handle.attrs["llm_description"] = (
                    f"{activity.replace('-', ' ')} (hand-centred copy of a built-in trial)"
                )
                handle.attrs["which_llm_description"] = "1"
                handle.attrs["task"] = activity
                handle.attrs["session_name"] = f"builtin-seed{seed}"
            written += 1
    return {"folder": str(out), "files": written, "activities": list(dataset.activities())}
