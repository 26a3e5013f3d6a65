"""The SF-GPI agent: bounds, NaN refusal without side effects, jumpstart on a point-mass reach."""

import copy

import numpy as np
import pytest
import torch

from sf_policy.adl import ADL_SETS, KNOWN_REWARD, Representation, builtin_dataset, make_transitions
from sf_policy.agents import SFGPIAgent, SFGPIConfig
from sf_policy.checkpoint import load_checkpoint
from sf_policy.gpi import GPIConfig
from sf_policy.networks import ModuleBank, ModuleShape
from sf_policy.pretrain import PretrainConfig, pretrain
from sf_policy.task_spec import ILLUSTRATIVE_SPECS

PSM = ILLUSTRATIVE_SPECS["psm"]
ECM = ILLUSTRATIVE_SPECS["ecm"]


def _fitted(spec, trials_per_activity=10, seed=0, activities=ADL_SETS["ours"]):
    dataset = builtin_dataset(seed=seed, trials_per_activity=trials_per_activity, activities=activities)
    return dataset, Representation().fit(dataset.all_trials(), spec)


@pytest.fixture(scope="module")
def pretrained_psm(tmp_path_factory):
    dataset, representation = _fitted(
        PSM, trials_per_activity=8, activities=ADL_SETS["ours"][:2]
    )  # two modules keep it short
    rng = np.random.default_rng(0)
    modules = {
        a: make_transitions(dataset.trials(a), PSM, representation, rng, augment_copies=1) for a in dataset.activities()
    }
    path = tmp_path_factory.mktemp("ckpt") / "psm.pt"
    pretrain(
        modules,
        PretrainConfig(steps=1500, seed=0),
        out_path=path,
        representation=representation.to_dict(),
        task_spec={k: getattr(PSM, k) for k in PSM.__dataclass_fields__},
    )
    return path, representation


@pytest.fixture(scope="module")
def known_reward_psm(tmp_path_factory):
    """Modules of the labelled known-reward recipe: φ learns the goal distance (= the surgical reward)."""
    dataset, representation = _fitted(PSM, trials_per_activity=8, activities=ADL_SETS["ours"][:2])
    rng = np.random.default_rng(0)
    modules = {
        a: make_transitions(dataset.trials(a), PSM, representation, rng, augment_copies=1, reward_families=KNOWN_REWARD)
        for a in dataset.activities()
    }
    path = tmp_path_factory.mktemp("ckpt") / "psm-known.pt"
    pretrain(
        modules,
        PretrainConfig(steps=1500, seed=0, reward_families=KNOWN_REWARD),
        out_path=path,
        representation=representation.to_dict(),
        task_spec={k: getattr(PSM, k) for k in PSM.__dataclass_fields__},
    )
    return path, representation


def _point_mass_episodes(agent, episodes: int, seed: int = 11):
    """Reach a point goal 3 cm away in a random direction, adapting online; (success, steps) per episode."""
    rng = np.random.default_rng(seed)
    out = []
    for episode in range(episodes):
        agent.reset(seed=episode)
        direction = rng.normal(size=3)
        tip = direction / np.linalg.norm(direction) * 0.03  # tip − goal, metres
        success = False
        for step in range(60):
            action = agent.act(tip)
            next_tip = tip + action  # a kinematic point mass
            success = bool(np.linalg.norm(next_tip) < PSM.success_threshold)
            agent.observe(tip, action, -np.linalg.norm(next_tip), next_tip, success, step == 59)
            tip = next_tip
            if success:
                break
        out.append((success, step + 1))
        agent.end_episode()
    return out


