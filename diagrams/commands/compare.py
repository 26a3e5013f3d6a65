"""`dvrk-sf compare`: methods x tasks x seeds on the simulated tasks; Table 2 and learning curves.

Pretrains what each method needs once per task (SF modules on the ADL set, the pooled ADL transitions the
baselines pretrain on), caches it in the run folder, then runs every (method, task, seed) as an
independent, resumable sweep job (re-running skips finished jobs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time


def _epilog() -> str:
    from diagrams.experiments import PROFILES, TABLE_METRICS
    from sf_policy.metrics import DEFINITIONS

    lines = ["profiles:"]
    for profile in PROFILES.values():
        lines.append(f"  {profile.describe()}")
    lines += ["", "metrics (sf_policy.metrics; paper section 6.2.1):"]
    for key in ("episode_score", "convergence_episode", "data_efficiency", "jumpstart", "improvement_factor"):
        lines.append(f"  {key}: {DEFINITIONS[key]}")
    lines += [
        "",
        "Table 2 columns: "
        + ", ".join(f"{key} ({'lower' if lower else 'higher'} is better)" for key, _, lower, _ in TABLE_METRICS),
        "Improvement factor: SF-GPI over the strongest baseline per metric (the best baseline mean).",
    ]
    return "\n".join(lines)


def register(parser):
    from diagrams.experiments import DEFAULT_METHODS, METHODS, PAPER_TASKS, PROFILES, task_names

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = _epilog()
    parser.add_argument(
        "--tasks",
        default=",".join(PAPER_TASKS),
        help=f"comma-separated tasks (default the paper's three; any of {','.join(task_names())})",
    )
    parser.add_argument(
        "--methods",
        default=",".join(DEFAULT_METHODS),
        help=f"comma-separated subset of {','.join(METHODS)} (default: all but the probes)",
    )
    parser.add_argument(
        "--profile",
        default="quick",
        choices=list(PROFILES),
        help="budgets: 'quick' (CPU minutes, not the paper's) or 'paper' (Table 2 budgets)",
    )
    parser.add_argument("--seeds", type=int, default=None, help="seeds per (method, task) (default: the profile's)")
    parser.add_argument(
        "--episodes", type=int, default=None, help="episode budget for every task (default: the profile's)"
    )
    parser.add_argument(
        "--pretrain-steps", type=int, default=None, help="SF pretraining steps (default: the profile's)"
    )
    parser.add_argument(
        "--mode", default=None, choices=("kinematic", "multibody"), help="task dynamics (default: the profile's)"
    )
    parser.add_argument(
        "--adl",
        default=None,
        metavar="SOURCE",
        help="human data of every method that uses it (SF-GPI's human modules, adl-replay, the ADL-prior learners): "
        "builtin | lasa | invariants | dim:PATH | egodex:PATH (default: the built-in set, each task's own activities)",
    )
    parser.add_argument(
        "--skills", default=None, help="comma-separated activities of --adl (default: the task's own set, or all)"
    )
    parser.add_argument("--out", default=None, help="run folder (default: runs/compare-<profile>); re-running resumes")
    parser.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: the profile's, quick 2, paper 1)"
    )
    parser.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the jobs on a Ray cluster ('auto', host:port, or 'local' for a throw-away instance; Ray's servers bind as Ray decides, so use it on a trusted network)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print {task: {method: {convergence_episodes, data_interactions, jumpstart}}} as the last line",
    )


def _adl_source(text: str) -> str:
    """A --adl value checked for its form (the data themselves are read when a job loads them)."""
    kind, _, path = text.partition(":")
    if text in ("builtin", "lasa", "invariants") or (kind in ("dim", "egodex", "lasa", "invariants") and path):
        return text
    raise ValueError(f"--adl: expected builtin, lasa, invariants, dim:PATH or egodex:PATH, got {text!r}")


def run(args) -> int:
    from diagrams import experiments

    try:
        tasks = experiments.parse_list(args.tasks, experiments.task_names(), "--tasks")
        methods = experiments.parse_list(args.methods, experiments.METHODS, "--methods")
        profile = experiments.profile_from_args(args)
        if args.mode is not None:
            profile = dataclasses.replace(profile, mode=args.mode)
        skills = None if args.skills is None else [s.strip() for s in args.skills.split(",") if s.strip()]
        if args.skills is not None and not skills:
            raise ValueError(f"--skills: expected comma-separated activity names, got {args.skills!r}")
        adl = None if args.adl is None else _adl_source(args.adl)
    except ValueError as error:
        print(f"dvrk-sf compare: {error}", file=sys.stderr)
        return 2
    out = args.out or f"runs/compare-{profile.name}"
    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    log(f"compare: {profile.describe()}; run folder {out}")
    started = time.perf_counter()
    try:
        result = experiments.compare(
            tasks,
            methods,
            profile,
            out,
            workers=args.workers or profile.workers,
            ray_address=args.ray,
            log=log,
            adl=adl,
            skills=skills,
        )
    except ValueError as error:
        if not str(error).startswith("--adl"):
            raise
        print(f"dvrk-sf compare: {error}", file=sys.stderr)
        return 2
    print(result.files["markdown"].read_text())
    for name, path in sorted(result.files.items()):
        print(f"{name}: {path}")
    print(
        f"jobs run now: {len(result.executed)}, resumed: {len(result.runs) - len(result.executed)}; "
        f"{time.perf_counter() - started:.1f} s"
    )
    if args.json:
        print(json.dumps(experiments.headline(result.summary), sort_keys=True))
    return 0
