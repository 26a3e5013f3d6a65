"""`dvrk-sf bench policy`: GPI decision latency for K modules × N candidates, and module memory.

Two figures per (K, N), each the median and 99th percentile over repeated decisions (time.perf_counter):
* `gpi`: the reference batched pass alone — ψ of all K modules at N candidates for one state, contracted
  with w, max over modules, argmax over candidates (`sf_policy.gpi.gpi_select`, float32);
* `act`: a whole `SFGPIAgent.act` — observation → Z, candidate sampling in the robot action space, → Z,
  the GPI pass, the clipped robot action (what the policy LeafSystem pays per control tick).
Modules are freshly initialised, Table 3 sizes, PSM reach spec. The float32, mixed and bfloat16 costs do not
depend on the weights; certified's does (it re-scores more candidates where values are near-tied, as
across these modules' flat value landscape).
`act` is timed for each decision precision (`GPIConfig.precision`: float32; mixed = bfloat16 screening
with float32 re-scoring of the 8 best-screened; certified = re-scoring until the float32 argmax is
certain; bfloat16 = screening alone). Over random states (fresh candidates each), for the default
precision: `agree` is the share where it picks the float32 reference's candidate, and `regret` the
reference's score gap between its best candidate and the one picked, as a share of the gap between the
best and the median candidate (0: the same quality; mean / max over the states).
Memory: parameter bytes of 32 resident modules, and the process RSS growth when they are built and run.
The machine's load average is printed with the table: on a shared CPU the figures vary with it.
"""

from __future__ import annotations

import gc
import json
import os
import platform
import time

import numpy as np
import torch

from sf_policy.adl import Representation, builtin_dataset
from sf_policy.agents import SFGPIAgent, SFGPIConfig
from sf_policy.gpi import GPIConfig, GPISelector, gpi_select, resolve_precision, sample_candidates
from sf_policy.networks import ModuleBank, ModuleShape
from sf_policy.task_spec import ILLUSTRATIVE_SPECS
from sf_policy.threads import pin_native_threads

SPEC = ILLUSTRATIVE_SPECS["psm"]

GOALS_MS = {(3, 256): 1.0, (32, 256): 5.0}  # median latency goals of the brief
TIMED_PRECISIONS = ("float32", "mixed", "certified", "bfloat16")
AGREEMENT_STATES = 50


def register(parser):
    parser.add_argument("--modules", default="3,10,32", help="values of K (default 3,10,32)")
    parser.add_argument("--candidates", default="64,256,1024", help="values of N (default 64,256,1024)")
    parser.add_argument("--repeats", type=int, default=200, help="decisions timed per figure (default 200)")
    parser.add_argument("--budget-s", type=float, default=3.0, help="stop repeating a figure after this long")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as the agent)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--precisions",
        default=",".join(TIMED_PRECISIONS),
        help=f"decision precisions timed for act (default {','.join(TIMED_PRECISIONS)})",
    )
    parser.add_argument(
        "--fast",
        action="store_true",
        help="also print the decision's arithmetic bound and the fast settings (fewer candidates, distilled ψ) "
        "with their agreement and regret against float32 (docs/speed-gpi.md)",
    )
    parser.add_argument(
        "--checkpoint",
        default=None,
        help="with --fast: trained modules (sf-modules.pt) to measure on; their student is loaded from beside the "
        "checkpoint, or distilled and saved there",
    )
    parser.add_argument(
        "--transitions",
        default=None,
        help="with --fast --checkpoint: the ADL transitions to distil on (default adl-transitions.npz beside it)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object with all figures as the last line")


def _rss_bytes() -> int:
    with open("/proc/self/statm") as stream:
        return int(stream.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _time(call, repeats: int, budget_s: float) -> dict:
    for _ in range(5):
        call()
    samples = []
    deadline = time.perf_counter() + budget_s
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        samples.append(time.perf_counter() - start)
        if time.perf_counter() > deadline:
            break
    ms = np.array(samples) * 1e3
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "n": len(samples)}


