"""`dvrk-sf bench kinematics`: FK/IK cost per single call and per batch, PSM and ECM.

Times with time.perf_counter: each figure is the median over `--repeats` timings of one call (single
configuration) or of one batched call (`--batch` configurations); a single call is timed over
`--inner` back-to-back calls to rise above the clock resolution. Configurations are random in-limit
joints (insertion above the dVRK floors) from `--seed`.
"""

from __future__ import annotations

import json
import platform
import statistics
import time

import numpy as np

from dvrk_drake import kinematics as kin


def register(parser):
    parser.add_argument("--batch", type=int, default=10_000, help="configurations per batched call (default 10000)")
    parser.add_argument("--repeats", type=int, default=21, help="timings per figure; the median is printed")
    parser.add_argument("--inner", type=int, default=200, help="single calls per single-call timing")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random configurations")
    parser.add_argument("--json", action="store_true", help="print one JSON object with all figures as the last line")


def _median_seconds(function, repeats: int, inner: int = 1) -> float:
    function()  # warm up caches and lazy imports
    timings = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            function()
        timings.append((time.perf_counter() - start) / inner)
    return statistics.median(timings)


def _sample(rng, limits, insertion_min, count):
    lower, upper = (np.array(v, dtype=float) for v in limits)
    lower[2] = max(lower[2], insertion_min)
    return rng.uniform(lower, upper, (count, len(lower)))


def run(args) -> int:
    for name in ("batch", "repeats", "inner"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")
    rng = np.random.default_rng(args.seed)
    arms = {
        "psm": (
            kin.psm_forward,
            kin.psm_inverse,
            kin.psm_jacobian,
            _sample(rng, kin.PSM_LIMITS, kin.PSM_INSERTION_MIN, args.batch),
        ),
        "ecm": (
            kin.ecm_forward,
            kin.ecm_inverse,
            kin.ecm_jacobian,
            _sample(rng, kin.ECM_LIMITS, kin.ECM_INSERTION_MIN, args.batch),
        ),
    }
    results = {
        "batch": args.batch,
        "repeats": args.repeats,
        "seed": args.seed,
        "machine": platform.processor() or platform.machine(),
        "numpy": np.__version__,
    }
    print(f"kinematics benchmark: median of {args.repeats} timings, batch {args.batch}, seed {args.seed}")
    print(f"{'arm':4} {'function':9} {'single call (us)':>17} {'batch (ms)':>11} {'per config (us)':>16}")
    for arm, (forward, inverse, jacobian, q) in arms.items():
        X = forward(q)
        error = float(np.abs(inverse(X, q) - q).max())
        calls = {
            "forward": (lambda: forward(q[0]), lambda: forward(q)),
            "inverse": (lambda: inverse(X[0], q[0]), lambda: inverse(X, q)),
            "jacobian": (lambda: jacobian(q[0]), lambda: jacobian(q)),
        }
        results[arm] = {"round_trip_max_error": error}
        for function, (single, batch) in calls.items():
            single_s = _median_seconds(single, args.repeats, args.inner)
            batch_s = _median_seconds(batch, args.repeats)
            results[arm][function] = {
                "single_us": single_s * 1e6,
                "batch_ms": batch_s * 1e3,
                "per_config_us": batch_s / args.batch * 1e6,
            }
            print(
                f"{arm:4} {function:9} {single_s * 1e6:17.1f} {batch_s * 1e3:11.3f} {batch_s / args.batch * 1e6:16.3f}"
            )
        print(f"{arm:4} IK(FK(q)) max joint error over the batch: {error:.2e}")
    if args.json:
        print(json.dumps(results))
    return 0
