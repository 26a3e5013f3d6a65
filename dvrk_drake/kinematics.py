"""Analytic dVRK kinematics (PSM Classic + LND 400006, ECM Classic straight scope), numpy only.

All poses are 4x4 homogeneous transforms expressed in the RCM frame of the arm (DH frame 0).
Every function is vectorised over leading batch dimensions: joints ``(..., n)``, poses ``(..., 4, 4)``.

The DH tables, limits and dVRK rules are data in ``models/dvrk_kinematics.yaml`` (loaded once at
import). Public sources of each table and rule: docs/sources.md, "dVRK kinematics".

Kinematics never clamps silently: out-of-limit or unreachable requests raise ``ValueError``. The two
dVRK insertion rules (PSM 45 mm ``SafeDistanceFromRCM``, ECM 40 mm floor) are part of dVRK's IK and
are applied by the inverse functions as dVRK does; pass ``return_adjusted=True`` to learn where
they changed the result, or ``apply_insertion_rule=False`` to get the pure geometric solution.

Jacobian row order: **linear velocity first (rows 0-2), then angular velocity (rows 3-5)**, both
expressed in the RCM frame, for the control point (PSM wrist-yaw point, ECM scope tip).
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from dvrk_drake import smallvec

MODEL_FILE = Path(__file__).resolve().parents[1] / "models" / "dvrk_kinematics.yaml"

_TWO_PI = 2.0 * np.pi
# Poses must be rigid to this tolerance (rotation orthonormality, bottom row).
_POSE_TOLERANCE = 1e-6
# An IK solution whose FK misses the goal by more than this (m or rad) means the goal is unreachable.
_REACH_TOLERANCE = 1e-6
# Solutions within this of a joint limit are accepted (floating-point noise), and snapped onto it.
_LIMIT_EPSILON = 1e-9


@dataclass(frozen=True)
class ArmKinematics:
    """One arm's modified-DH chain, limits and dVRK rules, as read from the YAML."""

    name: str
    joint_names: tuple
    revolute: np.ndarray  # (n,) bool
    alpha: np.ndarray
    a: np.ndarray
    theta: np.ndarray
    d: np.ndarray
    offset: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    tooltip: np.ndarray  # (4, 4)
    velocity_max: np.ndarray
    acceleration_max: np.ndarray
    goal_tolerance: float
    pid_tracking_error_tolerance: np.ndarray
    effort_max: np.ndarray
    home: np.ndarray
    min_goal_distance_from_rcm: float
    insertion_min: float  # insertion floor imposed by dVRK's IK rule (m)

    @property
    def dof(self) -> int:
        return len(self.joint_names)


def _readonly(values, name, length=None) -> np.ndarray:
    array = np.array(values, dtype=float)
    if length is not None and array.shape != (length,):
        raise ValueError(f"{MODEL_FILE}: field '{name}' must have {length} entries, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{MODEL_FILE}: field '{name}' must be finite, got {values}")
    array.setflags(write=False)
    return array


def _parse_arm(name: str, data: dict) -> tuple[ArmKinematics, dict]:
    try:
        rows = data["joints"]
        n = len(rows)
        for row in rows:
            if row["type"] not in ("revolute", "prismatic"):
                raise ValueError(
                    f"{MODEL_FILE}: {name} joint '{row['name']}' type must be revolute|prismatic, got {row['type']}"
                )
        tooltip = _readonly(data["tooltip"], f"{name}.tooltip")
        if tooltip.shape != (4, 4):
            raise ValueError(f"{MODEL_FILE}: field '{name}.tooltip' must be 4x4, got {tooltip.shape}")
        rules = data["rules"]
        column = lambda key: _readonly([row[key] for row in rows], f"{name}.joints[].{key}", n)  # noqa: E731
        lower, upper = column("lower"), column("upper")
        if np.any(lower >= upper):
            raise ValueError(f"{MODEL_FILE}: {name} joint lower limits must be below upper limits")
        revolute = np.array([row["type"] == "revolute" for row in rows])
        revolute.setflags(write=False)
        offset, d = column("offset"), column("d")
        insertion = [i for i, row in enumerate(rows) if row["type"] == "prismatic"]
        if len(insertion) != 1 or insertion[0] != 2 or n < 4:
            raise ValueError(f"{MODEL_FILE}: {name} must have exactly one prismatic joint, the third")
        if name == "psm":
            # Frame-4 (wrist-pitch point) distance from the RCM is q3 + offset3 + d4 (dVRK PSM frames and IK rules).
            insertion_min = rules["safe_distance_from_rcm"] - (offset[2] + d[3])
        else:
            insertion_min = float(rules["insertion_min"])
        arm = ArmKinematics(
            name=name,
            joint_names=tuple(row["name"] for row in rows),
            revolute=revolute,
            alpha=column("alpha"),
            a=column("a"),
            theta=column("theta"),
            d=d,
            offset=offset,
            lower=lower,
            upper=upper,
            tooltip=tooltip,
            velocity_max=_readonly(data["move_jp"]["velocity_max"], f"{name}.move_jp.velocity_max", n),
            acceleration_max=_readonly(data["move_jp"]["acceleration_max"], f"{name}.move_jp.acceleration_max", n),
            goal_tolerance=float(data["move_jp"]["goal_tolerance"]),
            pid_tracking_error_tolerance=_readonly(
                data["pid_tracking_error_tolerance"], f"{name}.pid_tracking_error_tolerance"
            ),
            effort_max=_readonly(data["effort_max"], f"{name}.effort_max"),
            home=_readonly(data["home"], f"{name}.home", n),
            min_goal_distance_from_rcm=float(rules["min_goal_distance_from_rcm"]),
            insertion_min=float(insertion_min),
        )
    except KeyError as error:
        raise ValueError(f"{MODEL_FILE}: section '{name}' is missing field {error}") from None
    return arm, data


def _load_model(path: Path = MODEL_FILE):
    with open(path, encoding="utf-8") as stream:
        data = yaml.safe_load(stream)
    if not isinstance(data, dict) or "psm" not in data or "ecm" not in data:
        raise ValueError(f"{path}: expected top-level sections 'psm' and 'ecm'")
    psm, psm_data = _parse_arm("psm", data["psm"])
    ecm, _ = _parse_arm("ecm", data["ecm"])
    return psm, ecm, psm_data


PSM_MODEL, ECM_MODEL, _PSM_DATA = _load_model()

