"""`dvrk-sf real`: run a real-world task (paper C.3) on a dVRK, or on the fake one, through the hardware station.

    dvrk-sf real --config lab.yaml psm-reach-grasp|ecm-localize|ecm-track-tool [--out DIR] [--seed S]
                 [--policy oracle|sf-gpi] [--checkpoint PATH] [--meshcat] [--yes]

The YAML file is a `diagrams.real.RealConfig` (see docs/lab.example.yaml): the rig as a `DvrkScenario`
(driver: CRTK arms with their ports and streamer addresses, or ``!SimulatedDriver {}`` to run the same
protocol in simulation; timing, registration, camera), the policy and the task options. The run enables and homes the arms, runs the task at
real time, prompts the operator on the terminal (type q to stop at a prompt; ``--yes``, and any run on a
``!SimulatedDriver``, answers every prompt with Enter), and writes ``log.jsonl``,
``summary.json`` and the figures into a run folder. Ctrl-C tells every arm to hold and ends the run.
Exit status: 0 completed, 1 arm fault, 2 bad configuration, 3 stopped by the operator, 4 error, 5 measurement
stream stale (the arms were held and disabled), 130 Ctrl-C. Every run, whatever its status, ends with a hold.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys

EXIT_CODES = {"completed": 0, "fault": 1, "stopped": 3, "interrupted": 130, "error": 4, "stale": 5}


def register(parser):
    from diagrams.real import POLICIES, REAL_TASKS

    parser.add_argument("task", choices=REAL_TASKS, help="the real-world task to run")
    parser.add_argument("--config", required=True, metavar="LAB.yaml", help="hardware, policy and task options")
    parser.add_argument(
        "--out", default=None, metavar="DIR", help="run folder (default: <run_root>/<task>-<UTC time> from the config)"
    )
    parser.add_argument("--seed", type=int, default=None, help="overrides the config's seed")
    parser.add_argument("--policy", choices=POLICIES, default=None, help="overrides policy.kind")
    parser.add_argument(
        "--checkpoint", default=None, help="overrides policy.checkpoint (sf-gpi; relative to the current folder)"
    )
    parser.add_argument("--meshcat", action="store_true", help="draw the measured arms live in Meshcat (localhost)")
    parser.add_argument(
        "--yes",
        action="store_true",
        help="answer every operator prompt with Enter (planned gauze positions accepted); always so in simulation",
    )


def run(args) -> int:
    from diagrams.real import RealRun, default_run_dir, load_real_config
    from diagrams.real.runner import accept_every_prompt

    try:
        config = load_real_config(args.config)
        if args.seed is not None:
            config.seed = args.seed
        if args.policy is not None or args.checkpoint is not None:
            config.policy = dataclasses.replace(
                config.policy,
                kind=args.policy or config.policy.kind,
                # a path typed on the command line is the current folder's (the config's are its folder's)
                checkpoint=str(pathlib.Path(args.checkpoint).resolve())
                if args.checkpoint
                else config.policy.checkpoint,
            )
        config.validate()
    except ValueError as error:
        print(f"dvrk-sf real: {error}", file=sys.stderr)
        return 2
    meshcat = None
    if args.meshcat:
        from dvrk_drake.meshcat_tools import start_meshcat

        meshcat = start_meshcat(None)
        print(f"Meshcat: {meshcat.web_url()}")
    run_dir = pathlib.Path(args.out) if args.out else default_run_dir(config, args.task)
    try:
        real_run = RealRun(
            config,
            args.task,
            run_dir,
            meshcat=meshcat,
            config_dir=pathlib.Path(args.config).resolve().parent,
            prompt=(
                accept_every_prompt
                if args.yes or not config.scenario.hardware
                else (lambda message: input(f"{message}: "))
            ),
        )
    except ValueError as error:
        print(f"dvrk-sf real: config {args.config}: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # e.g. a client port already in use
        print(f"dvrk-sf real: {error}", file=sys.stderr)
        return 2
    print(f"dvrk-sf real: {args.task}, arms {real_run.ports}; writing {run_dir}", flush=True)
    try:
        summary = real_run.run()
    except Exception as error:  # already logged and the arms told to hold
        print(f"dvrk-sf real: {type(error).__name__}: {error} (see {run_dir / 'log.jsonl'})", file=sys.stderr)
        return EXIT_CODES["error"]
    headline = {
        k: summary[k]
        for k in ("success_rate", "successes", "trials_done", "attempts_done", "mean_normalised_distance_per_run")
        if k in summary
    }
    print(
        f"dvrk-sf real: {summary['status']} {summary['message']} {headline}; figures: "
        f"{', '.join(summary['figures']) or 'none'}; log: {run_dir / 'log.jsonl'}"
    )
    return EXIT_CODES[summary["status"]]
