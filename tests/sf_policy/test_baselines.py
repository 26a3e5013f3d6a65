"""Baselines (SAC, dynamics ensemble, MBPO, MBPO+ADL, COMBO) on tiny numpy problems; no Drake, no gymnasium."""

import numpy as np
import pytest
import torch

from sf_policy.adl import Transitions
from sf_policy.baselines import (
    SAC,
    COMBOAgent,
    COMBOConfig,
    DynamicsConfig,
    DynamicsModel,
    MBPOAgent,
    MBPOConfig,
    ReplayBuffer,
    SACConfig,
    make_baseline,
    rollout_length,
)
from sf_policy.task_spec import TaskSpec

STEP = 0.005  # metres per step, the PSM-like action bound


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the machine has 2 shared cores
    yield
    torch.set_num_threads(threads)


def psm_like_task() -> TaskSpec:
    return TaskSpec(
        name="psm-reach",
        embodiment="psm",
        observation_dim=3,
        action_dim=3,
        history=1,
        action_low=(-STEP,) * 3,
        action_high=(STEP,) * 3,
        observation_offset=(0.0,) * 3,
        state_scale=0.05,
        max_episode_steps=40,
        success_threshold=0.005,
    )


class ScaledRepresentation:
    """Linear f and g (Z = robot units / scale) with the Representation interface of docs/contracts.md."""

    def __init__(self, task: TaskSpec, scale: float):
        self.task, self.scale = task, scale

    def state_to_z(self, obs):
        return (np.asarray(obs, float) - self.task.offset) / self.scale

    def action_to_z(self, action):
        return np.asarray(action, float) / self.scale

    def z_to_action(self, z_action):
        return np.clip(np.asarray(z_action, float) * self.scale, self.task.low, self.task.high)


def reaching_transitions(rng, n=2000, step_z=0.1) -> Transitions:
    """ADL-like goal reaching in Z: move towards the origin by one bounded step."""
    state = rng.uniform(-1, 1, (n, 3))
    direction = -state / np.maximum(np.linalg.norm(state, axis=1, keepdims=True), 1e-9)
    action = direction * step_z * rng.uniform(0.5, 1.0, (n, 1))
    next_state = state + action

    def f32(x):
        return np.asarray(x, np.float32)

    return Transitions(
        f32(state),
        f32(action),
        f32(-np.linalg.norm(next_state, axis=1)),
        f32(next_state),
        f32(np.roll(action, -1, 0)),
        np.zeros(n, np.float32),
    )


def run_point_mass(agent, episodes: int, steps: int, seed: int = 0) -> list:
    """A 3-D point mass that moves by the (bounded) action; reward -distance to the goal at the origin."""
    rng = np.random.default_rng(seed)
    stats = []
    for episode in range(episodes):
        agent.reset(seed=episode)
        position = rng.uniform(-0.03, 0.03, 3)
        for t in range(steps):
            action = agent.act(position)
            assert np.all(action >= agent.task.low) and np.all(action <= agent.task.high)
            next_position = position + action
            agent.observe(position, action, -float(np.linalg.norm(next_position)), next_position, False, t == steps - 1)
            position = next_position
        stats.append(agent.end_episode())
    return stats


# -- SAC ----------------------------------------------------------------------------------------


def _goal_return(sac, episodes=20):
    rng, total = np.random.default_rng(123), []
    for _ in range(episodes):
        x, ret = rng.uniform(-1, 1), 0.0
        for _ in range(20):
            x = float(np.clip(x + 0.2 * sac.act(np.array([x]), True, None)[0, 0], -1, 1))
            ret -= abs(x)
        total.append(ret)
    return float(np.mean(total))


def test_sac_learns_one_dimensional_goal_reaching():
    generator, rng = torch.Generator().manual_seed(0), np.random.default_rng(0)
    sac, buffer = (
        SAC(1, 1, SACConfig(actor_hidden=(64, 64), critic_hidden=(64, 64)), generator),
        ReplayBuffer(1, 1, 10_000),
    )
    before = _goal_return(sac)
    x = rng.uniform(-1, 1)
    for step in range(1, 1101):
        a = sac.act(np.array([x]), False, generator)[0, 0]
        x_next = float(np.clip(x + 0.2 * a, -1, 1))
        buffer.add([x], [a], -abs(x_next), [x_next], 0.0)
        x = rng.uniform(-1, 1) if step % 20 == 0 else x_next
        if len(buffer) >= 128:
            sac.update(buffer.sample(128, rng))
    after = _goal_return(sac)
    # staying put from U(-1, 1) costs 10 per episode; the optimum (0.2 per step towards 0) is about -0.9
    assert before < -5.0
    assert after > -1.5, (before, after)
    assert sac.updates == 1100 - 127


