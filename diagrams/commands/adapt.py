"""`dvrk-sf adapt`: online adaptation of pretrained SF modules on a simulated task.

    dvrk-sf adapt --task psm-reach|ecm-static|ecm-active [--checkpoint CKPT] [--episodes 5] [--seed S]
                  [--mode kinematic|multibody] [--vision analytic|rendered] [--json] [--meshcat] [--record out.html]
                  [--trace steps.jsonl]

Only the reward weights w_surg are regressed online (recursive least squares on φ(s, a) and the task's
reward); generalized policy improvement over the modules picks each action. Without `--checkpoint`,
modules are pretrained on the built-in ADL set (`--skills`, default `ours`: spoon-pick, fork-spear,
measuring-cup-scoop-pour) and cached in `--cache`. Prints one line per episode; with `--json` the last
line is {"task", "seed", "jumpstart", "successes", "scores", "steps"}; jumpstart is the mean score of
the first five episodes (Table 2). `--trace` writes every step as JSON lines (diagrams.learners.runner.StepTrace),
what a failed adaptation is diagnosed from: e.g. one reward far off the rest, then |w_Surg| jumping.
With `--meshcat` the agent runs inside the task's diagram as the policy LeafSystem, learning through its
reward port (`diagrams.deployment.SimulatedEpisodes`), at real time; the trace's |w_Surg| is then read at the
end of each step, before that step's regression (the policy's next tick).
"""

from __future__ import annotations

import json
import sys

import numpy as np

from diagrams.pipeline import (
    PretrainRequest,
    cached_checkpoint,
    load_task_config,
    make_env,
    make_sf_agent,
    resolve_skills,
)
from diagrams.tasks.registry import task_adl_set, task_names

DEFAULT_CACHE = "runs/cache"
DEFAULT_PRETRAIN_STEPS = 3000


def register(parser):
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--checkpoint", default=None, help="pretrained modules (default: pretrain and cache)")
    parser.add_argument(
        "--skills",
        default=None,
        help="ADL set or activities, when pretraining (default: the task's set: ours, pick-place on a grasp task, over-object on psm-reach-around)",
    )
    parser.add_argument("--adl", default="builtin", help="builtin | dim:PATH | egodex:PATH, when pretraining")
    parser.add_argument("--pretrain-steps", type=int, default=DEFAULT_PRETRAIN_STEPS)
    parser.add_argument("--cache", default=DEFAULT_CACHE, help=f"checkpoint cache folder (default {DEFAULT_CACHE})")
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mode", choices=("kinematic", "multibody"), default="kinematic")
    parser.add_argument("--vision", choices=("analytic", "rendered"), default="analytic", help="ECM tasks only")
    parser.add_argument("--meshcat", action="store_true", help="watch live in Meshcat on localhost (real time)")
    parser.add_argument("--record", metavar="OUT.html", default=None, help="write episode 1 as a Meshcat page")
    parser.add_argument("--port", type=int, default=None, help="Meshcat port")
    parser.add_argument(
        "--task-config",
        metavar="YAML",
        default=None,
        help="task options (PsmReachConfig / EcmTrackConfig fields); --mode/--vision still apply",
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON on the last line")
    parser.add_argument(
        "--fixed-reward",
        metavar="FAMILY",
        default=None,
        help="a probe, not the method: w_Surg fixed at the modules' pretrained weights of this ADL reward family "
        "(e.g. contact), never regressed, so GPI acts zero-shot on that reward",
    )
    parser.add_argument(
        "--trace",
        metavar="OUT.jsonl",
        default=None,
        help="write every step (observation, action, reward, info scalars, chosen module, |w_Surg| per module) "
        "as JSON lines, rewritten after each episode",
    )


def checkpoint_for(args, progress: bool = True) -> str:
    if args.checkpoint:
        return args.checkpoint
    from sf_policy.adl.builtin import ALL_ACTIVITIES

    # Built-in names are checked now; a dataset's own names are checked once it is loaded.
    named = args.skills or task_adl_set(args.task)
    skills = resolve_skills(named, ALL_ACTIVITIES) if args.adl == "builtin" else named.split(",")
    request = PretrainRequest(
        task=args.task, skills=tuple(skills), adl=args.adl, steps=args.pretrain_steps, seed=args.seed
    )
    print(f"pretraining {', '.join(skills)} for {args.task} ({args.pretrain_steps} steps; cached in {args.cache})")
    return str(cached_checkpoint(request, args.cache, progress=progress))


def run(args) -> int:
    from diagrams.commands.recording import finish_recording, start_recording, viewer_for
    from diagrams.learners.runner import StepTrace, run_episode
    from sf_policy.agents import SFGPIConfig

    if args.episodes < 1:
        print(f"dvrk-sf adapt: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    try:
        task_config = load_task_config(args.task, args.task_config) if args.task_config else None
        checkpoint = checkpoint_for(args)
    except ValueError as error:
        print(f"dvrk-sf adapt: {error}", file=sys.stderr)
        return 2
    meshcat = viewer_for(args.meshcat, bool(args.record), args.port)
    env = make_env(args.task, mode=args.mode, vision=args.vision, meshcat=meshcat, config=task_config)
    spec = env.task_spec
    try:
        config = None
        if args.fixed_reward:
            config = SFGPIConfig(reward_prior="pretrained", reward_family=args.fixed_reward, regress=False)
        agent = make_sf_agent(checkpoint, spec, seed=args.seed, config=config)
    except ValueError as error:
        print(f"dvrk-sf adapt: {error}", file=sys.stderr)
        return 2
    records = []
    trace = StepTrace() if args.trace else None
    deployed = None
    if args.meshcat:  # watched: the agent inside the task's diagram, at real time
        from diagrams.deployment import SimulatedEpisodes

        deployed = SimulatedEpisodes(env.task, agent, learn_online=True, on_step=trace_rows(trace, agent))
        deployed.simulator.set_target_realtime_rate(1.0)
    for index in range(args.episodes):
        recording = args.record and index == 0
        if recording:
            start_recording(env)
        seed = args.seed * 100_003 + index
        if deployed is not None:
            record = deployed.run(seed, index).episode_record(index)
        else:
            on_step = trace.step_hook(agent, index) if trace else None
            record = run_episode(env, agent, spec, seed=seed, episode=index, on_step=on_step)
        if recording:
            print(f"recorded episode 1 to {finish_recording(env, meshcat, args.record)}")
        if trace:
            trace.write(args.trace)
        records.append(record)
        print(f"episode {index + 1}: score {record.score:.3f} success {int(record.success)} steps {record.steps}")
    scores = [r.score for r in records]
    result = {
        "task": args.task,
        "seed": args.seed,
        "checkpoint": checkpoint,
        "jumpstart": float(np.mean(scores[:5])),
        "successes": [int(r.success) for r in records],
        "scores": scores,
        "steps": [r.steps for r in records],
    }
    print(f"{args.task}: jumpstart {result['jumpstart']:.3f} over the first {min(5, len(records))} episodes")
    if args.json:
        print(json.dumps(result))
    return 0


def trace_rows(trace, agent):
    """A deployed run's step records as the trace's rows (None without a trace)."""
    if trace is None:
        return None

    def on_step(record):
        hook = trace.step_hook(agent, record["episode"])
        hook(
            record["step"] - 1,
            record["observation_before"],
            record["action"],
            record["reward"],
            record["observation"],
            record["terminated"],
            record["truncated"],
            record["info"],
        )

    return on_step
