"""The functions sweep jobs run and the job dicts naming them (`diagrams.experiments.sweep`), in two stages:

1. pretraining (`pretrain_job`), one per (task, ADL activities, grouping, pretraining config and seed): the
   pipeline's pretraining (`diagrams.pipeline.pretrain_checkpoint`) into a cache folder named by the
   request's key, plus the pooled ADL transitions the baselines pretrain on (MBPO+ADL behaviour cloning and
   model fit, COMBO offline training, both done per seed inside the method job);
2. runs (`method_job`), one per (method, task, seed): build the gymnasium env, build the agent,
   `run_episodes` for the budget, return per-episode scores and steps and `sf_policy.metrics.summarize`.
"""

from __future__ import annotations

import pathlib
import sys
import time
from dataclasses import replace

import numpy as np

from diagrams.experiments.sweep import job_id, run_sweep
from diagrams.learners.methods import BuildContext, get_method
from diagrams.tasks.registry import TaskEntry, get_task
from sf_policy.adl.rewards import ACTIVITY_REWARDS
from sf_policy.threads import pin_native_threads

from .profiles import ExperimentProfile

CHECKPOINT_FILE = "sf-modules.pt"
TRANSITIONS_FILE = "adl-transitions.npz"


def task_config(task: TaskEntry, mode: str, vision: str):
    """The task's default config with the dynamics `mode` and, for a task that has the option, `vision`."""
    config = replace(task.default_config(), mode=mode)
    if task.vision:
        config = replace(config, vision=vision)
    return config


def pretrain_job(out_dir: str, **request) -> dict:
    """Pretrain the `diagrams.pipeline.PretrainRequest` given by its fields into `out_dir/sf-modules.pt` and
    write the pooled transitions `out_dir/adl-transitions.npz` for the ADL baselines (their scalar ADL reward
    is the first reward family's)."""

    from diagrams.pipeline import PretrainRequest, pretrain_checkpoint, pretraining_data
    from sf_policy.pretrain import TRANSITION_FIELDS

    pin_native_threads(1)
    started = time.perf_counter()
    request = PretrainRequest(**request)
    data = pretraining_data(request)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = pretrain_checkpoint(
        request, out / CHECKPOINT_FILE, resume=True, data=data, checkpoint_every=max(int(request.steps), 1)
    )
    pooled = {k: np.concatenate([getattr(t, k) for t in data.by_activity.values()]) for k in TRANSITION_FIELDS}
    pooled["reward"] = pooled["reward"][:, 0]
    np.savez_compressed(out / TRANSITIONS_FILE, **pooled)
    return {
        "checkpoint": str(out / CHECKPOINT_FILE),
        "transitions": str(out / TRANSITIONS_FILE),
        "summary": result.summary(),
        "transitions_count": {a: len(t) for a, t in data.by_activity.items()},
        "representation_fit": data.representation.fit_report,
        "seconds": time.perf_counter() - started,
    }


