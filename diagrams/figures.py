"""Headless figures: matplotlib's pyplot on the Agg backend (`plt`) and `save_figure`, which writes a figure
atomically; what every plot of the package draws with (the experiments' curves, the ADL trajectories, the real
tasks' figures)."""

from __future__ import annotations

import os
import pathlib
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from diagrams.files import publish  # noqa: E402

__all__ = ["plt", "save_figure"]


def save_figure(figure, path) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp" + path.suffix)
    os.close(handle)
    try:
        figure.savefig(temporary, dpi=120, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
        publish(temporary, path)
    finally:
        plt.close(figure)
        if os.path.exists(temporary):
            os.remove(temporary)
    return path
