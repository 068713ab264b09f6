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
from typing import NamedTuple

import numpy as np
from numba import njit

from pneuarm.control.base import (
    Measurement,
    PlantInfo,
    Reference,
    compiled_step,
    register,
)
from pneuarm.control.estimators import (
    CompiledLaw,
    EstimatedStateParams,
    KalmanEstimate,
    LawController,
    ReferenceDerivatives,
    kalman_estimate,
    make_estimator,
    reference_jerk,
)
from pneuarm.dispatch import entry_point
from pneuarm.params import param
from pneuarm.pneumatics.cylinder import ActuatorConst, actuator_const, force_rate_terms
from pneuarm.signals import Y_CMD, Y_PA, Y_PB, Y_R, Y_RD, Y_RDD, Y_T


@dataclass(frozen=True)
class SMCParams(EstimatedStateParams):
    """Sliding-mode tunables (§4.2.5 defaults). Dominant parameter: lambda_per_s (§4.3.1)."""

    lambda_per_s: float = param(50.0, "1/s", "§4.2.5: lambda = 50 (error time constant 1/lambda)", 0.0, lo_open=True)
    k_sat_m2: float = param(3e-7, "m^2", "§4.2.5: K = 3e-7, the switching gain in equivalent-area units", 0.0)
    boundary_layer: float = param(10.0, "m/s^2", "§4.2.5: Phi = 10, boundary-layer width on s (units of e'')", 0.0, lo_open=True)
    mass_estimate_kg: float = param(3.0, "kg", "eqs. 55, 57: M, moving mass (App. B.2)", 0.0, lo_open=True)
    damping_estimate_ns_per_m: float = param(5.3, "N s/m", "eqs. 55, 57: B, viscous friction (§3.3.2 fit C_v)", 0.0)
    acceleration: str = param("pressure", "-", "source of x'': 'pressure' = eq. 55 from the pressure force, 'estimator' = the state estimator's acceleration", choices=("pressure", "estimator"))


# SMC's numbers and state as the compiled step reads them
P_MASS, P_DAMPING, P_LAMBDA, P_K_SAT, P_PHI, P_PRESSURE_ACC, P_DT = range(7)
Z_S, Z_SATURATED = range(2)  # the sliding variable s (eq. 54); steps beyond +-A_max


class SMCData(NamedTuple):
    """The compiled step's record: the Kalman filter, the reference's compiled program (its
    jerk), the cylinder (eqs. 33-34), the law's numbers and the state (the Python step's)."""

    kalman: KalmanEstimate
    spec: np.ndarray
    c: ActuatorConst
    par: np.ndarray
    state: np.ndarray


@compiled_step.register(SMCData)
@njit(cache=True)
def smc_compiled_step(data, y, row) -> int:
    """``SlidingMode.step`` in the compiled ticks (with the Kalman filter and the reference's
    analytic derivatives), in the same operations; the valve area goes through the valve
    inverse in the ticks (``voltage_for_area``)."""
    x_est, v, a_est, _, f_pneu, _ = kalman_estimate(data.kalman, y)
    p, z, c = data.par, data.state, data.c
    t, h = y[Y_T], p[P_DT]
    r, r_dot, r_ddot = y[Y_R], y[Y_RD], y[Y_RDD]
    r_jerk = reference_jerk(data.spec, t, h)
    m, b, lam = p[P_MASS], p[P_DAMPING], p[P_LAMBDA]
    acc = (f_pneu - b * v) / m if p[P_PRESSURE_ACC] != 0.0 else a_est  # eq. 55
    e, e_dot, e_ddot = x_est - r, v - r_dot, acc - r_ddot
    s = e_ddot + 2.0 * lam * e_dot + lam * lam * e  # eq. 54, n = 3
    z[Z_S] = s
    x = min(max(x_est, 0.0), c.stroke)
    p_a, p_b = max(y[Y_PA], 1.0), max(y[Y_PB], 1.0)
    _, drift = force_rate_terms(x, v, p_a, p_b, c, True)
    numerator = m * (r_jerk - 2.0 * lam * e_ddot - lam * lam * e_dot) + b * acc - drift  # eq. 57
    gain, _ = force_rate_terms(x, v, p_a, p_b, c, numerator >= 0.0)
    u_eq = numerator / gain if gain > 0.0 else math.copysign(c.a_max, numerator)
    u = u_eq - p[P_K_SAT] * min(max(s / p[P_PHI], -1.0), 1.0)  # eq. 56
    if abs(u) > c.a_max:
        z[Z_SATURATED] += 1.0
    y[Y_CMD] = min(max(u, -c.a_max), c.a_max)
    return 0


@register("smc")
class SlidingMode(LawController):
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
        self.state = np.zeros(2)  # [Z_S, Z_SATURATED]: the compiled step's too
        self._law = CompiledLaw(lambda kalman, spec, numbers: SMCData(kalman, spec, self.c, numbers, self.state),
                                lambda p: (p.mass_estimate_kg, p.damping_estimate_ns_per_m, p.lambda_per_s,
                                           p.k_sat_m2, p.boundary_layer,
                                           float(p.acceleration == "pressure"), plant.dt_s), 7)
        # force_rate_terms without numba's dispatch (its arguments: floats, the constants, a flag)
        self._rate_terms = entry_point(force_rate_terms, 0.0, 0.0, 1e5, 1e5, self.c, True)

    s = property(lambda self: float(self.state[Z_S]), doc="the sliding variable (eq. 54), m/s^2")
    saturated_steps = property(lambda self: int(self.state[Z_SATURATED]),
                               doc="controller steps whose area passed +-A_max")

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
        s = self.state[Z_S] = e_ddot + 2.0 * lam * e_dot + lam * lam * e  # eq. 54, n = 3
        x = min(max(est.x, 0.0), c.stroke)
        p_a, p_b = max(y.p_a_pa, 1.0), max(y.p_b_pa, 1.0)
        _, drift = self._rate_terms(x, est.v, p_a, p_b, c, True)
        # eq. 57: dF/dt needed for x''' = x_d''' - 2 lambda e'' - lambda^2 e'
        numerator = m * (r_jerk - 2.0 * lam * e_ddot - lam * lam * e_dot) + b * acc - drift
        gain, _ = self._rate_terms(x, est.v, p_a, p_b, c, bool(numerator >= 0.0))
        u_eq = numerator / gain if gain > 0.0 else math.copysign(c.a_max, numerator)
        u = u_eq - p.k_sat_m2 * min(max(s / p.boundary_layer, -1.0), 1.0)  # eq. 56
        if abs(u) > c.a_max:
            self.state[Z_SATURATED] += 1.0
        return min(max(u, -c.a_max), c.a_max)

    def run_metrics(self) -> dict[str, float]:
        return {"saturated_steps": self.saturated_steps}
