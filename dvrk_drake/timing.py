"""Control timing of every diagram: one source for the station, the controllers and the tasks.

Within one control period P each stage ticks once, in order and never on a step boundary (env steps
end at sums of float periods, a hair before or after k * P, so a tick at k * P would fall in one step or
the next by rounding): the IK at ``ik_tick_offset`` reads the step's action, the safety filter at
``filter_tick_offset`` filters the IK's new command, the kinematic station samples at ``sample_offset`` x P
so the measurement at the end of the step shows the action's effect.

``measurement_timeout`` is the one staleness limit: the safety filter holds on older measurements, and
the hardware station stops streaming commands from them. A simulated station's measurements are never
older than one plant step; on hardware they arrive on the wall clock, and 0.05 s flagged a real-time fake
dVRK on a loaded 2-core machine (1 run in 2), so 0.1 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class ControlTiming:
    """Every default lives here; `validate` names the field, the value and what was expected."""

    control_period: float = 0.1  # s per control (environment) step
    ik_tick_offset: float = 0.001  # s after each step starts
    filter_tick_offset: float = 0.002  # s after each step starts, after the IK
    sample_offset: float = 0.5  # fraction of the period: the kinematic station's sample
    measurement_timeout: float = 0.1  # s: older measurements are stale (see the module docstring)

    def validate(self, where: str = "timing") -> "ControlTiming":
        for name in ("control_period", "ik_tick_offset", "filter_tick_offset", "sample_offset", "measurement_timeout"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{where}.{name}: expected a finite number, got {value!r}")
        if not 1e-3 <= self.control_period <= 10.0:
            raise ValueError(f"{where}.control_period: expected a period in [0.001, 10] s, got {self.control_period!r}")
        if not 0.0 < self.ik_tick_offset < self.filter_tick_offset < self.sample_offset * self.control_period:
            raise ValueError(
                f"{where}.ik_tick_offset / filter_tick_offset: expected 0 < ik < filter < "
                f"sample_offset x control_period = {self.sample_offset * self.control_period:g} s, got "
                f"{self.ik_tick_offset!r} / {self.filter_tick_offset!r}"
            )
        if not 0.0 < self.sample_offset < 1.0:
            raise ValueError(f"{where}.sample_offset: expected a fraction in (0, 1), got {self.sample_offset!r}")
        if not 1e-3 <= self.measurement_timeout <= 10.0:
            raise ValueError(
                f"{where}.measurement_timeout: expected a number in [0.001, 10] s, got {self.measurement_timeout!r}"
            )
        return self
