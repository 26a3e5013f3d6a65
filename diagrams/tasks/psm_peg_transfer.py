"""PSM peg transfer (SurRoL PegTransfer): a block sits over a peg of the peg board; lift it off its peg, carry
it over the pegs and drop it onto a peg on the board's other side.

Scene: SurRoL's peg board where the tray stands (dvrk_drake.urdf_builder: PEG_BOARD_SIZE, twelve square pegs
PEG_SIZE at PEG_XY, two sides of six). The block (BLOCK_SIZE, a square ring around a BLOCK_HOLE hole) starts
seated over a random peg of the y < 0 side at a random yaw within ±`block_yaw_range`; the goal is where it
sits over a random peg of the y > 0 side. One block: SurRoL's other three are distractors.

Grasp: psm_scene's attach rule, as psm-gauze-retrieve (the jaw closing with the tip within `grasp_tolerance`
of the block's grasp point attaches it; opening the jaw past `jaw_release` drops it). The grasp point
(`grasp_offset`) is the middle of the wall the fingers open across on the instrument's side of the peg,
`GRASP_HEIGHT` above the block's centre. The tool touching the board or a peg is a contact (counted,
penalised); the held block touching a peg, or pressed more than `BOARD_TOLERANCE` into the board, ends the
episode as a failure (psm_scene's `target_contact`, analytic in both modes, swept over the step). A released
block drops down its peg when a peg stands in its hole, onto a peg's top when its wall is over one, else
onto the board (or the table).

Observation (8) as psm-gauze-retrieve: jaw tip - the tip's current sub-goal (m, world; the grasp point until
the block is held, then the point that puts the held block on the goal), then context (5): goal - block (m),
the jaw's aperture at the fingertips (m), held (0 or 1). Action (4): the tip increment (3, m) and the jaw
command in [-1, 1]. Reward: dense -(|tip - grasp point| + |block - goal|) until held, then -|block - goal|;
sparse -1 until success; both minus `collision_penalty` on a step with contact. Success: the block's centre
within `success_threshold` (5 mm) of the goal peg's axis and within `height_tolerance` (4 mm) of its seated
height, held or not, the episode not failed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector

from diagrams.tasks.psm_gauze_retrieve import (
    JAW_ACTION_BOUNDS,
    GauzeRetrieveTaskSystem,
    PsmGauzeRetrieveOracle,
    PsmGauzeRetrieveTask,
    PsmGraspConfig,
    grasp_extras,
    jaw_aperture,
)
from diagrams.tasks.psm_scene import SWEEP_SAMPLES
from diagrams.tasks.spec import psm_spec
from dvrk_drake import kinematics, smallvec
from dvrk_drake.contact import peg_board_geometries
from dvrk_drake.plant import SceneConfig
from dvrk_drake.urdf_builder import BLOCK_HOLE, BLOCK_SIZE, PEG_BOARD_SIZE, PEG_SIZE, PEG_XY, PEGS_PER_SIDE
from dvrk_drake.validation import Range

CONTEXT_DIM = 5
BLOCK_HALF_HEIGHT = 0.5 * BLOCK_SIZE[2]
BLOCK_OUTER_HALF = 0.5 * BLOCK_SIZE[0]
WALL_CENTRE = 0.25 * (BLOCK_SIZE[0] + BLOCK_HOLE)  # m from the block's axis to the middle of a wall
# The jaw tip grasps this far above the block's centre (SurRoL's approach: its control point 3 mm + the 10.2 mm
# jaw above the block's centre).
GRASP_HEIGHT = 0.003
# A square peg as the disc around it, so the block's yaw does not matter; a block whose hole keeps that disc
# inside sits over the peg (2.5 mm of play less the corners: 1.9 mm).
PEG_RADIUS = 0.5 * math.hypot(PEG_SIZE[0], PEG_SIZE[1])
SEAT_PLAY = 0.5 * BLOCK_HOLE - PEG_RADIUS
# A held block pressed further than this (m) into the board passes into it.
BOARD_TOLERANCE = 0.001
_ALONG = np.linspace(0.0, 1.0, SWEEP_SAMPLES)[:, None]
# Oracle: the waypoints above the block and the goal put the jaw tip this far above the block's seated centre
# (SurRoL's 45 mm for its control point, 10.2 mm above the tip): the carried block's bottom clears the pegs by
# 5.8 mm.
ORACLE_ABOVE_HEIGHT = 0.045 - kinematics.PSM_JAW_TIP_OFFSET
ORACLE_JAW_OPEN = 0.6  # jaw command: 0.48 rad, past jaw_open_min, the inner finger off the peg
ORACLE_ALIGNED = 5e-4  # m, horizontal distance at which a waypoint above a point counts as reached


@dataclass
class PsmPegTransferConfig(PsmGraspConfig):
    """psm-peg-transfer; the reach fields as PsmReachConfig (goal_height and gauze_margin are not used),
    success_threshold the horizontal tolerance, the grasp as PsmGraspConfig, then the block."""

    max_episode_steps: int = 150
    height_tolerance: float = 0.004  # m, the block's centre to its seated height at success (SurRoL's 4 mm)
    block_yaw_range: float = np.pi / 6  # rad: the block's yaw is uniform in ±this (SurRoL's ±30°)

    def validate(self) -> None:
        super().validate()
        # Up to half the block's height: past it a block resting on a peg's top would count as seated.
        Range(1e-4, BLOCK_HALF_HEIGHT, "m").check("PsmPegTransferConfig.height_tolerance", self.height_tolerance)
        # The ring looks the same a quarter turn on.
        Range(0.0, 0.25 * np.pi, "rad").check("PsmPegTransferConfig.block_yaw_range", self.block_yaw_range)


def peg_transfer_spec(name: str, config: PsmPegTransferConfig):
    return psm_spec(
        name,
        config,
        context_dim=CONTEXT_DIM,
        extra_action_bounds=JAW_ACTION_BOUNDS,
        extras={
            "context": "goal - block (m, 3), jaw aperture at the fingertips (m), held (0 or 1)",
            "extra_action": "jaw command in [-1, 1] (<= 0 closed, 1 open)",
            "grasp": grasp_extras(config, CONTEXT_DIM),
        },
    )


def peg_board_boxes(scene: SceneConfig) -> np.ndarray:
    """The board and its pegs as contact boxes [centre 3, half sizes 3, yaw] (world), board first."""
    base = np.asarray(scene.peg_board_xyz, float)
    board = [*base[:2], base[2] + 0.5 * PEG_BOARD_SIZE[2], *(0.5 * np.asarray(PEG_BOARD_SIZE)), 0.0]
    peg_z = scene.peg_board_top_z + 0.5 * PEG_SIZE[2]
    pegs = [[base[0] + x, base[1] + y, peg_z, *(0.5 * np.asarray(PEG_SIZE)), 0.0] for x, y in PEG_XY]
    return np.array([board] + pegs)


def grasp_offset(block_yaw: float, opening_axis, towards) -> np.ndarray:
    """World offset (m) of the block's grasp point from its centre: the middle of the wall whose outward normal
    lies nearest the fingers' opening axis (xy) on the side of `towards` (xy, from the block), GRASP_HEIGHT up."""
    axis = np.asarray(opening_axis, float)[:2]
    if np.dot(axis, towards) < 0.0:
        axis = -axis
    quarter = 0.5 * np.pi
    facing = math.atan2(axis[1], axis[0])
    normal = block_yaw + quarter * round((facing - block_yaw) / quarter)
    return np.array([WALL_CENTRE * math.cos(normal), WALL_CENTRE * math.sin(normal), GRASP_HEIGHT])


