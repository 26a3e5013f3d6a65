"""`dvrk-sf bench adl`: time to load and augment the built-in ADL set and turn it into Z transitions.

Stages, each timed once with time.perf_counter (wall) and time.process_time (CPU of this process, which
stays meaningful when other jobs share the cores); seeded, so the work is the same on every run:
load (generate the synthetic set), augment (3-D rotation/translation copies, Appendix C.1), fit (f on
the PSM and ECM specs) and transitions (`make_transitions` with the same number of copies). The task
specs are the illustrative PSM reach / ECM static ones (`sf_policy.task_spec.ILLUSTRATIVE_SPECS`,
state_scale 0.03 m / 60 px), not read from diagrams.tasks, so the figure does not depend on the scene
configuration.
"""

from __future__ import annotations

import json
import platform
import time

import numpy as np

from sf_policy.adl import Representation, augment, builtin_dataset, make_transitions
from sf_policy.task_spec import ILLUSTRATIVE_SPECS


def register(parser):
    parser.add_argument("--seed", type=int, default=0, help="seed of the built-in set and the augmentation")
    parser.add_argument("--trials-per-activity", type=int, default=50, help="trials per activity (default 50)")
    parser.add_argument("--copies", type=int, default=4, help="augmented copies per trial (default 4)")
    parser.add_argument("--json", action="store_true", help="print one JSON object with all figures as the last line")


def run(args) -> int:
    figures = {"seed": args.seed, "copies": args.copies, "python": platform.python_version()}
    start, cpu = time.perf_counter(), time.process_time()
    dataset = builtin_dataset(args.seed, trials_per_activity=args.trials_per_activity)
    figures["load_s"], figures["load_cpu_s"] = time.perf_counter() - start, time.process_time() - cpu
    trials = dataset.all_trials()
    figures["activities"] = len(dataset.activities())
    figures["trials"] = len(trials)
    figures["samples"] = int(sum(len(t) for t in trials))

    start, cpu = time.perf_counter(), time.process_time()
    augmented = augment(trials, np.random.default_rng(args.seed), copies=args.copies)
    figures["augment_s"], figures["augment_cpu_s"] = time.perf_counter() - start, time.process_time() - cpu
    figures["augmented_trials"] = len(augmented)
    figures["load_and_augment_s"] = figures["load_s"] + figures["augment_s"]
    figures["load_and_augment_cpu_s"] = figures["load_cpu_s"] + figures["augment_cpu_s"]

    for name, spec in ILLUSTRATIVE_SPECS.items():
        start = time.perf_counter()
        representation = Representation().fit(trials, spec)
        figures[f"{name}_fit_s"] = time.perf_counter() - start
        start = time.perf_counter()
        transitions = make_transitions(
            trials, spec, representation, np.random.default_rng(args.seed), augment_copies=args.copies
        )
        figures[f"{name}_transitions_s"] = time.perf_counter() - start
        figures[f"{name}_transitions"] = len(transitions)
        figures[f"{name}_transitions_mb"] = (
            sum(
                getattr(transitions, f).nbytes
                for f in ("state", "action", "reward", "next_state", "next_action", "done")
            )
            / 2**20
        )
        figures[f"{name}_human_period_s"] = representation.human_period_s
    figures["total_s"] = figures["load_and_augment_s"] + sum(
        figures[f"{n}_fit_s"] + figures[f"{n}_transitions_s"] for n in ILLUSTRATIVE_SPECS
    )

    print(
        f"built-in ADL set, seed {args.seed}: {figures['activities']} activities, {figures['trials']} trials, "
        f"{figures['samples']} samples"
    )
    print(f"  load (generate)          {figures['load_s']:8.3f} s wall {figures['load_cpu_s']:8.3f} s CPU")
    print(
        f"  augment x{args.copies} (3-D)        {figures['augment_s']:8.3f} s wall {figures['augment_cpu_s']:8.3f} s CPU"
        f"  -> {len(augmented)} trials"
    )
    print(
        f"  load + augment           {figures['load_and_augment_s']:8.3f} s wall "
        f"{figures['load_and_augment_cpu_s']:8.3f} s CPU "
        f"({'under' if figures['load_and_augment_s'] < 10.0 else 'OVER'} the 10 s target, wall)"
    )
    for name in ILLUSTRATIVE_SPECS:
        print(
            f"  {name}: fit {figures[f'{name}_fit_s']:.3f} s, transitions {figures[f'{name}_transitions_s']:.3f} s "
            f"-> {figures[f'{name}_transitions']} ({figures[f'{name}_transitions_mb']:.1f} MiB), "
            f"human period {figures[f'{name}_human_period_s'] * 1000:.1f} ms per robot step"
        )
    print(f"  total                    {figures['total_s']:8.3f} s")
    if args.json:
        print(json.dumps(figures))
    return 0
