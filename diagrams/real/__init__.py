"""The real-world tasks (paper Appendix C.3, Figs. 9-11) on the rig, and the hardware switch for the
simulated task diagrams.

Modules: `config` (RealConfig, the YAML of ``dvrk-sf real``), `log` (the run log), `rig` (the hardware
switch), `tasks` (the real tasks' diagrams), `protocols` (one class per real task, `PROTOCOLS`), `policies`,
`runner` (RealRun) and `figures`.

Hardware switch: the rig is a `DvrkScenario` (``RealConfig.scenario``); `rig_station_factory(rig)` is a
``(DvrkScenario, meshcat) -> station`` callable that builds the task's scenario `on_rig` (the rig's driver,
mounts and camera); every task class takes it as ``station_factory`` (`make_task_on_hardware(name, config,
rig)` does that for the simulated tasks), so the same task code builds on the simulated or the hardware
station, and one YAML file runs a protocol on the robot or, with ``driver: !SimulatedDriver {}``, in
simulation.

Real tasks (`REAL_TASKS`, one `protocols` class each), run by `RealRun` (used by ``dvrk-sf real``):

* ``psm-reach-grasp``: the PSM reach task (observation tip - goal, Cartesian increments) towards a gauze
  pad; when the jaw tip enters the grasp area the jaw opens, then closes. Protocol: ``gauze_count``
  positions x ``attempts`` attempts x at most ``max_steps`` steps; between positions the operator is
  prompted to move the gauze. Success: jaw tip within ``success_threshold`` (3 mm, Fig. 9 caption) of the
  gauze centre after the close. Where the gauze is (``gauze_source``):
  ``planned``: positions drawn uniformly in ``gauze_area`` (seeded); the operator places the pad there and
  confirms (or types the measured centre);  ``operator``: the operator types each centre ("x y [z]",
  world metres);  ``camera``: `detect_gauze` on the ECM image, back-projected onto the plane z = gauze_z
  through the ECM joints, ``scenario.plant.ecm_mount`` and the camera model (needs the ECM and the camera
  enabled, and a registered ``psm_mount`` / ``ecm_mount``).
* ``ecm-localize``: centre a gauze pad in the ECM image (centroid by `detect_gauze`), success
  ||s_t - c|| <= 25 px, ``trials`` trials (Fig. 10: ten) from randomised start joints.
* ``ecm-track-tool``: keep a coloured label on a tool tip (`detect_label`) near the image centre while an
  operator moves the tool; ``runs`` runs (Fig. 11: three); the per-frame normalised pixel distance is logged
  and plotted.

Every run writes ``log.jsonl`` (one JSON object a line, appended with one ``os.write`` each, so a crash
never leaves a torn line; fsync at episode ends): every command sent to an arm, every step (observation,
action, measured joints), every safety intervention (filter and station), operating-state changes, faults,
prompts, and a summary; plus the figures and ``summary.json``.
"""

from diagrams.real.config import (
    POLICIES,
    DetectorOptions,
    EcmLocalizeOptions,
    EcmTrackToolOptions,
    PolicyOptions,
    PsmGraspOptions,
    RealConfig,
    load_real_config,
)
from diagrams.real.log import LoggedTransport, RunLog, read_run_log
from diagrams.real.policies import ImageServoOracle, ReachOracle, make_policy, resolve_checkpoint
from diagrams.real.protocols import PROTOCOLS, REAL_TASKS, RealProtocol, RunStopped
from diagrams.real.rig import make_task_on_hardware, on_rig, open_arms, rig_station_factory
from diagrams.real.runner import RealRun, default_run_dir, station_counts
from diagrams.real.tasks import RealEcmTask, RealPsmGraspTask, gauze_position_from_image

__all__ = [
    "DetectorOptions",
    "EcmLocalizeOptions",
    "EcmTrackToolOptions",
    "PolicyOptions",
    "PsmGraspOptions",
    "RealConfig",
    "load_real_config",
    "LoggedTransport",
    "RunLog",
    "read_run_log",
    "ImageServoOracle",
    "ReachOracle",
    "make_policy",
    "resolve_checkpoint",
    "POLICIES",
    "PROTOCOLS",
    "REAL_TASKS",
    "RealProtocol",
    "RunStopped",
    "make_task_on_hardware",
    "on_rig",
    "open_arms",
    "rig_station_factory",
    "RealRun",
    "default_run_dir",
    "station_counts",
    "RealEcmTask",
    "RealPsmGraspTask",
    "gauze_position_from_image",
]
