"""Generate the project's URDFs (models/*.urdf) from the DH data in models/dvrk_kinematics.yaml.

Run ``python -m dvrk_drake.urdf_builder`` to rewrite the files; ``--check`` exits 1 if a committed file
differs from what this module generates (tests/dvrk_drake/test_models_plant.py checks the same).

Arms (one URDF each, loaded as model instances ``psm`` and ``ecm``):

* The active serial chain *is* the modified-DH chain: link ``<arm>_<joint>_link`` carries DH frame k,
  each joint origin is Rx(alpha) Tx(a) Rz(theta) Tz(d) with the joint offset folded in, axis +z. The root
  link ``<arm>_rcm`` is DH frame 0, i.e. its origin is the remote centre of motion. Joint names are the
  dVRK names unprefixed (yaw, pitch, insertion, roll, wrist_pitch, wrist_yaw, jaw); link names are
  prefixed, so the two arms can share one plant as separate model instances.
* PSM fixed frames: ``psm_tool_tip_link`` = control point (DH frame 6 times T_tooltip, dVRK
  ``measured_cp``) and ``psm_jaw_tip_link`` (0.0102 m further along its z). ECM: ``ecm_tool_tip_link``
  (DH frame 4 times the straight-scope tooltip).
* The parallelogram is visual only: side branches ``pitch_back`` (mimic pitch x1) and ``pitch_top``
  (mimic pitch x-1, so the top bar keeps the yaw link's orientation). The PSM jaw is two fingers
  ``jaw_1``/``jaw_2`` mimicking ``jaw`` x0.5/x-0.5 about the wrist-yaw axis. Mimic followers are
  wide-limit ``revolute`` joints (Pinocchio cannot mimic a bounded joint with a continuous one).
* Geometry is primitive shapes sized like the Classic arms; every link has a mass and a solid-shape
  inertia. Collision geometry only where the tasks touch the scene: the instrument's shaft (roll link),
  wrist (wrist-pitch and wrist-yaw links) and the two fingers carry their visual shapes also as
  ``<collision>`` elements (:data:`PSM_COLLIDING_LINKS`); the rest of both arms has none. Drake's plant
  does not take them as its collision geometry (``dvrk_drake.plant`` gives them to SceneGraph): it applies
  no contact forces, and the tasks measure contact (``dvrk_drake.contact``).

Scene parts: ``table.urdf`` (origin at the centre of the table top), ``tray_pad.urdf`` (origin at the
tray base, SurRoL's tray_pad in real metres), ``peg_board.urdf`` (origin at the board's base: the board and
its twelve pegs), ``gauze.urdf``, ``needle.urdf``, ``block.urdf`` and ``cube_<colour>.urdf`` (origin at the
body centre). The movable parts (gauze, needle, block, cubes) are described by :data:`MOVABLE_PARTS`; the
station registers their boxes with SceneGraph directly (``ScenePartsSource``, with the same boxes as
proximity geometry). Every scene part's shapes are also its collision geometry.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field

import numpy as np

from dvrk_drake import kinematics
from dvrk_drake.paths import MODELS_DIR

# Colours (RGBA). The PSM is a clearly blue-grey metal so screenshots can find it.
PSM_METAL = (0.50, 0.62, 0.80, 1.0)
PSM_DARK = (0.12, 0.12, 0.14, 1.0)
PSM_SILVER = (0.78, 0.78, 0.80, 1.0)
ECM_METAL = (0.42, 0.44, 0.48, 1.0)
ECM_DARK = (0.10, 0.10, 0.11, 1.0)
TABLE_TOP = (0.80, 0.80, 0.78, 1.0)
TABLE_LEG = (0.30, 0.30, 0.32, 1.0)
TRAY_STEEL = (0.62, 0.62, 0.64, 1.0)
PAD_GREEN = (0.30, 0.55, 0.35, 1.0)
GAUZE_WHITE = (0.96, 0.96, 0.93, 1.0)
OBSTACLE_RGBA = (0.80, 0.35, 0.40, 0.6)  # no-go volumes: translucent tissue red
# Target red and the distractor colours of SurRoL's cube tasks (docs/sources.md).
CUBE_COLOURS = {
    "red": (230 / 255, 25 / 255, 75 / 255, 1.0),
    "green": (0.0, 0.6, 0.0, 1.0),
    "yellow": (1.0, 0.88, 0.1, 1.0),
    "blue": (0.0, 0.3, 0.85, 1.0),
    "orange": (1.0, 0.5, 0.05, 1.0),
    "purple": (0.5, 0.1, 0.6, 1.0),
    "cyan": (0.1, 0.85, 0.9, 1.0),
    "magenta": (0.95, 0.2, 0.9, 1.0),
    "lime": (0.6, 0.95, 0.25, 1.0),
    "pink": (0.98, 0.75, 0.8, 1.0),
}
TARGET_CUBE_COLOUR = "red"
DISTRACTOR_COLOURS = tuple(name for name in CUBE_COLOURS if name != TARGET_CUBE_COLOUR)
DEFAULT_CUBE_SIZE = 0.012  # m; a 12 mm cube is ~30 px wide at 0.15 m in a 640x480, 60 deg view
GAUZE_SIZE = (0.025, 0.025, 0.002)  # m; a small gauze square
GAUZE_MASS = 0.05  # kg, SurRoL gauze
# A suture needle as its chord: a 20 mm bar, 1 mm thick; its long axis is the part's x axis.
NEEDLE_SIZE = (0.020, 0.001, 0.001)
NEEDLE_MASS = 0.001  # kg
NEEDLE_STEEL = (0.85, 0.85, 0.90, 1.0)
CUBE_DENSITY = 500.0  # kg/m^3 (foam/plastic)
# SurRoL's peg board (peg_board.urdf): the board's collision box (m) and its twelve pegs' places (m, from the
# board's centre); the first six (y > 0) form one side, the last six (y < 0) the other.
PEG_BOARD_SIZE = (0.103, 0.154, 0.022)
PEG_XY = (
    (-0.030, 0.043),
    (-0.010, 0.043),
    (0.010, 0.043),
    (-0.030, 0.013),
    (-0.010, 0.013),
    (0.010, 0.013),
    (-0.033, -0.027),
    (0.013, -0.027),
    (-0.0215, -0.007081),
    (0.0015, -0.007081),
    (-0.0215, -0.046919),
    (0.0015, -0.046919),
)
PEGS_PER_SIDE = 6
# Square pegs as thick as SurRoL's (3 mm), standing as far above the board as its pegs do (26 mm).
PEG_SIZE = (0.003, 0.003, 0.026)
PEG_BOARD_ROSE = (0.98, 0.84, 0.74, 1.0)  # SurRoL's board and peg colours
PEG_BLACK = (0.12, 0.12, 0.12, 1.0)
# The block: a square ring over a peg, as tall as SurRoL's triangular one (14.5 mm, 0.01 kg); outer side and
# hole side (m). Its walls are 4 mm thick, the hole leaves 2.5 mm around a peg.
BLOCK_SIZE = (0.016, 0.016, 0.0145)
BLOCK_HOLE = 0.008
BLOCK_MASS = 0.01
BLOCK_RED = (1.0, 69 / 255, 58 / 255, 1.0)  # SurRoL's target block
TABLE_SIZE = (0.416, 0.538, 0.05)  # m, SurRoL table collision box
TABLE_TOP_HEIGHT = 0.676  # m, only used to size the legs
MIMIC_LIMIT = 2.0 * np.pi  # wide limits for mimic followers (rad)
MIMIC_EFFORT = 100.0  # nominal; mimic followers have no actuator
MIMIC_VELOCITY = 100.0


# ----------------------------------------------------------------------------------------------
# small transform helpers (4x4 numpy)


def _rx(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rz(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _translation(p):
    X = np.eye(4)
    X[:3, 3] = p
    return X


def _pose(R, p):
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def _frame_with_z(direction):
    """A rotation whose z column is `direction` (unit), x chosen deterministically."""
    z = np.asarray(direction, float) / np.linalg.norm(direction)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def dh_joint_origin(arm: kinematics.ArmKinematics, i: int) -> np.ndarray:
    """Fixed part of modified-DH link i: Rx(alpha) Tx(a) Rz(theta0) Tz(d0); the joint then moves along/about z."""
    theta = arm.theta[i] + (arm.offset[i] if arm.revolute[i] else 0.0)
    d = arm.d[i] + (0.0 if arm.revolute[i] else arm.offset[i])
    return _rx(arm.alpha[i]) @ _translation([arm.a[i], 0, 0]) @ _rz(theta) @ _translation([0, 0, d])


# ----------------------------------------------------------------------------------------------
# model description


@dataclass
class Shape:
    kind: str  # 'box' (size = x, y, z) or 'cylinder' (size = radius, length along z)
    size: tuple
    X: np.ndarray  # pose of the shape in its link frame
    rgba: tuple


@dataclass
class Link:
    name: str
    mass: float
    shapes: list = field(default_factory=list)
    # Inertia comes from this solid shape (defaults to the first visual); None for tiny frame links.
    inertia_shape: Shape | None = None
    collide: bool = False  # every visual shape is also a <collision> element


@dataclass
class Joint:
    name: str
    kind: str  # 'revolute' | 'prismatic' | 'fixed'
    parent: str
    child: str
    X_parent_joint: np.ndarray
    axis: tuple = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0
    mimic: tuple | None = None  # (joint name, multiplier)


@dataclass
class Robot:
    name: str
    links: list = field(default_factory=list)
    joints: list = field(default_factory=list)


def _inertia(shape: Shape, mass: float) -> np.ndarray:
    if shape.kind == "box":
        x, y, z = shape.size
        return mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    radius, length = shape.size
    side = mass * (3 * radius * radius + length * length) / 12.0
    return np.diag([side, side, 0.5 * mass * radius * radius])


def _snap(value: float) -> float:
    """Round to 1e-12 (far below the 1e-9 m FK tolerance) so the files read cleanly; no negative zero."""
    value = round(float(value), 12)
    return 0.0 if value == 0.0 else value


def _fmt(values) -> str:
    return " ".join(repr(_snap(v)) for v in values)


def _rpy(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r)), exact also at pitch = +-pi/2."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    rpy = RollPitchYaw(RotationMatrix(R)).vector()
    # +-pi are the same angle; floating-point noise must not flip the written sign.
    rpy = np.where(np.abs(np.abs(rpy) - np.pi) < 1e-9, np.pi, rpy)
    rebuilt = RotationMatrix(RollPitchYaw(rpy)).matrix()
    if np.max(np.abs(rebuilt - R)) > 1e-12:
        raise ValueError(f"rotation {R.tolist()} does not survive the roll-pitch-yaw round trip")
    return rpy


def _origin(X: np.ndarray) -> str:
    return f'<origin xyz="{_fmt(X[:3, 3])}" rpy="{_fmt(_rpy(X[:3, :3]))}"/>'


def _geometry(shape: Shape) -> str:
    if shape.kind == "box":
        return f'<box size="{_fmt(shape.size)}"/>'
    if shape.kind == "cylinder":
        return f'<cylinder radius="{_fmt(shape.size[:1])}" length="{_fmt(shape.size[1:])}"/>'
    raise ValueError(f"Shape.kind: expected 'box' or 'cylinder', got {shape.kind!r}")


def to_urdf(robot: Robot) -> str:
    lines = [
        '<?xml version="1.0"?>',
        "<!-- Generated by dvrk_drake/urdf_builder.py from models/dvrk_kinematics.yaml; do not edit. -->",
        f'<robot name="{robot.name}">',
    ]
    for link in robot.links:
        lines.append(f'  <link name="{link.name}">')
        solid = link.inertia_shape or (link.shapes[0] if link.shapes else None)
        if solid is not None:
            inertia = _inertia(solid, link.mass)
            X_inertial = solid.X
        else:  # a frame link: a tiny 2 mm sphere-like point mass keeps every body massive
            inertia = np.eye(3) * 0.4 * link.mass * 0.001**2
            X_inertial = np.eye(4)
        I_rotated = inertia  # expressed in the shape frame, which the inertial origin rotates into
        ixx, iyy, izz = (f"{float(I_rotated[k, k]):.12g}" for k in range(3))
        lines += [
            "    <inertial>",
            f"      {_origin(X_inertial)}",
            f'      <mass value="{float(link.mass):.12g}"/>',
            f'      <inertia ixx="{ixx}" ixy="0.0" ixz="0.0" iyy="{iyy}" iyz="0.0" izz="{izz}"/>',
            "    </inertial>",
        ]
        for k, shape in enumerate(link.shapes):
            lines += [
                f'    <visual name="{link.name}_visual_{k}">',
                f"      {_origin(shape.X)}",
                f"      <geometry>{_geometry(shape)}</geometry>",
                f'      <material name="{link.name}_material_{k}"><color rgba="{_fmt(shape.rgba)}"/></material>',
                "    </visual>",
            ]
        for k, shape in enumerate(link.shapes if link.collide else ()):
            lines += [
                f'    <collision name="{link.name}_collision_{k}">',
                f"      {_origin(shape.X)}",
                f"      <geometry>{_geometry(shape)}</geometry>",
                "    </collision>",
            ]
        lines.append("  </link>")
    for joint in robot.joints:
        lines.append(f'  <joint name="{joint.name}" type="{joint.kind}">')
        lines += [
            f'    <parent link="{joint.parent}"/>',
            f'    <child link="{joint.child}"/>',
            f"    {_origin(joint.X_parent_joint)}",
        ]
        if joint.kind != "fixed":
            lines.append(f'    <axis xyz="{_fmt(joint.axis)}"/>')
            lines.append(
                f'    <limit lower="{_fmt([joint.lower])}" upper="{_fmt([joint.upper])}" '
                f'effort="{_fmt([joint.effort])}" velocity="{_fmt([joint.velocity])}"/>'
            )
        if joint.mimic is not None:
            lines.append(
                f'    <mimic joint="{joint.mimic[0]}" multiplier="{repr(float(joint.mimic[1]))}" offset="0.0"/>'
            )
        lines.append("  </joint>")
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# arms


def _segment(a, b, radius, rgba) -> Shape:
    """Cylinder from point a to point b (in the link frame)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return Shape("cylinder", (radius, float(np.linalg.norm(b - a))), _pose(_frame_with_z(b - a), 0.5 * (a + b)), rgba)


