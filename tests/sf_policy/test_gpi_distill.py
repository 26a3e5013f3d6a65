"""The distilled ψ (sf_policy.distill) and its GPI precisions 'student' and 'distilled'; the small-batch value
pass through torch's BLAS; candidate sampling bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sf_policy.distill import (
    DistillConfig,
    StudentValuePass,
    distill,
    load_student,
    psi_fingerprint,
    reference_values,
    save_student,
    student_path,
)
from sf_policy.gpi import GPIConfig, GPISelector, gpi_select, sample_candidates
from sf_policy.networks import ModuleBank, ModuleShape, PsiValuePass

SHAPE = ModuleShape(4, 3, feature_dim=8, phi_hidden=(16,), psi_hidden=(64, 64, 64))
QUICK = DistillConfig(hidden=(32, 16), samples=4096, steps=300, batch_size=256, seed=1)


def _uniform(rng, count):
    return rng.uniform(-1.0, 1.0, size=(count, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def distilled():
    bank = ModuleBank(SHAPE, ["a", "b", "c"], seed=3).eval()
    rng = np.random.default_rng(0)
    states = rng.normal(size=(500, 4)).astype(np.float32)
    actions = _uniform(rng, 500)
    student, report = distill(bank, states, actions, _uniform, QUICK)
    return bank, student, report


def test_small_value_pass_through_torch_equals_the_reference():
    bank = ModuleBank(ModuleShape(3, 3), ["a", "b", "c"], seed=0).eval()  # Table 3 sizes
    value_pass = PsiValuePass(bank)
    rng = np.random.default_rng(1)
    state = torch.from_numpy(rng.normal(size=3).astype(np.float32))
    weights = torch.from_numpy(rng.normal(size=(3, 16)).astype(np.float32))
    for n in (1, 4, value_pass.NUMPY_ROWS, value_pass.NUMPY_ROWS + 1, 16, value_pass.SMALL):
        candidates = torch.from_numpy(rng.uniform(-1, 1, size=(n, 3)).astype(np.float32))
        fast = value_pass(state, candidates, weights).numpy()
        reference = reference_values(bank, state.expand(n, -1), candidates, weights).numpy()
        scale = np.abs(reference).max()
        assert np.abs(fast - reference).max() <= 1e-5 * scale, n  # float32 rounding order only
        subset = value_pass(state, candidates, weights, modules=torch.tensor([2, 0])).numpy()
        np.testing.assert_allclose(subset, fast[[2, 0]], rtol=0, atol=1e-6 * scale)


def test_student_value_pass_equals_the_student_reference(distilled):
    bank, student, _ = distilled
    value_pass = StudentValuePass(student)
    rng = np.random.default_rng(2)
    state = rng.normal(size=4).astype(np.float32)
    weights = rng.normal(size=(3, 8)).astype(np.float32)
    candidates = torch.from_numpy(_uniform(rng, 256))
    fast = value_pass.values(state, candidates, weights)
    reference = reference_values(
        student, torch.from_numpy(state).expand(256, -1), candidates, torch.from_numpy(weights)
    ).numpy()
    assert np.abs(fast - reference).max() <= 1e-5 * np.abs(reference).max()


def test_distillation_learns_the_teachers_psi(distilled):
    _, student, report = distilled
    assert student.shape.psi_hidden == (32, 16)
    # A quick fit (300 steps) of a random teacher, whose ψ varies little with the action: loose bounds.
    assert min(report["psi_r2"]) > 0.5
    assert report["regret_mean"] < 0.5 and report["decisions"] == 4 * 50
    assert student.multiply_adds_per_candidate() == 3 * 32 + 32 * 16 + 16


@pytest.mark.parametrize("precision", ["student", "distilled"])
def test_student_precisions_pick_good_candidates(distilled, precision):
    bank, student, _ = distilled
    selector = GPISelector(bank, precision, rescore=8, student=student)
    rng = np.random.default_rng(4)
    weights = rng.normal(size=(3, 8)).astype(np.float32)
    regrets = []
    for _ in range(20):
        state = rng.normal(size=4).astype(np.float32)
        candidates = _uniform(rng, 128)
        decision = selector.select(state, candidates, weights)
        exact = gpi_select(bank, state, candidates, weights).values.max(axis=0)
        regrets.append((exact.max() - exact[decision.index]) / (exact.max() - np.median(exact)))
        assert decision.values.shape == (3, 128) and np.isclose(decision.activations.sum(), 1.0)
        if precision == "distilled":  # the choice is scored in float32 (modules that cannot be the max skipped)
            assert selector.rescored_last == 8
            exact_at_choice = gpi_select(bank, state, candidates, weights).values[:, decision.index]
            assert np.isclose(decision.values[:, decision.index].max(), exact_at_choice.max(), rtol=1e-5, atol=1e-6)
    assert np.mean(regrets) < (0.05 if precision == "distilled" else 0.5)


def test_student_file_round_trip_and_refusals(distilled, tmp_path):
    bank, student, report = distilled
    path = save_student(student, student_path(tmp_path / "sf-modules.pt"), report)
    assert path.name == "sf-modules.pt.student.pt" and not list(tmp_path.glob("*.tmp"))
    loaded = load_student(path, bank)
    for mine, theirs in zip(loaded.psi_net.parameters(), student.psi_net.parameters()):
        assert torch.equal(mine, theirs)
    assert loaded.report["agreement"] == report["agreement"]
    other = ModuleBank(SHAPE, ["a", "b", "c"], seed=4)  # same names and sizes, other weights
    with pytest.raises(ValueError, match=r"sf-modules.pt.student.pt: field 'teacher_psi_sha256'"):
        load_student(path, other)
    renamed = ModuleBank(SHAPE, ["a", "b", "x"], seed=3)
    with pytest.raises(ValueError, match=r"student .*: field 'activities'"):
        load_student(path, renamed)
    with pytest.raises(ValueError, match="field 'teacher_psi_sha256'"):
        GPISelector(other, "student", student=student)
    with pytest.raises(ValueError, match="needs a distilled"):
        GPISelector(bank, "distilled")
    payload = torch.load(path, weights_only=True)
    payload["student_state"]["weights.0"] = payload["student_state"]["weights.0"] + 1
    torch.save(payload, tmp_path / "corrupt.pt")
    with pytest.raises(ValueError, match="corrupt.pt: field 'sha256'"):
        load_student(tmp_path / "corrupt.pt", bank)
    (tmp_path / "junk.pt").write_bytes(b"not a file")
    with pytest.raises(ValueError, match="junk.pt: not a readable student file"):
        load_student(tmp_path / "junk.pt")
    with pytest.raises(ValueError, match="no such file"):
        load_student(tmp_path / "missing.pt")


def test_agent_loads_the_student_beside_its_checkpoint_and_refuses_finetuning(distilled, tmp_path):
    from sf_policy.adl import Representation, builtin_dataset
    from sf_policy.agents import SFGPIAgent, SFGPIConfig
    from sf_policy.task_spec import ILLUSTRATIVE_SPECS

    spec = ILLUSTRATIVE_SPECS["psm"]
    representation = Representation().fit(builtin_dataset(0, trials_per_activity=2).all_trials(), spec)
    bank = ModuleBank(ModuleShape(spec.observation_dim, spec.action_dim, psi_hidden=(32, 32, 32)), ["a", "b"], seed=0)
    rng = np.random.default_rng(0)
    states = rng.normal(scale=0.5, size=(300, spec.observation_dim)).astype(np.float32)
    draw = lambda r, n: np.asarray(  # noqa: E731
        representation.action_to_z(sample_candidates(r, spec.low, spec.high, n)), dtype=np.float32
    )
    student, _ = distill(bank, states, draw(rng, 300), draw, DistillConfig(hidden=(16, 8), samples=1024, steps=50))
    config = SFGPIConfig(gpi=GPIConfig(candidates=64, precision="student"))
    agent = SFGPIAgent(bank, representation, spec, config, seed=0, student=student)
    action = agent.act(np.array([0.02, -0.01, 0.005]))
    assert np.all(action >= spec.low) and np.all(action <= spec.high)
    with pytest.raises(ValueError, match="needs a distilled"):
        SFGPIAgent(bank, representation, spec, config, seed=0)
    with pytest.raises(ValueError, match="finetune_psi"):
        SFGPIConfig(gpi=GPIConfig(precision="distilled"), finetune_psi=True)
    other = ModuleBank(bank.shape, ["a", "b"], seed=9)
    with pytest.raises(ValueError, match="teacher_psi_sha256"):
        SFGPIAgent(other, representation, spec, config, seed=0, student=student)
    assert psi_fingerprint(agent.bank) == student.teacher_psi_sha256


def _reference_candidates(rng, low, high, count, previous, local_fraction, local_std):
    """sample_candidates as it was written before its uniform part avoided rng.uniform's broadcasting path."""
    out = np.empty((count, low.size))
    fixed = min(count, 1 if previous is None else 2)
    out[0] = np.minimum(np.maximum(0.0, low), high)
    local = 0
    if previous is not None:
        previous = np.minimum(np.maximum(previous, low), high)
        if fixed > 1:
            out[1] = previous
        local = int(round(local_fraction * count))
    uniform = max(count - fixed - local, 0)
    local = count - fixed - uniform
    if local > 0:
        part = out[fixed : fixed + local]
        part[:] = rng.normal(size=(local, low.size))
        part *= local_std * 0.5 * (high - low)
        part += previous
        np.minimum(np.maximum(part, low, out=part), high, out=part)
    if uniform > 0:
        out[fixed + local :] = rng.uniform(low, high, size=(uniform, low.size))
    return out


def test_candidate_sampling_draws_the_same_bits_as_rng_uniform():
    for seed in range(300):
        r = np.random.default_rng(seed)
        count, da = int(r.integers(1, 400)), int(r.integers(1, 6))
        low = r.uniform(-2, 0, size=da)
        high = low if seed % 7 == 0 else low + r.uniform(0, 3, size=da)
        previous = None if seed % 3 == 0 else r.uniform(-3, 3, size=da)
        fast = sample_candidates(np.random.default_rng(seed), low, high, count, previous, 0.25, 0.2)
        reference = _reference_candidates(np.random.default_rng(seed), low, high, count, previous, 0.25, 0.2)
        assert np.array_equal(fast.view(np.uint64), reference.view(np.uint64)), seed
