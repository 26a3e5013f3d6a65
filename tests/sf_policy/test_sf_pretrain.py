"""Pretraining: the TD target gives the exact successor features of a small chain MDP."""

import numpy as np
import pytest
import torch

from sf_policy.networks import ModuleBank, ModuleShape
from sf_policy.pretrain import PretrainConfig, group_transitions, losses, pretrain

CHAIN_REWARDS = np.array([0.5, -1.0, 2.0, 0.3])
SMALL = dict(feature_dim=4, phi_hidden=(32, 32), psi_hidden=(64, 64, 64), reward_families=("chain",))


def chain_transitions():
    """States 0..4 one-hot, one action (a = 1); i → i+1 with reward r_i; 3 → 4 ends the episode."""
    eye = np.eye(5, dtype=np.float32)
    n = 4
    return {
        "state": eye[:n],
        "action": np.ones((n, 1), np.float32),
        "reward": CHAIN_REWARDS.astype(np.float32),
        "next_state": eye[1 : n + 1],
        "next_action": np.ones((n, 1), np.float32),
        "done": np.array([0, 0, 0, 1], np.float32),
    }


def test_td_loss_matches_the_written_formula():
    bank = ModuleBank(ModuleShape(5, 1, 3, (8, 8), (8, 8, 8)), ["a", "b"], seed=0)
    target = ModuleBank(ModuleShape(5, 1, 3, (8, 8), (8, 8, 8)), ["a", "b"], seed=1).psi_net
    data = {k: torch.from_numpy(np.stack([v, v])) for k, v in chain_transitions().items()}
    loss_psi, loss_phi = losses(bank, target, data, gamma=0.7)
    with torch.no_grad():
        phi, psi = bank.features(data["state"], data["action"])
        next_psi = target(torch.cat([data["next_state"], data["next_action"]], -1))
        y = phi + 0.7 * (1 - data["done"])[..., None] * next_psi
        torch.testing.assert_close(loss_psi, ((y - psi) ** 2).sum(-1).mean(-1))
        r_hat = torch.einsum("kbd,krd->kbr", phi, bank.reward_weights)
        torch.testing.assert_close(loss_phi, ((data["reward"].reshape(r_hat.shape) - r_hat) ** 2).mean((-2, -1)))


def test_pretraining_learns_the_exact_successor_features_of_a_chain():
    gamma = 0.6
    config = PretrainConfig(steps=1500, batch_size=32, learning_rate=1e-3, gamma=gamma, tau=0.05, seed=0, **SMALL)
    result = pretrain({"chain": chain_transitions()}, config)
    data = chain_transitions()
    with torch.no_grad():
        phi, psi = result.bank.features(torch.from_numpy(data["state"]), torch.from_numpy(data["action"]))
    phi, psi = phi[0].numpy(), psi[0].numpy()
    transition = np.diag(np.ones(3), k=1)  # P over the four non-terminal states; 3 is absorbing-terminal
    exact = np.linalg.solve(np.eye(4) - gamma * transition, phi)  # ψ = (I − γP)⁻¹ Φ
    np.testing.assert_allclose(psi, exact, atol=0.05 * np.abs(exact).max())
    w = result.bank.reward_weights[0, 0].detach().numpy()
    np.testing.assert_allclose(phi @ w, CHAIN_REWARDS, atol=0.02)
    q_exact = np.linalg.solve(np.eye(4) - gamma * transition, CHAIN_REWARDS)
    np.testing.assert_allclose(psi @ w, q_exact, atol=0.1)
    assert result.history and result.history[-1]["step"] == 1500


def test_same_seed_same_numbers_and_pooled_grouping():
    config = PretrainConfig(steps=30, batch_size=16, seed=4, **SMALL)
    first = pretrain({"chain": chain_transitions()}, config)
    second = pretrain({"chain": chain_transitions()}, config)
    for (name, a), b in zip(first.bank.state_dict().items(), second.bank.state_dict().values()):
        torch.testing.assert_close(a, b, msg=name)
    grouped = group_transitions({"x": chain_transitions(), "y": chain_transitions()}, "pooled")
    assert list(grouped) == ["pooled"] and grouped["pooled"]["state"].shape == (8, 5)
    assert list(group_transitions({"x": chain_transitions(), "y": chain_transitions()})) == ["x", "y"]
    with pytest.raises(ValueError, match="grouping"):
        group_transitions({"x": chain_transitions()}, "mixed")


def test_pretrain_refuses_bad_data():
    bad = chain_transitions()
    bad["reward"][1] = np.nan
    with pytest.raises(ValueError, match="reward"):
        pretrain({"chain": bad}, PretrainConfig(steps=2, **SMALL))
    short = chain_transitions()
    short["done"] = short["done"][:2]
    with pytest.raises(ValueError, match="done"):
        pretrain({"chain": short}, PretrainConfig(steps=2, **SMALL))
    with pytest.raises(ValueError, match="steps"):
        PretrainConfig(steps=0)
