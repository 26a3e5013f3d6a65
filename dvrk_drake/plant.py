"""The dVRK MultibodyPlant: PSM + ECM (+ an optional second PSM, PSM2) + scene, configured by typed
dataclasses.

World frame: z up; the PSM and ECM are welded to the world at their RCM (``psm_rcm`` / ``ecm_rcm``
frames, the arms' DH frame 0). PSM2, when ``PlantConfig.psm2_mount`` places it, is a second copy of the PSM
model (model instance ``psm2``, the same link and frame names) welded at its own RCM. Scene defaults are
SurRoL's PSM scene in real metres (docs/sources.md). Joints are always addressed by name (``DvrkPlant.joint``).

Position control is plant-side PD on every active joint (``JointActuator`` gains, fed through the
plant's desired-state input ports) with gravity switched off for the arms: perfect gravity
compensation, the pattern of manipulation's ``JointStiffnessDriver``. The mimic couplers (visual
parallelogram, jaw fingers) need the SAP solver, so the plant is always discrete SAP.

SAP (Drake 1.51) can fail to converge on a step from a state at rest to within rounding (every joint at its PD
target, velocities about 1e-7 or exactly zero, no limit or contact active): measured on psm-gauze-retrieve,
where most of greedy-z's episodes ended so. The same step converges from velocities 1e-12 higher.
`advance_past_sap_stalls` advances a simulator and, from a start at rest, where a step fails so, restores the
state the call started from, adds a nudge to every velocity of the plant and advances again (each of
`SAP_NUDGES` in turn): a change no measurement can see, taken only where the step could not be taken at
all.

The movable scene parts (gauze, needle, block, target and distractor cubes, no-go boxes) are not plant bodies:
``ScenePartsSource`` registers them with SceneGraph as its own geometry source and poses them from an
input port and its state, so they move exactly and for free in both station modes.

Collision geometry (the instrument, table, tray, peg board: the URDFs' ``<collision>`` elements; every
scene part's box) is SceneGraph geometry with the proximity role only, for contact *measured* by the tasks
(``dvrk_drake.contact``). The plant registers none of it: ``build_plant`` parses each URDF without its ``<collision>`` elements and
registers those shapes with SceneGraph on the bodies' frames itself. A plant with collision geometry runs
a contact query at every step even when every pair is filtered (measured: about a fifth of a multibody
scene-task step); this one never queries, applies no contact forces, and its dynamics are those of the
models without collision geometry. Every pair of proximity geometries is also filtered out
(``exclude_all_collisions``), so none would reach a plant that did query (a pair with a scene part, a
geometry the plant does not own, makes it throw); ``dvrk_drake.contact.ContactStation`` lets the
instrument's pairs through again for its own query.
"""

from dataclasses import dataclass, field
from xml.etree import ElementTree

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    Cylinder,
    FramePoseVector,
    GeometryFrame,
    GeometryInstance,
    GeometrySet,
    IllustrationProperties,
    PerceptionProperties,
    ProximityProperties,
    RenderLabel,
    Rgba,
    Role,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.multibody.tree import PdControllerGains

from dvrk_drake import kinematics, urdf_builder
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.paths import model_path
from dvrk_drake.validation import Range, check_fields

PSM_ACTIVE = tuple(kinematics.PSM_JOINTS) + ("jaw",)
ECM_ACTIVE = tuple(kinematics.ECM_JOINTS)
# The arm labels of a plant, in command order; the PSM labels share the PSM model.
PSM_LABELS = ("psm", "psm2")
ARM_LABELS = ("psm", "ecm", "psm2")


def active_joints(arm: str) -> tuple[str, ...]:
    """The commanded joints of arm label `arm` ('psm', 'ecm', 'psm2'), contract order (a PSM's jaw last)."""
    if arm not in ARM_LABELS:
        raise ValueError(f"arm: expected one of {ARM_LABELS}, got {arm!r}")
    return PSM_ACTIVE if arm in PSM_LABELS else ECM_ACTIVE


# ----------------------------------------------------------------------------------------------
# configuration (every default lives here)


