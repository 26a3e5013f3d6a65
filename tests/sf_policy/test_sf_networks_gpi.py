"""Module bank (batched = loop over modules) and GPI (eq. 10) on a problem with a known answer."""

import dataclasses

import numpy as np
import pytest
import torch

from sf_policy.gpi import (
    GPIConfig,
    GPISelector,
    activations_at,
    gpi_actions,
    gpi_select,
    module_values,
    resolve_precision,
    sample_candidates,
)
from sf_policy.networks import ModuleBank, ModuleShape, PsiValuePass, _relu_inplace, _round_like


def test_batched_bank_equals_a_loop_over_ordinary_modules():
    shape = ModuleShape(state_dim=4, action_dim=2, feature_dim=5)
    bank = ModuleBank(shape, ["a", "b", "c"], seed=3)
    gen = torch.Generator().manual_seed(0)
    states = torch.randn(7, 4, generator=gen)
    candidates = torch.randn(7, 11, 2, generator=gen)
    with torch.no_grad():
        batched = bank.psi_candidates(states, candidates)  # (K, B, N, d)
        for k in range(bank.count):
            psi_k, phi_k = bank.psi_net.member(k), bank.phi_net.member(k)
            inputs = torch.cat([states.unsqueeze(1).expand(-1, 11, -1), candidates], dim=-1)
            torch.testing.assert_close(batched[k], psi_k(inputs), rtol=1e-5, atol=1e-5)
            flat = inputs.reshape(-1, 6)
            phi, psi = bank.features(flat[:, :4], flat[:, 4:])
            torch.testing.assert_close(phi[k], phi_k(flat), rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(psi[k], psi_k(flat), rtol=1e-5, atol=1e-5)
    assert batched.shape == (3, 7, 11, 5)


def test_select_copies_the_chosen_modules():
    bank = ModuleBank(ModuleShape(3, 3, 4, (8, 8), (8, 8, 8)), ["a", "b", "c"], seed=1)
    sub = bank.select([2, 0])
    assert sub.names == ["c", "a"]
    x, a = torch.randn(5, 3), torch.randn(5, 3)
    with torch.no_grad():
        torch.testing.assert_close(sub.psi(x, a)[0], bank.psi(x, a)[2])
        torch.testing.assert_close(sub.reward_weights[1], bank.reward_weights[0])
    with pytest.raises(ValueError, match="indices"):
        bank.select([3])


def test_bank_rejects_wrong_input_sizes():
    bank = ModuleBank(ModuleShape(3, 2, 4, (8, 8), (8, 8, 8)), ["a"])
    with pytest.raises(ValueError, match="states"):
        bank.psi(torch.zeros(5, 4), torch.zeros(5, 2))
    with pytest.raises(ValueError, match="actions"):
        bank.psi(torch.zeros(5, 3), torch.zeros(5, 3))


def _peaked_bank(centres, heights):
    """ψ_k(s, a) = (h_k − |a − c_k|) e_1 with 1-D actions, built exactly from ReLU layers."""
    shape = ModuleShape(state_dim=1, action_dim=1, feature_dim=2, phi_hidden=(2, 2), psi_hidden=(2, 2, 2))
    bank = ModuleBank(shape, [f"m{k}" for k in range(len(centres))])
    with torch.no_grad():
        for p in bank.parameters():
            p.zero_()
        net = bank.psi_net
        for k, (c, h) in enumerate(zip(centres, heights)):
            # layer 1: inputs (s, a) → (relu(a − c), relu(c − a))
            net.weights[0][k, 1, 0], net.biases[0][k, 0, 0] = 1.0, -c
            net.weights[0][k, 1, 1], net.biases[0][k, 0, 1] = -1.0, c
            for layer in (1, 2):  # identity on non-negative values
                net.weights[layer][k] = torch.eye(2)
            net.weights[3][k, 0, 0] = net.weights[3][k, 1, 0] = -1.0
            net.biases[3][k, 0, 0] = h
    return bank


def test_gpi_picks_the_known_best_action_and_module():
    bank = _peaked_bank(centres=[0.5, -0.3], heights=[1.0, 2.0])
    candidates = np.linspace(-1, 1, 21).reshape(-1, 1)  # contains −0.3 and 0.5 exactly
    weights = np.array([[1.0, 0.0], [1.0, 0.0]])
    decision = gpi_select(bank, [0.0], candidates, weights)
    assert candidates[decision.index, 0] == pytest.approx(-0.3)
    assert decision.module == 1
    # values at the choice: module 0: 1 − 0.8 = 0.2, module 1: 2
    np.testing.assert_allclose(decision.values[:, decision.index], [0.2, 2.0], atol=1e-6)
    np.testing.assert_allclose(decision.activations, [0.2 / 2.2, 2.0 / 2.2], atol=1e-6)
    # Turning module 1's reward weight down makes module 0's peak the best action.
    decision = gpi_select(bank, [0.0], candidates, np.array([[1.0, 0.0], [0.1, 0.0]]))
    assert candidates[decision.index, 0] == pytest.approx(0.5) and decision.module == 0
    # 'attention' scores Σ α_k Q_k: with all weight on module 1 its peak wins again.
    decision = gpi_select(bank, [0.0], candidates, np.array([[1.0, 0.0], [0.1, 0.0]]), "attention", [0.0, 1.0])
    assert candidates[decision.index, 0] == pytest.approx(-0.3)


def test_batched_gpi_matches_per_state_gpi():
    bank = ModuleBank(ModuleShape(3, 2, 4, (16, 16), (16, 16, 16)), ["a", "b", "c"], seed=5)
    rng = np.random.default_rng(0)
    states = rng.normal(size=(6, 3)).astype(np.float32)
    candidates = rng.normal(size=(6, 40, 2)).astype(np.float32)
    weights = rng.normal(size=(3, 4)).astype(np.float32)
    chosen = gpi_actions(bank, torch.from_numpy(states), torch.from_numpy(candidates), torch.from_numpy(weights))
    for b in range(6):
        decision = gpi_select(bank, states[b], candidates[b], weights)
        np.testing.assert_allclose(chosen[b].numpy(), candidates[b, decision.index])


def test_candidates_stay_in_bounds_and_include_previous_and_zero():
    rng = np.random.default_rng(1)
    low, high = np.array([-0.004, -0.004, -0.004]), np.array([0.004, 0.004, 0.004])
    previous = np.array([0.003, -0.001, 0.0])
    c = sample_candidates(rng, low, high, 256, previous, local_fraction=0.25)
    assert c.shape == (256, 3)
    assert np.all(c >= low) and np.all(c <= high)
    np.testing.assert_allclose(c[0], 0.0)
    np.testing.assert_allclose(c[1], previous)
    near = np.linalg.norm(c[2:66] - previous, axis=1)
    assert np.median(near) < np.median(np.linalg.norm(c[66:] - previous, axis=1))
    with pytest.raises(ValueError, match="low/high"):
        sample_candidates(rng, high, low, 8)
    with pytest.raises(ValueError, match="composition"):
        GPIConfig(composition="mean")


def test_activations_are_normalised_contributions():
    np.testing.assert_allclose(activations_at([-1.0, -3.0]), [0.25, 0.75])
    np.testing.assert_allclose(activations_at([0.0, 0.0, 0.0]), [1 / 3] * 3)


def _table3_problem(modules=3, seed=0):
    """A Table 3 sized bank (ψ 3×256, d = 16) on PSM dims with small Z-space candidates, as at decision time."""
    bank = ModuleBank(ModuleShape(3, 3), [f"m{k}" for k in range(modules)], seed=seed).eval()
    return bank, np.random.default_rng(seed)


def test_integer_view_relu_equals_relu():
    x = torch.tensor([-2.5, -0.0, 0.0, 1e-30, 3.0, -1e-30, float("inf"), -float("inf")])
    for dtype in (torch.float32, torch.bfloat16):
        y = _relu_inplace(x.to(dtype).clone())
        assert torch.equal(y, torch.relu(x.to(dtype))) and not torch.signbit(y).any()


def test_numpy_rounding_matches_torch_bfloat16():
    rng = np.random.default_rng(0)
    values = np.concatenate(
        [
            rng.normal(scale=10.0 ** rng.integers(-6, 6, 2000), size=2000),
            [0.0, -0.0, 1.0 + 2**-8, 1.0 + 3 * 2**-8, -(1.0 + 2**-8), 3e38, -1e-40],
        ]
    )
    values = values.astype(np.float32)  # includes exact ties (round to even) and a subnormal
    expected = torch.from_numpy(values).to(torch.bfloat16).float().numpy()
    np.testing.assert_array_equal(_round_like(torch.bfloat16, values), expected)
    np.testing.assert_array_equal(_round_like(torch.float32, values), values)


def test_value_pass_equals_the_reference_evaluation():
    bank, rng = _table3_problem(modules=4, seed=2)
    weights = torch.from_numpy(rng.normal(size=(4, 16)).astype(np.float32))
    for n in (1, 37, 256):
        state = torch.from_numpy(rng.normal(size=3).astype(np.float32))
        candidates = torch.from_numpy(rng.uniform(-1, 1, size=(n, 3)).astype(np.float32))
        with torch.no_grad():
            reference = module_values(bank, state.reshape(1, -1), candidates, weights)[:, 0, :]
        fast = PsiValuePass(bank, torch.float32)(state, candidates, weights)
        torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5 * float(reference.abs().max()))
        screened = PsiValuePass(bank, torch.bfloat16)(state, candidates, weights)
        assert float((screened - reference).abs().max()) < 0.02 * float(reference.abs().max())
    with pytest.raises(ValueError, match="weights"):
        PsiValuePass(bank)(state, candidates, weights[:3])
    with pytest.raises(ValueError, match="candidates"):
        PsiValuePass(bank)(state, candidates[:, :2], weights)


