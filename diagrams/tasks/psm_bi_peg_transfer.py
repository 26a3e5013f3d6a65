"""Two-arm PSM peg transfer (SurRoL BiPegTransfer): PSM2 lifts the block off its peg on its own side of the
peg board, hands it to PSM1 in the air over the board's middle, and PSM1 drops it onto a goal peg on the
other side.

    action (8) -> [PSM1 tip increment (3), PSM1 jaw, PSM2 tip increment (3), PSM2 jaw]
        each arm: increment -> its own PsmCartesianIK -> its own SafetyFilter -> station.<arm>_position_command
                  jaw command in [-1, 1] -> clip to [0, 1] x jaw_open_angle -> station.<arm>_jaw_command
    station.<arm>_position_measured, <arm>_jaw_measured (both arms) -> BiPegTransferTaskSystem
        -> observation, reward, signals;  task.target_position (the block, carried when held) -> scene target

Scene: psm-peg-transfer's board, block and goal (dvrk_drake.plant with `Psm2MountConfig`'s PSM2). The block
starts seated over a random peg of the y < 0 side (PSM2's), the goal over a random peg of the y > 0 side.

Grasp: psm_scene's attach rule per arm (`jaw_closes_on`, `jaw_releases`), the block held by either arm, by
both, or by none. Each arm's grasp point is the middle of the wall on its own side (psm_peg_transfer's
`grasp_offset`): PSM2 and PSM1 hold opposite walls. The block follows the tip of the arm that carries it
(the first to grasp it); when that arm lets go while the other holds, the other carries it from where it
is; when no arm holds it, it drops as psm-peg-transfer's does (`PegBoard`). Contact is analytic in both
modes: each arm's tool capsule against the board and the pegs (counted, penalised), the carried block
against a peg or into the board (a failure that ends the episode).

Observation (13): PSM1 tip - its grasp point (3, m, world), PSM2 tip - its grasp point (3), goal - block
(3), the jaws' apertures at the fingertips (2, m: PSM1, PSM2), held by PSM1, held by PSM2 (0 or 1).
Reward: dense -(|block - goal| + |PSM1 tip - its grasp point| until PSM1 holds + |PSM2 tip - its grasp
point| until either holds, the arms' terms dropped once the block is seated); sparse -1 until success; both minus `collision_penalty` on a step with contact.
Success: psm-peg-transfer's (the block seated on the goal peg, held or not), the episode not failed.

Task signals: [observation..., reward, distance, success, in_view, collision, contacts, failed, held,
held_psm, held_psm2] (`held`: by either arm).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import BasicVector
from pydrake.systems.primitives import Demultiplexer

from diagrams.compose import add_psm_cartesian_control, hold_other_inputs
from diagrams.tasks.base import SimTask
from diagrams.tasks.psm_gauze_retrieve import jaw_aperture
from diagrams.tasks.psm_peg_transfer import (
    BLOCK_HALF_HEIGHT,
    ORACLE_ABOVE_HEIGHT,
    ORACLE_ALIGNED,
    ORACLE_JAW_OPEN,
    PegBoard,
    PsmPegTransferConfig,
    block_seated,
    grasp_offset,
    peg_board_boxes,
)
from diagrams.tasks.psm_reach import psm_task_scenario
from diagrams.tasks.psm_scene import (
    EXTRA_SIGNALS,
    TASK_TICK_FRACTION,
    InstrumentSweep,
    add_jaw_command,
    jaw_closes_on,
    jaw_releases,
)
from diagrams.tasks.spec import task_spec
from diagrams.tasks.systems import SIGNAL_FIELDS, jaw_tip_in_world
from dvrk_drake import kinematics, smallvec
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import PSM_LABELS, PlantConfig, Psm2MountConfig, SceneConfig
from dvrk_drake.station import make_station
from dvrk_drake.urdf_builder import PEG_XY, PEGS_PER_SIDE
from dvrk_drake.validation import Range
from sf_policy.task_spec import TaskSpec

ARMS = PSM_LABELS  # ('psm', 'psm2'): PSM1, PSM2, in the action's and the observation's order
PICKER, PLACER = 1, 0  # PSM2 lifts the block off its peg, PSM1 places it (SurRoL's order)
CONTEXT_DIM = 10  # after PSM1's tip error: PSM2's (3), goal - block (3), apertures (2), held flags (2)
ARM_ACTION = 4  # tip increment (3), jaw command
BI_SIGNALS = EXTRA_SIGNALS + ("held_psm", "held_psm2")
# The handover: the block's centre this far above its seated height (SurRoL's 43 mm) over the board's middle.
HANDOVER_HEIGHT = 0.043
# Oracle: PSM1 waits this far above its grasp point at the handover, and PSM2 rises this far off its grasp
# point after letting go before PSM1 carries the block away (SurRoL's 10 mm).
ORACLE_CLEARANCE = 0.01

_TIPS = (slice(0, 3), slice(3, 6))  # previous tip per arm
_OFFSETS = (slice(6, 9), slice(9, 12))  # the block's offset from each holding arm's tip
_BLOCK = slice(12, 15)
_HELD = (15, 16)
_PREVIOUS_JAW = (17, 18)
_CARRIER, _FAILED, _CONTACTS, _COLLISION = 19, 20, 21, 22  # carrier: the arm whose tip the block follows, -1
_INSTRUMENTS = (slice(23, 38), slice(38, 53))  # each arm's InstrumentSweep state
_STATE_SIZE = 53
_BOX_SIZE = 7
# The two-arm task state by name, for another two-arm task (psm-needle-regrasp) to share with `two_arm_grasp`.
TWO_ARM_STATE = {
    "tips": _TIPS,
    "offsets": _OFFSETS,
    "target": _BLOCK,
    "held": _HELD,
    "previous_jaw": _PREVIOUS_JAW,
    "carrier": _CARRIER,
    "failed": _FAILED,
    "contacts": _CONTACTS,
    "collision": _COLLISION,
    "instruments": _INSTRUMENTS,
}
TWO_ARM_STATE_SIZE = _STATE_SIZE


def touched_by(instruments, joint_ports, context, state: list, tips, jaws, arm: int, boxes: list) -> list:
    """Per box, whether `arm`'s instrument touched it this step (its InstrumentSweep); keeps the arm's
    instrument in `state` (a two-arm task state, as a list) for the next step."""
    touched, kept = instruments[arm].touched(
        state[_INSTRUMENTS[arm]], state[_TIPS[arm]], joint_ports[arm].Eval(context), jaws[arm], tips[arm], boxes
    )
    if kept is not None:
        state[_INSTRUMENTS[arm]] = kept
    return touched


@dataclass
class PsmBiPegTransferConfig(PsmPegTransferConfig):
    """psm-bi-peg-transfer: psm-peg-transfer's fields (start_tip_xyz is PSM1's start), then PSM2's start."""

    # SurRoL's starts: each arm at the near x edge of its workspace, over its side of the board.
    start_tip_xyz: list[float] = field(default_factory=lambda: [0.50, 0.05, 0.745])
    psm2_start_tip_xyz: list[float] = field(default_factory=lambda: [0.50, -0.05, 0.745])
    max_episode_steps: int = 150

    def validate(self) -> None:
        super().validate()
        if len(self.psm2_start_tip_xyz) != 3:
            raise ValueError(
                f"PsmBiPegTransferConfig.psm2_start_tip_xyz: expected 3 finite numbers, got {self.psm2_start_tip_xyz!r}"
            )
        start = np.asarray(
            Range(-3.0, 3.0, "m").check("PsmBiPegTransferConfig.psm2_start_tip_xyz", self.psm2_start_tip_xyz)
        )
        rcm = np.asarray(Psm2MountConfig().xyz, float)
        reach = float(np.linalg.norm(start - rcm))
        if reach > 0.245:
            raise ValueError(
                f"PsmBiPegTransferConfig.psm2_start_tip_xyz: {self.psm2_start_tip_xyz!r} is {reach:.3f} m from "
                f"PSM2's remote centre of motion {rcm.tolist()}; the instrument reaches 0.245 m at most"
            )


