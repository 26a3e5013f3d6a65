"""The comparison of Table 2: pretraining per task, data recipe and seed, then methods x tasks x seeds as sweep
jobs, then the table and the learning curves."""

from __future__ import annotations

import pathlib
from dataclasses import asdict, dataclass, field

from diagrams.experiments.sweep import job_id, load_result, run_sweep
from diagrams.files import write_json_atomic
from diagrams.learners.methods import get_method
from diagrams.tasks.registry import get_task

from .jobs import method_definition, method_pretraining, pretraining_outputs
from .profiles import DEFAULT_METHODS, PAPER_TASKS, PROFILES, ExperimentProfile, task_names
from .report import aggregate, write_learning_curves, write_table


@dataclass
class CompareResult:
    run_dir: pathlib.Path
    runs: list  # method_job values
    summary: dict  # aggregate()
    files: dict = field(default_factory=dict)
    executed: list = field(default_factory=list)  # job ids run in this call (the others were resumed)


class RemainingTime:
    """An estimate of a sweep's remaining wall time from the jobs finished in this call: each job left costs
    the mean wall time of the finished jobs of its method and task (else of its method, else of all), shared
    among the workers."""

    def __init__(self, jobs: list, workers: int):
        self.left = [(job["kwargs"].get("method", "pretrain"), job["kwargs"].get("task")) for job in jobs]
        self.workers = max(int(workers), 1)
        self.walls: dict = {}

    def finished(self, method: str, task: str, wall_seconds: float) -> str:
        if (method, task) in self.left:
            self.left.remove((method, task))
        self.walls.setdefault((method, task), []).append(float(wall_seconds))
        if not self.left:
            return "none left"
        every = [w for walls in self.walls.values() for w in walls]
        by_method: dict = {}
        for (m, _), walls in self.walls.items():
            by_method.setdefault(m, []).extend(walls)
        total = 0.0
        for key in self.left:
            walls = self.walls.get(key) or by_method.get(key[0]) or every
            total += sum(walls) / len(walls)
        return f"{len(self.left)} jobs left, about {total / self.workers / 60:.0f} min (estimated from finished jobs)"