def _ints(text: str, name: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as error:
        raise ValueError(f"--{name}: expected comma-separated integers, got {text!r}") from error
    if not values or min(values) <= 0:
        raise ValueError(f"--{name}: expected positive integers, got {text!r}")
    return values


def _agreement(bank, representation, precision: str, n: int, rng: np.random.Generator) -> dict:
    """Over random (state, candidates) draws: the share where the selector picks the reference's candidate,
    and the regret (reference score gap best − picked, over best − median), mean and max."""
    selector = GPISelector(bank, precision)
    weights = bank.reward_weights.detach()[:, 0].numpy()
    same, regrets = 0, []
    for _ in range(AGREEMENT_STATES):
        state_z = representation.state_to_z(rng.uniform(-0.03, 0.03, size=SPEC.observation_dim))
        candidates_z = representation.action_to_z(sample_candidates(rng, SPEC.low, SPEC.high, n))
        picked = selector.select(state_z, candidates_z, weights).index
        scores = gpi_select(bank, state_z, candidates_z, weights).values.astype(float).max(axis=0)
        same += picked == int(np.argmax(scores))
        spread = scores.max() - np.median(scores)
        regrets.append((scores.max() - scores[picked]) / spread if spread > 0 else 0.0)
    return {
        "agreement": same / AGREEMENT_STATES,
        "regret_mean": float(np.mean(regrets)),
        "regret_max": float(np.max(regrets)),
    }


def run(args) -> int:
    try:
        module_counts, candidate_counts = _ints(args.modules, "modules"), _ints(args.candidates, "candidates")
        precisions = [p.strip() for p in args.precisions.split(",") if p.strip()]
        for precision in precisions:
            if precision not in TIMED_PRECISIONS:
                raise ValueError(f"--precisions: expected names from {TIMED_PRECISIONS}, got {precision!r}")
    except ValueError as error:
        print(f"dvrk-sf bench policy: {error}")
        return 2
    if (args.checkpoint or args.transitions) and not args.fast:
        print("dvrk-sf bench policy: --checkpoint and --transitions go with --fast")
        return 2
    if args.transitions and not args.checkpoint:
        print("dvrk-sf bench policy: --transitions needs --checkpoint")
        return 2
    native_threads = pin_native_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    representation = Representation().fit(builtin_dataset(args.seed, trials_per_activity=3).all_trials(), SPEC)
    figures = {
        "threads": args.threads,
        "native_threads": native_threads,
        "python": platform.python_version(),
        "torch": str(torch.__version__),
        "cpu_count": os.cpu_count(),
        "spec": SPEC.name,
        "default_precision": resolve_precision("auto"),
        "results": [],
    }
    # Memory first, in a process that has not yet allocated and freed other banks.
    observation = np.array([0.02, -0.01, 0.005])
    gc.collect()
    before = _rss_bytes()
    bank = ModuleBank(
        ModuleShape(SPEC.observation_dim, SPEC.action_dim), [f"m{i}" for i in range(32)], seed=args.seed
    ).eval()
    agent = SFGPIAgent(bank, representation, SPEC, SFGPIConfig(threads=args.threads), seed=args.seed)
    for _ in range(10):
        agent.act(observation)
    rss_delta = _rss_bytes() - before
    both = bank.parameter_bytes() + agent.bank.parameter_bytes()  # the agent holds its own copy
    figures["memory_32_modules"] = {
        "parameter_bytes_per_bank": bank.parameter_bytes(),
        "parameter_bytes_bank_and_agent_copy": both,
        "rss_delta_bytes": rss_delta,
        "goal_bytes": 1 << 30,
    }
    print(
        f"32 resident modules: {bank.parameter_bytes() / 1e6:.1f} MB of parameters per bank "
        f"({both / 1e6:.1f} MB with the agent's copy); RSS grew {rss_delta / 1e6:.1f} MB building them and "
        f"running 10 decisions (goal < 1 GB: {'met' if rss_delta < (1 << 30) else 'NOT met'})"
    )
    del bank, agent
    gc.collect()

    default = figures["default_precision"]
    print(
        f"GPI decision latency (ms, median / p99), torch {torch.__version__}, {args.threads} thread(s), "
        f"PSM spec, Table 3 module sizes, default precision {default}; load average {os.getloadavg()[0]:.1f}"
    )
    print(
        f"{'K':>4s} {'N':>6s} {'gpi ref fp32':>17s} "
        + " ".join(f"{'act ' + p:>17s}" for p in precisions)
        + f" {'agree':>6s} {'regret mean/max':>16s}  goal (act {default} median)"
    )
    for k in module_counts:
        bank = ModuleBank(
            ModuleShape(SPEC.observation_dim, SPEC.action_dim), [f"m{i}" for i in range(k)], seed=args.seed
        ).eval()
        weights = bank.reward_weights.detach()[:, 0].numpy()
        state_z = representation.state_to_z(observation)
        for n in candidate_counts:
            candidates_z = representation.action_to_z(sample_candidates(rng, SPEC.low, SPEC.high, n))
            row = {"modules": k, "candidates": n, "goal_median_ms": GOALS_MS.get((k, n))}
            row["gpi"] = _time(lambda: gpi_select(bank, state_z, candidates_z, weights), args.repeats, args.budget_s)
            for precision in precisions:
                config = SFGPIConfig(gpi=GPIConfig(candidates=n, precision=precision), threads=args.threads)
                agent = SFGPIAgent(bank, representation, SPEC, config, seed=args.seed)
                row[f"act_{precision}"] = _time(lambda: agent.act(observation), args.repeats, args.budget_s)
            quality = _agreement(bank, representation, default, n, rng)
            row["agreement_default"] = quality["agreement"]
            row["regret_default"] = {"mean": quality["regret_mean"], "max": quality["regret_max"]}
            goal = row["goal_median_ms"]
            cells = " ".join(
                f"{row[key]['median_ms']:8.3f}/{row[key]['p99_ms']:<8.3f}"
                for key in ["gpi"] + [f"act_{p}" for p in precisions]
            )
            timed_default = row.get(f"act_{default}")
            verdict = (
                ""
                if goal is None or timed_default is None
                else f"< {goal:g}: {'met' if timed_default['median_ms'] < goal else 'NOT met'}"
            )
            regret = f"{quality['regret_mean']:.4f}/{quality['regret_max']:.4f}"
            print(f"{k:4d} {n:6d} {cells} {row['agreement_default']:6.2f} {regret:>16s}  {verdict}")
            figures["results"].append(row)
    if args.fast:
        from diagrams.benchmarks.policy_fast import run_fast

        bank = ModuleBank(
            ModuleShape(SPEC.observation_dim, SPEC.action_dim), [f"m{i}" for i in range(3)], seed=args.seed
        ).eval()
        try:
            figures["fast"] = run_fast(
                args, bank, representation, SPEC, lambda call: _time(call, args.repeats, args.budget_s)
            )
        except ValueError as error:  # a missing or mismatched checkpoint, transitions or student file
            print(f"dvrk-sf bench policy: {error}")
            return 2
    if args.json:
        print(json.dumps(figures))
    return 0