@dataclass(frozen=True)
class ArmLayout:
    """Sizes of the visual arm (m, kg). Points are in the RCM frame at q = 0, in the basis
    (lateral = pitch axis, back = yaw axis towards the arm's base, up = against the shaft)."""

    prefix: str
    metal: tuple
    dark: tuple
    parallelogram_back: float  # pivot of the back link, along the yaw axis from the RCM
    parallelogram_height: float  # length of the back link / height of the top bar above the RCM
    lateral: float  # the parallelogram plane sits this far along the pitch axis
    bar: float  # bar cross-section
    rail_bottom: float  # rail (pitch link) starts this far above the RCM
    base_back: float  # base/yaw-motor housing position along the yaw axis
    shaft_radius: float
    masses: dict


PSM_LAYOUT = ArmLayout(
    prefix="psm",
    metal=PSM_METAL,
    dark=PSM_DARK,
    parallelogram_back=0.30,
    parallelogram_height=0.45,
    lateral=0.05,
    bar=0.03,
    rail_bottom=0.13,
    base_back=0.52,
    shaft_radius=0.0042,
    masses=dict(
        rcm=3.0,
        yaw=2.0,
        pitch=0.8,
        pitch_back=0.6,
        pitch_top=0.5,
        insertion=0.5,
        roll=0.08,
        wrist_pitch=0.004,
        wrist_yaw=0.002,
        jaw=0.0005,
        finger=0.0005,
        frame=0.0005,
    ),
)
ECM_LAYOUT = ArmLayout(
    prefix="ecm",
    metal=ECM_METAL,
    dark=ECM_DARK,
    parallelogram_back=0.32,
    parallelogram_height=0.50,
    lateral=0.06,
    bar=0.045,
    rail_bottom=0.12,
    base_back=0.55,
    shaft_radius=0.006,
    masses=dict(rcm=5.0, yaw=4.0, pitch=1.5, pitch_back=1.0, pitch_top=1.0, insertion=1.0, roll=1.5, frame=0.0005),
)