@dataclass
class MountConfig:
    """World pose of an arm's RCM frame (DH frame 0): position (m) and roll-pitch-yaw (degrees)."""

    xyz: list[float]
    rpy_deg: list[float]

    def transform(self, name: str = "mount") -> RigidTransform:
        if len(self.xyz) != 3 or len(self.rpy_deg) != 3:
            raise ValueError(
                f"{name}: expected xyz and rpy_deg as 3 finite numbers each, got {self.xyz}, {self.rpy_deg}"
            )
        check_fields(self, name, MOUNT_RANGES)
        return RigidTransform(RollPitchYaw(np.radians(np.asarray(self.rpy_deg, float))), np.asarray(self.xyz, float))


# Where a dVRK arm's RCM can be in a lab cell (m, about the world origin) and its orientation (degrees,
# one turn either way: angles are the user's, not wrapped for them).
WORKSPACE = Range(-3.0, 3.0, "m")
MOUNT_RANGES = {"xyz": WORKSPACE, "rpy_deg": Range(-360.0, 360.0, "deg")}


def _psm_mount() -> MountConfig:
    # SurRoL PSM1 RCM in real metres, Rz(-110 deg) (docs/sources.md).
    return MountConfig(xyz=[0.5071, 0.0736, 0.8524], rpy_deg=[0.0, 0.0, -110.0])


@dataclass
class Psm2MountConfig(MountConfig):
    """The second PSM's RCM. Defaults: SurRoL's bimanual PSM2 in real metres, Rz(-70 deg), the default PSM1
    mirrored in the xz plane (docs/sources.md); a field left out of the YAML keeps its default."""

    xyz: list[float] = field(default_factory=lambda: [0.5071, -0.0736, 0.8524])
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, -70.0])


def _ecm_mount() -> MountConfig:
    # Scope 60 deg below horizontal, looking along +x at the tray centre: at home insertion
    # (0.12 m) the scope tip is 0.15 m from the pad centre (0.55, 0, 0.6813). The roll about the scope
    # (R = Ry(-30 deg) Rz(90 deg)) makes the image upright with the camera mount Rz(pi) of camera.py:
    # image right = world -y, image down = towards the viewer (-x). The arm arches over from +x.
    return MountConfig(xyz=[0.415, 0.0, 0.916], rpy_deg=[-30.0, 0.0, 90.0])


@dataclass
class GainsConfig:
    """Plant-side PD gains per active joint, contract order (PSM: 6 joints + jaw; ECM: 4)."""

    kp: list[float]
    kd: list[float]


def _psm_gains() -> GainsConfig:
    # Measured on the generated URDF at time_step 0.01: a joint step settles to < 1.5 % within
    # 0.05 s and to < 0.1 % within 0.1 s (one control period).
    return GainsConfig(
        kp=[4800.0, 4800.0, 32000.0, 32.0, 16.0, 16.0, 16.0], kd=[40.0, 40.0, 240.0, 0.08, 0.02, 0.02, 0.02]
    )


def _ecm_gains() -> GainsConfig:
    return GainsConfig(kp=[12800.0, 12800.0, 64000.0, 320.0], kd=[160.0, 160.0, 600.0, 2.0])


# The movable target kinds and their part specs (the cube's size is SceneConfig.cube_size).
TARGETS = {
    "gauze": urdf_builder.gauze_spec,
    "needle": urdf_builder.needle_spec,
    "block": urdf_builder.block_spec,
    "cube": urdf_builder.cube_spec,
}


