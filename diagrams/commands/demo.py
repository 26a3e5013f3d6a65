"""`dvrk-sf demo`: the main job, end to end on the built-in defaults.

1. pretrain three SF modules (spoon-pick, fork-spear, measuring-cup-scoop-pour) on the built-in ADL set,
   once per task (each task has its own representation f/g), cached in the run folder;
2. adapt online on each simulated task for a few episodes (reward regression + GPI, kinematic mode,
   analytic vision), printing every episode;
3. print the jumpstart and success per task, write a learning-curve PNG, a recorded Meshcat HTML page of
   one PSM episode, and `summary.json`, all in `--out` (default runs/demo).
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

from diagrams.pipeline import TASKS, PretrainRequest, cached_checkpoint, make_env, make_sf_agent
from sf_policy.adl import ADL_SETS

DEFAULT_EPISODES = {"psm-reach": 10, "ecm-static": 10, "ecm-active": 5}
DEFAULT_PRETRAIN_STEPS = 3000


def register(parser):
    parser.add_argument("--out", default="runs/demo", help="run folder (default runs/demo)")
    parser.add_argument("--tasks", default=",".join(TASKS), help="comma-separated tasks (default all three)")
    parser.add_argument("--episodes", type=int, default=None,
                        help="episodes per task (default " + ", ".join(f"{t} {n}" for t, n in DEFAULT_EPISODES.items())
                        + ")")
    parser.add_argument("--pretrain-steps", type=int, default=DEFAULT_PRETRAIN_STEPS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")


def _tasks(text: str) -> list[str]:
    tasks = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASKS]
    if not tasks or unknown:
        raise ValueError(f"--tasks: expected a comma-separated subset of {TASKS}, got {text!r}")
    return tasks


def run(args) -> int:
    from diagrams.plots import plot_learning_curves
    from diagrams.recording import finish_recording, start_recording, viewer_for
    from diagrams.runner import run_episode

    try:
        tasks = _tasks(args.tasks)
        if args.episodes is not None and args.episodes < 1:
            raise ValueError(f"--episodes: expected at least 1, got {args.episodes}")
    except ValueError as error:
        print(f"dvrk-sf demo: {error}", file=sys.stderr)
        return 2
    out = pathlib.Path(args.out)
    started = time.perf_counter()
    skills = tuple(ADL_SETS["ours"])
    summary = {"skills": list(skills), "adl": "builtin (synthetic stand-in)", "seed": args.seed,
               "mode": "kinematic", "vision": "analytic", "tasks": {}}
    curves = {}
    for number, task in enumerate(tasks, start=1):
        print(f"[{number}/{len(tasks)}] {task}: pretraining {', '.join(skills)} "
              f"({args.pretrain_steps} gradient steps per module)", flush=True)
        request = PretrainRequest(task=task, skills=skills, steps=args.pretrain_steps, seed=args.seed)
        checkpoint = cached_checkpoint(request, out / "cache", progress=True)
        meshcat = viewer_for(live=False, record=task == "psm-reach")
        env = make_env(task, meshcat=meshcat)
        spec = env.task_spec
        agent = make_sf_agent(checkpoint, spec, seed=args.seed)
        episodes = args.episodes or DEFAULT_EPISODES[task]
        print(f"[{number}/{len(tasks)}] {task}: adapting online for {episodes} episodes", flush=True)
        records = []
        for index in range(episodes):
            if meshcat is not None and index == 0:
                start_recording(env)
            record = run_episode(env, agent, spec, seed=args.seed * 100_003 + index, episode=index)
            if meshcat is not None and index == 0:
                page = finish_recording(env, meshcat, out / f"{task}-episode1.html")
                summary["meshcat_page"] = str(page)
            records.append(record)
            print(f"    episode {index + 1:2d}: score {record.score:.3f}  steps {record.steps:3d}", flush=True)
        scores = [r.score for r in records]
        summary["tasks"][task] = {"jumpstart": float(np.mean(scores[:5])), "success_rate": float(np.mean(
            [r.success for r in records])), "scores": scores, "steps": [r.steps for r in records],
            "checkpoint": str(checkpoint)}
        curves[task] = np.array([scores])
        print(f"    {task}: jumpstart {summary['tasks'][task]['jumpstart']:.2f}, "
              f"success rate {summary['tasks'][task]['success_rate']:.2f}", flush=True)
    figure = plot_learning_curves(curves, out / "learning_curves.png",
                                  title="SF-GPI online adaptation (built-in ADL, one seed)")
    summary["learning_curves"] = str(figure)
    summary["wall_seconds"] = round(time.perf_counter() - started, 1)
    from diagrams.sweep import write_json_atomic

    write_json_atomic(out / "summary.json", summary)
    print("\nsummary (jumpstart = mean score of the first 5 episodes; paper: PSM 0.88, ECM static 0.92, "
          "ECM tracking 0.79)")
    for task, row in summary["tasks"].items():
        print(f"  {task:11s} jumpstart {row['jumpstart']:.2f}   success rate {row['success_rate']:.2f}")
    print(f"wrote {figure}, {summary.get('meshcat_page', 'no Meshcat page')}, {out / 'summary.json'} "
          f"in {summary['wall_seconds']:.0f} s")
    if args.json:
        print(json.dumps(summary))
    return 0
