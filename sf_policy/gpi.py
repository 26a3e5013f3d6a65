"""Generalized policy improvement with sampled actions (eq. 10).

π(s) = argmax_{a ∈ candidates} max_k ψ_k(s, a)ᵀ w_k.

Candidates are drawn in the *robot* action space (uniform over the TaskSpec bound, plus Gaussian
samples around the previous action, plus the previous action itself and zero), then mapped into Z
with the representation's `action_to_z`. So the chosen action is always one of the candidates and
is within the bound by construction; g (`z_to_action`) is not needed at decision time.

All K modules score all N candidates in one batched pass (`ModuleBank.psi_candidates`, the reference
evaluation used by `gpi_select`). `GPISelector` makes the same decision fast at control rate: the
value pass of `networks.PsiValuePass` (preallocated, no autograd) screens all candidates, in bfloat16
on CPUs with AMX/AVX512-BF16, and the best-screened candidates are then scored again in float32 (equal
to the reference up to rounding order): a fixed few ('mixed', the default there), or as many as it takes
to make the float32 decision itself ('certified').
Activations (Section 7.1): a_k = |Q_k(s, a*)| / Σ_j |Q_j(s, a*)| at the chosen action a* (own reading; the paper gives no formula).

Composition rules: 'max' is eq. 10 (max over modules); 'attention' scores each candidate by
Σ_k α_k Q_k(s, a) with the learned attention weights α (see `adaptation.ModuleAttention`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

COMPOSITIONS = ("max", "attention")
# 'float32': exact float32 evaluation; 'certified': bfloat16 screening + float32 re-scoring of every
# candidate that could be best (the float32 decision); 'mixed': bfloat16 screening + float32 re-scoring of
# the `rescore` best-screened candidates (the float32 best of those: its value is within the screening
# error, ≈0.4 % of |Q|, of the float32 best); 'bfloat16': screening values alone (no re-scoring);
# 'auto': 'mixed' where the CPU has bfloat16 matrix units, else 'float32'.
# With a distilled ψ (`sf_policy.distill`, a small student MLP per module): 'student' = the student's values
# alone (the fast setting of docs/speed-gpi.md); 'distilled' = the student screens all candidates and the full
# ψ re-scores the `rescore` best-screened in float32 (as 'mixed', with the student as the screen).
PRECISIONS = ("auto", "float32", "certified", "mixed", "bfloat16", "distilled", "student")
STUDENT_PRECISIONS = ("distilled", "student")  # these need a student (`GPISelector(..., student=)`)


@dataclass(frozen=True)
class GPIConfig:
    candidates: int = 256  # N
    local_fraction: float = 0.25  # share of candidates drawn around the previous action
    local_std: float = 0.2  # std of those samples, as a fraction of the half-range of the bound
    composition: str = "max"
    # Decision arithmetic (see PRECISIONS); training and regression stay float32.
    precision: str = "auto"
    rescore: int = 8  # candidates re-scored in float32: 'mixed' exactly these, 'certified' at least these

    def __post_init__(self):
        if self.precision not in PRECISIONS:
            raise ValueError(f"GPIConfig.precision: expected one of {PRECISIONS}, got {self.precision!r}")
        if not (isinstance(self.rescore, int) and self.rescore >= 1):
            raise ValueError(f"GPIConfig.rescore: expected a positive integer, got {self.rescore!r}")
        if self.candidates < 2:
            raise ValueError(f"GPIConfig.candidates: expected at least 2, got {self.candidates}")
        if not 0 <= self.local_fraction <= 1:
            raise ValueError(f"GPIConfig.local_fraction: expected a value in [0, 1], got {self.local_fraction}")
        if not self.local_std > 0:
            raise ValueError(f"GPIConfig.local_std: expected a positive number, got {self.local_std}")
        if self.composition not in COMPOSITIONS:
            raise ValueError(f"GPIConfig.composition: expected one of {COMPOSITIONS}, got {self.composition!r}")


@dataclass
class GPIDecision:
    index: int  # chosen candidate
    module: int  # module whose value was the max at the chosen candidate
    values: np.ndarray  # (K, N) module values Q_k(s, a_n)
    activations: np.ndarray  # (K,) normalised |Q_k| at the chosen candidate


def sample_candidates(
    rng: np.random.Generator, low, high, count: int, previous=None, local_fraction: float = 0.25, local_std: float = 0.2
) -> np.ndarray:
    """(count, da) robot actions within [low, high]: zero, the previous action, local and uniform samples."""
    low = np.asarray(low, dtype=float)
    high = np.asarray(high, dtype=float)
    if low.shape != high.shape or (high < low).any():
        raise ValueError(f"low/high: expected equal shapes with high >= low, got {low} and {high}")
    out = np.empty((count, low.size))
    fixed = min(count, 1 if previous is None else 2)
    out[0] = np.minimum(np.maximum(0.0, low), high)  # zero, clipped into the bound
    local = 0
    if previous is not None:
        previous = np.minimum(np.maximum(np.asarray(previous, dtype=float).reshape(low.shape), low), high)
        if fixed > 1:
            out[1] = previous
        local = int(round(local_fraction * count))
    uniform = max(count - fixed - local, 0)
    local = count - fixed - uniform
    # In place, in the same order of draws as ever (normal, then uniform): the same samples for a seed.
    if local > 0:
        part = out[fixed : fixed + local]
        part[:] = rng.normal(size=(local, low.size))
        part *= local_std * 0.5 * (high - low)
        part += previous
        np.minimum(np.maximum(part, low, out=part), high, out=part)
    if uniform > 0:
        # = rng.uniform(low, high, size=(uniform, da)) bit for bit (numpy computes low + (high - low) * u from the
        # same doubles, in the same order), without its broadcasting path: 8 µs instead of 58 µs here.
        part = out[fixed + local :]
        rng.random(out=part)
        part *= high - low
        part += low
    return out


def module_values(bank, states: torch.Tensor, candidates: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Q_k(s_b, a_bn) = ψ_k(s_b, a_bn)ᵀ w_k for every module: (K, B, N). weights (K, d)."""
    dtype = bank.reward_weights.dtype  # the bank's precision (float32, or a bfloat16 decision copy)
    psi = bank.psi_candidates(states.to(dtype), candidates.to(dtype)).float()
    return torch.einsum("kbnd,kd->kbn", psi, weights.float())


