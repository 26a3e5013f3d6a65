"""Agents that execute a planned path without learning: the replay of a retargeted ADL trial (`adl-replay`) and
the scripted stay-high-then-descend reference (no data). Both are controls (docs/contracts.md, "Retargeting").

Frames. A PSM task's observation starts with tip - sub-goal (m). On a reach task the sub-goal is the goal, so
the agent plans in the goal's frame: the start is the first observation's tip, the goal the origin. On a grasp
task (`TaskSpec.grasp`) the sub-goal is the object until it is held and the context starts with goal - object:
the agent plans in the object's first frame (the object at the origin, the goal at the first observation's
goal - object); the reach segment moves the tip onto the object, the carry segment moves the held object,
whose place is goal + (tip - sub-goal) while it is held.

The follower. Each step aims at the current waypoint and moves toward it by at most the per-step bound in
every axis, keeping the direction. It moves on to the next waypoint (one per step at most, so a path slower
than the bound keeps its own timing) once the tip (or, carrying, the object) is within a quarter of the bound
of the current one, or once `PATIENCE` steps in a row have brought it less than a quarter of the bound closer
(the arm cannot get there: a joint limit, the insertion floor; the waypoint is skipped). After the last waypoint it holds the goal. On a grasp task, the
object being held moves it to the carry's first waypoint if it is not there yet. The jaw follows the path's
jaw channel: the value of the waypoint it comes from until the current one is reached (open where the
path has none). Other extra actions (the needle's wrist yaw) come from `wrist(observation)`, a rule the
same for every path (the data give the path and the jaw only), or stay 0.
"""

from __future__ import annotations

import numpy as np

from sf_policy.adl.retarget import retarget_trial
from sf_policy.agents import Agent
from sf_policy.validation import finite_array

PATIENCE = 3
REACHED_FRACTION = 0.25
# The scripted reference closes the jaw on the object for this many steps before it carries.
SCRIPTED_CLOSE_STEPS = 2


def step_bound(task_spec) -> float:
    """The largest tip step the task allows along every axis (m)."""
    return float(np.min(np.abs(np.concatenate([task_spec.low[:3], task_spec.high[:3]]))))


class PathFollower(Agent):
    """Plans one path per episode with `plan(start, goal, grasp_point, rng)` -> (positions (N, 3), jaw (N,) or
    None, the index of the grasp waypoint or None) and follows it (module docstring)."""

    def __init__(self, task_spec, plan, seed: int = 0, wrist=None):
        if task_spec.embodiment != "psm" or task_spec.history != 1:
            raise ValueError(f"task_spec: a path follower needs a PSM task with history 1, got {task_spec.name!r}")
        self.task_spec = task_spec
        self.plan = plan
        self.wrist = wrist
        self.bound = step_bound(task_spec)
        self.grasp = task_spec.grasp
        self.seed = int(seed)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng([int(self.seed if seed is None else seed), 7919])
        self.path, self.jaw, self.grasp_index, self.index = None, None, None, 0
        self.stalled, self.last_distance = 0, np.inf
        self.goal = None

    def _frame(self, observation) -> tuple[np.ndarray, bool]:
        """The controlled point (tip, or the held object) in the planning frame, and whether it is held."""
        if self.grasp is None:
            return observation[:3].copy(), False
        held = observation[self.grasp["held_index"]] > 0.5
        return (self.goal + observation[:3] if held else observation[:3].copy()), bool(held)

    def act(self, observation) -> np.ndarray:
        spec = self.task_spec
        observation = finite_array("observation", observation, (spec.observation_dim,))
        if self.path is None:
            start = observation[:3].copy()
            if self.grasp is None:
                self.goal, grasp_point = np.zeros(3), None
            else:
                self.goal, grasp_point = observation[3:6].copy(), np.zeros(3)
            self.path, self.jaw, self.grasp_index = self.plan(start, self.goal, grasp_point, self.rng)
        point, held = self._frame(observation)
        tolerance = REACHED_FRACTION * self.bound
        distance = float(np.linalg.norm(self.path[self.index] - point))
        self.stalled = self.stalled + 1 if distance > self.last_distance - tolerance else 0
        moved_on = False
        if held and self.grasp_index is not None and self.index <= self.grasp_index:
            self.index, moved_on = self.grasp_index + 1, True
        elif self.index < len(self.path) - 1 and (distance <= tolerance or self.stalled >= PATIENCE):
            self.index, moved_on = self.index + 1, True
        self.index = min(self.index, len(self.path) - 1)
        if moved_on:
            self.stalled = 0
            distance = float(np.linalg.norm(self.path[self.index] - point))
        self.last_distance = distance
        step = self.path[self.index] - point
        arrived = distance <= tolerance
        largest = float(np.max(np.abs(step)))
        if largest > self.bound:
            step = step * (self.bound / largest)
        action = np.zeros(spec.action_dim)
        action[:3] = step
        if self.grasp is not None:
            # The jaw of the waypoint being left until this one is reached (the jaw closes at the object).
            jaw_index = self.index if arrived or self.index == 0 else self.index - 1
            action[self.grasp["jaw_action_index"]] = 1.0 if self.jaw is None else float(self.jaw[jaw_index])
        if self.wrist is not None:
            for index, value in self.wrist(observation).items():
                action[index] = value
        return np.clip(action, spec.low, spec.high)


class ReplayPlanner:
    """`plan` for `PathFollower`: one trial drawn (by the episode's generator) from `trials`, retargeted."""

    def __init__(self, trials, period: float, floor: float | None = None, end_rule: str = "step"):
        self.trials = list(trials)
        if not self.trials:
            raise ValueError("trials: expected at least one trial to replay")
        self.period = float(period)
        self.floor = floor
        self.end_rule = end_rule

    def __call__(self, start, goal, grasp_point, rng):
        trial = self.trials[int(rng.integers(len(self.trials)))]
        path = retarget_trial(
            trial, start, goal, self.period, grasp_point=grasp_point, floor=self.floor, end_rule=self.end_rule
        )
        return path.position, path.jaw, path.grasp_index


def scripted_plan(bound: float):
    """`plan` for `PathFollower`: the no-data reference. Reach tasks: level at the start's height to above the
    goal, then straight down onto it. Grasp tasks: level to above the object, down onto it with the jaw open,
    close, then straight to the goal. Waypoints every `bound` along each leg."""

    def leg(a, b):
        count = max(int(np.ceil(np.linalg.norm(b - a) / bound)), 1)
        return a + np.outer(np.arange(1, count + 1) / count, b - a)

    def plan(start, goal, grasp_point, rng):
        target = goal if grasp_point is None else grasp_point
        above = np.array([target[0], target[1], max(start[2], target[2])])
        approach = np.concatenate([start[None], leg(start, above), leg(above, target)])
        if grasp_point is None:
            return approach, None, None
        closing = np.repeat(target[None], SCRIPTED_CLOSE_STEPS, axis=0)
        carry = leg(target, goal)
        positions = np.concatenate([approach, closing, carry])
        jaw = np.concatenate([np.ones(len(approach)), -np.ones(len(closing) + len(carry))])
        return positions, jaw, len(approach) + len(closing) - 1

    return plan