def _arm(arm: kinematics.ArmKinematics, layout: ArmLayout) -> tuple[Robot, dict]:
    """The DH chain, the fixed base and the visual parallelogram; returns the robot and X_0_link(q=0)."""
    p = layout.prefix
    n = arm.dof
    frames = (kinematics.psm_frames if p == "psm" else kinematics.ecm_frames)(np.zeros(n))
    up = np.array([0.0, 0.0, 1.0])  # against the shaft at q = 0 (shaft along -z0)
    back = frames[1][:3, 2]  # yaw axis
    lateral = frames[2][:3, 2]  # pitch axis at q = 0
    if abs(np.dot(back, up)) > 1e-9 or abs(np.dot(lateral, up)) > 1e-9:
        raise ValueError(f"{p}: expected yaw and pitch axes orthogonal to the shaft at q = 0")
    basis = np.column_stack([lateral, back, up])

    def at(lat, bk, u):
        return basis @ np.array([lat, bk, u])

    robot = Robot(name=p)
    X0 = {}  # link pose in the RCM frame at q = 0
    link_names = [f"{p}_rcm"] + [f"{p}_{name}_link" for name in arm.joint_names]
    for k, name in enumerate(link_names):
        X0[name] = frames[k]
        robot.links.append(Link(name, layout.masses["rcm" if k == 0 else arm.joint_names[k - 1]]))
    links = {link.name: link for link in robot.links}
    for i, name in enumerate(arm.joint_names):
        robot.joints.append(
            Joint(
                name,
                "revolute" if arm.revolute[i] else "prismatic",
                link_names[i],
                link_names[i + 1],
                dh_joint_origin(arm, i),
                lower=arm.lower[i],
                upper=arm.upper[i],
                effort=arm.effort_max[i],
                velocity=arm.velocity_max[i],
            )
        )

    def add(link_name, shape_in_rcm: Shape):
        """Attach a shape given in RCM coordinates at q = 0 to a link."""
        shape_in_rcm.X = np.linalg.inv(X0[link_name]) @ shape_in_rcm.X
        links[link_name].shapes.append(shape_in_rcm)

    def box(center, size, rgba):
        return Shape("box", tuple(size), _pose(basis, center), rgba)

    L, H, w, bar = layout.parallelogram_back, layout.parallelogram_height, layout.lateral, layout.bar
    # Fixed base: yaw motor housing on the yaw axis, and a mount column rising from it.
    add(
        f"{p}_rcm",
        Shape("cylinder", (1.6 * bar, 0.12), _pose(_frame_with_z(back), at(0, layout.base_back, 0)), layout.metal),
    )
    add(f"{p}_rcm", box(at(0, layout.base_back + 0.02, 0.18), (1.5 * bar, 1.5 * bar, 0.30), layout.dark))
    # Yaw link: a beam along the yaw axis carrying the parallelogram's back pivot.
    add(
        f"{p}_yaw_link",
        box(
            at(w, 0.5 * (L - 0.08 + layout.base_back - 0.06), 0),
            (bar * 1.2, layout.base_back - 0.06 - (L - 0.08), bar * 1.5),
            layout.metal,
        ),
    )
    # Pitch link: the insertion rail, parallel to the shaft in the parallelogram plane, and the cannula.
    add(
        f"{p}_pitch_link",
        box(at(w, 0, 0.5 * (layout.rail_bottom + H)), (bar * 0.8, bar * 0.8, H - layout.rail_bottom), layout.metal),
    )
    add(f"{p}_pitch_link", _segment(at(0, 0, -0.01), at(0, 0, 0.06), layout.shaft_radius + 0.0015, layout.dark))
    # Insertion link: carriage on the rail plus the instrument (or camera) adaptor at DH frame 3.
    top = X0[f"{p}_insertion_link"][:3, 3]
    add(f"{p}_insertion_link", box(top + at(0.5 * w, 0, 0.035), (abs(w) + 0.04, 0.05, 0.07), layout.metal))
    # Roll link: the shaft (tool or endoscope) from DH frame 3 down to DH frame 4.
    add(f"{p}_roll_link", _segment(X0[f"{p}_roll_link"][:3, 3], top, layout.shaft_radius, layout.dark))

    # Visual parallelogram: back link (mimic pitch x1) and top bar (mimic x-1 on the back link).
    pitch_axis_in_yaw = np.linalg.inv(X0[f"{p}_yaw_link"])[:3, :3] @ lateral
    X_back = _pose(X0[f"{p}_yaw_link"][:3, :3], at(w, L, 0))
    X_top = _pose(X0[f"{p}_yaw_link"][:3, :3], at(w, L, H))
    for name, parent, X, mass_key in (
        (f"{p}_pitch_back_link", f"{p}_yaw_link", X_back, "pitch_back"),
        (f"{p}_pitch_top_link", f"{p}_pitch_back_link", X_top, "pitch_top"),
    ):
        X0[name] = X
        robot.links.append(Link(name, layout.masses[mass_key]))
        links[name] = robot.links[-1]
        robot.joints.append(
            Joint(
                name.removeprefix(p + "_").removesuffix("_link"),
                "revolute",
                parent,
                name,
                np.linalg.inv(X0[parent]) @ X,
                axis=tuple(pitch_axis_in_yaw),
                lower=-MIMIC_LIMIT,
                upper=MIMIC_LIMIT,
                effort=MIMIC_EFFORT,
                velocity=MIMIC_VELOCITY,
                mimic=("pitch", 1.0 if mass_key == "pitch_back" else -1.0),
            )
        )
    add(f"{p}_pitch_back_link", box(at(w, L, 0.5 * H), (bar, bar, H + bar), layout.metal))
    add(f"{p}_pitch_top_link", box(at(w, 0.5 * L, H), (bar, L + bar, bar), layout.metal))

    # Tool-tip frame (control point for the PSM, camera mount for the ECM): last DH frame times T_tooltip.
    last = link_names[-1]
    robot.links.append(Link(f"{p}_tool_tip_link", layout.masses["frame"]))
    robot.joints.append(Joint("tool_tip", "fixed", last, f"{p}_tool_tip_link", np.array(arm.tooltip)))
    X0[f"{p}_tool_tip_link"] = X0[last] @ np.array(arm.tooltip)
    return robot, X0


