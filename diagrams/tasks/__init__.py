"""The three simulated surgical tasks (paper C.2) as Drake Diagrams, and their TaskSpecs.

* ``task_spec(name, config=None) -> sf_policy.task_spec.TaskSpec``: bounds, scales, image Jacobian.
* ``make_task(name, config=None, meshcat=None) -> SimTask``: the built Diagram with reset/step.
* ``default_config(name)``: the paper's configuration (PsmReachConfig or EcmTrackConfig).

Task names: ``psm-reach``, ``ecm-static``, ``ecm-active``.
"""
from __future__ import annotations

from diagrams.tasks.config import (
    CONTROL_PERIOD,
    ECM_STEP_BOUND,
    MODES,
    PSM_STEP_BOUND,
    TASK_NAMES,
    VISIONS,
    EcmTrackConfig,
    PsmReachConfig,
    default_config,
)
from diagrams.tasks.spec import image_jacobian, task_spec

__all__ = ["TASK_NAMES", "MODES", "VISIONS", "CONTROL_PERIOD", "PSM_STEP_BOUND", "ECM_STEP_BOUND",
           "PsmReachConfig", "EcmTrackConfig", "default_config", "task_spec", "image_jacobian", "make_task"]


def make_task(name: str, config=None, meshcat=None):
    """Build task `name` (its Diagram, Simulator and reset logic) under `config` (default: paper C.2)."""
    if name not in TASK_NAMES:
        raise ValueError(f"task name: expected one of {TASK_NAMES}, got {name!r}")
    config = default_config(name) if config is None else config
    if name == "psm-reach":
        from diagrams.tasks.psm_reach import PsmReachTask

        if not isinstance(config, PsmReachConfig):
            raise ValueError(f"config: task 'psm-reach' takes a PsmReachConfig, got {type(config).__name__}")
        return PsmReachTask(config, meshcat)
    from diagrams.tasks.ecm_track import EcmTrackTask

    if not isinstance(config, EcmTrackConfig):
        raise ValueError(f"config: task {name!r} takes an EcmTrackConfig, got {type(config).__name__}")
    if config.moving != (name == "ecm-active"):
        raise ValueError(f"config.moving: task {name!r} needs moving={name == 'ecm-active'}, got {config.moving}")
    return EcmTrackTask(config, meshcat)
