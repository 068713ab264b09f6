"""Force-based impedance control (§4.2.4, eqs. 47-51).

The target impedance Z_des = k + b s + m s^2 (eq. 47) acts about the virtual reference x_a (here
the position reference r). The compensated law (eq. 50)

    F_d = (M~ - m) x'' + (B~ - b) x' + m x_a'' + b x_a' + k (x_a - x) + F~_f

cancels the cart's own mass M~, viscous damping B~ and Coulomb friction F~_f so that the
environment feels F_e = m (x'' - x_a'') + b (x' - x_a') + k (x - x_a) (eq. 51). The simple form
(``form = "simple"``) is the PD-like F_d = k (x_a - x) + b (x_a' - x'). The force reference goes
to the inner force loop (PID or IOL).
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
)
from pneuarm.params import param
from pneuarm.signals import Y_CMD, Y_R, Y_RD, Y_RDD


@dataclass(frozen=True)
class ImpedanceParams(EstimatedStateParams):
    """Target impedance and compensation. Dominant parameter: stiffness_n_per_m (§4.3.1)."""

    stiffness_n_per_m: float = param(3000.0, "N/m", "assumed: target stiffness k of eq. 47; Fig. 32 spans about 500-10000 N/m", 0.0, lo_open=True)
    damping_ratio: float = param(1.0, "-", "assumed: target damping b = 2 zeta sqrt(k m); critically damped by default", 0.0)
    target_mass_kg: float = param(3.0, "kg", "assumed: target mass m = the cart's 3 kg (App. B.2), so eq. 50 needs no acceleration feedback", 0.0, lo_open=True)
    form: str = param("compensated", "-", "§4.2.4: 'compensated' = eq. 50 (mass, damping, friction terms), 'simple' = k (x_a - x) + b (x_a' - x')", choices=("compensated", "simple"))
    mass_estimate_kg: float = param(3.0, "kg", "eq. 50: M~, estimated moving mass (App. B.2)", 0.0, lo_open=True)
    damping_estimate_ns_per_m: float = param(5.3, "N s/m", "eq. 50: B~, estimated viscous friction (§3.3.2 fit C_v)", 0.0)
    friction_estimate_n: float = param(5.3, "N", "eq. 50: F~_f amplitude, estimated Coulomb friction (§3.3.2 fit F_C)", 0.0)
    friction_smoothing_m_per_s: float = param(0.01, "m/s", "assumed: F~_f = F_C tanh(v / this); smooth so noisy velocity estimates do not chatter", 0.0, lo_open=True)
    force_limit_n: float = param(250.0, "N", "assumed: output limit, near the cylinder's force at 6.5 bar", 0.0, lo_open=True)
    force_loop: str = param("pid", "-", "inner force loop (§4.2.2)", choices=("pid", "iol"))


# the law's numbers as the compiled step reads them
L_K, L_B, L_M, L_SIMPLE, L_M_EST, L_B_EST, L_F_C, L_V_SMOOTH, L_LIMIT = range(9)


class ImpedanceData(NamedTuple):
    """The compiled step's record: the Kalman filter (its arrays the Python filter's) and the
    law's numbers."""

    kalman: KalmanEstimate
    law: np.ndarray


@compiled_step.register(ImpedanceData)
@njit(cache=True)
def impedance_compiled_step(data, y, row) -> int:
    """``Impedance.step`` in the compiled ticks (with the Kalman filter and the reference's
    analytic derivatives: r, r', r'' in ``y``), in the same operations."""
    g = data.law
    x, v, a, _, _, _ = kalman_estimate(data.kalman, y)
    x_a, x_a_dot, x_a_ddot = y[Y_R], y[Y_RD], y[Y_RDD]
    k, b = g[L_K], g[L_B]
    if g[L_SIMPLE] != 0.0:
        f = k * (x_a - x) + b * (x_a_dot - v)
    else:  # eq. 50
        m = g[L_M]
        f_fric = g[L_F_C] * math.tanh(v / g[L_V_SMOOTH])
        f = ((g[L_M_EST] - m) * a + (g[L_B_EST] - b) * v
             + m * x_a_ddot + b * x_a_dot + k * (x_a - x) + f_fric)
    y[Y_CMD] = min(max(f, -g[L_LIMIT]), g[L_LIMIT])
    return 0


@register("impedance")
class Impedance(LawController):
    """Force-based impedance controller about the reference (eq. 50, or the simple form)."""

    output = "force"
    Params = ImpedanceParams
    dominant = "stiffness_n_per_m"

    def effort_limit(self) -> float:
        return float(self.params.force_limit_n)

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        p = self.params
        self.damping_ns_per_m = 2.0 * p.damping_ratio * math.sqrt(p.stiffness_n_per_m * p.target_mass_kg)
        self.estimator = make_estimator(p.estimator, plant, p.derivative_cutoff_hz)
        self.ref_derivs = ReferenceDerivatives(p.reference_derivatives, plant.dt_s,
                                               p.derivative_cutoff_hz)
        self._law = CompiledLaw(lambda kalman, spec, numbers: ImpedanceData(kalman, numbers),
                                lambda p: (p.stiffness_n_per_m, self.damping_ns_per_m, p.target_mass_kg,
                                           float(p.form == "simple"), p.mass_estimate_kg,
                                           p.damping_estimate_ns_per_m, p.friction_estimate_n,
                                           p.friction_smoothing_m_per_s, p.force_limit_n), 9)

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        p = self.params
        est = self.estimator.update(y)
        x_a, x_a_dot, x_a_ddot, _ = self.ref_derivs(t, ref)
        k, b = p.stiffness_n_per_m, self.damping_ns_per_m
        if p.form == "simple":
            f = k * (x_a - est.x) + b * (x_a_dot - est.v)
        else:  # eq. 50
            m = p.target_mass_kg
            f_fric = p.friction_estimate_n * math.tanh(est.v / p.friction_smoothing_m_per_s)
            f = ((p.mass_estimate_kg - m) * est.a + (p.damping_estimate_ns_per_m - b) * est.v
                 + m * x_a_ddot + b * x_a_dot + k * (x_a - est.x) + f_fric)
        return min(max(f, -p.force_limit_n), p.force_limit_n)
