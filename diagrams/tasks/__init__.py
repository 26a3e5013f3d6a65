"""The simulated surgical tasks as Drake Diagrams, and their TaskSpecs; each is registered once in
`registry` (diagrams.tasks.registry: name, gymnasium id, config, builder, spec, oracle).

* ``task_spec(name, config=None) -> sf_policy.task_spec.TaskSpec``: bounds, scales, image Jacobian.
* ``make_task(name, config=None, meshcat=None) -> SimTask``: the built Diagram with reset/step.
* ``default_config(name)``: the registered default configuration (the paper's C.2 for its three tasks).

``task_names()``: every task registered now, the paper's three (``psm-reach``, ``ecm-static``,
``ecm-active``) first; read live, so a task registered later is known everywhere at once.
"""

from __future__ import annotations

from diagrams.tasks.registry import get_task, task_names

# `import diagrams` reads the registry (diagrams.tasks.registry) to register the gymnasium ids, which runs this
# file; the configs and specs import Drake (dvrk_drake.plant, dvrk_drake.camera), so the names below are
# imported from them when first used (PEP 562), and reading the registry imports no Drake.
_FROM_CONFIG = (
    "CONTROL_PERIOD",
    "ECM_STEP_BOUND",
    "MODES",
    "PSM_STEP_BOUND",
    "VISIONS",
    "EcmTrackConfig",
    "PsmReachConfig",
)
_FROM_SPEC = ("image_jacobian", "task_spec")

__all__ = [
    "task_names",
    "MODES",
    "VISIONS",
    "CONTROL_PERIOD",
    "PSM_STEP_BOUND",
    "ECM_STEP_BOUND",
    "PsmReachConfig",
    "EcmTrackConfig",
    "default_config",
    "task_spec",
    "image_jacobian",
    "make_task",
]


def default_config(name: str):
    """The registered default configuration of task `name`."""
    return get_task(name).default_config()


def make_task(name: str, config=None, meshcat=None, station_factory=None):
    """Build task `name` (its Diagram, Simulator and reset logic) under `config` (default: its registered
    default); `station_factory` as in diagrams.tasks.base.SimTask (default: the simulated station)."""
    return get_task(name).build(config, meshcat, station_factory)


def __getattr__(name: str):
    if name in _FROM_CONFIG:
        from diagrams.tasks import config as module
    elif name in _FROM_SPEC:
        from diagrams.tasks import spec as module
    else:
        raise AttributeError(f"module 'diagrams.tasks' has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value
    return value