PSM_JOINTS: tuple = PSM_MODEL.joint_names
ECM_JOINTS: tuple = ECM_MODEL.joint_names
PSM_LIMITS: tuple = (PSM_MODEL.lower, PSM_MODEL.upper)
ECM_LIMITS: tuple = (ECM_MODEL.lower, ECM_MODEL.upper)
PSM_JAW_LIMITS: tuple = (float(_PSM_DATA["jaw"]["lower"]), float(_PSM_DATA["jaw"]["upper"]))
PSM_JAW_TIP_OFFSET: float = float(_PSM_DATA["jaw_tip_offset"])
PSM_JAW_VELOCITY_MAX: float = float(_PSM_DATA["move_jp"]["jaw_velocity_max"])
PSM_JAW_ACCELERATION_MAX: float = float(_PSM_DATA["move_jp"]["jaw_acceleration_max"])
PSM_JAW_EFFORT_MAX: float = float(PSM_MODEL.effort_max[PSM_MODEL.dof])  # effort_max lists 6 joints + jaw
PSM_TOOLTIP: np.ndarray = PSM_MODEL.tooltip
# Actuator -> joint coupling of the tool's last 4 (roll, wrist pitch, wrist yaw, jaw), 4x4.
PSM_TOOL_COUPLING: np.ndarray = _readonly(_PSM_DATA.get("tool_coupling", []), "psm.tool_coupling").reshape(-1)
if PSM_TOOL_COUPLING.shape != (16,):
    raise ValueError(f"{MODEL_FILE}: field 'psm.tool_coupling' must be 4x4, got {PSM_TOOL_COUPLING.size} numbers")
PSM_TOOL_COUPLING = PSM_TOOL_COUPLING.reshape(4, 4)
ECM_TOOLTIP: np.ndarray = ECM_MODEL.tooltip
PSM_HOME: np.ndarray = PSM_MODEL.home
ECM_HOME: np.ndarray = ECM_MODEL.home
#: 45 mm SafeDistanceFromRCM expressed as an insertion floor (0.0606 m for the Classic PSM + 400006).
PSM_INSERTION_MIN: float = PSM_MODEL.insertion_min
#: Cartesian control is allowed down to 43 mm (SafeDistanceFromRCMBuffer = 2 mm), i.e. q3 >= 0.0586 m.
PSM_CARTESIAN_INSERTION_MIN: float = PSM_MODEL.insertion_min - float(
    _PSM_DATA["rules"]["safe_distance_from_rcm_buffer"]
)
ECM_INSERTION_MIN: float = ECM_MODEL.insertion_min
# Distance from the RCM to the PSM wrist-pitch point (frame 4) is q3 - this (0.0156 m).
_PSM_SHAFT_SHORTFALL = -(PSM_MODEL.offset[2] + PSM_MODEL.d[3])
# Distance from the RCM to the ECM scope tip (frame 4) is q3 + this (0.0007 m).
_ECM_TIP_EXTENSION = ECM_MODEL.offset[2] + ECM_MODEL.d[3]
_PSM_WRIST_YAW_A = float(PSM_MODEL.a[5])
_PSM_LOWER, _PSM_UPPER = tuple(PSM_MODEL.lower.tolist()), tuple(PSM_MODEL.upper.tolist())


# ----------------------------------------------------------------------------------------------
# input validation


