"""`dvrk-sf bench hardware`: command-to-measurement round trip against a fake dVRK on loopback.

A CrtkArm client streams servo_jp goals to a FakeDvrk running in a subprocess; each goal differs
from the last, and the latency is the time from sending it to receiving the first measured_js that
shows it. The fake applies a servo goal at its next tick, so the figure includes up to one period.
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


def register(parser) -> None:
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0], help="fake dVRK rates (Hz)")
    parser.add_argument("--samples", type=int, default=300, help="round trips per rate")
    parser.add_argument("--receive", choices=["poll", "thread"], nargs="+", default=["poll", "thread"],
                        help="client receive mode: polling in the caller (the station's) or a background thread")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print a JSON summary as the last line")


def measure(rate: float, samples: int, seed: int, receive: str = "poll") -> dict:
    arm = CrtkArm.socket_streamer("PSM1", port=0)
    arm.transport.set_background(receive == "thread")
    fake = FakeDvrkProcess("PSM1", arm.transport.port, rate=rate, seed=seed,
                           extra_args=["--initial", *_START.tolist()])
    try:
        if not arm.transport.wait_until(lambda: arm.operating_state()[0] is not None, 10.0):
            raise RuntimeError("the fake dVRK did not start streaming within 10 s")
        if not (arm.enable(5.0) and arm.home(10.0)):
            raise RuntimeError(f"the fake dVRK did not enable and home: {arm.operating_state()[0]}")
        rng = np.random.default_rng(seed)
        latencies = []
        for i in range(samples + 10):
            goal = _START.copy()
            goal[0] += _STEP * (1 + i % 2)
            time.sleep(rng.uniform(0.0, 1.0 / rate))  # decorrelate sends from the fake's ticks
            sent = time.perf_counter()
            arm.servo_jp(goal)

            def arrived():
                q, _ = arm.measured_jp()
                return q is not None and abs(q[0] - goal[0]) < 1e-9

            if not arm.transport.wait_until(arrived, 1.0):
                raise RuntimeError(f"servo_jp goal {i} never appeared in measured_js")
            if i >= 10:  # warm-up
                latencies.append(time.perf_counter() - sent)
        latencies = np.array(latencies) * 1e3
        return {"rate_hz": rate, "receive": receive, "samples": samples, "median_ms": float(np.median(latencies)),
                "p99_ms": float(np.percentile(latencies, 99)), "max_ms": float(latencies.max()),
                "period_ms": 1e3 / rate, "client_rejects": arm.transport.counters()["rejected_total"]}
    finally:
        summary = fake.stop()
        arm.close()
        if summary.get("tracking_faults"):
            raise RuntimeError(f"the fake reported tracking faults: {summary['fault_reasons']}")


def run(args) -> int:
    results = []
    for receive in args.receive:
        for rate in args.rates:
            result = measure(rate, args.samples, args.seed, receive)
            results.append(result)
            print(f"{receive:>6} {rate:7.0f} Hz: median {result['median_ms']:.3f} ms, p99 {result['p99_ms']:.3f} ms, "
                  f"max {result['max_ms']:.3f} ms (period {result['period_ms']:.2f} ms, {result['samples']} samples)")
    if args.json:
        print(json.dumps({"benchmark": "hardware", "results": results}))
    return 0
