"""`dvrk-sf bench hardware`: command-to-measurement round trip against a fake dVRK on loopback.

A CrtkArm client sends servo_jp goals at a command rate (100 and 500 Hz by default) to a FakeDvrk
running in a subprocess; each goal differs from the last, and the latency is the time from sending it
to the caller seeing the first measured_js that shows it. The fake's streamer runs at its own period
(1 ms by default; sawSocketStreamer's Period of 1-2 ms gives > 100 Hz, docs/sources.md) and, like sawSocketStreamer, applies received commands at its next tick, so every figure
includes a wait of up to one streamer period. Send times get a seeded random offset within one
streamer period so they are not phase-locked to the fake's ticks.
"""

from __future__ import annotations

import json
import time

import numpy as np

from dvrk_drake.hardware.crtk import CrtkArm
from dvrk_drake.hardware.fake_dvrk import FakeDvrkProcess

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


def run(args) -> int:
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
