"""`PolicyDeployment`: a task diagram and the policy LeafSystem that drives it, one Diagram under one Simulator.

    task diagram (station, control, task system) --observation--> AgentPolicySystem --action--> task
                 task_signals --> StepReward --reward--> AgentPolicySystem (learning online)
                 task_signals --> EpisodeEnd --episode_end--> AgentPolicySystem
                 StepLog: a periodic publish at the end of every control step (the step's record)

An episode is one ``Simulator.AdvanceTo`` (`run`; a multibody task's is one per control step, so that a step
SAP stalls on can be taken again from its start, as the env does): the simulator's monitor ends it at the end
of the step whose ``episode_end`` is 1 or after ``max_steps`` steps, and stops it with a failure status the moment
``stop_check(context)`` names a reason (an arm fault); `run` then raises `DeploymentStopped`. The agent is
called only by the policy system, at its ticks, never by a Python loop.

`SimulatedEpisodes` runs a simulated task's episodes this way (the env's resets and end of episode, the same
episodes as the env loop); `NormalizedEnvPolicy` is the agent for a policy trained on a normalised env (SB3).
`dvrk-sf real` builds its `PolicyDeployment` in `diagrams.real.runner`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from diagrams.policy_system import AgentPolicySystem
from dvrk_drake.plant import advance_past_sap_stalls

# Event times are sums of float periods: a time this close to k * period is the step boundary.
BOUNDARY_TOLERANCE = 1e-6


class DeploymentStopped(Exception):
    """The simulator's monitor stopped the run (e.g. an arm fault); the message says why."""


class EpisodeEnd(LeafSystem):
    """``episode_end`` = 1 while ``ended(task_signals)`` (a function of the task's signals) is true."""

    def __init__(self, size: int, ended):
        super().__init__()
        self._ended = ended
        signals = self.DeclareVectorInputPort("task_signals", size)
        self.DeclareVectorOutputPort(
            "episode_end", 1, lambda context, output: output.SetAtIndex(0, float(bool(ended(signals.Eval(context)))))
        )


class StepReward(LeafSystem):
    """``reward`` = ``reward_of(task_signals)``: the task's own reward of the step just ended (`SimTask.reward`,
    which the harder PSM tasks' absorbing failure charges on the failing step), as the env's step gives it.
    Recomputed at every time, not only when the signals change: the charge reads the task's step count,
    which the end-of-step publish keeps."""

    def __init__(self, size: int, reward_of):
        super().__init__()
        signals = self.DeclareVectorInputPort("task_signals", size)
        self.DeclareVectorOutputPort(
            "reward",
            1,
            lambda context, output: output.SetAtIndex(0, float(reward_of(signals.Eval(context)))),
            prerequisites_of_calc={self.time_ticket(), signals.ticket()},
        )


class StepLog(LeafSystem):
    """A publish at every control-step boundary: ``on_boundary(time)`` sees the state at the end of the step,
    before the next step's updates."""

    def __init__(self, period: float, on_boundary):
        super().__init__()
        self._on_boundary = on_boundary
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context):
        self._on_boundary(context.get_time())
        return EventStatus.Succeeded()


