"""Linear MPC machinery: models, discretisation, condensed QP, PIQP wrapper, dual-mode sets.

Everything here is plant-agnostic: a discrete linear model ``z+ = A z + B v + d_k`` with a known
offset sequence ``d_k`` (reference terms, predicted disturbances D_k of eq. 77), a horizon, output
weights and stage constraints ``lo_k <= F_z z_k + F_v v_k <= hi_k``. The 1-DoF testbed MPC
(:mod:`pneuarm.control.mpc`) and, later, one MPC per arm joint build on :class:`CondensedMPC`.

The QP is *condensed* (decision = the input sequence plus one exact-penalty slack per soft
constraint group): with N_p = 15 and one input it has 15-18 variables, which PIQP's dense
backend solves faster than the ~100-variable sparse form (measured: docs/mpc.md). Every matrix
that does not depend on the measured state or the reference is built once in ``__init__``; a
step is a few matrix-vector products, a PIQP ``update`` and a ``solve``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import piqp
import scipy.linalg as sla
from scipy.optimize import linprog


# --------------------------------------------------------------------------------------------
# Models
# --------------------------------------------------------------------------------------------
def zoh_discretize(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation by the augmented matrix exponential (§5.3.1, eqs. 62-64).

    Parameters
    ----------
    a, b : continuous-time state and input matrices (n x n, n x m).
    dt_s : sampling period, s.

    Returns
    -------
    G, H : discrete ``x_{k+1} = G x_k + H u_k`` (eq. 64).
    """
    a = np.atleast_2d(np.asarray(a, float))
    b = np.asarray(b, float).reshape(a.shape[0], -1)
    if not dt_s > 0.0:
        raise ValueError(f"dt_s = {dt_s!r}: must be > 0 s")
    n, m = b.shape
    phi = np.zeros((n + m, n + m))  # eq. 62
    phi[:n, :n] = a
    phi[:n, n:] = b
    big = sla.expm(phi * dt_s)  # eq. 63
    return big[:n, :n], big[:n, n:]


