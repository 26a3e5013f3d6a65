"""A Drake LeafSystem that holds any `sf_policy` agent and acts at a fixed control period.

The action is discrete state, updated by a periodic event and exposed as a state output port, so the
plant's steps between ticks read it without running Python (zero-order hold). With ``learn_online`` the
system has a `reward` input, and every tick hands the agent the transition that ended there (the reward
read then is that transition's), so the agent adapts online inside a diagram just as it does in the
gymnasium loop; an SF-GPI agent regresses its reward weights from these, which start at zero: without
``learn_online`` it keeps them and barely moves. The optional `episode_end` input (1 at the end of a
terminal step) makes that tick's transition terminal and holds instead of acting; `truncate_episode(context)`
makes the next tick's transition truncated (the episode's step budget is spent) and holds too.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus

from dvrk_drake.leaf_system import NoWitnessLeafSystem


class AgentPolicySystem(NoWitnessLeafSystem):
    """Wraps `agent` (reset / act / observe, see docs/contracts.md).

    Ports: input `observation` (task_spec.observation_dim); input `reward` (1, with ``learn_online``);
    optional input `episode_end` (1, unconnected: never); output
    `action` (task_spec.action_dim) in robot units: Cartesian increment of the PSM tip (m) or ECM
    joint increments (rad); with an agent that reports ``last_activations`` (SF-GPI: one weight per
    module), output `activations`, the latest decision's (record it with a VectorLogSink). Everything the
    system remembers lives in its Context, so two contexts of one diagram never mix.

    A non-finite observation or action (or an action of the wrong shape) gives a zero increment (hold)
    and an action outside [task_spec.low, task_spec.high] is clipped; `counts(context)` says how often.
    `set_acting(context, False)` pauses the policy (zero increments, the agent neither acts nor learns) until
    `set_acting(context, True)`, e.g. while a protocol moves the jaw.
    """

    #: What `counts` reports, in the order of the counts state.
    COUNTS = ("held_nonfinite_observation", "held_bad_action", "clipped_action", "held_paused", "episode_ends")

    def __init__(self, agent, task_spec, control_period=None, learn_online=False):
        super().__init__()
        self._agent = agent
        self._spec = task_spec
        self._learn = bool(learn_online)
        period = float(control_period if control_period is not None else task_spec.control_period)
        if not period > 0:
            raise ValueError(f"control_period: expected a positive number of seconds, got {period}")
        self.observation_port = self.DeclareVectorInputPort("observation", task_spec.observation_dim)
        self.reward_port = self.DeclareVectorInputPort("reward", 1) if self._learn else None
        self.episode_end_port = self.DeclareVectorInputPort("episode_end", 1)
        self._acting_index = self.DeclareDiscreteState(np.ones(1))
        self._truncate_index = self.DeclareDiscreteState(np.zeros(1))
        self._action_index = self.DeclareDiscreteState(task_spec.action_dim)
        # Previous observation/action, NaN until the first tick, for the online transitions.
        self._previous_index = self.DeclareDiscreteState(
            BasicVector(np.full(task_spec.observation_dim + task_spec.action_dim, np.nan))
        )
        self._counts_index = self.DeclareDiscreteState(len(self.COUNTS))
        self._low = np.broadcast_to(np.asarray(task_spec.low, dtype=float), (task_spec.action_dim,))
        self._high = np.broadcast_to(np.asarray(task_spec.high, dtype=float), (task_spec.action_dim,))
        self.action_port = self.DeclareStateOutputPort("action", self._action_index)
        initial = getattr(agent, "last_activations", None)
        self._activations_index = self.activations_port = None
        if initial is not None:
            initial = np.asarray(initial, dtype=float).reshape(-1)
            self._activations_index = self.DeclareDiscreteState(BasicVector(initial.copy()))
            self.activations_port = self.DeclareStateOutputPort("activations", self._activations_index)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._tick)

    @property
    def agent(self):
        return self._agent

    def _hold(self, discrete_state, counts, reason: int):
        """Zero increment, and the next transition starts afresh."""
        counts.SetAtIndex(reason, counts.GetAtIndex(reason) + 1)
        discrete_state.get_mutable_vector(self._action_index).SetFromVector(np.zeros(self._spec.action_dim))
        discrete_state.get_mutable_vector(self._previous_index).SetFromVector(
            np.full(self._spec.observation_dim + self._spec.action_dim, np.nan)
        )
        return EventStatus.Succeeded()

    def _tick(self, context, discrete_state):
        counts = discrete_state.get_mutable_vector(self._counts_index)
        if context.get_discrete_state(self._acting_index).get_value()[0] < 0.5:
            return self._hold(discrete_state, counts, 3)
        observation = np.array(self.observation_port.Eval(context), dtype=float)
        # A copy: the state's buffer is reused by Drake, and the agent keeps what it is given.
        previous = np.array(context.get_discrete_state(self._previous_index).get_value(), dtype=float)
        n_obs = self._spec.observation_dim
        hold = np.zeros(self._spec.action_dim)
        if not np.all(np.isfinite(observation)):
            # Nothing to act on (and no transition to learn from): hold, and start the next one afresh.
            return self._hold(discrete_state, counts, 0)
        ended = self.episode_end_port.HasValue(context) and not self.episode_end_port.Eval(context)[0] <= 0.5
        truncated = not ended and context.get_discrete_state(self._truncate_index).get_value()[0] > 0.5
        if self._learn and np.all(np.isfinite(previous)):
            reward = float(self.reward_port.Eval(context)[0])
            self._agent.observe(previous[:n_obs], previous[n_obs:], reward, observation, bool(ended), truncated)
        if ended or truncated:
            discrete_state.get_mutable_vector(self._truncate_index).SetFromVector([0.0])
            return self._hold(discrete_state, counts, 4)
        action = np.asarray(self._agent.act(observation), dtype=float)
        if action.shape != (self._spec.action_dim,) or not np.all(np.isfinite(action)):
            # A policy fault must never move the arm: emit a zero increment (hold).
            counts.SetAtIndex(1, counts.GetAtIndex(1) + 1)
            action = hold
        clipped = np.clip(action, self._low, self._high)
        if np.any(clipped != action):
            counts.SetAtIndex(2, counts.GetAtIndex(2) + 1)
        discrete_state.get_mutable_vector(self._action_index).SetFromVector(clipped)
        discrete_state.get_mutable_vector(self._previous_index).SetFromVector(np.concatenate([observation, clipped]))
        if self._activations_index is not None:
            activations = np.asarray(self._agent.last_activations, dtype=float).reshape(-1)
            state = discrete_state.get_mutable_vector(self._activations_index)
            if activations.shape == (state.size(),):  # a decision of another shape is not this agent's
                state.SetFromVector(activations)
        return EventStatus.Succeeded()

    def counts(self, context) -> dict:
        """How often this system held or clipped (`COUNTS`), from ``context`` (this system's context)."""
        values = context.get_discrete_state(self._counts_index).get_value()
        return {name: int(value) for name, value in zip(self.COUNTS, values)}

    def set_acting(self, context, acting: bool) -> None:
        """Resume (True) or pause (False: zero increments from now on, the agent idle) the policy; either way
        the next transition starts afresh. ``context``: this system's context (between simulator advances)."""
        context.get_mutable_discrete_state(self._acting_index).SetFromVector([1.0 if acting else 0.0])
        context.get_mutable_discrete_state(self._truncate_index).SetFromVector([0.0])
        context.get_mutable_discrete_state(self._action_index).SetFromVector(np.zeros(self._spec.action_dim))
        context.get_mutable_discrete_state(self._previous_index).SetFromVector(
            np.full(self._spec.observation_dim + self._spec.action_dim, np.nan)
        )

    def truncate_episode(self, context) -> None:
        """The next tick ends the episode: its transition is handed over truncated (unless the episode ended
        there anyway), and it holds instead of acting. ``context``: this system's context."""
        context.get_mutable_discrete_state(self._truncate_index).SetFromVector([1.0])

    def reset_state(self, context):
        """Zero action, forget the previous transition (call at episode start)."""
        context.get_mutable_discrete_state(self._action_index).SetFromVector(np.zeros(self._spec.action_dim))
        context.get_mutable_discrete_state(self._previous_index).SetFromVector(
            np.full(self._spec.observation_dim + self._spec.action_dim, np.nan)
        )
        self._agent.reset()
