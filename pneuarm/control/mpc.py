"""Impedance-bounded MPC of the force-controlled cylinder (§5.3-5.4), solved with DAQP or PIQP.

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
estimates them from the position and the force computed from the two chamber pressures (eq. 9;
``pneuarm.control.estimators.ForceLoopKalman``).
Where the plant supplies a velocity signal (``Measurement.v_m_per_s``: the rig's differentiated
position, ``SensorParams.velocity = "differentiated"``) the MPC uses it as its velocity.

Feasible by construction (§5.3.2 makes the input constraints the hard ones): the rate bound
|Δu| <= Δu_max and the force limits u_min..u_max always contain the current input, so the hard
set is never empty; the band is intersected with what the rate bound can reach from the current
input (a band the rate limit cannot reach this step is approached at full rate,
``mpc_band_unreachable_steps``); state-dependent rows (v2's admittance rows, the terminal rows)
are always soft. The band is soft too by default (an l-infinity exact-penalty slack per group:
with a large enough weight the slack is zero whenever the hard problem is feasible); a step
whose slack is positive counts as ``mpc_infeasible_steps``. ``soft_constraints = false`` makes
the band hard. Only a solver failure (``mpc_solver_failures``) falls back, to the shifted
previous plan, then to the saturated mode-2 LQR law (``mpc_fallback_steps``).

Here: the parameters and the controllers. The model and the QP are
``pneuarm.control.linear_models``, ``dual_mode`` and ``condensed_qp``; the step's compiled
kernels, which ``step`` calls and the compiled ticks run, ``pneuarm.control.mpc_kernel``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pneuarm.control.base import (
    D_T,
    CompiledStep,
    Controller,
    Measurement,
    PlantInfo,
    Reference,
    register,
)
from pneuarm.control.condensed_qp import (
    DAQP_STATUS,
    SOLVERS,
    CondensedMPC,
    QPSettings,
    StageConstraint,
)
from pneuarm.control.dual_mode import B2_LP_BOX, lqr_terminal, terminal_horizon
from pneuarm.control.estimators import ForceLoopKalman
from pneuarm.control.linear_models import tracking_model
from pneuarm.control.mpc_kernel import (
    C_BAND_UNREACHABLE,
    C_BAND_VIOLATION,
    C_INFEASIBLE,
    C_SOFT,
    C_STEPS,
    D_IO,
    I_DU_HI,
    I_DU_LO,
    I_F,
    I_KF,
    I_PA,
    I_PB,
    I_R0,
    I_RD0,
    I_RDD0,
    I_T,
    I_V,
    I_X,
    IO_SIZE,
    O_BAND,
    O_COMP,
    O_DHAT,
    O_F,
    O_FINITE,
    O_FLAG,
    O_HI,
    O_INFEASIBLE,
    O_ITERS,
    O_KERNEL_US,
    O_LO,
    O_SMAX,
    O_SOLVE_US,
    O_U,
    O_VHAT,
    P_ADM,
    P_ADM_HOLD,
    P_AREA_A,
    P_C_V,
    P_DIST_MODE,
    P_F_C,
    P_FRIC_REF_VEL,
    P_FRICTION,
    P_INF,
    P_P_ATM,
    P_PRESSURE_FORCE,
    P_TOL,
    PAR_SIZE,
    S_COLD,
    S_E_INT,
    S_F_APPLIED,
    S_HAS_PLAN,
    S_PLAN_AGE,
    S_U_PREV,
    StepArrays,
    admittance,
    estimate,
    finish,
    lean_step,
    new_step_data,
    prepare_qp,
    prepare_step,
)
from pneuarm.params import ParamSet, param
from pneuarm.plants.force_loop_model import (
    FORCE_LOOP_OMEGA_N_RAD_S,
    FORCE_LOOP_ZETA,
    force_loop_model,
)
from pneuarm.pneumatics.cylinder import actuator_const, force_rate_terms, stribeck_tanh
from pneuarm.references import kernel_spec

# assumed: the band's slack weighs this much more than the state rows' (v2 admittance,
# terminal), so that a conflict between them is resolved on the state rows: the band is
# reachable by construction, only the trade against them could make its slack positive.
# Measured (tests/test_mpc_feasibility.py's 64 runs): 213 band-violation steps at 100x, 1 at 1e4x.
BAND_PRIORITY = 1e4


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
    admittance_sign_hold_n: float = param(0.0, "N", "mpc-v2 only, an option beyond the thesis (0: off, the default): a stage's admittance sign sigma_k (our convex reading of eq. 67) is kept from the last step's plan while the predicted impedance force |Z e_k| is below this force, instead of following its sign; half of v2's sign flips happen within 0.01 N of zero, where round-off picks the sign and with it v2's trajectory: 0.01 N takes v2's RMSE spread across five solver configurations from 36 % to 2 % (docs/mpc.md, 'The admittance sign hold')", 0.0)
    infeasible_tol_n: float = param(0.01, "N", "assumed: a soft step counts as infeasible when its slack exceeds this force", 0.0)
    soft_constraints: bool = param(True, "-", "assumed: the force band carries an exact-penalty slack; false = the band is hard (intersected with the rate limit's reach, so still feasible); state rows (v2 admittance, terminal) are soft either way", choices=(False, True))
    slack_weight: float = param(1e4, "-", "assumed: l-inf exact-penalty weight in normalised cost units (the cost Hessian is scaled to unit max diagonal)", 0.0, lo_open=True)
    integral_clamp_m_s: float = param(0.005, "m s", "§5.3.3 integral clamping against windup (assumed: 5 mm for 1 s)", 0.0)
    solver: str = param("daqp", "-", "QP solver: 'daqp' (dual active set, hot-started across steps) or 'piqp' (interior point, the thesis era's choice in SPEC.md); default from the measurements in docs/mpc.md", choices=SOLVERS)
    daqp_iter_limit: int = param(1000, "-", "assumed: DAQP iteration cap (a capped solve falls back)", 1, 100000)
    daqp_interface: str = param("c", "-", "how DAQP is called: 'c' = its C API directly (pneuarm.control.daqp_c: the same functions on the same data, checked bit for bit against the wrapper once per process; falls back to the wrapper if that check fails), 'python' = daqp.Model (its Python wrapper, about as costly as the solve itself here: docs/mpc.md)", choices=("c", "python"))
    hessian_reg: float = param(1e-10, "-", "SPEC.md (DAQP): added to the diagonal of the QP Hessian normalised to unit max diagonal, for every solver (an input weight R + hessian_reg / cost scale); a DAQP solve that fails on the near-singular R = 0 Hessian is retried once with 1e-7 (mpc_solver_retries; docs/mpc.md)", 0.0, 1e-3)
    eps_abs: float = param(1e-7, "-", "assumed: PIQP absolute tolerance (see docs/mpc.md for the timing/accuracy trade)", 1e-12, 1e-2)
    max_iter: int = param(60, "-", "assumed: PIQP iteration cap, of solver = piqp and of the PIQP rescue of failed DAQP steps (a capped solve falls back)", 1, 1000)
    reuse_preconditioner: bool = param(True, "-", "PIQP 0.7 preconditioner_reuse_on_update (measured in docs/mpc.md)", choices=(False, True))
    use_pressure_force: bool = param(True, "-", "assumed: the estimator measures F from the chamber pressures (eq. 9) besides x", choices=(False, True))
    kf_sigma_x_m: float = param(2e-5, "m", "assumed: position noise the Kalman filter expects", 0.0, lo_open=True)
    kf_sigma_f_n: float = param(1.0, "N", "assumed: noise of the pressure-derived force", 0.0, lo_open=True)
    kf_sigma_d_n_per_s: float = param(2000.0, "N/s^0.5", "assumed: random-walk intensity of the unmodelled force (friction, contact)", 0.0, lo_open=True)
    kf_sigma_u_n: float = param(2.0, "N", "assumed: force-loop model error as input noise", 0.0, lo_open=True)

    def _check(self) -> None:
        if self.kf_sigma_x_m <= 0.0:
            raise ValueError(f"controller.kf_sigma_x_m = {self.kf_sigma_x_m}: must be > 0 m")


class _ImpedanceBoundedMPC(Controller):
    """Shared machinery of ``mpc-v1`` and ``mpc-v2``."""

    output: ClassVar[str] = "force"
    Params: ClassVar[type[ParamSet]] = MPCParams
    dominant: ClassVar[str] = "k_max_n_per_m"
    admittance: ClassVar[bool] = False

    def __init__(self, params: ParamSet | None = None) -> None:
        super().__init__(params)
        hold = self.params.admittance_sign_hold_n
        if hold > 0.0 and not self.admittance:
            raise ValueError(f"controller.admittance_sign_hold_n = {hold}: {self.name} has no "
                             f"admittance rows (mpc-v2 only)")

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        p: MPCParams = self.params
        dt = plant.dt_s
        self.dt = dt
        self.mass = plant.moving_mass_kg
        self.act = actuator_const(plant.actuator)
        self._cascade_friction = self.act._replace(k_tanh=1.0 / p.cascade_smoothing_m_per_s)
        self.u_min, self.u_max = self._force_limits()
        a_c, b_c, e_c = force_loop_model(self.mass, p.omega_n_rad_s, p.zeta,
                                         plant.stiffness_n_per_m)
        self.model = mdl = tracking_model(a_c, b_c, e_c, dt)
        nz, n = mdl.nz, p.horizon
        self.n = n
        q_z = np.zeros((nz, nz))
        q_z[0, 0], q_z[mdl.i_int, mdl.i_int] = p.q_pos, p.q_int
        c_out = np.zeros((2, nz))
        c_out[0, 0], c_out[1, mdl.i_int] = 1.0, 1.0
        q_out = np.diag([p.q_pos, p.q_int])
        r = np.array([[p.r_du]])
        self.k_lqr, self.q_bar = lqr_terminal(mdl.a, mdl.b, q_z, r)
        cons = self._constraints()
        self.cons = {con.name: con for con in cons}
        # offsets o_k = [r_k, D_k]: the reference into the integral row, a force on the cart
        offset_map = np.column_stack([mdl.e_ref, mdl.e_dist[:, 0]])
        settings = QPSettings(solver=p.solver, slack_weight=p.slack_weight, eps_abs=p.eps_abs,
                              eps_rel=min(1e-3, p.eps_abs * 0.1), max_iter=p.max_iter,
                              reuse_preconditioner=p.reuse_preconditioner,
                              daqp_iter_limit=p.daqp_iter_limit, hessian_reg=p.hessian_reg,
                              daqp_direct=p.daqp_interface == "c")
        self.qp = CondensedMPC(mdl.a, mdl.b, c_out, q_out, r, n, -p.du_max_n, p.du_max_n,
                               cons, q_terminal=self.q_bar if p.dual_mode else None,
                               offset_map=offset_map, settings=settings)
        self._soft_groups = [con.name for con in cons if con.soft]
        self.kf = ForceLoopKalman(self.mass, p.omega_n_rad_s, p.zeta, dt,
                                  sigma_x_m=p.kf_sigma_x_m, sigma_f_n=p.kf_sigma_f_n,
                                  sigma_d_n_per_s=p.kf_sigma_d_n_per_s, sigma_u_n=p.kf_sigma_u_n,
                                  measure_force=p.use_pressure_force)
        self._buffers()
        self._bind()

    def _force_limits(self) -> tuple[float, float]:
        """(u_min, u_max), N: §5.3.2's supply limits or +-``f_max_n``."""
        p: MPCParams = self.params
        c = self.act
        if p.force_limit == "supply":  # §5.3.2
            ring = c.p_atm * (c.area_a - c.area_b)
            return (c.p_e * c.area_a - c.p_s * c.area_b - ring,
                    c.p_s * c.area_a - c.p_e * c.area_b - ring)
        return -p.f_max_n, p.f_max_n

    def _constraints(self) -> list[StageConstraint]:
        """The QP's stage constraints: the force limits (hard), the force band (eq. 65), v2's
        admittance rows (eq. 67), the dual mode's terminal rows (eqs. 71-72); ``k_u``,
        ``k_x`` (0 without dual mode) and the impedance row ``_z_row``."""
        p: MPCParams = self.params
        mdl, n = self.model, self.n
        f_u = np.eye(mdl.nz)[mdl.i_u][None, :]
        one = np.ones((1, 1))
        # §5.3.2: the force limits are hard; they always contain the current input.
        cons = [StageConstraint("limit", f_u, one, np.arange(n), soft=False),
                StageConstraint("band", f_u, one, np.arange(n), soft=p.soft_constraints,
                                weight=BAND_PRIORITY)]
        # Impedance of the predicted error, as a row on z plus a reference term (eq. 67).
        self._z_row = np.zeros(mdl.nz)
        self._z_row[0] = p.k_max_n_per_m
        self._z_row[1] = p.b_max_ns_per_m
        self._z_row[2] = p.m_max_kg / self.mass
        if self.admittance:
            cons.append(self._admittance_rows(f_u))
        self.k_u = self.k_x = 0
        if p.dual_mode:
            cons += self._terminal_rows()
        return cons

    def _admittance_rows(self, f_u: np.ndarray) -> StageConstraint:
        """v2's admittance rows on steps 1..N-1 (eq. 67) and the map ``_psi_map`` of the
        horizon's reference samples to their reference terms psi_k, with its buffers."""
        p: MPCParams = self.params
        n, dt = self.n, self.dt
        steps = np.arange(1, n)
        # rows a1 = u + Z z, a2 = u - Z z; |u| <= sigma (psi - Z z) bounds one side of each
        fz = np.vstack([f_u[0] + self._z_row, f_u[0] - self._z_row])
        con = StageConstraint("admittance", fz, np.ones((2, 1)), steps, soft=True)
        # psi_k = K r_k + B rd_k + M rdd_k from the horizon's reference samples (central
        # differences; sample j of the reference vector is step j - 1)
        psi = np.zeros((n - 1, n + 4))
        kk, bb, mm = p.k_max_n_per_m, p.b_max_ns_per_m, p.m_max_kg
        for i, k in enumerate(steps):
            psi[i, k + 1] += kk - 2.0 * mm / dt**2
            psi[i, k + 2] += bb / (2.0 * dt) + mm / dt**2
            psi[i, k] += -bb / (2.0 * dt) + mm / dt**2
        self._psi_map = psi
        self._psi = np.zeros(n - 1)
        self._ze = np.zeros(n - 1)
        self._sig = np.zeros(n - 1)  # each stage's sign of the last step (0: none yet)
        return con

    def _terminal_rows(self) -> list[StageConstraint]:
        """The dual mode's terminal rows at step N (eqs. 71-72): the mode-2 Δu over k_u + 1
        steps and F1, F_d inside the force band over k_x steps (``dual_mode_horizons``)."""
        mdl, n = self.model, self.n
        self.k_u, self.k_x = self.dual_mode_horizons()
        phi = mdl.a + mdl.b @ self.k_lqr
        sel_du = np.vstack([self.k_lqr @ np.linalg.matrix_power(phi, i)
                            for i in range(self.k_u + 1)])
        sel = np.zeros((2, mdl.nz))
        sel[0, 2], sel[1, mdl.i_u] = 1.0, 1.0  # F1 and F_d stay inside the force band
        sel_x = np.vstack([sel @ np.linalg.matrix_power(phi, i)
                           for i in range(1, self.k_x + 1)])
        return [StageConstraint("terminal_du", sel_du, np.zeros((self.k_u + 1, 1)),
                                np.array([n]), soft=True),
                StageConstraint("terminal_x", sel_x, np.zeros((sel_x.shape[0], 1)),
                                np.array([n]), soft=True)]

    def _buffers(self) -> None:
        """The step's arrays (state, counters, io, the reference's samples), the plan, the
        diagnostics' keys and the run's counters, zeroed."""
        n, nz, qp, p = self.n, self.model.nz, self.qp, self.params
        self._t_idx = self.dt * np.arange(-1, n + 3)  # reference samples at steps -1..N+2
        self._t_buf = np.zeros(n + 4)
        self._off_dist = qp.offsets[:, 1]
        self._reach_up = p.du_max_n * np.arange(n)  # what the rate bound reaches after step 0
        self._st = np.zeros(7)  # e_I, u_prev (without the additive compensation), the force
        # reference last sent, has a plan, the plan's age, started, a cold next compiled
        # solve: see the S_* indices
        self._cnt = np.zeros(C_SOFT + len(self._soft_groups), np.int64)
        self._io = np.zeros(IO_SIZE)
        self._r = np.zeros(n + 4)  # the reference at steps -1..N+2
        self._ref: Reference | None = None  # the reference of the last step, its compiled
        self._spec, self._ref_py = np.zeros(0), True  # form (empty: none), evaluated in Python
        self._slack_idx = np.array([qp.slack_index(g) for g in self._soft_groups], dtype=np.intp)
        self._diag_active = ["active_" + name for name in qp.group_names]  # diagnostics' keys
        self._diag_slack = [("slack_" + g, int(j)) for g, j in zip(self._soft_groups,
                                                                    self._slack_idx)]
        self.prev_v = np.zeros(n)
        self.prev_z = np.zeros((n + 1, nz))
        self.n_fallback = self.n_solver_fail = self.n_retries = self.n_rescues = 0
        self.solve_us: list[float] = []
        self.kernel_us: list[float] = []  # the lean kernel's time of the steps it made whole
        self._last_t = math.nan
        self._fallback_kind = ""
        self._d_fric: np.ndarray | None = None

    # The state and counters the compiled step keeps in ``_st`` / ``_cnt``.
    e_int = property(lambda self: float(self._st[S_E_INT]),
                     lambda self, v: self._st.__setitem__(S_E_INT, v), doc="integral error, m s")
    u_prev = property(lambda self: float(self._st[S_U_PREV]),
                      lambda self, v: self._st.__setitem__(S_U_PREV, v),
                      doc="the MPC's input state (without the additive compensation), N")
    f_applied = property(lambda self: float(self._st[S_F_APPLIED]),
                         lambda self, v: self._st.__setitem__(S_F_APPLIED, v),
                         doc="the force reference last sent to the plant, N")
    has_plan = property(lambda self: bool(self._st[S_HAS_PLAN]))
    plan_age = property(lambda self: int(self._st[S_PLAN_AGE]))
    n_steps = property(lambda self: int(self._cnt[C_STEPS]))
    n_infeasible = property(lambda self: int(self._cnt[C_INFEASIBLE]))
    n_band_violation = property(lambda self: int(self._cnt[C_BAND_VIOLATION]))
    n_band_unreachable = property(lambda self: int(self._cnt[C_BAND_UNREACHABLE]))

    @property
    def n_soft(self) -> dict[str, int]:
        """Steps whose slack of each soft group exceeded ``infeasible_tol_n``."""
        return {g: int(self._cnt[C_SOFT + j]) for j, g in enumerate(self._soft_groups)}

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
    def _friction_on_cart(self, v: np.ndarray) -> np.ndarray:
        """Force of friction on the cart over the horizon, N (opposes v; eq. 12 with the
        cascade's smoothing, ``cascade_smoothing_m_per_s``)."""
        c = self._cascade_friction
        fric = stribeck_tanh.py_func  # eq. 12 itself; numba's dispatch costs more here
        return np.array([-fric(vi, c.f_c, c.f_s, c.v_s, c.fric_i, c.k_tanh, c.c_v)
                         for vi in v.tolist()])

    def _bind(self) -> None:
        """The step's constants and the struct of the arrays its kernels work on (after
        reset, and after update_plant restored the state and plan arrays)."""
        p: MPCParams = self.params
        n, qp, c = self.n, self.qp, self.act
        par = np.zeros(PAR_SIZE)
        par[:P_TOL + 1] = (self.dt, p.integral_clamp_m_s, p.k_max_n_per_m, p.b_max_ns_per_m,
                           p.m_max_kg, self.mass, self.u_min, self.u_max, p.infeasible_tol_n)
        par[P_AREA_A:P_P_ATM + 1] = c.area_a, c.area_b, c.p_atm
        par[P_PRESSURE_FORCE] = p.use_pressure_force
        par[P_DIST_MODE] = 2 if p.disturbance_model == "estimate" else \
            1 if p.friction == "cascaded" else 0
        par[P_FRICTION] = ("none", "additive", "cascaded").index(p.friction)
        par[P_FRIC_REF_VEL] = p.friction_velocity == "reference"
        par[P_F_C:P_C_V + 1] = c.f_c, c.f_s, c.v_s, c.fric_i, c.k_tanh, c.c_v
        par[P_INF], par[P_ADM] = qp.inf, self.admittance
        par[P_ADM_HOLD] = p.admittance_sign_hold_n
        self._par = par
        self._fixed_rate = p.rate_limit == "fixed"
        if self._fixed_rate:
            self._io[I_DU_LO], self._io[I_DU_HI] = -p.du_max_n, p.du_max_n
        self._plan_dt = self.dt * np.arange(n + 1)
        self._lean = not p.dual_mode and p.friction != "cascaded"
        kf, band, limit = self.kf, self.cons["band"], self.cons["limit"]
        e1, e2 = np.zeros(1), np.zeros((1, 1))
        if self.admittance:
            con = self.cons["admittance"]
            # signs from the shifted previous plan z_1..z_{N-1}, else from the affine prediction
            adm = dict(adm_lo=con.lo, adm_hi=con.hi, psi_map=self._psi_map,
                       prev_rows=self.prev_z[2:n + 1], aff_rows=qp.z_aff.reshape(n + 1, -1)[1:n],
                       z_row=self._z_row, psi=self._psi, ze=self._ze, sig=self._sig)
        else:  # placeholders
            adm = dict(adm_lo=e1, adm_hi=e1, psi_map=e2, prev_rows=e2, aff_rows=e2, z_row=e1,
                       psi=e1, ze=e1, sig=e1)
        d = qp.direct
        if d is not None:
            work, prob, res, res_i32, x, ts = d.handle
            daqp = dict(daqp=np.array([work, prob, res], np.int64), res_i32=res_i32, x=x, ts=ts)
        else:  # before DAQP's C model is set up (its first solve): placeholders
            daqp = dict(daqp=np.zeros(3, np.int64), res_i32=np.zeros(1, np.int32), x=e1,
                        ts=np.zeros(4, np.int64))
        self._k_direct = d
        fused, w, out, lohi, g2, table, gather, bounds = qp.kernel_data()
        gv_d, act_starts, act_slack, act_g, act_out = qp.active_data()
        self._k = new_step_data(StepArrays(
            io=self._io, st=self._st, cnt=self._cnt, par=par, kf_m=kf.step_map, kf_w=kf.work,
            kf_next=kf.next_state, spec=self._spec, t_idx=self._t_idx, r=self._r, z0=qp.z0,
            offsets=qp.offsets, y_ref=qp.y_ref, w=w, band_lo=band.lo, band_hi=band.hi,
            lim_lo=limit.lo, lim_hi=limit.hi, reach_up=self._reach_up, lohi=lohi, fused=fused,
            out=out, g2=g2, table=table, gather=gather, bounds=bounds, y=qp.y, su=qp.su,
            z_aff=qp.z_aff, z=qp.z.reshape(-1), slack_idx=self._slack_idx, prev_v=self.prev_v,
            prev_z=self.prev_z.reshape(-1), gv_d=gv_d, act_starts=act_starts,
            act_slack=act_slack, act_g=act_g, act_out=act_out, **adm, **daqp))

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        qp, io = self.qp, self._io
        io[I_X], io[I_PA], io[I_PB], io[I_V], io[I_F] = y.x_m, y.p_a_pa, y.p_b_pa, \
            y.v_m_per_s, y.f_n
        io[I_T], io[I_KF] = t, 1.0
        if ref is not self._ref:
            self._set_reference(ref)
        if self._ref_py:  # a reference without a compiled form (else the kernels evaluate it)
            np.add(self._t_idx, t, out=self._t_buf)
            self._r[:] = ref(self._t_buf)  # steps -1..N+2
            io[I_R0], io[I_RD0], io[I_RDD0] = ref.derivatives(t)
        self._last_t = t
        self._d_fric = None
        if not self._fixed_rate:  # the valve's reach from the current state (App. B.1)
            estimate(self._k)  # before the valve's reach is computed from it
            v_est = y.v_m_per_s if math.isfinite(y.v_m_per_s) else self.kf.state.item(1)
            du_lo, du_hi = self.du_bounds = self._model_rate_bounds(y, v_est,
                                                                    self.kf.state.item(3))
            io[I_DU_LO], io[I_DU_HI] = du_lo, du_hi
            qp.set_input_bounds(0, du_lo, du_hi)
        d = qp.direct
        if d is not None and self._lean:  # the whole step in one compiled call
            if d is not self._k_direct:
                self._bind()  # DAQP's C model was set up by the first solve
            fresh = d.fresh
            if lean_step(self._k, fresh, qp.cold):
                if fresh:
                    d.fresh = False
                qp.book_direct(int(io[O_FLAG]), int(io[O_ITERS]), io[O_SOLVE_US], io[O_SMAX])
                self.solve_us.append(io[O_SOLVE_US])
                self.kernel_us.append(io[O_KERNEL_US])
                self._fallback_kind = ""
                return io[O_F]
            return self.finish_compiled(t)  # the retry and rescue, then the fallback
        ok, total_us = self._solve()
        return self._conclude(ok, total_us)

    def finish_compiled(self, t: float) -> float:
        """The rest of a step at ``t`` whose compiled solve failed or was not finite (here,
        or in the compiled ticks: ``mpc_compiled_step``): DAQP's retry and PIQP's rescue
        (``CondensedMPC.finish_direct``), else the fallback; the force reference."""
        io = self._io
        self._last_t, self._d_fric = t, None
        ok = self.qp.finish_direct(int(io[O_FLAG]), int(io[O_ITERS]), io[O_SOLVE_US],
                                   bool(io[O_FINITE]), io[O_SMAX])
        return self._conclude(ok, self.qp.solve_us)

    def _conclude(self, ok: bool, total_us: float) -> float:
        """A step's bookkeeping after a solve that was not the lean kernel's success, then
        the fallback if it failed and :func:`finish`; the force reference."""
        qp, io = self.qp, self._io
        self.n_retries += qp.retried
        self.n_rescues += qp.rescued
        self.solve_us.append(total_us)
        io[O_SOLVE_US] = total_us
        dv, fallback, infeasible = 0.0, "", False
        if ok:
            io[O_SMAX] = qp.max_slack()
        else:
            dv, fallback, infeasible = self._fallback(io[I_R0], io[I_RD0], io[I_RDD0])
        self._fallback_kind = fallback
        return finish(self._k, ok, dv, bool(fallback), infeasible)

    # ----------------------------------------------------------------------------------------
    # Stepped in the compiled ticks (pneuarm.control.base: the compiled step)
    def compiled_step(self) -> CompiledStep | None:
        """The struct of the lean kernel (``mpc_compiled_step``) when it can step now: its
        configuration (DAQP's C API, no dual mode, no cascade, fixed rate bound), its C model
        set up and solved once, the reference the last step's and compiled."""
        d = self.qp.direct
        if not (self._lean and self._fixed_rate and d is not None and d is self._k_direct
                and not d.fresh and self._ref is not None and not self._ref_py):
            return None
        self._st[S_COLD] = self.qp.cold
        return CompiledStep(self._k, IO_SIZE + len(self._diag_active) + len(self.qp.y)
                            + self.qp.z.size)

    def stiffness_bound(self) -> float:
        return float(self.params.k_max_n_per_m)

    def set_stiffness_bound(self, k_max: float) -> None:
        self.set_bounds(k_max_n_per_m=k_max)

    def update_params(self, **changes: Any) -> None:
        """New bounds during a run (``set_bounds``); other parameters cannot change mid-run."""
        self.set_bounds(**changes)

    def book_compiled(self, rows: np.ndarray, keep_diagnostics: bool) -> list[dict[str, Any]]:
        """Book the successful steps the compiled ticks made (one ``diagnostics_row`` each,
        in order): their solve times, the QP's status after the last (``book_direct``) and,
        with ``keep_diagnostics``, each step's ``diagnostics()``."""
        a = D_IO + IO_SIZE
        n_act, n_y = len(self._diag_active), len(self.qp.y)
        io_rows = rows[:, D_IO:a]
        self.solve_us.extend(io_rows[:, O_SOLVE_US].tolist())
        self.kernel_us.extend(io_rows[:, O_KERNEL_US].tolist())
        last = io_rows[-1]
        self.qp.book_direct(int(last[O_FLAG]), int(last[O_ITERS]), last[O_SOLVE_US], last[O_SMAX])
        self._last_t, self._d_fric, self._fallback_kind = float(rows[-1, D_T]), None, ""
        if not keep_diagnostics:
            return []
        out = []
        z_all = rows[:, a + n_act + n_y:].reshape(len(rows), self.n + 1, -1)
        iu = self.model.i_u
        for r, act, y, z in zip(rows.tolist(), rows[:, a:a + n_act].tolist(),
                                rows[:, a + n_act:a + n_act + n_y].tolist(), z_all):
            io = r[D_IO:a]
            flag = int(io[O_FLAG])
            d = dict(solve_us=io[O_SOLVE_US],
                     status=DAQP_STATUS.get(flag) or f"DAQP_{flag}", iterations=int(io[O_ITERS]),
                     infeasible=bool(io[O_INFEASIBLE]), fallback="", f_band_n=io[O_BAND],
                     u_mpc_n=io[O_U], f_friction_comp_n=io[O_COMP], v_est_m_per_s=io[O_VHAT],
                     d_est_n=io[O_DHAT])
            for key, flag_j in zip(self._diag_active, act):
                d[key] = flag_j != 0.0
            for key, j in self._diag_slack:
                d[key] = y[j]
            d["plan_x_m"] = z[:, 0].copy()
            d["plan_u_n"] = z[1:, iu].copy()
            d["plan_t_s"] = r[D_T] + self._plan_dt
            out.append(d)
        return out

    def _set_reference(self, ref: Reference) -> None:
        """Evaluate ``ref`` in the kernels if it has a compiled form (the built-in references
        of pneuarm.references: the same numbers, bit for bit), else in Python."""
        spec = kernel_spec(ref)
        self._ref, self._ref_py = ref, spec is None
        spec = np.zeros(0) if spec is None else spec
        if spec.shape == self._spec.shape:
            self._spec[:] = spec
        else:
            self._spec = spec
            self._bind()

    def _solve(self) -> tuple[bool, float]:
        """The QP of a step the lean kernel does not cover (dual mode, the cascade, PIQP,
        ``daqp.Model``, the first DAQP solve), formed and solved; returns (ok, solve µs)."""
        p: MPCParams = self.params
        qp, io, r = self.qp, self._io, self._r
        if p.dual_mode:  # the terminal rows need the band before the QP data is formed
            prepare_step(self._k)
            self._set_terminal(r, io[O_LO], io[O_HI])
            qp.build()
            if self.admittance:
                admittance(self._k)
            bounds_ready = False
        else:
            prepare_qp(self._k)
            bounds_ready = True
        if p.friction != "cascaded":
            return qp.solve(bounds_ready), qp.solve_us
        # Cascaded friction compensation: solved twice (§5.4.1), the second time with the
        # first solution's friction forces over the horizon as the disturbance D_k (eq. 77).
        n, total_us = self.n, 0.0
        if p.cascade_guess == "shifted" and self.has_plan:
            v_pred = np.r_[self.prev_z[2:n + 1, 1], self.prev_z[n, 1]]
        else:
            qp.solve(bounds_ready)
            total_us = qp.solve_us
            v_pred = qp.z[:n, 1] if qp.ok else np.full(n, io[O_VHAT])
        self._d_fric = self._friction_on_cart(v_pred)
        self._off_dist[:] = self._d_fric  # eq. 77: D_k
        if self._par[P_DIST_MODE] == 2.0:
            self._off_dist += io[O_DHAT]
        qp.build()
        ok = qp.solve()
        return ok, total_us + qp.solve_us

    def _fallback(self, r0: float, rd0: float, rdd0: float) -> tuple[float, str, bool]:
        """Δu of a step the solver failed: the shifted previous plan, else the saturated
        mode-2 LQR (eq. 68); returns (Δu, which, solver called the QP infeasible)."""
        p: MPCParams = self.params
        qp = self.qp
        infeasible = qp.infeasible
        self.n_solver_fail += 0 if infeasible else 1
        self._st[S_PLAN_AGE] += 1.0
        self.n_fallback += 1
        if self.has_plan and self.plan_age < self.n:  # shifted previous plan
            return float(self.prev_v[self.plan_age]), "shifted_plan", infeasible
        z_ref = np.array([r0, rd0, self.mass * rdd0, 0.0, 0.0, self.mass * rdd0])
        dv = float(np.clip(self.k_lqr @ (qp.z0 - z_ref), -p.du_max_n, p.du_max_n)[0])
        return dv, "lqr", infeasible

    def _set_terminal(self, r: np.ndarray, lo: float, hi: float) -> None:
        """Terminal reference state and constraints at N (eqs. 71-72); r holds steps -1..N+2."""
        n, m, dt = self.n, self.mass, self.dt
        rd_n = (r[n + 2] - r[n]) / (2.0 * dt)
        rdd = (r[n - 1:n + 2] - 2.0 * r[n:n + 3] + r[n + 1:n + 4]) / dt**2  # steps N-1..N+1
        jerk = (rdd[2] - rdd[0]) / (2.0 * dt)
        z_ref = np.array([r[n + 1], rd_n, m * rdd[1], m * jerk, 0.0, m * rdd[1]])
        self.qp.z_ref_terminal[:] = z_ref
        du = self.params.du_max_n
        con = self.cons["terminal_du"]
        off = con.f_z @ z_ref
        con.lo[:], con.hi[:] = -du + off, du + off
        con = self.cons["terminal_x"]
        # sel Phi^i (z - z_ref) + sel z_ref within the band:
        shift = con.f_z @ z_ref - np.tile([z_ref[2], z_ref[5]], self.k_x)
        con.lo[:] = np.tile([lo, lo], self.k_x) + shift
        con.hi[:] = np.tile([hi, hi], self.k_x) + shift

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
        else:
            self._bind()

    def update_plant(self, plant: PlantInfo) -> None:
        """Set the QP up again for a changed plant model (e.g. an arm joint's inertia from
        Pinocchio, LTV), keeping the estimator, integral, plan and counters."""
        keep = ("kf", "_st", "_cnt", "_io", "_r", "_ref", "_spec", "_ref_py", "prev_v", "prev_z",
                "n_fallback", "n_solver_fail", "n_retries", "n_rescues", "solve_us", "kernel_us",
                "_last_t", "_fallback_kind") + (("_sig",) if self.admittance else ())
        saved = {k: getattr(self, k) for k in keep}
        self.reset(plant)
        for k, v in saved.items():
            setattr(self, k, v)
        self._bind()  # the kernels' views of the restored plan

    def diagnostics(self) -> dict[str, Any]:
        """The last step's solve, band, estimates and plan (built on request, not per step)."""
        if math.isnan(self._last_t):
            return {}
        qp, io = self.qp, self._io.tolist()
        ok = qp.ok
        d = dict(solve_us=io[O_SOLVE_US], status=qp.status, iterations=qp.iterations,
                 infeasible=bool(io[O_INFEASIBLE]), fallback=self._fallback_kind,
                 f_band_n=io[O_BAND], u_mpc_n=io[O_U], f_friction_comp_n=io[O_COMP],
                 v_est_m_per_s=io[O_VHAT], d_est_n=io[O_DHAT])
        for key, act in zip(self._diag_active, qp.active_flags()):
            d[key] = act and ok
        y = qp.y.tolist()
        for key, j in self._diag_slack:
            d[key] = y[j] if ok else math.nan
        if ok:
            z = qp.z
            d["plan_x_m"] = z[:, 0].copy()
            d["plan_u_n"] = z[1:, self.model.i_u].copy()
        else:
            d["plan_x_m"] = np.full(self.n + 1, math.nan)
            d["plan_u_n"] = np.full(self.n, math.nan)
        d["plan_t_s"] = self._last_t + self._plan_dt
        if self._d_fric is not None:
            d["plan_friction_n"] = self._d_fric
        return d

    def run_metrics(self) -> dict[str, Any]:
        s = np.asarray(self.solve_us) if self.solve_us else np.zeros(1)
        counts = dict(mpc_steps=self.n_steps, mpc_infeasible_steps=self.n_infeasible,
                      mpc_fallback_steps=self.n_fallback, mpc_solver_failures=self.n_solver_fail,
                      mpc_band_violation_steps=self.n_band_violation,
                      mpc_band_unreachable_steps=self.n_band_unreachable,
                      mpc_solver_retries=self.n_retries, mpc_solver_rescues=self.n_rescues,
                      mpc_k_u=self.k_u, mpc_k_x=self.k_x,
                      **{f"mpc_slack_steps_{k}": v for k, v in self.n_soft.items()})
        # plain ints: the counters add numpy booleans (a comparison of numpy floats), and the
        # metrics go to JSON
        out: dict[str, Any] = {k: int(v) for k, v in counts.items()}
        out.update(mpc_solve_us_median=float(np.median(s)), mpc_solve_us_p99=float(np.percentile(s, 99)))
        kern = np.asarray(self.kernel_us) if self.kernel_us else np.zeros(1)
        out.update(mpc_kernel_us_median=float(np.median(kern)),
                   mpc_kernel_us_p99=float(np.percentile(kern, 99)))
        return out


@register("mpc-v1")
class MPCv1(_ImpedanceBoundedMPC):
    """MPC with the impedance constraint of eq. 65 (§5.3.3): |F_d| <= |Z_max e|_{t0}."""

    admittance: ClassVar[bool] = False


@register("mpc-v2")
class MPCv2(_ImpedanceBoundedMPC):
    """MPC with the admittance constraint over the horizon (§5.3.4, eq. 67)."""

    admittance: ClassVar[bool] = True