def _selector_decisions(bank, rng, selector, composition, attention, draws=25):
    """(state, candidates, weights, reference decision, selector decision) for random draws on 5 modules."""
    low, high = np.full(3, -0.5), np.full(3, 0.5)
    for _ in range(draws):
        state = rng.normal(size=3)
        candidates = sample_candidates(rng, low, high, 128, previous=rng.uniform(low, high))
        weights = rng.normal(size=(5, 16))
        yield (
            state,
            candidates,
            weights,
            gpi_select(bank, state, candidates, weights, composition, attention),
            selector.select(state, candidates, weights, composition, attention),
        )


@pytest.mark.parametrize("precision", ["float32", "certified"])
@pytest.mark.parametrize("composition", ["max", "attention"])
def test_fast_selector_makes_the_reference_decision(precision, composition):
    bank, rng = _table3_problem(modules=5, seed=7)
    selector = GPISelector(bank, precision, rescore=4)
    attention = rng.dirichlet(np.ones(5))
    for _, _, _, exact, fast in _selector_decisions(bank, rng, selector, composition, attention):
        assert fast.index == exact.index and fast.module == exact.module
        chosen, reference = fast.values[:, fast.index], exact.values[:, exact.index]
        if precision == "float32" or composition == "attention":
            np.testing.assert_allclose(chosen, reference, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(fast.activations, exact.activations, rtol=1e-4, atol=1e-6)
        else:
            # 'max' re-scores only the modules that can be the max; the others keep screened values.
            np.testing.assert_allclose(chosen[fast.module], reference[exact.module], rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(chosen, reference, atol=0.02 * np.abs(reference).max())
        if precision == "certified":
            assert 4 <= selector.rescored_last <= 128


@pytest.mark.parametrize("composition", ["max", "attention"])
def test_mixed_selector_picks_a_float32_best_within_the_screening_error(composition):
    bank, rng = _table3_problem(modules=5, seed=11)
    selector = GPISelector(bank, "mixed", rescore=8)
    attention, same = rng.dirichlet(np.ones(5)), 0
    for state, candidates, weights, exact, fast in _selector_decisions(bank, rng, selector, composition, attention):
        assert selector.rescored_last == 8
        exact_scores = exact.values.max(axis=0) if composition == "max" else attention @ exact.values
        screened = PsiValuePass(bank, torch.bfloat16)(
            torch.tensor(state, dtype=torch.float32),
            torch.tensor(candidates, dtype=torch.float32),
            torch.tensor(weights, dtype=torch.float32),
        ).numpy()
        screening_error = np.abs(screened - exact.values).max() * (1.0 if composition == "max" else attention.sum())
        # Only a candidate whose screened score erred by more than the gap can have been passed over.
        assert exact_scores[fast.index] >= exact_scores.max() - 2.0 * screening_error - 1e-6
        np.testing.assert_allclose(
            fast.values[fast.module, fast.index], exact.values[fast.module, fast.index], rtol=1e-5, atol=1e-6
        )  # the chosen module's value is float32
        same += fast.index == exact.index
    assert same >= 15  # mostly the float32 argmax itself


def test_fast_selector_finds_the_known_best_action_and_follows_weight_changes():
    bank = _peaked_bank(centres=[0.5, -0.3], heights=[1.0, 2.0])
    candidates = np.linspace(-1, 1, 21).reshape(-1, 1)
    selector = GPISelector(bank, "mixed", rescore=2)
    decision = selector.select([0.0], candidates, np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert candidates[decision.index, 0] == pytest.approx(-0.3) and decision.module == 1
    np.testing.assert_allclose(decision.values[:, decision.index], [0.2, 2.0], atol=1e-6)
    with torch.no_grad():
        bank.psi_net.biases[3][0, 0, 0] = 5.0  # module 0's peak now highest
    assert candidates[selector.select([0.0], candidates, np.ones((2, 2))).index, 0] == pytest.approx(-0.3)
    selector.refresh()
    decision = selector.select([0.0], candidates, np.array([[1.0, 0.0], [1.0, 0.0]]))
    assert candidates[decision.index, 0] == pytest.approx(0.5) and decision.module == 0


def test_selector_rejects_bad_settings():
    bank, _ = _table3_problem(modules=2)
    with pytest.raises(ValueError, match="precision"):
        GPISelector(bank, "float16")
    with pytest.raises(ValueError, match="rescore"):
        GPISelector(bank, "mixed", rescore=0)
    with pytest.raises(ValueError, match="GPIConfig.precision"):
        GPIConfig(precision="int8")
    with pytest.raises(ValueError, match="weights"):
        GPISelector(bank, "float32").select(np.zeros(3), np.zeros((4, 3)), np.zeros((3, 16)))
    assert resolve_precision("auto") in ("mixed", "float32")


def test_value_pass_subsets_and_offsets_do_not_change_the_values():
    bank, rng = _table3_problem(modules=4, seed=3)
    state = torch.from_numpy(rng.normal(size=3).astype(np.float32))
    candidates = torch.from_numpy(rng.uniform(-1, 1, size=(50, 3)).astype(np.float32))
    weights = torch.from_numpy(rng.normal(size=(4, 16)).astype(np.float32))
    for dtype, tolerance in ((torch.float32, 1e-5), (torch.bfloat16, 0.02)):
        value_pass = PsiValuePass(bank, dtype)
        full = value_pass(state, candidates, weights)
        subset = value_pass(state, candidates, weights, modules=torch.tensor([2, 0]))
        torch.testing.assert_close(subset, full[[2, 0]], rtol=1e-5, atol=1e-6)
        shifted = value_pass(state, candidates, weights, offsets=full[:, 0].clone())
        scale = float(full.abs().max())
        assert float((shifted - full).abs().max()) <= tolerance * scale
    with pytest.raises(ValueError, match="offsets"):
        value_pass(state, candidates, weights, offsets=torch.zeros(3))


def test_certified_precision_agent_acts_like_the_float32_agent():
    from sf_policy.adl import Representation, builtin_dataset
    from sf_policy.agents import SFGPIAgent, SFGPIConfig
    from sf_policy.task_spec import ILLUSTRATIVE_SPECS

    spec = dataclasses.replace(ILLUSTRATIVE_SPECS["psm"], max_episode_steps=50)
    representation = Representation().fit(builtin_dataset(0, trials_per_activity=2).all_trials(), spec)
    bank, _ = _table3_problem(modules=3, seed=5)
    # The pretrained weights as the prior, so that the first decisions are not all-zero ties.
    agents = [
        SFGPIAgent(
            bank,
            representation,
            spec,
            SFGPIConfig(gpi=GPIConfig(candidates=64, precision=p), reward_prior="pretrained"),
            seed=1,
        )
        for p in ("float32", "certified")
    ]
    tip = np.array([0.02, -0.01, 0.01])
    for step in range(15):
        exact, fast = (agent.act(tip) for agent in agents)
        np.testing.assert_array_equal(fast, exact)
        for agent in agents:
            agent.observe(tip, exact, -np.linalg.norm(tip + exact), tip + exact, False, False)
        tip = tip + exact
