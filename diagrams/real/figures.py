"""The real tasks' figures (Figs. 9-11)."""

from __future__ import annotations

import numpy as np

from diagrams.figures import plt, save_figure


def plot_grasp_grid(success, distance, threshold: float, path):
    """Fig. 9: success (green) / failure (red) per gauze position (rows) and attempt (columns), with the
    final jaw-tip distance to the gauze centre in mm; grey = not run."""
    success = np.atleast_2d(np.asarray(success, float))
    distance = np.atleast_2d(np.asarray(distance, float))
    gauze_count, attempts = success.shape
    colours = np.ones((gauze_count, attempts, 3)) * 0.85
    colours[success == 1.0] = (0.30, 0.69, 0.31)
    colours[success == 0.0] = (0.90, 0.30, 0.24)
    figure, axes = plt.subplots(figsize=(1.0 + 0.8 * attempts, 1.0 + 0.55 * gauze_count))
    axes.imshow(colours, aspect="auto", interpolation="nearest")
    for g in range(gauze_count):
        for a in range(attempts):
            if np.isfinite(distance[g, a]):
                axes.text(a, g, f"{1000 * distance[g, a]:.1f}", ha="center", va="center", fontsize=7)
    axes.set_xticks(range(attempts))
    axes.set_xticklabels([str(a + 1) for a in range(attempts)])
    axes.set_yticks(range(gauze_count))
    axes.set_yticklabels([f"gauze {g + 1} ({int(np.nansum(success[g]))}/{attempts})" for g in range(gauze_count)])
    axes.set_xlabel("attempt")
    done = np.isfinite(success)
    rate = np.nanmean(success) if done.any() else float("nan")
    axes.set_title(
        f"PSM reach and grasp: success = jaw tip within {1000 * threshold:.0f} mm (mm shown); rate {rate:.2f}",
        fontsize=9,
    )
    return save_figure(figure, path)


def plot_error_over_time(times, values, path, title: str, ylabel: str, label: str, threshold: float | None = None):
    """Figs. 10/11: one line per trial/run of an error against time since the trial started (the first point
    is the view at reset; the legend's mean is over the steps after it, as in the summary)."""
    figure, axes = plt.subplots(figsize=(6.4, 4.0))
    for index, (t, v) in enumerate(zip(times, values)):
        if len(t):
            t = np.asarray(t, float) - t[0]
            v = np.asarray(v, float)
            mean = np.nanmean(v[1:]) if len(v) > 1 else float("nan")
            axes.plot(t, v, label=f"{label} {index + 1} (mean over steps {mean:.3g})")
    if threshold is not None:
        axes.axhline(threshold, color="k", linestyle="--", linewidth=1, label=f"threshold {threshold:g}")
    axes.set_xlabel("time in trial (s)")
    axes.set_ylabel(ylabel)
    axes.set_title(title, fontsize=10)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="upper right")
    return save_figure(figure, path)