@dataclass
class SceneConfig:
    """Scene placement (world, m). The target is the body `scene_target_position` moves."""

    table_top_xyz: list[float] = field(default_factory=lambda: [0.5, 0.0, 0.676])  # centre of the table top
    tray_xyz: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.6751])  # tray base (pad top 0.6813)
    include_table: bool = True
    include_tray: bool = True
    # SurRoL's peg board, standing on the table where the tray does (its centre 0.6861, 11 mm above the base).
    include_peg_board: bool = False
    peg_board_xyz: list[float] = field(default_factory=lambda: [0.55, 0.0, 0.6751])  # board base
    # 'gauze' (PSM tasks) | 'needle' (psm-needle-pick) | 'block' (psm-peg-transfer) | 'cube' (ECM tasks)
    target: str = "gauze"
    target_xyz: list[float] | None = None  # default: on the pad centre (gauze) or on the table (cube)
    cube_size: float = urdf_builder.DEFAULT_CUBE_SIZE
    distractor_count: int = 0  # extra cubes, colours cycling through urdf_builder.DISTRACTOR_COLOURS
    # No-go volumes (tissue, another instrument): one box per entry, its full size (m); posed at reset.
    obstacle_sizes: list[list[float]] = field(default_factory=list)

    def validate(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"SceneConfig.target: expected one of {tuple(TARGETS)}, got {self.target!r}")
        check_fields(self, "SceneConfig", SCENE_RANGES)
        for k, size in enumerate(self.obstacle_sizes):
            if len(size) != 3:
                raise ValueError(f"SceneConfig.obstacle_sizes[{k}]: expected 3 positive lengths (m), got {size!r}")
            Range(1e-4, 1.0, "m").check(f"SceneConfig.obstacle_sizes[{k}]", size)
        optional = ("target_xyz",) if self.target_xyz is not None else ()
        for name in ("table_top_xyz", "tray_xyz", "peg_board_xyz") + optional:
            if len(getattr(self, name)) != 3:
                raise ValueError(f"SceneConfig.{name}: expected 3 finite numbers, got {getattr(self, name)!r}")
            WORKSPACE.check(f"SceneConfig.{name}", getattr(self, name))

    @property
    def pad_top_z(self) -> float:
        return float(self.tray_xyz[2]) + urdf_builder.TRAY_PAD_TOP

    @property
    def peg_board_top_z(self) -> float:
        return float(self.peg_board_xyz[2]) + urdf_builder.PEG_BOARD_SIZE[2]

    def default_target_xyz(self) -> np.ndarray:
        if self.target_xyz is not None:
            return np.asarray(self.target_xyz, float)
        if self.target != "cube":  # lying on the pad
            return np.array([self.tray_xyz[0], self.tray_xyz[1], self.pad_top_z + 0.5 * TARGETS[self.target]().size[2]])
        return np.array([self.tray_xyz[0], self.tray_xyz[1], self.table_top_xyz[2] + 0.5 * self.cube_size])


# A cube the instruments can see and grasp (1 mm to 10 cm); as many distractors as a table holds.
SCENE_RANGES = {"cube_size": Range(1e-3, 0.1, "m"), "distractor_count": Range(0, 64, integer=True)}
PLANT_RANGES = {"effort_scale": Range(1e-3, 100.0), "time_step": Range(1e-5, 0.1, "s")}
GAIN_RANGES = {"kp": Range(0.0, 1e7), "kd": Range(0.0, 1e5)}


@dataclass
class PlantConfig:
    # s; multibody mode. ~0.26 ms per SAP step for both arms here (2-core VM), so 0.01 s gives ~390
    # env-steps/s at a 0.1 s control period (0.004 s: ~150); PD tracking stays exact at rest.
    time_step: float = 0.01
    psm_mount: MountConfig = field(default_factory=_psm_mount)
    ecm_mount: MountConfig = field(default_factory=_ecm_mount)
    # A second PSM's RCM (Psm2MountConfig() is SurRoL's place); None: no PSM2. It has psm_gains (the same arm).
    psm2_mount: Psm2MountConfig | None = None
    psm_gains: GainsConfig = field(default_factory=_psm_gains)
    ecm_gains: GainsConfig = field(default_factory=_ecm_gains)
    scene: SceneConfig = field(default_factory=SceneConfig)
    # Actuator effort limits = this x dVRK ftmax. 10 because the primitive-shape inertias are estimates and
    # the real arm is counterbalanced; at 1x, large joint steps saturate the PD and overshoot.
    effort_scale: float = 10.0

    def validate(self) -> None:
        check_fields(self, "PlantConfig", PLANT_RANGES)
        for name, count in (("psm_gains", len(PSM_ACTIVE)), ("ecm_gains", len(ECM_ACTIVE))):
            gains = getattr(self, name)
            if len(gains.kp) != count or len(gains.kd) != count:
                raise ValueError(f"PlantConfig.{name}: expected {count} non-negative kp and kd, got {gains}")
            check_fields(gains, f"PlantConfig.{name}", GAIN_RANGES)
        self.psm_mount.transform("PlantConfig.psm_mount")
        self.ecm_mount.transform("PlantConfig.ecm_mount")
        if self.psm2_mount is not None:
            self.psm2_mount.transform("PlantConfig.psm2_mount")
        self.scene.validate()

    @property
    def arms(self) -> tuple[str, ...]:
        """The arm labels this plant has, in command order."""
        return ("psm", "ecm") + (() if self.psm2_mount is None else ("psm2",))