def test_actor_log_std_is_clamped_and_actions_are_in_the_unit_box():
    config = SACConfig()
    sac = SAC(2, 2, config, torch.Generator().manual_seed(1))
    with torch.no_grad():
        sac.actor.net[-1].bias.fill_(1e3)
    _, log_std = sac.actor.distribution(torch.zeros(4, 2))
    assert torch.all(log_std == config.log_std_max)
    actions = sac.act(np.zeros((16, 2)), False, torch.Generator().manual_seed(0))
    assert np.all(np.abs(actions) <= 1.0)


# -- dynamics ensemble --------------------------------------------------------------------------


def test_dynamics_ensemble_fits_a_linear_system():
    rng = np.random.default_rng(0)
    A, B = np.array([[0.9, 0.1], [0.0, 0.95]]), np.array([[0.2, 0.0], [0.05, 0.1]])

    def system(n, seed, noise):
        r = np.random.default_rng(seed)
        s, a = r.uniform(-1, 1, (n, 2)), r.uniform(-1, 1, (n, 2))
        s2 = s @ A.T + a @ B.T + noise * r.standard_normal((n, 2))
        return s, a, -np.linalg.norm(s2, axis=1), s2

    # Table 3 lr 1e-2, kept stable by the gradient-norm clip of 10
    model = DynamicsModel(2, 2, DynamicsConfig(max_epochs=15), torch.Generator().manual_seed(0))
    test = system(500, 1, 0.0)
    nll_before = model.gaussian_nll(*test)
    stats = model.train(*system(1200, 2, 0.01), rng)
    nll_after = model.gaussian_nll(*test)
    predicted_state, predicted_reward = model.predict_mean(test[0], test[1])
    assert nll_after < nll_before - 2.0, (nll_before, nll_after)
    assert np.sqrt(np.mean((predicted_state - test[3]) ** 2)) < 0.02
    # The reward -|s'| is the nonlinear part: 15 epochs give an RMSE of about 0.06 (0.062 with numpy 2.4 and
    # torch 2.13 here) on rewards of order 1; the bound checks it was learnt, not its last digit.
    assert np.sqrt(np.mean((predicted_reward - test[2]) ** 2)) < 0.1
    assert len(stats["elites"]) == 5 and stats["train_loss"][-1] < stats["train_loss"][0]
    next_states, rewards = model.sample_step(test[0][:10].astype(np.float32), test[1][:10].astype(np.float32), rng)
    assert next_states.shape == (10, 2) and rewards.shape == (10,)


def test_rollout_length_schedule():
    assert [rollout_length((20, 150, 1, 15), e) for e in (0, 20, 85, 150, 400)] == [1, 1, 8, 15, 15]


# -- MBPO ---------------------------------------------------------------------------------------


def small_mbpo_config(**overrides) -> MBPOConfig:
    values = dict(
        updates_per_step=1,
        model_train_freq=100,
        rollout_batch_size=50,
        rollout_schedule=(0, 1, 2, 2),
        init_exploration_steps=60,
        min_steps_before_updates=64,
        sac=SACConfig(actor_hidden=(64, 64), critic_hidden=(64, 64)),
        dynamics=DynamicsConfig(hidden=32, max_epochs=3, min_samples=100),
        pretrain_bc_steps=300,
    )
    values.update(overrides)
    return MBPOConfig(**values)


def test_mbpo_counts_model_rollouts_apart_from_real_steps():
    agent = MBPOAgent(psm_like_task(), config=small_mbpo_config(), seed=3)
    stats = run_point_mass(agent, episodes=5, steps=50)
    assert agent.real_steps == 250 == sum(s["real_steps"] for s in stats)
    assert agent.model.trainings == 2  # at real steps 100 and 200
    assert agent.model_steps == 2 * 50 * 2  # 2 fits x 50 branches x k = 2
    assert len(agent.model_buffer) == agent.model_steps
    assert sum(s["model_steps"] for s in stats) == agent.model_steps
    assert len(agent.real_buffer) == 250  # model data never enters the real buffer
    assert agent.sac_updates == 250 - 63


