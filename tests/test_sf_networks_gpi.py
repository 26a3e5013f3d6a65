"""Module bank (batched = loop over modules) and GPI (eq. 10) on a problem with a known answer."""
import numpy as np
import pytest
import torch

from sf_policy.gpi import GPIConfig, activations_at, gpi_actions, gpi_select, sample_candidates
from sf_policy.networks import ModuleBank, ModuleShape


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
