"""What the harder PSM tasks share: no-go volumes, the jaw, a grasp rule and measured contact.

    action (3 [+ jaw [+ yaw]]) -> [tip increment, yaw increment] -> PsmCartesianIK -> SafetyFilter
                                    -> station.psm_position_command
                          [jaw command in [-1, 1]] -> clip to [0, 1] x jaw_open_angle -> station.psm_jaw_command
    station.psm_position_measured, psm_jaw_measured [, geometry_query] -> PsmSceneTaskSystem
                                    -> observation, reward, signals
    task.target_position (the gauze, carried when held) -> station.scene_target_position

Contact with the task's boxes (a no-go volume, the tray pad, a peg), once per control period:

* multibody mode: measured by Drake. The station is a ``dvrk_drake.contact.ContactStation``, whose
  ``geometry_query`` output (SceneGraph's QueryObject) feeds the task system; at its tick the instrument's
  collision geometry (shaft, wrist, fingers) touches a box when their signed distance is at most 0, the
  box being the no-go box's scene-part geometry or, for a box after the drawn ones, the fixed scene's
  collision geometry (`PsmSceneTask.fixed_geometries`: the tray's plate, pad and walls, or the peg board
  and its pegs), in one query over the pairs the station lets through its collision
  filters (the instrument against everything else). The plant applies no contact forces (the collision
  geometry is SceneGraph's, not the plant's), so the arm moves as it did without collision geometry.
* kinematic mode (and any station without ``geometry_query``): analytic, the same parts
  (``dvrk_drake.instrument_contact``): the shaft (radius `shaft_radius`), the wrist and both fingers
  (`tool_radius`) as segments from the measured joints and jaw, each touching a box when its exact distance
  to it is below its radius. The task system sweeps the parts' ends on straight lines from where the last
  step left them to where this one does (`SWEEP_SAMPLES` positions) against each box. With
  ``instrument_contact='distal'`` the analytic check is the earlier one: a vertical capsule of radius
  `tool_radius` from the jaw tip to `tool_length` above it, swept the same way.

The boxes are scene parts (SceneConfig.obstacle_sizes), so the Meshcat page shows them.

Grasp rule (SurRoL's attach rule, kinematic in both modes): the object (gauze, needle or block, the
scene's target) attaches when the jaw closes (from at least `jaw_open_min` to at most `jaw_closed_max`)
with the jaw tip within `grasp_tolerance` of its grasp point (`grasp_point`: its centre, or a block's
wall) and whatever `can_grasp` adds (e.g. the jaw's alignment), keeps its offset to the tip while held,
and is released when the jaw opens past `jaw_release`; a released object drops onto what is below it
(`drop_height`: the pad or the table, a peg). The target is not a contact body for the tool: the fingers
closing on it are the grasp, not a contact event. A held object that would pass into the scene
(`target_contact`, analytic in both modes: a block against a peg) touches it: the step is a contact and
the episode ends as a failure.

Task signals: [observation..., reward, distance, success, in_view, collision, contacts, failed, held].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import BasicVector
from pydrake.systems.primitives import Demultiplexer, MatrixGain, Saturation

from diagrams.compose import add_psm_cartesian_control, hold_other_inputs
from diagrams.tasks.config import PsmReachConfig
from diagrams.tasks.psm_reach import PAD_SIZE_XY, PsmReachTask, psm_task_scenario
from diagrams.tasks.systems import SIGNAL_FIELDS, jaw_tip_in_world
from dvrk_drake import kinematics, smallvec
from dvrk_drake.contact import (
    MeasuredContact,
    box_of,
    make_contact_station,
    part_geometry,
    tray_geometries,
)
from dvrk_drake.instrument_contact import FINGER_RADIUS, psm_instrument_points, swept_parts_touch_boxes
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import TARGETS, PlantConfig, SceneConfig
from dvrk_drake.station import GEOMETRY_QUERY
from dvrk_drake.validation import Range, check_fields

EXTRA_SIGNALS = ("collision", "contacts", "failed", "held")
REWARDS = ("dense", "sparse")
# Capsule positions per control period in the contact sweep: a full 6.9 mm step in 1.7 mm pieces, under
# the smallest box half-thickness (3 mm) plus the tool radius, so a step cannot pass through a box.
SWEEP_SAMPLES = 5
CAPSULE_SAMPLES = 4
# The task system ticks this far into each control period: after the kinematic station's sample (P/2)
# and the multibody plant's last step of the period, so it sees where the step ended.
TASK_TICK_FRACTION = 0.9
_ALONG = np.linspace(0.0, 1.0, SWEEP_SAMPLES)[:, None]
_UP = np.linspace(0.0, 1.0, CAPSULE_SAMPLES)
_STATE = {
    "previous_tip": slice(0, 3),
    "gauze": slice(3, 6),
    "held": 6,
    "failed": 7,
    "contacts": 8,
    "collision": 9,
    "previous_jaw": 10,
    "offset": slice(11, 14),
    # The instrument's points (psm_instrument_points, world) where the last step ended: 5 x 3.
    "previous_instrument": slice(14, 29),
}
_STATE_SIZE = 29
_HELD, _FAILED, _CONTACTS, _COLLISION, _PREVIOUS_JAW = (
    _STATE[name] for name in ("held", "failed", "contacts", "collision", "previous_jaw")
)
_BOX_SIZE = 7  # centre (3), half sizes (3), yaw
# Far above the float rounding of capsule_touches_box's bound (m): a sweep within it of the radius goes to
# the numpy test.
_ROUNDING_MARGIN = 1e-9


# What a dVRK tool and a task's reward can be: the 8 mm instruments' jaw and wrist (radius 4 mm, about 10 mm
# long) with room to spare; a contact penalty up to 100 per-step rewards.
SCENE_RANGES = {
    "collision_penalty": Range(0.0, 100.0, "reward units"),
    "tool_radius": Range(0.0, 0.01, "m"),
    "tool_length": Range(0.0, 0.05, "m"),
    "shaft_radius": Range(0.0, 0.01, "m"),
}
# How the analytic check sees the instrument: all of it (shaft, wrist, fingers) or its distal capsule alone.
INSTRUMENT_CONTACTS = ("whole", "distal")


@dataclass
class PsmSceneConfig(PsmReachConfig):
    """The fields every harder PSM task adds to PsmReachConfig."""

    reward: str = "dense"  # 'dense' (shaped distance) | 'sparse' (-1 until success)
    collision_penalty: float = 1.0  # subtracted (physical reward units) on each step with contact
    tool_radius: float = 0.003  # m; the wrist as a capsule ('whole'), the distal capsule ('distal')
    tool_length: float = 0.010  # m above the jaw tip: the distal capsule's length ('distal' check only)
    shaft_radius: float = 0.0042  # m; the instrument's shaft (the models' 8.4 mm shaft)
    # 'whole': the shaft, wrist and both fingers from the measured joints and jaw; 'distal': a vertical capsule
    # of tool_radius from the jaw tip to tool_length above it (the check before 'whole'; kept to rerun old results)
    instrument_contact: str = "whole"

    def validate(self) -> None:
        super().validate()
        if self.reward not in REWARDS:
            raise ValueError(f"{type(self).__name__}.reward: expected one of {REWARDS}, got {self.reward!r}")
        if self.instrument_contact not in INSTRUMENT_CONTACTS:
            raise ValueError(
                f"{type(self).__name__}.instrument_contact: expected one of {INSTRUMENT_CONTACTS}, "
                f"got {self.instrument_contact!r}"
            )
        check_fields(self, type(self).__name__, SCENE_RANGES)


def box_distance(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Distance (m) of world points (N, 3) to a yawed box [centre 3, half sizes 3, yaw] (0 inside)."""
    c, s = np.cos(box[6]), np.sin(box[6])
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # columns: the box axes in world
    outside = np.maximum(np.abs((points - box[:3]) @ rotation) - box[3:6], 0.0)
    return np.sqrt(np.einsum("ij,ij->i", outside, outside))


