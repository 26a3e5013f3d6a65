"""What the simulated and the hardware station share: each PSM's tool pose as CRTK reports it
(`PsmMeasuredCp`, added to a station's builder by `add_psm_measured_cp`), the names of the arms' command and
measurement ports (`command_parts`) and the queries both answer from a context (`StationQueries`)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform

from dvrk_drake import kinematics
from dvrk_drake.leaf_system import NoWitnessLeafSystem


def command_parts(arms) -> tuple[tuple[str, int], ...]:
    """(port stem, size) of each commanded part of arm labels `arms`, in command order: ``<stem>_command`` in,
    ``<stem>_measured`` out (psm_position 6, psm_jaw 1, ecm_position 4, then psm2_position 6, psm2_jaw 1)."""
    parts = []
    for arm in arms:
        if arm == "ecm":
            parts.append(("ecm_position", len(kinematics.ECM_JOINTS)))
        else:
            parts += [(f"{arm}_position", len(kinematics.PSM_JOINTS)), (f"{arm}_jaw", 1)]
    return tuple(parts)


class PsmMeasuredCp(NoWitnessLeafSystem):
    """The PSM's tool pose as CRTK's ``measured_cp`` and ``local/measured_cp`` give it: the control point
    (`kinematics.psm_forward`, the tool tip without the jaw) at the measured joints, as a RigidTransform in the
    world (output ``psm_measured_cp``, through the RCM's world pose ``X_W_rcm``) and in the arm's base, its RCM
    frame (``psm_local_measured_cp``). Before the first measurement (NaN joints) both translations are NaN."""

    def __init__(self, X_W_rcm: RigidTransform):
        super().__init__()
        self._X_W_rcm = RigidTransform(X_W_rcm)
        self._measured = self.DeclareVectorInputPort("psm_position_measured", 6)
        model = AbstractValue.Make(RigidTransform())
        self.DeclareAbstractOutputPort("psm_measured_cp", lambda: model.Clone(), self._world)
        self.DeclareAbstractOutputPort("psm_local_measured_cp", lambda: model.Clone(), self._local)

    def _pose_rcm(self, context) -> RigidTransform:
        q = np.asarray(self._measured.Eval(context), dtype=float)
        if not np.all(np.isfinite(q)):
            return RigidTransform(np.full(3, np.nan))
        return RigidTransform(kinematics.psm_forward(q))

    def _local(self, context, output):
        output.set_value(self._pose_rcm(context))

    def _world(self, context, output):
        local = self._pose_rcm(context)
        if not np.all(np.isfinite(local.translation())):
            output.set_value(local)
        else:
            output.set_value(self._X_W_rcm @ local)


def add_psm_measured_cp(builder, X_W_rcm, measured_port, arm: str = "psm") -> PsmMeasuredCp:
    """A `PsmMeasuredCp` fed by ``measured_port``, its two poses exported as ``<arm>_measured_cp`` and
    ``<arm>_local_measured_cp`` (arm 'psm' or 'psm2')."""
    cp = builder.AddNamedSystem(f"{arm}_measured_cp", PsmMeasuredCp(X_W_rcm))
    builder.Connect(measured_port, cp.get_input_port())
    for name in ("measured_cp", "local_measured_cp"):
        builder.ExportOutput(cp.GetOutputPort(f"psm_{name}"), f"{arm}_{name}")
    return cp


class StationQueries:
    """What both stations answer from a context (the station's own, or a root context containing it)."""

    def _own_context(self, context):
        try:
            self.ValidateContext(context)
        except (RuntimeError, ValueError, TypeError):
            return self.GetMyContextFromRoot(context)
        return context

    def measured_joints(self, context) -> tuple[np.ndarray, float, np.ndarray]:
        """(psm 6, jaw, ecm 4) as measured now (NaN for an arm not measured yet, or not configured)."""
        own = self._own_context(context)
        psm = self.GetOutputPort("psm_position_measured").Eval(own)
        jaw = self.GetOutputPort("psm_jaw_measured").Eval(own)[0]
        ecm = self.GetOutputPort("ecm_position_measured").Eval(own)
        return np.array(psm), float(jaw), np.array(ecm)

    def X_W_psm_jaw_tip(self, context) -> RigidTransform:
        """World pose of the PSM jaw tip at the measured joints (analytic FK, no plant query)."""
        psm, _, _ = self.measured_joints(context)
        return self.X_W_psm_rcm @ RigidTransform(kinematics.psm_jaw_tip(psm))

    @property
    def has_psm2(self) -> bool:
        """Whether the station has a second PSM (the scenario's plant.psm2_mount places one)."""
        return self.scenario.has_psm2

    def psm2_measured_joints(self, context) -> tuple[np.ndarray, float]:
        """(psm2 6, psm2 jaw) as measured now (NaN before PSM2's first measurement); ValueError without a PSM2."""
        if not self.has_psm2:
            raise ValueError("psm2_measured_joints: this station has no PSM2 (the scenario's plant.psm2_mount is None)")
        own = self._own_context(context)
        q = self.GetOutputPort("psm2_position_measured").Eval(own)
        jaw = self.GetOutputPort("psm2_jaw_measured").Eval(own)[0]
        return np.array(q), float(jaw)

    def X_W_psm2_jaw_tip(self, context) -> RigidTransform:
        """World pose of PSM2's jaw tip at its measured joints (analytic FK, no plant query)."""
        q, _ = self.psm2_measured_joints(context)
        return self.X_W_psm2_rcm @ RigidTransform(kinematics.psm_jaw_tip(q))

    def X_W_ecm_tip(self, context) -> RigidTransform:
        """World pose of the ECM tool tip (camera mount) at the measured joints; with `camera_model`,
        ``camera_model.X_W_camera(station.X_W_ecm_tip(context))`` is the camera pose."""
        _, _, ecm = self.measured_joints(context)
        return self.X_W_ecm_rcm @ RigidTransform(kinematics.ecm_forward(ecm))

    def interventions_in(self, context) -> dict:
        """What the station refused or corrected, per arm (a simulated station refuses nothing: {})."""
        return {}

    def stop_reason(self, context) -> str:
        """Why the station stopped an arm ('' when none was stopped; a simulated one never stops)."""
        return ""

    def close(self) -> None:
        """Release what the station holds (sockets, camera); nothing in simulation."""
