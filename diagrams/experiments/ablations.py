"""The ablations of Section 7: each study is a set of SF-GPI arms (`Variant`s: which activities, grouped how,
from which ADL source) plus the controls, pretrained and run as sweep jobs, reported with the reference
arm's gain over and separation from every other arm."""

from __future__ import annotations

import csv
import io
import pathlib
from dataclasses import asdict, dataclass, field

import numpy as np

from diagrams.experiments.sweep import job_id, run_sweep
from diagrams.files import write_json_atomic, write_text_atomic
from diagrams.learners.methods import get_method
from diagrams.pipeline import task_spec_for
from diagrams.tasks.registry import get_task, task_adl_set

from .jobs import method_definition, method_pretraining, pretrain_definition, result_logger, run_pretraining
from .profiles import PAPER_TASKS, PROFILES, ExperimentProfile, task_label
from .report import TABLE_METRICS, aggregate, format_value, headline, with_interval, write_learning_curves

# The paper's module numbering (Section 7.1): 1 spoon-pick, 2 measuring-cup scoop/pour, 3 fork-spear.
PAPER_MODULES = {"module-1": "spoon-pick", "module-2": "measuring-cup-scoop-pour", "module-3": "fork-spear"}

STUDIES = ("activations", "module-design", "adl-sets", "module-count", "dataset-source", "recorded-data")
MODULE_COUNTS = (10, 15, 20, 25, 32)
DATASET_SOURCE_ACTIVITIES = 15  # paper 7.5: 15 random activities from each source
STUDY_NOTES = {
    "activations": "Figure 12 (3 modules of the ADL set) and Figure 17 (32 random built-in modules).",
    "module-design": "Paper 7.2. Same pretraining steps and episode budget for every arm. Every module has the Table 3 "
    "phi/psi sizes, so a single module or the pooled non-modular model has a third of the composed "
    "model's parameters (the paper says 'same capacity' without saying how). Module numbering as "
    "paper 7.1: 1 spoon-pick, 2 measuring-cup scoop/pour, 3 fork-spear. On tasks that map onto their own ADL set "
    "(the grasp tasks' 'pick-place', psm-reach-around's 'over-object') the arms are that set's activities alone, "
    "pooled and composed.",
    "adl-sets": "Paper 7.3 on PSM reach; both readings of the sets (text and Figure 14 caption) are run.",
    "module-count": "Paper 7.4: N modules of N activities drawn at random (seeded) from the built-in set; same "
    "per-module architecture and pretraining steps for every N.",
    "dataset-source": "Paper 7.5 on PSM reach: the same 15 random activities, tool-centred (built-in trials) vs "
    "hand-centred (the rightThumbTip of EgoDex-layout files written from the same trials with a "
    "hand-posture offset that rotates with the tool plus tracking noise, read back with the "
    "EgoDex loader). Both sources here are synthetic; no recorded DIM or EgoDex data is used.",
    "recorded-data": "Real human recordings beside the built-in set: three modules on the built-in set ('builtin'), "
    "three on LASA Handwriting pen paths lifted to a horizontal sheet ('lasa-3': Angle, BendedLine, CShape) "
    "and two on recorded tool poses ('invariants': pouring, scooping); same pretraining steps and episode "
    "budget for every arm (needs the human-data extra).",
}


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


def shared_task_set(tasks) -> str:
    """The ADL set that every task of `tasks` maps onto (TaskEntry.adl_set, else 'ours'); ValueError if they
    differ, since a study's arms are the same on every task."""
    sets = {task: task_adl_set(task) for task in tasks}
    if len(set(sets.values())) > 1:
        listing = ", ".join(f"{task} {name!r}" for task, name in sets.items())
        raise ValueError(
            f"tasks: the study's arms are one ADL set's modules, but these tasks map onto different sets: {listing}"
        )
    return next(iter(sets.values()), "ours")