def carried_target(tips, state) -> list:
    """The target's centre (world): following the carrying arm's tip, or where it lies when no arm carries it."""
    carrier = int(state[_CARRIER])
    if carrier < 0:
        return state[_BLOCK]
    return [t + o for t, o in zip(tips[carrier], state[_OFFSETS[carrier]])]


def two_arm_grasp(config, state, tips, jaws, target, points, drop_height, can_grasp=None) -> None:
    """psm_scene's attach rule for each arm, on a two-arm task state (`TWO_ARM_STATE`): a grasp (and whatever
    `can_grasp(arm)` adds) starts carrying a target no arm carries; a release by the carrier hands the target,
    where it is, to the other arm if it holds it, else drops it to `drop_height(target)`. `target` is where
    the target is this tick, `points` each arm's grasp point on it."""
    for arm in range(2):
        held = state[_HELD[arm]] > 0.5
        if (
            not held
            and jaw_closes_on(config, state[_PREVIOUS_JAW[arm]], jaws[arm], tips[arm], points[arm])
            and (can_grasp is None or can_grasp(arm))
        ):
            state[_HELD[arm]] = 1.0
            state[_OFFSETS[arm]] = [b - t for b, t in zip(target, tips[arm])]
            if state[_CARRIER] < 0:
                state[_CARRIER] = float(arm)
        elif held and jaw_releases(config, jaws[arm]):
            state[_HELD[arm]] = 0.0
            if int(state[_CARRIER]) == arm:
                other = 1 - arm
                if state[_HELD[other]] > 0.5:
                    state[_CARRIER] = float(other)
                    state[_OFFSETS[other]] = [b - t for b, t in zip(target, tips[other])]
                else:
                    state[_CARRIER] = -1.0
                    state[_BLOCK] = (target[0], target[1], drop_height(target))
    if state[_CARRIER] >= 0:
        state[_BLOCK] = carried_target(tips, state)