# A finger's box across its length (m): along x6, along the wrist-yaw axis z6, and its centre's offset on z6.
PSM_FINGER_WIDTH, PSM_FINGER_THICKNESS, PSM_FINGER_OFFSET = 0.0016, 0.0014, 0.0008
# The instrument: shaft, wrist and fingers; their visual shapes are also their collision geometry.
PSM_COLLIDING_LINKS = (
    "psm_roll_link",
    "psm_wrist_pitch_link",
    "psm_wrist_yaw_link",
    "psm_jaw_1_link",
    "psm_jaw_2_link",
)


def psm_robot() -> Robot:
    arm = kinematics.PSM_MODEL
    layout = PSM_LAYOUT
    robot, X0 = _arm(arm, layout)
    links = {link.name: link for link in robot.links}
    m = layout.masses
    # Wrist: a clevis on the wrist-pitch axis and the 9.1 mm link to the wrist-yaw axis.
    p5 = np.zeros(3)
    p6 = np.linalg.inv(X0["psm_wrist_pitch_link"]) @ np.append(X0["psm_wrist_yaw_link"][:3, 3], 1.0)
    links["psm_wrist_pitch_link"].shapes += [
        _segment(p5 + [0, 0, -0.0035], p5 + [0, 0, 0.0035], 0.0035, PSM_SILVER),
        _segment(p5, p6[:3], 0.0025, PSM_SILVER),
    ]
    links["psm_wrist_yaw_link"].shapes.append(_segment([0, 0, -0.003], [0, 0, 0.003], 0.0028, PSM_SILVER))
    # Jaw: the actuated 'jaw' joint drives a tiny hidden link; two fingers mimic it x0.5 / x-0.5 about the
    # wrist-yaw axis (z6), pointing along +y6 = z_tip, 10.2 mm long.
    length = kinematics.PSM_JAW_TIP_OFFSET
    jaw_lower, jaw_upper = kinematics.PSM_JAW_LIMITS
    jaw_link = Link("psm_jaw_link", m["jaw"])
    robot.links.append(jaw_link)
    robot.joints.append(
        Joint(
            "jaw",
            "revolute",
            "psm_wrist_yaw_link",
            "psm_jaw_link",
            np.eye(4),
            lower=jaw_lower,
            upper=jaw_upper,
            effort=float(arm_effort_jaw()),
            velocity=float(kinematics._PSM_DATA["move_jp"]["jaw_velocity_max"]),
        )
    )
    for name, multiplier, side in (("jaw_1", 0.5, 1.0), ("jaw_2", -0.5, -1.0)):
        finger = Link(
            f"psm_{name}_link",
            m["finger"],
            [
                Shape(
                    "box",
                    (PSM_FINGER_WIDTH, length, PSM_FINGER_THICKNESS),
                    _translation([0, 0.5 * length, side * PSM_FINGER_OFFSET]),
                    PSM_SILVER,
                )
            ],
        )
        robot.links.append(finger)
        robot.joints.append(
            Joint(
                name,
                "revolute",
                "psm_wrist_yaw_link",
                finger.name,
                np.eye(4),
                lower=-MIMIC_LIMIT,
                upper=MIMIC_LIMIT,
                effort=MIMIC_EFFORT,
                velocity=MIMIC_VELOCITY,
                mimic=("jaw", multiplier),
            )
        )
    robot.links.append(Link("psm_jaw_tip_link", m["frame"]))
    robot.joints.append(
        Joint("jaw_tip", "fixed", "psm_tool_tip_link", "psm_jaw_tip_link", _translation([0, 0, length]))
    )
    for link in robot.links:
        link.collide = link.name in PSM_COLLIDING_LINKS
    return robot


