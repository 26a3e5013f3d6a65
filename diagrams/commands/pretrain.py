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
from dataclasses import fields

import numpy as np

from sf_policy.adl import ADL_SETS, Representation, load_adl, make_transitions
from sf_policy.pretrain import GROUPINGS, PretrainConfig, group_transitions, pretrain
from sf_policy.task_spec import TaskSpec

TASKS = ("psm-reach", "ecm-static", "ecm-active")


def fallback_task_spec(name: str) -> TaskSpec:
    """The ADL brief's numbers, used only when `diagrams.tasks.task_spec` cannot be imported.

    TO BE REPLACED by `diagrams.tasks.task_spec` (which computes the ECM image Jacobian from the camera
    model); the ECM Jacobian here is illustrative."""
    if name == "psm-reach":
        return TaskSpec(name=name, embodiment="psm", observation_dim=3, action_dim=3, history=1,
                        action_low=(-0.004,) * 3, action_high=(0.004,) * 3, observation_offset=(0.0,) * 3,
                        state_scale=0.03, max_episode_steps=300, success_threshold=0.005, score="success")
    if name in ("ecm-static", "ecm-active"):
        active = name == "ecm-active"
        return TaskSpec(name=name, embodiment="ecm", observation_dim=6, action_dim=2, history=3,
                        action_low=(-0.025,) * 2, action_high=(0.025,) * 2, observation_offset=(127.5,) * 6,
                        state_scale=60.0, max_episode_steps=800 if active else 150,
                        success_threshold=25.0 if active else 10.0, score="fraction" if active else "success",
                        image_jacobian=(-220.0, 0.0, 0.0, 220.0))
    raise ValueError(f"--task: expected one of {TASKS}, got {name!r}")


def resolve_task_spec(name: str) -> tuple[TaskSpec, str]:
    if name not in TASKS:
        raise ValueError(f"--task: expected one of {TASKS}, got {name!r}")
    try:
        from diagrams.tasks import task_spec
    except ImportError:
        return fallback_task_spec(name), "fallback (diagrams.tasks not importable)"
    return task_spec(name), "diagrams.tasks.task_spec"


def resolve_skills(text: str, available) -> list[str]:
    if text in ADL_SETS:
        skills = list(ADL_SETS[text])
    else:
        skills = [s.strip() for s in text.split(",") if s.strip()]
    if not skills:
        raise ValueError(f"--skills: expected activity names or a set name ({', '.join(ADL_SETS)}), got {text!r}")
    if len(set(skills)) != len(skills):
        raise ValueError(f"--skills: an activity is listed twice in {skills}")
    missing = [s for s in skills if s not in available]
    if missing:
        raise ValueError(f"--skills: {', '.join(missing)} not in the dataset; available: {', '.join(available)}")
    return skills


def register(parser):
    defaults = PretrainConfig()
    parser.add_argument("--adl", default="builtin", help="builtin | dim:PATH | egodex:PATH (default builtin)")
    parser.add_argument("--skills", default="ours", help="comma-separated activities or a set name (default ours)")
    parser.add_argument("--task", required=True, choices=TASKS)
    parser.add_argument("--out", required=True, help="checkpoint file to write")
    parser.add_argument("--steps", type=int, default=defaults.steps, help=f"gradient steps (default {defaults.steps})")
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--resume", action="store_true", help="continue from --out if it holds a partial run")
    parser.add_argument("--grouping", choices=GROUPINGS, default="modular")
    parser.add_argument("--augment", type=int, default=2, help="rotated/translated copies per trial (default 2)")
    parser.add_argument("--builtin-trials", type=int, default=None, metavar="N",
                        help="trials per activity of the built-in set (default: its own, 50)")
    parser.add_argument("--feature-dim", type=int, default=defaults.feature_dim)
    parser.add_argument("--batch-size", type=int, default=defaults.batch_size)
    parser.add_argument("--checkpoint-every", type=int, default=defaults.checkpoint_every)
    parser.add_argument("--threads", type=int, default=defaults.threads)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")


def run(args) -> int:
    try:
        spec, spec_source = resolve_task_spec(args.task)
        dataset = load_adl(args.adl, seed=args.seed, trials_per_activity=args.builtin_trials)
        skills = resolve_skills(args.skills, dataset.activities())
        config = PretrainConfig(steps=args.steps, seed=args.seed, feature_dim=args.feature_dim,
                                batch_size=args.batch_size, checkpoint_every=args.checkpoint_every,
                                threads=args.threads)
    except ValueError as error:
        print(f"dvrk-sf pretrain: {error}", file=sys.stderr)
        return 2
    trials = [t for s in skills for t in dataset.trials(s)]
    representation = Representation().fit(trials, spec)
    rng = np.random.default_rng(args.seed)
    by_activity = {}
    for skill in skills:
        transitions = make_transitions(dataset.trials(skill), spec, representation, rng, augment_copies=args.augment)
        if len(transitions) == 0:
            print(f"dvrk-sf pretrain: activity {skill!r} gives no transitions", file=sys.stderr)
            return 2
        by_activity[skill] = transitions
    modules = group_transitions(by_activity, args.grouping)
    print(f"task {spec.name} (TaskSpec from {spec_source}); data {dataset.source}; "
          f"{args.grouping} over {', '.join(skills)}; transitions "
          + ", ".join(f"{k}={len(v)}" for k, v in by_activity.items()))
    progress_bar = None
    if not args.no_progress:
        from tqdm import tqdm

        progress_bar = lambda **kw: tqdm(dynamic_ncols=True, **kw)  # noqa: E731
    extra = {"adl": args.adl, "skills": skills, "task": spec.name, "grouping": args.grouping, "augment": args.augment,
             "builtin_trials": args.builtin_trials}
    try:
        result = pretrain(modules, config, out_path=args.out, resume=args.resume,
                          representation=representation.to_dict(),
                          task_spec={f.name: getattr(spec, f.name) for f in fields(spec)},
                          extra_config=extra, progress_bar=progress_bar)
    except ValueError as error:
        print(f"dvrk-sf pretrain: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; progress saved in {args.out}; continue with --resume", file=sys.stderr)
        return 130
    summary = result.summary()
    summary.update({"out": str(args.out), "task": spec.name, "grouping": args.grouping})
    print(f"wrote {args.out}: {len(summary['modules'])} module(s) {', '.join(summary['modules'])}; "
          f"steps {summary['steps']} (resumed from {summary['resumed_from']}); {summary['seconds']:.1f} s; "
          f"final L_psi {summary['loss_psi']}, L_phi {summary['loss_phi']}; "
          f"{summary['parameter_bytes'] / 1e6:.2f} MB of parameters")
    if args.json:
        print(json.dumps(summary))
    return 0