def two_arm_signals(errors, to_goal, jaws, held, reward, distance, success, state) -> list:
    """One control step's row of a two-arm task: the observation (each tip's error to its grasp point, the
    target's to the goal, the jaw apertures, the held flags), then the signals of BI_SIGNALS."""
    return [
        *errors[0],
        *errors[1],
        *to_goal,
        jaw_aperture(jaws[0]),
        jaw_aperture(jaws[1]),
        float(held[0]),
        float(held[1]),
        reward,
        distance,
        float(success),
        1.0,
        state[_COLLISION],
        state[_CONTACTS],
        state[_FAILED],
        float(any(held)),
        float(held[0]),
        float(held[1]),
    ]


def bi_peg_transfer_spec(name: str, config: PsmBiPegTransferConfig) -> TaskSpec:
    bound = float(config.step_bound)
    arm_low, arm_high = (-bound,) * 3 + (-1.0,), (bound,) * 3 + (1.0,)
    observation_dim = 3 + CONTEXT_DIM
    return TaskSpec(
        name=name,
        embodiment="psm",
        observation_dim=observation_dim,
        action_dim=2 * ARM_ACTION,
        history=1,
        action_low=arm_low * 2,
        action_high=arm_high * 2,
        observation_offset=(0.0,) * observation_dim,
        state_scale=float(config.state_scale),
        max_episode_steps=int(config.max_episode_steps),
        success_threshold=float(config.success_threshold),
        score="success",
        control_period=float(config.control_period),
        image_jacobian=None,
        extras={
            "frame": "world",
            "arms": ARMS,
            "observation": "PSM1 jaw tip - its grasp point on the block (m)",
            "context": "PSM2 jaw tip - its grasp point (m, 3), goal - block (m, 3), jaw apertures at the "
            "fingertips (m, PSM1 then PSM2), held by PSM1, held by PSM2 (0 or 1)",
            "extra_action": "PSM1 jaw command in [-1, 1], PSM2 tip increment (m, 3), PSM2 jaw command",
            "context_dim": CONTEXT_DIM,
            "extra_action_dim": 2 * ARM_ACTION - 3,
        },
    )


