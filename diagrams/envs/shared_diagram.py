"""`SharedDiagram`: several kinematic task envs of one process stepped as subsystems of one Drake Diagram.

Each env keeps its own task diagram (its systems, parameters and state); the shared diagram holds them all
under one Simulator, so one AdvanceTo moves every env one control period and the simulator's per-call work
and event dispatch are paid once per step rather than once per env. One clock runs for all: an env's reset
restores and initialises only its own subcontext (SimTask.join_shared), and since no kinematic task depends
on the clock's value, only on where the control ticks fall within a period, its episodes are bit for bit
those of the env alone (tests/diagrams/test_vector.py). Multibody envs are not shared: the plant's steps
would fall at other instants of a shared clock, which moves results by about 2e-5 (m).

Only gym.make's own wrapper stack (TimeLimit, OrderEnforcing, PassiveEnvChecker around a DvrkTaskEnv) is
stepped here, and `step` does what those wrappers do; any other stack is stepped env by env by its owner.
"""

from __future__ import annotations

import gymnasium as gym
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from diagrams.envs.task_env import DvrkTaskEnv
from diagrams.tasks.base import advance_one_period


def _gym_make_stack(env):
    """(TimeLimit, OrderEnforcing, PassiveEnvChecker, DvrkTaskEnv) when `env` is exactly gym.make's stack around a
    DvrkTaskEnv, else None."""
    layers = []
    while isinstance(env, gym.Wrapper):
        layers.append(env)
        env = env.env
    kinds = (TimeLimit, OrderEnforcing, PassiveEnvChecker)
    if len(layers) != 3 or not all(type(layer) is kind for layer, kind in zip(layers, kinds)):
        return None
    return (*layers, env) if type(env) is DvrkTaskEnv else None


def shareable(envs) -> bool:
    """Whether `envs` (two or more) can step in one SharedDiagram: gym.make's stack around kinematic
    DvrkTaskEnvs of one control period, none shared yet, none with a Meshcat of its own and none rendering
    camera images (whose render engines sharing has not been checked for)."""
    stacks = [_gym_make_stack(env) for env in envs]
    if len(stacks) < 2 or any(stack is None for stack in stacks):
        return False
    tasks = [stack[3].task for stack in stacks]
    periods = {task.config.control_period for task in tasks}
    return len(periods) == 1 and all(_shareable_task(task) for task in tasks)


def _shareable_task(task) -> bool:
    config = task.config
    renders = getattr(config, "vision", "analytic") == "rendered" or config.camera.enabled
    return config.mode == "kinematic" and task.meshcat is None and not task.shared and not renders


class SharedDiagram:
    """The task diagrams of `envs` (see `shareable`) as subsystems of one Diagram under one Simulator."""

    def __init__(self, envs):
        if not shareable(envs):
            raise ValueError(
                "envs: expected two or more gym.make envs of kinematic dvrk tasks with one control period, "
                "without a Meshcat or rendered images, none shared yet"
            )
        self.stacks = [_gym_make_stack(env) for env in envs]
        tasks = [stack[3].task for stack in self.stacks]
        self.period = tasks[0].config.control_period
        builder = DiagramBuilder()
        for index, task in enumerate(tasks):
            task.diagram.set_name(f"env{index}_{task.diagram.get_name()}")  # subsystem names must be unique
            builder.AddSystem(task.diagram)
        self.diagram = builder.Build()
        self.diagram.set_name("shared_tasks")
        self.simulator = Simulator(self.diagram)
        root = self.simulator.get_mutable_context()
        for task in tasks:
            task.join_shared(root, task.diagram.GetMyMutableContextFromRoot(root), self.simulator)
        # Initialised now, so that no later AdvanceTo initialises every env; each reset initialises its own.
        self.simulator.Initialize()
        for _, _, checker, _ in self.stacks:
            checker.checked_step = True  # its one-time check would step the env alone (check_env covers these envs)

    def step(self, indices, actions) -> list:
        """Step the envs `indices` with `actions` together: (observation, reward, terminated, truncated, info)
        each, as their gym.make stacks give them. Every action is checked before any env moves, so an error
        leaves all of them where they were."""
        pending = []
        for index, action in zip(indices, actions):
            _, order, _, env = self.stacks[index]
            if not order.has_reset:
                raise gym.error.ResetNeeded("Cannot call env.step() before calling env.reset()")
            pending.append(env.begin_step(action))
        if pending:
            advance_one_period(self.simulator, self.period)
        results = []
        for index, started in zip(indices, pending):
            time_limit, _, _, env = self.stacks[index]
            observation, reward, terminated, truncated, info = env.finish_step(started)
            time_limit._elapsed_steps += 1  # TimeLimit.step's own rule
            if time_limit._elapsed_steps >= time_limit._max_episode_steps:
                truncated = True
            results.append((observation, reward, terminated, truncated, info))
        return results
