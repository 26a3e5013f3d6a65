"""Task LeafSystems: observation, reward, success and the target's motion, for the three simulated tasks.

Both systems export ``task_signals`` = [observation..., reward, distance, success, in_view], which the
gymnasium environments read with one evaluation per step, and ``observation`` / ``reward`` for policies
composed inside a diagram. Observations and rewards are direct-feedthrough outputs with declared
prerequisites, so they run only when read (once per environment step), never per physics step.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector

from dvrk_drake import kinematics, smallvec
from dvrk_drake.leaf_system import NoWitnessLeafSystem

SIGNAL_FIELDS = ("reward", "distance", "success", "in_view")


def jaw_tip_in_world(X_W_rcm: np.ndarray, scratch: np.ndarray, q) -> np.ndarray:
    """World position of the PSM jaw tip at joints `q`, RCM pose `X_W_rcm` (4x4). The RCM-frame tip comes from
    kinematics' float path; it is placed in column 3 of the 4x4 `scratch` so that the world transform reads
    it with the strides, and so the BLAS rounding, of psm_jaw_tip(q)[:3, 3]."""
    scratch[:3, 3] = kinematics.psm_jaw_tip_position(np.asarray(q, dtype=float))
    return X_W_rcm[:3, :3] @ scratch[:3, 3] + X_W_rcm[:3, 3]


class PsmReachTaskSystem(NoWitnessLeafSystem):
    """PSM Reaching Gauze. Input ``psm_position_measured`` (6). Parameters: ``goal`` (3, world) and
    ``gauze_position`` (3, world), set at reset. Outputs: ``observation`` (3) = jaw tip - goal (world, m),
    ``reward`` (1) = -|tip - goal|, ``task_signals`` (3 + 4), ``target_position`` (3) = gauze position."""

    def __init__(self, X_W_psm_rcm: RigidTransform, success_threshold: float):
        super().__init__()
        if not success_threshold > 0:
            raise ValueError(f"success_threshold: expected a positive distance in m, got {success_threshold!r}")
        self.success_threshold = float(success_threshold)
        self._X_W_rcm = X_W_psm_rcm.GetAsMatrix4()
        self._tip_scratch = np.eye(4)
        self._q = self.DeclareVectorInputPort("psm_position_measured", 6)
        self._goal = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        self._gauze = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        depends = {self._q.ticket(), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort("observation", 3, self._calc_observation, prerequisites_of_calc=depends)
        self.DeclareVectorOutputPort(
            "reward", 1, lambda c, o: o.SetAtIndex(0, -np.linalg.norm(self._error(c))), prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "task_signals", 3 + len(SIGNAL_FIELDS), self._calc_signals, prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "target_position",
            3,
            lambda c, o: o.SetFromVector(c.get_numeric_parameter(self._gauze).value()),
            prerequisites_of_calc={self.all_parameters_ticket()},
        )

    def jaw_tip_in_world(self, q) -> np.ndarray:
        return jaw_tip_in_world(self._X_W_rcm, self._tip_scratch, q)

    def set_goal(self, context, goal_W, gauze_W) -> None:
        own = self.GetMyMutableContextFromRoot(context)
        own.get_mutable_numeric_parameter(self._goal).SetFromVector(np.asarray(goal_W, dtype=float))
        own.get_mutable_numeric_parameter(self._gauze).SetFromVector(np.asarray(gauze_W, dtype=float))

    def goal(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_numeric_parameter(self._goal).value())

    def _error(self, context):
        return self.jaw_tip_in_world(self._q.Eval(context)) - context.get_numeric_parameter(self._goal).value()

    def _calc_observation(self, context, output):
        output.SetFromVector(self._error(context))

    def _calc_signals(self, context, output):
        error = self._error(context)
        distance = smallvec.norm(error)
        output.SetFromVector(
            np.concatenate((error, (-distance, distance, float(distance < self.success_threshold), 1.0)))
        )


class EcmTrackTaskSystem(NoWitnessLeafSystem):
    """ECM Localizing Static Cube / Tracking Moving Cube.

    Input ``centroid`` (3: u, v, in_view) from a vision system. Discrete state: the previous
    ``history - 1`` centroids (oldest first), the target pose [x, y, z, yaw] (world) and the path index.
    A periodic update at the control period pushes the current centroid into the history and advances
    the target ``points_per_step`` points along its closed path (abstract parameter, (N, 3) world points;
    one point = a static target), ``tick_offset`` s into each period. Outputs: ``observation``
    (2 * history) = centroids oldest first, the last one current; ``reward`` = -|s_t - c|;
    ``task_signals``; ``target_pose`` (4, state output).
    """

    def __init__(
        self,
        image_centre,
        history: int,
        success_threshold: float,
        control_period: float,
        points_per_step: int = 0,
        tick_offset: float = 0.0,
    ):
        super().__init__()
        if int(history) < 1:
            raise ValueError(f"history: expected at least 1 frame, got {history!r}")
        if not success_threshold > 0:
            raise ValueError(f"success_threshold: expected a positive distance in px, got {success_threshold!r}")
        if int(points_per_step) < 0:
            raise ValueError(f"points_per_step: expected >= 0, got {points_per_step!r}")
        self.history = int(history)
        self.image_centre = np.asarray(image_centre, dtype=float).copy()
        self.success_threshold = float(success_threshold)
        self.points_per_step = int(points_per_step)
        self._centroid = self.DeclareVectorInputPort("centroid", 3)
        self._past = self.DeclareDiscreteState(max(2 * (self.history - 1), 1))
        self._pose = self.DeclareDiscreteState(4)
        self._index = self.DeclareDiscreteState(1)
        self._path = self.DeclareAbstractParameter(AbstractValue.Make(np.zeros((1, 3))))
        depends = {self._centroid.ticket(), self.discrete_state_ticket(self._past)}
        self.DeclareVectorOutputPort(
            "observation", 2 * self.history, self._calc_observation, prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort("reward", 1, self._calc_reward, prerequisites_of_calc={self._centroid.ticket()})
        self.DeclareVectorOutputPort(
            "task_signals", 2 * self.history + len(SIGNAL_FIELDS), self._calc_signals, prerequisites_of_calc=depends
        )
        self.DeclareStateOutputPort("target_pose", self._pose)
        if not 0.0 <= tick_offset < control_period:
            raise ValueError(
                f"tick_offset: expected a value in [0, control_period = {control_period}) s, got {tick_offset!r}"
            )
        self.DeclarePeriodicDiscreteUpdateEvent(control_period, tick_offset, self._on_tick)

    # -- reset helpers (outside a simulation step) --------------------------------------------------
    def _own(self, context):
        """This system's context in a root `context` (its own context, when it is the root)."""
        return self.GetMyMutableContextFromRoot(context)

    def set_target(self, context, path_W: np.ndarray, yaw: float, start_index: int = 0) -> None:
        """Target path (N, 3) world points (N = 1: static) and yaw; the target starts at path[start_index]."""
        path_W = np.asarray(path_W, dtype=float)
        if path_W.ndim != 2 or path_W.shape[1] != 3 or len(path_W) < 1 or not np.all(np.isfinite(path_W)):
            raise ValueError(f"path_W: expected finite (N, 3) world points, got shape {path_W.shape}")
        own = self._own(context)
        own.get_mutable_abstract_parameter(self._path).set_value(path_W.copy())
        index = int(start_index) % len(path_W)
        own.get_mutable_discrete_state(self._index).SetFromVector([index])
        own.get_mutable_discrete_state(self._pose).SetFromVector(np.r_[path_W[index], yaw])

    def fill_history(self, context, centroid_uv) -> None:
        """Start the frame history with the current centroid repeated (called after the target is set)."""
        own = self._own(context)
        past = np.tile(np.asarray(centroid_uv, dtype=float)[:2], self.history - 1) if self.history > 1 else [0.0]
        own.get_mutable_discrete_state(self._past).SetFromVector(past)

    def target_pose(self, context) -> np.ndarray:
        return np.array(self._own(context).get_discrete_state(self._pose).get_value())

    def path(self, context) -> np.ndarray:
        return self._own(context).get_abstract_parameter(self._path).get_value()

    def path_index(self, context) -> int:
        return int(self._own(context).get_discrete_state(self._index).get_value()[0])

    # -- dynamics -----------------------------------------------------------------------------------
    def _on_tick(self, context, discrete_state):
        if self.history > 1:
            past = context.get_discrete_state(self._past).get_value()
            current = self._centroid.Eval(context)[:2]
            discrete_state.get_mutable_vector(self._past).SetFromVector(np.concatenate((past[2:], current)))
        if self.points_per_step:
            path = context.get_abstract_parameter(self._path).get_value()
            if len(path) > 1:
                index = (int(context.get_discrete_state(self._index).get_value()[0]) + self.points_per_step) % len(path)
                yaw = context.get_discrete_state(self._pose).get_value()[3]
                discrete_state.get_mutable_vector(self._index).SetFromVector([index])
                discrete_state.get_mutable_vector(self._pose).SetFromVector(
                    (path[index, 0], path[index, 1], path[index, 2], yaw)
                )

    def _frames(self, context):
        current = self._centroid.Eval(context)
        if self.history > 1:
            return np.concatenate((context.get_discrete_state(self._past).get_value(), current[:2])), current
        return np.array(current[:2]), current

    def _calc_observation(self, context, output):
        output.SetFromVector(self._frames(context)[0])

    def _calc_reward(self, context, output):
        output.SetAtIndex(0, -float(np.linalg.norm(self._centroid.Eval(context)[:2] - self.image_centre)))

    def _calc_signals(self, context, output):
        frames, current = self._frames(context)
        distance = float(np.linalg.norm(current[:2] - self.image_centre))
        output.SetFromVector(
            np.concatenate((frames, (-distance, distance, float(distance < self.success_threshold), current[2])))
        )
