"""The paper's experiments on the simulated tasks: the comparison of Table 2 and the ablations of Section 7.

Everything runs as sweep jobs (`diagrams.sweep`): JSON job dicts naming a function of this module, each
with its own run folder (config, seed, versions, timings), skipped when already finished, so a re-run
resumes. Two stages:

1. pretraining jobs (`pretrain_job`), one per (task, ADL activities, grouping, pretraining config):
   fit the representation (f, g) on the ADL trials, build the transitions in Z, train the SF modules and
   write the checkpoint plus the pooled ADL transitions the baselines pretrain on (MBPO+ADL behaviour
   cloning and model fit, COMBO offline training, both done per seed inside the method job);
2. method jobs (`method_job`), one per (method, task, seed): build the gymnasium env, build the agent,
   `run_episodes` for the budget, return per-episode scores and steps and `sf_policy.metrics.summarize`.

Aggregation (`aggregate`, `write_table`) gives Table 2 as Markdown and CSV; `write_learning_curves` the
per-task curves (mean with a min-max band over seeds, like Figure 6).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import pathlib
import sys
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from diagrams.methods import METHODS as METHOD_REGISTRY
from diagrams.methods import BuildContext, get_method, method_names
from diagrams.sweep import ROOT_MARK, job_id, rebase_paths, run_sweep, write_json_atomic, write_text_atomic
from diagrams.task_registry import TASKS as TASK_REGISTRY
from diagrams.task_registry import get_task, task_names
from sf_policy.adl.rewards import ACTIVITY_REWARDS

# Every registered task may be run; compare defaults to the paper's three, the harder tier is named explicitly.
TASKS = task_names()
PAPER_TASKS = task_names(("paper",))
HARDER_TASKS = task_names(("extended",))
# The methods and controls live in diagrams.methods (one registration each); these are views of it.

METHODS = method_names()
BASELINES = method_names(("baseline",))
CONTROLS = method_names(("control",))
METHOD_LABELS = {name: m.label for name, m in METHOD_REGISTRY.items()}
TASK_LABELS = {name: entry.label for name, entry in TASK_REGISTRY.items()}

# (key in the JSON/CSV, field of LearningCurveMetrics, lower is better, table label)
TABLE_METRICS = (
    ("convergence_episodes", "convergence_episode", True, "Conv. (episodes)"),
    ("data_interactions", "data_efficiency", True, "Data (env steps)"),
    ("jumpstart", "jumpstart", False, "Jump."),
)

CHECKPOINT_FILE = "sf-modules.pt"
TRANSITIONS_FILE = "adl-transitions.npz"
# The paper's module numbering (Section 7.1): 1 spoon-pick, 2 measuring-cup scoop/pour, 3 fork-spear.
PAPER_MODULES = {"module-1": "spoon-pick", "module-2": "measuring-cup-scoop-pour", "module-3": "fork-spear"}


# ------------------------------------------------------------------------------------------ profiles
@dataclass(frozen=True)
class ExperimentProfile:
    """Budgets of one run of the experiments; every default of the comparison and ablations lives here."""

    name: str
    description: str
    # per-task episode budgets (the harder tier's are the project's: the paper has no such tasks)
    episodes: tuple = (
        ("psm-reach", 200),
        ("ecm-static", 200),
        ("ecm-active", 100),
        ("psm-reach-around", 200),
        ("psm-gauze-retrieve", 200),
        ("psm-needle-pick", 200),
    )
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
    ablation_episodes: tuple = (
        ("psm-reach", 200),
        ("ecm-static", 200),
        ("ecm-active", 100),
        ("psm-reach-around", 200),
        ("psm-gauze-retrieve", 200),
        ("psm-needle-pick", 200),
    )
    ablation_seeds: int = 5
    module_count_steps: int = 20000  # pretraining steps of the 10..32-module banks
    module_count_tasks: tuple = PAPER_TASKS
    workers: int = 1  # default local worker processes (the CLI's --workers overrides)

    def episodes_for(self, task: str, ablation: bool = False) -> int:
        table = dict(self.ablation_episodes if ablation else self.episodes)
        if task not in table:
            raise ValueError(f"task: expected one of {tuple(table)}, got {task!r}")
        return int(table[task])

    def describe(self, ablation: bool = False) -> str:
        """One line saying what the profile runs (the ablation budgets when `ablation`)."""
        budgets = ", ".join(f"{TASK_LABELS[t]} {n}" for t, n in (self.ablation_episodes if ablation else self.episodes))
        seeds = self.ablation_seeds if ablation else self.seeds
        return (
            f"profile '{self.name}': {self.description}; episodes per run: {budgets}; {seeds} seed(s); "
            f"{self.mode} dynamics, {self.vision} vision (ECM); SF pretraining {self.pretrain_steps} steps on "
            f"ADL set '{self.adl_set}' ({self.trials_per_activity} built-in trials per activity, "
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
        # Budgets that leave MBPO room to converge after its 5000-step random warm-up (about 17 PSM, 34 ECM
        # static and 7 ECM tracking episodes) plus the metrics' 10-episode window.
        episodes=(
            ("psm-reach", 45),
            ("ecm-static", 60),
            ("ecm-active", 20),
            ("psm-reach-around", 45),
            ("psm-gauze-retrieve", 45),
            ("psm-needle-pick", 45),
        ),
        seeds=3,
        mode="kinematic",
        vision="analytic",
        pretrain_steps=2000,
        baseline_profile="quick",
        smooth=3,
        # ECM active at 10: fewer episodes than the metrics' 10-episode window can never count as converged
        ablation_episodes=(
            ("psm-reach", 15),
            ("ecm-static", 15),
            ("ecm-active", 10),
            ("psm-reach-around", 15),
            ("psm-gauze-retrieve", 15),
            ("psm-needle-pick", 15),
        ),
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
        changes["episodes"] = tuple((t, count) for t, _ in profile.episodes)
        changes.setdefault("ablation_episodes", tuple((t, count) for t, _ in profile.ablation_episodes))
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


# ------------------------------------------------------------------------------------------- env/spec
def task_config(task: str, mode: str, vision: str):
    from diagrams.tasks import default_config

    config = default_config(task)
    config = replace(config, mode=mode)
    if get_task(task).vision:
        config = replace(config, vision=vision)
    return config


def make_env(task: str, mode: str, vision: str):
    import gymnasium as gym

    import diagrams

    if task not in diagrams.ENV_IDS:
        raise ValueError(f"task: expected one of {tuple(diagrams.ENV_IDS)}, got {task!r}")
    options = {"mode": mode, "vision": vision} if get_task(task).vision else {"mode": mode}
    return gym.make(diagrams.ENV_IDS[task], normalize=False, **options)


def _digest(payload) -> str:
    return hashlib.sha1(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:10]


# ------------------------------------------------------------------------------------ stage 1: pretrain
def pretrain_job(
    task: str,
    activities: list,
    out_dir: str,
    grouping: str = "modular",
    adl: str = "builtin",
    adl_seed: int = 0,
    trials_per_activity: int = 50,
    augment_copies: int = 2,
    steps: int = 20000,
    feature_dim: int = 16,
    seed: int = 0,
    mode: str = "kinematic",
    vision: str = "analytic",
    reward_families=ACTIVITY_REWARDS,
) -> dict:
    """Fit f/g on the ADL trials of `activities`, build their transitions in Z for `task` with the activities'
    own rewards (`reward_families`), pretrain SF modules (one per activity, or one on the pooled data), write
    `out_dir/sf-modules.pt` and the pooled transitions `out_dir/adl-transitions.npz` for the ADL baselines
    (their scalar ADL reward is the first family's). `adl` is a load_adl spec ('builtin', 'nonhuman',
    'egodex:PATH'); `seed` seeds the training and the transitions, `adl_seed` the data."""
    import torch

    from diagrams.tasks import task_spec
    from sf_policy.adl import Representation, load_adl, make_transitions
    from sf_policy.pretrain import PretrainConfig, group_transitions, pretrain

    torch.set_num_threads(1)
    started = time.perf_counter()
    spec = task_spec(task, task_config(task, mode, vision))
    generated = adl == "builtin" or adl.startswith("nonhuman")
    dataset = load_adl(adl, seed=adl_seed, trials_per_activity=trials_per_activity if generated else None)
    missing = [a for a in activities if a not in dataset.activities()]
    if missing:
        raise ValueError(
            f"activities: {missing} not in ADL dataset {dataset.source}; available: {', '.join(dataset.activities())}"
        )
    dataset = dataset.subset(activities)
    representation = Representation().fit(dataset.all_trials(), spec)
    rng = np.random.default_rng([seed, adl_seed])
    families = tuple(reward_families)
    by_activity = {
        a: make_transitions(
            dataset.trials(a), spec, representation, rng, augment_copies=augment_copies, reward_families=families
        )
        for a in activities
    }
    empty = [a for a, t in by_activity.items() if len(t) == 0]
    if empty:
        raise ValueError(f"activities: {empty} give no transitions for task {task!r}")
    modules = group_transitions(by_activity, grouping)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = PretrainConfig(
        steps=int(steps),
        feature_dim=int(feature_dim),
        seed=int(seed),
        checkpoint_every=max(int(steps), 1),
        reward_families=families,
    )
    spec_fields = {k: getattr(spec, k) for k in spec.__dataclass_fields__}
    result = pretrain(
        modules,
        config,
        out_path=out / CHECKPOINT_FILE,
        resume=True,
        representation=representation.to_dict(),
        task_spec=spec_fields,
        extra_config={"activities": list(activities), "grouping": grouping, "adl": adl},
    )
    pooled = {
        k: np.concatenate([getattr(t, k) for t in by_activity.values()])
        for k in ("state", "action", "reward", "next_state", "next_action", "done")
    }
    pooled["reward"] = pooled["reward"][:, 0]
    np.savez_compressed(out / TRANSITIONS_FILE, **pooled)
    return {
        "checkpoint": str(out / CHECKPOINT_FILE),
        "transitions": str(out / TRANSITIONS_FILE),
        "summary": result.summary(),
        "transitions_count": {a: len(t) for a, t in by_activity.items()},
        "representation_fit": representation.fit_report,
        "seconds": time.perf_counter() - started,
    }


def pretrain_definition(
    task: str,
    activities,
    cache_dir,
    profile: ExperimentProfile,
    grouping: str = "modular",
    adl: str = "builtin",
    steps: int | None = None,
    name: str | None = None,
    seed: int = 0,
    reward_families=ACTIVITY_REWARDS,
) -> dict:
    """The pretraining job dict; its output folder is named by a digest of everything that decides the model,
    so identical pretraining is shared between runs pointed at the same cache folder."""
    kwargs = {
        "task": task,
        "activities": list(activities),
        "grouping": grouping,
        "adl": adl,
        "adl_seed": profile.adl_seed,
        "trials_per_activity": profile.trials_per_activity,
        "augment_copies": profile.augment_copies,
        "steps": int(steps or profile.pretrain_steps),
        "feature_dim": profile.feature_dim,
        "seed": int(seed),
        "mode": profile.mode,
        "vision": profile.vision,
        "reward_families": list(reward_families),
    }
    label = name or f"pretrain-{task}-{grouping}-{len(activities)}"
    # paths inside the run folder (an EgoDex-layout set written there) are digested relative to it
    relative = rebase_paths(kwargs, str(pathlib.Path(cache_dir).parent), ROOT_MARK)
    kwargs["out_dir"] = str(pathlib.Path(cache_dir) / f"{label}-{_digest(relative)}")
    return {"name": label, "function": "diagrams.experiments:pretrain_job", "kwargs": kwargs}


def method_pretraining(method: str, task: str, seed: int, cache_dir, profile: ExperimentProfile) -> dict | None:
    """The pretraining job a method needs on `task` for `seed` (pretraining seeds vary with the run's seed),
    or None. Methods that share a recipe share the job (same name and digest)."""
    recipe = get_method(method).pretraining
    if recipe is None:
        return None
    from sf_policy.adl import adl_set

    activities = recipe.activities if recipe.activities is not None else tuple(adl_set(profile.adl_set))
    data = "human" if recipe.adl == "builtin" else recipe.adl.split(":")[0]
    steps = recipe.steps or profile.pretrain_steps
    families = "-".join(recipe.reward_families)
    adl = recipe.adl if recipe.adl != "nonhuman" else f"nonhuman:{profile.adl_set}"
    return pretrain_definition(
        task,
        activities,
        cache_dir,
        profile,
        adl=adl,
        steps=steps,
        seed=seed,
        reward_families=recipe.reward_families,
        name=f"pretrain-{task}-{data}-{families}-{steps}steps-seed{seed}",
    )


def load_transitions(path):
    from sf_policy.adl import Transitions

    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"transitions: no such file {path}")
    with np.load(path) as data:
        return Transitions(**{k: data[k] for k in ("state", "action", "reward", "next_state", "next_action", "done")})


# -------------------------------------------------------------------------------------- stage 2: runs
class ActivationRecorder:
    """Agent wrapper that keeps the wrapped agent's `last_activations` after every decision."""

    def __init__(self, agent):
        self.agent = agent
        self.activations = []

    def reset(self, seed=None):
        self.agent.reset(seed=seed)

    def act(self, observation):
        action = self.agent.act(observation)
        self.activations.append(np.asarray(self.agent.last_activations, dtype=float).copy())
        return action

    def observe(self, *transition):
        self.agent.observe(*transition)

    def end_episode(self):
        return self.agent.end_episode()


def build_agent(
    method: str,
    spec,
    seed: int,
    checkpoint: str | None = None,
    transitions: str | None = None,
    baseline_profile: str = "quick",
    gpi_candidates: int = 256,
    composition: str = "max",
):
    """The agent of `method` (diagrams.methods) for the task `spec`; returns (agent, setup stats)."""
    entry = get_method(method)
    if entry.build is None:
        raise ValueError(f"method {method!r} runs its own training loop (a runner), not an agent")
    return entry.build(
        spec, int(seed), BuildContext(checkpoint, transitions, baseline_profile, gpi_candidates, composition)
    )


def method_job(
    task: str,
    method: str,
    seed: int,
    episodes: int,
    mode: str = "kinematic",
    vision: str = "analytic",
    checkpoint: str | None = None,
    transitions: str | None = None,
    baseline_profile: str = "quick",
    gpi_candidates: int = 256,
    composition: str = "max",
    record_activations: bool = False,
) -> dict:
    """One online run: `episodes` episodes of `method` on `task` with `seed`; scores, steps, metrics."""
    import torch

    from diagrams.runner import EpisodeRecord, run_episodes
    from sf_policy.metrics import summarize

    torch.set_num_threads(1)
    torch.manual_seed(int(seed))
    started = time.perf_counter()
    entry = get_method(method)

    def report(record):  # progress on stderr: a long run shows where it is
        print(
            f"  {method} {task} seed {seed}: episode {record.episode + 1}/{episodes} score {record.score:.2f} "
            f"steps {record.steps} ({record.wall_seconds:.1f} s)",
            file=sys.stderr,
            flush=True,
        )

    setup, agent = {}, None
    if entry.runner is not None:
        setup_seconds = 0.0
        records = [
            EpisodeRecord(**r)
            for r in entry.runner(task, int(episodes), int(seed), task_config(task, mode, vision), report)
        ]
    else:
        env = make_env(task, mode, vision)
        spec = env.unwrapped.task_spec
        agent, setup = build_agent(
            method, spec, int(seed), checkpoint, transitions, baseline_profile, gpi_candidates, composition
        )
        runner_agent = ActivationRecorder(agent) if record_activations else agent
        setup_seconds = time.perf_counter() - started
        records = run_episodes(env, runner_agent, spec, int(episodes), seed=int(seed), on_episode=report)
        env.close()
    scores = [float(r.score) for r in records]
    steps = [int(r.steps) for r in records]
    result = {
        "task": task,
        "method": method,
        "seed": int(seed),
        "episodes": int(episodes),
        "scores": scores,
        "steps": steps,
        "returns": [float(r.episode_return) for r in records],
        "metrics": summarize(scores, np.asarray(steps, dtype=int)).to_dict(),
        "setup_seconds": setup_seconds,
        "run_seconds": sum(r.wall_seconds for r in records),
        **setup,
    }
    if record_activations and agent is not None:
        result["activations"] = np.asarray(runner_agent.activations).round(5).tolist()
        result["module_names"] = list(agent.module_names)
    return result


def method_definition(
    task: str,
    method: str,
    seed: int,
    episodes: int,
    profile: ExperimentProfile,
    pretrained: dict | None = None,
    name: str | None = None,
    **extra,
) -> dict:
    entry = get_method(method)
    kwargs = {
        "task": task,
        "method": method,
        "seed": int(seed),
        "episodes": int(episodes),
        "mode": profile.mode,
        "vision": profile.vision,
        "baseline_profile": profile.baseline_profile,
        "gpi_candidates": profile.gpi_candidates,
        **extra,
    }
    if entry.pretraining is not None:
        if pretrained is None:
            raise ValueError(f"pretrained: method {method!r} needs the pretraining job's result")
        kwargs["checkpoint"] = pretrained["checkpoint"]
        if entry.uses_transitions:
            kwargs["transitions"] = pretrained["transitions"]
    return {
        "name": name or f"{method}-{task}-seed{seed}",
        "function": "diagrams.experiments:method_job",
        "kwargs": kwargs,
    }


def run_pretraining(
    definitions: list, sweep_dir, workers: int = 1, ray_address: str | None = None, log=None, root=None
) -> dict:
    """Run the pretraining jobs; returns {job name: its result value}. `root`: the run folder their paths
    live in (default the sweep folder's parent)."""
    root = pathlib.Path(root or pathlib.Path(sweep_dir).parent)
    unique = list({job_id(d, root): d for d in definitions}.values())
    results = run_sweep(
        unique, sweep_dir, workers=workers, ray_address=ray_address, on_result=_logger(log, "pretrained"), root=root
    )
    by_id = {job_id(d, root): d for d in unique}
    return {by_id[i]["name"]: r["value"] for i, r in results.items()}


def _logger(log, verb):
    if log is None:
        return None

    def on_result(identifier, record):
        log(f"{verb} {identifier} in {record['timings']['wall_seconds']:.1f} s")

    return on_result


# ------------------------------------------------------------------------------------------ compare
@dataclass
class CompareResult:
    run_dir: pathlib.Path
    runs: list  # method_job values
    summary: dict  # aggregate()
    files: dict = field(default_factory=dict)
    executed: list = field(default_factory=list)  # job ids run in this call (the others were resumed)


def compare(
    tasks=PAPER_TASKS,
    methods=METHODS,
    profile: ExperimentProfile = PROFILES["quick"],
    run_dir="runs/compare",
    workers: int = 1,
    ray_address: str | None = None,
    log=None,
) -> CompareResult:
    """Pretrain per task, data recipe and seed, run methods x tasks x seeds as sweep jobs, write Table 2 (means,
    95 % bootstrap intervals, separation from every control) and the curves."""
    tasks = list(tasks)
    methods = list(methods)
    for task in tasks:
        if task not in TASKS:
            raise ValueError(f"tasks: unknown {task!r}; expected names from {', '.join(TASKS)}")
    for method in methods:
        get_method(method)
    run_dir = pathlib.Path(run_dir).resolve()  # absolute: jobs may run in other processes or on Ray nodes
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        run_dir / "profile.json",
        {"profile": asdict(profile), "tasks": tasks, "methods": methods, "description": profile.describe()},
    )
    needs = {
        (m, t, s): method_pretraining(m, t, s, run_dir / "checkpoints", profile)
        for t in tasks
        for m in methods
        for s in range(profile.seeds)
    }
    definitions = [d for d in needs.values() if d is not None]
    pretrained = run_pretraining(definitions, run_dir / "pretrain", workers, ray_address, log) if definitions else {}
    jobs = [
        method_definition(
            t,
            m,
            s,
            profile.episodes_for(t),
            profile,
            None if needs[(m, t, s)] is None else pretrained[needs[(m, t, s)]["name"]],
        )
        for t in tasks
        for m in methods
        for s in range(profile.seeds)
    ]
    # Longest first, so that parallel workers finish together (the online model-based learners dominate).
    from diagrams.tasks import task_spec

    steps = {t: task_spec(t).max_episode_steps * profile.episodes_for(t) for t in tasks}
    jobs.sort(
        key=lambda job: (
            steps[job["kwargs"]["task"]] * (10 if get_method(job["kwargs"]["method"]).online_learner else 1)
        ),
        reverse=True,
    )
    executed = []

    def on_result(identifier, record):
        executed.append(identifier)
        if log is not None:
            value = record["value"]
            log(
                f"ran {identifier}: convergence {value['metrics']['convergence_episode']} "
                f"(converged {value['metrics']['converged']}), jumpstart {value['metrics']['jumpstart']:.2f}, "
                f"{record['timings']['wall_seconds']:.1f} s"
            )

    results = run_sweep(
        jobs, run_dir / "runs", workers=workers, ray_address=ray_address, on_result=on_result, root=run_dir
    )
    runs = [results[job_id(j, run_dir)]["value"] for j in jobs]
    summary = aggregate(runs, tasks, methods)
    files = write_table(summary, run_dir, header=profile.describe())
    files.update(write_learning_curves(runs, run_dir, tasks, methods, smooth=profile.smooth))
    write_json_atomic(run_dir / "summary.json", summary)
    files["summary"] = run_dir / "summary.json"
    return CompareResult(run_dir=run_dir, runs=runs, summary=summary, files=files, executed=executed)


