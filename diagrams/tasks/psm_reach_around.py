"""PSM reach around a no-go volume: reach 5 mm above the gauze while a wall of tissue stands
between the start and the gauze; touching it ends the episode as a failure and is penalised.

The wall is a box standing on the pad, `wall_height` tall, across the horizontal line from the start to
the gauze at `wall_fraction` of its length (the gauze at least `min_goal_distance` from the start). The
straight step at the goal (the one-step greedy rule: a = clip(goal - tip) to the bound) descends into it;
going over the wall and then down reaches the gauze. The instrument's shaft leans towards the RCM, so at
some placements the shaft (or wrist) of a tool at the goal would stand in the wall: the reset redraws the
gauze until the instrument at the goal is at least `GOAL_CLEARANCE` off the wall, measured on the
instrument's collision geometry (dvrk_drake.contact.GeometryProbe), so every episode can be solved.

Observation (8): jaw tip - goal (m, world), then context (5): jaw tip - the wall's top centre (m) and the
wall's half width along its face (m, world xy; the wall's orientation and extent). Action: the tip increment (3, m).
Reward: dense -|tip - goal|, sparse -1 until success; both minus `collision_penalty` on a step that
touches the wall. Success: within `success_threshold` of the goal, never having touched the wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from diagrams.tasks.psm_scene import PsmSceneConfig, PsmSceneTask, PsmSceneTaskSystem
from diagrams.tasks.spec import psm_spec
from dvrk_drake.contact import GeometryProbe
from dvrk_drake.validation import Range, check_fields

CONTEXT_DIM = 5
_PLACEMENT_TRIES = 1000
# The oracle passes this far (m) over the wall's top, beyond the tool radius.
ORACLE_CLEARANCE = 0.004
# The instrument (shaft, wrist, fingers) at the goal keeps at least this far (m) off the wall.
GOAL_CLEARANCE = 0.004


# The wall and the gauze on the tray pad (about 10 cm across): a millimetre to the pad's size.
WALL_RANGES = {
    "min_goal_distance": Range(1e-3, 0.1, "m"),
    "wall_height": Range(1e-3, 0.1, "m"),
    "wall_width": Range(1e-3, 0.1, "m"),
    "wall_thickness": Range(1e-3, 0.05, "m"),
}


@dataclass
class PsmReachAroundConfig(PsmSceneConfig):
    """psm-reach-around; the reach fields as PsmReachConfig (paper C.2), the wall as below (own values)."""

    min_goal_distance: float = 0.035  # m, horizontal start -> gauze
    wall_fraction: float = 0.6  # of the horizontal start -> gauze line, where the wall stands
    wall_height: float = 0.045  # m above the pad top (the start is 64 mm above it)
    wall_width: float = 0.040  # m across the line
    wall_thickness: float = 0.006  # m along the line

    def validate(self) -> None:
        super().validate()
        check_fields(self, "PsmReachAroundConfig", WALL_RANGES)
        if not 0.0 < self.wall_fraction < 1.0:
            raise ValueError(
                f"PsmReachAroundConfig.wall_fraction: expected a fraction in (0, 1), got {self.wall_fraction!r}"
            )
        # The goal's column must stay clear of the wall, or the task has no solution.
        gap = (1.0 - self.wall_fraction) * self.min_goal_distance - 0.5 * self.wall_thickness
        if gap <= self.tool_radius:
            raise ValueError(
                f"PsmReachAroundConfig.wall_fraction / min_goal_distance: the wall stands {gap:.4f} m "
                f"from the gauze's column, expected more than tool_radius {self.tool_radius} m"
            )


def reach_around_spec(name: str, config: PsmReachAroundConfig):
    return psm_spec(
        name,
        config,
        context_dim=CONTEXT_DIM,
        extras={
            "context": "tip - wall top centre (m, 3), wall half width along its face (m, xy)",
            # The ADL obstacle channel's robot side: the wall's base centre stands wall_height below its top.
            "obstacle": {"top_index": 3, "base_offset": (0.0, 0.0, -float(config.wall_height))},
        },
    )


class ReachAroundTaskSystem(PsmSceneTaskSystem):
    context_dim = CONTEXT_DIM

    def subgoal(self, own_context, tip, gauze, goal, held):
        return goal

    def terms(self, own_context, tip, jaw, gauze, goal, held, distance):
        cx, cy, cz, _, half_width, half_height, yaw = self._box_rows(own_context)[0]
        # Tip - the wall's top centre, then its half width along its face: metres like the rest (the env
        # scales all components by one state_scale).
        context = [tip[0] - cx, tip[1] - cy, tip[2] - (cz + half_height)]
        context += [half_width * -np.sin(yaw), half_width * np.cos(yaw)]
        return context, distance < self.config.success_threshold, distance


class PsmReachAroundTask(PsmSceneTask):
    name = "psm-reach-around"

    def obstacle_sizes(self):
        c = self.config
        return [(c.wall_thickness, c.wall_width, c.wall_height)]

    def _build(self, builder):
        super()._build(builder)
        self.probe = GeometryProbe(self.plant_config)  # the goal's clearance at reset

    def make_task_system(self, station):
        return ReachAroundTaskSystem(self.config, station.X_W_psm_rcm, terminal_boxes=1, other_boxes=0)

    def _reset(self, rng):
        c = self.config
        start_tip = np.asarray(c.start_tip_xyz, float) + rng.uniform(-c.start_noise, c.start_noise, 3)
        for _ in range(_PLACEMENT_TRIES):
            gauze_xy = rng.uniform(self.gauze_low, self.gauze_high)
            if np.linalg.norm(gauze_xy - start_tip[:2]) < c.min_goal_distance:
                continue
            gauze = np.array([*gauze_xy, self.gauze_z])
            goal = gauze + np.array([0.0, 0.0, c.goal_height])
            wall = self.wall_between(start_tip, gauze)
            X_W_wall = RigidTransform(RollPitchYaw(0.0, 0.0, wall[6]), wall[:3])
            if self.probe.obstacle_distances(self.start_joints(goal), [X_W_wall])[0] >= GOAL_CLEARANCE:
                break
        else:
            raise ValueError(
                f"PsmReachAroundConfig.min_goal_distance: {c.min_goal_distance} m leaves no gauze position on the "
                f"pad at least {GOAL_CLEARANCE} m from the wall"
            )
        self.start_episode(rng, start_tip, goal, gauze, [wall])

    def wall_between(self, start_tip, gauze) -> np.ndarray:
        """The wall [centre 3, half sizes 3, yaw] across the horizontal line start -> gauze."""
        c = self.config
        along = gauze[:2] - start_tip[:2]
        normal = along / np.linalg.norm(along)
        centre = np.array(
            [*(start_tip[:2] + c.wall_fraction * along), self.plant_config.scene.pad_top_z + 0.5 * c.wall_height]
        )
        return np.concatenate((centre, 0.5 * np.array(self.obstacle_sizes()[0]), [np.arctan2(normal[1], normal[0])]))


class PsmReachAroundOracle:
    """Over the wall, then down: steps (clipped to the bound) to above the goal at the wall's top plus the
    tool radius and a clearance, then to the goal. Privileged: the true tip, goal and wall."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        task = self.task
        tip, goal, wall = task.jaw_tip(), task.goal(), task.boxes()[0]
        safe_z = wall[2] + wall[5] + task.config.tool_radius + ORACLE_CLEARANCE
        target = goal
        if np.linalg.norm(tip[:2] - goal[:2]) > 5e-4:
            target = np.array([goal[0], goal[1], max(safe_z, goal[2])])
        return np.clip(self.gain * (target - tip), task.spec.low, task.spec.high)