def capsule_sweep(start_tip: np.ndarray, end_tip: np.ndarray, radius: float, length: float) -> np.ndarray:
    """Points on the tool capsule's axis at positions along start_tip -> end_tip. The axis runs from
    `radius` above the tip (so the capsule's lowest point is the tip itself) to `length` above it."""
    tips = start_tip + _ALONG * (end_tip - start_tip)
    points = np.repeat(tips, CAPSULE_SAMPLES, axis=0)
    points[:, 2] += np.tile(min(radius, length) + _UP * (length - min(radius, length)), SWEEP_SAMPLES)
    return points


def capsule_touches_box(start_tip, end_tip, radius: float, length: float, box) -> bool:
    """``min(box_distance(capsule_sweep(start_tip, end_tip, radius, length), box)) < radius`` for tips and
    a box given as floats (3, 3, 7). The sweep's axis points lie in one box-aligned bounding box, whose
    distance to the box bounds theirs from below: a bound clear of the radius decides in float math, and only
    a sweep that may touch runs the numpy test, so its rounding decides as it always has."""
    cx, cy, cz, hx, hy, hz, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    (x0, y0, z0), (x1, y1, z1) = start_tip, end_tip
    u0, v0 = (x0 - cx) * c + (y0 - cy) * s, (y0 - cy) * c - (x0 - cx) * s  # in the box's frame
    u1, v1 = (x1 - cx) * c + (y1 - cy) * s, (y1 - cy) * c - (x1 - cx) * s
    z_low, z_high = min(z0, z1) + min(radius, length) - cz, max(z0, z1) + length - cz
    gap_u = max(min(u0, u1) - hx, -hx - max(u0, u1), 0.0)
    gap_v = max(min(v0, v1) - hy, -hy - max(v0, v1), 0.0)
    gap_z = max(z_low - hz, -hz - z_high, 0.0)
    if gap_u * gap_u + gap_v * gap_v + gap_z * gap_z > (radius + _ROUNDING_MARGIN) ** 2:
        return False
    points = capsule_sweep(np.array(start_tip), np.array(end_tip), radius, length)
    return float(np.min(box_distance(points, np.array(box)))) < radius


