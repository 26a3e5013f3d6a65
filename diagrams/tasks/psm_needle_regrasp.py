"""Two-arm needle regrasp (SurRoL NeedleRegrasp): the episode starts with PSM1 holding the suture needle in the
air over its own side; PSM2 grasps it, PSM1 lets go, and PSM2 carries it to a goal over PSM2's side.

    action (8) -> [PSM1 tip increment (3), PSM1 jaw, PSM2 tip increment (3), PSM2 jaw]
        each arm: increment -> its own PsmCartesianIK -> its own SafetyFilter -> station.<arm>_position_command
                  jaw command in [-1, 1] -> clip to [0, 1] x jaw_open_angle -> station.<arm>_jaw_command
    station.<arm>_position_measured, <arm>_jaw_measured (both arms) -> NeedleRegraspTaskSystem
        -> observation, reward, signals;  task.target_position (the needle, carried when held) -> scene target

Scene: psm-needle-pick's tray and needle, with `Psm2MountConfig`'s PSM2. The needle lies along world y,
spanning the two arms; each arm's grasp point is `GRASP_SPACING` from its midpoint towards the arm's own side.

Grasp: psm-bi-peg-transfer's two-arm rule (`two_arm_grasp`: held by PSM1, both, PSM2 or none), plus
psm-needle-pick's alignment: an arm closes on the needle only with its jaw's heading within `yaw_tolerance` of
the needle's. Both jaws keep `tool_yaw` (along the needle), so no wrist action is needed. The reset puts PSM1's
jaw, closed, on its grasp point and the needle in the held state (held by PSM1, carried by it). A needle no arm
holds drops onto the pad (or the table) below it. Contact is analytic in both modes: each arm's tool capsule
against the tray pad (counted, penalised, as psm-needle-pick's).

Observation (13): PSM1 tip - its grasp point (3, m, world), PSM2 tip - its grasp point (3), goal - needle (3),
the jaws' apertures at the fingertips (2, m: PSM1, PSM2), held by PSM1, held by PSM2 (0 or 1).
Reward: dense -(|needle - goal| + |PSM2 tip - its grasp point| until PSM2 holds + `success_threshold` while
PSM1 holds); sparse -1 until success; both minus `collision_penalty` on a step with contact.
Success: the needle's midpoint within `success_threshold` of the goal, held by PSM2 alone.

Task signals: [observation..., reward, distance, success, in_view, collision, contacts, failed, held,
held_psm, held_psm2] (`held`: by either arm; `failed` stays 0: nothing here ends an episode early).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import BasicVector
from pydrake.systems.primitives import Demultiplexer

from diagrams.compose import add_psm_cartesian_control, hold_other_inputs
from diagrams.tasks.base import SimTask
from diagrams.tasks.psm_bi_peg_transfer import (
    ARMS,
    BI_SIGNALS,
    CONTEXT_DIM,
    TWO_ARM_STATE,
    TWO_ARM_STATE_SIZE,
    bi_peg_transfer_spec,
    carried_target,
    touched_by,
    two_arm_grasp,
    two_arm_signals,
)
from diagrams.tasks.psm_gauze_retrieve import PAD_THICKNESS, PsmGraspConfig, jaw_aperture
from diagrams.tasks.psm_needle_pick import heading_error
from diagrams.tasks.psm_peg_transfer import ORACLE_ALIGNED, ORACLE_JAW_OPEN
from diagrams.tasks.psm_reach import PAD_SIZE_XY, psm_task_scenario
from diagrams.tasks.psm_scene import TASK_TICK_FRACTION, InstrumentSweep, add_jaw_command
from diagrams.tasks.spec import task_spec
from diagrams.tasks.systems import SIGNAL_FIELDS, jaw_tip_in_world
from dvrk_drake import kinematics, smallvec, urdf_builder
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.plant import TARGETS, PlantConfig, Psm2MountConfig, SceneConfig
from dvrk_drake.station import make_station
from dvrk_drake.validation import Range

GIVER, TAKER = 0, 1  # PSM1 starts holding the needle, PSM2 takes it (SurRoL's order)
NEEDLE_HALF_LENGTH = 0.5 * urdf_builder.NEEDLE_SIZE[0]
# Each arm grasps the needle this far from its midpoint (m), half way to its end: the two jaws 10 mm apart.
GRASP_SPACING = 0.5 * NEEDLE_HALF_LENGTH
NEEDLE_YAW = 0.5 * np.pi  # along world y, from PSM1's side to PSM2's (SurRoL's)
# Oracle: PSM2 waits this far above its grasp point before coming down onto the needle, and PSM1 rises this far
# off it after letting go, before PSM2 carries the needle away (SurRoL's 10 mm clearances).
ORACLE_CLEARANCE = 0.01

_TIPS, _OFFSETS, _HELD, _PREVIOUS_JAW = (TWO_ARM_STATE[k] for k in ("tips", "offsets", "held", "previous_jaw"))
_NEEDLE, _CARRIER = TWO_ARM_STATE["target"], TWO_ARM_STATE["carrier"]
_FAILED, _CONTACTS, _COLLISION = (TWO_ARM_STATE[k] for k in ("failed", "contacts", "collision"))
_INSTRUMENTS = TWO_ARM_STATE["instruments"]
_BOX_SIZE = 7


@dataclass
class PsmNeedleRegraspConfig(PsmGraspConfig):
    """psm-needle-regrasp: the grasp tasks' fields (start_tip_xyz: the centre of PSM1's start, holding the
    needle), then the spread of that start, PSM2's start, the goal and the jaws' alignment."""

    # SurRoL's starts and goal: the middles of each arm's workspace, the 10.2 mm tip offset taken off.
    start_tip_xyz: list[float] = field(default_factory=lambda: [0.575, 0.045, 0.72])
    # Uniform per axis around start_tip_xyz (m): the middle third of SurRoL's PSM1 workspace.
    start_spread_xyz: list[float] = field(default_factory=lambda: [0.0083, 0.0117, 0.0083])
    psm2_start_tip_xyz: list[float] = field(default_factory=lambda: [0.575, -0.045, 0.72])
    goal_xyz: list[float] = field(default_factory=lambda: [0.575, -0.045, 0.72])  # the needle's midpoint
    goal_sigma: float = 0.005  # m, per axis (Gaussian), clipped at twice this
    tool_yaw: float = 0.5 * np.pi  # both jaws along the needle (world y)
    yaw_tolerance: float = 0.2  # rad, jaw heading to needle heading at the closing (psm-needle-pick's)
    max_episode_steps: int = 125

    def validate(self) -> None:
        super().validate()
        name = type(self).__name__
        for field_name in ("start_spread_xyz", "psm2_start_tip_xyz", "goal_xyz"):
            if len(getattr(self, field_name)) != 3:
                raise ValueError(f"{name}.{field_name}: expected 3 finite numbers, got {getattr(self, field_name)!r}")
        # Past 2 cm the needle starts beside PSM1's workspace rather than in it.
        Range(0.0, 0.02, "m").check(f"{name}.start_spread_xyz", list(self.start_spread_xyz))
        Range(0.0, 0.02, "m").check(f"{name}.goal_sigma", self.goal_sigma)
        rcm = np.asarray(Psm2MountConfig().xyz, float)
        for field_name in ("psm2_start_tip_xyz", "goal_xyz"):
            point = np.asarray(Range(-3.0, 3.0, "m").check(f"{name}.{field_name}", getattr(self, field_name)))
            reach = float(np.linalg.norm(point - rcm))
            if reach > 0.245:
                raise ValueError(
                    f"{name}.{field_name}: {getattr(self, field_name)!r} is {reach:.3f} m from PSM2's remote "
                    f"centre of motion {rcm.tolist()}; the instrument reaches 0.245 m at most"
                )
        if not 0.0 < self.yaw_tolerance < 0.5 * np.pi:
            raise ValueError(f"{name}.yaw_tolerance: expected an angle in (0, pi/2) rad, got {self.yaw_tolerance!r}")
        # The jaw frame is Rx(pi) Rz(tool_yaw): its x axis heads -tool_yaw, and with no wrist action it must lie
        # along the needle for either arm to grasp it.
        if abs(heading_error(NEEDLE_YAW, -self.tool_yaw)) > self.yaw_tolerance:
            raise ValueError(
                f"{name}.tool_yaw: expected the jaws along the needle (world y: +-pi/2 within yaw_tolerance "
                f"{self.yaw_tolerance!r} rad), got {self.tool_yaw!r}"
            )


def needle_regrasp_spec(name: str, config: PsmNeedleRegraspConfig):
    """psm-bi-peg-transfer's two-arm spec, the needle for the block."""
    spec = bi_peg_transfer_spec(name, config)
    extras = dict(spec.extras)
    extras.update(
        observation="PSM1 jaw tip - its grasp point on the needle (m)",
        context="PSM2 jaw tip - its grasp point (m, 3), goal - needle (m, 3), jaw apertures at the fingertips "
        "(m, PSM1 then PSM2), held by PSM1, held by PSM2 (0 or 1)",
        # The normalised env's per-component scales: PSM1 starts holding, so a held flag of 1 over state_scale
        # (14) would swamp the distances; the apertures in units of the open jaw's, the flags as they are.
        observation_scale=(float(config.state_scale),) * 9
        + (float(jaw_aperture(config.jaw_open_angle)),) * 2
        + (1.0, 1.0),
    )
    return replace(spec, extras=extras)


