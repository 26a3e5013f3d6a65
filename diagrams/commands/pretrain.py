"""`dvrk-sf pretrain`: pretrain successor-feature skill modules on ADL data and write a checkpoint.

    dvrk-sf pretrain --adl builtin --skills ours --task psm-reach --out psm.pt [--steps N] [--seed S] [--resume]

`--skills` takes activity names separated by commas, or a named set (ours, set1-text, set2-text, set1-fig,
set2-fig). One module per activity (`--grouping modular`, the method) or one module on the pooled
activities (`--grouping pooled`, the non-modular ablation). The representation (f, g) is fitted on the
chosen activities' trials for the task's TaskSpec and saved in the checkpoint with the weights.
"""

from __future__ import annotations

import json
import sys

from diagrams.pipeline import PretrainRequest, pretrain_checkpoint
from diagrams.tasks.registry import task_adl_set, task_names
from sf_policy.pretrain import GROUPINGS, PretrainConfig


def register(parser):
    defaults = PretrainConfig()
    parser.add_argument("--adl", default="builtin", help="builtin | dim:PATH | egodex:PATH (default builtin)")
    parser.add_argument(
        "--skills",
        default=None,
        help="comma-separated activities or a set name (default: the task's set: ours, pick-place on a grasp task, over-object on psm-reach-around)",
    )
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--out", required=True, help="checkpoint file to write")
    parser.add_argument("--steps", type=int, default=defaults.steps, help=f"gradient steps (default {defaults.steps})")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--resume", action="store_true", help="continue from --out if it holds a partial run")
    parser.add_argument("--grouping", choices=GROUPINGS, default="modular")
    parser.add_argument("--augment", type=int, default=2, help="rotated/translated copies per trial (default 2)")
    parser.add_argument(
        "--builtin-trials",
        type=int,
        default=None,
        metavar="N",
        help="trials per activity of the built-in set (default: its own, 50)",
    )
    parser.add_argument("--feature-dim", type=int, default=defaults.feature_dim)
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every)
    parser.add_argument("--threads", type=int, default=defaults.threads)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")


def run(args) -> int:
    skills = args.skills or task_adl_set(args.task)
    request = PretrainRequest(
        task=args.task,
        skills=tuple(skills.split(",")),
        adl=args.adl,
        steps=args.steps,
        seed=args.seed,
        grouping=args.grouping,
        augment=args.augment,
        builtin_trials=args.builtin_trials,
        feature_dim=args.feature_dim,
    )

    def describe(modules):
        print(
            f"task {args.task}; data {args.adl}; {args.grouping} over {skills}; transitions "
            + ", ".join(f"{name}={len(data)}" for name, data in modules.items()),
            flush=True,
        )

    try:
        result = pretrain_checkpoint(
            request,
            args.out,
            resume=args.resume,
            progress=not args.no_progress,
            on_data=describe,
            batch_size=args.batch_size,
            checkpoint_every=args.checkpoint_every,
            threads=args.threads,
        )
    except ValueError as error:
        print(f"dvrk-sf pretrain: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; progress saved in {args.out}; continue with --resume", file=sys.stderr)
        return 130
    summary = result.summary()
    summary.update({"out": str(args.out), "task": args.task, "grouping": args.grouping})
    print(
        f"wrote {args.out}: {len(summary['modules'])} module(s) {', '.join(summary['modules'])}; "
        f"steps {summary['steps']} (resumed from {summary['resumed_from']}); {summary['seconds']:.1f} s; "
        f"final L_psi {summary['loss_psi']}, L_phi {summary['loss_phi']}; "
        f"{summary['parameter_bytes'] / 1e6:.2f} MB of parameters"
    )
    if args.json:
        print(json.dumps(summary))
    return 0