def test_default_agent_starts_without_knowing_the_surgical_reward(pretrained_psm):
    """w_Surg starts at zero and the pretrained reward weights are never read: changing them changes nothing."""
    path, _ = pretrained_psm
    checkpoint = load_checkpoint(path)
    agents = [SFGPIAgent(checkpoint, task_spec=PSM, seed=0) for _ in range(2)]
    with torch.no_grad():
        agents[1].bank.reward_weights.mul_(-3.0).add_(0.5)
    np.testing.assert_array_equal(agents[0].weights, np.zeros_like(agents[0].weights))
    tip = np.array([0.02, -0.01, 0.01])
    for _ in range(10):
        actions = [agent.act(tip) for agent in agents]
        np.testing.assert_array_equal(actions[0], actions[1])
        for agent in agents:
            agent.observe(tip, actions[0], -np.linalg.norm(tip + actions[0]), tip + actions[0], False, False)
        tip = tip + actions[0]
    assert not np.allclose(agents[0].weights, 0.0)  # regressed from the task's rewards alone


def test_the_fixed_reward_probe_keeps_w_at_one_pretrained_familys_weights(pretrained_psm):
    path, _ = pretrained_psm
    config = SFGPIConfig(reward_prior="pretrained", reward_family="path", regress=False)
    agent = SFGPIAgent(path, task_spec=PSM, config=config, seed=0)
    family = list(agent.bank.shape.rewards).index("path")
    expected = agent.bank.reward_weights.detach()[:, family].numpy()
    np.testing.assert_allclose(agent.weights, expected, rtol=1e-6)
    tip = np.array([0.02, -0.01, 0.01])
    for _ in range(5):
        action = agent.act(tip)
        agent.observe(tip, action, -5.0, tip + action, False, False)  # rewards that would move a regression
        tip = tip + action
    np.testing.assert_allclose(agent.weights, expected, rtol=1e-6)  # never regressed
    with pytest.raises(ValueError, match="regress: False needs reward_prior 'pretrained'"):
        SFGPIConfig(regress=False)
    with pytest.raises(ValueError, match="reward_family: .*not 'held'"):
        SFGPIAgent(path, task_spec=PSM, config=SFGPIConfig(reward_prior="pretrained", reward_family="held"))


def test_fitted_reward_weights_recover_a_reward_in_phis_span_and_then_stay_fixed(pretrained_psm):
    path, _ = pretrained_psm
    agent = SFGPIAgent(path, task_spec=PSM, config=SFGPIConfig(ridge=1e-6), seed=0)
    rng = np.random.default_rng(3)
    observations = rng.uniform(-0.05, 0.05, size=(400, PSM.observation_dim))
    actions = rng.uniform(PSM.low, PSM.high, size=(400, PSM.action_dim))
    states_z = np.stack([agent._state_z(o) for o in observations])
    with torch.no_grad():
        phi = agent.bank.phi(torch.from_numpy(states_z), torch.from_numpy(agent._action_z(actions))).numpy()
    true_w = rng.normal(size=phi.shape[-1])
    rewards = phi[0] @ true_w / agent.reward_scale  # module 0's features: exactly expressible for it
    fit = agent.fit_reward_weights(observations, actions, rewards)
    assert fit["transitions"] == 400 and fit["r2"][0] > 0.999
    # Left-out transitions: module 0 still predicts them; the others, fitted to a reward outside their span, less.
    assert fit["held_out_transitions"] == 80 and fit["r2_held_out"][0] > 0.999
    assert min(fit["r2_held_out"][1:]) < fit["r2_held_out"][0]
    assert 0.0 <= fit["ranking"]["percentile"] <= 1.0 and fit["ranking"]["states"] == 80
    np.testing.assert_allclose(agent.weights[0], true_w, rtol=1e-3, atol=1e-3)
    fitted = agent.weights.copy()
    tip = np.array([0.02, -0.01, 0.01])
    for _ in range(5):
        action = agent.act(tip)
        agent.observe(tip, action, -5.0, tip + action, False, False)  # rewards that would move a regression
        tip = tip + action
    np.testing.assert_array_equal(agent.weights, fitted)