def force_loop_model(mass_kg: float, omega_n_rad_s: float, zeta: float,
                     stiffness_n_per_m: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous model of the force-loop-closed actuator (§5.3.1, eqs. 60-61).

    State ``[x1 (m), x2 (m/s), F1 (N), F2 (N/s)]``, input the force reference F_d (N). The third
    matrix maps a force disturbance (friction, N, the D term of eq. 60) into the velocity row.
    ``stiffness_n_per_m`` adds a load stiffness x_ddot = (K x + F)/m: the gravity stiffness
    K(g, x) of an arm joint's angular model (§6.3.1, eq. 105), in joint units (N m/rad).

    Returns
    -------
    A (4x4), B (4x1), E (4x1).
    """
    for name, val in (("mass_kg", mass_kg), ("omega_n_rad_s", omega_n_rad_s)):
        if not val > 0.0:
            raise ValueError(f"{name} = {val!r}: must be > 0")
    if not zeta >= 0.0:
        raise ValueError(f"zeta = {zeta!r}: must be >= 0")
    wn2 = omega_n_rad_s**2
    a = np.array([[0.0, 1.0, 0.0, 0.0],
                  [stiffness_n_per_m / mass_kg, 0.0, 1.0 / mass_kg, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, 0.0, -wn2, -2.0 * zeta * omega_n_rad_s]])
    b = np.array([[0.0], [0.0], [0.0], [wn2]])
    e = np.array([[0.0], [1.0 / mass_kg], [0.0], [0.0]])
    return a, b, e


@dataclass(frozen=True)
class TrackingModel:
    """Discrete tracking model in velocity form with integral error (§5.3.5.2, eqs. 73-74).

    Augmented state ``z = [x (n), e_I, u_prev]`` with ``e_I`` the integral of the tracking error
    ``r - C_pos x`` (§5.3.3, eq. 66) and ``u_prev`` the input applied at the previous step; the
    decision is ``v = Δu``, so the input applied at step k is ``u_k = u_prev,k + v_k``:

        x_{k+1}    = G x_k + H (u_prev,k + v_k) + E_d D_k
        e_I,{k+1}  = e_I,k + dt (r_k - C_pos x_k)
        u_prev,k+1 = u_prev,k + v_k

    (eq. 74 as printed, ``H_hat = [0; 1]``, delays the input one period; this form applies Δu
    within the period, as the continuous-rate model of the App. B.2 script does.)
    """

    a: np.ndarray  # nz x nz
    b: np.ndarray  # nz x 1 (effect of v)
    e_ref: np.ndarray  # nz: offset per unit reference (dt in the e_I row)
    e_dist: np.ndarray  # nz x nd: offset per unit disturbance force D_k
    dt_s: float
    n_plant: int
    pos_index: int = 0

    @property
    def nz(self) -> int:
        return self.a.shape[0]

    @property
    def i_int(self) -> int:
        """Index of the integral-error state."""
        return self.n_plant

    @property
    def i_u(self) -> int:
        """Index of the previous-input state."""
        return self.n_plant + 1


def tracking_model(a_c: np.ndarray, b_c: np.ndarray, e_c: np.ndarray, dt_s: float,
                   pos_index: int = 0) -> TrackingModel:
    """Discretise (eqs. 62-64) and augment (eqs. 73-74) a continuous plant for tracking MPC."""
    g, h = zoh_discretize(a_c, b_c, dt_s)
    _, hd = zoh_discretize(a_c, e_c, dt_s)
    n = g.shape[0]
    nz = n + 2
    a = np.zeros((nz, nz))
    a[:n, :n] = g
    a[:n, n + 1] = h[:, 0]
    a[n, :n] = -dt_s * np.eye(n)[pos_index]
    a[n, n] = 1.0
    a[n + 1, n + 1] = 1.0
    b = np.zeros((nz, 1))
    b[:n, 0] = h[:, 0]
    b[n + 1, 0] = 1.0
    e_ref = np.zeros(nz)
    e_ref[n] = dt_s
    e_dist = np.zeros((nz, hd.shape[1]))
    e_dist[:n] = hd
    return TrackingModel(a=a, b=b, e_ref=e_ref, e_dist=e_dist, dt_s=dt_s, n_plant=n,
                         pos_index=pos_index)


# --------------------------------------------------------------------------------------------
# Dual mode (§5.3.5): terminal cost and terminal-constraint horizons
# --------------------------------------------------------------------------------------------
def lqr_terminal(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Mode-2 LQ law ``v = K z`` and terminal weight Q_bar (§5.3.5.1, eqs. 68-70).

    Q_bar solves the DARE; it equals the solution of the Lyapunov equation of eq. 70 for the
    optimal K (checked in the tests). R may be zero if ``B' Q_bar B > 0`` (as in App. B.2).

    Returns
    -------
    K (m x n, sign convention u = K z), Q_bar (n x n).
    """
    r = np.atleast_2d(np.asarray(r, float))
    qbar = sla.solve_discrete_are(a, b, q, r)
    k = -np.linalg.solve(r + b.T @ qbar @ b, b.T @ qbar @ a)
    return k, 0.5 * (qbar + qbar.T)


def terminal_horizon(phi: np.ndarray, sel: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     box: np.ndarray, k_max: int = 10) -> tuple[int, list[np.ndarray]]:
    """Constraint-checking horizon of the mode-2 closed loop by linear programs (eqs. 71-72).

    Find the least k such that, for every x with ``|x| <= box`` that satisfies
    ``lo <= sel Phi^i x <= hi`` for i = 0..k-1, also ``lo <= sel Phi^k x <= hi`` (each row's
    max and min by one LP each, as the App. B.2 script does with ``linprog``).

    Returns
    -------
    k : the horizon (number of constrained mode-2 steps); ``k_max`` if not reached.
    extremes : per k tried, the array of (max, min) of each row.
    """
    sel = np.atleast_2d(sel)
    bounds = [(-b, b) for b in box]
    extremes = []
    for k in range(1, k_max + 1):
        a_ub = np.vstack([sel @ np.linalg.matrix_power(phi, i) for i in range(k)])
        b_hi = np.tile(hi, k)
        b_lo = np.tile(lo, k)
        rows = []
        ok = True
        for j in range(sel.shape[0]):
            f = sel[j] @ np.linalg.matrix_power(phi, k)
            res_max = linprog(-f, A_ub=np.vstack([a_ub, -a_ub]), b_ub=np.r_[b_hi, -b_lo],
                              bounds=bounds, method="highs")
            res_min = linprog(f, A_ub=np.vstack([a_ub, -a_ub]), b_ub=np.r_[b_hi, -b_lo],
                              bounds=bounds, method="highs")
            vmax, vmin = -res_max.fun, res_min.fun
            rows.append((vmax, vmin))
            tol = 1e-9 * max(1.0, abs(hi[j]), abs(lo[j]))
            ok &= bool(vmax <= hi[j] + tol and vmin >= lo[j] - tol)
        extremes.append(np.array(rows))
        if ok:
            return k, extremes
    return k_max, extremes


# --------------------------------------------------------------------------------------------
# Condensed QP
# --------------------------------------------------------------------------------------------
@dataclass
class StageConstraint:
    """``lo_k <= F_z z_k + F_v v_k <= hi_k`` on the steps ``steps`` (0..N; v_N := 0).

    Bounds ``lo``/``hi`` (one entry per row, rows ordered step-major) are written before each
    :meth:`CondensedMPC.build`; ``soft`` groups share one exact-penalty (l-infinity) slack
    s >= 0: ``lo - s <= g <= hi + s``. A ``one_sided`` group is ``sign * g <= hi`` only, with
    a per-row ``sign`` (+-1) that may change every step (the rows of G are re-signed and PIQP
    gets the new G): this is how a constraint whose active side switches (eq. 67) stays one
    row per condition without rows unbounded on both sides.
    """

    name: str
    f_z: np.ndarray  # r x nz
    f_v: np.ndarray  # r x nv
    steps: np.ndarray  # step indices
    soft: bool = True
    one_sided: bool = False
    lo: np.ndarray = field(default=None)  # len(steps)*r, current bounds
    hi: np.ndarray = field(default=None)
    sign: np.ndarray = field(default=None)


@dataclass
class SolveResult:
    """One MPC solve: status, inputs, predicted states, slacks, timing."""

    status: str
    v: np.ndarray  # N x nv decision (Δu)
    z: np.ndarray  # (N+1) x nz predicted augmented states
    slack: dict[str, float]
    active: dict[str, bool]
    solve_us: float
    iterations: int


class CondensedMPC:
    """Finite-horizon linear MPC as a condensed QP solved by PIQP (dense), set up once.

    Model ``z_{k+1} = A z_k + B v_k + d_k``; cost
    ``sum_{k=1..N} |y_k - y_ref,k|^2_Qy + sum_{k=0..N-1} |v_k|^2_R + |z_N - z_ref,N|^2_Qbar``
    with ``y = C z``; box ``v_min <= v_k <= v_max`` (hard) and stage constraints (soft or hard).

    Parameters
    ----------
    a, b : discrete model (nz x nz, nz x nv).
    c_out, q_out : output map (ny x nz) and its weight (ny x ny).
    r : input weight (nv x nv), may be zero.
    horizon : N_p = N_c.
    v_min, v_max : input (Δu) box.
    constraints : stage constraints.
    q_terminal : terminal weight Q_bar (nz x nz) or None.
    slack_weight : linear exact-penalty weight per unit slack (in normalised cost units; the
        cost is scaled so its Hessian has unit max diagonal); a small quadratic term
        ``slack_weight * 1e-3`` keeps the problem strictly convex in s.
    eps_abs, eps_rel, max_iter, reuse_preconditioner : PIQP settings.
    """

    def __init__(self, a, b, c_out, q_out, r, horizon: int, v_min, v_max,
                 constraints: list[StageConstraint] | None = None, q_terminal=None,
                 slack_weight: float = 1e4, eps_abs: float = 1e-7, eps_rel: float = 1e-8,
                 max_iter: int = 60, reuse_preconditioner: bool = True) -> None:
        if horizon < 1:
            raise ValueError(f"horizon = {horizon!r}: must be >= 1")
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float).reshape(self.a.shape[0], -1)
        self.c_out = np.atleast_2d(np.asarray(c_out, float))
        self.q_out = np.atleast_2d(np.asarray(q_out, float))
        self.r = np.atleast_2d(np.asarray(r, float))
        self.n = horizon
        nz, nv = self.b.shape
        self.nz, self.nv = nz, nv
        self.constraints = list(constraints or [])
        n = horizon
        # Prediction matrices: Z = Sx z0 + Su V + Sd D  (stacked z_0..z_N).
        sx = np.zeros(((n + 1) * nz, nz))
        su = np.zeros(((n + 1) * nz, n * nv))
        sd = np.zeros(((n + 1) * nz, n * nz))
        sx[:nz] = np.eye(nz)
        for k in range(n):
            rows, prev = slice((k + 1) * nz, (k + 2) * nz), slice(k * nz, (k + 1) * nz)
            sx[rows] = self.a @ sx[prev]
            su[rows] = self.a @ su[prev]
            su[rows, k * nv:(k + 1) * nv] += self.b
            sd[rows] = self.a @ sd[prev]
            sd[rows, k * nz:(k + 1) * nz] += np.eye(nz)
        self.sx, self.su, self.sd = sx, su, sd
        # Cost on y_1..y_N (and terminal on z_N).
        ny = self.c_out.shape[0]
        cbar = np.zeros((n * ny, (n + 1) * nz))
        for k in range(1, n + 1):
            cbar[(k - 1) * ny:k * ny, k * nz:(k + 1) * nz] = self.c_out
        qbar = np.kron(np.eye(n), self.q_out)
        wz = cbar.T @ qbar @ cbar  # weight on stacked Z
        self.q_terminal = None if q_terminal is None else np.asarray(q_terminal, float)
        if self.q_terminal is not None:
            wz[n * nz:, n * nz:] += self.q_terminal
        h_v = su.T @ wz @ su + np.kron(np.eye(n), self.r)
        h_v = 0.5 * (h_v + h_v.T)
        self.cost_scale = 1.0 / max(float(np.max(np.diag(h_v))), 1e-300)
        self._lin_z = self.cost_scale * (su.T @ wz)  # c_V = lin_z @ Z_aff - lin_y @ Yref - ...
        self._lin_y = self.cost_scale * (su.T @ cbar.T @ qbar)
        self._lin_zt = (self.cost_scale * (su[n * nz:].T @ self.q_terminal)
                        if self.q_terminal is not None else None)
        self._cbar = cbar
        # Constraint rows.
        g_rows, fz_rows, self._groups, self._signed = [], [], [], []
        soft_groups = [c.name for c in self.constraints if c.soft]
        self.n_slack = len(soft_groups)
        nvar = n * nv + self.n_slack
        self.nvar = nvar
        row = 0
        for con in self.constraints:
            con.steps = np.asarray(con.steps, int)
            r_ = con.f_z.shape[0]
            fz_full = np.zeros((len(con.steps) * r_, (n + 1) * nz))
            gv = np.zeros((len(con.steps) * r_, n * nv))
            for i, k in enumerate(con.steps):
                if not 0 <= k <= n:
                    raise ValueError(f"constraint {con.name!r}: step {k} outside 0..{n}")
                fz_full[i * r_:(i + 1) * r_, k * nz:(k + 1) * nz] = con.f_z
                if k < n:
                    gv[i * r_:(i + 1) * r_, k * nv:(k + 1) * nv] += con.f_v
            gv = gv + fz_full @ su
            m = gv.shape[0]
            con.sign = np.ones(m)
            if con.one_sided:
                full = np.zeros((m, nvar))
                full[:, :n * nv] = gv
                j = None
                if con.soft:
                    j = n * nv + soft_groups.index(con.name)
                    full[:, j] = -1.0  # sign g - s <= hi
                g_rows.append(full)
                fz_rows.append(fz_full)
                self._groups.append((con, slice(row, row + m), None, j))
                self._signed.append((con, slice(row, row + m), full[:, :n * nv].copy()))
                row += m
            elif con.soft:
                j = n * nv + soft_groups.index(con.name)
                up = np.zeros((m, nvar))
                up[:, :n * nv] = gv
                up[:, j] = -1.0  # g - s <= hi
                dn = np.zeros((m, nvar))
                dn[:, :n * nv] = gv
                dn[:, j] = 1.0  # g + s >= lo
                g_rows += [up, dn]
                fz_rows += [fz_full, fz_full]
                self._groups.append((con, slice(row, row + m), slice(row + m, row + 2 * m), j))
                row += 2 * m
            else:
                full = np.zeros((m, nvar))
                full[:, :n * nv] = gv
                g_rows.append(full)
                fz_rows.append(fz_full)
                self._groups.append((con, slice(row, row + m), None, None))
                row += m
            con.lo = np.full(m, -np.inf) if con.lo is None else np.asarray(con.lo, float)
            con.hi = np.full(m, np.inf) if con.hi is None else np.asarray(con.hi, float)
        self.n_ineq = row
        self.g = np.asfortranarray(np.vstack(g_rows)) if g_rows else None
        self._fz = np.vstack(fz_rows) if fz_rows else None
        # Hessian with slacks.
        p = np.zeros((nvar, nvar))
        p[:n * nv, :n * nv] = self.cost_scale * h_v
        c0 = np.zeros(nvar)
        for idx in range(self.n_slack):
            j = n * nv + idx
            p[j, j] = 1e-3 * slack_weight
            c0[j] = slack_weight
        self.p = np.asfortranarray(p)
        self._c = c0
        self._g_sign = np.ones(self.n_ineq)
        self._g_dirty = False
        self._h_l = np.full(self.n_ineq, -np.inf)
        self._h_u = np.full(self.n_ineq, np.inf)
        v_min = np.broadcast_to(np.asarray(v_min, float), (nv,))
        v_max = np.broadcast_to(np.asarray(v_max, float), (nv,))
        if np.any(v_min > v_max):
            raise ValueError(f"v_min = {v_min} > v_max = {v_max}")
        self.x_l = np.r_[np.tile(v_min, n), np.zeros(self.n_slack)]
        self.x_u = np.r_[np.tile(v_max, n), np.full(self.n_slack, np.inf)]
        self.solver = piqp.DenseSolver()
        st = self.solver.settings
        st.eps_abs, st.eps_rel, st.max_iter = eps_abs, eps_rel, max_iter
        st.preconditioner_reuse_on_update = reuse_preconditioner
        st.compute_timings = False
        st.verbose = False
        self._setup_done = False
        self._x_dirty = False
        self.last_qp: dict[str, np.ndarray] | None = None

    # ----------------------------------------------------------------------------------------
    def affine_prediction(self, z0: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Stacked z_0..z_N for V = 0: ``Sx z0 + Sd d`` (d: N x nz offsets)."""
        return self.sx @ z0 + self.sd @ d.reshape(-1)

    def build(self, z0: np.ndarray, d: np.ndarray, y_ref: np.ndarray,
              z_ref_terminal: np.ndarray | None = None) -> None:
        """Fill the QP vectors for state ``z0``, offsets ``d`` (N x nz) and ``y_ref`` (N x ny)."""
        n, nv = self.n, self.nv
        z_aff = self.affine_prediction(z0, d)
        self._z_aff = z_aff
        c = self._c
        cv = self._lin_z @ z_aff - self._lin_y @ y_ref.reshape(-1)
        if self._lin_zt is not None and z_ref_terminal is not None:
            cv -= self._lin_zt @ z_ref_terminal
        c[:n * nv] = cv
        if self.g is not None:
            g_aff = self._fz @ z_aff
            for con, rows, base in self._signed:
                if np.any(con.sign != self._g_sign[rows]):
                    self._g_sign[rows] = con.sign
                    self.g[rows, :n * nv] = con.sign[:, None] * base
                    self._g_dirty = True
            for con, up, dn, _ in self._groups:
                if con.one_sided:
                    self._h_u[up] = con.hi - con.sign * g_aff[up]
                elif dn is None:
                    self._h_l[up] = con.lo - g_aff[up]
                    self._h_u[up] = con.hi - g_aff[up]
                else:
                    self._h_u[up] = con.hi - g_aff[up]
                    self._h_l[dn] = con.lo - g_aff[dn]
            # inf - inf on unbounded rows gives NaN: those rows are unbounded (np.nan_to_num
            # costs ~90 us here; a masked copy ~2 us)
            np.copyto(self._h_l, -np.inf, where=np.isnan(self._h_l))
            np.copyto(self._h_u, np.inf, where=np.isnan(self._h_u))

    def set_input_bounds(self, step: int, lo: np.ndarray | float, hi: np.ndarray | float) -> None:
        """Bounds of the decision variables (Δu) of one step of the horizon; the next
        :meth:`solve` passes them to PIQP's ``update``."""
        sl = slice(step * self.nv, (step + 1) * self.nv)
        self.x_l[sl], self.x_u[sl] = lo, hi
        self._x_dirty = True

    def qp(self) -> dict[str, np.ndarray]:
        """The current QP ``min ½y'Py + c'y, h_l <= Gy <= h_u, x_l <= y <= x_u`` (copies)."""
        out = dict(P=self.p.copy(), c=self._c.copy(), x_l=self.x_l.copy(), x_u=self.x_u.copy())
        if self.g is not None:
            out.update(G=self.g.copy(), h_l=self._h_l.copy(), h_u=self._h_u.copy())
        return out

    def solve(self) -> SolveResult:
        """Update the PIQP problem with the vectors of :meth:`build` and solve; never raises."""
        t0 = time.perf_counter_ns()
        try:
            if not self._setup_done:
                if self.g is not None:
                    self.solver.setup(self.p, self._c, None, None, self.g, self._h_l,
                                      self._h_u, self.x_l, self.x_u)
                else:
                    self.solver.setup(self.p, self._c, x_l=self.x_l, x_u=self.x_u)
                self._setup_done = True
            else:
                bounds = dict(x_l=self.x_l, x_u=self.x_u) if self._x_dirty else {}
                if self._g_dirty:
                    self.solver.update(c=self._c, G=self.g, h_l=self._h_l, h_u=self._h_u, **bounds)
                elif self.g is not None:
                    self.solver.update(c=self._c, h_l=self._h_l, h_u=self._h_u, **bounds)
                else:
                    self.solver.update(c=self._c, **bounds)
            self._g_dirty = False
            self._x_dirty = False
            status = self.solver.solve()
            y = self.solver.result.x
            iters = int(self.solver.result.info.iter)
            status_name = status.name
        except (RuntimeError, ValueError) as exc:  # PIQP rejects e.g. h_l > h_u
            y = np.full(self.nvar, np.nan)
            iters = 0
            status_name = f"error: {exc}"
        solve_us = (time.perf_counter_ns() - t0) * 1e-3
        return self._result(status_name, np.array(y), solve_us, iters)

    def _result(self, status: str, y: np.ndarray, solve_us: float, iters: int) -> SolveResult:
        n, nv = self.n, self.nv
        v = y[:n * nv].reshape(n, nv)
        z = (self._z_aff + self.su @ y[:n * nv]).reshape(n + 1, self.nz)
        slack, active = {}, {}
        for con, up, dn, j in self._groups:
            if j is not None:
                slack[con.name] = float(y[j])
            g_val = self.g[up, :n * nv] @ y[:n * nv]
            hi = self._h_u[up]
            lo = self._h_l[dn] if dn is not None else self._h_l[up]
            # (array methods: np.any's dispatch costs more than these 1-30 element tests)
            active[con.name] = bool((np.abs(g_val - hi) <= 1e-6 * (1.0 + np.abs(hi))).any()
                                    or (np.abs(g_val - lo) <= 1e-6 * (1.0 + np.abs(lo))).any())
        return SolveResult(status=status, v=v, z=z, slack=slack, active=active,
                           solve_us=solve_us, iterations=iters)

    def predict(self, z0: np.ndarray, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Predicted (N+1) x nz states for a given input sequence v (N x nv)."""
        return (self.affine_prediction(z0, d) + self.su @ v.reshape(-1)).reshape(self.n + 1,
                                                                                self.nz)


def is_solved(status: str) -> bool:
    """True for PIQP's 'solved' status."""
    return status == "PIQP_SOLVED"


__all__ = ["zoh_discretize", "force_loop_model", "tracking_model", "TrackingModel",
           "lqr_terminal", "terminal_horizon", "StageConstraint", "CondensedMPC",
           "SolveResult", "is_solved"]
