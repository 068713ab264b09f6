"""Input-output linearisation force loop (§4.2.2.1, eqs. 31-36).

The net pressure force obeys dF/dt = g(x, P, sign A_eq) A_eq + d(x, P, v) (eqs. 33-34, the
overlapped-valve assumption: one chamber charges from supply while the other vents). The loop
chooses A_eq so that dF/dt = w = dF_d/dt - beta0 (F - F_d) (eqs. 31-32, 35): the force error then
decays as exp(-beta0 t). Solving eq. 36, the denominator is positive whichever way the air flows,
so the sign of A_eq is that of the numerator w - d; the gain of that flow direction then gives
|A_eq|, and the valve inverse turns A_eq into a voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from pneuarm.control.base import Measurement, PlantInfo
from pneuarm.control.estimators import Butterworth
from pneuarm.control.force_loop import ForceLoop, register_force_loop
from pneuarm.dispatch import entry_point
from pneuarm.params import ParamSet, param
from pneuarm.pneumatics.cylinder import actuator_const, force_rate_terms, pneumatic_force
from pneuarm.pneumatics.valve import voltage_for_area


@dataclass(frozen=True)
class ForceIOLParams(ParamSet):
    """Tunables of the IOL force loop. Dominant parameter: beta0_per_s (eq. 31)."""

    _name: ClassVar[str] = "force_loop"
    beta0_per_s: float = param(150.0, "1/s", "assumed: eq. 31 force-error decay rate; 150 1/s (24 Hz corner) stays well inside the 45 Hz spool, so the spool lag barely alters the first-order decay", 0.0, 2000.0, lo_open=True)
    velocity_cutoff_hz: float = param(40.0, "Hz", "assumed: Butterworth (2nd order) on the 1 kHz position difference that feeds the volume-change term of eq. 36 (§4.2.6)", 1.0, 400.0)
    reference_rate_cutoff_hz: float = param(30.0, "Hz", "assumed: Butterworth on dF_d/dt of eq. 35; the force reference changes in steps at the position controller's rate", 1.0, 400.0)
    feedforward: bool = param(True, "-", "include dF_d/dt in w (eq. 35); false gives pure error feedback", choices=(False, True))
    area_limit_fraction: float = param(1.0, "-", "fraction of the valve's max |A_eq| the loop may command", 0.0, 1.0, lo_open=True)


class ForceIOL(ForceLoop):
    """A_eq from eq. 36 with first-order force-error dynamics beta0."""

    def __init__(self, params: ForceIOLParams | None = None) -> None:
        self.params = params or ForceIOLParams()

    def reset(self, plant: PlantInfo, dt_s: float) -> None:
        p = self.params
        self.c = actuator_const(plant.actuator)
        self.dt = dt_s
        rate = 1.0 / dt_s
        self.v_filter = Butterworth(2, p.velocity_cutoff_hz, rate)
        self.fd_filter = Butterworth(2, p.reference_rate_cutoff_hz, rate)
        self.a_lim = p.area_limit_fraction * self.c.a_max
        self.prev_x = math.nan
        self.prev_f_ref = math.nan
        self.area = 0.0
        self.w = 0.0
        # force_rate_terms without numba's dispatch (its arguments: floats, the constants, a flag)
        self._rate_terms = entry_point(force_rate_terms, 0.0, 0.0, 1e5, 1e5, self.c, True)

    def force_of(self, y: Measurement) -> float:
        """Net pressure force from the two pressure sensors (eq. 9 without friction)."""
        return pneumatic_force.py_func(y.p_a_pa, y.p_b_pa, self.c)  # (without numba's dispatch)

    def step(self, f_ref_n: float, y: Measurement) -> float:
        p, c = self.params, self.c
        v_raw = 0.0 if math.isnan(self.prev_x) else (y.x_m - self.prev_x) / self.dt
        self.prev_x = y.x_m
        v = self.v_filter(v_raw)
        fd_raw = 0.0 if math.isnan(self.prev_f_ref) else (f_ref_n - self.prev_f_ref) / self.dt
        self.prev_f_ref = f_ref_n
        fd_dot = self.fd_filter(fd_raw) if p.feedforward else 0.0
        f = self.force_of(y)
        self.w = fd_dot - p.beta0_per_s * (f - f_ref_n)  # eq. 35
        x = min(max(y.x_m, 0.0), c.stroke)
        p_a, p_b = max(y.p_a_pa, 1.0), max(y.p_b_pa, 1.0)
        # eq. 36: the drift does not depend on the flow direction; the numerator's sign picks it
        _, drift = self._rate_terms(x, v, p_a, p_b, c, True)
        numerator = self.w - drift
        gain, _ = self._rate_terms(x, v, p_a, p_b, c, bool(numerator >= 0.0))
        area = numerator / gain if gain > 0.0 else math.copysign(self.a_lim, numerator)
        self.area = min(max(area, -self.a_lim), self.a_lim)
        return voltage_for_area(self.area, c.u_off, c.u_min, c.u_max, c.a_max)


register_force_loop("iol", ForceIOL, ForceIOLParams)