def arm_effort_jaw() -> float:
    """Jaw effort cap (N m): the 7th entry of the PSM effort_max list."""
    return float(kinematics.PSM_MODEL.effort_max[6])


def ecm_robot() -> Robot:
    arm = kinematics.ECM_MODEL
    robot, X0 = _arm(arm, ECM_LAYOUT)
    links = {link.name: link for link in robot.links}
    # Camera head on top of the endoscope (rolls with it), 10 cm long.
    top = np.linalg.inv(X0["ecm_roll_link"]) @ np.append(X0["ecm_insertion_link"][:3, 3], 1.0)
    links["ecm_roll_link"].shapes.append(_segment(top[:3], top[:3] + [0, 0, -0.10], 0.022, ECM_DARK))
    return robot


# ----------------------------------------------------------------------------------------------
# scene parts


@dataclass(frozen=True)
class PartSpec:
    """A movable scene body: its bounding box `size`, colour and mass, and the boxes it is made of:
    `pieces`, ((size, centre in the part frame), ...), or () for the one box `size` at the origin."""

    name: str
    size: tuple
    rgba: tuple
    mass: float
    pieces: tuple = ()

    def boxes(self) -> tuple:
        """((size, centre), ...) of the part's boxes."""
        return self.pieces or ((self.size, (0.0, 0.0, 0.0)),)


