"""AgentPolicySystem: acts once per control period, holds the action between ticks, feeds transitions."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from diagrams.policy_system import AgentPolicySystem
from sf_policy.task_spec import ILLUSTRATIVE_SPECS

SPEC = dataclasses.replace(ILLUSTRATIVE_SPECS["psm"], state_scale=0.07, control_period=0.1)


class RecordingAgent:
    """Proportional toward the goal; records every call; returns NaN once when told to."""

    def __init__(self, nan_at_call=None):
        self.acts, self.observed, self.resets = [], [], 0
        self.nan_at_call = nan_at_call

    def reset(self, seed=None):
        self.resets += 1

    def act(self, observation):
        self.acts.append(np.array(observation))
        if self.nan_at_call is not None and len(self.acts) == self.nan_at_call:
            return np.full(3, np.nan)
        return np.clip(-0.5 * np.asarray(observation), -0.004, 0.004)

    def observe(self, *transition):
        self.observed.append(transition)


def _run(agent, learn, seconds=0.35):
    builder = DiagramBuilder()
    observation = builder.AddSystem(ConstantVectorSource([0.002, -0.01, 0.0]))
    policy = builder.AddSystem(AgentPolicySystem(agent, SPEC, learn_online=learn))
    builder.Connect(observation.get_output_port(), policy.observation_port)
    if learn:
        reward = builder.AddSystem(ConstantVectorSource([-0.5]))
        builder.Connect(reward.get_output_port(), policy.reward_port)
    log = builder.AddSystem(VectorLogSink(3, publish_period=0.05))
    builder.Connect(policy.action_port, log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    policy.reset_state(policy.GetMyMutableContextFromRoot(simulator.get_mutable_context()))
    simulator.AdvanceTo(seconds)
    return policy, log.FindLog(simulator.get_context())


def test_acts_once_per_period_and_holds_the_action():
    agent = RecordingAgent()
    _, log = _run(agent, learn=False)
    assert len(agent.acts) == 4  # ticks at 0, 0.1, 0.2, 0.3
    expected = np.array([-0.001, 0.004, 0.0])
    held = log.data()[:, log.sample_times() > 0.0]
    np.testing.assert_allclose(held, np.tile(expected[:, None], held.shape[1]))
    assert agent.resets == 1 and agent.observed == []


def test_feeds_the_previous_transition_when_learning_online():
    agent = RecordingAgent()
    _run(agent, learn=True)
    assert len(agent.observed) == 3  # no transition before the first action
    previous, action, reward, observation, terminated, truncated = agent.observed[0]
    np.testing.assert_allclose(previous, [0.002, -0.01, 0.0])
    np.testing.assert_allclose(action, [-0.001, 0.004, 0.0])
    assert reward == -0.5 and not terminated and not truncated


def test_a_non_finite_action_becomes_a_hold_not_a_jump():
    agent = RecordingAgent(nan_at_call=2)
    _, log = _run(agent, learn=False, seconds=0.15)
    times = log.sample_times()
    assert np.all(log.data()[:, (times > 0.1) & (times < 0.15)] == 0.0)


def test_control_period_must_be_positive():
    with pytest.raises(ValueError, match="control_period"):
        AgentPolicySystem(RecordingAgent(), SPEC, control_period=0.0)


class WeighingAgent(RecordingAgent):
    """Reports module activations that depend on what it saw (as SF-GPI's last_activations)."""

    def __init__(self):
        super().__init__()
        self.last_activations = np.array([0.5, 0.5])

    def act(self, observation):
        weight = float(np.clip(10.0 * observation[0], 0.0, 1.0))
        self.last_activations = np.array([weight, 1.0 - weight])
        return super().act(observation)


def test_activations_live_in_each_context_and_leave_through_a_port():
    builder = DiagramBuilder()
    policy = builder.AddSystem(AgentPolicySystem(WeighingAgent(), SPEC))
    builder.ExportInput(policy.observation_port, "observation")
    log = builder.AddSystem(VectorLogSink(2))
    builder.Connect(policy.activations_port, log.get_input_port())
    diagram = builder.Build()
    simulators = []
    for first in (0.03, 0.08):  # two contexts of one diagram, different observations
        simulator = Simulator(diagram)
        diagram.GetInputPort("observation").FixValue(simulator.get_mutable_context(), [first, 0.0, 0.0])
        simulator.AdvanceTo(0.25)
        simulators.append(simulator)
    for simulator, expected in zip(simulators, ([0.3, 0.7], [0.8, 0.2])):
        context = policy.GetMyContextFromRoot(simulator.get_context())
        np.testing.assert_allclose(policy.activations_port.Eval(context), expected)
        np.testing.assert_allclose(log.FindLog(simulator.get_context()).data()[:, -1], expected)
    assert not hasattr(policy, "activations"), "no Python-attribute history"
    assert AgentPolicySystem(RecordingAgent(), SPEC).activations_port is None


def _closed_loop(agent, end_at_time=None):
    """The policy fed a constant observation and reward, with an episode_end that turns 1 at `end_at_time`."""
    from pydrake.systems.framework import LeafSystem

    class EndAfter(LeafSystem):
        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort(
                "episode_end",
                1,
                lambda context, out: out.SetAtIndex(
                    0, float(end_at_time is not None and context.get_time() >= end_at_time)
                ),
            )

    builder = DiagramBuilder()
    observation = builder.AddSystem(ConstantVectorSource([0.002, -0.01, 0.0]))
    reward = builder.AddSystem(ConstantVectorSource([-0.5]))
    policy = builder.AddSystem(AgentPolicySystem(agent, SPEC, learn_online=True))
    end = builder.AddSystem(EndAfter())
    builder.Connect(observation.get_output_port(), policy.observation_port)
    builder.Connect(reward.get_output_port(), policy.reward_port)
    builder.Connect(end.get_output_port(), policy.episode_end_port)
    simulator = Simulator(builder.Build())
    return policy, simulator


def test_an_episode_end_makes_the_last_transition_terminal_and_holds():
    agent = RecordingAgent()
    policy, simulator = _closed_loop(agent, end_at_time=0.2)
    simulator.AdvanceTo(0.25)  # ticks at 0 and 0.1 act; the tick at 0.2 ends the episode
    context = policy.GetMyContextFromRoot(simulator.get_context())
    assert len(agent.acts) == 2
    assert [transition[4] for transition in agent.observed] == [False, True]  # terminated only at the end
    np.testing.assert_array_equal(policy.action_port.Eval(context), np.zeros(3))
    assert policy.counts(context)["episode_ends"] == 1


def test_a_paused_policy_holds_and_leaves_the_agent_alone_until_resumed():
    agent = RecordingAgent()
    policy, simulator = _closed_loop(agent)
    simulator.AdvanceTo(0.15)
    assert len(agent.acts) == 2 and len(agent.observed) == 1
    context = policy.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    policy.set_acting(context, False)
    simulator.AdvanceTo(0.45)
    assert len(agent.acts) == 2 and len(agent.observed) == 1, "paused: neither acts nor learns"
    np.testing.assert_array_equal(policy.action_port.Eval(context), np.zeros(3))
    assert policy.counts(context)["held_paused"] == 3
    policy.set_acting(context, True)
    simulator.AdvanceTo(0.65)  # the first tick after resuming acts, and has no transition to learn from yet
    assert len(agent.acts) == 4 and len(agent.observed) == 2
