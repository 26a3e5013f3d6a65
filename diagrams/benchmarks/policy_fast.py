"""`dvrk-sf bench policy --fast`: the GPI decision's arithmetic bound and the fast settings (docs/speed-gpi.md).

Three parts, each printed:
* arithmetic: the multiply-adds of one decision over the full ψ (first layer split into a state part once per
  decision and an action part per candidate, last layer folded into w: as `PsiValuePass` runs it), the measured
  single-thread float32 GEMM rate of this machine (torch/MKL: 128x256x256 and 1024x1024x1024, best of a few),
  the bound = FLOP / that rate, and the rate the float32 decision pass itself achieved;
* the student: a distilled ψ (`sf_policy.distill`, default `DistillConfig`), with `--checkpoint` the one beside
  that checkpoint (loaded, or distilled on its ADL transitions `--transitions`, default `adl-transitions.npz`
  beside it, and saved there), else distilled in process from a fresh Table 3 bank on random states;
* settings: `SFGPIAgent.act` median / p99 for each `FAST_SETTINGS` entry (precision, N), and its quality against
  the float32 full-ψ decision over the same 256 candidates: `agree` = the share of decisions where it picks the
  reference's argmax, `regret` = (best − picked) / (best − median) of the reference's scores, mean and max. Fewer
  candidates pick the reference's best among the first N of the 256 (zero, then uniform draws). Decisions: states
  from the checkpoint's ADL transitions (else random states), w = each pretrained reward family's weights (else
  the bank's and 3 random w).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

# (precision, N): the shipped float32 reference, fewer candidates, the distilled ψ alone (the fast setting of
# docs/speed-gpi.md), and the distilled ψ screening with the full ψ re-scoring the 8 best.
FAST_SETTINGS = (
    ("float32", 256),
    ("float32", 64),
    ("float32", 16),
    ("student", 256),
    ("student", 64),
    ("distilled", 256),
)
FAST_GOAL_MS = 0.5
QUALITY_STATES = 100
REFERENCE_N = 256


def psi_multiply_adds(shape, hidden=None) -> int:
    """Per module and candidate (first layer's action part, the hidden layers, the folded last layer)."""
    sizes = [shape.action_dim, *(hidden or shape.psi_hidden)]
    return sum(a * b for a, b in zip(sizes[:-1], sizes[1:])) + sizes[-1]


def gemm_rate() -> dict:
    """Single-thread float32 GEMM rate through torch (MKL here): best of 50 (small) and 5 (large) products."""
    rates = {}
    for name, (m, k, n), repeats in (("128x256x256", (128, 256, 256), 50), ("1024^3", (1024, 1024, 1024), 5)):
        a, b = torch.randn(m, k), torch.randn(k, n)
        out = torch.empty(m, n)
        torch.mm(a, b, out=out)
        best = min(_seconds(lambda: torch.mm(a, b, out=out)) for _ in range(repeats))
        rates[name] = {"ms": best * 1e3, "gflops": 2 * m * k * n / best / 1e9}
    return rates


def _seconds(call) -> float:
    start = time.perf_counter()
    call()
    return time.perf_counter() - start


def _student_for(args, rng, default_bank, default_representation, spec):
    """(bank, representation, spec, student, where, states for decisions, weight sets)."""
    from sf_policy.distill import DistillConfig, distill, distill_for_checkpoint, uniform_actions_in_z

    if args.checkpoint:
        from sf_policy.adl import Transitions
        from sf_policy.checkpoint import load_checkpoint

        checkpoint = load_checkpoint(args.checkpoint)
        transitions = args.transitions or str(Path(args.checkpoint).parent / "adl-transitions.npz")
        started = time.perf_counter()
        student, path, created = distill_for_checkpoint(args.checkpoint, transitions)
        where = f"{path} ({'distilled' if created else 'loaded'} in {time.perf_counter() - started:.1f} s)"
        bank = checkpoint.bank()
        data = Transitions.load(transitions)
        states = data.state[rng.choice(len(data.state), size=QUALITY_STATES, replace=False)]
        weights = [bank.reward_weights.detach()[:, j].numpy() for j in range(len(bank.shape.rewards))]
        return bank, checkpoint.make_representation(), checkpoint.make_task_spec(), student, where, states, weights
    bank, representation = default_bank, default_representation
    observations = rng.uniform(-0.03, 0.03, size=(4000, spec.observation_dim))
    states_z = np.asarray(representation.state_to_z(observations), dtype=np.float32).reshape(4000, -1)
    draw = uniform_actions_in_z(representation, spec)
    started = time.perf_counter()
    student, _ = distill(bank, states_z, draw(rng, 4000), draw, DistillConfig())
    where = f"distilled in process from a fresh bank on random states ({time.perf_counter() - started:.1f} s)"
    states = np.asarray(
        representation.state_to_z(rng.uniform(-0.03, 0.03, size=(QUALITY_STATES, spec.observation_dim))),
        dtype=np.float32,
    ).reshape(QUALITY_STATES, -1)
    first = bank.reward_weights.detach()[:, 0].numpy()
    weights = [first] + [rng.normal(size=first.shape).astype(np.float32) for _ in range(3)]
    return bank, representation, spec, student, where, states, weights


def run_fast(args, bank, representation, spec, time_call) -> dict:
    """Print and return the three parts (see the module docstring). `time_call(call)` → {median_ms, p99_ms, n}."""
    from sf_policy.agents import SFGPIAgent, SFGPIConfig
    from sf_policy.gpi import GPIConfig, GPISelector, gpi_select, sample_candidates

    rng = np.random.default_rng(args.seed + 1)
    bank, representation, spec, student, where, states, weight_sets = _student_for(
        args, rng, bank, representation, spec
    )
    k = bank.count
    figures = {"modules": k, "student_source": where, "student_hidden": list(student.shape.psi_hidden)}

    # Arithmetic: the full ψ at N = 256 against this machine's GEMM rate.
    macs = psi_multiply_adds(bank.shape)
    flops = 2 * k * REFERENCE_N * macs
    rates = gemm_rate()
    peak = max(r["gflops"] for r in rates.values())
    selector = GPISelector(bank, "float32")
    state = states[0]
    candidates = np.asarray(
        representation.action_to_z(sample_candidates(rng, spec.low, spec.high, REFERENCE_N)), dtype=np.float32
    )
    pass_time = time_call(lambda: selector.select(state, candidates, weight_sets[0]))
    achieved = flops / (pass_time["median_ms"] * 1e-3) / 1e9
    figures["arithmetic"] = {
        "multiply_adds_per_candidate_and_module": macs,
        "flop_per_decision": flops,
        "gemm": rates,
        "bound_ms": flops / (peak * 1e9) * 1e3,
        "float32_pass": pass_time,
        "float32_pass_gflops": achieved,
        "student_multiply_adds_per_candidate_and_module": student.multiply_adds_per_candidate(),
    }
    print(
        f"arithmetic, K={k} N={REFERENCE_N}, full ψ {list(bank.shape.psi_hidden)}: {macs:,} multiply-adds per candidate "
        f"and module, {flops / 1e6:.0f} MFLOP per decision; float32 GEMM on one thread "
        + ", ".join(f"{name} {r['gflops']:.1f} GFLOP/s" for name, r in rates.items())
        + f" -> bound {figures['arithmetic']['bound_ms']:.2f} ms; the float32 pass took "
        f"{pass_time['median_ms']:.2f} ms median ({achieved:.1f} GFLOP/s, {achieved / peak:.0%} of the GEMM rate)"
    )
    report = getattr(student, "report", {}) or {}
    print(
        f"student ψ {list(student.shape.psi_hidden)} ({student.multiply_adds_per_candidate():,} multiply-adds per "
        f"candidate and module, {macs / student.multiply_adds_per_candidate():.0f}x fewer): {where}; "
        f"held-out ψ R² {report.get('psi_r2')}, distillation's own agreement {report.get('agreement')}"
    )

    # Quality against the float32 full-ψ decision over the same 256 candidates.
    quality = {setting: {"same": 0, "regrets": []} for setting in FAST_SETTINGS}
    selectors = {
        setting: GPISelector(bank, setting[0], 8, student)
        for setting in FAST_SETTINGS
        if setting[0] in ("student", "distilled")
    }
    for state in states:
        candidates = np.asarray(
            representation.action_to_z(sample_candidates(rng, spec.low, spec.high, REFERENCE_N)), dtype=np.float32
        )
        for weights in weight_sets:
            scores = gpi_select(bank, state, candidates, weights).values.astype(float).max(axis=0)
            best, spread = scores.max(), scores.max() - np.median(scores)
            for setting in FAST_SETTINGS:
                precision, n = setting
                if precision == "float32":
                    picked = int(np.argmax(scores[:n]))
                else:
                    picked = selectors[setting].select(state, candidates[:n], weights).index
                quality[setting]["same"] += picked == int(np.argmax(scores))
                quality[setting]["regrets"].append((best - scores[picked]) / spread if spread > 0 else 0.0)
    decisions = len(states) * len(weight_sets)

    observation = np.asarray(spec.offset, dtype=float) + 0.005
    print(
        f"fast settings, K={k}: act median/p99 (ms) over {decisions} decisions' quality against float32 full ψ at "
        f"N={REFERENCE_N} ({len(states)} states x {len(weight_sets)} w)"
    )
    print(
        f"{'setting':>22s} {'act median/p99':>18s} {'agree':>6s} {'regret mean/max':>16s}  goal (<= {FAST_GOAL_MS} ms)"
    )
    figures["settings"] = []
    for setting in FAST_SETTINGS:
        precision, n = setting
        config = SFGPIConfig(gpi=GPIConfig(candidates=n, precision=precision), threads=args.threads)
        agent = SFGPIAgent(bank, representation, spec, config, seed=args.seed, student=student)
        timing = time_call(lambda: agent.act(observation))
        regrets = np.array(quality[setting]["regrets"])
        row = {
            "precision": precision,
            "candidates": n,
            "act": timing,
            "agreement": quality[setting]["same"] / decisions,
            "regret": {"mean": float(regrets.mean()), "max": float(regrets.max())},
        }
        figures["settings"].append(row)
        verdict = "met" if timing["median_ms"] <= FAST_GOAL_MS else "NOT met"
        print(
            f"{precision + ' N=' + str(n):>22s} {timing['median_ms']:8.3f}/{timing['p99_ms']:<8.3f} "
            f"{row['agreement']:6.2f} {row['regret']['mean']:7.4f}/{row['regret']['max']:<8.4f}  {verdict}"
        )
    return figures