# ----------------------------------------------------------------------------------------------
# joints by name


@dataclass(frozen=True)
class Mimic:
    follower: str
    leader: str
    multiplier: float


def mimic_joints(arm: str) -> tuple[Mimic, ...]:
    """The mimic followers of an arm's URDF, read from the generator's description."""
    robot = urdf_builder.psm_robot() if arm in PSM_LABELS else urdf_builder.ecm_robot()
    return tuple(Mimic(j.name, j.mimic[0], float(j.mimic[1])) for j in robot.joints if j.mimic is not None)


@dataclass
class DvrkPlant:
    """A finalised plant and the handles to address it by name."""

    plant: MultibodyPlant
    psm: object  # ModelInstanceIndex
    ecm: object
    config: PlantConfig
    X_W_psm_rcm: RigidTransform
    X_W_ecm_rcm: RigidTransform
    psm2: object = None  # ModelInstanceIndex, None without a PSM2
    X_W_psm2_rcm: RigidTransform | None = None

    @property
    def arms(self) -> tuple[str, ...]:
        """The arm labels of this plant, in command order ('psm', 'ecm', then 'psm2' when it has one)."""
        return ("psm", "ecm") + (() if self.psm2 is None else ("psm2",))

    def instance(self, arm: str):
        """The model instance of arm label `arm`; ValueError for an arm this plant does not have."""
        if arm not in self.arms:
            raise ValueError(
                f"arm {arm!r}: this plant has {self.arms}"
                + (" (PlantConfig.psm2_mount places a PSM2)" if arm == "psm2" else "")
            )
        return getattr(self, arm)

    def joint(self, arm: str, name: str):
        return self.plant.GetJointByName(name, self.instance(arm))

    def position_indices(self, arm: str, names) -> np.ndarray:
        """Indices in the full plant position vector of the named joints."""
        return np.array([self.joint(arm, n).position_start() for n in names], dtype=int)

    def command_to_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Matrix M and offset b with q_plant = M @ command + b, mimic joints included; the command is
        [psm 6, jaw, ecm 4] (11), and [psm 6, jaw, ecm 4, psm2 6, psm2 jaw] (18) with a PSM2."""
        plant = self.plant
        order = [(arm, name) for arm in self.arms for name in active_joints(arm)]
        columns = {key: column for column, key in enumerate(order)}
        M = np.zeros((plant.num_positions(), len(order)))
        for (arm, name), column in columns.items():
            M[self.joint(arm, name).position_start(), column] = 1.0
        for arm in self.arms:
            for mimic in mimic_joints(arm):
                M[self.joint(arm, mimic.follower).position_start(), columns[(arm, mimic.leader)]] = mimic.multiplier
        return M, np.zeros(plant.num_positions())

    def set_positions(self, context, psm_q=None, jaw=None, ecm_q=None, psm2_q=None, psm2_jaw=None) -> None:
        """Set arm joints (and their mimic followers) in a plant context; zero their velocities."""
        plant = self.plant
        values = {}
        for arm, names, q in (
            ("psm", kinematics.PSM_JOINTS, psm_q),
            ("psm", ("jaw",), None if jaw is None else [jaw]),
            ("ecm", kinematics.ECM_JOINTS, ecm_q),
            ("psm2", kinematics.PSM_JOINTS, psm2_q),
            ("psm2", ("jaw",), None if psm2_jaw is None else [psm2_jaw]),
        ):
            if q is None:
                continue
            self.instance(arm)  # a PSM2 value on a plant without one is an error, not ignored
            q = np.asarray(q, float).reshape(-1)
            if q.shape != (len(names),) or not np.all(np.isfinite(q)):
                raise ValueError(f"{arm} joints {names}: expected {len(names)} finite values, got {q}")
            values.update({(arm, n): float(v) for n, v in zip(names, q)})
        for arm in self.arms:
            for mimic in mimic_joints(arm):
                if (arm, mimic.leader) in values:
                    values[(arm, mimic.follower)] = mimic.multiplier * values[(arm, mimic.leader)]
        q = plant.GetPositions(context)
        v = plant.GetVelocities(context)
        for (arm, name), value in values.items():
            joint = self.joint(arm, name)
            q[joint.position_start()] = value
            v[joint.velocity_start()] = 0.0
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)


def _add_model(parser: Parser, name: str, collisions: list, instance_name: str | None = None):
    """Parse models/<name>.urdf without its ``<collision>`` elements, which go to `collisions` as (model
    instance, link name, element) for `_register_collisions`; `instance_name` renames the model (a second
    copy of one URDF needs its own name)."""
    root = ElementTree.parse(model_path(f"{name}.urdf")).getroot()
    if instance_name is not None:
        root.set("name", instance_name)
    found = []
    for link in root.iter("link"):
        for element in link.findall("collision"):
            link.remove(element)
            found.append((link.get("name"), element))
    (instance,) = parser.AddModelsFromString(ElementTree.tostring(root, encoding="unicode"), "urdf")
    collisions += [(instance, link, element) for link, element in found]
    return instance


def _register_collisions(plant: MultibodyPlant, scene_graph: SceneGraph, collisions: list) -> None:
    """Register the URDFs' collision shapes (urdf_builder writes boxes and cylinders) with SceneGraph on their
    bodies' frames, proximity role only: SceneGraph's geometry, not the plant's collision geometry."""
    for instance, link, element in collisions:
        origin = element.find("origin")
        X_BG = RigidTransform(
            RollPitchYaw(np.fromstring(origin.get("rpy"), sep=" ")), np.fromstring(origin.get("xyz"), sep=" ")
        )
        (geometry,) = list(element.find("geometry"))
        if geometry.tag == "box":
            shape = Box(*np.fromstring(geometry.get("size"), sep=" "))
        elif geometry.tag == "cylinder":
            shape = Cylinder(float(geometry.get("radius")), float(geometry.get("length")))
        else:
            raise ValueError(f"{link}: collision <{geometry.tag}>, expected <box> or <cylinder>")
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(link, instance).index())
        name = f"{plant.GetModelInstanceName(instance)}::{element.get('name')}"
        geometry_id = scene_graph.RegisterGeometry(plant.get_source_id(), frame, GeometryInstance(X_BG, shape, name))
        scene_graph.AssignRole(plant.get_source_id(), geometry_id, ProximityProperties())


