"""The method's pipeline as library calls: ADL data → pretrained modules → online adaptation on a task.

`dvrk-sf pretrain`, `adapt`, `demo`, `compare` and `ablate` are thin layers over these functions. Pretraining
has one path (`pretraining_data`, then `pretrain_checkpoint`) and one cache key (`PretrainRequest.key`), for
the commands and for the experiments' sweep jobs alike.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from dataclasses import dataclass, fields, replace

import numpy as np

from diagrams.files import ROOT_MARK, rebase_paths
from diagrams.tasks.registry import TaskEntry, as_task_entry, get_task, task_names
from sf_policy.adl import (
    ACTIVITY_REWARDS,
    ADL_SETS,
    GRASP_SETS,
    OBSTACLE_SETS,
    Representation,
    Transitions,
    load_adl,
    make_transitions,
)
from sf_policy.adl.builtin import ALL_ACTIVITIES
from sf_policy.adl.rewards import task_families
from sf_policy.checkpoint import package_version
from sf_policy.pretrain import PretrainConfig, group_transitions, pretrain

PAPER_TASKS = task_names(("paper",))


def resolve_skills(text, available) -> list[str]:
    """A named ADL set (`ours`, `set1-text`, …) or activity names (comma-separated text or a list),
    checked against `available`."""
    skills = [str(s).strip() for s in (text if isinstance(text, (list, tuple)) else str(text).split(","))]
    skills = [s for s in skills if s]
    named_sets = {**ADL_SETS, **GRASP_SETS, **OBSTACLE_SETS}
    if len(skills) == 1 and skills[0] in named_sets:
        skills = list(named_sets[skills[0]])
    if not skills:
        raise ValueError(f"skills: expected activity names or a set name ({', '.join(named_sets)}), got {text!r}")
    if len(set(skills)) != len(skills):
        raise ValueError(f"skills: an activity is listed twice in {skills}")
    unknown = [s for s in skills if s not in available]
    if unknown:
        raise ValueError(f"skills: unknown activities {unknown}; available: {', '.join(sorted(available))}")
    return skills


@dataclass(frozen=True)
class PretrainRequest:
    """Everything that decides a pretrained checkpoint (so equal requests can share one file)."""

    task: str
    skills: tuple
    adl: str = "builtin"
    steps: int = 3000
    seed: int = 0
    grouping: str = "modular"
    augment: int = 2
    builtin_trials: int | None = None
    feature_dim: int = PretrainConfig.feature_dim
    counterfactual: int = 1  # replays of each transition with random actions (sf_policy.adl.transitions)
    reward_families: tuple = ACTIVITY_REWARDS  # the rewards pretrained on (sf_policy.adl.rewards)
    # Seed of the ADL data (built-in and non-human synthesis); None: `seed` seeds the data and the transitions,
    # otherwise the transitions draw from (seed, data_seed), so training seeds vary over one data set.
    data_seed: int | None = None
    vision: str | None = None  # the vision option of a task that has one (kept in the checkpoint's TaskSpec)

    def __post_init__(self):
        # Job dicts come back from JSON with lists.
        object.__setattr__(self, "skills", tuple(self.skills))
        object.__setattr__(self, "reward_families", tuple(self.reward_families))

    def as_kwargs(self) -> dict:
        """The request as JSON-ready keyword arguments: `PretrainRequest(**request.as_kwargs())` gives it back."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {name: list(v) if isinstance(v, tuple) else v for name, v in values.items()}

    def key(self, root=None) -> str:
        """Hash of the request and of the training recipe it runs with (network sizes, losses, package
        version), so a cache never serves a checkpoint trained by another recipe. Paths inside `root` (a run
        folder) are hashed relative to it, so a moved run folder keeps its keys."""
        recipe = {
            k: v
            for k, v in PretrainConfig().to_dict().items()
            if k not in ("steps", "seed", "progress", "reward_families")
        }
        request = self.as_kwargs()
        if root is not None:
            request = rebase_paths(request, str(pathlib.Path(root)), ROOT_MARK)
        payload = json.dumps(
            {"request": request, "recipe": recipe, "version": package_version()},
            sort_keys=True,
            default=list,
        )
        return hashlib.sha1(payload.encode()).hexdigest()[:12]


def task_spec_for(task: str, vision: str | None = None):
    """The task's TaskSpec under its default config, with `vision` applied when the task has that option."""
    if task not in task_names():
        raise ValueError(f"task: expected one of {task_names()}, got {task!r}")
    entry = get_task(task)
    config = None
    if vision is not None and entry.vision:
        config = replace(entry.default_config(), vision=vision)
    return entry.task_spec(config)


def pretraining_families(spec, reward_families) -> tuple:
    """The reward families pretraining on `spec` trains: a grasp task adds its grasp families, an obstacle task
    its obstacle family."""
    return task_families(reward_families, spec.grasp is not None, spec.obstacle is not None)


@dataclass(frozen=True)
class PretrainingData:
    """What a request pretrains on: the task's spec, the representation (f, g) fitted on the skills' trials,
    and per skill its transitions in Z."""

    spec: object
    representation: Representation
    by_activity: dict
    reward_families: tuple = ACTIVITY_REWARDS  # the request's, with the grasp families on a grasp task

    def modules(self, grouping: str) -> dict:
        return group_transitions(self.by_activity, grouping)


