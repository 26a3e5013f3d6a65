"""`dvrk-sf demo`: the main job, end to end on the built-in defaults, with the controls beside it.

1. per task, pretrain three SF modules on the built-in human ADL set (spoon-pick, fork-spear,
   measuring-cup-scoop-pour) and three on non-human motion at the same timing and speeds (the
   `sf-gpi-nonhuman` control), each on the activities' own rewards, cached in the run folder;
2. per task and adaptation seed, adapt online (w_Surg regressed from zero, GPI picks the actions) and run the
   controls over the same episodes: `sf-gpi-nonhuman`, `greedy-z` (no network, no data) and one learner from
   scratch (`sac-sb3`);
3. print per task the jumpstart of each, and what the human data bought over the non-human control (the
   difference of mean episode score, with a 95 % bootstrap interval over the adaptation seeds); write the
   learning curves, a recorded Meshcat page of one PSM episode and `summary.json` into `--out`.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import pathlib
import sys
import time

import numpy as np

from diagrams.pipeline import PAPER_TASKS, PretrainRequest, cached_checkpoint, make_env
from diagrams.tasks.registry import get_task, task_names

DEFAULT_PRETRAIN_STEPS = 3000
DEFAULT_SEEDS = 3
DEMO_METHODS = ("sf-gpi", "sf-gpi-nonhuman", "greedy-z", "sac-sb3")


def register(parser):
    parser.add_argument("--out", default="runs/demo", help="run folder (default runs/demo)")
    parser.add_argument(
        "--tasks",
        default=",".join(PAPER_TASKS),
        help=f"comma-separated tasks (default the paper's three; any of {', '.join(task_names())})",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per task (default each task's TaskEntry.demo_episodes: "
        + ", ".join(f"{t} {get_task(t).demo_episodes}" for t in PAPER_TASKS)
        + ")",
    )
    parser.add_argument("--pretrain-steps", type=int, default=DEFAULT_PRETRAIN_STEPS)
    parser.add_argument(
        "--seeds",
        type=int,
        default=DEFAULT_SEEDS,
        help=f"adaptation seeds per method and task (default {DEFAULT_SEEDS})",
    )
    parser.add_argument("--seed", type=int, default=0, help="pretraining seed and first adaptation seed")
    parser.add_argument(
        "--methods",
        default=",".join(DEMO_METHODS),
        help=f"methods to run (default {','.join(DEMO_METHODS)}; any of diagrams.learners.methods)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=2,
        help="processes running the pretraining and the (method, seed) runs (default 2)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")


def _tasks(text: str) -> list[str]:
    tasks = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in task_names()]
    if not tasks or unknown:
        raise ValueError(f"--tasks: expected a comma-separated subset of {task_names()}, got {text!r}")
    return tasks


def _checkpoint(method: str, task: str, args, out: pathlib.Path):
    """The cached modules `method` needs on `task` (None when it needs none)."""
    from diagrams.learners.methods import get_method
    from sf_policy.adl import adl_set

    recipe = get_method(method).pretraining
    if recipe is None:
        return None
    skills = recipe.activities or tuple(adl_set("ours"))
    request = PretrainRequest(
        task=task,
        skills=tuple(skills),
        adl=recipe.adl,
        seed=args.seed,
        steps=recipe.steps or args.pretrain_steps,
        reward_families=tuple(recipe.reward_families),
    )
    return cached_checkpoint(request, out / "cache", progress=True)


def _run_method(method: str, task: str, seed: int, episodes: int, checkpoint, record_to=None):
    """Episode records of `method` on `task` with adaptation seed `seed` (episode i reset with seed*100_003+i,
    the same goals for every method); `record_to` records the first episode as a Meshcat page, and then the
    whole run steps the agent inside the task's diagram (the observations it sees are float64, not the env's
    float32)."""
    from diagrams.commands.recording import finish_recording, start_recording, viewer_for
    from diagrams.learners.methods import BuildContext, get_method
    from diagrams.learners.runner import EpisodeRecord, run_episode

    entry = get_method(method)
    task_entry = get_task(task)  # the worker's one lookup of the task's name
    if entry.runner is not None:
        records = entry.runner(task_entry, episodes, seed, task_entry.default_config(), None)
        return [EpisodeRecord(**r) for r in records], None
    meshcat = viewer_for(live=False, record=True) if record_to is not None else None
    env = make_env(task_entry, meshcat=meshcat)
    agent, _ = entry.build(
        env.task_spec, seed, BuildContext(task_entry, checkpoint=None if checkpoint is None else str(checkpoint))
    )
    records, page = [], None
    deployed = None
    if meshcat is not None:  # the recorded run: the agent inside the task's diagram, learning through its reward port
        from diagrams.deployment import SimulatedEpisodes

        deployed = SimulatedEpisodes(env.task, agent, learn_online=True)
    for index in range(episodes):
        if meshcat is not None and index == 0:
            start_recording(env)
        episode_seed = seed * 100_003 + index
        if deployed is not None:
            records.append(deployed.run(episode_seed, index).episode_record(index))
        else:
            records.append(run_episode(env, agent, env.task_spec, seed=episode_seed, episode=index))
        if meshcat is not None and index == 0:
            page = finish_recording(env, meshcat, record_to)
    env.close()
    return records, page


def run(args) -> int:
    from diagrams.experiments.plots import plot_learning_curves
    from diagrams.learners.methods import get_method
    from sf_policy.metrics import bootstrap_interval, jumpstart

    try:
        tasks = _tasks(args.tasks)
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        for method in methods:
            get_method(method)
        if args.episodes is not None and args.episodes < 1:
            raise ValueError(f"--episodes: expected at least 1, got {args.episodes}")
        if args.seeds < 1:
            raise ValueError(f"--seeds: expected at least 1, got {args.seeds}")
        if args.workers < 1:
            raise ValueError(f"--workers: expected at least 1, got {args.workers}")
    except ValueError as error:
        print(f"dvrk-sf demo: {error}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    started = time.perf_counter()
    seeds = list(range(args.seed, args.seed + args.seeds))
    summary = {
        "adl": "builtin (synthetic stand-in)",
        "mode": "kinematic",
        "vision": "analytic",
        "pretraining_seed": args.seed,
        "adaptation_seeds": seeds,
        "methods": methods,
        "tasks": {},
    }
    figures = {}
    # spawn, not fork: torch's thread pools do not survive a fork
    spawn = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=spawn) as pool:
        pretrained = {(m, t): pool.submit(_checkpoint, m, t, args, out) for t in tasks for m in methods}
        for number, task in enumerate(tasks, start=1):
            task_entry = get_task(task)
            episodes = args.episodes or task_entry.demo_episodes
            row = {"episodes": episodes, "methods": {}}
            curves = {}
            checkpoints = {method: pretrained[method, task].result() for method in methods}
            runs = {}
            for method in methods:
                for seed in seeds:
                    first_psm = task_entry.embodiment == "psm" and "meshcat_page" not in summary
                    record_to = (
                        out / f"{task}-episode1.html"
                        if (first_psm and method == "sf-gpi" and seed == seeds[0])
                        else None
                    )
                    runs[method, seed] = pool.submit(
                        _run_method, method, task, seed, episodes, checkpoints[method], record_to
                    )
            for method in methods:
                entry = get_method(method)
                print(f"[{number}/{len(tasks)}] {task}: {entry.label}", flush=True)
                checkpoint = checkpoints[method]
                scores = []
                for seed in seeds:
                    records, page = runs[method, seed].result()
                    if page is not None:
                        summary["meshcat_page"] = str(page)
                    scores.append([r.score for r in records])
                    print(f"    seed {seed}: scores " + " ".join(f"{r.score:.2f}" for r in records), flush=True)
                scores = np.array(scores)
                row["methods"][method] = {
                    "label": entry.label,
                    "scores": scores.tolist(),
                    "jumpstart": float(np.mean([jumpstart(s) for s in scores])),
                    "mean_score": float(scores.mean()),
                    "checkpoint": None if checkpoint is None else str(checkpoint),
                }
                curves[entry.label] = scores
            if "sf-gpi" in row["methods"] and "sf-gpi-nonhuman" in row["methods"]:
                difference = np.mean(row["methods"]["sf-gpi"]["scores"], axis=1) - np.mean(
                    row["methods"]["sf-gpi-nonhuman"]["scores"], axis=1
                )
                row["human_minus_nonhuman"] = {
                    "mean": float(difference.mean()),
                    "interval": list(bootstrap_interval(difference)),
                    "per_seed": difference.tolist(),
                }
            summary["tasks"][task] = row
            figures[task] = str(
                plot_learning_curves(
                    curves,
                    out / f"learning_curves-{task}.png",
                    title=f"{task}: episode score, mean and min-max over {len(seeds)} adaptation seeds",
                )
            )
    summary["learning_curves"] = figures
    summary["wall_seconds"] = round(time.perf_counter() - started, 1)
    from diagrams.files import write_json_atomic

    write_json_atomic(out / "summary.json", summary)
    print(
        "\nsummary: jumpstart = mean score of the first 5 episodes (paper: PSM 0.88, ECM static 0.92, ECM "
        "tracking 0.79); human - non-human = mean episode score of SF-GPI on human modules minus on non-human "
        f"modules, 95 % bootstrap interval over {len(seeds)} adaptation seeds of one pretraining seed (for intervals "
        "over pretraining seeds too: dvrk-sf compare)"
    )
    for task, row in summary["tasks"].items():
        cells = "   ".join(f"{m} {v['jumpstart']:.2f}" for m, v in row["methods"].items())
        print(f"  {task:11s} jumpstart: {cells}")
        if "human_minus_nonhuman" in row:
            gain = row["human_minus_nonhuman"]
            low, high = gain["interval"]
            verdict = (
                "human modules ahead" if low > 0 else ("non-human modules ahead" if high < 0 else "no difference shown")
            )
            print(f"  {'':11s} human - non-human: {gain['mean']:+.2f} [{low:+.2f}, {high:+.2f}]  ({verdict})")
    print(
        f"wrote {', '.join(figures.values())}, {summary.get('meshcat_page', 'no Meshcat page')}, "
        f"{out / 'summary.json'} in {summary['wall_seconds']:.0f} s"
    )
    if args.json:
        print(json.dumps(summary))
    return 0