def _joints(q, arm: ArmKinematics, name: str = "q") -> np.ndarray:
    try:
        array = np.asarray(q, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape (..., {arm.dof}) ({arm.name} joints)") from None
    if array.ndim < 1 or array.shape[-1] != arm.dof:
        raise ValueError(
            f"{name} must have shape (..., {arm.dof}) for the {arm.name.upper()} "
            f"({', '.join(arm.joint_names)}), got shape {array.shape}"
        )
    if not (smallvec.all_finite(array.tolist()) if array.ndim == 1 else np.isfinite(array).all()):
        raise ValueError(f"{name} must be finite, got NaN/Inf in {arm.name.upper()} joints")
    return array


def _poses(X, name: str = "X") -> np.ndarray:
    return _poses_and_columns(X, name)[0]


def _poses_and_columns(X, name: str = "X"):
    """Validated poses (..., 4, 4) and their columns in the batch layout (4 arrays (3, N))."""
    try:
        array = np.asarray(X, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape (..., 4, 4)") from None
    if array.ndim < 2 or array.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4) (homogeneous transforms), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got NaN/Inf")
    if np.any(np.abs(array[..., 3, :] - (0.0, 0.0, 0.0, 1.0)) > _POSE_TOLERANCE):
        raise ValueError(f"{name} bottom row must be [0, 0, 0, 1]")
    entries = array.reshape(-1, 16).T  # row-major entries, batch last
    columns = [entries[[j, 4 + j, 8 + j]] for j in range(4)]
    c0, c1, c2 = columns[:3]
    dot = lambda u, v: np.einsum("in,in->n", u, v)  # noqa: E731
    gram_error = np.maximum.reduce(
        [
            np.abs(dot(c0, c0) - 1.0),
            np.abs(dot(c1, c1) - 1.0),
            np.abs(dot(c2, c2) - 1.0),
            np.abs(dot(c0, c1)),
            np.abs(dot(c0, c2)),
            np.abs(dot(c1, c2)),
        ]
    )
    # With orthonormal columns det = (c0 x c1) . c2 is +-1; -1 is a reflection.
    det = (
        c2[0] * (c0[1] * c1[2] - c0[2] * c1[1])
        + c2[1] * (c0[2] * c1[0] - c0[0] * c1[2])
        + c2[2] * (c0[0] * c1[1] - c0[1] * c1[0])
    )
    if np.any(gram_error > _POSE_TOLERANCE) or np.any(det < 0.0):
        raise ValueError(f"{name} rotation part must be a proper rotation (orthonormal, det +1) to {_POSE_TOLERANCE}")
    return array, columns


def _raise_where(mask: np.ndarray, message: str) -> None:
    if np.any(mask):
        where = np.argwhere(np.atleast_1d(mask))
        count = int(np.count_nonzero(mask))
        first = tuple(int(i) for i in where[0]) if mask.ndim else ()
        raise ValueError(f"{message} ({count} pose(s); first at batch index {first})")


# ----------------------------------------------------------------------------------------------
# forward kinematics


# Structure-of-arrays layout for batches: a frame is a list of its 4 columns, each (3, N) (rows
# x, y, z; batch last), so each link costs a handful of contiguous vector operations. cos/sin of
# alpha below 1e-15 are treated as 0 (alpha = +-pi/2 exactly, as cisst does), skipping the products.
_IDENTITY_COLUMNS = [np.eye(3)[:, j : j + 1] for j in range(3)] + [np.zeros((3, 1))]


def _scaled(column, factor: float):
    return column if factor == 1.0 else (-column if factor == -1.0 else factor * column)


def _snap(value: float) -> float:
    return (
        0.0
        if abs(value) < 1e-15
        else (1.0 if abs(value - 1.0) < 1e-15 else (-1.0 if abs(value + 1.0) < 1e-15 else value))
    )


def _chain(arm: ArmKinematics, q, first: int, last: int, columns=None, keep_frames=False):
    """Apply links first..last-1 (0-based) of the modified-DH chain, Rx(alpha) Tx(a) Rz(theta) Tz(d),
    to `columns` (frame `first`; None = the RCM frame). q is (..., n) joints, or a list of per-joint
    (N,) rows. Returns frame `last`'s columns, or the list of frames first+1..last when keep_frames."""
    flat = q if isinstance(q, list) else q.reshape(-1, arm.dof).T  # joint rows, each (N,)
    frame = list(_IDENTITY_COLUMNS) if columns is None else columns
    frames = []
    for i in range(first, last):
        F0, F1, F2, F3 = frame
        ca, sa = _snap(math.cos(arm.alpha[i])), _snap(math.sin(arm.alpha[i]))
        # G = F Rx(alpha) Tx(a)
        G1 = _scaled(F1, ca) if sa == 0.0 else (_scaled(F2, sa) if ca == 0.0 else ca * F1 + sa * F2)
        G2 = _scaled(F2, ca) if sa == 0.0 else (_scaled(F1, -sa) if ca == 0.0 else ca * F2 - sa * F1)
        G3 = F3 if arm.a[i] == 0.0 else F3 + arm.a[i] * F0
        # frame = G Rz(theta) Tz(d)
        if arm.revolute[i]:
            theta = (arm.theta[i] + arm.offset[i]) + flat[i]
            c, s = np.cos(theta), np.sin(theta)
            d = arm.d[i]
            out0, out1 = c * F0 + s * G1, c * G1 - s * F0
        else:
            c, s = math.cos(arm.theta[i]), math.sin(arm.theta[i])
            d = (arm.d[i] + arm.offset[i]) + flat[i]
            out0, out1 = (F0, G1) if s == 0.0 and c == 1.0 else (c * F0 + s * G1, c * G1 - s * F0)
        out3 = G3 if (np.isscalar(d) and d == 0.0) else G3 + d * G2
        frame = [out0, out1, G2, out3]
        if keep_frames:
            frames.append(frame)
    return frames if keep_frames else frame


def _times_constant(columns, constant: np.ndarray):
    """Frame columns times a constant 4x4 transform on the right (skipping zero entries)."""
    result = []
    for j in range(4):
        terms = [_scaled(columns[k], constant[k, j]) for k in range(4) if constant[k, j] != 0.0]
        total = terms[0] if terms else np.zeros((3, 1))
        for term in terms[1:]:
            total = total + term
        result.append(total)
    return result


def _to_matrices(columns, batch_shape) -> np.ndarray:
    """Frame columns to (..., 4, 4) homogeneous transforms."""
    count = int(np.prod(batch_shape, dtype=int))
    T = np.zeros((count, 4, 4))
    for j, column in enumerate(columns):
        T[:, :3, j] = np.broadcast_to(column, (3, count)).T
    T[:, 3, 3] = 1.0
    return T.reshape(tuple(batch_shape) + (4, 4))


def _frames(arm: ArmKinematics, q: np.ndarray) -> np.ndarray:
    batch = q.shape[:-1]
    frames = np.zeros(batch + (arm.dof + 1, 4, 4))
    frames[..., 0, :, :] = np.eye(4)
    for i, frame in enumerate(_chain(arm, q, 0, arm.dof, keep_frames=True)):
        frames[..., i + 1, :, :] = _to_matrices(frame, batch)
    return frames


def _scalar_links(arm: ArmKinematics) -> tuple:
    """Per link (revolute, cos alpha, sin alpha, a, theta + offset, d + offset) as Python floats, for
    the single-configuration path (the joint offset goes to theta or d by joint type)."""
    links = []
    for i in range(arm.dof):
        revolute = bool(arm.revolute[i])
        links.append(
            (
                revolute,
                _snap(math.cos(arm.alpha[i])),
                _snap(math.sin(arm.alpha[i])),
                float(arm.a[i]),
                float(arm.theta[i] + (arm.offset[i] if revolute else 0.0)),
                float(arm.d[i] + (0.0 if revolute else arm.offset[i])),
            )
        )
    return tuple(links)


_IDENTITY_FRAME = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _chain_single(arm: ArmKinematics, q, first: int = 0, frame: tuple = _IDENTITY_FRAME) -> tuple:
    """One configuration: _chain on Python floats (numpy's per-call overhead dominates on 3-vectors).
    q: the joints of links first, first + 1, ... (a sequence of floats), applied to DH frame `first`
    (12 floats: its columns x, y, z, p in turn; default the RCM frame); returns the last frame reached.
    Continuing a chain from its frame k gives the same floats as computing it from the RCM frame."""
    x0, x1, x2, y0, y1, y2, z0, z1, z2, p0, p1, p2 = frame
    for (revolute, ca, sa, a, theta, d), joint in zip(_SCALAR_LINKS[arm.name][first:], q):
        # F Rx(alpha) Tx(a): the x column is unchanged; y, z rotate about it.
        if a != 0.0:
            p0, p1, p2 = p0 + a * x0, p1 + a * x1, p2 + a * x2
        g0, g1, g2 = ca * y0 + sa * z0, ca * y1 + sa * z1, ca * y2 + sa * z2
        z0, z1, z2 = ca * z0 - sa * y0, ca * z1 - sa * y1, ca * z2 - sa * y2
        # ... Rz(theta) Tz(d)
        if revolute:
            theta += joint
        else:
            d += joint
        c, s = math.cos(theta), math.sin(theta)
        x0, x1, x2, y0, y1, y2 = (
            c * x0 + s * g0,
            c * x1 + s * g1,
            c * x2 + s * g2,
            c * g0 - s * x0,
            c * g1 - s * x1,
            c * g2 - s * x2,
        )
        if d != 0.0:
            p0, p1, p2 = p0 + d * z0, p1 + d * z1, p2 + d * z2
    return x0, x1, x2, y0, y1, y2, z0, z1, z2, p0, p1, p2


def _forward_single(arm: ArmKinematics, q) -> np.ndarray:
    """One configuration (n floats) -> its 4x4 pose; ~4x faster than 4x4 products per link."""
    return _frame_matrix(_chain_single(arm, q)) @ arm.tooltip


_SCALAR_LINKS = {arm.name: _scalar_links(arm) for arm in (PSM_MODEL, ECM_MODEL)}


def _tooltip_entries(tooltip: np.ndarray):
    """For a tooltip that only permutes and flips axes (no offset), where rows 0-2 of frame @ tooltip come
    from: per entry (row-major), (index in the 12-float frame, +-1); None for any other tooltip."""
    columns = []
    for j in range(4):
        nonzero = [(k, float(tooltip[k, j])) for k in range(4) if tooltip[k, j] != 0.0]
        if len(nonzero) != 1 or abs(nonzero[0][1]) != 1.0:
            return None
        columns.append(nonzero[0])
    if columns[3] != (3, 1.0):
        return None
    return tuple((3 * k + i, sign) for i in range(3) for k, sign in columns)  # frame entry (i, k) is frame[3k + i]


_TOOLTIP_ENTRIES = {arm.name: _tooltip_entries(arm.tooltip) for arm in (PSM_MODEL, ECM_MODEL)}


def _pose_rows_single(arm: ArmKinematics, frame: tuple) -> list:
    """Rows 0-2 of (frame as 4x4) @ tooltip as 12 floats, equal (==) to _forward_single's entries. With a
    signed-permutation tooltip each entry is one frame entry times +-1 (exact): only the sign of a zero
    entry may differ from the 4x4 product's, so use this where that cannot matter (errors, comparisons)."""
    entries = _TOOLTIP_ENTRIES[arm.name]
    if entries is None:
        return (_frame_matrix(frame) @ arm.tooltip)[:3].ravel().tolist()
    return [sign * frame[index] for index, sign in entries]


def _frame_matrix(frame: tuple) -> np.ndarray:
    x0, x1, x2, y0, y1, y2, z0, z1, z2, p0, p1, p2 = frame
    return np.array(((x0, y0, z0, p0), (x1, y1, z1, p1), (x2, y2, z2, p2), (0.0, 0.0, 0.0, 1.0)))


# Poses of the last few single configurations, by (arm, joint bytes): within one env step the safety filter,
# the task system and the observation evaluate FK at the same joints. Stored read-only; callers get copies.
_SINGLE_POSES: dict = {}
_SINGLE_POSES_SIZE = 16


def _memoised(key, compute) -> np.ndarray:
    """A copy of `compute()`, memoised under `key` (a pure function of the key)."""
    value = _SINGLE_POSES.get(key)
    if value is None:
        value = compute()
        value.setflags(write=False)
        if len(_SINGLE_POSES) >= _SINGLE_POSES_SIZE:
            _SINGLE_POSES.clear()
        _SINGLE_POSES[key] = value
    return value.copy()


def _forward(arm: ArmKinematics, q: np.ndarray) -> np.ndarray:
    if q.ndim == 1:
        return _memoised((arm.name, q.tobytes()), lambda: _forward_single(arm, q.tolist()))
    frame = _chain(arm, q, 0, arm.dof)
    return _to_matrices(_times_constant(frame, arm.tooltip), q.shape[:-1])


def psm_frames(q) -> np.ndarray:
    """All PSM DH frames in the RCM frame: (..., 7, 4, 4), index k = DH frame k (0 is the RCM, 6 the
    wrist-yaw frame, without the tool-tip rotation)."""
    return _frames(PSM_MODEL, _joints(q, PSM_MODEL))


def ecm_frames(q) -> np.ndarray:
    """All ECM DH frames in the RCM frame: (..., 5, 4, 4), index k = DH frame k (0 is the RCM)."""
    return _frames(ECM_MODEL, _joints(q, ECM_MODEL))


def _memo_hit(tag: str, q, dof: int):
    """A copy of the memoised result for joints `q` when q is a (dof,) float64 array whose exact values
    were computed before (so already validated), else None: a hit skips the validation too."""
    if type(q) is np.ndarray and q.shape == (dof,) and q.dtype == np.float64:
        value = _SINGLE_POSES.get((tag, q.tobytes()))
        if value is not None:
            return value.copy()
    return None


def psm_forward(q) -> np.ndarray:
    """PSM control point pose (wrist-yaw point, with T_tooltip) in the RCM frame = dVRK local/measured_cp."""
    hit = _memo_hit(PSM_MODEL.name, q, PSM_MODEL.dof)
    return _forward(PSM_MODEL, _joints(q, PSM_MODEL)) if hit is None else hit


def ecm_forward(q) -> np.ndarray:
    """ECM scope-tip pose (straight scope, tooltip Rz(-90 deg)) in the RCM frame."""
    return _forward(ECM_MODEL, _joints(q, ECM_MODEL))


# ----------------------------------------------------------------------------------------------
# jaw tip <-> control point (10.2 mm, the dVRK's instrument convention)


def psm_jaw_tip_from_control_point(X_cp) -> np.ndarray:
    """Jaw-tip pose: the control point moved PSM_JAW_TIP_OFFSET along its own z axis."""
    X = _poses(X_cp, "X_cp").copy()
    X[..., :3, 3] += PSM_JAW_TIP_OFFSET * X[..., :3, 2]
    return X


def psm_control_point_from_jaw_tip(X_jaw) -> np.ndarray:
    """Control-point pose (what psm_inverse takes) for a jaw-tip pose."""
    X = _poses(X_jaw, "X_jaw").copy()
    X[..., :3, 3] -= PSM_JAW_TIP_OFFSET * X[..., :3, 2]
    return X


def psm_jaw_tip(q_or_X) -> np.ndarray:
    """Jaw-tip pose (..., 4, 4) in the RCM frame from PSM joints (..., 6) or a control-point pose (..., 4, 4)."""
    hit = _memo_hit("psm_jaw_tip", q_or_X, PSM_MODEL.dof)
    if hit is not None:
        return hit
    try:
        array = np.asarray(q_or_X, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("q_or_X must be PSM joints (..., 6) or control-point poses (..., 4, 4)") from None
    if array.ndim >= 2 and array.shape[-2:] == (4, 4):
        return psm_jaw_tip_from_control_point(array)
    if array.ndim == 1:  # the task systems ask twice per step for the same joints
        joints = _joints(array, PSM_MODEL)
        return _memoised(("psm_jaw_tip", joints.tobytes()), lambda: _jaw_tip_of_joints(joints))
    return _jaw_tip_of_joints(array)


def _jaw_tip_of_joints(q) -> np.ndarray:
    X = psm_forward(q)  # a rigid pose by construction: no need to validate it again
    X[..., :3, 3] += PSM_JAW_TIP_OFFSET * X[..., :3, 2]
    return X


# The per-tick positions on floats: the safety filter's control point and the task systems' jaw tip at the
# same joints share one chain. Where psm_forward's pose rows come from in the chain's 12 floats (its
# tooltip only permutes and flips axes), for its translation and z column.
_PSM_ENTRIES = _TOOLTIP_ENTRIES[PSM_MODEL.name]
_PSM_P_ENTRIES = None if _PSM_ENTRIES is None else tuple(_PSM_ENTRIES[4 * row + 3] for row in range(3))
_PSM_Z_ENTRIES = None if _PSM_ENTRIES is None else tuple(_PSM_ENTRIES[4 * row + 2] for row in range(3))
_PSM_CHAINS: dict = {}


def _psm_chain_of(q):
    """The PSM chain (12 floats) of joints `q` when q is a finite (6,) float64 array, memoised by its
    bytes; None for anything else (the caller takes the validating path)."""
    if _PSM_ENTRIES is None or type(q) is not np.ndarray or q.shape != (6,) or q.dtype != np.float64:
        return None
    key = q.tobytes()
    frame = _PSM_CHAINS.get(key)
    if frame is None:
        values = q.tolist()
        if not smallvec.all_finite(values):
            return None
        frame = _chain_single(PSM_MODEL, values)
        if len(_PSM_CHAINS) >= _SINGLE_POSES_SIZE:
            _PSM_CHAINS.clear()
        _PSM_CHAINS[key] = frame
    return frame


def psm_control_point_position(q) -> list:
    """psm_forward(q)[:3, 3] as 3 floats (equal, zero signs aside: the 4x4 product adds exact zeros)."""
    frame = _psm_chain_of(q)
    if frame is None:
        return psm_forward(q)[:3, 3].tolist()
    return [sign * frame[index] for index, sign in _PSM_P_ENTRIES]


def psm_jaw_tip_position(q) -> list:
    """psm_jaw_tip(q)[:3, 3] as 3 floats (equal, zero signs aside): p + PSM_JAW_TIP_OFFSET * z per entry,
    the two roundings numpy's in-place update makes."""
    frame = _psm_chain_of(q)
    if frame is None:
        return psm_jaw_tip(q)[:3, 3].tolist()
    return [
        sign_p * frame[p] + PSM_JAW_TIP_OFFSET * (sign_z * frame[z])
        for (p, sign_p), (z, sign_z) in zip(_PSM_P_ENTRIES, _PSM_Z_ENTRIES)
    ]


# ----------------------------------------------------------------------------------------------
# Jacobians


def _jacobian(arm: ArmKinematics, q: np.ndarray) -> np.ndarray:
    frames = _frames(arm, q)
    axes = frames[..., 1:, :3, 2]  # joint i moves about/along z of DH frame i (modified DH)
    origins = frames[..., 1:, :3, 3]
    p = (frames[..., -1, :, :] @ arm.tooltip)[..., :3, 3]
    J = np.zeros(q.shape[:-1] + (6, arm.dof))
    angular_part = np.cross(axes, p[..., None, :] - origins)  # (..., n, 3)
    linear = np.where(arm.revolute[:, None], angular_part, axes)
    angular = np.where(arm.revolute[:, None], axes, 0.0)
    J[..., :3, :] = np.swapaxes(linear, -1, -2)
    J[..., 3:, :] = np.swapaxes(angular, -1, -2)
    return J


def psm_jacobian(q) -> np.ndarray:
    """Geometric Jacobian (..., 6, 6) of the PSM control point in the RCM frame; rows [v; omega]."""
    return _jacobian(PSM_MODEL, _joints(q, PSM_MODEL))


def ecm_jacobian(q) -> np.ndarray:
    """Geometric Jacobian (..., 6, 4) of the ECM scope tip in the RCM frame; rows [v; omega]."""
    return _jacobian(ECM_MODEL, _joints(q, ECM_MODEL))


# ----------------------------------------------------------------------------------------------
# RCM helpers


def point_line_distance(p_a, p_b, point=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Distance (...,) of `point` from the line through p_a and p_b (all (..., 3))."""
    a, b, c = (np.asarray(v, dtype=float) for v in (p_a, p_b, point))
    for name, v in (("p_a", a), ("p_b", b), ("point", c)):
        if v.shape[-1:] != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be finite with shape (..., 3), got shape {v.shape}")
    direction = b - a
    length = np.linalg.norm(direction, axis=-1)
    if np.any(length < 1e-12):
        raise ValueError("p_a and p_b must be distinct points to define a line")
    return np.linalg.norm(np.cross(direction, c - a), axis=-1) / length


def shaft_distance_to_rcm(q, arm: str = "psm") -> np.ndarray:
    """Distance (...,) of the instrument shaft (PSM) or scope (ECM) line from the RCM, from joints.

    The shaft line runs along z of DH frame 3 through the frame-4 origin; should be ~0 for any q.
    """
    model = {"psm": PSM_MODEL, "ecm": ECM_MODEL}.get(arm)
    if model is None:
        raise ValueError(f"arm must be 'psm' or 'ecm', got {arm!r}")
    frames = _frames(model, _joints(q, model))
    z3 = frames[..., 3, :3, 2]
    p4 = frames[..., 4, :3, 3]
    return np.linalg.norm(np.cross(z3, -p4), axis=-1)


# ----------------------------------------------------------------------------------------------
# inverse kinematics


def _current(q_current, arm: ArmKinematics, batch_shape) -> np.ndarray | None:
    if q_current is None:
        return None
    current = _joints(q_current, arm, "q_current")
    try:
        return np.broadcast_to(current, batch_shape + (arm.dof,))
    except ValueError:
        raise ValueError(
            f"q_current shape {current.shape} does not broadcast to the pose batch {batch_shape} + ({arm.dof},)"
        ) from None


def _unwrap_roll(roll: np.ndarray, current_roll, lower: float, upper: float) -> np.ndarray:
    """Roll's 2*pi turn closest to the current roll (dVRK), moved one turn back inside the limits
    when that turn alone falls outside."""
    if current_roll is not None:
        roll = roll + np.round((current_roll - roll) / _TWO_PI) * _TWO_PI
    roll = np.where(roll > upper + _LIMIT_EPSILON, roll - _TWO_PI, roll)
    return np.where(roll < lower - _LIMIT_EPSILON, roll + _TWO_PI, roll)


def _check_limits(q: np.ndarray, arm: ArmKinematics, what: str) -> np.ndarray:
    lower, upper = arm.lower, arm.upper
    outside = (q < lower - _LIMIT_EPSILON) | (q > upper + _LIMIT_EPSILON)
    if np.any(outside):
        index = tuple(int(i) for i in np.argwhere(outside)[0])
        joint = index[-1]
        raise ValueError(
            f"{what}: {arm.name.upper()} joint '{arm.joint_names[joint]}' = {q[index]:.6g} is outside "
            f"[{lower[joint]:.6g}, {upper[joint]:.6g}] ({int(np.count_nonzero(outside.any(axis=-1)))} "
            f"pose(s); first at batch index {index[:-1]})"
        )
    return np.clip(q, lower, upper)  # only removes floating-point noise below _LIMIT_EPSILON


def _column_error(columns, target_columns) -> np.ndarray:
    """(N,) largest entry error between two frames in the batch layout (bounds position and angle)."""
    return np.maximum.reduce([np.abs(a - b).max(axis=0) for a, b in zip(columns, target_columns)])


def _dot(u, v) -> np.ndarray:
    return np.einsum("in,in->n", u, v)


def _assemble(rows, batch_shape) -> np.ndarray:
    return np.stack(rows, axis=-1).reshape(tuple(batch_shape) + (len(rows),))


def psm_inverse(X, q_current=None, *, apply_insertion_rule: bool = True, return_adjusted: bool = False):
    """Closed-form PSM IK for control-point poses X (..., 4, 4) in the RCM frame.

    Roll is unwrapped to the turn nearest q_current[..., 3] (or taken in (-pi, pi] without it).
    With ``apply_insertion_rule`` the 45 mm SafeDistanceFromRCM rule is applied as dVRK does
    (docs/sources.md): a solution shallower than PSM_INSERTION_MIN is commanded at that floor, or, when
    q_current is already shallower, at max(current insertion, IK insertion). The returned q then no
    longer reaches X; ``return_adjusted=True`` also returns a (...,) bool mask of where that happened.

    Raises ValueError for wrong shapes, NaN, goals within 1 mm of the RCM, unreachable poses and
    solutions outside the joint limits (after the rules).
    """
    single = _single_pose(X)
    if single is not None:
        return _psm_inverse_single(single, q_current, apply_insertion_rule, return_adjusted)
    X, columns = _poses_and_columns(X)
    batch = X.shape[:-2]
    current = _current(q_current, PSM_MODEL, batch)
    q = _assemble(_psm_inverse_geometry(columns, batch), batch)
    q[..., 3] = _unwrap_roll(
        q[..., 3], None if current is None else current[..., 3], PSM_MODEL.lower[3], PSM_MODEL.upper[3]
    )
    adjusted = np.zeros(batch, dtype=bool)
    if apply_insertion_rule:
        floor = PSM_INSERTION_MIN
        too_shallow = q[..., 2] < floor
        if current is None:
            raised = np.full(batch, floor)
        else:
            raised = np.where(current[..., 2] < floor, np.maximum(current[..., 2], q[..., 2]), floor)
        new_insertion = np.where(too_shallow, raised, q[..., 2])
        adjusted = new_insertion != q[..., 2]
        q[..., 2] = new_insertion
    q = _check_limits(q, PSM_MODEL, "psm_inverse")
    return (q, adjusted) if return_adjusted else q


def psm_inverse_flat(X_rows, q_current=None, *, apply_insertion_rule: bool = True) -> np.ndarray:
    """psm_inverse of one control-point pose given as its 16 row-major numbers (a sequence of floats):
    the same result and errors, without building and re-reading a 4x4 array (the IK's per-tick call)."""
    return _psm_inverse_single(_checked_single_pose(list(X_rows)), q_current, apply_insertion_rule, False)


def psm_inverse_flat_with_error(X_rows, q_current=None, *, apply_insertion_rule: bool = True):
    """(psm_inverse_flat's joints, reach error): the largest deviation of the returned joints' pose (rows 0-2,
    this module's FK) from the goal's, which the solution's check computes anyway; inf where the rules moved
    a joint off the geometric solution (roll unwrapped, insertion raised, clipped to a limit)."""
    return _psm_inverse_single(_checked_single_pose(list(X_rows)), q_current, apply_insertion_rule, False, True)


def _psm_inverse_single(m, q_current, apply_insertion_rule: bool, return_adjusted: bool, with_error: bool = False):
    """psm_inverse of one pose (16 row-major floats) on Python floats: the batch path's rules below, with
    the same rounding and errors, without numpy's per-call overhead on scalars."""
    if q_current is None:
        current = None
    else:
        current = _joints(q_current, PSM_MODEL, "q_current")
        if current.shape != (PSM_MODEL.dof,):
            _current(q_current, PSM_MODEL, ())  # raises the batch path's error
        current = current.tolist()
    q, reach_error, frame = _psm_inverse_geometry_single(m)
    geometric = list(q)
    lower, upper = _PSM_LOWER, _PSM_UPPER
    roll = q[3]  # _unwrap_roll
    if current is not None:
        roll = roll + smallvec.rint((current[3] - roll) / _TWO_PI) * _TWO_PI
    if roll > upper[3] + _LIMIT_EPSILON:
        roll = roll - _TWO_PI
    if roll < lower[3] - _LIMIT_EPSILON:
        roll = roll + _TWO_PI
    q[3] = roll
    adjusted = np.zeros((), dtype=bool)
    if apply_insertion_rule:
        floor = PSM_INSERTION_MIN
        insertion = q[2]
        if insertion < floor:
            if current is None or not current[2] < floor:
                new_insertion = floor
            else:  # np.maximum(current, insertion): the second when equal
                new_insertion = current[2] if current[2] > insertion else insertion
        else:
            new_insertion = insertion
        adjusted = np.bool_(new_insertion != insertion)
        q[2] = new_insertion
    # _check_limits: the same test, and np.clip's choice (max(x, lower) then min(., upper), the bound when equal).
    for value, low, high in zip(q, lower, upper):
        if value < low - _LIMIT_EPSILON or value > high + _LIMIT_EPSILON:
            _check_limits(np.array(q), PSM_MODEL, "psm_inverse")  # raises the batch path's error
    q = [smallvec.clip_float(value, low, high) for value, low, high in zip(q, lower, upper)]
    if with_error:
        q = np.array(q)
        if q.tobytes() != np.array(geometric).tobytes():
            return q, math.inf
        # The joints' chain is the solution's: the safety filter's FK and the task's tip at them reuse it.
        if len(_PSM_CHAINS) >= _SINGLE_POSES_SIZE:
            _PSM_CHAINS.clear()
        _PSM_CHAINS[q.tobytes()] = frame
        return q, reach_error
    q = np.array(q)
    return (q, adjusted) if return_adjusted else q


def _single_pose(X):
    """A single pose (4, 4) validated as _poses_and_columns does (same errors), as 16 row-major floats;
    None for anything else (batches and bad shapes take the batch path)."""
    if not (isinstance(X, np.ndarray) and X.shape == (4, 4)):
        return None
    return _checked_single_pose(np.asarray(X, dtype=float).ravel().tolist())


def _checked_single_pose(m: list) -> list:
    """16 row-major floats of a pose, validated as _poses_and_columns does (same errors)."""
    if not smallvec.all_finite(m):
        raise ValueError("X must be finite, got NaN/Inf")
    if max(abs(m[12]), abs(m[13]), abs(m[14]), abs(m[15] - 1.0)) > _POSE_TOLERANCE:
        raise ValueError("X bottom row must be [0, 0, 0, 1]")
    # Columns c0, c1, c2 of the rotation: (a0, a1, a2), (b0, b1, b2), (c0, c1, c2).
    a0, b0, c0, _, a1, b1, c1, _, a2, b2, c2 = m[:11]
    gram_error = max(
        abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0),
        abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0),
        abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0),
        abs(a0 * b0 + a1 * b1 + a2 * b2),
        abs(a0 * c0 + a1 * c1 + a2 * c2),
        abs(b0 * c0 + b1 * c1 + b2 * c2),
    )
    det = c0 * (a1 * b2 - a2 * b1) + c1 * (a2 * b0 - a0 * b2) + c2 * (a0 * b1 - a1 * b0)
    if gram_error > _POSE_TOLERANCE or det < 0.0:
        raise ValueError(f"X rotation part must be a proper rotation (orthonormal, det +1) to {_POSE_TOLERANCE}")
    return m


def _raise_single(message: str) -> None:
    _raise_where(np.array(True), message)  # the batch path's message for one pose


def _psm_inverse_geometry_single(m) -> tuple[list, float, tuple]:
    """_psm_inverse_geometry for one pose given as 16 row-major floats (same steps, Python floats); also the
    largest deviation of the solution's pose entries (rows 0-2) from the goal's, and its chain (12 floats:
    the chain of the six rows from the RCM frame, bit for bit)."""
    px, py, pz = m[3], m[7], m[11]
    xx, xy, xz = m[0], m[4], m[8]
    if math.sqrt(px * px + py * py + pz * pz) < PSM_MODEL.min_goal_distance_from_rcm:
        _raise_single(f"psm_inverse: goal within {PSM_MODEL.min_goal_distance_from_rcm} m of the RCM")
    along = px * xx + py * xy + pz * xz
    vx, vy, vz = along * xx - px, along * xy - py, along * xz - pz
    v_norm = math.sqrt(vx * vx + vy * vy + vz * vz)
    if v_norm < 1e-9:
        _raise_single("psm_inverse: pose is singular (tip x axis through the RCM, |wrist_pitch| = 90 deg)")
    scale = _PSM_WRIST_YAW_A / v_norm
    x5, y5, z5 = px + scale * vx, py + scale * vy, pz + scale * vz
    q1 = math.atan2(x5, -z5)
    q2 = -math.atan2(y5, math.hypot(x5, z5))
    q3 = math.sqrt(x5 * x5 + y5 * y5 + z5 * z5) + _PSM_SHAFT_SHORTFALL
    frame3 = _chain_single(PSM_MODEL, (q1, q2, q3))
    a0, a1, a2, b0, b1, b2, c0, c1, c2, _, _, _ = frame3
    M00, M10, M20 = a0 * xx + a1 * xy + a2 * xz, b0 * xx + b1 * xy + b2 * xz, c0 * xx + c1 * xy + c2 * xz
    M21, M22 = c0 * m[1] + c1 * m[5] + c2 * m[9], c0 * m[2] + c1 * m[6] + c2 * m[10]
    q4 = math.atan2(-M10, -M00)
    q5 = math.atan2(M20, -(M00 * math.cos(q4) + M10 * math.sin(q4)))
    q6 = math.atan2(-M21, M22)
    rows = [q1, q2, q3, q4, q5, q6]
    # The tip pose of rows: frame 3 carried on through the wrist (as the batch path does).
    frame = _chain_single(PSM_MODEL, (q4, q5, q6), 3, frame3)
    reached = _pose_rows_single(PSM_MODEL, frame)
    reach_error = max(map(abs, map(operator.sub, reached, m)))  # over the 12 entries of reached
    if reach_error > _REACH_TOLERANCE:
        _raise_single("psm_inverse: pose is out of reach of the PSM")
    return rows, reach_error, frame


def _psm_inverse_geometry(columns, batch) -> list:
    """The six joint rows (each (N,)) of the closed-form PSM IK for validated poses in the batch layout."""
    p, x_tip = columns[3], columns[0]
    distance = np.sqrt(_dot(p, p))
    _raise_where(
        distance.reshape(batch) < PSM_MODEL.min_goal_distance_from_rcm,
        f"psm_inverse: goal within {PSM_MODEL.min_goal_distance_from_rcm} m of the RCM",
    )

    # Wrist-pitch point P5 = p + a * v/|v|, v = the component of -p normal to x_tip (step 2).
    v = _dot(p, x_tip) * x_tip - p
    v_norm = np.sqrt(_dot(v, v))
    _raise_where(
        v_norm.reshape(batch) < 1e-9,
        "psm_inverse: pose is singular (tip x axis through the RCM, |wrist_pitch| = 90 deg)",
    )
    P5 = p + (_PSM_WRIST_YAW_A / v_norm) * v
    x5, y5, z5 = P5
    q1 = np.arctan2(x5, -z5)
    q2 = -np.arctan2(y5, np.hypot(x5, z5))
    q3 = np.sqrt(_dot(P5, P5)) + _PSM_SHAFT_SHORTFALL

    # Wrist from M = R03^T R_tip (step 5); M[i, j] = (column i of R03) . (column j of R_tip).
    zeros = np.zeros_like(q1)
    frame3 = _chain(PSM_MODEL, [q1, q2, q3, zeros, zeros, zeros], 0, 3)
    M00, M10, M20 = _dot(frame3[0], x_tip), _dot(frame3[1], x_tip), _dot(frame3[2], x_tip)
    M21, M22 = _dot(frame3[2], columns[1]), _dot(frame3[2], columns[2])
    q4 = np.arctan2(-M10, -M00)
    q5 = np.arctan2(M20, -(M00 * np.cos(q4) + M10 * np.sin(q4)))
    q6 = np.arctan2(-M21, M22)
    rows = [q1, q2, q3, q4, q5, q6]
    reached = _times_constant(_chain(PSM_MODEL, rows, 3, 6, columns=frame3), PSM_MODEL.tooltip)
    _raise_where(
        _column_error(reached, columns).reshape(batch) > _REACH_TOLERANCE,
        "psm_inverse: pose is out of reach of the PSM",
    )
    return rows


_ECM_TOOLTIP_INVERSE = np.linalg.inv(ECM_MODEL.tooltip)


def ecm_inverse(
    X, q_current=None, *, realign: bool = False, apply_insertion_rule: bool = True, return_adjusted: bool = False
):
    """Closed-form ECM IK (as robManipulatorECM) for scope-tip poses X (..., 4, 4) in the RCM frame.

    The 4-DOF ECM can only look along its scope (goal z axis = p/|p|). A goal whose z axis is off
    the scope by more than 1e-6 rad raises ValueError unless ``realign=True``, which pre-rotates it
    by the minimal rotation as dVRK does. Roll is unwrapped toward q_current[..., 3]. With
    ``apply_insertion_rule`` the insertion is raised to ECM_INSERTION_MIN (0.040 m) as dVRK does;
    ``return_adjusted=True`` also returns the (...,) bool mask of where it was raised.
    """
    X, columns = _poses_and_columns(X)
    batch = X.shape[:-2]
    current = _current(q_current, ECM_MODEL, batch)
    goal = _times_constant(columns, _ECM_TOOLTIP_INVERSE)  # DH frame 4
    p = goal[3]
    distance = np.sqrt(_dot(p, p))
    _raise_where(
        distance.reshape(batch) < ECM_MODEL.min_goal_distance_from_rcm,
        f"ecm_inverse: goal within {ECM_MODEL.min_goal_distance_from_rcm} m of the RCM",
    )
    _raise_where(p[2].reshape(batch) >= 0.0, "ecm_inverse: goal is out of reach (not below the RCM, z >= 0)")
    shaft = p / distance
    misalign = np.arccos(np.clip(_dot(goal[2], shaft), -1.0, 1.0))
    if realign:
        if np.any(misalign > 1e-12):
            R04 = np.stack(goal[:3], axis=-1).transpose(1, 0, 2)  # (N, 3, 3)
            z = R04[:, :, 2]
            axis = np.cross(z, shaft.T)
            axis_norm = np.linalg.norm(axis, axis=-1)
            _raise_where(
                ((misalign > 1e-9) & (axis_norm < 1e-12)).reshape(batch),
                "ecm_inverse: goal looks straight back at the RCM; cannot realign",
            )
            unit = axis / np.where(axis_norm > 1e-12, axis_norm, 1.0)[:, None]
            R04 = _axis_angle_matrix(unit, np.where(axis_norm > 1e-12, misalign, 0.0)) @ R04
            goal = [np.ascontiguousarray(R04[:, :, j].T) for j in range(3)] + [p]
    else:
        _raise_where(
            misalign.reshape(batch) > _REACH_TOLERANCE,
            "ecm_inverse: goal z axis is not along the scope (p/|p|); pass realign=True to "
            "apply dVRK's minimal realignment",
        )
    x, y, z = p
    q1 = np.arcsin(np.clip(x / np.hypot(x, z), -1.0, 1.0))
    q2 = -np.arcsin(np.clip(y / distance, -1.0, 1.0))
    q3 = distance - _ECM_TIP_EXTENSION
    frame3 = _chain(ECM_MODEL, [q1, q2, q3, np.zeros_like(q1)], 0, 3)
    q4 = np.arctan2(_dot(frame3[1], goal[0]), _dot(frame3[0], goal[0]))  # R34 = R03^T R04
    rows = [q1, q2, q3, q4]
    reached = _chain(ECM_MODEL, rows, 3, 4, columns=frame3)
    _raise_where(
        _column_error(reached, goal).reshape(batch) > _REACH_TOLERANCE, "ecm_inverse: pose is out of reach of the ECM"
    )
    q = _assemble(rows, batch)
    q[..., 3] = _unwrap_roll(
        q[..., 3], None if current is None else current[..., 3], ECM_MODEL.lower[3], ECM_MODEL.upper[3]
    )
    adjusted = np.zeros(batch, dtype=bool)
    if apply_insertion_rule:
        adjusted = q[..., 2] < ECM_INSERTION_MIN
        q[..., 2] = np.maximum(q[..., 2], ECM_INSERTION_MIN)
    q = _check_limits(q, ECM_MODEL, "ecm_inverse")
    return (q, adjusted) if return_adjusted else q


def _axis_angle_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices (..., 3, 3) for unit axes (..., 3) and angles (...,)."""
    K = np.zeros(axis.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2] = -axis[..., 2], axis[..., 1]
    K[..., 1, 0], K[..., 1, 2] = axis[..., 2], -axis[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -axis[..., 1], axis[..., 0]
    s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


__all__ = [
    "ArmKinematics",
    "MODEL_FILE",
    "PSM_MODEL",
    "ECM_MODEL",
    "PSM_JOINTS",
    "ECM_JOINTS",
    "PSM_LIMITS",
    "ECM_LIMITS",
    "PSM_JAW_LIMITS",
    "PSM_JAW_TIP_OFFSET",
    "PSM_JAW_VELOCITY_MAX",
    "PSM_JAW_ACCELERATION_MAX",
    "PSM_JAW_EFFORT_MAX",
    "PSM_TOOLTIP",
    "ECM_TOOLTIP",
    "PSM_HOME",
    "ECM_HOME",
    "PSM_INSERTION_MIN",
    "PSM_CARTESIAN_INSERTION_MIN",
    "ECM_INSERTION_MIN",
    "psm_forward",
    "ecm_forward",
    "psm_inverse",
    "psm_inverse_flat",
    "psm_inverse_flat_with_error",
    "psm_control_point_position",
    "psm_jaw_tip_position",
    "ecm_inverse",
    "psm_frames",
    "ecm_frames",
    "psm_jacobian",
    "ecm_jacobian",
    "psm_jaw_tip",
    "psm_jaw_tip_from_control_point",
    "psm_control_point_from_jaw_tip",
    "shaft_distance_to_rcm",
    "point_line_distance",
]
