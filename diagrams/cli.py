"""The `dvrk-sf` command line.

Each command lives in `diagrams/commands/<name>.py` with `register(parser)` and `run(args) -> int`;
modules are imported only when their command runs, so `dvrk-sf --help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "view": "Open the PSM, the ECM and the scene in Meshcat, with a slider per joint.",
    "bench": "Print speed and memory figures (kinematics, envs, adl, policy, hardware).",
    "adl": "List, show and plot human daily-activity (ADL) trajectories.",
    "oracle": "Run a scripted controller on a simulated task.",
    "pretrain": "Pretrain successor-feature skill modules on ADL data.",
    "adapt": "Adapt pretrained modules online on a simulated task (reward regression + GPI).",
    "demo": "The main job: pretrain, adapt on the three tasks, write plots and a Meshcat page.",
    "compare": "Run methods x tasks x seeds and write Table 2 and learning curves.",
    "ablate": "Run the paper's Section 7 ablations.",
    "transfer-report": "Print the transfer tables (replay, ADL priors) of a compare run folder.",
    "evaluate": "Evaluate a saved stable-baselines3 learner policy on held-out episodes of a task.",
    "real": "Run a task on a real dVRK (or the fake one) through the hardware station.",
    "fake-dvrk": "Run a fake dVRK arm on loopback that speaks the socket-streamer wire format.",
    "trust": "Sign a policy zip or saved learner run you vouch for, so that dvrk-sf loads it (it can run code).",
}


def _module_name(command: str) -> str:
    return "diagrams.commands." + command.replace("-", "_")


def build_parser(commands=None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dvrk-sf", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if commands is not None and name in commands:
            commands[name].register(p)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    loaded = {}
    if chosen in COMMANDS:
        try:
            loaded[chosen] = importlib.import_module(_module_name(chosen))
        except ModuleNotFoundError as error:
            if error.name == _module_name(chosen):
                print(f"dvrk-sf: command '{chosen}' is not available in this build", file=sys.stderr)
                return 2
            raise
    parser = build_parser(loaded)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    from sf_policy.threads import pin_native_threads

    pin_native_threads(1)  # every command's matrices are small; a command that wants more threads sets them
    return int(loaded[args.command].run(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