def cube_spec(colour: str, size: float = DEFAULT_CUBE_SIZE) -> PartSpec:
    if colour not in CUBE_COLOURS:
        raise ValueError(f"cube colour: expected one of {sorted(CUBE_COLOURS)}, got {colour!r}")
    if not size > 0:
        raise ValueError(f"cube size: expected a positive length in metres, got {size!r}")
    return PartSpec(f"cube_{colour}", (size, size, size), CUBE_COLOURS[colour], CUBE_DENSITY * size**3)


def gauze_spec() -> PartSpec:
    return PartSpec("gauze", GAUZE_SIZE, GAUZE_WHITE, GAUZE_MASS)


def needle_spec() -> PartSpec:
    return PartSpec("needle", NEEDLE_SIZE, NEEDLE_STEEL, NEEDLE_MASS)


def block_spec() -> PartSpec:
    """The block (BLOCK_SIZE, BLOCK_HOLE): four walls around the hole, the part frame at its centre."""
    x, _, z = BLOCK_SIZE
    wall = 0.5 * (x - BLOCK_HOLE)
    along = 0.5 * (BLOCK_HOLE + wall)  # a wall's centre from the block's axis
    pieces = tuple(((x, wall, z), (0.0, s * along, 0.0)) for s in (-1.0, 1.0))
    pieces += tuple(((wall, BLOCK_HOLE, z), (s * along, 0.0, 0.0)) for s in (-1.0, 1.0))
    return PartSpec("block", BLOCK_SIZE, BLOCK_RED, BLOCK_MASS, pieces)