def pretrain_definition(
    task: TaskEntry,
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
    """The pretraining job dict: `profile`'s data and training recipe for `activities` (an `adl` load_adl
    spec), `seed` seeding the training and the transitions and the profile's adl_seed the data. Its output
    folder is named by the request's key, so identical pretraining is shared between runs pointed at the same
    cache folder."""
    from diagrams.pipeline import PretrainRequest

    synthesised = adl == "builtin" or adl.startswith("nonhuman")  # the sets that have a trial count
    request = PretrainRequest(
        task=task.name,
        skills=tuple(activities),
        adl=adl,
        steps=int(steps or profile.pretrain_steps),
        seed=int(seed),
        grouping=grouping,
        augment=profile.augment_copies,
        builtin_trials=profile.trials_per_activity if synthesised else None,
        feature_dim=profile.feature_dim,
        reward_families=tuple(reward_families),
        data_seed=profile.adl_seed,
        vision=profile.vision if task.vision else None,
    )
    label = name or f"pretrain-{task.name}-{grouping}-{len(activities)}"
    # keyed relative to the run folder, which may hold the data (an EgoDex-layout set written there)
    out_dir = pathlib.Path(cache_dir) / f"{label}-{request.key(root=pathlib.Path(cache_dir).parent)}"
    return {
        "name": label,
        "function": "diagrams.experiments:pretrain_job",
        "kwargs": {**request.as_kwargs(), "out_dir": str(out_dir)},
    }


def pretraining_outputs(definition: dict) -> dict:
    """The files a pretraining job writes (what `pretrain_job` returns as 'checkpoint' and 'transitions'),
    known from its definition before it runs, so the jobs that need them can be defined at once."""
    out = pathlib.Path(definition["kwargs"]["out_dir"])
    return {"checkpoint": str(out / CHECKPOINT_FILE), "transitions": str(out / TRANSITIONS_FILE)}


def method_pretraining(
    method: str, task: TaskEntry, seed: int, cache_dir, profile: ExperimentProfile, adl: str | None = None, skills=None
) -> dict | None:
    """The pretraining job a method needs on `task` for `seed` (pretraining seeds vary with the run's seed),
    or None. Methods that share a recipe share the job (same name and key). `adl` / `skills`: the run's human
    data, which replace the built-in human set of the methods that follow it (`Method.follows_run_data`), and
    to which the non-human controls' motion is then matched."""
    entry = get_method(method)
    recipe = entry.pretraining
    if recipe is None:
        return None
    from sf_policy.adl import adl_set

    human_set = task.adl_set_or(profile.adl_set)
    activities = recipe.activities if recipe.activities is not None else tuple(adl_set(human_set))
    nonhuman_match = None
    if recipe.adl == "nonhuman" and (adl not in (None, "builtin") or skills):
        # matched to the run's human data instead of the built-in set
        nonhuman_match = f"nonhuman:{adl or 'builtin'}" + (f"#{','.join(skills)}" if skills else "")
    if entry.follows_run_data and (adl is not None or skills):
        from sf_policy.adl import load_adl

        recipe = replace(recipe, adl=adl or "builtin")
        if skills:
            activities = tuple(skills)
        elif recipe.adl != "builtin":
            activities = tuple(load_adl(recipe.adl).activities())
    data = "human" if recipe.adl == "builtin" else recipe.adl.split(":")[0]
    steps = recipe.steps or profile.pretrain_steps
    from diagrams.pipeline import pretraining_families

    families = "-".join(pretraining_families(task.task_spec(), recipe.reward_families))
    adl = recipe.adl if recipe.adl != "nonhuman" else (nonhuman_match or f"nonhuman:{human_set}")
    return pretrain_definition(
        task,
        activities,
        cache_dir,
        profile,
        adl=adl,
        steps=steps,
        seed=seed,
        reward_families=recipe.reward_families,
        name=f"pretrain-{task.name}-{data}-{families}-{steps}steps-seed{seed}",
    )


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
    task: TaskEntry,
    spec,
    seed: int,
    checkpoint: str | None = None,
    transitions: str | None = None,
    baseline_profile: str = "quick",
    gpi_candidates: int = 256,
    composition: str = "max",
    adl: str | None = None,
    skills=None,
):
    """The agent of `method` (diagrams.learners.methods) on `task` (its entry) under `spec`, the spec of the env
    it runs in; returns (agent, setup stats). `adl` and `skills`: the run's human data, for the methods whose
    data follow it."""
    entry = get_method(method)
    if entry.build is None:
        raise ValueError(f"method {method!r} runs its own training loop (a runner), not an agent")
    context = BuildContext(
        task,
        checkpoint,
        transitions,
        baseline_profile,
        gpi_candidates,
        composition,
        adl,
        None if not skills else tuple(skills),
    )
    return entry.build(spec, int(seed), context)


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
    work_dir: str | None = None,
    output_dir: str | None = None,
    adl: str | None = None,
    skills=None,
) -> dict:
    """One online run: `episodes` episodes of `method` on `task` with `seed`; scores, steps, metrics.
    Given by the sweep (`diagrams.experiments.sweep`): `work_dir`, where a runner method keeps its resumable state, and
    `output_dir`, where it leaves its final policy."""
    import torch

    from diagrams.learners.runner import EpisodeRecord, run_episodes
    from sf_policy.metrics import summarize

    pin_native_threads(1)
    torch.manual_seed(int(seed))
    started = time.perf_counter()
    entry = get_method(method)
    task_entry = get_task(task)  # the job's one lookup of its task's name: everything below takes the entry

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
        # A learner with a prior takes the run's data choice and reports the prior's cost into `setup`.
        with_prior = entry.replay_data is not None or entry.prior_kind is not None
        data_options = {"adl": adl, "skills": skills, "stats": setup} if with_prior else {}
        records = [
            EpisodeRecord(**r)
            for r in entry.runner(
                task_entry,
                int(episodes),
                int(seed),
                task_config(task_entry, mode, vision),
                report,
                work_dir=work_dir,
                output_dir=output_dir,
                **data_options,
            )
        ]
    else:
        from diagrams.pipeline import make_env

        env = make_env(task_entry, mode=mode, vision=vision)
        spec = env.unwrapped.task_spec
        agent, setup = build_agent(
            method,
            task_entry,
            spec,
            int(seed),
            checkpoint,
            transitions,
            baseline_profile,
            gpi_candidates,
            composition,
            adl,
            skills,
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
        "solver_failures": sum(bool(r.solver_failure) for r in records),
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
        unique,
        sweep_dir,
        workers=workers,
        ray_address=ray_address,
        on_result=result_logger(log, "pretrained"),
        root=root,
    )
    by_id = {job_id(d, root): d for d in unique}
    return {by_id[i]["name"]: r["value"] for i, r in results.items()}


def result_logger(log, verb):
    """A sweep's on_result that logs '<verb> <job id> in <seconds> s' through `log` (None when `log` is)."""
    if log is None:
        return None

    def on_result(identifier, record):
        log(f"{verb} {identifier} in {record['timings']['wall_seconds']:.1f} s")

    return on_result


def egodex_job(out_dir: str, activities: list, trials_per_activity: int, seed: int = 0) -> dict:
    """EgoDex-layout hand-centred copies of built-in trials (`sf_policy.adl.write_egodex_style`)."""
    from sf_policy.adl import write_egodex_style

    return write_egodex_style(out_dir, activities, trials_per_activity, seed)