def test_mbpo_random_warm_up_only_collects_data():
    agent = MBPOAgent(psm_like_task(), config=small_mbpo_config(init_exploration_steps=200), seed=3)
    run_point_mass(agent, episodes=3, steps=50)  # 150 steps, all within the warm-up
    assert (agent.sac_updates, agent.model.trainings, agent.model_steps) == (0, 0, 0)
    run_point_mass(agent, episodes=2, steps=50)  # steps 151..250: the warm-up ends at step 200
    assert agent.model.trainings == 1  # the fit at step 200 (a multiple of the freq)
    assert agent.sac_updates == 250 - 199  # one per step from the warm-up's last step on


def test_fractional_updates_per_step():
    agent = MBPOAgent(psm_like_task(), config=small_mbpo_config(updates_per_step=0.5, model_train_freq=1000), seed=0)
    run_point_mass(agent, episodes=1, steps=100)
    assert agent.sac_updates == (100 - 63) // 2


def test_same_seed_same_actions():
    first = MBPOAgent(psm_like_task(), config=small_mbpo_config(), seed=7)
    second = MBPOAgent(psm_like_task(), config=small_mbpo_config(), seed=7)
    run_point_mass(first, 2, 40)
    run_point_mass(second, 2, 40)
    observation = np.array([0.01, -0.02, 0.005])
    np.testing.assert_array_equal(first.act(observation), second.act(observation))


def _agent_state(agent):
    state = {
        "real_steps": agent.real_steps,
        "episode_steps": agent._episode_steps,
        "rng": agent._rng.bit_generator.state,
        "act_rng": agent._act_rng.bit_generator.state,
        "params": [p.detach().clone() for p in agent.sac.actor.parameters()],
    }
    if hasattr(agent, "real_buffer"):
        state["buffer"] = len(agent.real_buffer)
    return state


def _assert_same_state(before, after):
    for key in before:
        if key == "params":
            assert all(torch.equal(a, b) for a, b in zip(before[key], after[key]))
        else:
            assert before[key] == after[key], key


@pytest.mark.parametrize("method", ["mbpo", "combo"])
def test_nan_inputs_are_refused_and_leave_the_agent_unchanged(method):
    task = psm_like_task()
    representation = ScaledRepresentation(task, 0.05)
    if method == "mbpo":
        agent = MBPOAgent(task, representation, config=small_mbpo_config(), seed=0)
        run_point_mass(agent, 1, 70)
    else:
        agent = COMBOAgent(task, representation, seed=0, config=small_combo_config(offline_steps=5))
        agent.pretrain_on_transitions(reaching_transitions(np.random.default_rng(0), n=300))
    obs, action = np.array([0.01, 0.0, 0.0]), np.zeros(3)
    before = _agent_state(agent)
    with pytest.raises(ValueError, match="reward"):
        agent.observe(obs, action, float("nan"), obs, False, False)
    with pytest.raises(ValueError, match="next_observation"):
        agent.observe(obs, action, -0.01, np.array([0.0, np.inf, 0.0]), False, False)
    with pytest.raises(ValueError, match="observation"):
        agent.act(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="action"):
        agent.observe(obs, np.array([0.0, np.nan, 0.0]), -0.01, obs, False, False)
    with pytest.raises(ValueError, match="observation"):
        agent.act(np.zeros(4))
    _assert_same_state(before, _agent_state(agent))


def test_agents_honour_the_action_bounds():
    task = psm_like_task()
    rng = np.random.default_rng(5)
    representation = ScaledRepresentation(task, 0.05)
    mbpo = MBPOAgent(task, config=small_mbpo_config(init_exploration_steps=0), seed=1)
    adl = MBPOAgent(task, ScaledRepresentation(task, 0.001), config=small_mbpo_config(pretrain_bc_steps=20), seed=1)
    adl.pretrain_on_transitions(reaching_transitions(rng, n=300, step_z=5.0))  # Z actions far beyond the bound
    combo = COMBOAgent(task, representation, config=small_combo_config(offline_steps=5), seed=1)
    combo.pretrain_on_transitions(reaching_transitions(rng, n=300))
    for agent in (mbpo, adl, combo):
        for observation in rng.uniform(-1.0, 1.0, (50, 3)):  # far outside the training states
            action = agent.act(observation)
            assert action.shape == (3,)
            assert np.all(action >= task.low) and np.all(action <= task.high)