def _add_arm(
    parser: Parser,
    plant: MultibodyPlant,
    arm: str,
    X_W_rcm: RigidTransform,
    gains: GainsConfig,
    effort_scale: float,
    collisions: list,
):
    """Arm label `arm` ('psm', 'ecm', 'psm2': a second copy of the PSM model) welded at its RCM, actuated."""
    model = "psm" if arm in PSM_LABELS else "ecm"
    instance = _add_model(parser, model, collisions, instance_name=arm)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(f"{model}_rcm", instance), X_W_rcm)
    names = active_joints(arm)
    effort = kinematics.PSM_MODEL.effort_max if model == "psm" else kinematics.ECM_MODEL.effort_max
    for i, name in enumerate(names):
        joint = plant.GetJointByName(name, instance)
        actuator = plant.AddJointActuator(f"{arm}_{name}", joint, float(effort_scale * effort[i]))
        actuator.set_controller_gains(PdControllerGains(p=float(gains.kp[i]), d=float(gains.kd[i])))
    # Perfect gravity compensation (the real arms compensate gravity in their controller).
    plant.set_gravity_enabled(instance, False)
    return instance


def build_plant(config: PlantConfig | None = None, scene_graph: SceneGraph | None = None, builder=None) -> DvrkPlant:
    """PSM + ECM (+ PSM2 when ``config.psm2_mount`` places it) + static scene (table, tray) in a discrete SAP
    plant, finalised.

    With `builder`, the plant is added to it (and wired to `scene_graph`, which must be in the builder);
    without, it stays outside any diagram (the kinematic station poses its geometry from joint values).
    """
    config = config or PlantConfig()
    config.validate()
    plant = MultibodyPlant(config.time_step)
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    if scene_graph is not None:
        plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    X_W_psm = config.psm_mount.transform("PlantConfig.psm_mount")
    X_W_ecm = config.ecm_mount.transform("PlantConfig.ecm_mount")
    collisions = []
    psm = _add_arm(parser, plant, "psm", X_W_psm, config.psm_gains, config.effort_scale, collisions)
    ecm = _add_arm(parser, plant, "ecm", X_W_ecm, config.ecm_gains, config.effort_scale, collisions)
    psm2, X_W_psm2 = None, None
    if config.psm2_mount is not None:  # after the ECM: a single-arm plant's indices are unchanged
        X_W_psm2 = config.psm2_mount.transform("PlantConfig.psm2_mount")
        psm2 = _add_arm(parser, plant, "psm2", X_W_psm2, config.psm_gains, config.effort_scale, collisions)
    scene = config.scene
    for include, name, xyz in (
        (scene.include_table, "table", scene.table_top_xyz),
        (scene.include_tray, "tray_pad", scene.tray_xyz),
        (scene.include_peg_board, "peg_board", scene.peg_board_xyz),
    ):
        if include:
            instance = _add_model(parser, name, collisions)
            plant.WeldFrames(
                plant.world_frame(), plant.GetFrameByName(name, instance), RigidTransform(np.asarray(xyz, float))
            )
    plant.Finalize()
    if scene_graph is not None:
        _register_collisions(plant, scene_graph, collisions)
        exclude_all_collisions(scene_graph)
    if builder is not None:
        builder.AddSystem(plant)
        plant.set_name("plant")
        if scene_graph is not None:
            builder.Connect(
                plant.get_geometry_pose_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
            )
            builder.Connect(scene_graph.get_query_output_port(), plant.get_geometry_query_input_port())
    return DvrkPlant(plant, psm, ecm, config, X_W_psm, X_W_ecm, psm2, X_W_psm2)


