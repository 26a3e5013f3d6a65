"""Joint-command safety filter: every PSM/ECM joint command passes it, in simulation and on hardware.

`SafetyFilter` is a Drake LeafSystem with a zero-order-hold output: a periodic unrestricted update at
the control period decides the next safe command from the last safe one; `position_safe` is a state
output port, so reading it between ticks runs no Python and has no direct feedthrough (no algebraic
loop through a station whose measurement follows its command). The tick comes `tick_offset` after
each period start, so that a chain of state-output controllers (IK -> filter -> station sample) runs
in order within one period instead of each reading its upstream's previous output.

Rules, in order, each counted per kind and logged as (time, kind, detail):

* no valid measurement yet -> output the measurement itself (the arm stays where it is);
* `fault` (arm_fault input > 0.5) -> hold; when the fault clears the output is re-synchronised to
  the measurement (`resync_after_fault`), because a faulted arm may have moved with its PID off;
* `invalid_measurement` (NaN/Inf joints or time) and `stale_measurement`
  (context time - measurement_time > timeout) -> hold;
* `invalid_command` (NaN/Inf, or command of the wrong size) -> hold;
* `joint_limit` -> clip to the DH limits (models/dvrk_kinematics.yaml);
* `insertion_floor` -> PSM 45 mm SafeDistanceFromRCM (q3 >= 0.0606 m) / ECM q3 >= 0.040, raised as
  dVRK does: when the last safe insertion is already shallower, only "never shallower than now";
* `workspace` (`workspace_mode='project'`) -> a goal whose control point (FK, RCM frame) is outside
  the box is replaced by the IK solution for the nearest point of the box (hold if none);
* `joint_step` -> per-joint step relative to the last safe output clipped to velocity * period;
* `cartesian_step` -> joint step scaled down until the control point moves at most
  cartesian_speed_max * period;
* `workspace` -> the resulting step would put the control point outside the box (further than the
  last safe output already is): hold at the boundary.

"Hold" keeps the last safe output. The state (safe output, flags, counts, log) lives in the Context,
so it is right for cloned contexts, SetDefaultContext and Simulator re-initialisation.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafContext

from dvrk_drake import kinematics as kin
from dvrk_drake import smallvec
from dvrk_drake.leaf_system import NoWitnessLeafSystem
from dvrk_drake.timing import ControlTiming

INTERVENTION_KINDS = (
    "no_valid_measurement",
    "fault",
    "resync_after_fault",
    "invalid_measurement",
    "stale_measurement",
    "invalid_command",
    "joint_limit",
    "insertion_floor",
    "workspace",
    "joint_step",
    "cartesian_step",
)

# Client-side tip speed cap, well inside the dVRK's move_jp limits (docs/sources.md).
DEFAULT_CARTESIAN_SPEED_MAX = 0.1
# Box on the control point in the RCM frame (m): below the RCM plane, within the in-limit reach.
DEFAULT_WORKSPACE_LOW = (-0.2, -0.2, -0.26)
DEFAULT_WORKSPACE_HIGH = (0.2, 0.2, 0.0)
# The one staleness limit (dvrk_drake.timing explains the value).
DEFAULT_MEASUREMENT_TIMEOUT = ControlTiming.measurement_timeout
# Event times are sums of float periods: an age this much over the timeout is rounding, not staleness.
TIME_ROUNDING_TOLERANCE = 1e-9
_SUCCEEDED = EventStatus.Succeeded()  # returned by value: one instance serves every tick


@dataclass(frozen=True)
class SafetyConfig:
    """Safety filter settings; every default is here.

    joint_velocity_max: per-joint cap (rad/s, m/s for insertion); None uses dVRK's move_jp limits
    from models/dvrk_kinematics.yaml. cartesian_speed_max (m/s) caps the control-point translation
    per step; None disables it. workspace_low/high (m, RCM frame) bound the control point; None
    disables the box. insertion_min (m) is the insertion floor (None: the dVRK's RCM rule, PSM 0.0606 m,
    ECM 0.040 m; never shallower than it). tick_offset (s, in [0, control_period)) delays the periodic tick within the
    period: a filter fed by another state-output controller ticking at 0 (the PSM IK) must tick after
    it, or it reads that controller's previous command (one period of delay).
    """

    arm: str = "psm"
    control_period: float = 0.01
    tick_offset: float = 0.0
    measurement_timeout: float = DEFAULT_MEASUREMENT_TIMEOUT
    joint_velocity_max: tuple | None = None
    cartesian_speed_max: float | None = DEFAULT_CARTESIAN_SPEED_MAX
    workspace_low: tuple | None = DEFAULT_WORKSPACE_LOW
    workspace_high: tuple | None = DEFAULT_WORKSPACE_HIGH
    workspace_mode: str = "hold"
    insertion_floor: bool = True
    insertion_min: float | None = None
    resync_after_fault: bool = True
    log_capacity: int = 10_000

    def __post_init__(self):
        if self.arm not in ("psm", "ecm"):
            raise ValueError(f"SafetyConfig.arm must be 'psm' or 'ecm', got {self.arm!r}")
        for name in ("control_period", "measurement_timeout"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"SafetyConfig.{name} must be a positive number of seconds, got {value}")
        if not (np.isfinite(self.tick_offset) and 0.0 <= self.tick_offset < self.control_period):
            raise ValueError(
                f"SafetyConfig.tick_offset must be in [0, control_period = {self.control_period}) s, "
                f"got {self.tick_offset}"
            )
        n = len(_model(self.arm).joint_names)
        if self.joint_velocity_max is not None:
            v = np.asarray(self.joint_velocity_max, dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ValueError(
                    f"SafetyConfig.joint_velocity_max must be {n} positive numbers for the "
                    f"{self.arm.upper()}, got {self.joint_velocity_max}"
                )
        if self.cartesian_speed_max is not None and not (
            np.isfinite(self.cartesian_speed_max) and self.cartesian_speed_max > 0
        ):
            raise ValueError(
                f"SafetyConfig.cartesian_speed_max must be positive (m/s) or None, got {self.cartesian_speed_max}"
            )
        if (self.workspace_low is None) != (self.workspace_high is None):
            raise ValueError("SafetyConfig.workspace_low and workspace_high must both be set or both None")
        if self.workspace_low is not None:
            low, high = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
            if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
                raise ValueError(
                    f"SafetyConfig.workspace_low/high must be 3-vectors with low < high, "
                    f"got {self.workspace_low} / {self.workspace_high}"
                )
        rule = kin.PSM_INSERTION_MIN if self.arm == "psm" else kin.ECM_INSERTION_MIN
        if self.insertion_min is not None and not (
            np.isfinite(self.insertion_min) and rule <= self.insertion_min <= _model(self.arm).upper[2]
        ):
            raise ValueError(
                f"SafetyConfig.insertion_min must be None or in [{rule}, {_model(self.arm).upper[2]}] m (the "
                f"{self.arm.upper()}'s RCM rule to its insertion limit), got {self.insertion_min}"
            )
        if self.workspace_mode not in ("hold", "project"):
            raise ValueError(f"SafetyConfig.workspace_mode must be 'hold' or 'project', got {self.workspace_mode!r}")
        if not (isinstance(self.log_capacity, int) and self.log_capacity >= 1):
            raise ValueError(f"SafetyConfig.log_capacity must be a positive int, got {self.log_capacity}")

    @property
    def dof(self) -> int:
        return len(_model(self.arm).joint_names)

    def joint_step_max(self) -> np.ndarray:
        """Per-joint step cap per control period.

        dVRK's move_jp limits for the last four PSM joints are actuator-space (1080 deg/s); using
        them as joint-space caps is unverified (the 400006 coupling gains are within 0.6-1.6).
        """
        model = _model(self.arm)
        velocity = model.velocity_max if self.joint_velocity_max is None else np.asarray(self.joint_velocity_max, float)
        return velocity * self.control_period


def _model(arm: str) -> kin.ArmKinematics:
    return kin.PSM_MODEL if arm == "psm" else kin.ECM_MODEL


class Intervention(NamedTuple):
    time: float
    kind: str
    detail: str


class InterventionLog:
    """Immutable log of the most recent interventions (newest last).

    It lives in the filter's abstract state. Drake copies abstract state with deepcopy; the log is
    immutable, so the copy can share it, which keeps a per-tick copy O(1).
    """

    __slots__ = ("_entries",)

    def __init__(self, entries: tuple = ()):
        self._entries = tuple(entries)

    def appended(self, new_entries, capacity: int) -> "InterventionLog":
        entries = self._entries + tuple(new_entries)
        return InterventionLog(entries[-capacity:])

    @property
    def entries(self) -> tuple:
        return self._entries

    def __len__(self):
        return len(self._entries)

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self


class SafetyFilter(NoWitnessLeafSystem):
    """Joint-command safety filter (see module docstring for the rules).

    Inputs: `position_command` (n), `position_measured` (n), `measurement_time` (1), and the
    optional `arm_fault` (1; unconnected reads as 0, no fault). Output: `position_safe` (n).
    n = 6 for arm='psm', 4 for arm='ecm'.
    """

    def __init__(self, config: SafetyConfig = SafetyConfig()):
        super().__init__()
        if not isinstance(config, SafetyConfig):
            raise ValueError(f"config must be a SafetyConfig, got {type(config).__name__}")
        self._config = config
        self._model = _model(config.arm)
        n = config.dof
        self._n = n
        # The per-tick rules read these as Python floats.
        self._lower, self._upper = self._model.lower.tolist(), self._model.upper.tolist()
        self._step_max = config.joint_step_max().tolist()
        self._step_min = (-config.joint_step_max()).tolist()
        self._cartesian_step_max = (
            None if config.cartesian_speed_max is None else config.cartesian_speed_max * config.control_period
        )
        self._forward = kin.psm_forward if config.arm == "psm" else kin.ecm_forward
        self._insertion_min = (
            (kin.PSM_INSERTION_MIN if config.arm == "psm" else kin.ECM_INSERTION_MIN)
            if config.insertion_min is None
            else float(config.insertion_min)
        )
        self._box = (
            None
            if config.workspace_low is None
            else (np.asarray(config.workspace_low, float), np.asarray(config.workspace_high, float))
        )
        self._box_bounds = None if self._box is None else tuple(tuple(bound.tolist()) for bound in self._box)

        self.command_port = self.DeclareVectorInputPort("position_command", n)
        self.measured_port = self.DeclareVectorInputPort("position_measured", n)
        self.measurement_time_port = self.DeclareVectorInputPort("measurement_time", 1)
        self.fault_port = self.DeclareVectorInputPort("arm_fault", 1)
        # NaN until the first measurement arrives: never an arbitrary default position.
        self._safe_index = self.DeclareDiscreteState(BasicVector(np.full(n, np.nan)))
        self._flags_index = self.DeclareDiscreteState(2)  # [initialised, fault active]
        self._counts_index = self.DeclareDiscreteState(len(INTERVENTION_KINDS))
        self._log_index = self.DeclareAbstractState(AbstractValue.Make(InterventionLog()))
        self.safe_port = self.DeclareStateOutputPort("position_safe", self._safe_index)
        # Plain ints from here on: pybind converts an index object through __index__ on every call.
        self._safe_index, self._flags_index, self._counts_index, self._log_index = map(
            int, (self._safe_index, self._flags_index, self._counts_index, self._log_index)
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._on_initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.control_period, config.tick_offset, self._on_tick)
        # Control-point positions of the last few joint vectors: a tick's candidate is the next tick's
        # last safe output, so each tick computes one forward kinematics instead of two.
        self._control_point_memo = {}

    @property
    def config(self) -> SafetyConfig:
        return self._config

    # ------------------------------------------------------------------------------------------
    # inspection

    def _my_context(self, context):
        own = context if isinstance(context, LeafContext) else self.GetMyContextFromRoot(context)
        self.ValidateContext(own)  # a context of another system raises here
        return own

    def intervention_counts(self, context) -> dict:
        """{kind: count} since the context's state was last reset (root or own context)."""
        counts = self._my_context(context).get_discrete_state(self._counts_index).get_value()
        return {kind: int(round(c)) for kind, c in zip(INTERVENTION_KINDS, counts)}

    def intervention_log(self, context) -> list:
        """The most recent (log_capacity) interventions as Intervention(time, kind, detail), oldest first."""
        return list(self._my_context(context).get_abstract_state(self._log_index).get_value().entries)

    def is_initialized(self, context) -> bool:
        return bool(self._my_context(context).get_discrete_state(self._flags_index).get_value()[0] > 0.5)

    def set_initial_output(self, context, q) -> None:
        """Start the filter from a known position (e.g. after a reset that skips Initialize())."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self._n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be {self._n} finite joint values for the {self._config.arm.upper()}, got {q}")
        own = self._my_context(context)
        own.get_mutable_discrete_state(self._safe_index).SetFromVector(q)
        own.get_mutable_discrete_state(self._flags_index).SetFromVector([1.0, 0.0])

    # ------------------------------------------------------------------------------------------
    # events

    def _read(self, context):
        command = np.asarray(self.command_port.Eval(context), dtype=float)
        measured = np.asarray(self.measured_port.Eval(context), dtype=float)
        stamp = float(self.measurement_time_port.Eval(context)[0])
        fault = bool(self.fault_port.HasValue(context) and not (self.fault_port.Eval(context)[0] <= 0.5))
        return command, measured, stamp, fault  # a NaN fault flag counts as a fault

    def _measurement_problem(self, measured, stamp, now):
        if not (smallvec.all_finite(measured.tolist()) and math.isfinite(stamp)):
            return "invalid_measurement", f"measurement {measured} at t={stamp} is not finite"
        age = now - stamp
        if age > self._config.measurement_timeout + TIME_ROUNDING_TOLERANCE:
            return "stale_measurement", f"measurement age {age:.4g} s > {self._config.measurement_timeout:.4g} s"
        return None

    def _on_initialize(self, context, state):
        _, measured, stamp, _ = self._read(context)
        flags = np.zeros(2)
        if self._measurement_problem(measured, stamp, context.get_time()) is None:
            flags[0] = 1.0
        if np.all(np.isfinite(measured)):
            state.get_mutable_discrete_state(self._safe_index).SetFromVector(measured)
        state.get_mutable_discrete_state(self._flags_index).SetFromVector(flags)
        return EventStatus.Succeeded()

    def _on_tick(self, context, state):
        now = context.get_time()
        command, measured, stamp, fault = self._read(context)
        discrete = context.get_discrete_state()
        safe = np.array(discrete.value(self._safe_index))
        flags = discrete.value(self._flags_index).tolist()
        initialized, fault_active = (flag > 0.5 for flag in flags)
        events = []
        problem = self._measurement_problem(measured, stamp, now)

        if not initialized:
            if problem is None and not fault:
                safe = measured.copy()
                initialized = True
            else:
                # Before any valid measurement: output the measurement (the arm stays put).
                if smallvec.all_finite(measured.tolist()):
                    safe = measured.copy()
                events.append(("no_valid_measurement", "fault" if fault and problem is None else problem[1]))

        if initialized:
            if fault:
                events.append(("fault", "arm_fault input set: holding"))
                fault_active = True
            else:
                if fault_active and self._config.resync_after_fault:
                    if problem is None:
                        events.append(("resync_after_fault", f"output reset to the measurement {measured}"))
                        safe = measured.copy()
                        fault_active = False
                else:
                    fault_active = False
                if problem is not None:
                    events.append(problem)
                elif not fault_active:
                    safe = self._filter_command(command, safe, events)

        state.get_mutable_discrete_state(self._safe_index).SetFromVector(safe)
        flags_now = [float(initialized), float(fault_active)]
        if flags_now != flags:  # `state` starts as a copy of the context's: unchanged groups need no write
            state.get_mutable_discrete_state(self._flags_index).SetFromVector(flags_now)
        if events:
            counts = np.array(context.get_discrete_state(self._counts_index).get_value())
            for kind, _ in events:
                counts[INTERVENTION_KINDS.index(kind)] += 1
            state.get_mutable_discrete_state(self._counts_index).SetFromVector(counts)
            log = context.get_abstract_state(self._log_index).get_value()
            state.get_mutable_abstract_state(self._log_index).set_value(
                log.appended((Intervention(now, kind, detail) for kind, detail in events), self._config.log_capacity)
            )
        return _SUCCEEDED

    # ------------------------------------------------------------------------------------------
    # the command rules

    def _filter_command(self, command, last, events) -> np.ndarray:
        """Next safe output from the command and the last safe output; appends (kind, detail)."""
        commanded = command.tolist()
        if command.shape != (self._n,) or not smallvec.all_finite(commanded):
            events.append(("invalid_command", f"command {command} is not {self._n} finite values: holding"))
            return last
        previous = last.tolist()
        if commanded == previous and self._is_held_safely(last, previous):
            # A hold (the command is the last safe output): every rule below leaves it as it is.
            return np.array([value + 0.0 for value in previous])  # as last + a zero step gives it
        names = self._model.joint_names
        # The joint rules on Python floats (numpy's per-call overhead dwarfs 6-vector arithmetic), each the
        # same numbers as the numpy expression beside it.
        target = list(map(smallvec.clip_float, commanded, self._lower, self._upper))  # np.clip(command, ...)
        clipped = [i for i in range(self._n) if target[i] != commanded[i]]
        if clipped:
            events.append(
                ("joint_limit", "; ".join(f"{names[i]} {commanded[i]:.6g} -> {target[i]:.6g}" for i in clipped))
            )

        if self._config.insertion_floor:
            # dVRK's PSM rule (docs/sources.md): raise to the floor; if already shallower, never go shallower than now.
            floor = self._insertion_min if previous[2] >= self._insertion_min else min(previous[2], self._insertion_min)
            if target[2] < floor:
                events.append(("insertion_floor", f"insertion {target[2]:.6g} -> {floor:.6g} m"))
                target[2] = floor

        if self._box is not None and self._config.workspace_mode == "project":
            target = self._project_into_box(np.array(target), last, events).tolist()

        step = list(map(operator.sub, target, previous))  # target - last
        capped = list(map(smallvec.clip_float, step, self._step_min, self._step_max))  # np.clip(step, ...)
        over = [i for i in range(self._n) if abs(step[i]) > self._step_max[i]]
        if over:
            events.append(("joint_step", "; ".join(f"{names[i]} step {step[i]:.4g} -> {capped[i]:.4g}" for i in over)))
        candidate = np.array(list(map(operator.add, previous, capped)))  # last + capped

        p_last = self._control_point(last)
        p_candidate = self._control_point(candidate)
        if self._cartesian_step_max is not None:
            candidate, p_candidate = self._cap_cartesian_step(last, p_last, candidate, p_candidate, events)

        if self._box is not None:
            violation = self._box_violation(p_candidate)
            # Hold at the box boundary; a step that brings an outside arm closer is let through.
            if violation > 0.0 and violation >= self._box_violation(p_last):
                events.append(
                    ("workspace", f"control point {p_candidate} would leave the box by {violation:.4g} m: holding")
                )
                return last
        return candidate

    def _is_held_safely(self, last, previous) -> bool:
        """Whether the last safe output is within the joint limits and the workspace box, so that commanding
        it again passes every rule unchanged (the insertion floor never raises a held insertion)."""
        if not all(map(operator.le, self._lower, previous)) or not all(map(operator.le, previous, self._upper)):
            return False
        return self._box is None or self._box_violation(self._control_point(last)) == 0.0

    def _control_point(self, q) -> np.ndarray:
        """Control-point position (RCM frame) of joints q; a pure function of q, memoised (read-only)."""
        key = q.tobytes()
        p = self._control_point_memo.get(key)
        if p is None:
            # the PSM's on kinematics' float path (the same numbers), shared with the task's jaw tip
            p = np.array(kin.psm_control_point_position(q)) if self._n == 6 else self._forward(q)[:3, 3].copy()
            p.setflags(write=False)
            if len(self._control_point_memo) >= 8:
                self._control_point_memo.clear()
            self._control_point_memo[key] = p
        return p

    def _box_violation(self, p) -> float:
        """Distance (m) of a control-point position from the workspace box (0 inside)."""
        x, y, z = p.tolist()
        (x_low, y_low, z_low), (x_high, y_high, z_high) = self._box_bounds
        if x_low <= x <= x_high and y_low <= y <= y_high and z_low <= z <= z_high:
            return 0.0  # what the formula below gives inside, without its numpy calls
        low, high = self._box
        return smallvec.norm(np.maximum(low - p, 0.0) + np.maximum(p - high, 0.0))

    def _project_into_box(self, target, last, events) -> np.ndarray:
        """IK target for the goal's control point clamped into the box (orientation kept)."""
        X = self._forward(target)
        p = X[:3, 3].copy()
        if self._box_violation(p) == 0.0:
            return target
        low, high = self._box
        X[:3, 3] = np.clip(p, low, high)
        try:
            if self._config.arm == "psm":
                projected = kin.psm_inverse(X, q_current=last)
            else:
                projected = kin.ecm_inverse(X, q_current=last, realign=True)
        except ValueError as error:
            events.append(
                ("workspace", f"goal control point {p} outside the box, projection failed ({error}): holding")
            )
            return last
        events.append(("workspace", f"goal control point {p} outside the box: projected to {X[:3, 3]}"))
        return projected

    def _cap_cartesian_step(self, last, p_last, candidate, p_candidate, events):
        """Scale the joint step so the control point moves at most the Cartesian cap.

        Returns the (possibly scaled) candidate and its control-point position.
        """
        cap = self._cartesian_step_max
        distance = smallvec.norm(p_candidate - p_last)
        if distance <= cap:
            return candidate, p_candidate
        step = candidate - last
        # FK is nearly linear over one step: rescale by the ratio a few times (from above), then
        # fall back to bisection if that has not landed within the cap.
        scale, moved = 1.0, distance
        for _ in range(8):
            scale *= cap / moved * (1.0 - 1e-9)
            p_scaled = self._forward(last + scale * step)[:3, 3]
            moved = smallvec.norm(p_scaled - p_last)
            if moved <= cap:
                break
        else:
            low, high = 0.0, scale
            for _ in range(40):
                middle = 0.5 * (low + high)
                p_middle = self._forward(last + middle * step)[:3, 3]
                if smallvec.norm(p_middle - p_last) <= cap:
                    low = middle
                else:
                    high = middle
            scale = low
            p_scaled = self._forward(last + scale * step)[:3, 3]
        events.append(
            ("cartesian_step", f"control point step {distance:.4g} m > {cap:.4g} m: joint step scaled by {scale:.4g}")
        )
        return last + scale * step, p_scaled
