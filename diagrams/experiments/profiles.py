"""What a run of the experiments runs: the task and method names (views of the registries) and the profiles
that hold every budget of the comparison and the ablations."""

from __future__ import annotations

from dataclasses import dataclass, replace

from diagrams.learners.methods import METHODS as METHOD_REGISTRY
from diagrams.learners.methods import method_names
from diagrams.tasks.registry import TASKS as TASK_REGISTRY
from diagrams.tasks.registry import TaskEntry, task_names

# Every registered task may be run (task_names(), read live); compare defaults to the paper's three, the
# harder tier is named explicitly.
PAPER_TASKS = task_names(("paper",))
HARDER_TASKS = task_names(("extended",))
# The methods and controls live in diagrams.learners.methods (one registration each); these are views of it.
METHODS = method_names()
DEFAULT_METHODS = method_names(default_only=True)  # compare's default list: every method but the probes
BASELINES = method_names(("baseline",))
CONTROLS = method_names(("control",))


def method_label(name: str) -> str:
    """The method's label for tables and plots, read live from its registration (the name if none)."""
    return METHOD_REGISTRY[name].label if name in METHOD_REGISTRY else name


def task_label(name: str) -> str:
    """The task's label for tables and plots, read live from its registration (the name if none)."""
    return TASK_REGISTRY[name].label if name in TASK_REGISTRY else name


@dataclass(frozen=True)
class ExperimentProfile:
    """Budgets of one run of the experiments; every default of the comparison and ablations lives here."""

    name: str
    description: str
    # Episodes per run: None, each task's own budget for this profile (TaskEntry.episodes[name]); a number, that
    # many for every task (the command line's --episodes).
    episodes: int | None = None
    seeds: int = 5
    mode: str = "multibody"  # task dynamics: 'kinematic' | 'multibody'
    vision: str = "rendered"  # ECM observations: 'analytic' (camera model) | 'rendered' (VTK + OpenCV)
    adl_set: str = "ours"
    adl_seed: int = 0
    trials_per_activity: int = 50
    augment_copies: int = 2
    pretrain_steps: int = 20000
    feature_dim: int = 16
    gpi_candidates: int = 256
    baseline_profile: str = "paper"  # sf_policy.baselines profile
    smooth: int = 5  # learning-curve moving average (episodes) for the plots only
    ablation_episodes: int | None = None  # the same for the ablations (TaskEntry.ablation_episodes)
    ablation_seeds: int = 5
    module_count_steps: int = 20000  # pretraining steps of the 10..32-module banks
    module_count_tasks: tuple = PAPER_TASKS
    workers: int = 1  # default local worker processes (the CLI's --workers overrides)

    def episodes_for(self, task: TaskEntry, ablation: bool = False) -> int:
        count = self.ablation_episodes if ablation else self.episodes
        if count is not None:
            return int(count)
        field_name = "ablation_episodes" if ablation else "episodes"
        budgets = getattr(task, field_name)
        if self.name not in budgets:
            raise ValueError(
                f"TaskEntry.{field_name} of {task.name!r}: no budget for profile {self.name!r} "
                f"(it has {sorted(budgets)})"
            )
        return int(budgets[self.name])

    def describe(self, ablation: bool = False) -> str:
        """One line saying what the profile runs (the ablation budgets when `ablation`)."""
        budgets = ", ".join(f"{task.label} {self.episodes_for(task, ablation)}" for task in TASK_REGISTRY.values())
        seeds = self.ablation_seeds if ablation else self.seeds
        return (
            f"profile '{self.name}': {self.description}; episodes per run: {budgets}; {seeds} seed(s); "
            f"{self.mode} dynamics, {self.vision} vision (ECM); SF pretraining {self.pretrain_steps} steps on "
            f"ADL set '{self.adl_set}' (a task that declares its own set, the grasp tasks' 'pick-place' or "
            f"psm-reach-around's 'over-object', takes that; "
            f"{self.trials_per_activity} built-in trials per activity, "
            f"{self.augment_copies} augmented copies)"
            + (
                f", {self.module_count_steps} steps for the 10-32-module banks"
                if ablation
                else f"; baselines' '{self.baseline_profile}' profile"
            )
        )


PROFILES = {
    "paper": ExperimentProfile(
        name="paper",
        description="the paper's budgets (Table 2: 200 episodes PSM and ECM static, 100 ECM active; "
        "5 seeds), multibody dynamics and rendered ECM images",
    ),
    "quick": ExperimentProfile(
        name="quick",
        description="a CPU smoke-scale run, NOT the paper's budgets: few episodes and seeds, kinematic dynamics, "
        "analytic vision, short pretraining, baselines with reduced compute",
        seeds=3,
        mode="kinematic",
        vision="analytic",
        pretrain_steps=2000,
        baseline_profile="quick",
        smooth=3,
        ablation_seeds=3,
        module_count_steps=600,
        module_count_tasks=("psm-reach",),
        workers=2,
    ),
}


def profile_from_args(args) -> "ExperimentProfile":
    """The profile a `compare`/`ablate` command line asks for (its --profile, --seeds, --episodes,
    --pretrain-steps, and a check of --workers); ValueError names the bad option."""
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers: expected a positive integer, got {args.workers}")
    return get_profile(args.profile, seeds=args.seeds, episodes=args.episodes, pretrain_steps=args.pretrain_steps)


def get_profile(name: str, **overrides) -> ExperimentProfile:
    if name not in PROFILES:
        raise ValueError(f"profile: expected one of {tuple(PROFILES)}, got {name!r}")
    profile = PROFILES[name]
    changes = {k: v for k, v in overrides.items() if v is not None}
    if "episodes" in changes and isinstance(changes["episodes"], int):
        count = changes["episodes"]
        if count < 1:
            raise ValueError(f"episodes: expected a positive integer, got {count}")
        changes.setdefault("ablation_episodes", count)
    for key in ("seeds", "pretrain_steps"):
        if key in changes and (not isinstance(changes[key], int) or changes[key] < 1):
            raise ValueError(f"{key}: expected a positive integer, got {changes[key]!r}")
    if "seeds" in changes:
        changes.setdefault("ablation_seeds", changes["seeds"])
    if "pretrain_steps" in changes:
        changes.setdefault("module_count_steps", changes["pretrain_steps"])
    return replace(profile, **changes)


def parse_list(text: str, allowed: tuple, what: str) -> list:
    """'a,b' -> ['a', 'b'], each checked against `allowed` (order kept, duplicates dropped)."""
    items = [item.strip() for item in str(text).split(",") if item.strip()]
    if not items:
        raise ValueError(f"{what}: expected a comma-separated list of {', '.join(allowed)}, got {text!r}")
    for item in items:
        if item not in allowed:
            raise ValueError(f"{what}: unknown {item!r}; expected names from {', '.join(allowed)}")
    return list(dict.fromkeys(items))