class PolicyDeployment:
    """`task` (a built SimTask) driven by `agent` inside one Diagram; see the module docstring.

    ``episode_end(signals) -> bool``: when an episode ends (its last transition is terminal); ``on_step(step,
    time) -> record``: the step's record, called by the publish at the end of every step; ``stop_check(context)
    -> str``: a reason to stop now ('' to go on), checked by the simulator's monitor after every simulator step.
    """

    def __init__(self, task, agent, *, learn_online: bool, episode_end=None, on_step=None, stop_check=None):
        self.task = task
        self.period = float(task.config.control_period)
        self._on_step = on_step or (lambda step, time: {"step": step, "sim_time": time})
        self._stop_check = stop_check
        builder = DiagramBuilder()
        builder.AddSystem(task.diagram)
        policy = builder.AddNamedSystem(
            "policy", AgentPolicySystem(agent, task.spec, self.period, learn_online=learn_online)
        )
        self.policy = policy
        builder.Connect(task.diagram.GetOutputPort("observation"), policy.observation_port)
        builder.Connect(policy.action_port, task.diagram.GetInputPort("action"))
        signals = task.diagram.GetOutputPort("task_signals")
        if learn_online:
            reward = builder.AddNamedSystem("step_reward", StepReward(signals.size(), task.reward))
            builder.Connect(signals, reward.get_input_port())
            builder.Connect(reward.get_output_port(), policy.reward_port)
        self.episode_end = None
        if episode_end is not None:
            self.episode_end = builder.AddNamedSystem("episode_end", EpisodeEnd(signals.size(), episode_end))
            builder.Connect(signals, self.episode_end.get_input_port())
            builder.Connect(self.episode_end.get_output_port(), policy.episode_end_port)
        builder.AddNamedSystem("step_log", StepLog(self.period, self._boundary))
        self.diagram = builder.Build()
        self.diagram.set_name(f"{task.name}_deployed")
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        task.deploy_into(self.context, task.diagram.GetMyMutableContextFromRoot(self.context), self.simulator)
        self.simulator.set_monitor(self._monitor)
        self._base = None  # the step index the running phase started at (None: no phase running)
        self._step_start = None  # the context a multibody step restores when SAP stalls (made on first use)
        self._max_steps = 0
        self._acting = True
        self._stop = None
        self._records: list = []
        self.stop_reason = ""

    # -- the policy

    @property
    def policy_context(self):
        return self.policy.GetMyMutableContextFromRoot(self.context)

    def action(self) -> np.ndarray:
        """The increment being applied now (the policy's zero-order hold)."""
        return np.array(self.policy.action_port.Eval(self.policy_context))

    # -- running

    def run(self, max_steps: int, *, acting: bool = True, stop=None) -> list:
        """Up to `max_steps` control steps in one AdvanceTo (see `_advance`), the policy acting (or paused).
        Ends after the step whose ``episode_end`` is 1 (acting) or whose record ``stop(record)`` accepts.
        Returns the steps' records (``on_step``'s). Raises `DeploymentStopped` when ``stop_check`` stopped it."""
        if max_steps < 1:
            raise ValueError(f"max_steps: expected at least 1, got {max_steps}")
        self.policy.set_acting(self.policy_context, acting)
        start = self.context.get_time()
        self._base = round(start / self.period)
        self._max_steps, self._stop, self._records = int(max_steps), stop, []
        self._acting = acting
        try:
            self._advance((self._base + max_steps) * self.period + 0.5 * BOUNDARY_TOLERANCE)
            if acting:
                # The policy's tick at the boundary hands the agent the last transition (terminal, or truncated
                # when the step budget is spent) and holds; it comes before every controller's tick of the next
                # period, so nothing downstream moves.
                if len(self._records) >= max_steps:
                    self.policy.truncate_episode(self.policy_context)
                self._advance(self.context.get_time() + 0.5 * self._first_controller_offset())
        except RuntimeError as error:
            if self.stop_reason:
                raise DeploymentStopped(self.stop_reason) from None
            raise RuntimeError(f"{self.task.name}: {error}") from None
        finally:
            self._base = None
        return self._records

    def _advance(self, end: float) -> None:
        """``simulator.AdvanceTo(end)``. A multibody task advances one control step at a time past SAP's stalls
        at rest (dvrk_drake.plant.advance_past_sap_stalls, as the env's steps do), stopping where the monitor
        ended the run: the same steps and events as one call."""
        plant = self.task.stepped_plant
        if plant is None:
            self.simulator.AdvanceTo(end)
            return
        if self._step_start is None:
            self._step_start = self.context.Clone()
        while True:
            now = self.context.get_time()
            target = min(end, (math.floor(now / self.period + BOUNDARY_TOLERANCE) + 1) * self.period)
            target = target + 0.5 * BOUNDARY_TOLERANCE if target < end else end
            self.task.solver_nudges += advance_past_sap_stalls(self.simulator, plant, target, self._step_start)
            if self.context.get_time() < target or target >= end:  # the monitor ended the run, or done
                return

    def _first_controller_offset(self) -> float:
        timing = self.task.station.scenario.timing
        return min(timing.ik_tick_offset, timing.filter_tick_offset)

    def _step_at(self, time: float):
        """The phase's step whose end is `time`, or None between boundaries (or when no phase runs)."""
        if self._base is None:
            return None
        ticks = time / self.period
        k = round(ticks) - self._base
        if abs(ticks - round(ticks)) > BOUNDARY_TOLERANCE or not 1 <= k <= self._max_steps:
            return None
        return k

    def _boundary(self, time: float) -> None:
        k = self._step_at(time)
        if k is None or k <= len(self._records):
            return  # a repeated publish at the same boundary (Initialize) is not a new step
        self._records.append(self._on_step(k, time))

    def _monitor(self, context):
        reason = self._stop_check(context) if self._stop_check is not None else ""
        if reason:
            self.stop_reason = reason
            return EventStatus.Failed(None, reason)  # no system pointer: pydrake 1.51 crashes on one
        k = self._step_at(context.get_time())
        if k is None or k != len(self._records):
            return EventStatus.Succeeded()
        if k >= self._max_steps:
            return EventStatus.ReachedTermination(None, "the phase's last step")
        if self._acting and self.episode_end is not None:
            ended = self.episode_end.get_output_port().Eval(self.episode_end.GetMyContextFromRoot(context))[0]
            if ended > 0.5:
                return EventStatus.ReachedTermination(None, "the episode ended")
        if self._stop is not None and self._records and self._stop(self._records[-1]):
            return EventStatus.ReachedTermination(None, "the phase's stop rule")
        return EventStatus.Succeeded()


