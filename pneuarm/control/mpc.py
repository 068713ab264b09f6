"""Impedance-bounded MPC of the force-controlled cylinder (§5.3-5.4), solved with PIQP.

``mpc-v1`` bounds the force reference by the impedance of the current error (§5.3.3, eq. 65);
``mpc-v2`` adds the admittance relation over the horizon (§5.3.4, eq. 67). Both track the
reference known over the horizon with a force-loop-closed model (eqs. 60-64) in velocity form
with integral error (eqs. 73-74), optional dual-mode terminal cost and constraints (§5.3.5), and
friction compensation none / additive (eq. 94) / cascaded (eq. 77).

Compliance is a bound, not a target: the band ``|F_d| <= |K_max e + B_max ė + M_max ë|`` (and
in v2 its horizon-wise version) caps the force the optimiser may use; inside it the MPC
minimises the tracking error, so it uses only the stiffness the tracking needs.

Velocity and acceleration are not measured on the testbed: a steady-state Kalman filter on the
same force-loop model, augmented with a random-walk force disturbance (friction, contact),
estimates them from the position and the force computed from the two chamber pressures (eq. 9).

Infeasibility is a normal event. Soft constraints (default) carry one l-infinity exact-penalty
slack per group; a step whose slack is positive counts as ``mpc_infeasible_steps``. With
``soft_constraints = false`` an infeasible QP, or any solver failure, falls back to the shifted
previous plan, then to the saturated mode-2 LQR law, counted as ``mpc_fallback_steps``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import scipy.linalg as sla

from pneuarm.control.base import Controller, Measurement, PlantInfo, Reference, register
from pneuarm.control.mpc_qp import (
    CondensedMPC,
    StageConstraint,
    force_loop_model,
    is_solved,
    lqr_terminal,
    terminal_horizon,
    tracking_model,
    zoh_discretize,
)
from pneuarm.params import ParamSet, param
from pneuarm.pneumatics.cylinder import (
    actuator_const,
    force_rate_terms,
    friction_force,
)

FORCE_LOOP_OMEGA_N_RAD_S = 2.0 * math.pi * 45.0  # App. B.2: wf = 2*pi*45
FORCE_LOOP_ZETA = 0.5  # App. B.2: zf = 0.5
# App. B.2: the box |x| <= x0 over which the terminal-horizon LPs search, on
# [pos vel F1 F2 xI u] (m, m/s, N, N/s, m s, N).
B2_LP_BOX = np.array([0.05, 1.0, 100.0, 1000.0, 10.0, 100.0])


@dataclass(frozen=True)
class MPCParams(ParamSet):
    """Tunables of the impedance-bounded MPC (defaults: App. B.2 where it gives a value)."""

    _name: ClassVar[str] = "controller"
    rate_hz: float = param(100.0, "Hz", "§3.3.2, §5.3.5.2: MPC at 100 Hz (100-300 Hz)", 1.0, 2000.0)
    horizon: int = param(15, "steps", "§5.3.5.2, eq. 75: N_p = N_c = 15 at 100 Hz", 1, 200)
    q_pos: float = param(100.0, "1/m^2", "App. B.2: Q = diag(100, 0, 0, 0, 1, 0), position error weight", 0.0)
    q_int: float = param(1.0, "1/(m s)^2", "App. B.2: Q weight on the integral error", 0.0)
    r_du: float = param(0.0, "1/N^2", "App. B.2: R = 0 (the rate limit replaces a tuned R, §5.3.2)", 0.0)
    k_max_n_per_m: float = param(5000.0, "N/m", "§5.3.3, eq. 65: stiffness bound K_max (default: §4.3.4 best accuracy at <= 5000 N/m)", 0.0)
    b_max_ns_per_m: float = param(100.0, "N s/m", "§5.3.3, eq. 65: damping bound B_max (App. B.2 v2 script: Zb = 100)", 0.0)
    m_max_kg: float = param(0.0, "kg", "§5.3.3, eq. 65: inertia bound M_max (assumed: 0, the thesis's stiffness term dominates, §5.5)", 0.0)
    du_max_n: float = param(10.0, "N/step", "§5.3.2, App. B.1: |Δu| <= 10 N per step", 0.0, lo_open=True)
    rate_limit: str = param("fixed", "-", "'fixed': |Δu| <= du_max_n on every step (what the thesis used, §5.3.2); 'model': the first step's Δu bounded by the force rate the valve can deliver from the current state (App. B.1, eqs. 123-128: the force row of eq. 123 with A_eq in the range of eqs. 127-128 around its current estimate), later steps fixed (testbed only: the bound is in piston units)", choices=("fixed", "model"))
    force_limit: str = param("fixed", "-", "§5.3.2: 'supply' = u_max = P_s A_cap - P_e A_rod, u_min = P_e A_cap - P_s A_rod; 'fixed' = +-f_max_n", choices=("fixed", "supply"))
    f_max_n: float = param(100.0, "N", "App. B.2: force (reference) limit 100 N", 0.0, lo_open=True)
    omega_n_rad_s: float = param(FORCE_LOOP_OMEGA_N_RAD_S, "rad/s", "App. B.2: force-loop model natural frequency 2 pi 45", 0.0, lo_open=True)
    zeta: float = param(FORCE_LOOP_ZETA, "-", "App. B.2: force-loop model damping ratio 0.5", 0.0)
    dual_mode: bool = param(False, "-", "§5.3.5: terminal cost (eq. 70) and terminal constraints over k_u, k_x (eqs. 71-72)", choices=(False, True))
    friction: str = param("none", "-", "§5.4: none | additive (eq. 94) | cascaded (eq. 77)", choices=("none", "additive", "cascaded"))
    friction_velocity: str = param("estimate", "-", "§5.4.2: velocity the additive model uses: 'estimate' (from the sensors) or 'reference' (the hardware choice)", choices=("estimate", "reference"))
    cascade_smoothing_m_per_s: float = param(0.01, "m/s", "assumed: the cascade's friction model (eq. 77's D_k) uses tanh(v / this) in place of the plant's k_tanh = 1580 s/m: with the cart nearly still the first solve's predicted velocities are estimator noise, and the steep tanh turned them into +-5.3 N flipping from step to step (negative release stiffness under v2)", 0.0, lo_open=True)
    cascade_guess: str = param("solve", "-", "§5.4.1: first cascade stage: 'solve' (a full first QP, the thesis) or 'shifted' (the shifted previous plan)", choices=("solve", "shifted"))
    disturbance_model: str = param("none", "-", "'none' (the thesis: the MPC predicts without the unmodelled force) or 'estimate': the Kalman filter's lumped force (friction, contact, the cross-joint terms f_e of eq. 105) is held constant over the horizon as a known disturbance D_k (offset-free MPC)", choices=("none", "estimate"))
    infeasible_tol_n: float = param(0.01, "N", "assumed: a soft step counts as infeasible when its slack exceeds this force", 0.0)
    soft_constraints: bool = param(True, "-", "assumed: exact-penalty slacks keep every QP feasible; false = hard constraints + fallback", choices=(False, True))
    slack_weight: float = param(1e4, "-", "assumed: l-inf exact-penalty weight in normalised cost units (the cost Hessian is scaled to unit max diagonal)", 0.0, lo_open=True)
    integral_clamp_m_s: float = param(0.005, "m s", "§5.3.3 integral clamping against windup (assumed: 5 mm for 1 s)", 0.0)
    eps_abs: float = param(1e-7, "-", "assumed: PIQP absolute tolerance (see docs/mpc.md for the timing/accuracy trade)", 1e-12, 1e-2)
    max_iter: int = param(60, "-", "assumed: PIQP iteration cap (a capped solve falls back)", 1, 1000)
    reuse_preconditioner: bool = param(True, "-", "PIQP 0.7 preconditioner_reuse_on_update (measured in docs/mpc.md)", choices=(False, True))
    use_pressure_force: bool = param(True, "-", "assumed: the estimator measures F from the chamber pressures (eq. 9) besides x", choices=(False, True))
    kf_sigma_x_m: float = param(2e-5, "m", "assumed: position noise the Kalman filter expects", 0.0, lo_open=True)
    kf_sigma_f_n: float = param(1.0, "N", "assumed: noise of the pressure-derived force", 0.0, lo_open=True)
    kf_sigma_d_n_per_s: float = param(2000.0, "N/s^0.5", "assumed: random-walk intensity of the unmodelled force (friction, contact)", 0.0, lo_open=True)
    kf_sigma_u_n: float = param(2.0, "N", "assumed: force-loop model error as input noise", 0.0, lo_open=True)

    def _check(self) -> None:
        if self.kf_sigma_x_m <= 0.0:
            raise ValueError(f"controller.kf_sigma_x_m = {self.kf_sigma_x_m}: must be > 0 m")


class _KalmanEstimator:
    """Steady-state Kalman filter on [x, v, F, Fdot, d] (eq. 60 plus a random-walk force d)."""

    def __init__(self, mass_kg: float, p: MPCParams, dt_s: float, measure_force: bool) -> None:
        a, b, e = force_loop_model(mass_kg, p.omega_n_rad_s, p.zeta)
        ac = np.zeros((5, 5))
        ac[:4, :4] = a
        ac[:4, 4] = e[:, 0]
        bc = np.zeros((5, 2))
        bc[:4, 0] = b[:, 0]
        bc[:4, 1] = b[:, 0]  # input noise enters like the input
        bc_d = np.zeros((5, 1))
        bc_d[4, 0] = 1.0
        g, h = zoh_discretize(ac, np.hstack([bc, bc_d]), dt_s)
        self.a = g
        self.b = h[:, 0]
        qn = (h[:, 1:2] @ h[:, 1:2].T) * p.kf_sigma_u_n**2 \
            + (h[:, 2:3] @ h[:, 2:3].T) * p.kf_sigma_d_n_per_s**2 / dt_s
        qn += 1e-16 * np.eye(5)
        c_rows = [np.eye(5)[0]]
        r_diag = [p.kf_sigma_x_m**2]
        if measure_force:
            c_rows.append(np.eye(5)[2])
            r_diag.append(p.kf_sigma_f_n**2)
        self.c = np.array(c_rows)
        rn = np.diag(r_diag)
        pp = sla.solve_discrete_are(g.T, self.c.T, qn, rn)
        s = self.c @ pp @ self.c.T + rn
        self.gain = pp @ self.c.T @ np.linalg.inv(s)
        self.state = np.zeros(5)

    def reset(self, x_m: float, f_n: float) -> None:
        self.state = np.array([x_m, 0.0, f_n, 0.0, 0.0])

    def step(self, u_prev_n: float, y: np.ndarray) -> np.ndarray:
        """Predict with the input applied over the last period, correct with y = [x, (F)]."""
        pred = self.a @ self.state + self.b * u_prev_n
        self.state = pred + self.gain @ (y - self.c @ pred)
        return self.state


class _ImpedanceBoundedMPC(Controller):
    """Shared machinery of ``mpc-v1`` and ``mpc-v2``."""

    output: ClassVar[str] = "force"
    Params: ClassVar[type[ParamSet]] = MPCParams
    dominant: ClassVar[str] = "k_max_n_per_m"
    admittance: ClassVar[bool] = False

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        p: MPCParams = self.params
        dt = plant.dt_s
        self.dt = dt
        self.mass = plant.moving_mass_kg
        self.act = actuator_const(plant.actuator)
        self._cascade_friction = self.act._replace(k_tanh=1.0 / p.cascade_smoothing_m_per_s)
        c = self.act
        if p.force_limit == "supply":  # §5.3.2
            ring = c.p_atm * (c.area_a - c.area_b)
            self.u_min = c.p_e * c.area_a - c.p_s * c.area_b - ring
            self.u_max = c.p_s * c.area_a - c.p_e * c.area_b - ring
        else:
            self.u_min, self.u_max = -p.f_max_n, p.f_max_n
        a_c, b_c, e_c = force_loop_model(self.mass, p.omega_n_rad_s, p.zeta,
                                         plant.stiffness_n_per_m)
        self.model = tracking_model(a_c, b_c, e_c, dt)
        mdl = self.model
        nz, n = mdl.nz, p.horizon
        self.n = n
        q_z = np.zeros((nz, nz))
        q_z[0, 0], q_z[mdl.i_int, mdl.i_int] = p.q_pos, p.q_int
        c_out = np.zeros((2, nz))
        c_out[0, 0], c_out[1, mdl.i_int] = 1.0, 1.0
        q_out = np.diag([p.q_pos, p.q_int])
        r = np.array([[p.r_du]])
        self.k_lqr, self.q_bar = lqr_terminal(mdl.a, mdl.b, q_z, r)
        phi = mdl.a + mdl.b @ self.k_lqr
        soft = p.soft_constraints
        iu = mdl.i_u
        f_u = np.eye(nz)[iu][None, :]
        cons = [StageConstraint("band", f_u, np.ones((1, 1)), np.arange(n), soft=soft)]
        # Impedance of the predicted error, as a row on z plus a reference term (eq. 67).
        self._z_row = np.zeros(nz)
        self._z_row[0] = p.k_max_n_per_m
        self._z_row[1] = p.b_max_ns_per_m
        self._z_row[2] = p.m_max_kg / self.mass
        if self.admittance:
            steps = np.arange(1, n)
            fz = np.vstack([f_u[0] + self._z_row, f_u[0] - self._z_row])
            cons.append(StageConstraint("admittance", fz, np.ones((2, 1)), steps, soft=soft,
                                        one_sided=True))
        self.k_u = self.k_x = 0
        if p.dual_mode:
            self.k_u, self.k_x = self.dual_mode_horizons()
            sel_du = np.vstack([self.k_lqr @ np.linalg.matrix_power(phi, i)
                                for i in range(self.k_u + 1)])
            cons.append(StageConstraint("terminal_du", sel_du, np.zeros((self.k_u + 1, 1)),
                                        np.array([n]), soft=soft))
            sel = np.zeros((2, nz))
            sel[0, 2], sel[1, iu] = 1.0, 1.0  # F1 and F_d stay inside the force band
            sel_x = np.vstack([sel @ np.linalg.matrix_power(phi, i)
                               for i in range(1, self.k_x + 1)])
            self._term_sel_x = sel_x
            self._term_sel_du = sel_du
            cons.append(StageConstraint("terminal_x", sel_x, np.zeros((sel_x.shape[0], 1)),
                                        np.array([n]), soft=soft))
        self.cons = {con.name: con for con in cons}
        self.qp = CondensedMPC(mdl.a, mdl.b, c_out, q_out, r, n, -p.du_max_n, p.du_max_n,
                               cons, q_terminal=self.q_bar if p.dual_mode else None,
                               slack_weight=p.slack_weight, eps_abs=p.eps_abs,
                               eps_rel=min(1e-3, p.eps_abs * 0.1), max_iter=p.max_iter,
                               reuse_preconditioner=p.reuse_preconditioner)
        self.kf = _KalmanEstimator(self.mass, p, dt, p.use_pressure_force)
        self._k_idx = np.arange(-1, n + 3)
        self._d = np.zeros((n, nz))
        self._y_ref = np.zeros((n, 2))
        self._started = False
        self.e_int = 0.0
        self.u_prev = 0.0  # MPC input state (without additive compensation)
        self.f_applied = 0.0  # last force reference sent to the plant
        self.prev_v: np.ndarray | None = None
        self.prev_z: np.ndarray | None = None
        self.plan_age = 0
        self.n_steps = self.n_infeasible = self.n_fallback = self.n_solver_fail = 0
        self.n_band_violation = 0
        self.solve_us: list[float] = []
        self._diag: dict[str, Any] = {}

    # ----------------------------------------------------------------------------------------
    def dual_mode_horizons(self, box: np.ndarray = B2_LP_BOX) -> tuple[int, int]:
        """k_u, k_x of the mode-2 closed loop by the LPs of eqs. 71-72 (App. B.2).

        Counted as the script of App. B.2 reports them: the number of mode-2 steps *after* the
        first whose constraints must be imposed (the LP horizon minus one).
        """
        p: MPCParams = self.params
        phi = self.model.a + self.model.b @ self.k_lqr
        k_u, _ = terminal_horizon(phi, self.k_lqr, np.array([-p.du_max_n]),
                                  np.array([p.du_max_n]), box)
        sel = np.zeros((2, self.model.nz))
        sel[0, 2], sel[1, self.model.i_u] = 1.0, 1.0
        fm = min(abs(self.u_min), abs(self.u_max))
        k_x, _ = terminal_horizon(phi, sel, np.array([-fm, -fm]), np.array([fm, fm]), box)
        return k_u - 1, k_x - 1

    # ----------------------------------------------------------------------------------------
    def _reference(self, t: float, ref: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """r, ṙ, r̈ at steps 0..N+1 (central differences of the vectorised reference)."""
        r = np.asarray(ref(t + self.dt * self._k_idx), float)
        rd = (r[2:] - r[:-2]) / (2.0 * self.dt)
        rdd = (r[2:] - 2.0 * r[1:-1] + r[:-2]) / self.dt**2
        return r[1:-1], rd, rdd

    def _friction_on_cart(self, v: np.ndarray) -> np.ndarray:
        """Force of friction on the cart over the horizon, N (opposes v; eq. 12 with the
        cascade's smoothing, ``cascade_smoothing_m_per_s``)."""
        c = self._cascade_friction
        return np.array([-friction_force(float(vi), c) for vi in v])

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        p: MPCParams = self.params
        mdl = self.model
        n = self.n
        if math.isfinite(y.f_n):
            f_meas = y.f_n
        else:  # eq. 9 inline: numba's dispatch of the constants tuple costs more than this
            c = self.act
            f_meas = y.p_a_pa * c.area_a - y.p_b_pa * c.area_b - c.p_atm * (c.area_a - c.area_b)
        if not self._started:
            self.kf.reset(y.x_m, f_meas if p.use_pressure_force else 0.0)
            self._started = True
            est = self.kf.state
        else:
            meas = np.array([y.x_m, f_meas]) if p.use_pressure_force else np.array([y.x_m])
            est = self.kf.step(self.f_applied, meas)
        r, rd, rdd = self._reference(t, ref)
        r0, rd0, rdd0 = ref.derivatives(t)
        x_hat, v_hat, f_hat, fd_hat, d_hat = est
        # Integral error with clamping (§5.3.3).
        lim = p.integral_clamp_m_s
        self.e_int = min(max(self.e_int + self.dt * (r0 - y.x_m), -lim), lim)
        z0 = np.array([y.x_m, v_hat, f_hat, fd_hat, self.e_int, self.u_prev])
        # Force band from the impedance of the current error (eq. 65).
        acc_hat = (f_hat + d_hat) / self.mass
        f_band = abs(p.k_max_n_per_m * (r0 - y.x_m) + p.b_max_ns_per_m * (rd0 - v_hat)
                     + p.m_max_kg * (rdd0 - acc_hat))
        lo, hi = max(-f_band, self.u_min), min(f_band, self.u_max)
        if lo > hi:  # band outside the supply range: the nearest feasible force
            lo = hi = min(max(0.0, self.u_min), self.u_max)
        band = self.cons["band"]
        band.lo[:], band.hi[:] = lo, hi
        if p.rate_limit == "model":
            self.du_bounds = self._model_rate_bounds(y, v_hat, fd_hat)
            self.qp.set_input_bounds(0, *self.du_bounds)
        # Offsets: reference into the integral row.
        d = self._d
        d[:] = 0.0
        d[:, mdl.i_int] = mdl.e_ref[mdl.i_int] * r[:n]
        self._y_ref[:, 0] = r[1:n + 1]
        if self.admittance:
            self._set_admittance(r, rd, rdd, z0, d, f_band)
        z_ref_n = None
        if p.dual_mode:
            z_ref_n = self._set_terminal(r, rd, rdd, lo, hi)
        # Solve (cascaded: twice, §5.4.1).
        d_fric = None
        if p.friction == "cascaded":
            if p.cascade_guess == "shifted" and self.prev_z is not None:
                v_pred = np.r_[self.prev_z[2:n + 1, 1], self.prev_z[n, 1]]
                total_us = 0.0
            else:
                self.qp.build(z0, d, self._y_ref, z_ref_n)
                first = self.qp.solve()
                total_us = first.solve_us
                v_pred = first.z[:n, 1] if is_solved(first.status) else np.full(n, v_hat)
            d_fric = self._friction_on_cart(v_pred)
            d += np.outer(d_fric, mdl.e_dist[:, 0])  # eq. 77: D_k
        else:
            total_us = 0.0
        if p.disturbance_model == "estimate":
            d += np.outer(np.full(n, d_hat), mdl.e_dist[:, 0])
        self.qp.build(z0, d, self._y_ref, z_ref_n)
        res = self.qp.solve()
        total_us += res.solve_us
        self.n_steps += 1
        self.solve_us.append(total_us)
        fallback = ""
        infeasible = False
        ok = is_solved(res.status) and bool(np.isfinite(res.v).all())
        if ok:
            dv = float(res.v[0, 0])
            slack = max(res.slack.values(), default=0.0)
            infeasible = slack > p.infeasible_tol_n
            self.prev_v, self.prev_z, self.plan_age = res.v[:, 0].copy(), res.z.copy(), 0
        else:
            infeasible = "INFEASIBLE" in res.status
            self.n_solver_fail += 0 if infeasible else 1
            self.plan_age += 1
            if self.prev_v is not None and self.plan_age < n:  # shifted previous plan
                dv = float(self.prev_v[self.plan_age])
                fallback = "shifted_plan"
            else:  # saturated mode-2 LQR (eq. 68)
                z_ref = np.array([r0, rd0, self.mass * rdd0, 0.0, 0.0, self.mass * rdd0])
                dv = float(np.clip(self.k_lqr @ (z0 - z_ref), -p.du_max_n, p.du_max_n)[0])
                fallback = "lqr"
            self.n_fallback += 1
        self.n_infeasible += int(infeasible)
        u = self.u_prev + dv
        if fallback:
            u = min(max(u, lo), hi)
        u = min(max(u, self.u_min), self.u_max)
        self.u_prev = u
        self.n_band_violation += int(u > hi + p.infeasible_tol_n or u < lo - p.infeasible_tol_n)
        # Additive friction compensation (eq. 94): F_d,act = F_d - F_frict.
        comp = 0.0
        if p.friction == "additive":
            v_f = rd0 if p.friction_velocity == "reference" else v_hat
            comp = friction_force(float(v_f), self.act)
        f_out = min(max(u + comp, self.u_min), self.u_max)
        self.f_applied = f_out
        self._diag = dict(
            solve_us=total_us, status=res.status, iterations=res.iterations,
            infeasible=infeasible, fallback=fallback, f_band_n=f_band, u_mpc_n=u,
            f_friction_comp_n=comp, v_est_m_per_s=v_hat, d_est_n=d_hat,
            **{f"active_{k}": v for k, v in res.active.items()},
            **{f"slack_{k}": v for k, v in res.slack.items()},
            plan_x_m=res.z[:, 0].copy(), plan_u_n=res.z[1:, mdl.i_u].copy(),
            plan_t_s=t + self.dt * np.arange(n + 1),
        )
        if d_fric is not None:
            self._diag["plan_friction_n"] = d_fric
        return f_out

    def _set_admittance(self, r, rd, rdd, z0, d, f_band) -> None:
        """Bounds of the admittance rows |u_k| <= |Z e_k| with the sign frozen (eq. 67)."""
        n = self.n
        con = self.cons["admittance"]
        steps = con.steps
        psi = (self.params.k_max_n_per_m * r[steps] + self.params.b_max_ns_per_m * rd[steps]
               + self.params.m_max_kg * rdd[steps])
        # Sign of the predicted impedance force: from the shifted previous plan, else V = 0.
        if self.prev_z is not None and self.plan_age == 0:
            z_guess = np.vstack([self.prev_z[1:], self.prev_z[-1:]])
        else:
            z_guess = self.qp.affine_prediction(z0, d).reshape(n + 1, -1)
        ze = psi - z_guess[steps] @ self._z_row
        sigma = np.where(ze >= 0.0, 1.0, -1.0)
        # sigma (u - Ze) <= 0 and -sigma (u + Ze) <= 0, i.e. |u| <= sigma Z e: rows
        # [f_u + z_row; f_u - z_row] z + v signed by [sigma, -sigma], bound sigma psi.
        con.sign[:] = np.column_stack([sigma, -sigma]).reshape(-1)
        con.hi[:] = np.repeat(sigma * psi, 2)

    def _set_terminal(self, r, rd, rdd, lo, hi) -> np.ndarray:
        """Terminal constraints on the deviation from the reference state at N (eqs. 71-72)."""
        n, m = self.n, self.mass
        jerk = (rdd[n + 1] - rdd[n - 1]) / (2.0 * self.dt)
        z_ref = np.array([r[n], rd[n], m * rdd[n], m * jerk, 0.0, m * rdd[n]])
        du = self.params.du_max_n
        con = self.cons["terminal_du"]
        off = con.f_z @ z_ref
        con.lo[:], con.hi[:] = -du + off, du + off
        con = self.cons["terminal_x"]
        con.lo[:] = np.tile([lo, lo], self.k_x)
        con.hi[:] = np.tile([hi, hi], self.k_x)
        # sel Phi^i (z - z_ref) + sel z_ref within the band:
        shift = con.f_z @ z_ref - np.tile([z_ref[2], z_ref[5]], self.k_x)
        con.lo[:] += shift
        con.hi[:] += shift
        return z_ref

    def _model_rate_bounds(self, y: Measurement, v_hat: float, fdot_hat: float) -> tuple[float, float]:
        """(Δu_min, Δu_max) for the next step from the valve's reach (App. B.1, eqs. 123-128).

        dF/dt = drift + gain * A_eq (eq. 123's force row, ``force_rate_terms``); the current
        A_eq is estimated from the estimated force rate, and within one step it can move by
        dt / (1 / f_crit) of its span (eqs. 127-128), saturating at +-A_max.
        """
        c, dt = self.act, self.dt
        x = min(max(y.x_m, 0.0), c.stroke)
        p_a, p_b = max(y.p_a_pa, 1.0), max(y.p_b_pa, 1.0)
        g_ext, drift = force_rate_terms(x, v_hat, p_a, p_b, c, True)
        g_ret, _ = force_rate_terms(x, v_hat, p_a, p_b, c, False)
        rate = fdot_hat - drift
        g_now = rate / g_ext if rate >= 0.0 else rate / g_ret
        reach = dt * self.plant.actuator.valve.critical_frequency_hz * 2.0 * c.a_max
        g_hi = min(g_now + reach, c.a_max)
        g_lo = max(g_now - reach, -c.a_max)
        fdot_hi = drift + (g_ext if g_hi >= 0.0 else g_ret) * g_hi
        fdot_lo = drift + (g_ext if g_lo >= 0.0 else g_ret) * g_lo
        return dt * min(fdot_lo, 0.0), dt * max(fdot_hi, 0.0)

    def set_bounds(self, **bounds: float) -> None:
        """Change k_max_n_per_m / b_max_ns_per_m / m_max_kg during a run (§6.4.3, Fig. 61).

        v1 reads the bounds afresh every step; v2's horizon constraint matrix depends on them,
        so its QP is set up again, keeping the estimator, integral and plan.
        """
        allowed = {"k_max_n_per_m", "b_max_ns_per_m", "m_max_kg"}
        unknown = set(bounds) - allowed
        if unknown:
            raise ValueError(f"set_bounds: unknown bounds {sorted(unknown)}; known: {sorted(allowed)}")
        self.params = self.params.replace(**bounds)
        if self.admittance or self.params.dual_mode:
            self.update_plant(self.plant)

    def update_plant(self, plant: PlantInfo) -> None:
        """Set the QP up again for a changed plant model (e.g. an arm joint's inertia from
        Pinocchio, LTV), keeping the estimator, integral, plan and counters."""
        keep = ("kf", "e_int", "u_prev", "f_applied", "prev_v", "prev_z", "plan_age", "n_steps",
                "n_infeasible", "n_fallback", "n_solver_fail", "n_band_violation", "solve_us",
                "_started")
        saved = {k: getattr(self, k) for k in keep}
        self.reset(plant)
        for k, v in saved.items():
            setattr(self, k, v)

    def diagnostics(self) -> dict[str, Any]:
        return self._diag

    def run_metrics(self) -> dict[str, Any]:
        s = np.asarray(self.solve_us) if self.solve_us else np.zeros(1)
        return dict(mpc_steps=self.n_steps, mpc_infeasible_steps=self.n_infeasible,
                    mpc_fallback_steps=self.n_fallback, mpc_solver_failures=self.n_solver_fail,
                    mpc_band_violation_steps=self.n_band_violation,
                    mpc_solve_us_median=float(np.median(s)),
                    mpc_solve_us_p99=float(np.percentile(s, 99)), mpc_k_u=self.k_u,
                    mpc_k_x=self.k_x)


@register("mpc-v1")
class MPCv1(_ImpedanceBoundedMPC):
    """MPC with the impedance constraint of eq. 65 (§5.3.3): |F_d| <= |Z_max e|_{t0}."""

    admittance: ClassVar[bool] = False


@register("mpc-v2")
class MPCv2(_ImpedanceBoundedMPC):
    """MPC with the admittance constraint over the horizon (§5.3.4, eq. 67)."""

    admittance: ClassVar[bool] = True