# ------------------------------------------------------------------------------------------ aggregation
def _spread(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(values.std(ddof=1)) if values.size > 1 else 0.0


def aggregate(runs: list, tasks=None, methods=None, ours: str = "sf-gpi") -> dict:
    """{task: {"methods": {method: {metric key: {"mean", "std", "interval", "values"}, "converged", "seeds"}},
    "improvement": ..., "improvement_vs_mbpo": ..., "separation": ...}}.

    improvement: `ours` over the strongest other method that is not a variant of ours (the best mean per
    metric, lower-is-better respected), with which one it was; improvement_vs_mbpo: over MBPO when it ran;
    separation: per control and baseline, per metric, whether the 95 % bootstrap intervals of `ours` and it
    do not overlap and whether `ours` is the better one."""
    from sf_policy.metrics import bootstrap_interval, improvement_factor, separates

    if not runs:
        raise ValueError("runs: expected at least one run result")
    tasks = list(tasks) if tasks is not None else list(dict.fromkeys(r["task"] for r in runs))
    methods = list(methods) if methods is not None else list(dict.fromkeys(r["method"] for r in runs))
    summary = {}
    for task in tasks:
        entry = {}
        for method in methods:
            chosen = [r for r in runs if r["task"] == task and r["method"] == method]
            if not chosen:
                continue
            stats = {
                "seeds": len(chosen),
                "converged": int(sum(bool(r["metrics"]["converged"]) for r in chosen)),
                "asymptotic_success": float(np.mean([r["metrics"]["asymptotic_success"] for r in chosen])),
                "budget": int(chosen[0]["metrics"]["budget"]),
            }
            for key, metric, _, _ in TABLE_METRICS:
                values = [float(r["metrics"][metric]) for r in chosen]
                stats[key] = {
                    "mean": float(np.mean(values)),
                    "std": _spread(values),
                    "interval": list(bootstrap_interval(values)),
                    "values": values,
                }
            entry[method] = stats
        improvement, versus_mbpo, separation = {}, {}, {}
        others = [m for m in entry if m != ours and (m not in METHOD_REGISTRY or METHOD_REGISTRY[m].kind != "variant")]
        if ours in entry and others:
            for key, _, lower, _ in TABLE_METRICS:
                means = {m: entry[m][key]["mean"] for m in others}
                strongest = (min if lower else max)(means, key=means.get)
                improvement[key] = {
                    "factor": improvement_factor(entry[ours][key]["mean"], means[strongest], lower_is_better=lower),
                    "baseline": strongest,
                    "lower_is_better": lower,
                }
                if "mbpo" in entry:
                    versus_mbpo[key] = {
                        "factor": improvement_factor(
                            entry[ours][key]["mean"], entry["mbpo"][key]["mean"], lower_is_better=lower
                        ),
                        "baseline": "mbpo",
                        "lower_is_better": lower,
                    }
            for other in others:
                separation[other] = {}
                for key, _, lower, _ in TABLE_METRICS:
                    mine, theirs = entry[ours][key], entry[other][key]
                    better = mine["mean"] < theirs["mean"] if lower else mine["mean"] > theirs["mean"]
                    separation[other][key] = {
                        "separates": separates(tuple(mine["interval"]), tuple(theirs["interval"])),
                        "ours_better": bool(better),
                    }
        summary[task] = {
            "methods": entry,
            "improvement": improvement,
            "improvement_vs_mbpo": versus_mbpo,
            "separation": separation,
        }
    return summary


def headline(summary: dict) -> dict:
    """The last-line JSON of `dvrk-sf compare --json`: {task: {method: {metric key: mean, metric key +
    "_interval": [low, high], "censored": k, "seeds": n}}}."""
    out = {}
    for task, entry in summary.items():
        out[task] = {}
        for method, stats in entry["methods"].items():
            row = {"seeds": stats["seeds"], "censored": stats["seeds"] - stats["converged"]}
            for key, _, _, _ in TABLE_METRICS:
                row[key] = stats[key]["mean"]
                row[f"{key}_interval"] = stats[key]["interval"]
            out[task][method] = row
    return out


def _format(value: float, digits: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if math.isinf(value):
        return "inf"
    return f"{value:.{digits}f}"


def _separation_text(separation: dict, key: str) -> str:
    """'greedy-z no; sf-gpi-nonhuman yes (better)' for one metric; controls first."""
    parts = []
    for other in sorted(
        separation, key=lambda m: (METHOD_REGISTRY[m].kind != "control" if m in METHOD_REGISTRY else True, m)
    ):
        cell = separation[other][key]
        verdict = ("yes, better" if cell["ours_better"] else "yes, worse") if cell["separates"] else "no"
        parts.append(f"{other} {verdict}")
    return "; ".join(parts) or "–"


def table_rows(summary: dict) -> list:
    """One row per (task, metric): task, metric, per method 'mean [low, high]' (censored runs marked), the
    factors over the strongest other method and over MBPO, and the separation from each other method."""
    rows = []
    methods = list(dict.fromkeys(m for entry in summary.values() for m in entry["methods"]))
    for task, entry in summary.items():
        for key, _, lower, label in TABLE_METRICS:
            digits = 2 if key == "jumpstart" else 1
            row = {"task": task, "metric": key, "label": label, "lower_is_better": lower}
            for method in methods:
                stats = entry["methods"].get(method)
                if stats is None:
                    row[method] = None
                    continue
                low, high = stats[key]["interval"]
                row[method] = {
                    "mean": stats[key]["mean"],
                    "std": stats[key]["std"],
                    "low": low,
                    "high": high,
                    "seeds": stats["seeds"],
                    "censored": stats["seeds"] - stats["converged"],
                    "text": f"{_format(stats[key]['mean'], digits)} [{_format(low, digits)}, {_format(high, digits)}]",
                }
            factor = entry["improvement"].get(key)
            row["improvement"] = None if factor is None else factor["factor"]
            row["versus"] = None if factor is None else factor["baseline"]
            mbpo = entry.get("improvement_vs_mbpo", {}).get(key)
            row["improvement_vs_mbpo"] = None if mbpo is None else mbpo["factor"]
            row["separation"] = _separation_text(entry.get("separation", {}), key)
            rows.append(row)
    return rows


def write_table(summary: dict, run_dir, header: str = "", stem: str = "table2") -> dict:
    """Table 2 as `<stem>.md` and `<stem>.csv` in `run_dir`; returns {"markdown": path, "csv": path}."""
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    rows = table_rows(summary)
    methods = list(dict.fromkeys(m for entry in summary.values() for m in entry["methods"]))
    from sf_policy.metrics import DEFINITIONS

    lines = ["# Table 2: SF-GPI against the controls and the baselines on the simulated tasks", ""]
    if header:
        lines += [f"Run: {header}.", ""]
    lines += [
        "Mean [95 % bootstrap interval] over seeds (pretraining and adaptation seeds vary together); "
        "`(c k/n)` marks k of n seeds censored at the budget (never converged: the value is a bound). "
        "Imp.(x) = SF-GPI over the strongest other method for that metric (variants of SF-GPI excluded) and "
        "over MBPO; baseline/ours for lower-is-better metrics, ours/baseline for jumpstart. "
        "'Separates' says, per other method, whether the intervals of SF-GPI and it do not overlap.",
        "",
    ]
    lines.append(
        "| Task | Metric | "
        + " | ".join(METHOD_LABELS.get(m, m) for m in methods)
        + " | Imp.(x) | vs | Imp. vs MBPO (x) | Separates |"
    )
    lines.append("|---|---|" + "---|" * len(methods) + "---|---|---|---|")
    for row in rows:
        cells = []
        for method in methods:
            cell = row[method]
            if cell is None:
                cells.append("–")
                continue
            text = cell["text"]
            if row["metric"] != "jumpstart" and cell["censored"]:
                text += f" (c {cell['censored']}/{cell['seeds']})"
            cells.append(text)
        factor = "–" if row["improvement"] is None else _format(row["improvement"], 2)
        versus = "–" if row["versus"] is None else METHOD_LABELS.get(row["versus"], row["versus"])
        mbpo = "–" if row["improvement_vs_mbpo"] is None else _format(row["improvement_vs_mbpo"], 2)
        lines.append(
            f"| {TASK_LABELS.get(row['task'], row['task'])} | {row['label']} | "
            + " | ".join(cells)
            + f" | {factor} | {versus} | {mbpo} | {row['separation']} |"
        )
    lines += ["", "Definitions (sf_policy.metrics):", ""]
    for key in ("convergence_episode", "data_efficiency", "jumpstart", "improvement_factor", "interval", "separates"):
        lines.append(f"- **{key}**: {DEFINITIONS[key]}")
    lines += ["", "Methods (diagrams.methods):", ""]
    for method in methods:
        if method in METHOD_REGISTRY:
            entry = METHOD_REGISTRY[method]
            lines.append(f"- **{entry.label}** (`{method}`, {entry.kind}): {entry.description or entry.label}")
    markdown = run_dir / f"{stem}.md"
    write_text_atomic(markdown, "\n".join(lines) + "\n")

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        ["task", "metric", "lower_is_better"]
        + [f"{m}_{part}" for m in methods for part in ("mean", "std", "low", "high", "censored", "seeds")]
        + ["improvement_factor", "versus_baseline", "improvement_vs_mbpo", "separation"]
    )
    for row in rows:
        values = [row["task"], row["metric"], int(row["lower_is_better"])]
        for method in methods:
            cell = row[method]
            values += (
                [""] * 6
                if cell is None
                else [
                    repr(cell["mean"]),
                    repr(cell["std"]),
                    repr(cell["low"]),
                    repr(cell["high"]),
                    cell["censored"],
                    cell["seeds"],
                ]
            )
        values += [
            "" if row["improvement"] is None else repr(row["improvement"]),
            row["versus"] or "",
            "" if row["improvement_vs_mbpo"] is None else repr(row["improvement_vs_mbpo"]),
            row["separation"],
        ]
        writer.writerow(values)
    path_csv = run_dir / f"{stem}.csv"
    write_text_atomic(path_csv, buffer.getvalue())
    return {"markdown": markdown, "csv": path_csv}


def curves_by(runs: list, task: str, key: str = "method", labels=None) -> dict:
    """{label: (seeds, episodes) score array} for the runs of `task`, grouped by `key`."""
    grouped = {}
    for run in runs:
        if run["task"] == task:
            grouped.setdefault(run[key], []).append(run["scores"])
    order = labels if labels is not None else list(grouped)
    out = {}
    for label in order:
        if label in grouped:
            length = min(len(s) for s in grouped[label])
            out[label] = np.array([s[:length] for s in grouped[label]], dtype=float)
    return out


def write_learning_curves(runs: list, run_dir, tasks, methods, smooth: int = 1, prefix: str = "curves") -> dict:
    from diagrams.plots import plot_learning_curves

    files = {}
    for task in tasks:
        curves = curves_by(runs, task, "method", list(methods))
        if not curves:
            continue
        named = {METHOD_LABELS.get(m, m): v for m, v in curves.items()}
        smoothing = max(1, min(int(smooth), min(v.shape[1] for v in named.values())))
        path = pathlib.Path(run_dir) / f"{prefix}-{task}.png"
        plot_learning_curves(
            named, path, f"{TASK_LABELS[task]}: episode score (mean, min-max band over seeds)", smooth=smoothing
        )
        files[f"curves-{task}"] = path
    return files


# ------------------------------------------------------------------------------------------ ablations
STUDIES = ("activations", "module-design", "adl-sets", "module-count", "dataset-source")
MODULE_COUNTS = (10, 15, 20, 25, 32)
DATASET_SOURCE_ACTIVITIES = 15  # paper 7.5: 15 random activities from each source
STUDY_NOTES = {
    "activations": "Figure 12 (3 modules of the ADL set) and Figure 17 (32 random built-in modules).",
    "module-design": "Paper 7.2. Same pretraining steps and episode budget for every arm. Every module has the Table 3 "
    "phi/psi sizes, so a single module or the pooled non-modular model has a third of the composed "
    "model's parameters (the paper says 'same capacity' without saying how). Module numbering as "
    "paper 7.1: 1 spoon-pick, 2 measuring-cup scoop/pour, 3 fork-spear.",
    "adl-sets": "Paper 7.3 on PSM reach; both readings of the sets (text and Figure 14 caption) are run.",
    "module-count": "Paper 7.4: N modules of N activities drawn at random (seeded) from the built-in set; same "
    "per-module architecture and pretraining steps for every N.",
    "dataset-source": "Paper 7.5 on PSM reach: the same 15 random activities, tool-centred (built-in trials) vs "
    "hand-centred (the rightThumbTip of EgoDex-layout files written from the same trials with a "
    "hand-posture offset that rotates with the tool plus tracking noise, read back with the "
    "EgoDex loader). Both sources here are synthetic; no recorded DIM or EgoDex data is used.",
}


@dataclass(frozen=True)
class HandPostureConfig:
    """How the EgoDex-style hand-centred copy of a built-in tool trajectory is made (7.5) [sugg: the paper
    gives no hand model]. Offsets are in the tool frame (the trial's orientation), metres: the hand holds
    the tool, so each joint sits at a fixed offset from the tool tip that rotates with the tool, with a
    per-trial grip change and per-frame tracking noise on top (ARKit hand tracking is noisier than a
    tool-mounted tracker)."""

    joint_offsets: tuple = (
        ("rightThumbTip", (-0.09, 0.015, 0.02)),
        ("rightIndexFingerTip", (-0.08, -0.01, 0.025)),
        ("rightHand", (-0.14, 0.0, 0.04)),
    )
    grip_jitter_m: float = 0.01  # per-trial change of the offsets (s.d. per axis)
    noise_m: float = 0.003  # per-frame tracking noise (s.d. per axis)
    low_confidence_fraction: float = 0.02  # frames marked low confidence (the loader drops them)
    rate_hz: float = 30.0  # EgoDex frame rate


def write_egodex_style(
    out_dir, activities, trials_per_activity: int, seed: int = 0, config: HandPostureConfig = HandPostureConfig()
) -> dict:
    """Hand-joint copies of built-in trials in the EgoDex HDF5 layout (`<task>/<i>.hdf5`: transforms/<joint>
    N x 4 x 4 in a world frame, confidences/<joint>, transforms/camera, description attributes), at 30 Hz."""
    import h5py
    from scipy.spatial.transform import Rotation

    from sf_policy.adl import builtin_dataset, resample

    out = pathlib.Path(out_dir)
    dataset = builtin_dataset(seed=seed, trials_per_activity=trials_per_activity, activities=list(activities))
    rng = np.random.default_rng([seed, 7_5])
    written = 0
    for activity in dataset.activities():
        for index, trial in enumerate(dataset.trials(activity)):
            trial = resample(trial, 1.0 / config.rate_hz)
            count = len(trial)
            rotation = Rotation.from_quat(trial.orientation[:, [1, 2, 3, 0]])
            folder = out / activity
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{index}.hdf5"
            with h5py.File(path, "w") as handle:
                camera = np.repeat(np.eye(4)[None], count, axis=0)
                camera[:, :3, 3] = trial.position.mean(axis=0) + np.array([0.0, -0.4, 0.4])
                handle.create_dataset("transforms/camera", data=camera)
                confidence_mask = rng.random(count) < config.low_confidence_fraction
                confidence_mask[[0, -1]] = False
                for joint, offset in config.joint_offsets:
                    grip = np.asarray(offset) + rng.normal(0.0, config.grip_jitter_m, 3)
                    transforms = np.repeat(np.eye(4)[None], count, axis=0)
                    transforms[:, :3, :3] = rotation.as_matrix()
                    transforms[:, :3, 3] = (
                        trial.position + rotation.apply(grip) + rng.normal(0.0, config.noise_m, (count, 3))
                    )
                    handle.create_dataset(f"transforms/{joint}", data=transforms)
                    handle.create_dataset(
                        f"confidences/{joint}", data=np.where(confidence_mask, 0.2, 0.95).astype(float)
                    )
                handle.attrs["llm_description"] = (
                    f"{activity.replace('-', ' ')} (hand-centred copy of a built-in trial)"
                )
                handle.attrs["which_llm_description"] = "1"
                handle.attrs["task"] = activity
                handle.attrs["session_name"] = f"builtin-seed{seed}"
            written += 1
    return {"folder": str(out), "files": written, "activities": list(dataset.activities())}


def egodex_job(out_dir: str, activities: list, trials_per_activity: int, seed: int = 0) -> dict:
    return write_egodex_style(out_dir, activities, trials_per_activity, seed)


@dataclass(frozen=True)
class Variant:
    """One arm of an ablation: SF-GPI with modules pretrained on `activities` (grouped, from `adl`)."""

    label: str
    activities: tuple
    grouping: str = "modular"
    adl: str = "builtin"
    steps: int | None = None


def random_activities(count: int, seed: int) -> list:
    from sf_policy.adl import BUILTIN_ACTIVITIES

    if not 1 <= count <= len(BUILTIN_ACTIVITIES):
        raise ValueError(f"count: expected 1..{len(BUILTIN_ACTIVITIES)} built-in activities, got {count}")
    rng = np.random.default_rng([seed, count])
    return [BUILTIN_ACTIVITIES[i] for i in sorted(rng.choice(len(BUILTIN_ACTIVITIES), size=count, replace=False))]


def study_variants(study: str, profile: ExperimentProfile, egodex_dir=None) -> tuple:
    """(tasks, variants, reference label) of a study (the reference is the arm improvements are measured to)."""
    from sf_policy.adl import ADL_SETS, adl_set

    ours = tuple(adl_set("ours"))
    if study == "module-design":
        variants = [Variant(label, (activity,)) for label, activity in PAPER_MODULES.items()]
        variants += [Variant("non-modular", ours, grouping="pooled"), Variant("composed", ours)]
        return list(PAPER_TASKS), variants, "composed"
    if study == "adl-sets":
        return ["psm-reach"], [Variant(name, tuple(acts)) for name, acts in ADL_SETS.items()], "ours"
    if study == "module-count":
        variants = [
            Variant(f"{n}-modules", tuple(random_activities(n, profile.adl_seed)), steps=profile.module_count_steps)
            for n in MODULE_COUNTS
        ]
        return list(profile.module_count_tasks), variants, f"{MODULE_COUNTS[-1]}-modules"
    if study == "dataset-source":
        activities = tuple(random_activities(DATASET_SOURCE_ACTIVITIES, profile.adl_seed))
        if egodex_dir is None:
            raise ValueError("egodex_dir: study 'dataset-source' needs the folder of EgoDex-style files")
        return (
            ["psm-reach"],
            [Variant("builtin-tool", activities), Variant("egodex-hand", activities, adl=f"egodex:{egodex_dir}")],
            "builtin-tool",
        )
    raise ValueError(f"study: expected one of {STUDIES} (activations has its own runner), got {study!r}")


@dataclass
class StudyResult:
    study: str
    run_dir: pathlib.Path
    runs: list
    summary: dict
    files: dict = field(default_factory=dict)


def _variant_pretraining(variants, tasks, seeds, profile, run_dir, workers, ray_address, log) -> dict:
    """{(variant label, task, seed): pretraining result}; pretraining seeds vary with the adaptation seeds."""
    definitions = {
        (v.label, t, s): pretrain_definition(
            t,
            v.activities,
            run_dir / "checkpoints",
            profile,
            v.grouping,
            v.adl,
            v.steps,
            name=f"pretrain-{t}-{v.label}-seed{s}",
            seed=s,
        )
        for v in variants
        for t in tasks
        for s in seeds
    }
    done = run_pretraining(list(definitions.values()), run_dir / "pretrain", workers, ray_address, log)
    return {key: done[d["name"]] for key, d in definitions.items()}


ABLATION_CONTROLS = ("greedy-z", "sf-gpi-nonhuman", "sf-gpi-untrained")


def run_study(
    study: str,
    profile: ExperimentProfile = PROFILES["quick"],
    run_dir="runs/ablate",
    workers: int = 1,
    ray_address: str | None = None,
    log=None,
    controls=ABLATION_CONTROLS,
    tasks=None,
) -> StudyResult:
    """Run one Section 7 study end to end, with the `controls` (diagrams.methods) as extra arms on every task;
    `tasks` replaces the study's own tasks (e.g. the harder tier); writes `<study>.md/.csv` and its PNG plots
    into `run_dir/<study>`."""
    if study not in STUDIES:
        raise ValueError(f"study: expected one of {STUDIES} or 'all', got {study!r}")
    for control in controls:
        get_method(control)
    folder = pathlib.Path(run_dir).resolve() / study
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        folder / "profile.json",
        {
            "study": study,
            "profile": asdict(profile),
            "controls": list(controls),
            "description": profile.describe(ablation=True),
        },
    )
    if study == "activations":
        return _run_activations(profile, folder, workers, ray_address, log)
    egodex_dir = None
    if study == "dataset-source":
        egodex_dir = folder / "egodex"
        activities = random_activities(DATASET_SOURCE_ACTIVITIES, profile.adl_seed)
        run_sweep(
            [
                {
                    "name": "egodex-files",
                    "function": "diagrams.experiments:egodex_job",
                    "kwargs": {
                        "out_dir": str(egodex_dir),
                        "activities": activities,
                        "trials_per_activity": profile.trials_per_activity,
                        "seed": profile.adl_seed,
                    },
                }
            ],
            folder / "data",
            workers=1,
            on_result=_logger(log, "wrote"),
            root=folder,
        )
    study_tasks, variants, reference = study_variants(study, profile, egodex_dir)
    tasks = list(study_tasks) if tasks is None else list(tasks)
    seeds = list(range(profile.ablation_seeds))
    pretrained = _variant_pretraining(variants, tasks, seeds, profile, folder, workers, ray_address, log)
    jobs, labels = [], []
    for variant in variants:
        for task in tasks:
            for seed in seeds:
                jobs.append(
                    method_definition(
                        task,
                        "sf-gpi",
                        seed,
                        profile.episodes_for(task, ablation=True),
                        profile,
                        pretrained[(variant.label, task, seed)],
                        name=f"{variant.label}-{task}-seed{seed}",
                    )
                )
                labels.append(variant.label)
    needs = {
        (c, t, s): method_pretraining(c, t, s, folder / "checkpoints", profile)
        for c in controls
        for t in tasks
        for s in seeds
    }
    definitions = [d for d in needs.values() if d is not None]
    control_data = run_pretraining(definitions, folder / "pretrain", workers, ray_address, log) if definitions else {}
    for control in controls:
        for task in tasks:
            for seed in seeds:
                need = needs[(control, task, seed)]
                jobs.append(
                    method_definition(
                        task,
                        control,
                        seed,
                        profile.episodes_for(task, ablation=True),
                        profile,
                        None if need is None else control_data[need["name"]],
                    )
                )
                labels.append(control)
    results = run_sweep(
        jobs, folder / "runs", workers=workers, ray_address=ray_address, on_result=_logger(log, "ran"), root=folder
    )
    runs = [{**results[job_id(j, folder)]["value"], "method": label} for j, label in zip(jobs, labels)]
    order = [v.label for v in variants] + list(controls)
    summary = aggregate(runs, tasks, order, ours=reference)
    files = write_study_table(
        summary, folder, study, reference, header=profile.describe(ablation=True), variants=variants
    )
    files.update(write_learning_curves(runs, folder, tasks, order, smooth=profile.smooth, prefix=study))
    write_json_atomic(
        folder / "summary.json",
        {
            "reference": reference,
            "summary": summary,
            "controls": list(controls),
            "variants": [asdict(v) for v in variants],
        },
    )
    return StudyResult(study, folder, runs, summary, files)