class BiPegTransferTaskSystem(NoWitnessLeafSystem):
    """Observation, reward, success, contact and the two-arm grasp (module docstring).

    Inputs ``<arm>_position_measured`` (6) and ``<arm>_jaw_measured`` (1) for PSM1 and PSM2. Parameters set at
    reset: ``goal`` (3, world), the boxes (7 each), the block (yaw, then each arm's grasp offset, 3 each,
    world). Discrete state, one update per control period: per arm its previous tip and jaw, whether it holds
    the block and the block's offset from its tip; the block, the carrying arm, failed, contacts, collision."""

    def __init__(self, config: PsmBiPegTransferConfig, X_W_rcms, scene: SceneConfig, boxes: int):
        super().__init__()
        self.config = config
        self.board = PegBoard(scene)
        self.box_count = int(boxes)
        self._X_W_rcm = [X.GetAsMatrix4() for X in X_W_rcms]
        self.instruments = [InstrumentSweep(config, X) for X in self._X_W_rcm]
        self._scratch = [np.eye(4), np.eye(4)]
        self._q = [self.DeclareVectorInputPort(f"{arm}_position_measured", 6) for arm in ARMS]
        self._jaw = [self.DeclareVectorInputPort(f"{arm}_jaw_measured", 1) for arm in ARMS]
        self._goal = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        self._boxes = self.DeclareNumericParameter(BasicVector(np.zeros(max(_BOX_SIZE * self.box_count, 1))))
        self._block = self.DeclareNumericParameter(BasicVector(np.zeros(7)))  # yaw, grasp offsets (3 per arm)
        self._state = int(self.DeclareDiscreteState(_STATE_SIZE))
        depends = {self.all_input_ports_ticket(), self.all_parameters_ticket(), self.all_state_ticket()}
        observation_dim = 3 + CONTEXT_DIM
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
            observation_dim + len(SIGNAL_FIELDS) + len(BI_SIGNALS),
            lambda c, o: o.SetFromVector(self._signals(c)),
            prerequisites_of_calc=depends,
        )
        self.DeclareVectorOutputPort(
            "target_position", 3, lambda c, o: o.SetFromVector(self._block_of(c)), prerequisites_of_calc=depends
        )
        period = float(config.control_period)
        self.DeclarePeriodicDiscreteUpdateEvent(period, TASK_TICK_FRACTION * period, self._on_tick)

    # -- reset and privileged reads -------------------------------------------------------------------
    def jaw_tip_in_world(self, arm: int, q) -> np.ndarray:
        return jaw_tip_in_world(self._X_W_rcm[arm], self._scratch[arm], q)

    def set_episode(
        self, context, goal_W, block_W, yaw: float, grasp_offsets, boxes, start_tips_W, start_qs=(None, None)
    ) -> None:
        own = self.GetMyMutableContextFromRoot(context)
        boxes = np.asarray(boxes, float).reshape(-1)
        if boxes.size != _BOX_SIZE * self.box_count:
            raise ValueError(f"boxes: expected {self.box_count} boxes of {_BOX_SIZE} numbers, got {boxes.size} numbers")
        own.get_mutable_numeric_parameter(self._goal).SetFromVector(np.asarray(goal_W, float))
        own.get_mutable_numeric_parameter(self._boxes).SetFromVector(boxes)
        own.get_mutable_numeric_parameter(self._block).SetFromVector([yaw, *np.reshape(grasp_offsets, 6)])
        state = np.zeros(_STATE_SIZE)
        for arm in range(2):
            state[_TIPS[arm]] = start_tips_W[arm]
            state[_INSTRUMENTS[arm]] = self.instruments[arm].start(start_qs[arm], 0.0)
        state[_BLOCK] = block_W
        state[_CARRIER] = -1.0
        own.get_mutable_discrete_state(self._state).SetFromVector(state)

    def goal(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_numeric_parameter(self._goal).value())

    def state(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_discrete_state(self._state).get_value())

    def grasp_points(self, own_context, block) -> list:
        """Each arm's grasp point (world) on the block centred at `block`."""
        values = own_context.get_numeric_parameter(self._block).value().tolist()
        return [[b + o for b, o in zip(block, values[1 + 3 * arm : 4 + 3 * arm])] for arm in range(2)]

    # -- dynamics -------------------------------------------------------------------------------------
    def _tips(self, context) -> list:
        return [self.jaw_tip_in_world(arm, self._q[arm].Eval(context)).tolist() for arm in range(2)]

    @staticmethod
    def _block_at(tips, state) -> list:
        return carried_target(tips, state)

    def _block_of(self, context) -> list:
        return self._block_at(self._tips(context), context.get_discrete_state_vector().get_value().tolist())

    def _yaw(self, own_context) -> float:
        return own_context.get_numeric_parameter(self._block).value()[0]

    def _on_tick(self, context, discrete_state):
        state = context.get_discrete_state_vector().get_value().tolist()
        tips = self._tips(context)
        jaws = [float(port.Eval(context)[0]) for port in self._jaw]
        values = context.get_numeric_parameter(self._boxes).value().tolist()
        boxes = [values[k : k + _BOX_SIZE] for k in range(0, _BOX_SIZE * self.box_count, _BOX_SIZE)]
        # Both arms every step: each keeps where its instrument ended.
        touched = any(
            [any(touched_by(self.instruments, self._q, context, state, tips, jaws, arm, boxes)) for arm in range(2)]
        )
        previous_block, block = state[_BLOCK], self._block_at(tips, state)
        held_contact = state[_CARRIER] >= 0 and self.board.block_touches(self._yaw(context), previous_block, block)
        contact = touched or held_contact
        state[_COLLISION] = float(contact)
        state[_CONTACTS] += float(contact)
        if held_contact:
            state[_FAILED] = 1.0
        self._grasp(context, state, tips, jaws, block)
        for arm in range(2):
            state[_TIPS[arm]] = tips[arm]
            state[_PREVIOUS_JAW[arm]] = jaws[arm]
        discrete_state.set_value(self._state, np.array(state))

    def _grasp(self, context, state, tips, jaws, block) -> None:
        """`two_arm_grasp` on the block: dropped, it falls as psm-peg-transfer's does."""
        yaw = self._yaw(context)
        points = self.grasp_points(context, block)
        two_arm_grasp(self.config, state, tips, jaws, block, points, lambda b: self.board.drop_height(yaw, b))

    def _signals(self, context) -> list:
        c = self.config
        state = context.get_discrete_state_vector().get_value().tolist()
        tips = self._tips(context)
        jaws = [float(port.Eval(context)[0]) for port in self._jaw]
        held = [state[_HELD[arm]] > 0.5 for arm in range(2)]
        block = self._block_at(tips, state)
        points = self.grasp_points(context, block)
        goal = context.get_numeric_parameter(self._goal).value().tolist()
        errors = [[t - p for t, p in zip(tips[arm], points[arm])] for arm in range(2)]
        to_goal = [g - b for g, b in zip(goal, block)]
        progress = smallvec.norm(np.array(to_goal))
        seated = block_seated(c, to_goal)
        # The arms' terms stop once the block is seated: letting go over the goal peg costs nothing.
        if not held[PLACER] and not seated:
            progress += smallvec.norm(np.array(errors[PLACER]))
            if not held[PICKER]:
                progress += smallvec.norm(np.array(errors[PICKER]))
        success = seated and state[_FAILED] < 0.5
        collision = state[_COLLISION]
        if c.reward == "dense":
            reward = -progress - c.collision_penalty * collision
        else:
            reward = -float(not success) - c.collision_penalty * collision
        return two_arm_signals(errors, to_goal, jaws, held, reward, progress, success, state)


