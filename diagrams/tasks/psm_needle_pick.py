"""PSM needle pick (SurRoL NeedlePick): a suture needle lies on the pad at a random position and
yaw; grasp it at its midpoint with the jaw aligned to it, lift it to a goal and hold it there.

As psm-gauze-retrieve, plus a wrist-yaw action: the IK turns the downward-pointing jaw about the world
vertical by up to `yaw_step_bound` per step. The fingers open across the jaw frame's x axis (the
wrist-yaw axis), so they close on the needle when it lies along that axis: the grasp rule also needs the
jaw's heading within `yaw_tolerance` of the needle's (modulo pi, the jaw is symmetric).

Observation (9): jaw tip - the tip's current sub-goal (m; the needle's midpoint until it is held, then the
point that puts it on the goal), then context (6): goal - needle (m), the misalignment as the needle end's
offset from the jaw's axis (m, half length x sin of the heading error), the jaw aperture (m), held.
Action (5): tip increment (3, m), jaw command in [-1, 1], yaw increment (rad). Dense reward: as
psm-gauze-retrieve plus the misalignment (m) until held. The held needle keeps the yaw it had on the pad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector

from diagrams.tasks.psm_gauze_retrieve import (
    JAW_ACTION_BOUNDS,
    GauzeRetrieveTaskSystem,
    PsmGauzeRetrieveConfig,
    PsmGauzeRetrieveOracle,
    PsmGauzeRetrieveTask,
    grasp_extras,
)
from diagrams.tasks.spec import psm_spec
from dvrk_drake import kinematics, urdf_builder
from dvrk_drake.validation import Range

CONTEXT_DIM = 6
NEEDLE_HALF_LENGTH = 0.5 * urdf_builder.NEEDLE_SIZE[0]


@dataclass
class PsmNeedlePickConfig(PsmGauzeRetrieveConfig):
    """psm-needle-pick: PsmGauzeRetrieveConfig plus the wrist yaw."""

    yaw_step_bound: float = 0.1  # rad per step (1 rad/s, well inside the wrist's speed)
    yaw_tolerance: float = 0.2  # rad, jaw heading to needle heading at the closing

    def validate(self) -> None:
        super().validate()
        # At most 0.5 rad per step, five times the default (1 rad/s, well inside the wrist's speed).
        Range(1e-4, 0.5, "rad").check("PsmNeedlePickConfig.yaw_step_bound", self.yaw_step_bound)
        if not 0.0 < self.yaw_tolerance < 0.5 * np.pi:
            raise ValueError(
                f"PsmNeedlePickConfig.yaw_tolerance: expected an angle in (0, pi/2) rad, got {self.yaw_tolerance!r}"
            )


def needle_pick_spec(name: str, config: PsmNeedlePickConfig):
    bounds = JAW_ACTION_BOUNDS + ((-config.yaw_step_bound, config.yaw_step_bound),)
    return psm_spec(
        name,
        config,
        context_dim=CONTEXT_DIM,
        extra_action_bounds=bounds,
        extras={
            "context": "goal - needle (m, 3), misalignment (m), jaw aperture (m), held (0 or 1)",
            "extra_action": "jaw command in [-1, 1], then wrist yaw increment (rad)",
            "grasp": grasp_extras(config, CONTEXT_DIM),
        },
    )


def heading_error(needle_yaw: float, jaw_yaw: float) -> float:
    """needle_yaw - jaw_yaw wrapped to [-pi/2, pi/2) (rad): the jaw is symmetric under a half turn."""
    return float((needle_yaw - jaw_yaw + 0.5 * np.pi) % np.pi - 0.5 * np.pi)


class NeedlePickTaskSystem(GauzeRetrieveTaskSystem):
    context_dim = CONTEXT_DIM

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._needle_yaw = self.DeclareNumericParameter(BasicVector([0.0]))

    def set_needle_yaw(self, context, yaw: float) -> None:
        self.GetMyMutableContextFromRoot(context).get_mutable_numeric_parameter(self._needle_yaw).SetFromVector([yaw])

    def jaw_heading(self, q) -> float:
        """World heading (rad) of the jaw frame's x axis, the axis the fingers close across."""
        x_axis = self._X_W_rcm[:3, :3] @ kinematics.psm_jaw_tip(np.asarray(q, dtype=float))[:3, 0]
        return float(np.arctan2(x_axis[1], x_axis[0]))

    def error(self, own_context) -> float:
        needle_yaw = own_context.get_numeric_parameter(self._needle_yaw).value()[0]
        return heading_error(needle_yaw, self.jaw_heading(self._q.Eval(own_context)))

    def misalignment(self, own_context) -> float:
        return NEEDLE_HALF_LENGTH * np.sin(self.error(own_context))

    def can_grasp(self, context, q) -> bool:
        return abs(self.error(context)) <= self.config.yaw_tolerance

    def terms(self, own_context, tip, jaw, gauze, goal, held, distance):
        context, success, progress = super().terms(own_context, tip, jaw, gauze, goal, held, distance)
        misalignment = self.misalignment(own_context)
        context.insert(3, misalignment)  # after goal - needle
        return context, success, progress if held else progress + abs(misalignment)


class PsmNeedlePickTask(PsmGauzeRetrieveTask):
    name = "psm-needle-pick"
    extra_actions = ("jaw", "yaw")
    scene_target = "needle"
    system_class = NeedlePickTaskSystem

    def _reset(self, rng):
        yaw = float(rng.uniform(-0.5 * np.pi, 0.5 * np.pi))
        super()._reset(rng, target_yaw=yaw)
        self.task_system.set_needle_yaw(self.context, yaw)

    def heading_error(self) -> float:
        """Needle heading - jaw heading (rad, modulo pi), privileged."""
        return self.task_system.error(self.task_system.GetMyContextFromRoot(self.context))


class PsmNeedlePickOracle(PsmGauzeRetrieveOracle):
    """As the gauze oracle, turning the jaw onto the needle's heading first; it closes only when aligned."""

    def ready_to_close(self) -> bool:
        return super().ready_to_close() and abs(self.task.heading_error()) <= 0.5 * self.task.config.yaw_tolerance

    def extra_actions(self) -> list:
        if self.task.task_state()["held"] > 0.5:
            return [0.0]
        return [self.task.heading_error()]  # clipped to the yaw bound with the rest


def follower_wrist_rule(task_spec):
    """The wrist rule of every path follower on this task (TaskEntry.wrist_rule): turn the jaw onto the needle's
    heading, read from the observed misalignment (half length x sin of the heading error), until it is held."""
    misalignment_index, held_index, yaw_index = 6, task_spec.grasp["held_index"], 4
    bound = float(task_spec.high[yaw_index])

    def rule(observation):
        if observation[held_index] > 0.5:
            return {yaw_index: 0.0}
        error = np.arcsin(np.clip(observation[misalignment_index] / NEEDLE_HALF_LENGTH, -1.0, 1.0))
        return {yaw_index: float(np.clip(error, -bound, bound))}

    return rule