def compare(
    tasks=PAPER_TASKS,
    methods=DEFAULT_METHODS,
    profile: ExperimentProfile = PROFILES["quick"],
    run_dir="runs/compare",
    workers: int = 1,
    ray_address: str | None = None,
    log=None,
    adl: str | None = None,
    skills=None,
) -> CompareResult:
    """Pretrain per task, data recipe and seed, run methods x tasks x seeds as sweep jobs, write Table 2 (means,
    95 % bootstrap intervals, separation from every control) and the curves. `adl` (a load_adl source) and
    `skills` (its activities) choose the data of every method whose human data follow the run
    (`Method.follows_run_data`); ValueError when no chosen method has such data."""
    tasks = list(tasks)
    methods = list(methods)
    skills = None if not skills else tuple(skills)
    data_choice = {} if adl is None and skills is None else {"adl": adl, "skills": skills}
    if data_choice and not any(get_method(m).follows_run_data for m in methods):
        raise ValueError(
            "--adl/--skills: none of the methods run uses human data that the run chooses "
            f"({', '.join(methods)}); they apply to the SF-GPI methods on human modules and the adl-replay / "
            "ADL-prior methods"
        )
    for task in tasks:
        if task not in task_names():
            raise ValueError(f"tasks: unknown {task!r}; expected names from {', '.join(task_names())}")
    entries = {task: get_task(task) for task in tasks}  # each name looked up once; the jobs carry the names
    for method in methods:
        if not any(get_method(method).runs_on(entries[t]) for t in tasks):
            raise ValueError(f"methods: {method!r} runs on {get_method(method).scope()} only, none of {tasks}")
    pairs = [(t, m) for t in tasks for m in methods if get_method(m).runs_on(entries[t])]  # the rest show "–"
    run_dir = pathlib.Path(run_dir).resolve()  # absolute: jobs may run in other processes or on Ray nodes
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        run_dir / "profile.json",
        {
            "profile": asdict(profile),
            "tasks": tasks,
            "methods": methods,
            "description": profile.describe(),
            "human_data": {"adl": adl, "skills": list(skills) if skills else None},
        },
    )
    needs = {
        (m, t, s): method_pretraining(m, entries[t], s, run_dir / "checkpoints", profile, **data_choice)
        for t, m in pairs
        for s in range(profile.seeds)
    }
    jobs = [
        method_definition(
            t,
            m,
            s,
            profile.episodes_for(entries[t]),
            profile,
            None if needs[(m, t, s)] is None else pretraining_outputs(needs[(m, t, s)]),
            **(data_choice if get_method(m).replay_data is not None and get_method(m).follows_run_data else {}),
        )
        for t, m in pairs
        for s in range(profile.seeds)
    ]
    # Longest first, so that parallel workers finish together (the online learners dominate); a pretraining
    # job ranks with its longest dependent, and a job starts as soon as its pretraining is done, so the jobs
    # that need none start at once.
    steps = {t: entries[t].task_spec().max_episode_steps * profile.episodes_for(entries[t]) for t in tasks}

    def cost(job) -> int:
        kwargs = job["kwargs"]
        return steps[kwargs["task"]] * (10 if get_method(kwargs["method"]).online_learner else 1)

    pretraining = {}  # job id -> (definition, cost of its longest dependent)
    dependents = []
    for (m, t, s), job in zip(((m, t, s) for t, m in pairs for s in range(profile.seeds)), jobs):
        definition = needs[(m, t, s)]
        if definition is None:
            dependents.append(None)
            continue
        identifier = job_id(definition, run_dir)
        previous = pretraining.get(identifier, (definition, 0))[1]
        pretraining[identifier] = (definition, max(previous, cost(job)))
        dependents.append(identifier)
    ranked = [(cost(job), 0, job, needed) for job, needed in zip(jobs, dependents)]
    ranked += [(rank, 1, definition, None) for definition, rank in pretraining.values()]
    ranked.sort(key=lambda item: (item[0], item[1]), reverse=True)  # a pretraining job before its equals
    everything = [item[2] for item in ranked]
    position = {job_id(job, run_dir): index for index, job in enumerate(everything)}
    after = {position[job_id(job, run_dir)]: [position[needed]] for _, _, job, needed in ranked if needed is not None}
    executed = []
    by_id = {job_id(job, run_dir): job for job in everything}
    unfinished = [job for i, job in by_id.items() if load_result(run_dir / "runs" / i, str(run_dir)) is None]
    estimate = RemainingTime(unfinished, workers)

    def on_result(identifier, record):
        value = record["value"]
        wall = record["timings"]["wall_seconds"]
        if "metrics" not in value:  # a pretraining job
            if log is not None:
                left = estimate.finished("pretrain", by_id[identifier]["kwargs"]["task"], wall)
                log(f"pretrained {identifier} in {wall:.1f} s; {left}")
            return
        executed.append(identifier)
        if log is not None:
            left = estimate.finished(value["method"], value["task"], wall)
            log(
                f"ran {identifier}: convergence {value['metrics']['convergence_episode']} "
                f"(converged {value['metrics']['converged']}), jumpstart {value['metrics']['jumpstart']:.2f}, "
                f"{wall:.1f} s; {left}"
            )

    results = run_sweep(
        everything,
        run_dir / "runs",
        workers=workers,
        ray_address=ray_address,
        on_result=on_result,
        root=run_dir,
        after=after,
    )
    runs = [results[job_id(j, run_dir)]["value"] for j in jobs]
    summary = aggregate(runs, tasks, methods)
    files = write_table(summary, run_dir, header=profile.describe())
    files.update(write_learning_curves(runs, run_dir, tasks, methods, smooth=profile.smooth))
    write_json_atomic(run_dir / "summary.json", summary)
    files["summary"] = run_dir / "summary.json"
    return CompareResult(run_dir=run_dir, runs=runs, summary=summary, files=files, executed=executed)