class PsmBiPegTransferTask(SimTask):
    name = "psm-bi-peg-transfer"

    def __init__(self, config: PsmBiPegTransferConfig | None = None, meshcat=None, station_factory=None):
        config = config or PsmBiPegTransferConfig()
        config.validate()
        self._failure_step = None
        # Contact is analytic in both modes, so the plain station (no SceneGraph query) serves.
        super().__init__(config, task_spec(self.name, config), meshcat, station_factory or make_station)

    def _build(self, builder):
        c = self.config
        scene = SceneConfig(target="block", include_tray=False, include_peg_board=True)
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene, psm2_mount=Psm2MountConfig())
        # Both jaws point straight down, the fingers opening across world y: each arm meets its own wall.
        self.jaw_rotation_W = (
            RollPitchYaw(np.pi, 0.0, 0.0).ToRotationMatrix() @ RollPitchYaw(0.0, 0.0, c.tool_yaw).ToRotationMatrix()
        )
        self.X_W_rcms = (
            self.plant_config.psm_mount.transform("PlantConfig.psm_mount"),
            self.plant_config.psm2_mount.transform("PlantConfig.psm2_mount"),
        )
        self.start_tips = (np.asarray(c.start_tip_xyz, float), np.asarray(c.psm2_start_tip_xyz, float))
        start_q = [self.start_joints(arm, self.start_tips[arm]) for arm in range(2)]
        scenario = replace(psm_task_scenario(c, self.plant_config, start_q[0]), psm2_initial=list(start_q[1]))
        station = builder.AddSystem(self.station_factory(scenario, self.meshcat))
        self.station = station
        split = builder.AddNamedSystem("action_split", Demultiplexer([3, 1, 3, 1]))
        self.controls = []
        for arm, label in enumerate(ARMS):
            control = add_psm_cartesian_control(builder, station, step_bound=c.step_bound, arm=label)
            builder.Connect(split.get_output_port(2 * arm), control.increment_input)
            builder.Connect(
                split.get_output_port(2 * arm + 1), add_jaw_command(builder, station, c.jaw_open_angle, label)
            )
            self.controls.append(control)
        builder.ExportInput(split.get_input_port(), "action")
        self.board_boxes = peg_board_boxes(scene)
        self.seated_z = scene.peg_board_top_z + BLOCK_HALF_HEIGHT
        task = BiPegTransferTaskSystem(c, self.X_W_rcms, scene, boxes=len(self.board_boxes))
        task = builder.AddNamedSystem(f"{self.name}_task_system", task)
        self.task_system = task
        for label in ARMS:
            for port in (f"{label}_position_measured", f"{label}_jaw_measured"):
                builder.Connect(station.GetOutputPort(port), task.GetInputPort(port))
        builder.Connect(task.GetOutputPort("target_position"), station.GetInputPort("scene_target_position"))
        for name in ("observation", "reward", "task_signals"):
            builder.ExportOutput(task.GetOutputPort(name), name)
        hold_other_inputs(builder, station)  # the ECM held where each episode starts
        self._extra_index = {
            name: self.spec.observation_dim + len(SIGNAL_FIELDS) + i for i, name in enumerate(BI_SIGNALS)
        }

    def start_joints(self, arm: int, tip_W) -> np.ndarray:
        """PSM `arm`'s joints (0: PSM1, 1: PSM2) putting its jaw tip at tip_W (world), the jaw pointing down."""
        X_rcm_jaw = (self.X_W_rcms[arm].inverse() @ RigidTransform(self.jaw_rotation_W, tip_W)).GetAsMatrix4()
        return kinematics.psm_inverse(kinematics.psm_control_point_from_jaw_tip(X_rcm_jaw))

    def seated(self, peg: int) -> np.ndarray:
        """The block's centre sitting over peg `peg` (an index into PEG_XY), world."""
        return np.array([*self.board_boxes[1 + peg, :2], self.seated_z])

    def _reset(self, rng):
        c = self.config
        tips = [start + rng.uniform(-c.start_noise, c.start_noise, 3) for start in self.start_tips]
        block = self.seated(int(rng.integers(PEGS_PER_SIDE, len(PEG_XY))))
        goal = self.seated(int(rng.integers(0, PEGS_PER_SIDE)))
        yaw = float(rng.uniform(-c.block_yaw_range, c.block_yaw_range))
        self.handover = np.array([block[0], self.plant_config.scene.peg_board_xyz[1], block[2] + HANDOVER_HEIGHT])
        # Each arm's wall: the one its fingers open across on its own remote centre's side.
        axis = self.jaw_rotation_W.matrix()[:, 1]
        offsets = [grasp_offset(yaw, axis, X.translation()[:2] - self.handover[:2]) for X in self.X_W_rcms]
        self.station.set_arm_positions(
            self.context,
            psm_q=self.start_joints(0, tips[0]),
            jaw=0.0,
            ecm_q=np.asarray(kinematics.ECM_HOME, float),
            psm2_q=self.start_joints(1, tips[1]),
            psm2_jaw=0.0,
        )
        self.station.set_scene_poses(self.context, target=yaw)
        self.task_system.set_episode(
            self.context,
            goal,
            block,
            yaw,
            offsets,
            self.board_boxes,
            tips,
            [self.start_joints(arm, tips[arm]) for arm in range(2)],
        )
        self._goal = goal
        self._failure_step = None

    # -- episode bookkeeping as psm_scene's tasks ---------------------------------------------------------
    def finish_step(self):
        signals = super().finish_step()
        if self._failure_step is None and signals[self._extra_index["failed"]] > 0.5:
            self._failure_step = self.steps
        return signals

    def failure_steps_left(self) -> int:
        """On the step that failed, the episode's steps after it (0 on every other step)."""
        return max(int(self.config.max_episode_steps) - self.steps, 0) if self._failure_step == self.steps else 0

    def reward(self, signals) -> float:
        """The step's reward; the failing step charges the rest of the episode as psm_scene's tasks do."""
        reward = super().reward(signals)
        steps_left = self.failure_steps_left()
        if steps_left:
            without_contact = reward + self.config.collision_penalty * float(signals[self._extra_index["collision"]])
            reward += steps_left * without_contact
        return reward

    def info_from(self, signals) -> dict:
        info = super().info_from(signals)
        info.update({name: bool(signals[self._extra_index[name]] > 0.5) for name in BI_SIGNALS if name != "contacts"})
        info["contacts"] = int(signals[self._extra_index["contacts"]])
        info["failure_steps_left"] = self.failure_steps_left()
        return info

    def _extra_info(self) -> dict:
        return {"goal": self._goal.copy()}

    # -- privileged state, for the oracle and tests -------------------------------------------------------
    def jaw_tips(self) -> list:
        station_context = self.station.GetMyContextFromRoot(self.context)
        return [
            self.task_system.jaw_tip_in_world(
                arm, self.station.GetOutputPort(f"{label}_position_measured").Eval(station_context)
            )
            for arm, label in enumerate(ARMS)
        ]

    def jaws(self) -> list:
        station_context = self.station.GetMyContextFromRoot(self.context)
        return [float(self.station.GetOutputPort(f"{label}_jaw_measured").Eval(station_context)[0]) for label in ARMS]

    def goal(self) -> np.ndarray:
        return self.task_system.goal(self.context)

    def block(self) -> np.ndarray:
        system = self.task_system
        return np.array(system.GetOutputPort("target_position").Eval(system.GetMyContextFromRoot(self.context)))

    def grasp_points(self) -> list:
        system = self.task_system
        return [
            np.array(p) for p in system.grasp_points(system.GetMyContextFromRoot(self.context), self.block().tolist())
        ]

    def held(self) -> tuple:
        """Whether (PSM1, PSM2) hold the block."""
        state = self.task_system.state(self.context)
        return bool(state[_HELD[0]] > 0.5), bool(state[_HELD[1]] > 0.5)


