"""Learning curves and module activation heatmaps of the experiments' runs (headless, written atomically:
`diagrams.figures`)."""

from __future__ import annotations

import numpy as np

from diagrams.figures import plt, save_figure


def plot_learning_curves(curves: dict, path, title: str, ylabel: str = "episode score", smooth: int = 1):
    """`curves` maps a method name to an array (seeds, episodes); draws the mean with a min-max band."""
    figure, axes = plt.subplots(figsize=(6.4, 4.0))
    for name, values in curves.items():
        values = np.atleast_2d(np.asarray(values, dtype=float))
        if smooth > 1:
            kernel = np.ones(smooth) / smooth
            values = np.array([np.convolve(v, kernel, mode="valid") for v in values])
        episodes = np.arange(1, values.shape[1] + 1)
        mean = values.mean(axis=0)
        axes.plot(episodes, mean, label=f"{name} (n={values.shape[0]})")
        axes.fill_between(episodes, values.min(axis=0), values.max(axis=0), alpha=0.2)
    axes.set_xlabel("episode")
    axes.set_ylabel(ylabel)
    axes.set_ylim(-0.05, 1.05)
    axes.set_title(title)
    axes.grid(alpha=0.3)
    axes.legend(loc="lower right", fontsize=8)
    return save_figure(figure, path)


def plot_activations(times, activations, module_names, path, title: str):
    """Module activation heatmap over time (the paper's Figures 12 and 17)."""
    activations = np.asarray(activations, dtype=float)
    figure, axes = plt.subplots(figsize=(7.0, 1.0 + 0.3 * len(module_names)))
    # Scaled to the data: with K modules the activations sum to 1, so a fixed 0-1 scale hides 32 of them.
    top = float(activations.max()) if activations.size and activations.max() > 0 else 1.0
    image = axes.imshow(
        activations.T,
        aspect="auto",
        cmap="viridis",
        vmin=0.0,
        vmax=top,
        interpolation="nearest",
        extent=[0, len(times), len(module_names) - 0.5, -0.5],
    )
    axes.set_yticks(range(len(module_names)))
    axes.set_yticklabels(module_names, fontsize=7)
    axes.set_xlabel("step")
    axes.set_title(title)
    figure.colorbar(image, ax=axes, label="activation")
    return save_figure(figure, path)
