"""PSM Cartesian increments -> joint goals: damped least squares on Pinocchio's model of models/psm.urdf.

``PsmCartesianIK`` is a LeafSystem running at the control period (periodic discrete update; outputs
are state, so reading them runs no Python):

* input ``cartesian_increment`` (3, m): displacement of the tracked point (default the **jaw tip**)
  per control tick, expressed in ``IkConfig.increment_frame``: ``'world'`` (default; the RCM pose in
  world, ``X_W_rcm``, is given at construction) or ``'rcm'`` (the PSM RCM frame = DH frame 0);
* input ``psm_position_measured`` (6): read at initialisation (``Simulator.Initialize``), by ``reset``, and
  until it is first finite: the IK latches the first valid (finite) measured joints, their point position
  (the goal) and tool orientation (held from then on unless ``IkConfig``/``reset`` gives one). A hardware
  station measures NaN until its first datagram; until then the command is NaN (the safety filter
  downstream holds) and ``ik_status`` is 4;
* input ``yaw_increment`` (1, rad, optional): rotation of the held tool orientation about the world
  (or RCM) z axis per control tick, e.g. turning a downward-pointing jaw about its own axis;
* output ``psm_position_command`` (6), contract joint order; output ``ik_status`` (1), see below.

It ticks ``IkConfig.tick_offset`` after each period start (default 0, with the action); a safety
filter downstream must tick later in the period (``SafetyConfig.tick_offset``) to read the new command.

Each tick: goal += increment; solve from the previous command (DLS on the LOCAL_WORLD_ALIGNED
frame Jacobian, position + weighted orientation error, joints clipped to the DH limits and to the
45 mm RCM rule q3 >= 0.0606 m, as dVRK's PSM IK does). When the goal has a closed-form solution
(``kinematics.psm_inverse``, roll nearest the previous command) inside those limits, the DLS starts
from it and only confirms it on Pinocchio's model (one kinematics pass instead of ~4 iterations); when
the closed form's own check puts its pose within TRUSTED_REACH_ERROR of the goal, that pass is skipped:
the two models agree to ~1e-11 (the URDF's rounding), so it would accept the start unchanged.
When the goal cannot be met the command is the closest reachable solution found from the previous
command, never a jump: the joint change per tick is capped (scaled as a whole, so the direction is
kept), and the goal is pulled back to the point actually reached, so later increments start from where
the tool is. ``ik_status``: 0 reached, 1 not reached
(limit, RCM rule or out of reach), 2 step capped, 3 increment not finite (ignored, command held), 4 awaiting
the first valid measurement (command NaN).

The RCM holds by construction: the model is the serial DH chain (yaw and pitch axes through the RCM,
insertion along the shaft), so any joint vector keeps the shaft on the RCM.
"""

import math
import operator
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from pydrake.math import RigidTransform

from dvrk_drake import kinematics, smallvec
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.paths import model_path

STATUS_REACHED, STATUS_NOT_REACHED, STATUS_STEP_CAPPED, STATUS_BAD_INPUT, STATUS_AWAITING_MEASUREMENT = 0, 1, 2, 3, 4
POINT_FRAMES = {"jaw_tip": "psm_jaw_tip_link", "control_point": "psm_tool_tip_link"}
# A closed-form solution whose pose entries are this close to the goal's passes Pinocchio's check at its
# first pass (converged_tolerance 1e-10 against a model difference below 1e-11), so that pass is skipped.
TRUSTED_REACH_ERROR = 1e-12