def compose(values: torch.Tensor, composition: str = "max", attention=None) -> torch.Tensor:
    """Scores (B, N) from module values (K, B, N)."""
    if composition == "max":
        return values.max(dim=0).values
    if composition == "attention":
        if attention is None:
            raise ValueError("compose: composition 'attention' needs attention weights")
        alpha = torch.as_tensor(attention, dtype=values.dtype).reshape(-1, 1, 1)
        return (alpha * values).sum(dim=0)
    raise ValueError(f"composition: expected one of {COMPOSITIONS}, got {composition!r}")


def activations_at(values_at_choice: np.ndarray) -> np.ndarray:
    """a_k = |Q_k| / Σ_j |Q_j| (uniform when every Q_k is 0)."""
    magnitude = np.abs(np.asarray(values_at_choice, dtype=float))
    total = magnitude.sum()
    return magnitude / total if total > 0 else np.full(magnitude.shape, 1.0 / magnitude.size)


@torch.inference_mode()
def gpi_select(bank, state_z, candidates_z, weights, composition: str = "max", attention=None) -> GPIDecision:
    """Eq. 10 for one state: state_z (ds,), candidates_z (N, da), weights (K, d)."""
    state = torch.as_tensor(np.asarray(state_z, dtype=np.float32)).reshape(1, -1)
    candidates = torch.as_tensor(np.asarray(candidates_z, dtype=np.float32))
    w = torch.as_tensor(np.asarray(weights, dtype=np.float32))
    if w.shape != (bank.count, bank.shape.feature_dim):
        raise ValueError(f"weights: expected shape ({bank.count}, {bank.shape.feature_dim}), got {tuple(w.shape)}")
    values = module_values(bank, state, candidates, w)  # (K, 1, N)
    scores = compose(values, composition, attention)[0]
    index = int(torch.argmax(scores))
    at_choice = values[:, 0, index].numpy().astype(float)
    return GPIDecision(
        index=index,
        module=int(np.argmax(at_choice)),
        values=values[:, 0, :].numpy().copy(),
        activations=activations_at(at_choice),
    )


@torch.inference_mode()
def gpi_actions(
    bank,
    states_z: torch.Tensor,
    candidates_z: torch.Tensor,
    weights: torch.Tensor,
    composition: str = "max",
    attention=None,
) -> torch.Tensor:
    """Batched eq. 10: states (B, ds), candidates (B, N, da) → chosen candidates (B, da)."""
    scores = compose(module_values(bank, states_z, candidates_z, weights), composition, attention)
    index = torch.argmax(scores, dim=1)
    if candidates_z.dim() == 2:
        return candidates_z[index]
    return candidates_z[torch.arange(candidates_z.shape[0]), index]


