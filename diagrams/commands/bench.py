"""`dvrk-sf bench NAME`: benchmarks that print figures (never timed tests).

Each benchmark is `diagrams/benchmarks/<name>.py` with `register(parser)` and `run(args) -> int`.
"""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = {
    "kinematics": "FK/IK cost per call and per batch of 10,000.",
    "envs": "Environment steps per second per task and mode, and memory.",
    "adl": "Time to load and augment the built-in ADL set.",
    "policy": "GPI decision latency and memory for K modules and N candidates.",
    "hardware": "Command-to-measurement round trip against the fake dVRK on loopback.",
    "surrol": "Steps per second of each task and mode beside SurRoL's matching task (--python SURROL_PYTHON).",
}


def register(parser):
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, help_text in BENCHMARKS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        try:
            module = importlib.import_module(f"diagrams.benchmarks.{name}")
        except ModuleNotFoundError as error:
            if error.name != f"diagrams.benchmarks.{name}":
                raise
            continue
        module.register(p)
        p.set_defaults(_benchmark_module=module)


def run(args) -> int:
    module = getattr(args, "_benchmark_module", None)
    if module is None:
        print(f"benchmark '{args.benchmark}' is not available in this build")
        return 2
    try:
        return int(module.run(args) or 0)
    except ValueError as error:  # a benchmark's own check of its options: named, exit 2 as elsewhere
        print(f"dvrk-sf bench {args.benchmark}: {error}", file=sys.stderr)
        return 2
