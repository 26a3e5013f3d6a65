"""`dvrk-sf oracle`: run the scripted controller of a simulated task, optionally in Meshcat or recorded.

    dvrk-sf oracle --task TASK (diagrams.tasks.registry) [--episodes N] [--seed S]
                   [--mode kinematic|multibody] [--vision analytic|rendered] [--meshcat] [--record out.html]

The oracle runs inside the task's diagram as the policy LeafSystem (`diagrams.deployment`). Prints one line
per episode and a summary (success rate, mean score). ``--record`` writes the first episode as a
self-contained Meshcat HTML page; ``--meshcat`` serves the scene live on localhost, at real time, and keeps
the page up after the last episode until Ctrl-C.
"""

from __future__ import annotations

import time

import numpy as np

from diagrams.tasks import MODES, VISIONS, task_names


def register(parser):
    parser.add_argument("--task", required=True, choices=task_names())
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
    from diagrams.commands.recording import finish_recording, start_recording, viewer_for
    from diagrams.deployment import SimulatedEpisodes
    from diagrams.learners.oracles import physical_env
    from diagrams.pipeline import load_task_config
    from diagrams.tasks.registry import get_task

    if args.episodes < 1:
        print(f"dvrk-sf oracle: --episodes must be >= 1, got {args.episodes}")
        return 2
    try:
        task_config = load_task_config(args.task, args.task_config) if args.task_config else None
    except ValueError as error:
        print(f"dvrk-sf oracle: {error}")
        return 2
    meshcat = viewer_for(args.meshcat, bool(args.record), args.port)
    entry = get_task(args.task)
    vision = args.vision if entry.vision else None
    task = physical_env(entry, args.mode, vision, meshcat, task_config).task
    # The oracle inside the task's diagram, as the policy LeafSystem: each episode one AdvanceTo.
    episodes = SimulatedEpisodes(task, entry.make_oracle(task))
    if args.meshcat:
        episodes.simulator.set_target_realtime_rate(1.0)  # watch it at the robot's pace
    started = time.perf_counter()
    results = []
    for index in range(args.episodes):
        record = bool(args.record) and index == 0
        if record:
            start_recording(task)
        episode = episodes.run(args.seed + index, index)
        if record:
            path = finish_recording(task, meshcat, args.record)
            print(f"recorded episode 0 to {path}")
        results.append(episode)
        print(
            f"episode {index} seed {episode.seed}: success={episode.success} score={episode.score:.3f} "
            f"steps={episode.steps} final_distance={episode.final_distance:.4g}",
            flush=True,
        )
    elapsed = time.perf_counter() - started
    success = np.mean([e.success for e in results])
    score = np.mean([e.score for e in results])
    steps = sum(e.steps for e in results)
    print(
        f"{args.task} ({args.mode}, {vision or 'no vision'}): "
        f"success rate {success:.3f}, mean score {score:.3f} over {len(results)} episodes "
        f"({steps} steps, {steps / elapsed:.0f} steps/s)",
        flush=True,
    )
    if args.meshcat:
        keep_page_up(meshcat)
    return 0


def keep_page_up(meshcat) -> None:
    """Serve the Meshcat page (the last pose stays drawn) until Ctrl-C."""
    import signal

    # A process started with SIGINT ignored (a background job, some test runners) would otherwise never stop.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    print(f"Meshcat stays up at {meshcat.web_url()}; Ctrl-C to exit", flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("dvrk-sf oracle: done", flush=True)