def exclude_all_collisions(scene_graph: SceneGraph) -> None:
    """Filter out every pair of the proximity geometries registered so far (per-pair distance queries, which
    ignore filters, still measure them all)."""
    geometries = scene_graph.model_inspector().GetAllGeometryIds(Role.kProximity)
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(geometries)))


# ----------------------------------------------------------------------------------------------
# movable scene parts


@dataclass(frozen=True)
class ScenePart:
    name: str
    spec: urdf_builder.PartSpec
    label: int  # RenderLabel value in the camera's label image


# Label of the first no-go box in the camera's label image (targets 1000, distractors 1001...).
OBSTACLE_LABEL = 2000


def scene_parts(scene: SceneConfig) -> tuple[ScenePart, ...]:
    """The target first, then the distractor cubes, then the no-go boxes."""
    parts = []
    if scene.target == "cube":
        parts.append(
            ScenePart("target", urdf_builder.cube_spec(urdf_builder.TARGET_CUBE_COLOUR, scene.cube_size), 1000)
        )
    else:
        parts.append(ScenePart("target", TARGETS[scene.target](), 1000))
    colours = urdf_builder.DISTRACTOR_COLOURS
    for k in range(scene.distractor_count):
        parts.append(
            ScenePart(f"distractor_{k}", urdf_builder.cube_spec(colours[k % len(colours)], scene.cube_size), 1001 + k)
        )
    for k, size in enumerate(scene.obstacle_sizes):
        spec = urdf_builder.PartSpec(f"obstacle_{k}", tuple(float(v) for v in size), urdf_builder.OBSTACLE_RGBA, 0.0)
        parts.append(ScenePart(f"obstacle_{k}", spec, OBSTACLE_LABEL + k))
    return tuple(parts)


