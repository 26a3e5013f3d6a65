"""`dvrk-sf view`: both arms and the scene in Meshcat on localhost, a slider per joint.

Live (default) it serves until Ctrl-C; `--record out.html` instead simulates a short scripted joint
motion and writes a self-contained recorded page, then exits.
"""

from __future__ import annotations


def register(parser):
    parser.add_argument("--record", metavar="OUT.html", help="write a recorded HTML page of a scripted motion and exit")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="seconds: length of the recording (default 4) or of the live session (default: until Ctrl-C)",
    )
    parser.add_argument(
        "--port", type=int, default=None, help="Meshcat port on localhost (default: first free from 7000)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed (the scripted motion is deterministic)")


def run(args) -> int:
    from dvrk_drake import meshcat_tools

    if args.duration is not None and not args.duration > 0:
        raise SystemExit(f"dvrk-sf view: --duration must be positive, got {args.duration}")
    if args.record:
        path = meshcat_tools.record_html(args.record, duration=args.duration or 4.0, port=args.port, seed=args.seed)
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
        return 0
    meshcat_tools.run_live(port=args.port, duration=args.duration)
    return 0
