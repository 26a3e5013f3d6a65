"""`dvrk-sf bench hardware`: command-to-measurement round trip against a fake dVRK on loopback.

A CrtkArm client sends servo_jp goals at a command rate (100 and 500 Hz by default) to a FakeDvrk
running in a subprocess; each goal differs from the last, and the latency is the time from sending it
to the caller seeing the first measured_js that shows it. The fake's streamer runs at its own period
(1 ms by default; sawSocketStreamer's Period of 1-2 ms gives > 100 Hz, docs/sources.md) and, like sawSocketStreamer, applies received commands at its next tick, so every figure
includes a wait of up to one streamer period. Send times get a seeded random offset within one
streamer period so they are not phase-locked to the fake's ticks.

``--receive-cost`` times the client's side alone, in this process and without sockets: each arm's
datagrams of one fake streamer tick (what `FakeDvrk` streams: joint states, poses, jaw, operating state),
handed to `SocketStreamerTransport.handle_datagram` with every check, and the CPU share that the
station's receive path needs for all the arms at each rate.
"""

from __future__ import annotations

import json
import time

import numpy as np

from dvrk_drake import kinematics
from dvrk_drake.hardware.crtk import CrtkArm
from dvrk_drake.hardware.fake_dvrk import FakeDvrk, FakeDvrkConfig, FakeDvrkProcess, kinematics_kind

# A pose away from the joint limits; goals alternate around it by tiny steps (far below PID tolerances).
_START = np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
_STEP = 1e-4
_WARM_UP = 10
_DEFAULT_STREAMER_PERIOD = 0.001