class ScenePartsSource(NoWitnessLeafSystem):
    """Poses the movable scene parts in SceneGraph.

    Input ``target_position`` (3, world): the target's position (orientation: its yaw in the state).
    Abstract state: the distractors' poses and the target yaw, set at reset via ``set_poses``. The
    pose output depends only on the input and that state, so it is computed only when geometry is
    queried after one of them changed.
    """

    def __init__(self, scene_graph: SceneGraph, scene: SceneConfig):
        super().__init__()
        scene.validate()
        self.parts = scene_parts(scene)
        self.source_id = scene_graph.RegisterSource("dvrk_scene_parts")
        # One of each per part, in `parts` order: its frame and its (first) box.
        self.frame_ids, self.geometry_ids = [], []
        for part in self.parts:
            frame_id = scene_graph.RegisterFrame(self.source_id, GeometryFrame(part.name))
            rgba = Rgba(*part.spec.rgba)
            boxes = part.spec.boxes()
            for k, (size, centre) in enumerate(boxes):
                name = part.spec.name if len(boxes) == 1 else f"{part.spec.name}_{k}"
                box = GeometryInstance(RigidTransform(np.asarray(centre, float)), Box(*size), name)
                geometry_id = scene_graph.RegisterGeometry(self.source_id, frame_id, box)
                illustration = IllustrationProperties()
                illustration.AddProperty("phong", "diffuse", rgba)
                scene_graph.AssignRole(self.source_id, geometry_id, illustration)
                perception = PerceptionProperties()
                perception.AddProperty("phong", "diffuse", rgba)
                perception.AddProperty("label", "id", RenderLabel(part.label))
                scene_graph.AssignRole(self.source_id, geometry_id, perception)
                scene_graph.AssignRole(self.source_id, geometry_id, ProximityProperties())
                if k == 0:
                    self.geometry_ids.append(geometry_id)
            self.frame_ids.append(frame_id)
        exclude_all_collisions(scene_graph)
        self.target_input = self.DeclareVectorInputPort("target_position", 3)
        self._distractor_count = int(scene.distractor_count)
        # Until a task places them: distractors in a row at the table's edge, no-go boxes far below the table.
        default = {
            "target_yaw": 0.0,
            "distractors": [self._default_distractor(scene, k) for k in range(self._distractor_count)],
            "obstacles": [RigidTransform([0.0, 0.0, -10.0]) for _ in scene.obstacle_sizes],
        }
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(default))
        self._default_target = scene.default_target_xyz()
        self.DeclareAbstractOutputPort(
            "geometry_pose",
            lambda: AbstractValue.Make(FramePoseVector()),
            self._calc_poses,
            prerequisites_of_calc={self.target_input.ticket(), self.abstract_state_ticket(self._state_index)},
        )

    @staticmethod
    def _default_distractor(scene: SceneConfig, k: int) -> RigidTransform:
        # A row along the table's far edge until a task places them.
        x0, y0, z0 = scene.table_top_xyz
        return RigidTransform([x0 + 0.15, y0 - 0.2 + 0.03 * k, z0 + 0.5 * scene.cube_size])

    def _calc_poses(self, context, output):
        state = context.get_abstract_state(self._state_index).get_value()
        if self.target_input.HasValue(context):
            p_target = self.target_input.Eval(context)
        else:
            p_target = self._default_target
        poses = output.get_mutable_value()
        poses.clear()
        poses.set_value(self.frame_ids[0], RigidTransform(RollPitchYaw(0, 0, state["target_yaw"]), p_target))
        for frame_id, X in zip(self.frame_ids[1:], state["distractors"] + state["obstacles"]):
            poses.set_value(frame_id, X)

    def set_poses(self, context, target_yaw=None, distractors=None, obstacles=None) -> None:
        state = dict(context.get_abstract_state(self._state_index).get_value())
        if target_yaw is not None:
            state["target_yaw"] = float(target_yaw)
        if distractors is not None:
            distractors = list(distractors)
            if len(distractors) != self._distractor_count:
                raise ValueError(
                    f"distractors: expected {self._distractor_count} poses "
                    f"(SceneConfig.distractor_count), got {len(distractors)}"
                )
            state["distractors"] = [X if isinstance(X, RigidTransform) else _pose_from(X) for X in distractors]
        if obstacles is not None:
            obstacles = list(obstacles)
            if len(obstacles) != len(state["obstacles"]):
                raise ValueError(
                    f"obstacles: expected {len(state['obstacles'])} poses (SceneConfig.obstacle_sizes), "
                    f"got {len(obstacles)}"
                )
            state["obstacles"] = [X if isinstance(X, RigidTransform) else _pose_from(X) for X in obstacles]
        context.get_mutable_abstract_state(self._state_index).set_value(state)

    def get_poses(self, context) -> dict:
        return dict(context.get_abstract_state(self._state_index).get_value())


