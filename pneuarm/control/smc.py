"""Sliding-mode position control with a boundary layer (§4.2.5, eqs. 54-57).

The valve area reaches the position after three differentiations (n = 3), so the sliding
surface is s = e'' + 2 lambda e' + lambda^2 e with e = x - x_d (eq. 54); x'' comes from the
pressure force, x'' = (F_press - B x') / M (eq. 55). Setting s' = 0 and solving the chamber
dynamics for the signed equivalent area gives u_eq (eq. 57); its denominator is positive
whichever way air flows, so the numerator fixes the sign and selects the flow direction
(``force_rate_terms``: the gain and drift of eqs. 33-34 for the overlapped valve). The law is
u = u_eq - K_sat sat(s / Phi) (eq. 56), limited to the valve's +-A_max.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pneuarm.control.base import Controller, Measurement, PlantInfo, Reference, register
from pneuarm.control.estimators import (
    EstimatedStateParams,
    ReferenceDerivatives,
    make_estimator,
)
from pneuarm.dispatch import entry_point
from pneuarm.params import param
from pneuarm.pneumatics.cylinder import actuator_const, force_rate_terms


@dataclass(frozen=True)
class SMCParams(EstimatedStateParams):
    """Sliding-mode tunables (§4.2.5 defaults). Dominant parameter: lambda_per_s (§4.3.1)."""

    lambda_per_s: float = param(50.0, "1/s", "§4.2.5: lambda = 50 (error time constant 1/lambda)", 0.0, lo_open=True)
    k_sat_m2: float = param(3e-7, "m^2", "§4.2.5: K = 3e-7, the switching gain in equivalent-area units", 0.0)
    boundary_layer: float = param(10.0, "m/s^2", "§4.2.5: Phi = 10, boundary-layer width on s (units of e'')", 0.0, lo_open=True)
    mass_estimate_kg: float = param(3.0, "kg", "eqs. 55, 57: M, moving mass (App. B.2)", 0.0, lo_open=True)
    damping_estimate_ns_per_m: float = param(5.3, "N s/m", "eqs. 55, 57: B, viscous friction (§3.3.2 fit C_v)", 0.0)
    acceleration: str = param("pressure", "-", "source of x'': 'pressure' = eq. 55 from the pressure force, 'estimator' = the state estimator's acceleration", choices=("pressure", "estimator"))


@register("smc")
class SlidingMode(Controller):
    """SMC with boundary layer; outputs the signed equivalent orifice area A_eq (m^2)."""

    output = "area"
    Params = SMCParams
    dominant = "lambda_per_s"

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        p = self.params
        self.c = actuator_const(plant.actuator)
        self.estimator = make_estimator(p.estimator, plant, p.derivative_cutoff_hz)
        self.ref_derivs = ReferenceDerivatives(p.reference_derivatives, plant.dt_s,
                                               p.derivative_cutoff_hz)
        self.s = 0.0
        self.saturated_steps = 0
        # force_rate_terms without numba's dispatch (its arguments: floats, the constants, a flag)
        self._rate_terms = entry_point(force_rate_terms, 0.0, 0.0, 1e5, 1e5, self.c, True)

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        p, c = self.params, self.c
        est = self.estimator.update(y)
        r, r_dot, r_ddot, r_jerk = self.ref_derivs(t, ref)
        m, b, lam = p.mass_estimate_kg, p.damping_estimate_ns_per_m, p.lambda_per_s
        if p.acceleration == "pressure":
            acc = (est.f_pneu - b * est.v) / m  # eq. 55
        else:
            acc = est.a
        e, e_dot, e_ddot = est.x - r, est.v - r_dot, acc - r_ddot
        self.s = e_ddot + 2.0 * lam * e_dot + lam * lam * e  # eq. 54, n = 3
        x = min(max(est.x, 0.0), c.stroke)
        p_a, p_b = max(y.p_a_pa, 1.0), max(y.p_b_pa, 1.0)
        _, drift = self._rate_terms(x, est.v, p_a, p_b, c, True)
        # eq. 57: dF/dt needed for x''' = x_d''' - 2 lambda e'' - lambda^2 e'
        numerator = m * (r_jerk - 2.0 * lam * e_ddot - lam * lam * e_dot) + b * acc - drift
        gain, _ = self._rate_terms(x, est.v, p_a, p_b, c, bool(numerator >= 0.0))
        u_eq = numerator / gain if gain > 0.0 else math.copysign(c.a_max, numerator)
        u = u_eq - p.k_sat_m2 * min(max(self.s / p.boundary_layer, -1.0), 1.0)  # eq. 56
        if abs(u) > c.a_max:
            self.saturated_steps += 1
        return min(max(u, -c.a_max), c.a_max)

    def run_metrics(self) -> dict[str, float]:
        return {"saturated_steps": self.saturated_steps}