class NeedleRegraspTaskSystem(NoWitnessLeafSystem):
    """Observation, reward, success, contact and the two-arm grasp of the needle (module docstring).

    Inputs ``<arm>_position_measured`` (6) and ``<arm>_jaw_measured`` (1) for PSM1 and PSM2. Parameters set at
    reset: ``goal`` (3, world) and the pad (7). Discrete state (`TWO_ARM_STATE`), one update per control
    period: per arm its previous tip and jaw, whether it holds the needle and the needle's offset from its
    tip; the needle, the carrying arm, failed, contacts, collision."""

    def __init__(self, config: PsmNeedleRegraspConfig, X_W_rcms, rest_height):
        super().__init__()
        self.config = config
        self.rest_height = rest_height  # xy -> the height a dropped needle's centre comes to rest at
        self._X_W_rcm = [X.GetAsMatrix4() for X in X_W_rcms]
        self.instruments = [InstrumentSweep(config, X) for X in self._X_W_rcm]
        self._scratch = [np.eye(4), np.eye(4)]
        self._q = [self.DeclareVectorInputPort(f"{arm}_position_measured", 6) for arm in ARMS]
        self._jaw = [self.DeclareVectorInputPort(f"{arm}_jaw_measured", 1) for arm in ARMS]
        self._goal = self.DeclareNumericParameter(BasicVector(np.zeros(3)))
        self._pad = self.DeclareNumericParameter(BasicVector(np.zeros(_BOX_SIZE)))
        self._state = int(self.DeclareDiscreteState(TWO_ARM_STATE_SIZE))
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
            "target_position", 3, lambda c, o: o.SetFromVector(self._needle_of(c)), prerequisites_of_calc=depends
        )
        period = float(config.control_period)
        self.DeclarePeriodicDiscreteUpdateEvent(period, TASK_TICK_FRACTION * period, self._on_tick)

    # -- reset and privileged reads -------------------------------------------------------------------
    def jaw_tip_in_world(self, arm: int, q) -> np.ndarray:
        return jaw_tip_in_world(self._X_W_rcm[arm], self._scratch[arm], q)

    def jaw_heading(self, arm: int, q) -> float:
        """World heading (rad) of arm's jaw frame x axis, which psm-needle-pick's alignment reads."""
        x_axis = self._X_W_rcm[arm][:3, :3] @ kinematics.psm_jaw_tip(np.asarray(q, dtype=float))[:3, 0]
        return float(np.arctan2(x_axis[1], x_axis[0]))

    def set_episode(self, context, goal_W, needle_W, pad, start_tips_W, held_by: int, start_qs=(None, None)) -> None:
        """The episode's goal, pad and start; the needle held by arm `held_by` (its jaw closed on it)."""
        own = self.GetMyMutableContextFromRoot(context)
        own.get_mutable_numeric_parameter(self._goal).SetFromVector(np.asarray(goal_W, float))
        own.get_mutable_numeric_parameter(self._pad).SetFromVector(np.asarray(pad, float))
        state = np.zeros(TWO_ARM_STATE_SIZE)
        for arm in range(2):
            state[_TIPS[arm]] = start_tips_W[arm]
            state[_INSTRUMENTS[arm]] = self.instruments[arm].start(start_qs[arm], 0.0)
        state[_NEEDLE] = needle_W
        state[_HELD[held_by]] = 1.0
        state[_OFFSETS[held_by]] = np.asarray(needle_W, float) - np.asarray(start_tips_W[held_by], float)
        state[_CARRIER] = float(held_by)
        own.get_mutable_discrete_state(self._state).SetFromVector(state)

    def goal(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_numeric_parameter(self._goal).value())

    def state(self, context) -> np.ndarray:
        return np.array(self.GetMyContextFromRoot(context).get_discrete_state(self._state).get_value())

    @staticmethod
    def grasp_points(needle) -> list:
        """Each arm's grasp point (world) on the needle centred at `needle`: PSM1's towards +y, PSM2's -y."""
        return [[needle[0], needle[1] + side * GRASP_SPACING, needle[2]] for side in (1.0, -1.0)]

    # -- dynamics -------------------------------------------------------------------------------------
    def _tips(self, context) -> list:
        return [self.jaw_tip_in_world(arm, self._q[arm].Eval(context)).tolist() for arm in range(2)]

    def _needle_of(self, context) -> list:
        return carried_target(self._tips(context), context.get_discrete_state_vector().get_value().tolist())

    def _aligned(self, context, arm: int) -> bool:
        heading = self.jaw_heading(arm, self._q[arm].Eval(context))
        return abs(heading_error(NEEDLE_YAW, heading)) <= self.config.yaw_tolerance

    def _on_tick(self, context, discrete_state):
        c = self.config
        state = context.get_discrete_state_vector().get_value().tolist()
        tips = self._tips(context)
        jaws = [float(port.Eval(context)[0]) for port in self._jaw]
        pad = context.get_numeric_parameter(self._pad).value().tolist()
        # Both arms every step: each keeps where its instrument ended.
        contact = any(
            [any(touched_by(self.instruments, self._q, context, state, tips, jaws, arm, [pad])) for arm in range(2)]
        )
        state[_COLLISION] = float(contact)
        state[_CONTACTS] += float(contact)
        needle = carried_target(tips, state)
        two_arm_grasp(
            c,
            state,
            tips,
            jaws,
            needle,
            self.grasp_points(needle),
            lambda n: self.rest_height(n[:2]),
            can_grasp=lambda arm: self._aligned(context, arm),
        )
        for arm in range(2):
            state[_TIPS[arm]] = tips[arm]
            state[_PREVIOUS_JAW[arm]] = jaws[arm]
        discrete_state.set_value(self._state, np.array(state))

    def _signals(self, context) -> list:
        c = self.config
        state = context.get_discrete_state_vector().get_value().tolist()
        tips = self._tips(context)
        jaws = [float(port.Eval(context)[0]) for port in self._jaw]
        held = [state[_HELD[arm]] > 0.5 for arm in range(2)]
        needle = carried_target(tips, state)
        points = self.grasp_points(needle)
        goal = context.get_numeric_parameter(self._goal).value().tolist()
        errors = [[t - p for t, p in zip(tips[arm], points[arm])] for arm in range(2)]
        to_goal = [g - n for g, n in zip(goal, needle)]
        distance = smallvec.norm(np.array(to_goal))
        progress = distance
        if not held[TAKER]:
            progress += smallvec.norm(np.array(errors[TAKER]))
        if held[GIVER]:  # letting go is worth the success tolerance
            progress += c.success_threshold
        success = distance < c.success_threshold and held[TAKER] and not held[GIVER] and state[_FAILED] < 0.5
        collision = state[_COLLISION]
        if c.reward == "dense":
            reward = -progress - c.collision_penalty * collision
        else:
            reward = -float(not success) - c.collision_penalty * collision
        return two_arm_signals(errors, to_goal, jaws, held, reward, distance, success, state)