class PegBoard:
    """The peg board of `scene` against a block of yaw `yaw` (rad): where its pegs stand in the block's frame,
    whether a carried block touches it, where a released one comes to rest."""

    def __init__(self, scene: SceneConfig):
        base = np.asarray(scene.peg_board_xyz, float)
        self.xy, self.half = base[:2], 0.5 * np.asarray(PEG_BOARD_SIZE[:2])
        self.top = scene.peg_board_top_z
        self.peg_top = self.top + PEG_SIZE[2]
        self.table_top = float(scene.table_top_xyz[2])
        self.pegs = base[:2] + np.asarray(PEG_XY)  # (12, 2), world

    def pegs_in_block_frame(self, yaw: float, xy) -> np.ndarray:
        """The pegs' axes (..., 12, 2) in the frame of the block centred at `xy` (..., 2)."""
        c, s = math.cos(yaw), math.sin(yaw)
        d = self.pegs - np.asarray(xy, float)[..., None, :]
        return np.stack((c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0]), axis=-1)

    def block_touches(self, yaw: float, previous, current) -> bool:
        """Whether the block carried from `previous` to `current` (centres, world) touches a peg or passes
        more than BOARD_TOLERANCE into the board."""
        points = np.asarray(previous) + _ALONG * (np.subtract(current, previous))
        pegs = self.pegs_in_block_frame(yaw, points[:, :2])
        bottom = points[:, 2] - BLOCK_HALF_HEIGHT
        beside_peg = np.any(under_wall(pegs), axis=1) & (bottom < self.peg_top)
        over_board = np.all(np.abs(points[:, :2] - self.xy) <= self.half, axis=1)
        into_board = over_board & (bottom < self.top - BOARD_TOLERANCE)
        return bool(np.any(beside_peg | into_board))

    def drop_height(self, yaw: float, position) -> float:
        """Where (world z of its centre) the block released at `position` comes to rest."""
        pegs = self.pegs_in_block_frame(yaw, position[:2])
        if np.any(in_hole(pegs)):
            return self.top + BLOCK_HALF_HEIGHT  # slides down its peg
        if np.any(under_wall(pegs)):
            return self.peg_top + BLOCK_HALF_HEIGHT
        if np.all(np.abs(np.asarray(position[:2]) - self.xy) <= self.half):
            return self.top + BLOCK_HALF_HEIGHT
        return self.table_top + BLOCK_HALF_HEIGHT


