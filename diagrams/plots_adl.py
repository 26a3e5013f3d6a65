"""Figure-15-style plot: 3-D ADL tool trajectories, normalised for translation and scale."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from diagrams.figures import plt, save_figure

FRAMES = ("tool", "world")


def normalised_path(trial, frame: str = "tool") -> np.ndarray:
    """The trial's positions relative to its first point, in the initial tool frame (`frame='tool'`, when
    the trial has an orientation) or the world frame, divided by the largest distance from the start."""
    if frame not in FRAMES:
        raise ValueError(f"frame: expected one of {FRAMES}, got {frame!r}")
    relative = trial.position - trial.position[0]
    if frame == "tool" and trial.orientation is not None:
        initial = Rotation.from_quat(trial.orientation[0, [1, 2, 3, 0]])
        relative = initial.inv().apply(relative)
    radius = float(np.linalg.norm(relative, axis=1).max())
    return relative / radius if radius > 0 else relative


def plot_activities(dataset, activities, path, trials_per_activity: int = 10, frame: str = "tool"):
    """One 3-D panel per activity with up to `trials_per_activity` normalised trials; returns the path."""
    activities = list(activities)
    if not activities:
        raise ValueError("activities: expected at least one activity name")
    if trials_per_activity < 1:
        raise ValueError(f"trials_per_activity: expected >= 1, got {trials_per_activity}")
    columns = min(len(activities), 4)
    rows = math.ceil(len(activities) / columns)
    figure = plt.figure(figsize=(3.6 * columns, 3.4 * rows))
    colours = plt.get_cmap("viridis")
    for panel, activity in enumerate(activities, start=1):
        trials = dataset.trials(activity)[:trials_per_activity]
        axes = figure.add_subplot(rows, columns, panel, projection="3d")
        for k, trial in enumerate(trials):
            xyz = normalised_path(trial, frame)
            axes.plot(
                xyz[:, 0], xyz[:, 1], xyz[:, 2], lw=0.8, alpha=0.8, color=colours(0.9 * k / max(len(trials) - 1, 1))
            )
            axes.scatter(*xyz[-1], s=6, color="black")
        axes.set_title(f"{activity} (n={len(trials)})", fontsize=9)
        for setter in (axes.set_xlim, axes.set_ylim, axes.set_zlim):
            setter(-1, 1)
        axes.tick_params(labelsize=6)
    figure.suptitle(
        f"{dataset.source}: trajectories in the {frame} frame, normalised for translation and scale", fontsize=10
    )
    return save_figure(figure, path)