class PsmNeedleRegraspTask(SimTask):
    name = "psm-needle-regrasp"

    def __init__(self, config: PsmNeedleRegraspConfig | None = None, meshcat=None, station_factory=None):
        config = config or PsmNeedleRegraspConfig()
        config.validate()
        # Contact is analytic in both modes, so the plain station (no SceneGraph query) serves.
        super().__init__(config, task_spec(self.name, config), meshcat, station_factory or make_station)

    def _build(self, builder):
        c = self.config
        scene = SceneConfig(target="needle", include_tray=True)
        self.plant_config = PlantConfig(time_step=c.time_step, scene=scene, psm2_mount=Psm2MountConfig())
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
        for arm, label in enumerate(ARMS):
            control = add_psm_cartesian_control(builder, station, step_bound=c.step_bound, arm=label)
            builder.Connect(split.get_output_port(2 * arm), control.increment_input)
            builder.Connect(
                split.get_output_port(2 * arm + 1), add_jaw_command(builder, station, c.jaw_open_angle, label)
            )
        builder.ExportInput(split.get_input_port(), "action")
        tray = np.asarray(scene.tray_xyz, float)
        half_pad = 0.5 * np.asarray(PAD_SIZE_XY)
        self.pad = np.array([*tray[:2], scene.pad_top_z - 0.5 * PAD_THICKNESS, *half_pad, 0.5 * PAD_THICKNESS, 0.0])
        half_height = 0.5 * TARGETS[scene.target]().size[2]
        rest_on_pad, rest_on_table = scene.pad_top_z + half_height, float(scene.table_top_xyz[2]) + half_height

        def rest_height(xy):  # where a dropped needle comes to lie, as psm-needle-pick's
            return rest_on_pad if np.all(np.abs(np.asarray(xy) - tray[:2]) <= half_pad) else rest_on_table

        task = NeedleRegraspTaskSystem(c, self.X_W_rcms, rest_height)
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

    def _reset(self, rng):
        c = self.config
        spread = np.asarray(c.start_spread_xyz, float)
        giver_tip = self.start_tips[GIVER] + rng.uniform(-spread, spread)
        taker_tip = self.start_tips[TAKER] + rng.uniform(-c.start_noise, c.start_noise, 3)
        goal = np.asarray(c.goal_xyz, float) + np.clip(
            rng.normal(0.0, c.goal_sigma, 3), -2 * c.goal_sigma, 2 * c.goal_sigma
        )
        # PSM1's jaw closed on its grasp point: the needle's midpoint GRASP_SPACING towards PSM2's side.
        needle = giver_tip - [0.0, GRASP_SPACING, 0.0]
        # SurRoL's handover: the needle's midpoint over the arms' middle (y between the two remote centres).
        middle_y = 0.5 * (self.X_W_rcms[0].translation()[1] + self.X_W_rcms[1].translation()[1])
        self.handover = np.array([needle[0], middle_y, needle[2]])
        tips = [giver_tip, taker_tip]
        self.station.set_arm_positions(
            self.context,
            psm_q=self.start_joints(0, tips[0]),
            jaw=0.0,
            ecm_q=np.asarray(kinematics.ECM_HOME, float),
            psm2_q=self.start_joints(1, tips[1]),
            psm2_jaw=0.0,
        )
        self.station.set_scene_poses(self.context, target=NEEDLE_YAW)
        self.task_system.set_episode(
            self.context,
            goal,
            needle,
            self.pad,
            tips,
            held_by=GIVER,
            start_qs=[self.start_joints(arm, tips[arm]) for arm in range(2)],
        )
        self._goal = goal

    def info_from(self, signals) -> dict:
        info = super().info_from(signals)
        info.update({name: bool(signals[self._extra_index[name]] > 0.5) for name in BI_SIGNALS if name != "contacts"})
        info["contacts"] = int(signals[self._extra_index["contacts"]])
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

    def needle(self) -> np.ndarray:
        system = self.task_system
        return np.array(system.GetOutputPort("target_position").Eval(system.GetMyContextFromRoot(self.context)))

    def grasp_points(self) -> list:
        return [np.array(p) for p in self.task_system.grasp_points(self.needle().tolist())]

    def held(self) -> tuple:
        """Whether (PSM1, PSM2) hold the needle."""
        state = self.task_system.state(self.context)
        return bool(state[_HELD[0]] > 0.5), bool(state[_HELD[1]] > 0.5)