def pretraining_data(request: PretrainRequest, dataset=None) -> PretrainingData:
    """Load the request's ADL data (unless `dataset` is given), fit the representation on its skills' trials
    and build each skill's transitions in Z."""
    spec = task_spec_for(request.task, request.vision)
    data_seed = request.seed if request.data_seed is None else request.data_seed
    if dataset is None and request.adl == "builtin":  # the skills only: same trials, and the obstacle activities
        skills = resolve_skills(list(request.skills), ALL_ACTIVITIES)
        dataset = load_adl("builtin", seed=data_seed, trials_per_activity=request.builtin_trials, activities=skills)
    dataset = dataset or load_adl(request.adl, seed=data_seed, trials_per_activity=request.builtin_trials)
    skills = resolve_skills(list(request.skills), dataset.activities())
    trials = [t for s in skills for t in dataset.trials(s)]
    representation = Representation().fit(trials, spec)
    rng = np.random.default_rng(request.seed if request.data_seed is None else [request.seed, request.data_seed])
    families = pretraining_families(spec, request.reward_families)
    by_activity = {}
    for skill in skills:
        transitions = make_transitions(
            dataset.trials(skill),
            spec,
            representation,
            rng,
            augment_copies=request.augment,
            counterfactual_copies=request.counterfactual,
            reward_families=families,
        )
        if len(transitions) == 0:
            raise ValueError(f"skills: activity {skill!r} of {request.adl} gives no transitions for {request.task!r}")
        by_activity[skill] = transitions
    return PretrainingData(spec, representation, by_activity, families)


def pretrain_checkpoint(
    request: PretrainRequest,
    out_path,
    resume: bool = True,
    progress: bool = False,
    dataset=None,
    on_data=None,
    data: PretrainingData | None = None,
    **training,
):
    """Pretrain the modules of `request` into `out_path` (resuming a partial file); returns the PretrainResult.

    `data` is the request's pretraining_data when the caller built it already; `training` overrides
    PretrainConfig fields that do not change the result's meaning (batch_size, checkpoint_every, threads,
    log_every); `on_data(modules)` is told the training sets before training."""
    data = data or pretraining_data(request, dataset)
    modules = data.modules(request.grouping)
    if on_data is not None:
        on_data(modules)
    config = PretrainConfig(
        steps=request.steps,
        seed=request.seed,
        feature_dim=request.feature_dim,
        reward_families=tuple(data.reward_families),
        **training,
    )
    from diagrams.progress import progress_bar as bar

    progress_bar = bar if progress else None
    extra = {
        "adl": request.adl,
        "skills": list(request.skills),
        "task": data.spec.name,
        "grouping": request.grouping,
        "augment": request.augment,
        "builtin_trials": request.builtin_trials,
    }
    return pretrain(
        modules,
        config,
        out_path=out_path,
        resume=resume,
        representation=data.representation.to_dict(),
        task_spec={f.name: getattr(data.spec, f.name) for f in fields(data.spec)},
        extra_config=extra,
        progress_bar=progress_bar,
    )


def cached_checkpoint(request: PretrainRequest, cache_dir, progress: bool = False, dataset=None) -> pathlib.Path:
    """The checkpoint for `request` in `cache_dir`, pretrained there first if it is not complete yet."""
    from sf_policy.checkpoint import load_checkpoint

    path = pathlib.Path(cache_dir) / f"sf-{request.task}-{request.key()}.pt"
    if path.exists():
        checkpoint = load_checkpoint(path)
        if checkpoint.complete and checkpoint.step >= request.steps:
            return path
    pretrain_checkpoint(request, path, resume=True, progress=progress, dataset=dataset)
    return path


def load_task_config(task: str, path):
    """The task's typed config (PsmReachConfig or EcmTrackConfig) from YAML: fields left out keep the paper's
    defaults; unknown, mistyped or invalid fields raise ValueError naming the file and field."""
    from diagrams.tasks import default_config
    from dvrk_drake.yaml_config import load_validated

    defaults = default_config(task)
    config = load_validated(type(defaults), path, defaults=defaults)
    if hasattr(config, "moving") and config.moving != defaults.moving:
        raise ValueError(f"config {path}: field 'moving' must be {defaults.moving} for task {task!r}")
    return config


def make_env(task: str | TaskEntry, mode: str = "kinematic", vision: str = "analytic", meshcat=None, config=None):
    """The gymnasium env of `task` (a name, or the entry a caller resolved it to); `config` (a task config) is
    applied first, then mode and vision."""
    from diagrams.envs import DvrkTaskEnv

    entry = as_task_entry(task)
    return DvrkTaskEnv(
        task=entry,
        mode=mode,
        vision=vision if entry.vision else None,
        meshcat=meshcat,
        config=config,
        normalize=False,
    )


def make_sf_agent(checkpoint_path, task_spec, seed: int = 0, config=None):
    from sf_policy.agents import SFGPIAgent

    return SFGPIAgent(str(checkpoint_path), task_spec=task_spec, config=config, seed=seed)


def load_transitions(path):
    """The pooled ADL transitions a pretraining job wrote (diagrams.experiments.jobs.TRANSITIONS_FILE), read
    without pickles; a missing, truncated or malformed file is refused naming it (`Transitions.load`)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"transitions: no such file {path}")
    return Transitions.load(path)
