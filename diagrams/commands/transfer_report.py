"""`dvrk-sf transfer-report`: the transfer tables of a `compare` run folder (finished jobs only).

    dvrk-sf transfer-report RUN_DIR [--evaluate] [--out FILE] [--json]

Per task and method, over seeds: mean success, success over episodes 1-50, episodes and env steps to converge
(also with a prior's collection counted) and held-out success, each with a 95 % bootstrap interval; then the
gate's and the prior study's declared checks (diagrams.experiments.transfer). `--evaluate` first runs every
finished SB3 learner's saved policy on 50 held-out episodes, kinematic and multibody.
"""

from __future__ import annotations

import json
import pathlib
import sys


def register(parser):
    parser.add_argument("run_dir", help="a compare run folder (it may still be running)")
    parser.add_argument("--evaluate", action="store_true", help="first evaluate finished learners on held-out episodes")
    parser.add_argument("--out", default=None, help="also write the markdown there")
    parser.add_argument("--json", action="store_true", help="print the summary and checks as JSON last")


def run(args) -> int:
    from diagrams.experiments.transfer import evaluate_finished_learners, transfer_report
    from diagrams.files import write_json_atomic

    run_dir = pathlib.Path(args.run_dir)
    if not (run_dir / "runs").is_dir():
        print(f"dvrk-sf transfer-report: {run_dir} is not a compare run folder (no runs/ in it)", file=sys.stderr)
        return 2
    if args.out is not None and not pathlib.Path(args.out).resolve().parent.is_dir():
        print(f"dvrk-sf transfer-report: --out {args.out}: its folder does not exist", file=sys.stderr)
        return 2
    if args.evaluate:
        evaluate_finished_learners(run_dir, log=lambda message: print(message, file=sys.stderr, flush=True))
    report, markdown = transfer_report(run_dir)
    print(markdown)
    if args.out is not None:
        pathlib.Path(args.out).write_text(markdown)
    write_json_atomic(run_dir / "transfer.json", report)
    if args.json:
        print(json.dumps(report, sort_keys=True))
    return 0