class PsmNeedleRegraspOracle:
    """SurRoL's regrasp, each step to the current waypoint of each arm (which one follows from the state): PSM1
    carries the needle to the handover over the arms' middle while PSM2 waits above its grasp point there (jaw
    open); PSM2 comes down and closes, PSM1 opens and rises clear, PSM2 carries the needle to the goal.
    Privileged: the true tips, jaws, needle, goal, grasp points and held flags."""

    def __init__(self, task, gain: float = 1.0):
        if not gain > 0:
            raise ValueError(f"gain: expected a positive number, got {gain!r}")
        self.task, self.gain = task, float(gain)

    def act(self, observation) -> np.ndarray:
        task, c = self.task, self.task.config
        tips, jaws, needle, goal, points = task.jaw_tips(), task.jaws(), task.needle(), task.goal(), task.grasp_points()
        held = task.held()
        handover = task.handover
        clearance = np.array([0.0, 0.0, ORACLE_CLEARANCE])
        # PSM2's wait above its grasp point with the needle at the handover.
        wait = handover + (points[TAKER] - needle) + clearance
        moves = [np.zeros(3), np.zeros(3)]
        jaw = [ORACLE_JAW_OPEN, ORACLE_JAW_OPEN]
        if held[GIVER] and not held[TAKER]:  # PSM1 carries to the handover, PSM2 comes down and closes
            jaw[GIVER] = -1.0
            moves[GIVER] = handover - needle
            if np.linalg.norm(needle - handover) > ORACLE_ALIGNED:
                moves[TAKER] = wait - tips[TAKER]
            elif np.linalg.norm(tips[TAKER][:2] - points[TAKER][:2]) > ORACLE_ALIGNED:
                moves[TAKER] = wait - tips[TAKER]  # over the grasp point first, then straight down
            elif np.linalg.norm(tips[TAKER] - points[TAKER]) > 0.5 * c.grasp_tolerance or jaws[TAKER] < c.jaw_open_min:
                moves[TAKER] = points[TAKER] - tips[TAKER]
            else:
                jaw[TAKER] = -1.0
        elif held[TAKER] and held[GIVER]:  # both hold: PSM1 lets go
            jaw[TAKER] = -1.0
        elif held[TAKER]:  # PSM2 holds: PSM1 rises clear, then PSM2 carries the needle to the goal
            jaw[TAKER] = -1.0
            clear = points[GIVER] + clearance
            moves[GIVER] = clear - tips[GIVER]
            if tips[GIVER][2] >= clear[2] - ORACLE_ALIGNED:
                moves[TAKER] = goal - needle
        spec = task.spec
        action = np.concatenate([self.gain * moves[0], [jaw[0]], self.gain * moves[1], [jaw[1]]])
        return np.clip(action, spec.low, spec.high)
