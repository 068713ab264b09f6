"""Linear quadratic tracking with integral action on the force-controlled plant (§4.2.3).

Design model (App. B.2): the closed inner force loop as a second-order lag
F'' = w_n^2 (F_ref - F) - 2 zeta w_n F' driving the cart m x'' = F - c_v x', states
[x, v, F, F'], discretised by zero-order hold at the controller period and augmented with the
integral of the position (eq. 46). The infinite-horizon gain K comes from the discrete algebraic
Riccati equation (eqs. 41-42 iterated to their fixed point), solved here by the structure-
preserving doubling algorithm; tests check it against ``scipy.linalg.solve_discrete_are``.
The reference enters as in eq. 45: u = u_ff - K (X - X_ref), X_ref = [r, 0, 0, 0, int r] for the
tracked state alone, or, with ``reference_states = "full"``, the states and force feedforward
that reproduce r exactly on the design model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.linalg import expm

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
from pneuarm.params import param
from pneuarm.signals import Y_CMD, Y_R, Y_RD, Y_RDD, Y_T


def solve_dare(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
               tol: float = 1e-12, max_iter: int = 100) -> np.ndarray:
    """Stabilising solution S of S = A'SA - A'SB (R + B'SB)^-1 B'SA + Q (eq. 41 at steady state).

    Structure-preserving doubling (Chu et al. 2004): A_k+1 = A_k W^-1 A_k,
    G_k+1 = G_k + A_k W^-1 G_k A_k', H_k+1 = H_k + A_k' H_k W^-1 A_k, W = I + G_k H_k, from
    G_0 = B R^-1 B', H_0 = Q; H_k converges quadratically to S for a stabilisable,
    detectable pair.
    """
    n = a.shape[0]
    ak, gk, hk = a.copy(), b @ np.linalg.solve(r, b.T), q.copy()
    eye = np.eye(n)
    for _ in range(max_iter):
        w = eye + gk @ hk
        w_a = np.linalg.solve(w, ak)
        w_g = np.linalg.solve(w, gk)
        h_next = hk + ak.T @ hk @ w_a
        gk = gk + ak @ w_g @ ak.T
        ak = ak @ w_a
        if np.linalg.norm(h_next - hk, 1) <= tol * max(1.0, np.linalg.norm(h_next, 1)):
            hk = h_next
            break
        hk = h_next
    else:
        raise ValueError("solve_dare: the doubling iteration did not converge (is (A, B) "
                         "stabilisable and (A, Q) detectable?)")
    return 0.5 * (hk + hk.T)


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: K = (B'SB + R)^-1 B'SA (eq. 42) and S."""
    s = solve_dare(a, b, q, r)
    k = np.linalg.solve(b.T @ s @ b + r, b.T @ s @ a)
    return k, s


@dataclass(frozen=True)
class LQTParams(EstimatedStateParams):
    """LQT tunables. Dominant parameter: q_position (the position weight Q, §4.3.1)."""

    q_position: float = param(3.0e7, "1/m^2", "assumed: weight on (x - r)^2 with R = r_force on the force; Fig. 32 sweeps 1e6-1e9", 0.0, lo_open=True)
    q_velocity: float = param(0.0, "s^2/m^2", "assumed: weight on the velocity error", 0.0)
    q_integral: float = param(3.0e8, "1/(m^2 s^2)", "eq. 46: weight on the integral of the position error", 0.0)
    r_force: float = param(1.0, "1/N^2", "assumed: weight on the force reference (sets the scale of Q)", 0.0, lo_open=True)
    force_loop_hz: float = param(45.0, "Hz", "App. B.2: design model of the closed force loop, w_n = 2 pi 45 rad/s", 1.0)
    force_loop_zeta: float = param(0.5, "-", "App. B.2: force-loop damping ratio", 0.01, 5.0)
    viscous_kg_per_s: float = param(5.3, "kg/s", "§3.3.2: viscous friction of the design model (current fit C_v)", 0.0)
    reference_states: str = param("full", "-", "eq. 45: 'position' = only x (and int x) follow r; 'full' = velocity and force references plus force feedforward m r'' + c_v r' from the design model", choices=("position", "full"))
    force_limit_n: float = param(250.0, "N", "assumed: output limit, near the cylinder's force at 6.5 bar", 0.0, lo_open=True)
    force_loop: str = param("pid", "-", "inner force loop (§4.2.2)", choices=("pid", "iol"))


# LQT's numbers and state as the compiled step reads them
P_MASS, P_VISCOUS, P_FULL, P_LIMIT, P_DT = range(5)
Z_INT_ERROR, Z_SATURATED = range(2)  # x_I - int r (eq. 46); steps at the force limit


class LQTData(NamedTuple):
    """The compiled step's record: the Kalman filter, the reference's compiled program (its
    jerk: r'' one period either side), the gain row, the numbers of the law, and the state
    (the Python step's array)."""

    kalman: KalmanEstimate
    spec: np.ndarray
    gains: np.ndarray
    par: np.ndarray
    state: np.ndarray


@compiled_step.register(LQTData)
@njit(cache=True)
def lqt_compiled_step(data, y, row) -> int:
    """``LQT.step`` in the compiled ticks (with the Kalman filter and the reference's analytic
    derivatives), in the same operations."""
    x, v, _, _, f_meas, f_dot = kalman_estimate(data.kalman, y)
    p, z, k = data.par, data.state, data.gains
    t, h = y[Y_T], p[P_DT]
    r, r_dot, r_ddot = y[Y_R], y[Y_RD], y[Y_RDD]
    r_jerk = reference_jerk(data.spec, t, h)
    m, b = p[P_MASS], p[P_VISCOUS]
    if p[P_FULL] != 0.0:
        f_ff = m * r_ddot + b * r_dot
        f_dot_ff = m * r_jerk + b * r_ddot
        x0, x1, x2, x3 = r, r_dot, f_ff, f_dot_ff
    else:
        f_ff = 0.0
        x0, x1, x2, x3 = r, 0.0, 0.0, 0.0
    acc = 0.0
    acc += k[0] * (x - x0)
    acc += k[1] * (v - x1)
    acc += k[2] * (f_meas - x2)
    acc += k[3] * (f_dot - x3)
    acc += k[4] * z[Z_INT_ERROR]
    f = f_ff - acc
    lim = p[P_LIMIT]
    f_sat = min(max(f, -lim), lim)
    e_pos = x - r
    if f == f_sat or (f > f_sat) == (e_pos > 0):
        z[Z_INT_ERROR] += h * e_pos
    else:
        z[Z_SATURATED] += 1.0
    y[Y_CMD] = f_sat
    return 0


@register("lqt")
class LQT(LawController):
    """Discrete infinite-horizon LQT with integral state; outputs a force reference."""

    output = "force"
    Params = LQTParams
    dominant = "q_position"

    def effort_limit(self) -> float:
        return float(self.params.force_limit_n)

    def design(self, plant: PlantInfo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_d, B_d, K) of the augmented discrete model [x, v, F, F', x_I] (eq. 46)."""
        p = self.params
        m, b, dt = plant.moving_mass_kg, p.viscous_kg_per_s, plant.dt_s
        wn, z = 2 * np.pi * p.force_loop_hz, p.force_loop_zeta
        a_c = np.array([[0.0, 1.0, 0.0, 0.0],
                        [0.0, -b / m, 1.0 / m, 0.0],
                        [0.0, 0.0, 0.0, 1.0],
                        [0.0, 0.0, -wn * wn, -2 * z * wn]])
        b_c = np.array([[0.0], [0.0], [0.0], [wn * wn]])
        aug = np.zeros((5, 5))
        aug[:4, :4], aug[:4, 4:] = a_c, b_c
        e = expm(aug * dt)
        a_d = np.zeros((5, 5))
        a_d[:4, :4] = e[:4, :4]
        a_d[4, 0], a_d[4, 4] = dt, 1.0  # eq. 46: x_I,k+1 = x_I,k + dt x_k
        b_d = np.zeros((5, 1))
        b_d[:4] = e[:4, 4:]
        q = np.diag([p.q_position, p.q_velocity, 0.0, 0.0, p.q_integral])
        k, _ = dlqr(a_d, b_d, q, np.array([[p.r_force]]))
        return a_d, b_d, k

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        p = self.params
        self.a_d, self.b_d, self.k = self.design(plant)
        self.k_row = self.k[0]
        self.dt = plant.dt_s
        self.m = plant.moving_mass_kg
        self.estimator = make_estimator(p.estimator, plant, p.derivative_cutoff_hz)
        self.ref_derivs = ReferenceDerivatives(p.reference_derivatives, plant.dt_s,
                                               p.derivative_cutoff_hz)
        self.state = np.zeros(2)  # [Z_INT_ERROR, Z_SATURATED]: the compiled step's too
        self._law = CompiledLaw(lambda kalman, spec, numbers: LQTData(kalman, spec, self.k_row, numbers, self.state),
                                lambda p: (self.m, p.viscous_kg_per_s, float(p.reference_states == "full"),
                                           p.force_limit_n, self.dt), 5)

    int_error = property(lambda self: float(self.state[Z_INT_ERROR]), doc="x_I - int r (eq. 46)")
    saturated_steps = property(lambda self: int(self.state[Z_SATURATED]),
                               doc="controller steps at the force limit")

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        p = self.params
        est = self.estimator.update(y)
        r, r_dot, r_ddot, r_jerk = self.ref_derivs(t, ref)
        if p.reference_states == "full":
            f_ff = self.m * r_ddot + p.viscous_kg_per_s * r_dot
            f_dot_ff = self.m * r_jerk + p.viscous_kg_per_s * r_ddot
            x_ref = (r, r_dot, f_ff, f_dot_ff)
        else:
            f_ff = 0.0
            x_ref = (r, 0.0, 0.0, 0.0)
        err = (est.x - x_ref[0], est.v - x_ref[1], est.f_pneu - x_ref[2], est.f_dot - x_ref[3],
               self.state[Z_INT_ERROR])
        k = self.k_row
        f = f_ff - sum(k[i] * err[i] for i in range(5))
        f_sat = min(max(f, -p.force_limit_n), p.force_limit_n)
        e_pos = est.x - r
        # anti-windup: integrate only while the output is free or the error unwinds it
        if f == f_sat or (f > f_sat) == (e_pos > 0):
            self.state[Z_INT_ERROR] += self.dt * e_pos
        else:
            self.state[Z_SATURATED] += 1.0
        return f_sat

    def run_metrics(self) -> dict[str, float]:
        return {"saturated_steps": self.saturated_steps}
