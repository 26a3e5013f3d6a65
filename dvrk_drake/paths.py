"""Where the project's data files live (models/ at the repository root)."""

from __future__ import annotations

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parents[1] / "models"


def model_path(name: str) -> Path:
    """Absolute path of ``models/<name>``; ValueError naming the file if it does not exist."""
    path = MODELS_DIR / name
    if not path.is_file():
        raise ValueError(
            f"model file '{name}': expected it in {MODELS_DIR}, not found "
            "(run `python -m dvrk_drake.urdf_builder` to generate the URDFs)"
        )
    return path
