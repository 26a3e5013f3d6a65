"""The space a baseline learns in, and the checks on what enters it.

Every baseline learns on states s and *unit actions* u in [-1, 1]^da (the range of the tanh-squashed
SAC actor). Without a representation, s = (observation - offset) / state_scale and u is the affine
image of the task's action box. With a representation (f, g of sf_policy.adl), s = f(observation) in
Z and a Z action is u * z_bound, where z_bound is the task's action bound carried into Z by f; the
robot action is g(u * z_bound). ADL transitions (already in Z) and robot data thus meet in one space.
Rewards are divided by state_scale: both tasks reward a negative distance in observation units, so
this puts rewards in the units of the learning state (own choice).
"""

from __future__ import annotations

import numpy as np

from sf_policy.validation import finite_array

from ..task_spec import TaskSpec

_REPRESENTATION_METHODS = ("state_to_z", "action_to_z", "z_to_action")


class LearningSpace:
    """Maps robot observations, actions and rewards of a task into the baseline's learning space."""

    def __init__(self, task: TaskSpec, representation=None):
        if not isinstance(task, TaskSpec):
            raise ValueError(f"task: expected a sf_policy.task_spec.TaskSpec, got {type(task).__name__}")
        self.task = task
        self.representation = representation
        self.action_dim = task.action_dim
        self.reward_scale = 1.0 / task.state_scale
        if representation is None:
            self.state_dim = task.observation_dim
            self.z_bound = None
            return
        missing = [m for m in _REPRESENTATION_METHODS if not callable(getattr(representation, m, None))]
        if missing:
            raise ValueError(f"representation: expected an object with {_REPRESENTATION_METHODS}, missing {missing}")
        probe = finite_array(
            "representation.state_to_z(goal observation)", representation.state_to_z(task.offset.copy())
        ).reshape(-1)
        self.state_dim = int(probe.size)
        # the box in Z that holds the image of the robot's action box: f at its 2^da corners (exact for
        # linear f, as PSM scaling and the ECM image Jacobian are)
        corners = np.array(np.meshgrid(*zip(task.low, task.high), indexing="ij")).reshape(self.action_dim, -1).T
        z_corners = [
            finite_array("representation.action_to_z(action bound corner)", representation.action_to_z(corner)).reshape(
                -1
            )
            for corner in corners
        ]
        if any(z.size != self.action_dim for z in z_corners):
            raise ValueError(f"representation.action_to_z: expected {self.action_dim} values per action")
        self.z_bound = np.abs(np.array(z_corners)).max(axis=0)
        if not np.all(self.z_bound > 0):
            raise ValueError(f"representation.action_to_z: the task's action bound maps to zero in Z ({self.z_bound})")

    # -- robot -> learning space -------------------------------------------------------------
    def observation(self, name: str, observation) -> np.ndarray:
        obs = finite_array(name, observation, (self.task.observation_dim,))
        if self.representation is None:
            return ((obs - self.task.offset) / self.task.state_scale).astype(np.float32)
        state = finite_array(f"representation.state_to_z({name})", self.representation.state_to_z(obs))
        return state.reshape(self.state_dim).astype(np.float32)

    def action(self, name: str, robot_action) -> np.ndarray:
        action = finite_array(name, robot_action, (self.action_dim,))
        if self.representation is None:
            unit = 2.0 * (action - self.task.low) / (self.task.high - self.task.low) - 1.0
        else:
            z = finite_array(f"representation.action_to_z({name})", self.representation.action_to_z(action))
            unit = z.reshape(self.action_dim) / self.z_bound
        return np.clip(unit, -1.0, 1.0).astype(np.float32)

    def reward(self, name: str, reward) -> float:
        value = finite_array(name, reward, ())
        return float(value) * self.reward_scale

    def z_actions_to_unit(self, z_actions: np.ndarray) -> np.ndarray:
        """ADL actions in Z -> unit actions (clipped: the actor cannot leave [-1, 1])."""
        if self.z_bound is None:
            raise ValueError("transitions in Z need a representation; this agent was built without one")
        return np.clip(np.asarray(z_actions, dtype=float) / self.z_bound, -1.0, 1.0).astype(np.float32)

    # -- learning space -> robot -------------------------------------------------------------
    def robot_action(self, unit_action: np.ndarray) -> np.ndarray:
        unit = np.clip(np.asarray(unit_action, dtype=float).reshape(self.action_dim), -1.0, 1.0)
        if self.representation is None:
            action = self.task.low + (unit + 1.0) * 0.5 * (self.task.high - self.task.low)
        else:
            action = np.asarray(self.representation.z_to_action(unit * self.z_bound), dtype=float)
            action = action.reshape(self.action_dim)
        # the bound is part of the contract: clip even if g already did
        return np.clip(action, self.task.low, self.task.high)


def check_transitions(transitions, space: LearningSpace) -> dict:
    """Validated float32 arrays of an ADL `Transitions` (state, action, reward, next_state, done) in Z."""
    if space.representation is None:
        raise ValueError("transitions: ADL transitions are in Z; build the agent with a representation")
    arrays = {}
    for name in ("state", "action", "reward", "next_state", "done"):
        if not hasattr(transitions, name):
            raise ValueError(f"transitions.{name}: missing (expected a sf_policy.adl.Transitions)")
        arrays[name] = finite_array(f"transitions.{name}", getattr(transitions, name))
    if arrays["reward"].ndim == 2:  # one column per ADL reward family: the baselines learn the first one
        arrays["reward"] = arrays["reward"][:, 0]
    n = arrays["state"].shape[0] if arrays["state"].ndim == 2 else -1
    expected = {
        "state": (n, space.state_dim),
        "next_state": (n, space.state_dim),
        "action": (n, space.action_dim),
        "reward": (n,),
        "done": (n,),
    }
    for name, shape in expected.items():
        if n < 1 or arrays[name].shape != shape:
            raise ValueError(
                f"transitions.{name}: expected shape {shape} (state dim {space.state_dim}, "
                f"action dim {space.action_dim}), got {arrays[name].shape}"
            )
    arrays = {k: v.astype(np.float32) for k, v in arrays.items()}
    arrays["action"] = space.z_actions_to_unit(arrays["action"])
    return arrays