def study_variants(study: str, profile: ExperimentProfile, egodex_dir=None, tasks=None) -> tuple:
    """(tasks, variants, reference label) of a study (the reference is the arm improvements are measured to).
    `tasks` (None: the study's own) decides module-design's arms: the paper's three modules on tasks that map
    onto 'ours', else each activity of the tasks' own set alone (`module-<activity>`), pooled and composed."""
    from sf_policy.adl import ADL_SETS, adl_set

    ours = tuple(adl_set("ours"))
    if study == "module-design":
        set_name = "ours" if tasks is None else shared_task_set(tasks)
        if set_name == "ours":
            variants = [Variant(label, (activity,)) for label, activity in PAPER_MODULES.items()]
        else:
            variants = [Variant(f"module-{activity}", (activity,)) for activity in adl_set(set_name)]
        members = tuple(adl_set(set_name))
        variants += [Variant("non-modular", members, grouping="pooled"), Variant("composed", members)]
        return list(PAPER_TASKS if tasks is None else tasks), variants, "composed"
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
    if study == "recorded-data":
        variants = [
            Variant("builtin", ours),
            Variant("lasa-3", tuple(adl_set("lasa-3")), adl="lasa"),
            Variant("invariants", tuple(adl_set("invariants")), adl="invariants"),
        ]
        return list(PAPER_TASKS), variants, "builtin"
    raise ValueError(f"study: expected one of {STUDIES} (activations has its own runner), got {study!r}")


@dataclass
class StudyResult:
    study: str
    run_dir: pathlib.Path
    runs: list
    summary: dict
    files: dict = field(default_factory=dict)


