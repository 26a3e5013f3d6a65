"""`dvrk-sf ablate STUDY`: the paper's Section 7 ablations on the simulated tasks.

Studies: activations (7.1, Figures 12 and 17), module-design (7.2), adl-sets (7.3, PSM reach), module-count
(7.4), dataset-source (7.5, built-in tool-centred vs EgoDex-style hand-centred data, PSM reach), or all.
Each writes PNG plots and a Markdown/CSV summary into `<out>/<study>/`; re-running resumes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

STUDY_HELP = {
    "activations": "7.1: one adapting SF-GPI episode per task, module activations over time (3 modules; 32 modules as Fig. 17)",
    "module-design": "7.2: single modules 1/2/3 vs one non-modular module on the pooled data vs the composition, same budget",
    "adl-sets": "7.3: the named ADL sets ours, set1-text, set2-text, set1-fig, set2-fig on PSM reach",
    "module-count": "7.4: 10/15/20/25/32 modules of randomly drawn built-in activities",
    "dataset-source": "7.5: 15 random activities, built-in tool-centred vs EgoDex-style hand-centred (rightThumbTip), PSM reach",
}


def register(parser):
    from diagrams.experiments import PROFILES, STUDIES

    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = (
        "studies:\n"
        + "\n".join(f"  {name}: {text}" for name, text in STUDY_HELP.items())
        + "\n\nprofiles:\n"
        + "\n".join(f"  {p.describe(ablation=True)}" for p in PROFILES.values())
    )
    parser.add_argument("study", choices=list(STUDIES) + ["all"], help="which ablation")
    parser.add_argument("--profile", default="quick", choices=list(PROFILES), help="budgets (default quick)")
    parser.add_argument("--out", default=None, help="run folder (default runs/ablate-<profile>); re-running resumes")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per arm (default: the profile's)")
    parser.add_argument("--episodes", type=int, default=None, help="episode budget per run (default: the profile's)")
    parser.add_argument(
        "--pretrain-steps", type=int, default=None, help="SF pretraining steps (default: the profile's)"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="local worker processes (default: the profile's, quick 2, paper 1)"
    )
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="run the jobs on a Ray cluster")
    parser.add_argument(
        "--tasks",
        default=None,
        help="run the studies on these tasks instead of their own (e.g. psm-reach-around); a grasp or obstacle "
        "task only where every arm's activities carry its ADL channel (module-design takes the task's own set), "
        "refused before anything runs otherwise",
    )
    parser.add_argument(
        "--json", action="store_true", help="print {study: {task: {variant: metrics}}} as the last line"
    )


def run(args) -> int:
    from diagrams import experiments

    try:
        profile = experiments.profile_from_args(args)
        tasks = None if args.tasks is None else experiments.parse_list(args.tasks, experiments.task_names(), "--tasks")
        studies = list(experiments.STUDIES) if args.study == "all" else [args.study]
        for study in studies:
            experiments.check_study_tasks(study, profile, tasks)
    except ValueError as error:
        print(f"dvrk-sf ablate: {error}", file=sys.stderr)
        return 2
    out = args.out or f"runs/ablate-{profile.name}"
    log = lambda message: print(message, file=sys.stderr, flush=True)  # noqa: E731
    headlines = {}
    for study in studies:
        started = time.perf_counter()
        log(f"ablate {study}: {profile.describe(ablation=True)}; run folder {out}/{study}")
        result = experiments.run_study(
            study, profile, out, workers=args.workers or profile.workers, ray_address=args.ray, log=log, tasks=tasks
        )
        print(result.files["markdown"].read_text())
        for name, path in sorted(result.files.items()):
            print(f"{name}: {path}")
        print(f"{study}: {time.perf_counter() - started:.1f} s")
        headlines[study] = experiments.study_headline(result)
    if args.json:
        print(json.dumps(headlines, sort_keys=True))
    return 0