def task_episode_end(task):
    """A simulated task's end of episode, as its env's ``terminated``: success where the task ends on
    success, or a failure (the harder PSM tasks' tool touched a no-go volume)."""

    def ended(signals) -> bool:
        info = task.info_from(signals)
        return bool((info["success"] and task.config.terminate_on_success) or info.get("failed", False))

    return ended


@dataclass
class DeployedEpisode:
    seed: int
    success: bool  # PSM / ECM static: reached; ECM active: score >= 0.9
    score: float  # 1/0, or the fraction of successful steps (ECM active)
    steps: int
    final_distance: float
    episode_return: float
    wall_seconds: float = 0.0
    solver_failure: bool = False  # ended because the contact solver could not take a step (multibody)

    def episode_record(self, episode: int):
        """As the env loop's `diagrams.learners.runner.EpisodeRecord` (episode index `episode`)."""
        from diagrams.learners.runner import EpisodeRecord

        return EpisodeRecord(
            episode, self.score, self.success, self.steps, self.episode_return, self.wall_seconds, self.solver_failure
        )


class SimulatedEpisodes:
    """Episodes of a simulated task with `agent` inside its diagram (`PolicyDeployment`): each episode one
    `PolicyDeployment.run`, ended by the task's own rule (`task_episode_end`) or its ``max_episode_steps``. ``on_step(record)``
    sees each step's record from the end-of-step publish: episode, step (from 1), the observation before and
    after it, action, reward, terminated, truncated and the task's info, as the env's step gives them."""

    def __init__(self, task, agent, *, learn_online: bool = False, on_step=None):
        self.task, self.agent = task, agent
        self._on_step = on_step
        self._episode = 0
        self._ended = task_episode_end(task)
        self._observation = None  # before the step being run
        self.deployment = PolicyDeployment(
            task, agent, learn_online=learn_online, episode_end=task_episode_end(task), on_step=self._record
        )
        self.simulator = self.deployment.simulator

    def _record(self, step: int, time: float) -> dict:
        task = self.task
        signals = task.finish_step()  # the task's own per-step bookkeeping (steps, successes, failure)
        info = task.info_from(signals)
        terminated = self._ended(signals)
        truncated = not terminated and task.steps >= task.config.max_episode_steps
        if (terminated or truncated) and task.spec.score == "fraction":
            info["episode_score"] = task.episode_score()
        observation = task.observation(signals)
        record = {
            "episode": self._episode,
            "step": step,
            "sim_time": time,
            "observation_before": self._observation,
            "observation": observation,
            "action": self.deployment.action(),
            "reward": task.reward(signals),
            "terminated": terminated,
            "truncated": truncated,
            "success": bool(info["success"]),
            "distance": float(info["distance"]),
            "info": info,
        }
        self._observation = observation
        if self._on_step is not None:
            self._on_step(record)
        return record

    def run(self, seed: int, episode: int = 0) -> DeployedEpisode:
        """One episode reset with `seed` (the env's reset(seed=seed) draws the same)."""
        from gymnasium.utils import seeding

        task = self.task
        self._episode = episode
        started = time.perf_counter()
        rng, _ = seeding.np_random(int(seed))
        self._observation, _ = task.reset(rng)
        # The last episode ended just past a step boundary (the policy's last tick): back to it, so that
        # this episode's first tick acts.
        context = self.deployment.context
        context.SetTime(round(context.get_time() / self.deployment.period) * self.deployment.period)
        self.simulator.Initialize()
        if hasattr(self.agent, "reset"):  # an oracle keeps no episode state
            self.agent.reset(seed=int(seed))
        self.simulator.ResetStatistics()  # real-time pacing starts at the episode, not at the clock's start
        from diagrams.envs import SOLVER_FAILURE

        solver_failure = False
        try:
            records = self.deployment.run(int(task.config.max_episode_steps))
        except RuntimeError as error:
            # As in the env: a step the contact solver cannot take ends the episode, unsuccessful.
            if SOLVER_FAILURE not in str(error):
                raise
            records, solver_failure = list(self.deployment._records or []), True
        if hasattr(self.agent, "end_episode"):
            self.agent.end_episode()
        reached = any(r["success"] for r in records)
        if task.spec.score == "fraction":
            score = float(task.episode_score())
            success = score >= 0.9
        else:
            score, success = float(reached), reached
        if solver_failure:
            score, success = (score if task.spec.score == "fraction" else 0.0), False
        final = records[-1]["distance"] if records else float("nan")
        total = float(sum(r["reward"] for r in records))
        wall = time.perf_counter() - started
        return DeployedEpisode(int(seed), bool(success), score, len(records), float(final), total, wall, solver_failure)