@dataclass
class IkConfig:
    control_period: float = 0.1  # s, match TaskSpec.control_period
    tick_offset: float = 0.0  # s in [0, control_period): when within each period the IK ticks
    increment_frame: str = "world"  # 'world' | 'rcm'
    point: str = "jaw_tip"  # 'jaw_tip' | 'control_point' (dVRK measured_cp)
    damping: float = 1e-6  # DLS lambda^2 (m^2)
    orientation_weight: float = 0.05  # m per rad in the error and Jacobian
    max_iterations: int = 30
    converged_tolerance: float = 1e-10  # m (and rad x weight): stop iterating
    reach_tolerance: float = 1e-6  # m / rad: a larger final error reports STATUS_NOT_REACHED
    # Cap on the joint change per tick (rad, rad, m, rad, rad, rad) [sugg, well below dVRK PID tolerances].
    max_joint_step: list[float] = field(default_factory=lambda: [0.2, 0.2, 0.02, 0.6, 0.6, 0.6])
    apply_rcm_rule: bool = True  # q3 >= kinematics.PSM_INSERTION_MIN (45 mm SafeDistanceFromRCM)

    def validate(self) -> None:
        if self.increment_frame not in ("world", "rcm"):
            raise ValueError(f"IkConfig.increment_frame: expected 'world' or 'rcm', got {self.increment_frame!r}")
        if self.point not in POINT_FRAMES:
            raise ValueError(f"IkConfig.point: expected one of {sorted(POINT_FRAMES)}, got {self.point!r}")
        for name in ("control_period", "damping", "orientation_weight", "converged_tolerance", "reach_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IkConfig.{name}: expected a positive number, got {getattr(self, name)!r}")
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise ValueError(f"IkConfig.max_iterations: expected an integer >= 1, got {self.max_iterations!r}")
        if not (np.isfinite(self.tick_offset) and 0.0 <= self.tick_offset < self.control_period):
            raise ValueError(
                f"IkConfig.tick_offset: expected a value in [0, control_period = {self.control_period}) s, "
                f"got {self.tick_offset!r}"
            )
        step = np.asarray(self.max_joint_step, float)
        if step.shape != (6,) or np.any(step <= 0):
            raise ValueError(f"IkConfig.max_joint_step: expected 6 positive values, got {self.max_joint_step!r}")


def _consecutive_as_slice(indices: np.ndarray):
    """`indices` as the equivalent slice when they are consecutive and increasing, else unchanged."""
    start = int(indices[0])
    if np.array_equal(indices, np.arange(start, start + len(indices))):
        return slice(start, start + len(indices))
    return indices