def register(parser) -> None:
    parser.add_argument(
        "--rates", type=float, nargs="+", default=[100.0, 500.0], help="client servo_jp command rates (Hz)"
    )
    parser.add_argument(
        "--streamer-period",
        type=float,
        default=_DEFAULT_STREAMER_PERIOD,
        help="the fake streamer's period (s); it must not exceed a command period",
    )
    parser.add_argument("--samples", type=int, default=300, help="round trips per rate")
    parser.add_argument(
        "--receive",
        choices=["poll", "thread"],
        nargs="+",
        default=["poll", "thread"],
        help="client receive mode: polling in the caller (the station's) or a background thread",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--receive-cost",
        nargs="+",
        metavar="ARM",
        help="instead of round trips: the client's CPU time per datagram and per streamer tick of these arms "
        "(e.g. PSM1 ECM PSM2), and the core share at each of --rates",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def measure(
    rate: float, samples: int, seed: int, receive: str = "poll", streamer_period: float = _DEFAULT_STREAMER_PERIOD
) -> dict:
    """Round-trip latencies (ms) of ``samples`` servo_jp goals sent at ``rate`` Hz."""
    if rate <= 0.0:
        raise ValueError(f"rate must be > 0 Hz, got {rate}")
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    command_period = 1.0 / rate
    if not 0.0 < streamer_period <= command_period:
        raise ValueError(
            f"streamer_period must be in (0, {command_period}] s (one command period at {rate:g} Hz), "
            f"got {streamer_period}"
        )
    arm = CrtkArm.socket_streamer("PSM1", port=0)
    arm.transport.set_background(receive == "thread")
    fake = FakeDvrkProcess(
        "PSM1", arm.transport.port, rate=1.0 / streamer_period, seed=seed, extra_args=["--initial", *_START.tolist()]
    )
    try:
        if not arm.transport.wait_until(lambda: arm.operating_state() is not None, 10.0):
            raise RuntimeError("the fake dVRK did not start streaming within 10 s")
        if not (arm.enable(5.0) and arm.home(10.0)):
            raise RuntimeError(f"the fake dVRK did not enable and home: {arm.operating_state()}")
        rng = np.random.default_rng(seed)
        latencies, late_sends = [], 0
        slot = time.perf_counter()
        for i in range(samples + _WARM_UP):
            goal = _START.copy()
            goal[0] += _STEP * (1 + i % 2)
            slot += command_period
            send_at = slot + rng.uniform(0.0, streamer_period)
            if time.perf_counter() > send_at:
                # The previous round trip overran its slot: restart the schedule from now, still at a random
                # phase, since sending right after an arrival would lock the send to the fake's ticks.
                late_sends += 1
                slot = time.perf_counter()
                send_at = slot + rng.uniform(0.0, streamer_period)
            if receive == "thread":
                time.sleep(max(0.0, send_at - time.perf_counter()))  # the receive thread keeps up meanwhile
            else:
                # Keep receiving while waiting, as a polling client streaming at this rate would.
                arm.transport.wait_until(
                    lambda: time.perf_counter() >= send_at, max(0.0, send_at - time.perf_counter())
                )
                while time.perf_counter() < send_at:  # wait_until's clock and ours differ slightly
                    pass
            sent = time.perf_counter()
            arm.servo_jp(goal)

            def arrived():
                q = arm.measured_jp()
                return q is not None and abs(q[0] - goal[0]) < 1e-9

            if not arm.transport.wait_until(arrived, 1.0):
                raise RuntimeError(f"servo_jp goal {i} never appeared in measured_js")
            if i >= _WARM_UP:
                latencies.append(time.perf_counter() - sent)
        latencies = np.array(latencies) * 1e3
        return {
            "rate_hz": rate,
            "receive": receive,
            "samples": samples,
            "median_ms": float(np.median(latencies)),
            "p99_ms": float(np.percentile(latencies, 99)),
            "max_ms": float(latencies.max()),
            "period_ms": 1e3 * command_period,
            "streamer_period_ms": 1e3 * streamer_period,
            "late_sends": late_sends,
            "client_rejects": arm.transport.counters()["rejected_total"],
        }
    finally:
        summary = fake.stop()
        arm.close()
        if summary.get("tracking_faults"):
            raise RuntimeError(f"the fake reported tracking faults: {summary['fault_reasons']}")


def streamed_ticks(arm: str, ticks: int, period: float = 0.01) -> list[list[bytes]]:
    """The datagrams `FakeDvrk` streams for `arm` (homed and enabled, moving slowly) in each of `ticks` ticks
    `period` apart, captured instead of sent."""
    fake = FakeDvrk(FakeDvrkConfig(arm=arm, client_port=9, rate=1.0 / period))
    fake._socket.close()
    sent = []
    fake._sendto = sent.append
    fake.state, fake.is_homed = "ENABLED", True
    home = np.asarray(kinematics.PSM_HOME if fake.kind == "psm" else kinematics.ECM_HOME, float)
    captured = []
    for tick in range(ticks):
        fake.setpoint = home + 1e-4 * np.sin(0.1 * tick)
        fake._publish(1000.0 + tick * period)
        captured.append(list(sent))
        sent.clear()
    return captured


def receive_cost(arms, rates, ticks: int = 400, rounds: int = 5) -> dict:
    """CPU µs per datagram and per tick for each arm's stream through a fresh client's `handle_datagram`
    (the median of `rounds`), and the core share of the receive path for all of them at each rate (Hz)."""
    if ticks < 10 or rounds < 1:
        raise ValueError(f"ticks must be >= 10 and rounds >= 1, got {ticks} and {rounds}")
    for rate in rates:
        if not 0.0 < rate <= 10_000.0:
            raise ValueError(f"--rates: expected rates in (0, 10000] Hz, got {rate}")
    for arm in arms:
        kinematics_kind(arm)  # before any work: PSMn or ECM
    per_arm = {}
    for arm in arms:
        stream = streamed_ticks(arm, ticks)
        datagrams = [datagram for tick in stream for datagram in tick]
        timings = []
        for _ in range(rounds):
            client = CrtkArm.socket_streamer(arm, port=0)
            try:
                start = time.process_time()
                accepted = sum(client.transport.handle_datagram(datagram, None) for datagram in datagrams)
                timings.append(time.process_time() - start)
            finally:
                client.close()
        seconds = float(np.median(timings))
        per_arm[arm] = {
            "datagrams_per_tick": len(datagrams) / ticks,
            "us_per_datagram": 1e6 * seconds / len(datagrams),
            "us_per_tick": 1e6 * seconds / ticks,
            "accepted_fraction": accepted / len(datagrams),
        }
    tick_seconds = sum(figures["us_per_tick"] for figures in per_arm.values()) * 1e-6
    return {"arms": per_arm, "core_share": {str(rate): tick_seconds * rate for rate in rates}}


def run(args) -> int:
    if args.receive_cost:
        result = receive_cost(args.receive_cost, args.rates)
        for arm, figures in result["arms"].items():
            print(
                f"{arm:>5}: {figures['datagrams_per_tick']:.0f} datagrams per tick, {figures['us_per_datagram']:.1f} "
                f"µs CPU per datagram, {figures['us_per_tick']:.0f} µs per tick "
                f"({figures['accepted_fraction']:.0%} accepted)"
            )
        for rate, share in result["core_share"].items():
            print(
                f"all {len(result['arms'])} arms streaming at {float(rate):.0f} Hz: {share:.1%} of one core to receive"
            )
        if args.json:
            print(json.dumps({"benchmark": "hardware-receive", **result}))
        return 0
    results = []
    for receive in args.receive:
        for rate in args.rates:
            result = measure(rate, args.samples, args.seed, receive, args.streamer_period)
            results.append(result)
            print(
                f"{receive:>6} {rate:7.0f} Hz: median {result['median_ms']:.3f} ms, p99 {result['p99_ms']:.3f} ms, "
                f"max {result['max_ms']:.3f} ms (command period {result['period_ms']:.2f} ms, fake streamer period "
                f"{result['streamer_period_ms']:.2f} ms, {result['samples']} samples, "
                f"{result['late_sends']} late sends)"
            )
    if args.json:
        print(json.dumps({"benchmark": "hardware", "results": results}))
    return 0
