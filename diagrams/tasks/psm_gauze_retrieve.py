"""PSM gauze retrieve (SurRoL GauzeRetrieve): reach the gauze on the pad with the jaw open, close
the jaw on it, lift it to a goal above the pad and hold it there.

Grasp: psm_scene's attach rule (the jaw closing with the tip within `grasp_tolerance` of the gauze centre
attaches it; opening the jaw past `jaw_release` drops it). The tray pad is a contact box: the tool
touching it is counted (info['contacts'], penalised), not an end of the episode.

Observation (8): jaw tip - the tip's current sub-goal (m, world): the gauze centre until it is held, then
the point that puts the held gauze on the goal (so the three components are gauze - goal while held);
then context (5): goal - gauze (m), the jaw's aperture at the fingertips (m), held (0 or 1). Action (4): the tip
increment (3, m) and the jaw command in [-1, 1] (at most 0: closed; 1: open by jaw_open_angle).
Reward: dense -(|tip - gauze| + |gauze - goal|) until held, then -|gauze - goal| (continuous at the
grasp); sparse -1 until success; both minus `collision_penalty` on a step that touches the pad.
Success: the gauze held within `success_threshold` (5 mm) of the goal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diagrams.tasks.psm_reach import PAD_SIZE_XY
from diagrams.tasks.psm_scene import PsmSceneConfig, PsmSceneTask, PsmSceneTaskSystem
from diagrams.tasks.spec import psm_spec
from dvrk_drake import kinematics, smallvec
from dvrk_drake.plant import TARGETS
from dvrk_drake.validation import Range

CONTEXT_DIM = 5
JAW_ACTION_BOUNDS = ((-1.0, 1.0),)
# The oracle comes down onto the gauze from this height above it (m), jaw open.
ORACLE_APPROACH_HEIGHT = 0.01
# The pad box of urdf_builder.tray_pad_robot (SurRoL's tray_pad), whose top is TRAY_PAD_TOP.
PAD_THICKNESS = 0.0052


@dataclass
class PsmGraspConfig(PsmSceneConfig):
    """The grasp tasks' jaw and grasp rule (psm_scene's attach rule), after the PsmSceneConfig fields."""

    jaw_open_angle: float = 0.8  # rad at jaw command 1 (the jaw opens to 1.396 rad)
    jaw_open_min: float = 0.4  # rad: open enough to take the object between the fingers
    jaw_closed_max: float = 0.1  # rad: closed on the object
    jaw_release: float = 0.2  # rad: a held object drops when the jaw opens past this
    grasp_tolerance: float = 0.003  # m, jaw tip to the object's grasp point at the closing

    def validate(self) -> None:
        super().validate()
        name = type(self).__name__
        upper = kinematics.PSM_JAW_LIMITS[1]
        if not 0.0 <= self.jaw_closed_max < self.jaw_release < self.jaw_open_min <= self.jaw_open_angle <= upper:
            raise ValueError(
                f"{name}.jaw_closed_max / jaw_release / jaw_open_min / jaw_open_angle: "
                f"expected 0 <= closed < release < open_min <= open_angle <= {upper} rad, got "
                f"{self.jaw_closed_max!r} / {self.jaw_release!r} / {self.jaw_open_min!r} / "
                f"{self.jaw_open_angle!r}"
            )
        # Jaw tip to the object at the closing: past a centimetre the fingers close beside it.
        Range(1e-4, 0.01, "m").check(f"{name}.grasp_tolerance", self.grasp_tolerance)


@dataclass
class PsmGauzeRetrieveConfig(PsmGraspConfig):
    """psm-gauze-retrieve; the reach fields as PsmReachConfig (goal_height is not used), then the grasp."""

    lift_height: list[float] = field(default_factory=lambda: [0.03, 0.06])  # m, goal above the pad top, uniform

    def validate(self) -> None:
        super().validate()
        lift = np.asarray(Range(1e-3, 0.1, "m").check("PsmGauzeRetrieveConfig.lift_height", list(self.lift_height)))
        if lift.shape != (2,) or not 0.0 < lift[0] <= lift[1]:
            raise ValueError(
                f"PsmGauzeRetrieveConfig.lift_height: expected (low, high) with 0 < low <= high (m), "
                f"got {self.lift_height!r}"
            )


def jaw_aperture(jaw: float) -> float:
    """Distance (m) between the fingertips at jaw angle `jaw` (rad): metres like the other components."""
    return 2.0 * kinematics.PSM_JAW_TIP_OFFSET * np.sin(0.5 * max(jaw, 0.0))


def grasp_extras(config: PsmGauzeRetrieveConfig, context_dim: int) -> dict:
    """TaskSpec.extras['grasp'] of a task whose context ends with (jaw aperture, held) and whose first extra
    action is the jaw command: what the ADL grasp channel maps onto (sf_policy.adl.representation)."""
    observation_dim = 3 + context_dim
    return {
        "aperture_index": observation_dim - 2,
        "held_index": observation_dim - 1,
        "jaw_action_index": 3,
        "open_aperture": float(jaw_aperture(config.jaw_open_angle)),
        "jaw_open_angle": float(config.jaw_open_angle),
    }


def gauze_retrieve_spec(name: str, config: PsmGauzeRetrieveConfig):
    return psm_spec(
        name,
        config,
        context_dim=CONTEXT_DIM,
        extra_action_bounds=JAW_ACTION_BOUNDS,
        extras={
            "context": "goal - gauze (m, 3), jaw aperture at the fingertips (m), held (0 or 1)",
            "extra_action": "jaw command in [-1, 1] (<= 0 closed, 1 open)",
            "grasp": grasp_extras(config, CONTEXT_DIM),
        },
    )


class GauzeRetrieveTaskSystem(PsmSceneTaskSystem):
    context_dim = CONTEXT_DIM

    def subgoal(self, own_context, tip, gauze, goal, held):
        return [g - (z - t) for g, z, t in zip(goal, gauze, tip)] if held else gauze

    def terms(self, own_context, tip, jaw, gauze, goal, held, distance):
        to_goal = [g - z for g, z in zip(goal, gauze)]
        lift = smallvec.norm(np.array(to_goal))  # |gauze - goal|: negated components, the same squares
        # Until the grasp the sub-goal is the gauze, so `distance` is |tip - gauze|.
        progress = lift if held else lift + distance
        return [*to_goal, jaw_aperture(jaw), float(held)], held and lift < self.config.success_threshold, progress


class PsmGauzeRetrieveTask(PsmSceneTask):
    name = "psm-gauze-retrieve"
    extra_actions = ("jaw",)
    system_class = GauzeRetrieveTaskSystem

    def make_task_system(self, station):
        scene = self.plant_config.scene
        tray = np.asarray(scene.tray_xyz, float)
        half_pad = 0.5 * np.asarray(PAD_SIZE_XY)
        half_height = 0.5 * TARGETS[scene.target]().size[2]
        rest_on_pad, rest_on_table = scene.pad_top_z + half_height, float(scene.table_top_xyz[2]) + half_height

        def rest_height(xy):  # where a released gauze comes to lie
            return rest_on_pad if np.all(np.abs(np.asarray(xy) - tray[:2]) <= half_pad) else rest_on_table

        return self.system_class(
            self.config, station.X_W_psm_rcm, terminal_boxes=0, other_boxes=1, grasping=True, rest_height=rest_height
        )

    def _reset(self, rng, target_yaw=None):
        c = self.config
        scene = self.plant_config.scene
        start_tip = np.asarray(c.start_tip_xyz, float) + rng.uniform(-c.start_noise, c.start_noise, 3)
        gauze = np.array([*rng.uniform(self.gauze_low, self.gauze_high), self.gauze_z])
        goal = np.array([*rng.uniform(self.gauze_low, self.gauze_high), scene.pad_top_z + rng.uniform(*c.lift_height)])
        pad = np.array(
            [
                scene.tray_xyz[0],
                scene.tray_xyz[1],
                scene.pad_top_z - 0.5 * PAD_THICKNESS,
                0.5 * PAD_SIZE_XY[0],
                0.5 * PAD_SIZE_XY[1],
                0.5 * PAD_THICKNESS,
                0.0,
            ]
        )
        self.start_episode(rng, start_tip, goal, gauze, [pad], target_yaw)

    def jaw(self) -> float:
        """Measured jaw angle (rad), privileged."""
        station = self.station
        return float(station.GetOutputPort("psm_jaw_measured").Eval(station.GetMyContextFromRoot(self.context))[0])


class PsmGauzeRetrieveOracle:
    """Open the jaw, come down onto the gauze from above, close the jaw, carry the gauze to the goal with the
    jaw closed. Privileged: the true tip, jaw, gauze, goal and held flag."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        task, c = self.task, self.task.config
        tip, gauze, goal = task.jaw_tip(), task.gauze(), task.goal()
        if task.task_state()["held"] > 0.5:
            return self._step(goal - (gauze - tip) - tip, -1.0)
        above = gauze + np.array([0.0, 0.0, ORACLE_APPROACH_HEIGHT])
        if np.linalg.norm(tip[:2] - gauze[:2]) > 5e-4:
            return self._step(above - tip, 1.0)  # to above the gauze, jaw opening
        if np.linalg.norm(tip - gauze) > 0.5 * c.grasp_tolerance or not self.ready_to_close():
            return self._step(gauze - tip, 1.0)
        return self._step(np.zeros(3), -1.0)

    def ready_to_close(self) -> bool:
        return self.task.jaw() >= self.task.config.jaw_open_min

    def extra_actions(self) -> list:
        """Action components after the jaw command."""
        return []

    def _step(self, move, jaw_command: float) -> np.ndarray:
        spec = self.task.spec
        action = np.concatenate((self.gain * move, [jaw_command], self.extra_actions()))
        return np.clip(action, spec.low, spec.high)
