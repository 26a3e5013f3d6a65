"""`dvrk-sf oracle`: run the scripted controller of a simulated task, optionally in Meshcat or recorded.

    dvrk-sf oracle --task TASK (diagrams.task_registry) [--episodes N] [--seed S]
                   [--mode kinematic|multibody] [--vision analytic|rendered] [--meshcat] [--record out.html]

Prints one line per episode and a summary (success rate, mean score). ``--record`` writes the first
episode as a self-contained Meshcat HTML page; ``--meshcat`` serves the scene live on localhost.
"""

from __future__ import annotations

import time

import numpy as np

from diagrams.tasks import MODES, TASK_NAMES, VISIONS


def register(parser):
    parser.add_argument("--task", required=True, choices=TASK_NAMES)
    parser.add_argument("--episodes", type=int, default=10, help="episodes to run (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="episode i resets with seed S + i (default 0)")
    parser.add_argument("--mode", choices=MODES, default="kinematic")
    parser.add_argument("--vision", choices=VISIONS, default="analytic", help="ECM tasks only")
    parser.add_argument("--meshcat", action="store_true", help="serve the scene live in Meshcat (localhost)")
    parser.add_argument(
        "--record", metavar="OUT.html", default=None, help="write the first episode as a self-contained Meshcat page"
    )
    parser.add_argument("--port", type=int, default=None, help="Meshcat port (default: Drake picks one)")
    parser.add_argument(
        "--task-config",
        metavar="YAML",
        default=None,
        help="task options (PsmReachConfig / EcmTrackConfig fields); --mode/--vision still apply",
    )


def run(args) -> int:
    from diagrams.oracles import physical_env, run_oracle
    from diagrams.pipeline import load_task_config
    from diagrams.recording import finish_recording, start_recording, viewer_for
    from diagrams.task_registry import get_task

    if args.episodes < 1:
        print(f"dvrk-sf oracle: --episodes must be >= 1, got {args.episodes}")
        return 2
    try:
        task_config = load_task_config(args.task, args.task_config) if args.task_config else None
    except ValueError as error:
        print(f"dvrk-sf oracle: {error}")
        return 2
    meshcat = viewer_for(args.meshcat, bool(args.record), args.port)
    vision = args.vision if get_task(args.task).vision else None
    env = physical_env(args.task, args.mode, vision, meshcat, task_config)
    started = time.perf_counter()
    results = []
    for index in range(args.episodes):
        record = bool(args.record) and index == 0
        if record:
            start_recording(env)
        # One episode at a time through run_oracle (reusing the env), so the first can be recorded.
        (episode,) = run_oracle(args.task, episodes=1, seed=args.seed + index, env=env)
        if record:
            path = finish_recording(env, meshcat, args.record)
            print(f"recorded episode 0 to {path}")
        results.append(episode)
        print(
            f"episode {index} seed {episode.seed}: success={episode.success} score={episode.score:.3f} "
            f"steps={episode.steps} final_distance={episode.final_distance:.4g}"
        )
    elapsed = time.perf_counter() - started
    success = np.mean([e.success for e in results])
    score = np.mean([e.score for e in results])
    steps = sum(e.steps for e in results)
    print(
        f"{args.task} ({args.mode}, {vision or 'no vision'}): "
        f"success rate {success:.3f}, mean score {score:.3f} over {len(results)} episodes "
        f"({steps} steps, {steps / elapsed:.0f} steps/s)"
    )
    return 0
