"""What the three simulated tasks share: a built Diagram, its Simulator, snapshot reset and stepping.

A task Diagram exports one input, ``action`` (the policy's action, robot units per step), and the
task system's outputs ``observation``, ``reward`` and ``task_signals``. Every controller in it (IK or
joint increments, safety filter, task system) acts at ticks of the control period; between ticks only
C++ systems (plant, saturation, gains) run.

Reset restores a snapshot of the freshly built context, sets joint positions and scene poses, and
re-initialises the simulator (docs/sources.md, Drake), so nothing is rebuilt between episodes.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from diagrams.tasks.systems import SIGNAL_FIELDS
from dvrk_drake.plant import advance_past_sap_stalls
from dvrk_drake.station import Station, make_station


def advance_one_period(simulator, period: float, plant=None, saved=None) -> int:
    """Advance `simulator` to the next multiple k·P of the control period `period` (SimTask.advance); with the
    multibody `plant` and a context `saved` to restore from, past SAP's stalls at rest
    (dvrk_drake.plant.advance_past_sap_stalls). Returns the nudges that took."""
    context = simulator.get_context()
    time = (round(context.get_time() / period) + 1) * period
    if plant is None:
        simulator.AdvanceTo(time)
        return 0
    return advance_past_sap_stalls(simulator, plant, time, saved)


class SimTask:
    """Base class: subclasses build the diagram in `_build(builder)` and draw a reset in `_reset(rng)`."""

    name: str = ""

    def __init__(self, config, spec, meshcat=None, station_factory=None):
        self.config = config
        # (DvrkScenario, meshcat) -> station; default make_station (diagrams.real swaps in the rig's driver).
        self.station_factory = station_factory or make_station
        self.spec = spec
        self.meshcat = meshcat
        builder = DiagramBuilder()
        self._build(builder)
        self.diagram = builder.Build()
        self.diagram.set_name(f"{self.name}_task")
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self._diagram_context = self.context  # this diagram's context: the root, or a subcontext once shared
        self._shared = False
        self._action_fed = False  # True once a system inside a larger diagram feeds the action (deploy_into)
        self._snapshot = self.context.Clone()
        self._action_port = self.diagram.GetInputPort("action")
        self._signals_port = self.diagram.GetOutputPort("task_signals")
        self._observation_dim = spec.observation_dim
        self._signal_index = {field: spec.observation_dim + i for i, field in enumerate(SIGNAL_FIELDS)}
        self.steps = 0
        self.solver_nudges = 0  # this episode's SAP nudges (dvrk_drake.plant.advance_past_sap_stalls)
        self._step_start = None  # the context a multibody step restores when SAP stalls (made on first use)

    # subclasses ---------------------------------------------------------------------------------
    station: Station

    def _build(self, builder):
        raise NotImplementedError

    def _reset(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _extra_info(self) -> dict:
        return {}

    def observation_bounds(self):
        """(low, high) of the physical observation, for the env's observation space; None: the embodiment's
        (PSM: +-1 m per component, ECM tracking: the image)."""
        return None

    # running ------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
        """New episode drawn from `rng`; returns (observation, info).

        Shared (join_shared), only this task's part of the context is restored and initialised: the clock and
        the other tasks go on (kinematic: the episode is bit for bit the one a task of its own gives)."""
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy Generator, got {type(rng).__name__}")
        if self._shared:
            self._diagram_context.SetStateAndParametersFrom(self._snapshot)
        else:
            self.context.SetTimeStateAndParametersFrom(self._snapshot)
        if not self._action_fed:
            self._action_port.FixValue(self._diagram_context, np.zeros(self.spec.action_dim))
        self._reset(rng)
        if self._shared:
            self.diagram.ExecuteInitializationEvents(self._diagram_context)
        else:
            self.simulator.Initialize()
        self.steps = 0
        self.solver_nudges = 0
        signals = self.signals()
        return signals[: self._observation_dim].copy(), self.info_from(signals)

    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply `action` (already within bounds) for one control period; returns the task signals."""
        self.apply(action)
        self.advance()
        return self.finish_step()

    def apply(self, action: np.ndarray) -> None:
        """The action of the next step (already within bounds)."""
        self._action_port.FixValue(self._diagram_context, action)

    def advance(self) -> None:
        """One control period of this task's own simulator.

        The step ends exactly on the next multiple k·P of the period: a clock summed period by period
        drifts off k·P (15 × 0.1 ≠ 1.5), and the stages' ticks must fall inside the same step every time."""
        if self._shared:
            raise RuntimeError(f"{self.name}: this task steps in a shared diagram; its owner advances it")
        plant = self.stepped_plant
        if plant is not None and self._step_start is None:
            self._step_start = self.context.Clone()
        self.solver_nudges += advance_one_period(self.simulator, self.config.control_period, plant, self._step_start)

    @property
    def stepped_plant(self):
        """The plant the simulator steps with SAP (multibody), else None (kinematic: no dynamics; hardware)."""
        return self.station.plant if getattr(self.station, "mode", None) == "multibody" else None

    def finish_step(self) -> np.ndarray:
        """Count the step just advanced; the task signals after it."""
        self.steps += 1
        return self.signals()

    def join_shared(self, root_context, diagram_context, simulator) -> None:
        """Go on inside a larger diagram whose root context is `root_context`, this task's diagram being a
        subsystem with context `diagram_context`, stepped by `simulator` (diagrams.envs.shared_diagram). The current
        state and parameters move there; from then on reset() restores only this task's part and step() is
        the owner's (apply, the owner's advance, finish_step)."""
        diagram_context.SetStateAndParametersFrom(self._diagram_context)
        self._action_port.FixValue(diagram_context, np.zeros(self.spec.action_dim))
        self.context, self._diagram_context, self.simulator = root_context, diagram_context, simulator
        self._shared = True

    def deploy_into(self, root_context, diagram_context, simulator) -> None:
        """Go on inside a larger diagram in which a system (a policy) feeds this task's ``action`` input, as
        `join_shared` without fixing the action: the owner advances the simulator, `step` is not used."""
        diagram_context.SetStateAndParametersFrom(self._diagram_context)
        self.context, self._diagram_context, self.simulator = root_context, diagram_context, simulator
        self._shared = self._action_fed = True

    @property
    def shared(self) -> bool:
        """Whether this task steps inside a larger diagram (join_shared)."""
        return self._shared

    def signals(self) -> np.ndarray:
        """[observation..., reward, distance, success, in_view] at the current time."""
        return np.array(self._signals_port.Eval(self._diagram_context), dtype=float)

    def observation(self, signals=None) -> np.ndarray:
        signals = self.signals() if signals is None else signals
        return signals[: self._observation_dim].copy()

    def reward(self, signals) -> float:
        return float(signals[self._signal_index["reward"]])

    def info_from(self, signals) -> dict:
        info = {
            "success": bool(signals[self._signal_index["success"]] > 0.5),
            "distance": float(signals[self._signal_index["distance"]]),
        }
        info.update(self._extra_info())
        return info

    def in_view(self, signals) -> bool:
        return bool(signals[self._signal_index["in_view"]] > 0.5)
