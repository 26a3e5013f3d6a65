"""Human daily-activity (ADL) data for skill pretraining: trials, datasets, loaders, augmentation, the
transferable representation (f, g) and (s, a, r, s') transitions in Z.

`load_adl('builtin')` gives the synthetic stand-in set (see `builtin`); `dim:PATH` and `egodex:PATH` load
recorded data; `nonhuman` (or `nonhuman:SET`) gives the non-human control motion matched to the built-in
trials of an ADL set (default `ours`, see `nonhuman`), `nonhuman:SOURCE[#SKILL,...]` the same matched to any
other source's trials (its named activities); `lasa[:PATH]` and `invariants[:PATH]` the real human
recordings that ship inside packages (see `recorded`). `write_egodex_style` writes hand-centred EgoDex-layout
copies of built-in trials (see `hand_centred`).
"""

from __future__ import annotations

from .augment import AugmentConfig, augment, resample, transform_trial
from .builtin import (
    BUILTIN_ACTIVITIES,
    GRASP_ACTIVITIES,
    OBSTACLE_ACTIVITIES,
    BuiltinConfig,
    builtin_dataset,
    synthesize_trial,
)
from .dim import DimSchema, load_dim, read_dim_file, write_dim
from .egodex import ApertureGraspRule, aperture_grasp_channel, load_egodex, read_egodex_file, write_egodex_file
from .features import NearestCentroid, held_out_accuracy, kinematic_features
from .hand_centred import HandPostureConfig, write_egodex_style
from .nonhuman import NONHUMAN_ACTIVITIES, nonhuman_dataset
from .recorded import load_invariants, load_lasa
from .representation import Representation, RepresentationConfig, robot_step_bound_z
from .rewards import ACTIVITY_REWARDS, KNOWN_REWARD, REWARD_FAMILIES
from .transitions import Transitions, make_transitions
from .trial import Dataset, Trial

__all__ = [
    "AugmentConfig",
    "augment",
    "resample",
    "transform_trial",
    "BUILTIN_ACTIVITIES",
    "GRASP_ACTIVITIES",
    "OBSTACLE_ACTIVITIES",
    "BuiltinConfig",
    "builtin_dataset",
    "synthesize_trial",
    "DimSchema",
    "load_dim",
    "read_dim_file",
    "write_dim",
    "ApertureGraspRule",
    "aperture_grasp_channel",
    "load_egodex",
    "read_egodex_file",
    "write_egodex_file",
    "NearestCentroid",
    "held_out_accuracy",
    "kinematic_features",
    "HandPostureConfig",
    "write_egodex_style",
    "NONHUMAN_ACTIVITIES",
    "nonhuman_dataset",
    "load_invariants",
    "load_lasa",
    "Representation",
    "RepresentationConfig",
    "robot_step_bound_z",
    "ACTIVITY_REWARDS",
    "KNOWN_REWARD",
    "REWARD_FAMILIES",
    "Transitions",
    "make_transitions",
    "Dataset",
    "Trial",
    "ADL_SETS",
    "GRASP_SETS",
    "OBSTACLE_SETS",
    "RECORDED_SETS",
    "load_adl",
    "adl_set",
]

ADL_SETS: dict[str, list[str]] = {
    "ours": ["spoon-pick", "fork-spear", "measuring-cup-scoop-pour"],
    "set1-text": ["spoon-pick", "fork-spear", "spoon-scoop-pour"],
    "set2-text": ["spoon-pick", "fork-spear", "pizza-wheel"],
    "set1-fig": ["hand-wipe", "stir-cup", "place-object"],
    "set2-fig": ["hammer", "paint", "sweep"],
}
# The built-in activities with a grasp channel (builtin.GRASP_ACTIVITIES): the set the grasp tasks map onto.
GRASP_SETS: dict[str, list[str]] = {"pick-place": list(GRASP_ACTIVITIES)}
# The built-in activities with an obstacle channel: the set the obstacle tasks map onto.
OBSTACLE_SETS: dict[str, list[str]] = {"over-object": list(OBSTACLE_ACTIVITIES)}
# Sets of the recorded data (sf_policy.adl.recorded): LASA's first three shapes in alphabetical order (chosen
# by name, before any result), and both tool-pose activities.
RECORDED_SETS: dict[str, list[str]] = {
    "lasa-3": ["Angle", "BendedLine", "CShape"],
    "invariants": ["pouring", "scooping"],
}


def load_adl(
    spec: str = "builtin",
    seed: int = 0,
    progress=None,
    dim_schema: DimSchema | None = None,
    egodex_joint: str = "rightThumbTip",
    trials_per_activity: int | None = None,
    activities=None,
) -> Dataset:
    """'builtin' (synthetic stand-in, seeded; `trials_per_activity` defaults to 50; `activities` picks built-in
    activities, OBSTACLE_ACTIVITIES included, and defaults to BUILTIN_ACTIVITIES), 'dim:PATH' or
    'egodex:PATH' → Dataset.

    `progress`, if given, wraps long iterables (e.g. tqdm); sf_policy itself does not import tqdm."""
    if not isinstance(spec, str):
        raise ValueError(
            f"spec: expected 'builtin', 'nonhuman[:SET]', 'lasa[:PATH]', 'invariants[:PATH]', 'dim:PATH' or 'egodex:PATH', got {spec!r}"
        )
    if spec == "builtin":
        return builtin_dataset(seed, trials_per_activity=trials_per_activity, activities=activities, progress=progress)
    kind, _, path = spec.partition(":")
    if kind == "lasa":
        return load_lasa(path or None)
    if kind == "invariants":
        return load_invariants(path or None)
    if kind == "nonhuman":
        if not path or path in {**ADL_SETS, **GRASP_SETS, **OBSTACLE_SETS, **RECORDED_SETS}:
            human = builtin_dataset(seed, trials_per_activity=trials_per_activity, activities=adl_set(path or "ours"))
            return nonhuman_dataset(human, seed)
        # nonhuman:SOURCE[#SKILL,...]: matched to any source's trials (the run's --adl / --skills)
        source, _, skills = path.partition("#")
        if source.startswith("nonhuman"):
            raise ValueError(f"spec: non-human motion is matched to human data, got {spec!r}")
        human = load_adl(source, seed=seed, progress=progress, trials_per_activity=trials_per_activity)
        if skills:
            human = human.subset([name for name in skills.split(",") if name])
        return nonhuman_dataset(human, seed)
    if kind == "dim" and path:
        return load_dim(path, dim_schema or DimSchema(), progress=progress)
    if kind == "egodex" and path:
        return load_egodex(path, joint=egodex_joint, progress=progress)
    raise ValueError(
        f"spec: expected 'builtin', 'nonhuman[:SET]', 'lasa[:PATH]', 'invariants[:PATH]', 'dim:PATH' or 'egodex:PATH', got {spec!r}"
    )


def adl_set(name: str) -> list[str]:
    """The activities of a named ADL set (see ADL_SETS and RECORDED_SETS)."""
    sets = {**ADL_SETS, **GRASP_SETS, **OBSTACLE_SETS, **RECORDED_SETS}
    if name not in sets:
        raise ValueError(f"ADL set {name!r} unknown; expected one of {', '.join(sets)}")
    return list(sets[name])