class PsmBiPegTransferOracle:
    """SurRoL's handover, each step to the current waypoint of each arm (which one follows from the state):
    PSM2 comes down onto its wall (jaw open), closes, lifts the block to the handover height and carries it over
    the board's middle, while PSM1 waits above its own wall there; PSM1 comes down and closes, PSM2 opens and
    rises clear, PSM1 carries the block over the goal peg and opens (the block drops onto the peg).
    Privileged: the true tips, jaws, block, goal, grasp points and held flags."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        task = self.task
        tips, jaws, block, goal, points = task.jaw_tips(), task.jaws(), task.block(), task.goal(), task.grasp_points()
        held = task.held()
        handover = task.handover
        tolerance = 0.5 * task.config.grasp_tolerance
        # PSM1's wait above its grasp point with the block at the handover.
        wait = handover + (points[PLACER] - block) + [0.0, 0.0, ORACLE_CLEARANCE]
        moves = [np.zeros(3), np.zeros(3)]
        jaw = [ORACLE_JAW_OPEN, ORACLE_JAW_OPEN]
        if not held[PICKER] and not held[PLACER]:  # PSM2 picks, PSM1 goes to wait
            moves[PICKER], jaw[PICKER] = self._pick(tips[PICKER], points[PICKER], jaws[PICKER], goal[2])
            moves[PLACER] = wait - tips[PLACER]
        elif held[PICKER] and not held[PLACER]:  # PSM2 carries to the handover, PSM1 comes down and closes
            jaw[PICKER] = -1.0
            if block[2] < handover[2] - ORACLE_ALIGNED:
                moves[PICKER] = np.array([0.0, 0.0, handover[2] - block[2]])
            else:
                moves[PICKER] = handover - block
            if np.linalg.norm(block - handover) > ORACLE_ALIGNED:
                moves[PLACER] = wait - tips[PLACER]
            elif np.linalg.norm(tips[PLACER] - points[PLACER]) > tolerance or jaws[PLACER] < task.config.jaw_open_min:
                moves[PLACER] = points[PLACER] - tips[PLACER]
            else:
                jaw[PLACER] = -1.0
        elif held[PICKER]:  # both hold: PSM2 lets go
            jaw[PLACER] = -1.0
        else:  # PSM1 holds: PSM2 rises clear, then PSM1 carries the block over the goal peg and opens
            jaw[PLACER] = -1.0
            clear = points[PICKER] + [0.0, 0.0, ORACLE_CLEARANCE]
            moves[PICKER] = clear - tips[PICKER]
            if tips[PICKER][2] >= clear[2] - ORACLE_ALIGNED:
                if np.linalg.norm(block[:2] - goal[:2]) <= ORACLE_ALIGNED:
                    jaw[PLACER] = ORACLE_JAW_OPEN
                else:
                    moves[PLACER] = np.array([*(goal[:2] - block[:2]), 0.0])
        spec = task.spec
        action = np.concatenate([self.gain * moves[0], [jaw[0]], self.gain * moves[1], [jaw[1]]])
        return np.clip(action, spec.low, spec.high)

    def _pick(self, tip, grasp, jaw: float, seated_z: float):
        """psm-peg-transfer's approach: above the grasp point, down to it with the jaw open, close."""
        above = seated_z + ORACLE_ABOVE_HEIGHT
        if np.linalg.norm(tip[:2] - grasp[:2]) > ORACLE_ALIGNED:
            return np.array([grasp[0], grasp[1], above]) - tip, ORACLE_JAW_OPEN
        if np.linalg.norm(tip - grasp) > 0.5 * self.task.config.grasp_tolerance or jaw < self.task.config.jaw_open_min:
            return grasp - tip, ORACLE_JAW_OPEN
        return np.zeros(3), -1.0