class InstrumentSweep:
    """One arm's analytic contact check, as its task config says (`instrument_contact`): the whole instrument's
    parts or the distal capsule, swept over a step. The whole instrument's ends where a step left them are 15
    floats of the task state (NaN before the first step when the start joints are not given)."""

    def __init__(self, config, X_W_rcm: np.ndarray):
        self.config = config
        self._rows = np.asarray(X_W_rcm, dtype=float)[:3].tolist()
        self._radii = (config.shaft_radius, config.tool_radius, FINGER_RADIUS, FINGER_RADIUS)

    def points(self, q, jaw: float) -> list:
        """psm_instrument_points(q, jaw) in the world, the fingers' capsules ending at their tips, as 5 lists of 3
        floats."""
        (r00, r01, r02, t0), (r10, r11, r12, t1), (r20, r21, r22, t2) = self._rows
        return [
            [r00 * x + r01 * y + r02 * z + t0, r10 * x + r11 * y + r12 * z + t1, r20 * x + r21 * y + r22 * z + t2]
            for x, y, z in psm_instrument_points(q, jaw, finger_inset=FINGER_RADIUS)
        ]

    def start(self, q, jaw: float) -> np.ndarray:
        """The 15 state floats for an arm at joints `q` (None: not known) and jaw angle `jaw`."""
        return np.full(15, np.nan) if q is None else np.reshape(self.points(np.asarray(q, float), float(jaw)), -1)

    def touched(self, previous: list, previous_tip, q, jaw: float, tip, boxes: list) -> tuple[list, list | None]:
        """Per box (rows of 7 floats), whether the arm touched it over the step that ended at joints `q`, jaw
        `jaw` and jaw tip `tip`; and the 15 state floats to keep (None for the distal check)."""
        c = self.config
        if c.instrument_contact == "distal":
            return [capsule_touches_box(previous_tip, tip, c.tool_radius, c.tool_length, box) for box in boxes], None
        now = self.points(q, jaw)
        before = now if previous[0] != previous[0] else [previous[k : k + 3] for k in range(0, 15, 3)]
        touched = swept_parts_touch_boxes(before, now, self._radii, boxes, SWEEP_SAMPLES)
        return touched, [value for point in now for value in point]


def jaw_closes_on(config, previous_jaw: float, jaw: float, tip, grasp_point) -> bool:
    """The attach rule's jaw and place (any arm): the jaw closed this step from at least `jaw_open_min` to at
    most `jaw_closed_max`, its tip within `grasp_tolerance` of the object's grasp point."""
    return (
        previous_jaw >= config.jaw_open_min
        and jaw <= config.jaw_closed_max
        and smallvec.norm(np.subtract(tip, grasp_point)) <= config.grasp_tolerance
    )


def jaw_releases(config, jaw: float) -> bool:
    """The attach rule's release: a jaw holding the object opened past `jaw_release`."""
    return jaw > config.jaw_release