def relative_gain(ours: float, reference: float) -> float:
    """How much lower `ours` is than `reference`, in percent of `reference` (sample efficiency, 7.2)."""
    if reference == 0:
        return float("nan")
    return 100.0 * (reference - ours) / reference


def _with_interval(stats: dict, digits: int) -> str:
    low, high = stats["interval"]
    return f"{stats['mean']:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def write_study_table(summary: dict, folder, study: str, reference: str, header: str = "", variants=()) -> dict:
    """`<study>.md` and `<study>.csv`: per task and arm (variants and controls), the Table 2 metrics with 95 %
    bootstrap intervals, asymptotic success, the data-efficiency gain of the reference arm over each other arm
    (percent fewer real steps) and whether the reference separates from that arm (intervals do not overlap)."""
    folder = pathlib.Path(folder)
    names = {v.label: v for v in variants}
    lines = [f"# Ablation: {study}", "", STUDY_NOTES.get(study, ""), ""]
    if header:
        lines += [f"Run: {header}.", ""]
    lines += [
        f"Mean [95 % bootstrap interval] over seeds (pretraining and adaptation seeds vary together). "
        f"'gain of {reference}' = percent fewer real steps to converge for '{reference}' than for that row "
        f"(positive: {reference} is more sample-efficient); 'separates' = whether {reference}'s intervals and "
        "that row's do not overlap, per metric (conv. / data / jump.). Controls (diagrams.methods) are extra rows.",
        "",
        f"| Task | Arm | Modules | Conv. (episodes) | Data (env steps) | Jump. | Asymptotic | converged | "
        f"gain of {reference} (%) | separates (conv./data/jump.) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "task",
            "variant",
            "activities",
            "grouping",
            "convergence_mean",
            "convergence_low",
            "convergence_high",
            "data_mean",
            "data_low",
            "data_high",
            "jumpstart_mean",
            "jumpstart_low",
            "jumpstart_high",
            "asymptotic_success",
            "converged",
            "seeds",
            f"gain_of_{reference}_percent",
            "separates_convergence",
            "separates_data",
            "separates_jumpstart",
        ]
    )
    for task, entry in summary.items():
        base = entry["methods"].get(reference)
        for label, stats in entry["methods"].items():
            gain = (
                float("nan")
                if base is None
                else relative_gain(base["data_interactions"]["mean"], stats["data_interactions"]["mean"])
            )
            variant = names.get(label)
            if variant is not None:
                modules = (
                    f"1 pooled ({len(variant.activities)} activities)"
                    if variant.grouping == "pooled"
                    else str(len(variant.activities))
                )
            else:
                modules = "control"
            separation = entry.get("separation", {}).get(label)
            flags = [
                "" if separation is None else ("yes" if separation[key]["separates"] else "no")
                for key, _, _, _ in TABLE_METRICS
            ]
            c, d, j = stats["convergence_episodes"], stats["data_interactions"], stats["jumpstart"]
            lines.append(
                f"| {TASK_LABELS.get(task, task)} | {label} | {modules} | {_with_interval(c, 1)} | "
                f"{_with_interval(d, 0)} | {_with_interval(j, 2)} | "
                f"{stats['asymptotic_success']:.2f} | {stats['converged']}/{stats['seeds']} | "
                f"{'–' if label == reference else _format(gain, 1)} | "
                f"{'–' if separation is None else ' / '.join(flags)} |"
            )
            writer.writerow(
                [
                    task,
                    label,
                    "" if variant is None else " ".join(variant.activities),
                    "" if variant is None else variant.grouping,
                ]
                + [repr(x) for m in (c, d, j) for x in (m["mean"], *m["interval"])]
                + [
                    repr(stats["asymptotic_success"]),
                    stats["converged"],
                    stats["seeds"],
                    "" if label == reference else repr(gain),
                ]
                + flags
            )
    if variants:
        lines += ["", "Variants:", ""]
        for variant in variants:
            lines.append(
                f"- **{variant.label}**: {variant.grouping}, source {variant.adl.split(':')[0]}, "
                f"activities {', '.join(variant.activities)}"
            )
    markdown, table = folder / f"{study}.md", folder / f"{study}.csv"
    write_text_atomic(markdown, "\n".join(lines) + "\n")
    write_text_atomic(table, buffer.getvalue())
    return {"markdown": markdown, "csv": table}


