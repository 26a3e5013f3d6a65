"""sawSocketStreamer wire format: one-key compact JSON objects carrying cisst JSON payloads.

Sources: sawSocketStreamer and cisst (docs/sources.md, "dVRK interface"). Every datagram is a UTF-8 JSON object
with exactly one key, the command name (``{"measured_js": {...}}``); the streamer reads datagrams into
a 1024-byte buffer. Encoders build the payloads; decoders validate strictly and raise `WireError`
with a short machine-readable ``reason`` (used as a counter key) plus a human message. Decoders never
raise anything else on bad input, so a receive loop can count and carry on.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

#: The streamer's receive buffer (mtsSocketStreamer.cpp); longer datagrams are rejected.
MAX_DATAGRAM_BYTES = 1024
#: Most arrays/objects one datagram may open; the deepest real payload (a pose) opens 6, so counting
#: the opening brackets before parsing rejects deeply nested JSON without recursing into it.
MAX_CONTAINERS = 32
#: Largest Cartesian translation accepted (m): far beyond any dVRK workspace, so only garbage fails it.
MAX_TRANSLATION = 10.0
#: Largest |R Rᵀ − I| entry of an accepted rotation: float rounding of a serialised rotation, not drift.
ROTATION_TOLERANCE = 1e-4

#: Operating states of the dVRK arm state machine (CRTK operating states).
OPERATING_STATES = ("DISABLED", "ENABLED", "PAUSED", "FAULT")
#: `state_command` strings (CRTK).
STATE_COMMANDS = ("enable", "disable", "home", "unhome", "pause", "resume")

# mtsGenericObject base fields, optional on input.
_GENERIC_FIELDS = {"Timestamp", "AutomaticTimestamp", "Valid"}
# Accepted payload fields per cisst type. The field lists are cisst's (docs/sources.md);
# unverified whether real cisst adds further members (e.g. to prmOperatingState) -- extend here if so.
_FIELDS = {
    "prmStateJoint": {"Name", "Position", "Velocity", "Effort"} | _GENERIC_FIELDS,
    "prmPositionCartesianGet": {"MovingFrame", "ReferenceFrame", "Position"} | _GENERIC_FIELDS,
    "prmOperatingState": {"State", "SubState", "IsHomed", "IsBusy"} | _GENERIC_FIELDS,
    "prmPositionJointSet": {"Goal", "Velocity"} | _GENERIC_FIELDS,
    "prmPositionCartesianSet": {"Goal", "Velocity", "VelocityAngular"} | _GENERIC_FIELDS,
}


class WireError(ValueError):
    """A datagram or payload that does not follow the wire format; ``reason`` is a counter key."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


@dataclass(frozen=True)
class JointState:
    """prmStateJoint: positions (m/rad), optional velocity/effort, dVRK timestamp (s)."""

    position: np.ndarray
    velocity: np.ndarray | None
    effort: np.ndarray | None
    timestamp: float
    valid: bool
    names: tuple = ()


@dataclass(frozen=True)
class CartesianPose:
    """prmPositionCartesianGet: 4x4 pose of ``moving_frame`` in ``reference_frame`` (m)."""

    pose: np.ndarray
    timestamp: float
    valid: bool
    moving_frame: str = ""
    reference_frame: str = ""


@dataclass(frozen=True)
class OperatingState:
    """prmOperatingState: state name plus the is_homed / is_busy flags."""

    state: str
    is_homed: bool
    is_busy: bool
    timestamp: float
    valid: bool = True
    sub_state: str = ""


# ----------------------------------------------------------------------------------------------
# encoding