MOVABLE_PARTS = {
    "gauze": gauze_spec(),
    "needle": needle_spec(),
    "block": block_spec(),
    **{f"cube_{c}": cube_spec(c) for c in CUBE_COLOURS},
}


def part_robot(spec: PartSpec) -> Robot:
    shapes = [Shape("box", size, _translation(centre), spec.rgba) for size, centre in spec.boxes()]
    solid = Shape("box", spec.size, np.eye(4), spec.rgba)  # inertia of the bounding box
    return Robot(spec.name, [Link(spec.name, spec.mass, shapes, inertia_shape=solid, collide=True)])


def table_robot() -> Robot:
    x, y, z = TABLE_SIZE
    top = Shape("box", TABLE_SIZE, _translation([0, 0, -0.5 * z]), TABLE_TOP)
    leg_length = TABLE_TOP_HEIGHT - z
    legs = [
        Shape(
            "cylinder",
            (0.02, leg_length),
            _translation([sx * (0.5 * x - 0.04), sy * (0.5 * y - 0.04), -z - 0.5 * leg_length]),
            TABLE_LEG,
        )
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return Robot("table", [Link("table", 20.0, [top] + legs, inertia_shape=top, collide=True)])


def tray_pad_robot() -> Robot:
    """SurRoL tray_pad in real metres (docs/sources.md); origin at the tray base."""
    plate = Shape("box", (0.120, 0.196, 0.000362), _translation([0, 0, 0.000181]), TRAY_STEEL)
    walls = [Shape("box", (0.120, 0.003, 0.022), _translation([0, s * 0.095, 0.011]), TRAY_STEEL) for s in (-1, 1)]
    walls += [Shape("box", (0.003, 0.196, 0.022), _translation([s * 0.058, 0, 0.011]), TRAY_STEEL) for s in (-1, 1)]
    pad = Shape("box", (0.101, 0.170, 0.0052), _translation([0, 0, 0.0036]), PAD_GREEN)
    return Robot("tray_pad", [Link("tray_pad", 0.3, [plate, pad] + walls, inertia_shape=plate, collide=True)])


TRAY_PAD_TOP = 0.0036 + 0.5 * 0.0052  # pad top above the tray origin (0.0062 m)


def peg_board_robot() -> Robot:
    """SurRoL's peg board in real metres, square pegs (PEG_SIZE) standing on it; origin at the board's base."""
    height = PEG_BOARD_SIZE[2]
    board = Shape("box", PEG_BOARD_SIZE, _translation([0, 0, 0.5 * height]), PEG_BOARD_ROSE)
    pegs = [Shape("box", PEG_SIZE, _translation([x, y, height + 0.5 * PEG_SIZE[2]]), PEG_BLACK) for x, y in PEG_XY]
    return Robot("peg_board", [Link("peg_board", 0.3, [board] + pegs, inertia_shape=board, collide=True)])


def generated_files() -> dict[str, str]:
    """File name in models/ -> URDF text."""
    files = {
        "psm.urdf": to_urdf(psm_robot()),
        "ecm.urdf": to_urdf(ecm_robot()),
        "table.urdf": to_urdf(table_robot()),
        "tray_pad.urdf": to_urdf(tray_pad_robot()),
        "peg_board.urdf": to_urdf(peg_board_robot()),
    }
    for spec in MOVABLE_PARTS.values():
        files[f"{spec.name}.urdf"] = to_urdf(part_robot(spec))
    return files


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a committed file differs")
    args = parser.parse_args(argv)
    stale = []
    for name, text in generated_files().items():
        path = MODELS_DIR / name
        current = path.read_text() if path.is_file() else None
        if current == text:
            continue
        stale.append(name)
        if not args.check:
            tmp = path.with_suffix(".urdf.tmp")
            tmp.write_text(text)
            tmp.replace(path)
    if args.check and stale:
        print("stale: " + ", ".join(stale), file=sys.stderr)
        return 1
    print(("rewrote: " + ", ".join(stale)) if stale and not args.check else "models up to date")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