def _pose_from(value) -> RigidTransform:
    """A RigidTransform from a 4x4 matrix, (x, y, z) or (x, y, z, yaw)."""
    array = np.asarray(value, float)
    if array.shape == (4, 4):
        return RigidTransform(array)
    if array.shape == (3,):
        return RigidTransform(array)
    if array.shape == (4,):
        return RigidTransform(RollPitchYaw(0, 0, array[3]), array[:3])
    raise ValueError(
        f"distractor pose: expected a RigidTransform, 4x4 matrix, (x, y, z) or (x, y, z, yaw), got {value!r}"
    )


#: What marks Drake's error for a discrete step SAP could not take.
SAP_FAILURE = "failed to converge"
#: Velocities (rad/s or m/s) added to every plant velocity, one per try again of a failed step, before the
#: error goes to the caller. The largest moves a joint 1e-7 rad or m over a 10 ms plant step, below any
#: measurement; 1e-5 takes the step a joint resting on its limit stalls on, where 1e-6 did not.
SAP_NUDGES = (1e-12, 1e-9, 1e-6, 1e-5)
#: Fastest joint speed (rad/s or m/s) at which a step counts as starting at rest, so that its start is saved.
SAP_REST_SPEED = 1e-3


def advance_past_sap_stalls(simulator, plant, time: float, saved) -> int:
    """``simulator.AdvanceTo(time)``; from a start at rest (no plant velocity above SAP_REST_SPEED), where a
    step of `plant` (a subsystem of the simulator's diagram) fails to converge, restore the state the call
    started from, add the next of SAP_NUDGES to the plant's velocities and advance again. `saved` is a context of
    the simulator's diagram (a Clone the caller keeps, reused so no step allocates one). Returns the number of
    nudges; raises the solver's RuntimeError after all of them, or at once for any other error."""
    context = simulator.get_mutable_context()
    if max(map(abs, plant.GetVelocities(plant.GetMyContextFromRoot(context)).tolist())) > SAP_REST_SPEED:
        simulator.AdvanceTo(time)  # moving: the stalls come at rest, and saving a start state costs a step's third
        return 0
    saved.SetTimeStateAndParametersFrom(context)
    nudges = 0
    while True:
        try:
            simulator.AdvanceTo(time)
            return nudges
        except RuntimeError as error:
            if SAP_FAILURE not in str(error) or nudges >= len(SAP_NUDGES):
                raise
        context.SetTimeStateAndParametersFrom(saved)  # the time the simulator last reached, so it goes on
        nudges += 1
        plant_context = plant.GetMyMutableContextFromRoot(context)
        plant.SetVelocities(plant_context, plant.GetVelocities(plant_context) + SAP_NUDGES[nudges - 1])