def block_seated(config, to_goal) -> bool:
    """Success's test of goal - block (m, world): within `success_threshold` of the goal peg's axis and
    `height_tolerance` of its seated height."""
    return math.hypot(to_goal[0], to_goal[1]) < config.success_threshold and abs(to_goal[2]) < config.height_tolerance


class PegTransferTaskSystem(GauzeRetrieveTaskSystem):
    """The gauze task's system with the block's grasp point, its drop and its contact with the pegs."""

    context_dim = CONTEXT_DIM

    def __init__(self, config, X_W_psm_rcm, scene: SceneConfig, **kwargs):
        super().__init__(config, X_W_psm_rcm, **kwargs)
        self._block = self.DeclareNumericParameter(BasicVector(np.zeros(4)))  # yaw, grasp offset (3, world)
        self.board = PegBoard(scene)

    def set_block(self, context, yaw: float, offset) -> None:
        own = self.GetMyMutableContextFromRoot(context)
        own.get_mutable_numeric_parameter(self._block).SetFromVector([yaw, *offset])

    def grasp_point(self, own_context, gauze):
        offset = own_context.get_numeric_parameter(self._block).value().tolist()[1:]
        return [g + o for g, o in zip(gauze, offset)]

    def subgoal(self, own_context, tip, gauze, goal, held):
        return super().subgoal(own_context, tip, gauze, goal, held) if held else self.grasp_point(own_context, gauze)

    def terms(self, own_context, tip, jaw, gauze, goal, held, distance):
        to_goal = [g - z for g, z in zip(goal, gauze)]
        place = smallvec.norm(np.array(to_goal))
        # Until the grasp the sub-goal is the grasp point, so `distance` is |tip - grasp point|.
        progress = place if held else place + distance
        return [*to_goal, jaw_aperture(jaw), float(held)], block_seated(self.config, to_goal), progress

    def _yaw(self, own_context) -> float:
        return own_context.get_numeric_parameter(self._block).value()[0]

    def pegs_in_block_frame(self, own_context, xy) -> np.ndarray:
        """The pegs' axes (..., 12, 2) in the frame of the block centred at `xy` (..., 2)."""
        return self.board.pegs_in_block_frame(self._yaw(own_context), xy)

    def target_contact(self, own_context, previous, current):
        return self.board.block_touches(self._yaw(own_context), previous, current)

    def drop_height(self, own_context, position):
        return self.board.drop_height(self._yaw(own_context), position)