class NormalizedEnvPolicy:
    """An agent for a policy trained on a registered, normalised env (gym.make's stack, or its goal-conditioned
    view, `diagrams.envs.goal`): ``act(physical observation)`` hands ``predict`` what that env's step would
    observe and maps its action back to physical units as the env does (clipped to [-1, 1] first)."""

    def __init__(self, predict, env, deterministic: bool = True):
        import gymnasium as gym

        from diagrams.envs.goal import GoalConditionedEnv

        self._predict, self._deterministic = predict, bool(deterministic)
        self._base = env.unwrapped
        self._goal_view = None
        layer = env
        while isinstance(layer, gym.Wrapper):
            if isinstance(layer, GoalConditionedEnv):
                self._goal_view = layer
            layer = layer.env
        if not self._base.normalize:
            raise ValueError("env: expected the registered normalised env (normalize=True) the policy was trained on")

    def act(self, observation) -> np.ndarray:
        normalised = self._base.normalization.observation(observation)
        if self._goal_view is not None:
            normalised = self._goal_view._goal_observation(normalised)
        action, _ = self._predict(normalised, deterministic=self._deterministic)
        unit = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        return self._base.normalization.action(unit)


def deployed_policy_scores(predict, env, episodes: int, seed: int, deterministic: bool = True):
    """(scores, steps) of `episodes` episodes of ``env``'s task with a policy trained on that normalised env
    acting inside the task's diagram; episode i resets with seed ``seed * 100_003 + i`` as the env would."""
    from diagrams.learners.runner import EPISODE_SEED_STRIDE

    runner = SimulatedEpisodes(env.unwrapped.task, NormalizedEnvPolicy(predict, env, deterministic))
    results = [runner.run(int(seed) * EPISODE_SEED_STRIDE + i, i) for i in range(int(episodes))]
    return [float(r.score) for r in results], [int(r.steps) for r in results]
