"""`dvrk-sf fake-dvrk`: a fake dVRK arm on loopback speaking the sawSocketStreamer wire format.

Example: ``dvrk-sf fake-dvrk --arm PSM1 --client 127.0.0.1:48051 --port 48061 --rate 500 --drop 0.05 --seed 1``.
``--port`` is the port it streams from: the arm's ``streamer_address`` in the `dvrk-sf real` config (the
client's only peer); without it the fake picks a free one and prints it.
Send SIGUSR1 to force a FAULT; SIGTERM/SIGINT stop it and print a JSON summary.
"""

from __future__ import annotations

from dvrk_drake.hardware import fake_dvrk


def register(parser) -> None:
    fake_dvrk.add_arguments(parser)


def run(args) -> int:
    try:
        return fake_dvrk.run_from_args(args)
    except ValueError as error:
        print(f"dvrk-sf fake-dvrk: {error}")
        return 2