def in_hole(pegs) -> np.ndarray:
    """Per peg axis (block frame, (..., 2)): whether the peg stands in the block's hole clear of its walls."""
    return np.max(np.abs(pegs), axis=-1) <= SEAT_PLAY


def under_wall(pegs) -> np.ndarray:
    """Per peg axis (block frame): whether the peg's column meets the block's walls."""
    outside = np.maximum(np.abs(pegs) - BLOCK_OUTER_HALF, 0.0)
    return (np.sqrt(np.sum(outside * outside, axis=-1)) < PEG_RADIUS) & ~in_hole(pegs)


class PsmPegTransferTask(PsmGauzeRetrieveTask):
    name = "psm-peg-transfer"
    scene_target = "block"
    system_class = PegTransferTaskSystem

    def scene_config(self):
        return SceneConfig(target=self.scene_target, include_tray=False, include_peg_board=True)

    def fixed_geometries(self, station):
        return peg_board_geometries(station)

    def make_task_system(self, station):
        scene = self.plant_config.scene
        self.board_boxes = peg_board_boxes(scene)
        self.seated_z = scene.peg_board_top_z + BLOCK_HALF_HEIGHT
        return self.system_class(
            self.config,
            station.X_W_psm_rcm,
            scene,
            terminal_boxes=0,
            other_boxes=len(self.board_boxes),
            grasping=True,
        )

    def seated(self, peg: int) -> np.ndarray:
        """The block's centre sitting over peg `peg` (an index into PEG_XY), world."""
        return np.array([*self.board_boxes[1 + peg, :2], self.seated_z])

    def _reset(self, rng):
        c = self.config
        start_tip = np.asarray(c.start_tip_xyz, float) + rng.uniform(-c.start_noise, c.start_noise, 3)
        block = self.seated(int(rng.integers(PEGS_PER_SIDE, len(PEG_XY))))
        goal = self.seated(int(rng.integers(0, PEGS_PER_SIDE)))
        yaw = float(rng.uniform(-c.block_yaw_range, c.block_yaw_range))
        self.start_episode(rng, start_tip, goal, block, self.board_boxes, target_yaw=yaw)
        # The fingers open across the jaw frame's y axis; the instrument comes from its remote centre's side.
        towards = self.X_W_psm_rcm.translation()[:2] - block[:2]
        self.task_system.set_block(self.context, yaw, grasp_offset(yaw, self.jaw_rotation_W.matrix()[:, 1], towards))

    def grasp_point(self) -> np.ndarray:
        """Where the jaw tip grasps the block (world), privileged."""
        system = self.task_system
        return np.array(system.grasp_point(system.GetMyContextFromRoot(self.context), self.gauze().tolist()))


class PsmPegTransferOracle(PsmGauzeRetrieveOracle):
    """SurRoL's six waypoints, each step to the current one: above the grasp point (jaw half open), down to
    it, close the jaw, lift, over the goal peg keeping the grasp's offset, open the jaw (the block drops onto
    the peg). Which waypoint is current follows from the state. Privileged: the true tip, jaw, block, goal,
    grasp point and held flag."""

    def act(self, observation) -> np.ndarray:
        task = self.task
        tip, block, goal = task.jaw_tip(), task.gauze(), task.goal()
        above = goal[2] + ORACLE_ABOVE_HEIGHT
        if task.task_state()["held"] > 0.5:
            if np.linalg.norm(block[:2] - goal[:2]) <= ORACLE_ALIGNED:
                return self._step(np.zeros(3), ORACLE_JAW_OPEN)
            if tip[2] < above - ORACLE_ALIGNED:
                return self._step(np.array([0.0, 0.0, above - tip[2]]), -1.0)
            over_goal = np.array([*(goal[:2] + tip[:2] - block[:2]), above])
            return self._step(over_goal - tip, -1.0)
        grasp = task.grasp_point()
        if np.linalg.norm(tip[:2] - grasp[:2]) > ORACLE_ALIGNED:
            return self._step(np.array([grasp[0], grasp[1], above]) - tip, ORACLE_JAW_OPEN)
        if np.linalg.norm(tip - grasp) > 0.5 * task.config.grasp_tolerance or not self.ready_to_close():
            return self._step(grasp - tip, ORACLE_JAW_OPEN)
        return self._step(np.zeros(3), -1.0)