def add_jaw_command(builder, station, jaw_open_angle: float, arm: str = "psm"):
    """Jaw command in [-1, 1] -> clip to [0, 1] -> x `jaw_open_angle` -> station.<arm>_jaw_command: at most 0
    closes the jaw, 1 opens it to `jaw_open_angle`. Returns the command's input port."""
    prefix = "" if arm == "psm" else f"{arm}_"
    jaw_clip = builder.AddNamedSystem(f"{prefix}jaw_command_clip", Saturation([0.0], [1.0]))
    jaw_gain = builder.AddNamedSystem(f"{prefix}jaw_command_angle", MatrixGain(np.array([[jaw_open_angle]])))
    builder.Connect(jaw_clip.get_output_port(), jaw_gain.get_input_port())
    builder.Connect(jaw_gain.get_output_port(), station.GetInputPort(f"{arm}_jaw_command"))
    return jaw_clip.get_input_port()


def gauze_range(scene: SceneConfig, margin: float, what: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(low xy, high xy, z) of the target's centre lying on the pad at any yaw, its half extent and
    `margin` from the pad edge."""
    size = TARGETS[scene.target]().size
    half_range = 0.5 * np.asarray(PAD_SIZE_XY) - 0.5 * max(size[:2]) - margin
    if np.any(half_range <= 0):
        raise ValueError(f"{what}.gauze_margin: {margin} m leaves no room on the pad")
    tray = np.asarray(scene.tray_xyz, float)
    return tray[:2] - half_range, tray[:2] + half_range, scene.pad_top_z + 0.5 * size[2]


class PsmSceneTaskSystem(NoWitnessLeafSystem):
    """Observation, reward, success, contact and grasp of a harder PSM task (see the module docstring).

    Inputs ``psm_position_measured`` (6), ``psm_jaw_measured`` (1). Parameters set at reset: ``goal`` (3,
    world; the lift goal or the reach goal) and the boxes (7 each). Discrete state (one periodic update per
    control period): previous tip and jaw, gauze position, held, failed, contact counter, this step's
    contact, the held gauze's offset from the tip. Subclasses define `subgoal` (the tip's current target)
    and `terms`: the trailing observation components, success and progress (the dense reward's distance).
    The per-step work runs on floats (numpy's call overhead dwarfs 3-vector arithmetic); norms and the
    world transform stay numpy's, whose BLAS rounding the observations carry.
    """

    context_dim = 0

    def __init__(
        self,
        config: PsmSceneConfig,
        X_W_psm_rcm: RigidTransform,
        terminal_boxes: int,
        other_boxes: int,
        grasping: bool = False,
        rest_height=None,
    ):
        super().__init__()
        self.config = config
        self.grasping = bool(grasping)
        self.terminal_boxes, self.box_count = int(terminal_boxes), int(terminal_boxes) + int(other_boxes)
        # (xy -> z of a gauze centre resting there), for a released gauze.
        self.rest_height = rest_height
        self._X_W_rcm = X_W_psm_rcm.GetAsMatrix4()
        self.instrument = InstrumentSweep(config, self._X_W_rcm)
        self._tip_scratch = np.eye(4)
        self._q = self.DeclareVectorInputPort("psm_position_measured", 6)
        self._jaw = self.DeclareVectorInputPort("psm_jaw_measured", 1)
        self._goal = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        self._boxes = self.DeclareNumericParameter(BasicVector(np.zeros(max(_BOX_SIZE * self.box_count, 1))))
        # The only group (get_discrete_state_vector()); an int, which pybind takes without a conversion.
        self._state = int(self.DeclareDiscreteState(_STATE_SIZE))
        self._last_tip = (None, None)  # (joint bytes, tip): see _tip
        self.measured_contact: MeasuredContact | None = None
        depends = {self._q.ticket(), self._jaw.ticket(), self.all_parameters_ticket(), self.all_state_ticket()}
        observation_dim = 3 + self.context_dim
        self.DeclareVectorOutputPort(
            "observation",
            observation_dim,
            lambda c, o: o.SetFromVector(self._signals(c)[:observation_dim]),
            prerequisites_of_calc=depends,
        )
        self.DeclareVectorOutputPort(
            "reward", 1, lambda c, o: o.SetAtIndex(0, self._signals(c)[observation_dim]), prerequisites_of_calc=depends
        )
        self.DeclareVectorOutputPort(
            "task_signals",
            observation_dim + len(SIGNAL_FIELDS) + len(EXTRA_SIGNALS),
            lambda c, o: o.SetFromVector(self._signals(c)),
            prerequisites_of_calc=depends,
        )
        self.DeclareVectorOutputPort(
            "target_position", 3, lambda c, o: o.SetFromVector(self._gauze(c)), prerequisites_of_calc=depends
        )
        period = float(config.control_period)
        self.DeclarePeriodicDiscreteUpdateEvent(period, TASK_TICK_FRACTION * period, self._on_tick)

    # -- subclasses ---------------------------------------------------------------------------------
    # tip, gauze, goal: lists of 3 floats (world); held: whether the gauze is held.
    def subgoal(self, own_context, tip, gauze, goal, held: bool) -> list:
        raise NotImplementedError

    def terms(self, own_context, tip, jaw: float, gauze, goal, held: bool, distance: float) -> tuple:
        """(context components (list), success, progress) given `distance`, |tip - subgoal|."""
        raise NotImplementedError

    def can_grasp(self, context, q) -> bool:
        """Whatever the grasp needs beyond the closing jaw and the tip at the object."""
        return True

    def grasp_point(self, own_context, gauze) -> list:
        """Where the jaw tip must be to grasp the object whose centre is at `gauze`: the centre itself."""
        return gauze

    def drop_height(self, own_context, position) -> float:
        """Height (world z) at which an object released at `position` comes to rest."""
        return self.rest_height(position[:2])

    def target_contact(self, own_context, previous, current) -> bool:
        """Whether the held object, carried from `previous` to `current` this step, touches the scene."""
        return False

    def measure_contact(self, contact: MeasuredContact) -> None:
        """Take contact from SceneGraph (input ``geometry_query``) instead of the analytic capsule; one
        contact body of `contact` per box, in the boxes' order. Call before adding the system to a builder."""
        if len(contact.bodies) != self.box_count:
            raise ValueError(f"contact.bodies: expected one per box ({self.box_count}), got {len(contact.bodies)}")
        self.measured_contact = contact
        self._query = self.DeclareAbstractInputPort(GEOMETRY_QUERY, AbstractValue.Make(QueryObject()))

    # -- reset helpers (outside a simulation step) -----------------------------------------------------
    def jaw_tip_in_world(self, q) -> np.ndarray:
        return jaw_tip_in_world(self._X_W_rcm, self._tip_scratch, q)

    def set_episode(self, context, goal_W, gauze_W, boxes, start_tip_W, jaw: float, start_q=None) -> None:
        """The episode's goal, target and boxes, and where the arm starts: its tip, jaw and (for the whole
        instrument's first sweep) joints; without `start_q` the first step's sweep starts where it ends."""
        own = self.GetMyMutableContextFromRoot(context)
        boxes = np.asarray(boxes, dtype=float).reshape(-1)
        if boxes.size != _BOX_SIZE * self.box_count:
            raise ValueError(f"boxes: expected {self.box_count} boxes of {_BOX_SIZE} numbers, got {boxes.size} numbers")
        own.get_mutable_numeric_parameter(self._goal).SetFromVector(np.asarray(goal_W, dtype=float))
        if self.box_count:
            own.get_mutable_numeric_parameter(self._boxes).SetFromVector(boxes)
        state = np.zeros(_STATE_SIZE)
        state[_STATE["previous_tip"]] = start_tip_W
        state[_STATE["gauze"]] = gauze_W
        state[_STATE["previous_jaw"]] = jaw
        state[_STATE["previous_instrument"]] = self.instrument.start(start_q, jaw)
        own.get_mutable_discrete_state(self._state).SetFromVector(state)

    def goal(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_numeric_parameter(self._goal).value())

    def boxes(self, context) -> np.ndarray:
        return self._boxes_of(self.GetMyContextFromRoot(context))

    def state(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_discrete_state(self._state).get_value())

    # -- dynamics -----------------------------------------------------------------------------------
    def _tip(self, q: np.ndarray) -> list:
        """jaw_tip_in_world(q) as floats. The tick and the outputs of one control period mostly see the same
        joints, so the last tip is kept (a pure function of the joints)."""
        key = q.tobytes()
        if key != self._last_tip[0]:
            self._last_tip = (key, self.jaw_tip_in_world(q).tolist())
        return self._last_tip[1]

    def _gauze_of(self, tip, state) -> list:
        if state[_HELD] > 0.5:
            return [t + o for t, o in zip(tip, state[_STATE["offset"]])]
        return state[_STATE["gauze"]]

    def _gauze(self, context) -> list:
        return self._gauze_of(
            self._tip(self._q.Eval(context)), context.get_discrete_state_vector().get_value().tolist()
        )

    def _on_tick(self, context, discrete_state):
        state = context.get_discrete_state_vector().get_value().tolist()
        q = self._q.Eval(context)
        tip = self._tip(q)
        jaw = float(self._jaw.Eval(context)[0])
        instrument = None
        if self.measured_contact is not None:
            touched = list(self.measured_contact.touched(self._query.Eval(context)))
        else:
            touched, instrument = self.instrument.touched(
                state[_STATE["previous_instrument"]],
                state[_STATE["previous_tip"]],
                q,
                jaw,
                tip,
                self._box_rows(context),
            )
        held_contact = (
            self.grasping
            and state[_HELD] > 0.5
            and self.target_contact(context, state[_STATE["gauze"]], self._gauze_of(tip, state))
        )
        contact = any(touched) or held_contact
        state[_COLLISION] = float(contact)
        state[_CONTACTS] += float(contact)
        if any(touched[: self.terminal_boxes]) or held_contact:
            state[_FAILED] = 1.0
        if self.grasping:
            self._grasp(context, state, tip, jaw)
        state[_STATE["previous_tip"]] = tip
        if instrument is not None:
            state[_STATE["previous_instrument"]] = instrument
        state[_PREVIOUS_JAW] = jaw
        discrete_state.set_value(self._state, np.array(state))

    def _grasp(self, context, state, tip, jaw) -> None:
        c = self.config
        held = state[_HELD] > 0.5
        gauze = state[_STATE["gauze"]]
        if (
            not held
            and jaw_closes_on(c, state[_PREVIOUS_JAW], jaw, tip, self.grasp_point(context, gauze))
            and self.can_grasp(context, self._q.Eval(context))
        ):
            state[_HELD] = 1.0
            state[_STATE["offset"]] = [g - t for g, t in zip(gauze, tip)]
        elif held and jaw_releases(c, jaw):
            dropped = self._gauze_of(tip, state)
            state[_HELD] = 0.0
            state[_STATE["gauze"]] = (dropped[0], dropped[1], self.drop_height(context, dropped))
        if state[_HELD] > 0.5:
            state[_STATE["gauze"]] = self._gauze_of(tip, state)

    def _signals(self, context) -> list:
        c = self.config
        state = context.get_discrete_state_vector().get_value().tolist()
        tip = self._tip(self._q.Eval(context))
        jaw = float(self._jaw.Eval(context)[0])
        held = state[_HELD] > 0.5
        gauze = self._gauze_of(tip, state)
        goal = context.get_numeric_parameter(self._goal).value().tolist()
        error = [t - s for t, s in zip(tip, self.subgoal(context, tip, gauze, goal, held))]
        distance = smallvec.norm(np.array(error))
        context_values, success, progress = self.terms(context, tip, jaw, gauze, goal, held, distance)
        success = bool(success) and state[_FAILED] < 0.5
        collision = state[_COLLISION]
        if c.reward == "dense":
            reward = -progress - c.collision_penalty * collision
        else:
            reward = -float(not success) - c.collision_penalty * collision
        return [
            *error,
            *context_values,
            reward,
            distance,
            float(success),
            1.0,
            collision,
            state[_CONTACTS],
            state[_FAILED],
            state[_HELD],
        ]

    def _box_rows(self, own_context) -> list:
        """The boxes as lists of 7 floats."""
        values = own_context.get_numeric_parameter(self._boxes).value().tolist()
        return [values[k : k + _BOX_SIZE] for k in range(0, _BOX_SIZE * self.box_count, _BOX_SIZE)]

    def _boxes_of(self, own_context) -> np.ndarray:
        values = np.asarray(own_context.get_numeric_parameter(self._boxes).value())
        return values[: _BOX_SIZE * self.box_count].reshape(-1, _BOX_SIZE)


class PsmSceneTask(PsmReachTask):
    """Base of the harder PSM tasks: the station with no-go boxes, the jaw and a PsmSceneTaskSystem.

    Subclasses give `obstacle_sizes()` (full sizes (m) of the no-go boxes the scene draws),
    `make_task_system(station)`, `extra_actions` (the action components after the tip increment: 'jaw',
    then 'yaw', the IK's yaw increment), `scene_target` (SceneConfig.target) and `_reset(rng)`, which calls
    `start_episode` with every contact box: the drawn ones first, in order; a scene other than the tray's
    overrides `scene_config()` and `fixed_geometries(station)`."""

    extra_actions: tuple = ()
    scene_target = "gauze"

    def __init__(self, config=None, meshcat=None, station_factory=None):
        self._failure_step = None  # the step of this episode that touched a no-go volume
        # A simulated station with SceneGraph's query output, for measured contact in multibody mode.
        super().__init__(config, meshcat, station_factory or make_contact_station)

    def obstacle_sizes(self) -> list:
        return []

    def make_task_system(self, station) -> PsmSceneTaskSystem:
        raise NotImplementedError

    def scene_config(self) -> SceneConfig:
        """The scene: the tray, the target and the drawn no-go boxes."""
        return SceneConfig(
            target=self.scene_target,
            include_tray=True,
            obstacle_sizes=[list(map(float, size)) for size in self.obstacle_sizes()],
        )

    def fixed_geometries(self, station) -> list:
        """The collision geometry that a box after the drawn ones stands for in multibody mode: the tray's."""
        return tray_geometries(station)

    def _build(self, builder):
        c = self.config
        scene = self.scene_config()
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene)
        self.jaw_rotation_W = (
            RollPitchYaw(np.pi, 0.0, 0.0).ToRotationMatrix() @ RollPitchYaw(0.0, 0.0, c.tool_yaw).ToRotationMatrix()
        )
        self.X_W_psm_rcm = self.plant_config.psm_mount.transform("PlantConfig.psm_mount")
        start_q = self.start_joints(np.asarray(c.start_tip_xyz, float))
        station = builder.AddSystem(
            self.station_factory(psm_task_scenario(c, self.plant_config, start_q), self.meshcat)
        )
        self.station = station
        control = add_psm_cartesian_control(builder, station, step_bound=c.step_bound)
        self.ik, self.safety = control.ik, control.safety
        if self.extra_actions:
            split = builder.AddNamedSystem("action_split", Demultiplexer([3] + [1] * len(self.extra_actions)))
            builder.Connect(split.get_output_port(0), control.increment_input)
            if "yaw" in self.extra_actions:
                yaw_bound = builder.AddNamedSystem("yaw_bound", Saturation([-c.yaw_step_bound], [c.yaw_step_bound]))
                builder.Connect(split.get_output_port(1 + self.extra_actions.index("yaw")), yaw_bound.get_input_port())
                builder.Connect(yaw_bound.get_output_port(), control.ik.GetInputPort("yaw_increment"))
            jaw_command = add_jaw_command(builder, station, c.jaw_open_angle)
            builder.Connect(split.get_output_port(1 + self.extra_actions.index("jaw")), jaw_command)
            builder.ExportInput(split.get_input_port(), "action")
        else:
            builder.ExportInput(control.increment_input, "action")
        task = self.make_task_system(station)
        inputs = ["psm_position_measured", "psm_jaw_measured"]
        # Measured contact: the fixed scene's boxes, which a box after the drawn ones must be.
        self.fixed_boxes = None
        if station.HasOutputPort(GEOMETRY_QUERY):
            drawn = len(scene.obstacle_sizes)
            fixed = self.fixed_geometries(station)
            self.fixed_boxes = np.array([box_of(station, geometry) for geometry in fixed])
            bodies = [[part_geometry(station, f"obstacle_{k}")] for k in range(drawn)]
            task.measure_contact(station.measured_contact(bodies + [fixed] * (task.box_count - drawn)))
            inputs.append(GEOMETRY_QUERY)
        task = builder.AddNamedSystem(f"{self.name}_task_system", task)
        self.task_system = task
        for name in inputs:
            builder.Connect(station.GetOutputPort(name), task.GetInputPort(name))
        builder.Connect(task.GetOutputPort("target_position"), station.GetInputPort("scene_target_position"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(task.GetOutputPort(name), name)
        hold_other_inputs(
            builder, station
        )  # the ECM (and the jaw when the action has none) held where each episode starts
        self.gauze_low, self.gauze_high, self.gauze_z = gauze_range(scene, c.gauze_margin, type(c).__name__)
        self._extra_index = {
            name: self.spec.observation_dim + len(SIGNAL_FIELDS) + i for i, name in enumerate(EXTRA_SIGNALS)
        }

    def start_episode(self, rng, start_tip, goal, gauze, boxes=(), target_yaw=None) -> None:
        """Put the arm at start_tip (jaw closed), the target (at `target_yaw`, default a random yaw) and the
        boxes in place, and the task state."""
        boxes = np.asarray(boxes, dtype=float).reshape(-1, _BOX_SIZE)
        drawn_count = len(self.plant_config.scene.obstacle_sizes)
        if self.fixed_boxes is not None:  # measured contact takes a box after the drawn ones for the fixed scene
            for k, box in enumerate(boxes[drawn_count:], start=drawn_count):
                if not np.any(np.all(np.abs(self.fixed_boxes - box) < 1e-9, axis=1)):
                    raise ValueError(
                        f"boxes[{k}]: after the drawn no-go boxes, expected one of the fixed scene's boxes (the "
                        f"tray's, the peg board's: multibody contact measures that scene there), got {box.tolist()}"
                    )
        start_q = self.start_joints(start_tip)
        self.station.set_arm_positions(
            self.context, psm_q=start_q, jaw=0.0, ecm_q=np.asarray(kinematics.ECM_HOME, float)
        )
        # The first boxes are the scene's no-go parts (drawn); the rest are scene models already (the pad, the pegs).
        drawn = boxes[:drawn_count]
        obstacles = [RigidTransform(RollPitchYaw(0.0, 0.0, box[6]), box[:3]) for box in drawn]
        yaw = float(rng.uniform(-np.pi, np.pi)) if target_yaw is None else float(target_yaw)
        self.station.set_scene_poses(self.context, target=yaw)
        scene_parts = self.station.scene_parts
        scene_parts.set_poses(scene_parts.GetMyMutableContextFromRoot(self.context), obstacles=obstacles)
        self.task_system.set_episode(self.context, goal, gauze, boxes, start_tip, 0.0, start_q=start_q)
        self._goal = np.asarray(goal, float)

    def reset(self, rng):
        self._failure_step = None
        return super().reset(rng)

    def finish_step(self):
        signals = super().finish_step()
        if self._failure_step is None and signals[self._extra_index["failed"]] > 0.5:
            self._failure_step = self.steps
        return signals

    def failure_steps_left(self) -> int:
        """On the step that failed, the episode's steps after it (0 on every other step)."""
        return max(int(self.config.max_episode_steps) - self.steps, 0) if self._failure_step == self.steps else 0

    def reward(self, signals) -> float:
        """The step's reward; the failing step also charges the rest of the episode at its own reward less
        the contact penalty: failure is an absorbing state in which the task stays unsolved, so ending an
        episode on a no-go volume is never better than stopping short of it (without this charge, a
        learner paid -1 or -distance per step is paid to fail early)."""
        reward = super().reward(signals)
        steps_left = self.failure_steps_left()
        if steps_left:
            without_contact = reward + self.config.collision_penalty * float(signals[self._extra_index["collision"]])
            reward += steps_left * without_contact
        return reward

    def info_from(self, signals) -> dict:
        info = super().info_from(signals)
        info.update(
            collision=bool(signals[self._extra_index["collision"]] > 0.5),
            contacts=int(signals[self._extra_index["contacts"]]),
            failed=bool(signals[self._extra_index["failed"]] > 0.5),
            held=bool(signals[self._extra_index["held"]] > 0.5),
            failure_steps_left=self.failure_steps_left(),
        )
        return info

    # Privileged state, for oracles and tests.
    def jaw_tip(self) -> np.ndarray:
        q = self.station.GetOutputPort("psm_position_measured").Eval(self.station.GetMyContextFromRoot(self.context))
        return self.task_system.jaw_tip_in_world(q)

    def goal(self) -> np.ndarray:
        return self.task_system.goal(self.context)

    def gauze(self) -> np.ndarray:
        return np.array(
            self.task_system.GetOutputPort("target_position").Eval(self.task_system.GetMyContextFromRoot(self.context))
        )

    def boxes(self) -> np.ndarray:
        return self.task_system.boxes(self.context)

    def task_state(self) -> dict:
        state = self.task_system.state(self.context)
        return {
            name: (state[index].copy() if isinstance(index, slice) else float(state[index]))
            for name, index in _STATE.items()
        }