def test_fitting_reward_weights_refuses_mismatched_transitions_and_changes_nothing(pretrained_psm):
    path, _ = pretrained_psm
    agent = SFGPIAgent(path, task_spec=PSM, seed=0)
    before = agent.weights.copy()
    observations, actions = np.zeros((3, PSM.observation_dim)), np.zeros((3, PSM.action_dim))
    with pytest.raises(ValueError, match=r"fit_reward_weights: expected N >= 1 transitions"):
        agent.fit_reward_weights(observations, actions, np.zeros(2))
    with pytest.raises(ValueError, match="rewards: expected finite values"):
        agent.fit_reward_weights(observations, actions, [0.0, np.nan, 0.0])
    np.testing.assert_array_equal(agent.weights, before)
    assert not agent.reward_fixed


def test_known_reward_prior_needs_the_goal_distance_family(pretrained_psm):
    path, _ = pretrained_psm
    with pytest.raises(ValueError, match="goal-distance"):
        SFGPIAgent(path, task_spec=PSM, config=SFGPIConfig(reward_prior="pretrained"))


def _agent_state(agent):
    return (
        agent.rls.weights.copy(),
        agent.rls.covariance.copy(),
        agent.rls.samples,
        agent.buffer.size,
        copy.deepcopy(agent.rng.bit_generator.state),
        None if agent.previous_action is None else agent.previous_action.copy(),
        len(agent._episode_rewards),
        agent.total_steps,
        agent.attention.logits.copy(),
        {k: v.clone() for k, v in agent.bank.state_dict().items()},
    )


def _assert_same_state(a, b):
    for x, y in zip(a, b):
        if isinstance(x, dict) and x and isinstance(next(iter(x.values())), torch.Tensor):
            for name in x:
                torch.testing.assert_close(x[name], y[name])
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


@pytest.mark.parametrize("spec", [PSM, ECM], ids=["psm", "ecm"])
def test_actions_are_within_bounds_and_bad_input_leaves_the_agent_unchanged(spec):
    _, representation = _fitted(spec)
    shape = ModuleShape(spec.observation_dim, representation.action_dim, 4, (16, 16), (16, 16, 16))
    agent = SFGPIAgent(
        ModuleBank(shape, ["a", "b"], seed=1),
        representation,
        spec,
        SFGPIConfig(gpi=GPIConfig(candidates=32), finetune_psi=True, finetune_batch=8),
        seed=3,
    )
    rng = np.random.default_rng(0)
    obs = spec.offset + rng.normal(size=spec.observation_dim) * spec.state_scale
    for _ in range(5):
        action = agent.act(obs)
        assert action.shape == (spec.action_dim,)
        assert np.all(action >= spec.low) and np.all(action <= spec.high)
        next_obs = obs + rng.normal(size=spec.observation_dim)
        agent.observe(obs, action, -1.0, next_obs, False, False)
        obs = next_obs
    before = _agent_state(agent)
    bad_observation = obs.copy()
    bad_observation[0] = np.nan
    with pytest.raises(ValueError, match="observation"):
        agent.act(bad_observation)
    with pytest.raises(ValueError, match="observation"):
        agent.act(obs[:-1])
    with pytest.raises(ValueError, match="reward"):
        agent.observe(obs, action, np.nan, obs, False, False)
    with pytest.raises(ValueError, match="next_observation"):
        agent.observe(obs, action, -1.0, np.full_like(obs, np.inf), False, False)
    with pytest.raises(ValueError, match="action"):
        agent.observe(obs, np.array([np.nan] * spec.action_dim), -1.0, obs, False, False)
    _assert_same_state(before, _agent_state(agent))
    stats = agent.end_episode()
    assert stats["steps"] == 5 and set(stats["attention"]) == {"a", "b"}
    assert agent.buffer.size == 5


def test_same_seed_same_actions(pretrained_psm):
    path, _ = pretrained_psm
    obs = np.array([0.02, -0.01, 0.005])
    first = [SFGPIAgent(path, seed=7).act(obs) for _ in range(2)]
    np.testing.assert_array_equal(first[0], first[1])