def test_mbpo_adl_pretraining_clones_the_adl_policy():
    task = psm_like_task()
    rng = np.random.default_rng(0)
    transitions = reaching_transitions(rng)
    agent = MBPOAgent(task, ScaledRepresentation(task, 0.05), config=small_mbpo_config(), seed=0)
    random_agent = MBPOAgent(task, ScaledRepresentation(task, 0.05), config=small_mbpo_config(), seed=0)
    stats = agent.pretrain_on_transitions(transitions)
    assert stats["bc_loss_last"] < stats["bc_loss_first"]
    assert agent.real_steps == 0 and agent.model_steps == 0 and agent.model.trained
    # from the first step the pretrained policy heads for the goal (a Z action towards the origin)
    observations = rng.uniform(-0.04, 0.04, (40, 3))
    cosine = [np.dot(agent.sac.act(o / 0.05, True, None)[0], -o) / np.linalg.norm(o) for o in observations]
    random_cosine = [
        np.dot(random_agent.sac.act(o / 0.05, True, None)[0], -o) / np.linalg.norm(o) for o in observations
    ]
    assert np.mean(cosine) > 0.5 > np.mean(random_cosine), (np.mean(cosine), np.mean(random_cosine))
    start = np.array([0.03, -0.02, 0.01])
    for _ in range(20):  # acting with the pretrained actor (sampled) brings the tip nearer the goal
        start = start + agent.act(start)
    assert np.linalg.norm(start) < 0.02


def test_pretraining_refuses_bad_transitions():
    task = psm_like_task()
    with pytest.raises(ValueError, match="representation"):
        MBPOAgent(task, config=small_mbpo_config()).pretrain_on_transitions(
            reaching_transitions(np.random.default_rng(0))
        )
    bad = reaching_transitions(np.random.default_rng(0), n=50)
    bad.action = bad.action[:, :2]
    with pytest.raises(ValueError, match="transitions.action"):
        MBPOAgent(task, ScaledRepresentation(task, 0.05), config=small_mbpo_config()).pretrain_on_transitions(bad)
    with pytest.raises(ValueError, match="representation"):
        COMBOAgent(task, None)
    with pytest.raises(ValueError, match="method"):
        make_baseline("ppo", task)


# -- COMBO --------------------------------------------------------------------------------------


def small_combo_config(**overrides) -> COMBOConfig:
    values = dict(
        offline_steps=300,
        rollout_length=1,
        rollout_batch_size=200,
        rollout_freq=100,
        sac=SACConfig(actor_lr=1e-5, critic_hidden=(64, 64), actor_hidden=(64, 64), clip_grad_norm=None),
        dynamics=DynamicsConfig(hidden=32, max_epochs=3, min_samples=100),
    )
    values.update(overrides)
    return COMBOConfig(**values)


def test_combo_conservative_term_lowers_q_on_out_of_distribution_actions():
    task = psm_like_task()
    rng = np.random.default_rng(0)
    transitions = reaching_transitions(rng, n=600)
    data_actions = transitions.action / 0.1  # unit actions of the dataset: a step towards the origin
    gaps = {}
    for weight in (0.0, 5.0):
        agent = COMBOAgent(
            task,
            ScaledRepresentation(task, 0.05),
            config=small_combo_config(conservative_weight=weight, offline_steps=200),
            seed=2,
        )
        stats = agent.pretrain_on_transitions(transitions)
        states = transitions.state[:200]
        q_data = agent.q_values(states, data_actions[:200])
        q_ood = agent.q_values(states, -data_actions[:200])  # away from the goal: never in the data
        gaps[weight] = float(np.mean(q_data - q_ood))
        assert agent.model_steps == 2 * 200 == stats["model_steps"]  # a rollout round every 100 steps
    assert gaps[5.0] > gaps[0.0] + 0.5, gaps