def _finite_list(values, name: str, length: int | None = None) -> list:
    array = np.asarray(values, dtype=float).reshape(-1)
    if length is not None and array.size != length:
        raise ValueError(f"{name} must have {length} entries, got {array.size}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    return array.tolist()


def encode(command: str, payload) -> bytes:
    """One compact one-key JSON datagram; ValueError if it would exceed MAX_DATAGRAM_BYTES or hold NaN."""
    if not isinstance(command, str) or not command:
        raise ValueError(f"command must be a non-empty string, got {command!r}")
    try:
        text = json.dumps({command: payload}, separators=(",", ":"), allow_nan=False)
    except ValueError as error:
        raise ValueError(f"payload of '{command}' is not finite JSON: {error}") from None
    data = text.encode("utf-8")
    if len(data) > MAX_DATAGRAM_BYTES:
        raise ValueError(
            f"datagram for '{command}' is {len(data)} bytes, over the {MAX_DATAGRAM_BYTES}-byte streamer buffer"
        )
    return data


def joint_state_payload(
    position, timestamp: float, *, names=(), velocity=None, effort=None, valid: bool = True
) -> dict:
    position = _finite_list(position, "position")
    return {
        "AutomaticTimestamp": False,
        "Name": list(names),
        "Position": position,
        "Velocity": None if velocity is None else _finite_list(velocity, "velocity", len(position)),
        "Effort": None if effort is None else _finite_list(effort, "effort", len(position)),
        "Timestamp": float(timestamp),
        "Valid": bool(valid),
    }


def _frame_payload(pose) -> dict:
    pose = check_pose(pose, "pose")  # nothing leaves the process that the receiving side would refuse
    return {"Rotation": pose[:3, :3].tolist(), "Translation": pose[:3, 3].tolist()}


def cartesian_get_payload(
    pose, timestamp: float, *, moving_frame: str, reference_frame: str, valid: bool = True
) -> dict:
    return {
        "AutomaticTimestamp": False,
        "MovingFrame": moving_frame,
        "ReferenceFrame": reference_frame,
        "Position": _frame_payload(pose),
        "Timestamp": float(timestamp),
        "Valid": bool(valid),
    }


def operating_state_payload(state: str, *, is_homed: bool, is_busy: bool, timestamp: float) -> dict:
    if state not in OPERATING_STATES:
        raise ValueError(f"state must be one of {OPERATING_STATES}, got {state!r}")
    return {
        "State": state,
        "SubState": "",
        "IsHomed": bool(is_homed),
        "IsBusy": bool(is_busy),
        "Timestamp": float(timestamp),
        "Valid": True,
        "AutomaticTimestamp": False,
    }


def joint_set_payload(goal) -> dict:
    return {"Goal": _finite_list(goal, "goal")}


def cartesian_set_payload(pose) -> dict:
    return {"Goal": _frame_payload(pose)}


# ----------------------------------------------------------------------------------------------
# decoding


def _reject_constant(name):
    raise WireError("nan", f"non-finite number {name} in JSON")


def _unique_keys(pairs):
    """A JSON object's dict, refusing a key given twice (json keeps the last silently, so a datagram could
    carry two positions and a reader see either)."""
    result = dict(pairs)
    if len(result) != len(pairs):
        seen = set()
        for key, _ in pairs:
            if key in seen:
                raise WireError("duplicate_key", f"key {key!r} appears twice")
            seen.add(key)
    return result


# One decoder for every datagram: json.loads with options builds a new one per call.
_DECODER = json.JSONDecoder(parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
_FLOATS = {float}


def decode(data: bytes) -> tuple[str, object]:
    """Split a datagram into (command, payload); WireError for anything not a one-key JSON object."""
    if not isinstance(data, (bytes, bytearray)):
        raise WireError("type", f"datagram must be bytes, got {type(data).__name__}")
    if len(data) > MAX_DATAGRAM_BYTES:
        raise WireError("oversized", f"{len(data)} bytes > {MAX_DATAGRAM_BYTES}")
    containers = data.count(b"[") + data.count(b"{")
    if containers > MAX_CONTAINERS:
        raise WireError("nested", f"{containers} arrays/objects > {MAX_CONTAINERS}")
    try:
        text = bytes(data).decode("utf-8")
        message = _DECODER.decode(text)
    except WireError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise WireError("malformed", f"not JSON: {error}") from None
    if not isinstance(message, dict) or len(message) != 1:
        raise WireError("malformed", "datagram must be a JSON object with exactly one key")
    ((command, payload),) = message.items()
    return command, payload


def _require_dict(payload, cisst_type: str) -> dict:
    if not isinstance(payload, dict):
        raise WireError("type", f"{cisst_type} payload must be an object, got {type(payload).__name__}")
    unknown = set(payload) - _FIELDS[cisst_type]
    if unknown:
        raise WireError("unknown_field", f"{cisst_type} has unknown field(s) {sorted(unknown)}")
    return payload


def _number(value, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError("type", f"{field} must be a number, got {type(value).__name__}")
    try:
        number = float(value)
    except OverflowError:  # an integer literal too large for a double
        raise WireError("nan", f"{field} is not finite") from None
    if not math.isfinite(number):
        raise WireError("nan", f"{field} is not finite")
    return number


def _bool(value, field: str) -> bool:
    if not isinstance(value, bool):
        raise WireError("type", f"{field} must be a boolean, got {type(value).__name__}")
    return value


def _vector(value, field: str, length: int | None) -> np.ndarray:
    if not isinstance(value, list):
        raise WireError("type", f"{field} must be an array, got {type(value).__name__}")
    if length is not None and len(value) != length:
        raise WireError("length", f"{field} must have {length} entries, got {len(value)}")
    if set(map(type, value)) <= _FLOATS and all(map(math.isfinite, value)):
        return np.array(value)  # the common case, the same array: JSON numbers with a point, all finite
    return np.array([_number(v, f"{field}[{i}]") for i, v in enumerate(value)])


def _optional_vector(value, field: str, length: int) -> np.ndarray | None:
    if value is None:
        return None
    if isinstance(value, list) and len(value) == 0:  # cisst sends [] for unset members
        return None
    return _vector(value, field, length)


def _generic(payload: dict, cisst_type: str) -> tuple[float, bool]:
    timestamp = _number(payload.get("Timestamp", 0.0), f"{cisst_type}.Timestamp")
    if timestamp < 0.0:
        raise WireError("range", f"{cisst_type}.Timestamp must be >= 0, got {timestamp}")
    if "AutomaticTimestamp" in payload:
        _bool(payload["AutomaticTimestamp"], f"{cisst_type}.AutomaticTimestamp")
    valid = _bool(payload.get("Valid", False), f"{cisst_type}.Valid")
    return timestamp, valid


def parse_joint_state(payload, length: int | None = None) -> JointState:
    """prmStateJoint with exactly ``length`` positions (any length when None)."""
    payload = _require_dict(payload, "prmStateJoint")
    if "Position" not in payload:
        raise WireError("missing_field", "prmStateJoint needs Position")
    position = _vector(payload["Position"], "Position", length)
    names = payload.get("Name", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise WireError("type", "prmStateJoint.Name must be an array of strings")
    timestamp, valid = _generic(payload, "prmStateJoint")
    return JointState(
        position=position,
        velocity=_optional_vector(payload.get("Velocity"), "Velocity", position.size),
        effort=_optional_vector(payload.get("Effort"), "Effort", position.size),
        timestamp=timestamp,
        valid=valid,
        names=tuple(names),
    )


def _parse_frame(value, field: str) -> np.ndarray:
    if not isinstance(value, dict) or set(value) != {"Rotation", "Translation"}:
        raise WireError("malformed_frame", f"{field} must be an object with exactly Rotation and Translation")
    rotation = value["Rotation"]
    if not isinstance(rotation, list) or len(rotation) != 3:
        raise WireError("length", f"{field}.Rotation must be 3 rows (row-major 3x3)")
    pose = np.eye(4)
    for i, row in enumerate(rotation):
        pose[i, :3] = _vector(row, f"{field}.Rotation[{i}]", 3)
    pose[:3, 3] = _vector(value["Translation"], f"{field}.Translation", 3)
    return check_pose(pose, field)


def check_pose(pose, field: str) -> np.ndarray:
    """`pose` as a 4x4 float array if it is a rigid transform a dVRK can report or reach: finite, a proper
    rotation (orthonormal within ROTATION_TOLERANCE, determinant +1: a reflection passes orthonormality),
    bottom row [0 0 0 1], translation within MAX_TRANSLATION of the frame's origin; else WireError."""
    try:
        pose = np.array(pose, dtype=float)
    except (TypeError, ValueError):
        raise WireError("type", f"{field} must be a 4x4 matrix of numbers") from None
    if pose.shape != (4, 4):
        raise WireError("length", f"{field} must be a 4x4 matrix, got shape {pose.shape}")
    # The checks on Python floats: numpy's per-call cost dwarfs 4x4 arithmetic (a receive path checks
    # two poses per arm and streamer tick).
    rows = pose.tolist()
    if not all(map(math.isfinite, rows[0] + rows[1] + rows[2] + rows[3])):
        raise WireError("nan", f"{field} is not finite")
    if rows[3] != [0.0, 0.0, 0.0, 1.0]:
        raise WireError("range", f"{field} bottom row must be [0, 0, 0, 1], got {rows[3]}")
    translation = [rows[0][3], rows[1][3], rows[2][3]]
    if max(map(abs, translation)) > MAX_TRANSLATION:
        raise WireError("range", f"{field}.Translation {translation} is beyond {MAX_TRANSLATION} m")
    # A rotation that is not orthonormal, or a reflection, would corrupt IK and FK comparisons downstream.
    (a, b, c), (d, e, f), (g, h, i) = (row[:3] for row in rows[:3])
    gram = (  # R Rᵀ − I, the upper triangle (it is symmetric)
        a * a + b * b + c * c - 1.0,
        d * d + e * e + f * f - 1.0,
        g * g + h * h + i * i - 1.0,
        a * d + b * e + c * f,
        a * g + b * h + c * i,
        d * g + e * h + f * i,
    )
    if max(map(abs, gram)) > ROTATION_TOLERANCE:
        raise WireError("range", f"{field}.Rotation is not orthonormal (tolerance {ROTATION_TOLERANCE})")
    if a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) < 0.0:
        raise WireError("range", f"{field}.Rotation has determinant -1: a reflection, not a rotation")
    return pose


def parse_cartesian_get(payload) -> CartesianPose:
    payload = _require_dict(payload, "prmPositionCartesianGet")
    if "Position" not in payload:
        raise WireError("missing_field", "prmPositionCartesianGet needs Position")
    pose = _parse_frame(payload["Position"], "Position")
    timestamp, valid = _generic(payload, "prmPositionCartesianGet")
    frames = []
    for field in ("MovingFrame", "ReferenceFrame"):
        value = payload.get(field, "")
        if not isinstance(value, str):
            raise WireError("type", f"prmPositionCartesianGet.{field} must be a string")
        frames.append(value)
    return CartesianPose(pose=pose, timestamp=timestamp, valid=valid, moving_frame=frames[0], reference_frame=frames[1])


def parse_operating_state(payload) -> OperatingState:
    payload = _require_dict(payload, "prmOperatingState")
    for field in ("State", "IsHomed", "IsBusy"):
        if field not in payload:
            raise WireError("missing_field", f"prmOperatingState needs {field}")
    state = payload["State"]
    if state not in OPERATING_STATES:
        raise WireError("range", f"prmOperatingState.State must be one of {OPERATING_STATES}, got {state!r}")
    sub_state = payload.get("SubState", "")
    if not isinstance(sub_state, str):
        raise WireError("type", "prmOperatingState.SubState must be a string")
    timestamp, _ = _generic(payload, "prmOperatingState")
    valid = _bool(payload.get("Valid", True), "prmOperatingState.Valid")
    return OperatingState(
        state=state,
        is_homed=_bool(payload["IsHomed"], "IsHomed"),
        is_busy=_bool(payload["IsBusy"], "IsBusy"),
        timestamp=timestamp,
        valid=valid,
        sub_state=sub_state,
    )


def parse_joint_set(payload, length: int) -> np.ndarray:
    """prmPositionJointSet goal of exactly ``length`` joints."""
    payload = _require_dict(payload, "prmPositionJointSet")
    if "Goal" not in payload:
        raise WireError("missing_field", "prmPositionJointSet needs Goal")
    if "Velocity" in payload:
        _optional_vector(payload["Velocity"], "Velocity", length)
    _generic(payload, "prmPositionJointSet")
    return _vector(payload["Goal"], "Goal", length)


def parse_cartesian_set(payload) -> np.ndarray:
    payload = _require_dict(payload, "prmPositionCartesianSet")
    if "Goal" not in payload:
        raise WireError("missing_field", "prmPositionCartesianSet needs Goal")
    for field in ("Velocity", "VelocityAngular"):
        if field in payload:
            _optional_vector(payload[field], field, 3)
    _generic(payload, "prmPositionCartesianSet")
    return _parse_frame(payload["Goal"], "Goal")


def parse_void(payload) -> None:
    """Void commands carry an empty string (``{"hold": ""}``)."""
    if payload != "":
        raise WireError("type", f'void command payload must be "", got {payload!r}')


def parse_state_command(payload) -> str:
    """`state_command` as mtsStdString; assumed (unverified) serialised as a bare JSON string (cisst proxy of
    std::string), so ``{"state_command": "enable"}``."""
    if not isinstance(payload, str):
        raise WireError("type", f"state_command payload must be a string, got {type(payload).__name__}")
    if payload not in STATE_COMMANDS:
        raise WireError("range", f"state_command must be one of {STATE_COMMANDS}, got {payload!r}")
    return payload


#: Parser per cisst type name, for read commands and events (client side).
READ_PARSERS = {
    "prmStateJoint": parse_joint_state,
    "prmPositionCartesianGet": parse_cartesian_get,
    "prmOperatingState": parse_operating_state,
}