def test_known_reward_variant_is_goal_directed_from_the_first_episode(known_reward_psm):
    """The labelled known-reward variant: GPI with the pretrained goal-distance weights reaches a point goal
    before any task data (today's jumpstart, which the default must earn instead)."""
    path, _ = known_reward_psm
    checkpoint = load_checkpoint(path, expected={"embodiment": "psm", "observation_dim": 3})
    agent = SFGPIAgent(checkpoint, task_spec=PSM, config=SFGPIConfig(reward_prior="pretrained", ridge=10.0), seed=0)
    prior_weights = agent.weights.copy()
    assert not np.allclose(prior_weights, 0.0)
    results = _point_mass_episodes(agent, 3)
    assert all(success for success, _ in results)
    assert set(agent.end_episode()["mean_activations"]) == set(checkpoint.activities)
    np.testing.assert_allclose(sum(agent.last_activations), 1.0)
    assert not np.allclose(agent.weights, prior_weights)  # RLS did update w_Surg


def test_checkpoint_for_another_embodiment_is_refused(pretrained_psm):
    path, _ = pretrained_psm
    with pytest.raises(ValueError, match=r"'embodiment' is 'psm' in the checkpoint but 'ecm'"):
        SFGPIAgent(path, task_spec=ECM)


def test_joint_regression_and_attention_composition_learn_the_reach(pretrained_psm):
    """Joint RLS and attention composition from w = 0: the first episode may fail, later ones reach the goal."""
    path, _ = pretrained_psm
    config = SFGPIConfig(gpi=GPIConfig(candidates=64, composition="attention"), regression="joint", forgetting=0.99)
    agent = SFGPIAgent(path, seed=1, config=config)
    assert agent.rls.weights.shape == (1, agent.bank.count * agent.bank.shape.feature_dim)
    results = _point_mass_episodes(agent, 4)
    assert all(success for success, _ in results[2:]), results


def test_psi_finetuning_reduces_the_td_error_on_the_replay_buffer():
    _, representation = _fitted(PSM, trials_per_activity=3)
    shape = ModuleShape(3, 3, 4, (32, 32), (32, 32, 32))
    config = SFGPIConfig(
        gpi=GPIConfig(candidates=16), finetune_psi=False, finetune_batch=64, finetune_learning_rate=1e-3
    )
    agent = SFGPIAgent(ModuleBank(shape, ["a", "b"], seed=2), representation, PSM, config, seed=0)
    tip = np.array([0.02, 0.01, -0.01])
    for step in range(40):
        action = agent.act(tip)
        agent.observe(tip, action, -np.linalg.norm(tip + action), tip + action, False, step == 39)
        tip = tip + action
    agent.end_episode()
    assert agent.buffer.size == 40
    phi_before = {k: v.clone() for k, v in agent.bank.phi_net.state_dict().items()}
    losses = [agent.finetune_step() for _ in range(150)]
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    for name, value in agent.bank.phi_net.state_dict().items():  # φ stays frozen
        torch.testing.assert_close(value, phi_before[name])


def test_bfloat16_decisions_pick_nearly_the_best_float32_candidate():
    bank = ModuleBank(ModuleShape(3, 3), ["a", "b", "c"], seed=4).eval()
    low = copy.deepcopy(bank).to(torch.bfloat16)
    rng = np.random.default_rng(0)
    from sf_policy.gpi import gpi_select

    for _ in range(5):
        state, candidates = rng.normal(size=3), rng.uniform(-0.2, 0.2, size=(128, 3))
        weights = bank.reward_weights.detach()[:, 0].numpy()
        exact = gpi_select(bank, state, candidates, weights)
        fast = gpi_select(low, state, candidates, weights)
        best = exact.values.max(axis=0)
        spread = best.max() - best.min()
        assert best[fast.index] >= best.max() - 0.05 * spread


def test_modules_that_do_not_fit_the_task_are_refused():
    _, representation = _fitted(PSM, trials_per_activity=3)
    wrong = ModuleBank(ModuleShape(6, 2, 4, (8, 8), (8, 8, 8)), ["a"])
    with pytest.raises(ValueError, match="'state_dim' is 6 in the modules but the representation gives 3"):
        SFGPIAgent(wrong, representation, PSM)