def test_combo_deploys_without_adaptation():
    task = psm_like_task()
    agent = COMBOAgent(task, ScaledRepresentation(task, 0.05), config=small_combo_config(offline_steps=20), seed=0)
    with pytest.raises(RuntimeError, match="pretrain_on_transitions"):
        agent.act(np.zeros(3))
    agent.pretrain_on_transitions(reaching_transitions(np.random.default_rng(1), n=300))
    params = [p.detach().clone() for net in (agent.sac.actor, agent.sac.critic) for p in net.parameters()]
    observation = np.array([0.02, 0.0, -0.01])
    first = agent.act(observation)
    stats = run_point_mass(agent, 2, 30)
    after = [p.detach() for net in (agent.sac.actor, agent.sac.critic) for p in net.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(params, after))
    assert agent.real_steps == 60 and [s["real_steps"] for s in stats] == [30, 30]
    np.testing.assert_array_equal(agent.act(observation), first)  # deterministic, unchanged policy


def test_quick_profile_cuts_compute_and_paper_profile_follows_table_3():
    paper, quick = MBPOConfig.for_profile("paper"), MBPOConfig.for_profile("quick")
    assert (paper.sac.batch_size, paper.sac.gamma, paper.sac.tau) == (128, 0.99, 0.005)
    assert paper.sac.actor_hidden == paper.sac.critic_hidden == (256, 256)
    assert (paper.dynamics.ensemble_size, paper.dynamics.hidden, paper.dynamics.lr) == (7, 200, 1e-2)
    assert paper.sac.clip_grad_norm == 10.0 and (paper.sac.log_std_min, paper.sac.log_std_max) == (-20.0, 2.0)
    assert quick.updates_per_step < paper.updates_per_step and quick.rollout_batch_size < paper.rollout_batch_size
    combo = COMBOConfig.for_profile("paper")
    assert (combo.sac.actor_lr, combo.sac.critic_lr) == (1e-5, 3e-4)
    assert COMBOConfig.for_profile("quick").offline_steps < combo.offline_steps
    with pytest.raises(ValueError, match="profile"):
        MBPOConfig.for_profile("fast")


# -- with the real representation and the built-in ADL set -----------------------------------------


def ecm_like_task() -> TaskSpec:
    return TaskSpec(
        name="ecm-static",
        embodiment="ecm",
        observation_dim=6,
        action_dim=2,
        history=3,
        action_low=(-0.01,) * 2,
        action_high=(0.01,) * 2,
        observation_offset=(320.0, 240.0) * 3,
        state_scale=200.0,
        max_episode_steps=150,
        success_threshold=10.0,
        image_jacobian=(-600.0, 30.0, 20.0, 550.0),
    )


@pytest.mark.parametrize("make_task", [psm_like_task, ecm_like_task])
def test_baselines_pretrain_on_builtin_adl_transitions_and_act_on_the_robot(make_task):
    from sf_policy.adl import Representation, adl_set, load_adl, make_transitions
    from sf_policy.agents import Agent

    task = make_task()
    dataset = load_adl("builtin", seed=0, trials_per_activity=3)
    trials = [trial for activity in adl_set("ours") for trial in dataset.trials(activity)]
    representation = Representation().fit(trials, task)
    transitions = make_transitions(trials, task, representation, np.random.default_rng(0))
    assert isinstance(transitions, Transitions)
    mbpo_adl = MBPOAgent(task, representation, config=small_mbpo_config(pretrain_bc_steps=50), seed=0)
    combo = COMBOAgent(task, representation, config=small_combo_config(offline_steps=20), seed=0)
    assert mbpo_adl.pretrain_on_transitions(transitions)["transitions"] == len(transitions)
    combo.pretrain_on_transitions(transitions)
    rng = np.random.default_rng(1)
    observation = task.offset + rng.normal(0.0, task.state_scale, task.observation_dim)
    for agent in (mbpo_adl, combo):
        assert isinstance(agent, Agent)
        agent.reset(seed=0)
        for _ in range(5):
            action = agent.act(observation)
            assert action.shape == (task.action_dim,)
            assert np.all(action >= task.low) and np.all(action <= task.high)
            next_observation = observation + rng.normal(0.0, 0.01 * task.state_scale, task.observation_dim)
            agent.observe(observation, action, -1.0, next_observation, False, False)
            observation = next_observation
        assert agent.end_episode()["real_steps"] == 5