def bfloat16_matmul_supported() -> bool:
    """Whether this CPU has bfloat16 matrix units (AMX-BF16 or AVX512-BF16) that make 'mixed' fast."""
    capabilities = torch.cpu.get_capabilities()
    return bool(capabilities.get("amx_bf16") or capabilities.get("avx512_bf16"))


def resolve_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"precision: expected one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "mixed" if bfloat16_matmul_supported() else "float32"
    return precision


class GPISelector:
    """Eq. 10 for one state per call, fast; the same decision as `gpi_select(bank, ...)`.

    precision 'float32': `PsiValuePass` in float32 (the reference up to float rounding order).
    'mixed': the pass in bfloat16 screens all N candidates; the `rescore` best-screened ones are scored
    again in float32 and the choice is the float32 best of them. A better candidate can only have been
    left out if its screened score erred by more than the gap, so the chosen value is within twice the
    screening error (≈0.4 % of |Q|) of the float32 best (`dvrk-sf bench policy` prints the agreement and
    this regret).
    'certified': as 'mixed', but the re-scored set grows until the choice is the float32 argmax:
      * at least `rescore` candidates, more when recent screening errors say more could be the best
        (sets are rounded up to powers of two so that buffers are reused);
      * afterwards the screening error is measured on them: e = the largest deviation of
        (float32 − screened score) from its median (a common offset cannot change the ranking), and
        every other candidate whose screened score is within 2e of the best float32 score (after the
        offset) is scored in float32 too. So the float32 argmax is among the re-scored candidates
        unless a screening error exceeds twice the largest one measured;
      * with 'max' composition only the modules that can be the max at those candidates are re-scored:
        a module is skipped where its screened value is below the screened max by more than 4× the
        largest value error of recent decisions (all modules at the first decision, and again whenever
        a measured error exceeds twice that estimate).
    With 'mixed' and 'certified' the chosen candidate and its module come from float32 values; `values`
    holds float32 values where re-scored and screened values elsewhere (so activations of skipped
    modules are screened, ≈0.4 %).
    The screening pass is given the last decision's values as offsets, so that it rounds Q − offset.
    'bfloat16': screened values alone (no float32 re-scoring; ≈0.4 % relative value error).
    'student' and 'distilled' need `student`, a `sf_policy.distill.PsiStudent` of this bank: 'student' takes the
    student's values Q̂ alone (no full-ψ evaluation at all: the fast setting); 'distilled' screens with them and
    re-scores the `rescore` best in float32 with the full ψ (as 'mixed'); `values` then holds float32 values where
    re-scored and the student's elsewhere. The student is not refreshed: ψ fine-tuning leaves it stale.
    Call `refresh()` after the bank's ψ weights change (e.g. fine-tuning). Not thread-safe (buffers).
    """

    def __init__(self, bank, precision: str = "auto", rescore: int = 8, student=None):
        if not (isinstance(rescore, int) and rescore >= 1):
            raise ValueError(f"rescore: expected a positive integer, got {rescore!r}")
        from sf_policy.networks import PsiValuePass

        self.bank = bank
        self.precision = resolve_precision(precision)
        self.rescore = rescore
        self.exact_pass = PsiValuePass(bank, torch.float32)
        self.student_pass = None
        if self.precision in STUDENT_PRECISIONS:
            from sf_policy.distill import StudentValuePass, psi_fingerprint

            if student is None:
                raise ValueError(f"precision {self.precision!r}: needs a distilled ψ (student), none given")
            if (
                list(student.names) != list(bank.names)
                or student.shape.state_dim != bank.shape.state_dim
                or student.shape.action_dim != bank.shape.action_dim
            ):
                raise ValueError(
                    f"student: modules {list(student.names)} of dims ({student.shape.state_dim}, "
                    f"{student.shape.action_dim}) do not match the bank's {list(bank.names)} "
                    f"({bank.shape.state_dim}, {bank.shape.action_dim})"
                )
            if getattr(student, "teacher_psi_sha256", None) != psi_fingerprint(bank):
                raise ValueError(
                    "student: field 'teacher_psi_sha256' does not match this bank's ψ weights (distilled from other "
                    "or since changed modules; distil it again)"
                )
            self.student_pass = StudentValuePass(student)
            self.value_pass = self.exact_pass
        else:
            self.value_pass = self.exact_pass if self.precision == "float32" else PsiValuePass(bank, torch.bfloat16)
        self.rescored_last = 0  # candidates scored in float32 by the latest decision
        self.modules_last = 0  # modules scored in float32 by the latest decision (largest set)
        self._score_error = float("inf")  # largest screening errors measured in the previous decision
        self._value_error = float("inf")
        self._offsets = None  # (K,) float32, the last decision's values: the screening pass rounds Q − offset

    def refresh(self) -> None:
        self.exact_pass.refresh()
        if self.value_pass is not self.exact_pass:
            self.value_pass.refresh()
        self._score_error = self._value_error = float("inf")
        self._offsets = None

    @torch.inference_mode()
    def select(self, state_z, candidates_z, weights, composition: str = "max", attention=None) -> GPIDecision:
        """state_z (ds,), candidates_z (N, da), weights (K, d); as `gpi_select`."""
        bank = self.bank
        state = np.asarray(state_z, dtype=np.float32).reshape(-1)
        candidates = np.ascontiguousarray(candidates_z, dtype=np.float32)
        w = np.asarray(weights, dtype=np.float32)  # its shape is checked by `fold`
        if candidates.ndim != 2 or candidates.shape[0] < 1:
            raise ValueError(f"candidates_z: expected (N, {bank.shape.action_dim}) with N >= 1, got {candidates.shape}")
        if composition not in COMPOSITIONS:
            raise ValueError(f"composition: expected one of {COMPOSITIONS}, got {composition!r}")
        if composition == "attention" and attention is None:
            raise ValueError("compose: composition 'attention' needs attention weights")
        if self.student_pass is not None:
            return self._select_with_student(state, candidates, w, composition, attention)
        # Shared by both passes: W_s s + b (float32) and the last layer folded into w.
        inputs = (
            self.exact_pass.state_part(torch.from_numpy(state)),
            torch.from_numpy(candidates),
        ) + self.exact_pass.fold(w)
        offsets = self._offsets if self.value_pass is not self.exact_pass else None
        values = self.value_pass.values(*inputs, offsets=offsets)  # (K, N), a fresh array
        alpha = None if composition == "max" else np.asarray(attention, dtype=np.float32).reshape(-1, 1)
        scores = _compose_numpy(values, alpha)
        if self.precision == "certified":
            index = self._rescore(inputs, values, scores, alpha)
        elif self.precision == "mixed":
            index = self._rescore_best(inputs, values, scores, alpha)
        else:
            index = int(np.argmax(scores))
        at_choice = values[:, index].astype(float)
        if np.isfinite(at_choice).all():
            self._offsets = values[:, index].copy()
        return GPIDecision(
            index=index, module=int(np.argmax(at_choice)), values=values, activations=activations_at(at_choice)
        )

    def _select_with_student(self, state, candidates, w, composition, attention) -> GPIDecision:
        """'student' / 'distilled' (see the class docstring)."""
        candidate_tensor = torch.from_numpy(candidates)
        values = self.student_pass.values(state, candidate_tensor, w)  # (K, N), a fresh array
        alpha = None if composition == "max" else np.asarray(attention, dtype=np.float32).reshape(-1, 1)
        scores = _compose_numpy(values, alpha)
        if self.precision == "distilled":
            inputs = (self.exact_pass.state_part(torch.from_numpy(state)), candidate_tensor) + self.exact_pass.fold(w)
            index = self._rescore_best(inputs, values, scores, alpha)
        else:
            self.rescored_last = self.modules_last = 0
            index = int(np.argmax(scores))
        at_choice = values[:, index].astype(float)
        return GPIDecision(
            index=index, module=int(np.argmax(at_choice)), values=values, activations=activations_at(at_choice)
        )

    # Small arrays: the bookkeeping runs in numpy (≈1 µs per operation against ≈5 µs in torch).
    def _exact_scores(self, inputs, values, scores, columns, alpha):
        """float32 scores at `columns`; writes the float32 values into `values`; returns (scores, value error)."""
        state_part, candidates, folded, constant = inputs
        screened = values[:, columns]
        modules = None
        if alpha is None and self._value_error < np.inf:
            gap = (screened - scores[columns]).max(axis=1)  # ≤ 0; 0 where a module is the screened max
            keep = np.flatnonzero(gap >= -4.0 * self._value_error)
            if 2 * keep.size <= values.shape[0]:  # module by module pays only for few modules
                modules = keep
        picked = torch.from_numpy(candidates.numpy()[columns])  # numpy gather: cheaper than torch indexing
        exact = self.exact_pass.values(
            state_part, picked, folded, constant, None if modules is None else modules.tolist()
        )
        value_error = float(np.abs(exact - (screened if modules is None else screened[modules])).max())
        if modules is not None and value_error > 2.0 * self._value_error:  # the skip margin was too small
            modules, exact = None, self.exact_pass.values(state_part, picked, folded, constant)
            value_error = float(np.abs(exact - screened).max())
        if modules is None:
            values[:, columns] = exact
        else:
            values[np.ix_(modules, columns)] = exact
        self.modules_last = max(self.modules_last, exact.shape[0])
        return _compose_numpy(
            exact, None if alpha is None else alpha[modules] if modules is not None else alpha
        ), value_error

    def _rescore_best(self, inputs, values, scores, alpha) -> int:
        """'mixed': the float32 best of the `rescore` best-screened candidates."""
        self.modules_last = 0
        n = scores.size
        count = min(self.rescore, n)
        columns = np.argpartition(scores, n - count)[n - count :] if count < n else np.arange(n)
        exact_scores, value_error = self._exact_scores(inputs, values, scores, columns, alpha)
        self._value_error = _recent_max(self._value_error, value_error)
        self.rescored_last = int(count)
        return int(columns[int(np.argmax(exact_scores))])

    def _rescore(self, inputs, values, scores, alpha) -> int:
        """Scores the candidates that could be best in float32; returns the float32 argmax.

        Screening errors are mostly common to all candidates (the rounded state part and weights), and a
        common offset cannot change the ranking: the error that counts is e = max |δ_n − median δ| over
        the float32-scored candidates, δ_n = exact − screened score.
        """
        self.modules_last = 0
        n = scores.size
        first = self.rescore
        if self._score_error < np.inf:  # widen by what recent decisions' errors allow (2e, 2× margin)
            first = max(first, int(np.count_nonzero(scores >= scores.max() - 4.0 * self._score_error)))
        first = _round_up(first, n)
        columns = np.argpartition(scores, n - first)[n - first :] if first < n else np.arange(n)
        exact_scores, value_error = self._exact_scores(inputs, values, scores, columns, alpha)
        deltas = exact_scores - scores[columns]
        ordered = np.sort(deltas)
        offset = 0.5 * float(ordered[(ordered.size - 1) // 2] + ordered[ordered.size // 2])  # the median
        error = float(max(ordered[-1] - offset, offset - ordered[0]))
        best = float(exact_scores.max())
        # A candidate left out could only win if its error beyond the common offset were larger than 2× the
        # largest seen.
        threshold = best - offset - 2.0 * error - 1e-6 * abs(best)
        doubtful = scores >= threshold
        doubtful[columns] = False
        if doubtful.any():
            doubtful = np.flatnonzero(doubtful)
            more, more_error = self._exact_scores(inputs, values, scores, doubtful, alpha)
            error = max(error, float(np.abs(more - scores[doubtful] - offset).max()))
            value_error = max(value_error, more_error)
            columns, exact_scores = np.concatenate([columns, doubtful]), np.concatenate([exact_scores, more])
        # Error estimates for the next decision: the largest recent errors, slowly forgotten.
        self._score_error = _recent_max(self._score_error, error)
        self._value_error = _recent_max(self._value_error, value_error)
        self.rescored_last = int(columns.size)
        return int(columns[int(np.argmax(exact_scores))])


def _recent_max(previous: float, measured: float) -> float:
    """The largest of recent errors, slowly forgotten (inf before the first measurement)."""
    return measured if previous == np.inf else max(measured, 0.9 * previous)


def _round_up(count: int, limit: int) -> int:
    """count rounded up to a power of two (at most limit; 0 stays 0): re-scoring sets of a few fixed sizes
    reuse the value pass's buffers as they are (and score a few more candidates exactly, for free)."""
    return 0 if count <= 0 else min(limit, 1 << (count - 1).bit_length())


def _compose_numpy(values: np.ndarray, alpha) -> np.ndarray:
    """`compose` on a (K, N) array: max over modules, or Σ α_k Q_k with alpha (K, 1)."""
    return values.max(axis=0) if alpha is None else (alpha * values).sum(axis=0)
