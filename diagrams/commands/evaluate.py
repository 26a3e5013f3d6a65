"""`dvrk-sf evaluate`: a saved stable-baselines3 SAC policy on held-out episodes of a task.

    dvrk-sf evaluate --policy runs/RUN/runs/JOB/sb3-policy.zip --task TASK [--episodes N] [--seed S]
                     [--sampled] [--json]

`compare` leaves the policy of each SB3 learner run (`sac-sb3` and its variants) beside the job's result.
Episode i resets with seed S * 100_003 + i (default S = 97, apart from every training run's seeds); the
policy acts with its mean action, or with ``--sampled`` as it acted in training, inside the task's diagram as
the policy LeafSystem (`diagrams.deployment`). Prints the success rate and the mean steps; ``--json`` prints
the whole evaluation last.
"""

from __future__ import annotations

import json

import numpy as np

from diagrams.tasks import task_names


def register(parser):
    parser.add_argument("--policy", required=True, metavar="ZIP", help="a saved SB3 SAC policy (sb3-policy.zip)")
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--episodes", type=int, default=50, help="episodes to run (default 50)")
    parser.add_argument(
        "--seed", type=int, default=None, help="episode i resets with seed S * 100_003 + i (default 97)"
    )
    parser.add_argument("--sampled", action="store_true", help="sample actions as in training (default: the mean)")
    parser.add_argument("--json", action="store_true", help="print the evaluation as JSON last")


def run(args) -> int:
    from diagrams.learners.sb3_runner import EVALUATION_SEED, evaluate_sb3_policy

    if args.episodes < 1:
        print(f"dvrk-sf evaluate: --episodes must be >= 1, got {args.episodes}")
        return 2
    seed = EVALUATION_SEED if args.seed is None else args.seed
    try:
        result = evaluate_sb3_policy(args.policy, args.task, args.episodes, seed=seed, deterministic=not args.sampled)
    except (FileNotFoundError, ValueError) as error:
        print(f"dvrk-sf evaluate: {error}")
        return 2
    actions = "sampled actions" if args.sampled else "mean action"
    print(
        f"{args.task}: success rate {result['success_rate']:.3f} over {result['episodes']} episodes ({actions}, "
        f"reset seeds {seed} * 100003 + i), mean steps {np.mean(result['steps']):.1f}"
    )
    if args.json:
        print(json.dumps(result))
    return 0
