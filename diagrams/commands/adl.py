"""`dvrk-sf adl list | show ACTIVITY | plot ACTIVITY... --out fig.png`: inspect human ADL trajectories.

`--adl` (or `--data`) picks the dataset, before or after the action: `builtin` (the synthetic stand-in,
default), `lasa`, `invariants`, `dim:PATH` or `egodex:PATH`.
"""

from __future__ import annotations

import argparse

import numpy as np

from sf_policy.adl import ADL_SETS, GRASP_SETS, OBSTACLE_SETS, kinematic_features, load_adl
from sf_policy.adl.builtin import ALL_ACTIVITIES
from sf_policy.adl.features import FEATURE_NAMES

NAMED_SETS = {**ADL_SETS, **GRASP_SETS, **OBSTACLE_SETS}


def _dataset_options(parser, defaults: bool) -> None:
    """The dataset options; an action's own copies (``defaults`` False) leave a value given before it alone."""

    def default(value):
        return value if defaults else argparse.SUPPRESS

    parser.add_argument(
        "--adl",
        "--data",
        dest="data",
        default=default("builtin"),
        help="builtin | dim:PATH | egodex:PATH (default builtin)",
    )
    parser.add_argument("--seed", type=int, default=default(0), help="seed of the built-in set (default 0)")
    parser.add_argument(
        "--builtin-trials",
        type=int,
        default=default(None),
        metavar="N",
        help="trials per activity of the built-in set (default 50)",
    )


def register(parser):
    # Before the action (`adl --adl lasa list`) or after it (`adl list --adl lasa`).
    _dataset_options(parser, defaults=True)
    sub = parser.add_subparsers(dest="adl_command", metavar="ACTION", required=True)
    listing = sub.add_parser("list", help="activities with trial counts and durations, and the named ADL sets")
    show = sub.add_parser("show", help="per-trial statistics of one activity")
    show.add_argument("activity")
    show.add_argument("--trials", type=int, default=5, help="trials listed one by one (default 5)")
    plot = sub.add_parser("plot", help="3-D trajectories normalised for translation and scale (Figure 15 style)")
    plot.add_argument(
        "activities", nargs="+", help="activity names or named sets (ours, set1-text, set2-text, set1-fig, set2-fig)"
    )
    plot.add_argument("--out", required=True, help="image file to write (png, pdf, svg)")
    plot.add_argument("--trials", type=int, default=10, help="trials per activity (default 10)")
    plot.add_argument(
        "--frame",
        choices=("tool", "world"),
        default="tool",
        help="align to the initial tool frame (default) or keep world axes",
    )
    for action in (listing, show, plot):
        _dataset_options(action, defaults=False)


def _progress(description):
    from diagrams.progress import wrap

    return lambda iterable: wrap(iterable, desc=description)


def _summary(trials) -> dict:
    features = np.array([kinematic_features(t) for t in trials])
    column = {name: features[:, k] for k, name in enumerate(FEATURE_NAMES)}
    return {
        "duration_s": np.exp(column["log_duration"]),
        "path_m": np.exp(column["log_path_length"]),
        "mean_speed": np.exp(column["log_mean_speed"]),
        "straightness": column["straightness"],
        "speed_peaks_per_s": column["speed_peaks_per_second"],
    }


def _run_list(dataset) -> int:
    print(f"{dataset.source}: {len(dataset.activities())} activities, {len(dataset)} trials")
    print(f"{'activity':28s} {'trials':>6s} {'duration s':>12s} {'samples':>8s} {'rate Hz':>8s}")
    for activity in dataset.activities():
        trials = dataset.trials(activity)
        durations = np.array([t.duration for t in trials])
        rate = 1.0 / np.median([t.sample_period for t in trials])
        samples = int(np.median([len(t) for t in trials]))
        print(
            f"{activity:28s} {len(trials):6d} {durations.mean():6.2f}±{durations.std():4.2f} {samples:8d} {rate:8.1f}"
        )
    print("named sets:")
    for name, activities in NAMED_SETS.items():
        missing = [a for a in activities if a not in dataset.activities()]
        print(f"  {name:10s} {', '.join(activities)}" + (f"  (missing here: {', '.join(missing)})" if missing else ""))
    return 0


def _run_show(dataset, activity: str, listed: int) -> int:
    trials = dataset.trials(activity)
    stats = _summary(trials)
    print(f"{activity}: {len(trials)} trials from {dataset.source}")
    for name, values in stats.items():
        print(
            f"  {name:18s} mean {values.mean():8.4f}  sd {values.std():8.4f}  min {values.min():8.4f}  "
            f"max {values.max():8.4f}"
        )
    first = trials[0]
    parts = ["position"] + [
        n for n in ("orientation", "force", "torque", "grip", "held", "obstacle") if getattr(first, n) is not None
    ]
    print(f"  channels: {', '.join(parts)}")
    for trial in trials[:listed]:
        start, end = trial.position[0], trial.position[-1]
        print(
            f"  {trial.source}: {len(trial)} samples, {trial.duration:.2f} s, start {np.round(start, 3)}, "
            f"end {np.round(end, 3)}" + (f", '{trial.description}'" if trial.description else "")
        )
    return 0


def run(args) -> int:
    try:
        dataset = load_adl(
            args.data,
            seed=args.seed,
            progress=_progress(f"loading {args.data}"),
            trials_per_activity=args.builtin_trials,
            activities=ALL_ACTIVITIES if args.data == "builtin" else None,  # the channel activities too
        )
        if args.adl_command == "list":
            return _run_list(dataset)
        if args.adl_command == "show":
            return _run_show(dataset, args.activity, args.trials)
        from diagrams.plots_adl import plot_activities

        names = [a for name in args.activities for a in (NAMED_SETS.get(name, [name]))]
        path = plot_activities(dataset, names, args.out, trials_per_activity=args.trials, frame=args.frame)
        print(f"wrote {path}")
        return 0
    except ValueError as error:
        print(f"dvrk-sf adl: {error}")
        return 2