def _variant_pretraining(variants, entries, seeds, profile, run_dir, workers, ray_address, log) -> dict:
    """{(variant label, task name, seed): pretraining result} for the tasks' `entries` ({name: TaskEntry});
    pretraining seeds vary with the adaptation seeds."""
    definitions = {
        (v.label, t, s): pretrain_definition(
            entry,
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
        for t, entry in entries.items()
        for s in seeds
    }
    done = run_pretraining(list(definitions.values()), run_dir / "pretrain", workers, ray_address, log)
    return {key: done[d["name"]] for key, d in definitions.items()}


def _run_arms(jobs, folder, workers, ray_address, log) -> dict:
    """The method jobs of a study, in `folder/runs`."""
    return run_sweep(
        jobs,
        folder / "runs",
        workers=workers,
        ray_address=ray_address,
        on_result=result_logger(log, "ran"),
        root=folder,
    )


ABLATION_CONTROLS = ("greedy-z", "sf-gpi-nonhuman", "sf-gpi-untrained")


def check_study_tasks(study: str, profile: ExperimentProfile, tasks) -> None:
    """Raise ValueError, before anything runs, if `study` cannot run on `tasks` (None: its own): an arm
    that pretrains a grasp task (one with a jaw in Z) or an obstacle task (one with its no-go volume in Z) on
    activities without the ADL channel it maps (only the built-in GRASP_ACTIVITIES and OBSTACLE_ACTIVITIES
    carry them)."""
    if study == "activations":
        return
    study_tasks, variants, _ = study_variants(study, profile, "egodex", tasks)  # the folder is not read
    _check_adl_channels(study, variants, list(study_tasks) if tasks is None else list(tasks))


def _check_adl_channels(study: str, variants, tasks) -> None:
    from sf_policy.adl import GRASP_ACTIVITIES, OBSTACLE_ACTIVITIES

    channels = {
        "grasp": ("grasp channel", "maps the human grasp onto its jaw", "pick-place", GRASP_ACTIVITIES),
        "obstacle": ("obstacle channel", "maps the human's obstacle onto its wall", "over-object", OBSTACLE_ACTIVITIES),
    }
    for task in tasks:
        extras = task_spec_for(task).extras
        for key, (channel, mapping, set_name, carriers) in channels.items():
            if key not in extras:
                continue
            for variant in variants:
                lacking = [a for a in variant.activities if variant.adl != "builtin" or a not in carriers]
                if lacking:
                    raise ValueError(
                        f"tasks: study {study!r} cannot run on {task!r}: its arm {variant.label!r} pretrains on "
                        f"{', '.join(lacking)} ({variant.adl}), which carry no {channel}, and {task!r} {mapping}; "
                        f"it pretrains on the built-in set {set_name!r} ({', '.join(carriers)}), as `dvrk-sf "
                        f"compare --tasks {task}` does"
                    )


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
    """Run one Section 7 study end to end, with the `controls` (diagrams.learners.methods) as extra arms on every task;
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
            on_result=result_logger(log, "wrote"),
            root=folder,
        )
    study_tasks, variants, reference = study_variants(study, profile, egodex_dir, tasks)
    tasks = list(study_tasks) if tasks is None else list(tasks)
    _check_adl_channels(study, variants, tasks)
    entries = {task: get_task(task) for task in tasks}  # each name looked up once; the jobs carry the names
    seeds = list(range(profile.ablation_seeds))
    pretrained = _variant_pretraining(variants, entries, seeds, profile, folder, workers, ray_address, log)
    jobs, labels = [], []
    for variant in variants:
        for task in tasks:
            for seed in seeds:
                jobs.append(
                    method_definition(
                        task,
                        "sf-gpi",
                        seed,
                        profile.episodes_for(entries[task], ablation=True),
                        profile,
                        pretrained[(variant.label, task, seed)],
                        name=f"{variant.label}-{task}-seed{seed}",
                    )
                )
                labels.append(variant.label)
    needs = {
        (c, t, s): method_pretraining(c, entries[t], s, folder / "checkpoints", profile)
        for c in controls
        for t in tasks
        for s in seeds
        if get_method(c).runs_on(entries[t])
    }
    definitions = [d for d in needs.values() if d is not None]
    control_data = run_pretraining(definitions, folder / "pretrain", workers, ray_address, log) if definitions else {}
    for control in controls:
        for task in (t for t in tasks if get_method(control).runs_on(entries[t])):
            for seed in seeds:
                need = needs[(control, task, seed)]
                jobs.append(
                    method_definition(
                        task,
                        control,
                        seed,
                        profile.episodes_for(entries[task], ablation=True),
                        profile,
                        None if need is None else control_data[need["name"]],
                    )
                )
                labels.append(control)
    results = _run_arms(jobs, folder, workers, ray_address, log)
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
        "that row's do not overlap, per metric (conv. / data / jump.). Controls (diagrams.learners.methods) are extra rows.",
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
                f"| {task_label(task)} | {label} | {modules} | {with_interval(c, 1)} | "
                f"{with_interval(d, 0)} | {with_interval(j, 2)} | "
                f"{stats['asymptotic_success']:.2f} | {stats['converged']}/{stats['seeds']} | "
                f"{'–' if label == reference else format_value(gain, 1)} | "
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
    from diagrams.experiments.plots import plot_activations
    from sf_policy.adl import adl_set

    variants = [
        Variant("ours", tuple(adl_set(profile.adl_set))),
        Variant("32-modules", tuple(random_activities(32, profile.adl_seed)), steps=profile.module_count_steps),
    ]
    entries = {task: get_task(task) for task in PAPER_TASKS}
    pretrained = _variant_pretraining(variants, entries, [0], profile, folder, workers, ray_address, log)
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
    results = _run_arms(jobs, folder, workers, ray_address, log)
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
            f"{task_label(task)}: module activations ({len(names)} modules, one episode)",
        )
        files[f"activations-{variant.label}-{task}"] = path
        third = max(1, len(activations) // 3)
        lines.append(
            f"**{variant.label}, {task_label(task)}** ({len(activations)} steps, score {value['scores'][0]:.2f}):"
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