class PsmPinocchioModel:
    """Pinocchio model of models/psm.urdf (mimic joints reduced), addressed by the contract joint names."""

    def __init__(self, urdf_path=None, point: str = "jaw_tip"):
        if point not in POINT_FRAMES:
            raise ValueError(f"point: expected one of {sorted(POINT_FRAMES)}, got {point!r}")
        path = str(urdf_path or model_path("psm.urdf"))
        self.model = pin.buildModelFromUrdf(path, mimic=True)
        self.data = self.model.createData()
        names = tuple(kinematics.PSM_JOINTS) + ("jaw",)
        for name in names:
            if not self.model.existJointName(name):
                raise ValueError(f"{path}: Pinocchio model has no joint '{name}'")
        self.q_index = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in names[:6]])
        self.v_index = np.array([self.model.joints[self.model.getJointId(n)].idx_v for n in names[:6]])
        self.jaw_index = self.model.joints[self.model.getJointId("jaw")].idx_q
        self.frame_id = self.model.getFrameId(POINT_FRAMES[point])
        self.control_point_id = self.model.getFrameId(POINT_FRAMES["control_point"])
        self._q = pin.neutral(self.model)
        # The joints' entries as slices where they are consecutive (they are in models/psm.urdf): a slice
        # reads and writes the same entries without numpy's fancy-indexing cost.
        self._q_entries = _consecutive_as_slice(self.q_index)
        self._v_entries = _consecutive_as_slice(self.v_index)
        self._frame_placements = self.data.oMf  # a view: computeFrameJacobian updates it in place

    def _full(self, q6, jaw=0.0) -> np.ndarray:
        self._q[self._q_entries] = q6
        self._q[self.jaw_index] = jaw
        return self._q

    def _joint_columns(self, J) -> np.ndarray:
        """The contract joints' columns of a full Jacobian as J[:, v_index] gives them: a Fortran-ordered copy
        (the layout decides which BLAS path the DLS products take, and so their last bits)."""
        return np.asfortranarray(J[:, self._v_entries])

    def pose(self, q6, frame_id=None) -> pin.SE3:
        """Pose of the tracked frame (or `frame_id`) in the RCM frame."""
        pin.forwardKinematics(self.model, self.data, self._full(q6))
        return pin.updateFramePlacement(self.model, self.data, self.frame_id if frame_id is None else frame_id)

    def control_point(self, q6) -> np.ndarray:
        return self.pose(q6, self.control_point_id).homogeneous

    def pose_and_jacobian(self, q6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, rotation, 6x6 Jacobian) of the tracked frame from one kinematics pass."""
        J = pin.computeFrameJacobian(
            self.model, self.data, self._full(q6), self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        X = self._frame_placements[self.frame_id]  # updated by computeFrameJacobian
        return X.translation.copy(), X.rotation.copy(), self._joint_columns(J)

    def jacobian(self, q6) -> np.ndarray:
        """6x6 [linear; angular] Jacobian of the tracked frame, RCM-aligned, contract joint columns."""
        J = pin.computeFrameJacobian(
            self.model, self.data, self._full(q6), self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return self._joint_columns(J)


class PsmCartesianIK(NoWitnessLeafSystem):
    """See the module docstring."""

    def __init__(
        self, config: IkConfig | None = None, X_W_rcm: RigidTransform | None = None, orientation=None, urdf_path=None
    ):
        super().__init__()
        self.config = config or IkConfig()
        self.config.validate()
        if self.config.increment_frame == "world" and X_W_rcm is None:
            raise ValueError("X_W_rcm: required when IkConfig.increment_frame is 'world' (use station.X_W_psm_rcm)")
        self._R_rcm_W = X_W_rcm.rotation().matrix().T if X_W_rcm is not None else np.eye(3)
        self._X_W_rcm = X_W_rcm if X_W_rcm is not None else RigidTransform()
        self.pin_model = PsmPinocchioModel(urdf_path, self.config.point)
        self._fixed_R = None if orientation is None else self._orientation_in_rcm(orientation)
        lower, upper = kinematics.PSM_LIMITS
        self._lower, self._upper = np.array(lower, float), np.array(upper, float)
        self._upper_list = self._upper.tolist()
        if self.config.apply_rcm_rule:
            self._lower[2] = max(self._lower[2], kinematics.PSM_INSERTION_MIN)
        self._max_step = np.asarray(self.config.max_joint_step, float)
        self._max_step_list = self._max_step.tolist()
        self._damping_eye = np.eye(6) * self.config.damping  # the DLS term lambda^2 I
        self.increment_input = self.DeclareVectorInputPort("cartesian_increment", 3)
        self.measured_input = self.DeclareVectorInputPort("psm_position_measured", 6)
        self.yaw_input = self.DeclareVectorInputPort("yaw_increment", 1)
        # z of the increment frame in the RCM frame: the yaw increment's axis.
        self._yaw_axis = self._R_rcm_W[:, 2] if self.config.increment_frame == "world" else np.array([0.0, 0.0, 1.0])
        home = np.asarray(kinematics.PSM_HOME, float)
        X = self.pin_model.pose(home)
        self._command = self.DeclareDiscreteState(home)
        self._goal_p = self.DeclareDiscreteState(X.translation)
        self._goal_R = self.DeclareDiscreteState(X.rotation.reshape(-1))
        self._status = self.DeclareDiscreteState(1)
        self.DeclareStateOutputPort("psm_position_command", self._command)
        self.DeclareStateOutputPort("ik_status", self._status)
        # Plain ints from here on: pybind converts an index object through __index__ on every call.
        self._command, self._goal_p, self._goal_R, self._status = map(
            int, (self._command, self._goal_p, self._goal_R, self._status)
        )
        self.DeclareInitializationDiscreteUpdateEvent(self._latch_measured)
        self.DeclarePeriodicDiscreteUpdateEvent(self.config.control_period, self.config.tick_offset, self._tick)

    # ------------------------------------------------------------------------------------------

    def _orientation_in_rcm(self, R) -> np.ndarray:
        R = R.rotation().matrix() if isinstance(R, RigidTransform) else np.asarray(R, float)
        if R.shape != (3, 3) or np.abs(R.T @ R - np.eye(3)).max() > 1e-6:
            raise ValueError(
                f"orientation: expected a 3x3 rotation (in world when increment_frame is 'world'), got {R!r}"
            )
        return self._R_rcm_W @ R if self.config.increment_frame == "world" else R

    def _latch(self, discrete_state, q, orientation=None) -> None:
        q = np.clip(np.asarray(q, float), kinematics.PSM_LIMITS[0], kinematics.PSM_LIMITS[1])
        X = self.pin_model.pose(q)
        R = orientation if orientation is not None else (self._fixed_R if self._fixed_R is not None else X.rotation)
        discrete_state.get_mutable_vector(self._command).SetFromVector(q)
        discrete_state.get_mutable_vector(self._goal_p).SetFromVector(X.translation)
        discrete_state.get_mutable_vector(self._goal_R).SetFromVector(np.asarray(R).reshape(-1))
        discrete_state.get_mutable_vector(self._status).SetFromVector([STATUS_REACHED])

    def _latch_measured(self, context, discrete_state):
        if not self.measured_input.HasValue(context):
            self._latch(discrete_state, context.get_discrete_state(self._command).get_value())
            return
        measured = self.measured_input.Eval(context)
        if smallvec.all_finite(measured.tolist()):
            self._latch(discrete_state, measured)
        else:  # nothing measured yet: no goal to hold, so no command until the first valid measurement
            discrete_state.get_mutable_vector(self._command).SetFromVector(np.full(6, np.nan))
            discrete_state.get_mutable_vector(self._status).SetFromVector([STATUS_AWAITING_MEASUREMENT])

    def _own(self, context):
        """This system's context from its own context or from a root context containing it."""
        try:
            self.ValidateContext(context)
        except (RuntimeError, ValueError, TypeError):
            return self.GetMyMutableContextFromRoot(context)
        return context

    def reset(self, context, q=None, orientation=None) -> None:
        """Latch joints `q` (default: the measured input) and hold `orientation` (a rotation in the
        increment frame; default: that of `q`). `context`: this system's or the root context."""
        context = self._own(context)
        if q is None:
            if not self.measured_input.HasValue(context):
                raise ValueError("q: required when psm_position_measured is not connected")
            q = self.measured_input.Eval(context)
        q = np.asarray(q, float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q: expected 6 finite PSM joints, got {q!r}")
        R = None if orientation is None else self._orientation_in_rcm(orientation)
        self._latch(context.get_mutable_discrete_state(), q, R)

    def goal_position(self, context) -> np.ndarray:
        """Current goal of the tracked point, in the increment frame."""
        context = self._own(context)
        p = context.get_discrete_state(self._goal_p).get_value()
        return self._X_W_rcm @ p if self.config.increment_frame == "world" else p.copy()

    # ------------------------------------------------------------------------------------------

    def closed_form(self, seed, p_goal, R_goal, lower=None):
        """Closed-form joints for the tracked frame at (p_goal, R_goal) (RCM frame), roll nearest
        `seed`; None when there is none within [lower (default the IK's), upper]."""
        return self.closed_form_with_error(seed, p_goal, R_goal, lower)[0]

    def closed_form_with_error(self, seed, p_goal, R_goal, lower=None):
        """(closed_form's joints or None, the largest deviation of their pose entries from the goal's on
        this package's kinematics; inf when unknown)."""
        lower = self._lower if lower is None else lower
        # The pose's 16 row-major numbers, as Python floats (cheaper than a 4x4 array at this size).
        R = np.asarray(R_goal, dtype=float).reshape(9).tolist()
        p = np.asarray(p_goal, dtype=float).reshape(3).tolist()
        if self.config.point == "jaw_tip":  # the control point: PSM_JAW_TIP_OFFSET back along the tool's z
            offset = kinematics.PSM_JAW_TIP_OFFSET
            p = [p[0] - offset * R[2], p[1] - offset * R[5], p[2] - offset * R[8]]
        rows = (*R[0:3], p[0], *R[3:6], p[1], *R[6:9], p[2], 0.0, 0.0, 0.0, 1.0)
        try:
            q, error = kinematics.psm_inverse_flat_with_error(rows, q_current=seed, apply_insertion_rule=False)
        except ValueError:  # unreachable, singular or outside the DH limits
            return None, math.inf
        outside = any(v < low or v > high for v, low, high in zip(q.tolist(), lower.tolist(), self._upper_list))
        return (None, math.inf) if outside else (q, error)

    def solve(self, seed, p_goal, R_goal, start=None):
        """DLS from `start` (default `seed`, the previous command: it sets the RCM-rule bound) towards
        (p_goal, R_goal) in the RCM frame. Returns (q, position error, angle error)."""
        cfg = self.config
        model = self.pin_model
        w = cfg.orientation_weight
        q = np.array(seed if start is None else start, float)
        lower = self._lower.copy()
        lower[2] = min(lower[2], seed[2])  # already shallower than the RCM rule: never pull out, never jump
        tolerance = cfg.converged_tolerance
        p, R, J = model.pose_and_jacobian(q)
        errors = None  # (position error, rotation error) at (p, R), once computed
        for _ in range(cfg.max_iterations):
            errors = position, rotation = p_goal - p, pin.log3(R_goal @ R.T)
            # The error [position; w * rotation] as floats: the convergence test on them is the
            # test |error|_max < tolerance, and the common first-pass exit needs no array.
            error = position.tolist() + [w * r for r in rotation.tolist()]
            if all(abs(e) < tolerance for e in error):
                break
            J[3:] *= w
            q_next = np.minimum(
                np.maximum(q + J.T @ np.linalg.solve(J @ J.T + self._damping_eye, np.array(error)), lower),
                self._upper,
            )
            stalled = np.abs(q_next - q).max() < tolerance  # pinned at a limit: no progress
            q = q_next
            p, R, J = model.pose_and_jacobian(q)
            errors = None
            if stalled:
                break
        position, rotation = errors or (p_goal - p, pin.log3(R_goal @ R.T))
        return q, smallvec.norm(position), smallvec.norm(rotation)

    def _tick(self, context, discrete_state):
        state = context.get_discrete_state()
        previous_status = state.value(self._status)[0]
        if previous_status == STATUS_AWAITING_MEASUREMENT:
            self._latch_measured(context, discrete_state)
            return  # this period's increment was chosen before there was a measurement
        seed = state.value(self._command)
        p_goal = state.value(self._goal_p).copy()
        R_goal = state.value(self._goal_R).reshape(3, 3)
        increment = self.increment_input.Eval(context) if self.increment_input.HasValue(context) else np.zeros(3)
        yaw = float(self.yaw_input.Eval(context)[0]) if self.yaw_input.HasValue(context) else 0.0
        values = increment.tolist()
        if not (smallvec.all_finite(values) and math.isfinite(yaw)):
            discrete_state.get_mutable_vector(self._status).SetFromVector([STATUS_BAD_INPUT])
            return
        if not any(values) and yaw == 0.0:
            return  # nothing asked: keep command, goal and status
        if self.config.increment_frame == "world":
            increment = self._R_rcm_W @ increment
        p_goal += increment
        if yaw != 0.0:
            R_goal = pin.exp3(yaw * self._yaw_axis) @ R_goal
            discrete_state.get_mutable_vector(self._goal_R).SetFromVector(R_goal.reshape(-1))
        lower = self._lower.copy()
        lower[2] = min(lower[2], seed[2])
        start, start_error = self.closed_form_with_error(seed, p_goal, R_goal, lower)
        if start_error <= TRUSTED_REACH_ERROR:  # what solve() returns from it, but for errors below 1e-10
            q, position_error, angle_error = start, 0.0, 0.0
        else:
            q, position_error, angle_error = self.solve(seed, p_goal, R_goal, start)
        status = (
            STATUS_REACHED if max(position_error, angle_error) <= self.config.reach_tolerance else STATUS_NOT_REACHED
        )
        step = q - seed
        # max(|step| / max_step), as np.max gives it (finite values)
        ratio = max(map(operator.truediv, map(abs, step.tolist()), self._max_step_list))
        if ratio > 1.0:
            q = seed + step / ratio
            status = STATUS_STEP_CAPPED
        if status != STATUS_REACHED:
            reached = self.pin_model.pose(q)
            p_goal = reached.translation  # the goal follows what was reached
            if yaw != 0.0:  # and so does a turned orientation (never a goal the wrist cannot meet)
                discrete_state.get_mutable_vector(self._goal_R).SetFromVector(reached.rotation.reshape(-1))
        discrete_state.set_value(self._command, q)
        discrete_state.set_value(self._goal_p, p_goal)
        if status != previous_status:  # discrete_state starts as a copy of the context's
            discrete_state.set_value(self._status, [status])