def _run_activations(profile: ExperimentProfile, folder: pathlib.Path, workers, ray_address, log) -> StudyResult:
    """7.1 (Figure 12) with the 3 modules of the ADL set, and Figure 17 with 32 random built-in modules: one
    adapting episode per task, the per-step module activations as heatmaps."""
    from diagrams.plots import plot_activations
    from sf_policy.adl import adl_set

    variants = [
        Variant("ours", tuple(adl_set(profile.adl_set))),
        Variant("32-modules", tuple(random_activities(32, profile.adl_seed)), steps=profile.module_count_steps),
    ]
    pretrained = _variant_pretraining(variants, list(PAPER_TASKS), [0], profile, folder, workers, ray_address, log)
    jobs = [
        method_definition(
            task,
            "sf-gpi",
            0,
            1,
            profile,
            pretrained[(v.label, task, 0)],
            name=f"activations-{v.label}-{task}",
            record_activations=True,
        )
        for v in variants
        for task in PAPER_TASKS
    ]
    results = run_sweep(
        jobs, folder / "runs", workers=workers, ray_address=ray_address, on_result=_logger(log, "ran"), root=folder
    )
    runs, files = [], {}
    lines = [
        "# Ablation: activations (Section 7.1, Figures 12 and 17)",
        "",
        STUDY_NOTES["activations"],
        "",
        f"Run: {profile.describe(ablation=True)}; one episode per task and bank.",
        "",
        "Activation a_k = |ψ_kᵀw_k| / Σ_j |ψ_jᵀw_j| at the chosen action, per control step of one adapting "
        "episode (sf_policy.gpi). Mean activation per module over the episode and in its first/last third:",
        "",
    ]
    rows = [["bank", "task", "module", "mean", "first_third", "last_third", "steps", "score"]]
    for job, (variant, task) in zip(jobs, [(v, t) for v in variants for t in PAPER_TASKS]):
        value = results[job_id(job, folder)]["value"]
        runs.append(value)
        activations = np.asarray(value["activations"], dtype=float)
        names = value["module_names"]
        times = np.arange(len(activations)) * 0.1
        path = folder / f"activations-{variant.label}-{task}.png"
        plot_activations(
            times,
            activations,
            names,
            path,
            f"{TASK_LABELS[task]}: module activations ({len(names)} modules, one episode)",
        )
        files[f"activations-{variant.label}-{task}"] = path
        third = max(1, len(activations) // 3)
        lines.append(
            f"**{variant.label}, {TASK_LABELS[task]}** ({len(activations)} steps, score {value['scores'][0]:.2f}):"
        )
        lines.append("")
        lines.append("| module | mean | first third | last third |")
        lines.append("|---|---|---|---|")
        for k, name in enumerate(names):
            column = activations[:, k]
            lines.append(
                f"| {name} | {column.mean():.3f} | {column[:third].mean():.3f} | {column[-third:].mean():.3f} |"
            )
            rows.append(
                [
                    variant.label,
                    task,
                    name,
                    repr(column.mean()),
                    repr(column[:third].mean()),
                    repr(column[-third:].mean()),
                    len(activations),
                    repr(value["scores"][0]),
                ]
            )
        lines.append("")
    markdown, table = folder / "activations.md", folder / "activations.csv"
    write_text_atomic(markdown, "\n".join(lines) + "\n")
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    write_text_atomic(table, buffer.getvalue())
    files.update({"markdown": markdown, "csv": table})
    summary = {f"{r['task']}": r["metrics"] for r in runs}
    return StudyResult("activations", folder, runs, summary, files)


def study_headline(result: StudyResult) -> dict:
    """Compact JSON of a study: {task: {variant: {metric key: mean}}} (activations: steps and score per run)."""
    if result.study == "activations":
        return {
            f"{r['task']}/{len(r['module_names'])}-modules": {"steps": r["steps"][0], "score": r["scores"][0]}
            for r in result.runs
        }
    return headline(result.summary)
