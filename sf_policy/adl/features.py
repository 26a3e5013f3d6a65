"""Simple kinematic features of a trial (path length, curvature, speed profile, extent, rhythm) and a
nearest-centroid classifier on them, to check that activities are kinematically distinct."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import find_peaks

from .trial import Trial

SPEED_PROFILE_BINS = 8
FEATURE_NAMES = (
    [
        "log_duration",
        "log_path_length",
        "straightness",
        "log_mean_speed",
        "peak_over_mean_speed",
        "log_median_curvature",
        "speed_peaks_per_second",
        "vertical_fraction",
        "net_vertical_over_path",
    ]
    + [f"log_extent_{k}" for k in range(3)]
    + [f"speed_profile_{k}" for k in range(SPEED_PROFILE_BINS)]
)


def kinematic_features(trial: Trial, smoothing_s: float = 0.1) -> np.ndarray:
    """Feature vector (see FEATURE_NAMES); the path is smoothed over `smoothing_s` first so that tremor
    does not dominate speed and curvature."""
    if len(trial) < 5:
        raise ValueError(f"trial {trial.source}: expected at least 5 samples for features, got {len(trial)}")
    dt = trial.sample_period
    window = max(int(round(smoothing_s / dt)), 1)
    position = uniform_filter1d(trial.position, size=window, axis=0, mode="nearest")
    velocity = np.gradient(position, trial.time, axis=0)
    acceleration = np.gradient(velocity, trial.time, axis=0)
    speed = np.linalg.norm(velocity, axis=1)
    step = np.linalg.norm(np.diff(position, axis=0), axis=1)
    path = float(step.sum()) + 1e-9
    moving = speed > 0.2 * speed.max()
    curvature = np.linalg.norm(np.cross(velocity, acceleration), axis=1) / np.maximum(speed**3, 1e-12)
    median_curvature = float(np.median(curvature[moving])) if moving.any() else 0.0
    peaks, _ = find_peaks(speed, prominence=0.2 * speed.max())
    centred = position - position.mean(axis=0)
    extents = np.sqrt(np.maximum(np.linalg.svd(centred, compute_uv=False) ** 2 / len(position), 1e-12))
    profile = np.interp(np.linspace(0, 1, SPEED_PROFILE_BINS), np.linspace(0, 1, len(speed)), speed)
    return np.concatenate(
        [
            [
                np.log(trial.duration),
                np.log(path),
                np.linalg.norm(position[-1] - position[0]) / path,
                np.log(path / trial.duration),
                speed.max() / (speed.mean() + 1e-12),
                np.log(median_curvature + 1e-3),
                len(peaks) / trial.duration,
                np.abs(np.diff(position[:, 2])).sum() / path,
                (position[-1, 2] - position[0, 2]) / path,
            ],
            np.log(extents),
            profile / (speed.max() + 1e-12),
        ]
    )


class NearestCentroid:
    """Nearest class centroid on standardised features."""

    def fit(self, features: np.ndarray, labels) -> "NearestCentroid":
        features = np.asarray(features, dtype=float)
        labels = np.asarray(labels)
        self.mean_ = features.mean(axis=0)
        self.std_ = features.std(axis=0) + 1e-9
        standard = (features - self.mean_) / self.std_
        self.classes_ = np.unique(labels)
        self.centroids_ = np.stack([standard[labels == c].mean(axis=0) for c in self.classes_])
        return self

    def predict(self, features: np.ndarray) -> np.ndarray:
        standard = (np.asarray(features, dtype=float) - self.mean_) / self.std_
        distance = ((standard[:, None, :] - self.centroids_[None]) ** 2).sum(axis=2)
        return self.classes_[np.argmin(distance, axis=1)]


def held_out_accuracy(dataset, test_fraction: float = 0.3, seed: int = 0) -> tuple[float, dict]:
    """Accuracy of a nearest-centroid classifier trained on part of each activity's trials and tested on
    the rest; returns (overall accuracy, per-activity accuracy)."""
    rng = np.random.default_rng(seed)
    train_x, train_y, test_x, test_y = [], [], [], []
    for activity in dataset.activities():
        trials = dataset.trials(activity)
        order = rng.permutation(len(trials))
        n_test = max(int(round(test_fraction * len(trials))), 1)
        for rank, index in enumerate(order):
            (test_x if rank < n_test else train_x).append(kinematic_features(trials[index]))
            (test_y if rank < n_test else train_y).append(activity)
    model = NearestCentroid().fit(np.array(train_x), train_y)
    predicted = model.predict(np.array(test_x))
    test_y = np.array(test_y)
    per_activity = {a: float(np.mean(predicted[test_y == a] == a)) for a in dataset.activities()}
    return float(np.mean(predicted == test_y)), per_activity
