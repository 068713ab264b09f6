"""The condensed MPC QP: its layout, set up once, and its DAQP and PIQP solve adapters.

Plant-agnostic: a discrete linear model ``z+ = A z + B v + E o_k`` (``pneuarm.control.
linear_models``) with a known offset sequence ``o_k`` (reference terms, predicted disturbances
D_k of eq. 77), a horizon, output weights and stage constraints
``lo_k <= F_z z_k + F_v v_k <= hi_k``. The 1-DoF testbed MPC (:mod:`pneuarm.control.mpc`) and
the generic-plant study build on :class:`CondensedMPC`.

The QP is *condensed* (decision = the input sequence plus one exact-penalty slack per soft
constraint group): with N_p = 15 and one input it has 15-18 variables, which dense solvers
handle faster than the ~100-variable sparse form (PIQP measured: docs/mpc.md). Every matrix
that does not depend on the measured state or the reference, the constraint matrix included,
is built once in ``__init__``; a step is one matrix-vector product for the QP data, one
subtraction and one gather for the bounds, the solver's ``update`` and ``solve``, and one
matrix-vector product for the plan.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import daqp
import numpy as np
import piqp
from numba import njit

from pneuarm.control import daqp_c

SOLVERS = ("daqp", "piqp")
# PIQP drops (zeroes) a row whose bounds are both infinite at the time of a setup or update,
# and the row stays dropped; an unused side of a row gets this far finite bound instead (N).
PIQP_FAR = 1e6
DAQP_INF = 1e30
HESSIAN_REG = 1e-10  # SPEC.md (DAQP): P + 1e-10 I makes the R = 0 Hessian definite
# A DAQP solve that fails on the near-singular R = 0 Hessian is retried once on the same QP with
# this regularisation (docs/mpc.md "Solvers": 1e-8 was not enough on one measured QP)
RETRY_REG = 1e-7
DAQP_EXIT = {1: "optimal", 2: "soft_optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
             -4: "iteration_limit", -5: "nonconvex", -6: "overdetermined_initial",
             -7: "time_limit"}
DAQP_STATUS = {flag: f"DAQP_{name.upper()}" for flag, name in DAQP_EXIT.items()}


DAQP_STATUS = {flag: f"DAQP_{name.upper()}" for flag, name in DAQP_EXIT.items()}


@njit(cache=True)
def gather_bounds(lohi: np.ndarray, g2: np.ndarray, table: np.ndarray, gather: np.ndarray,
                  out: np.ndarray) -> None:
    """Solver bounds of :class:`CondensedMPC`: ``table[:len(lohi)] = lohi - g2`` (the
    groups' bounds less the constraint offsets), then ``out = table[gather]``."""
    for i in range(lohi.shape[0]):
        table[i] = lohi[i] - g2[i]
    for i in range(gather.shape[0]):
        out[i] = table[gather[i]]


@njit(cache=True)
def plan(su: np.ndarray, y: np.ndarray, nvn: int, z_aff: np.ndarray,
          z: np.ndarray) -> tuple[bool, float]:
    """Plan ``z = Su V + z_aff`` of a finite solution y = [V, s]; returns (finite, max slack)."""
    if not math.isfinite(np.dot(y, y)):
        return False, 0.0
    np.dot(su, y[:nvn], z)
    for i in range(z.shape[0]):
        z[i] += z_aff[i]
    s_max = 0.0
    if y.shape[0] > nvn:
        s_max = y[nvn]
        for i in range(nvn + 1, y.shape[0]):
            s_max = max(s_max, y[i])
    return True, s_max


ACTIVE_TOL = 1e-6  # a row within this (relative) of its bound is active (diagnostics)


@njit(cache=True)
def active_rows(gv_d: np.ndarray, v: np.ndarray, g_aff: np.ndarray, lo_d: np.ndarray,
                 hi_d: np.ndarray, y: np.ndarray, starts: np.ndarray, slack_idx: np.ndarray,
                 tol: float, g: np.ndarray, out: np.ndarray) -> None:
    """Per group j (rows ``starts[j]:starts[j + 1]``): is a row within ``tol`` (relative) of
    its bound widened by the group's slack ``y[slack_idx[j]]`` (-1: hard)?"""
    np.dot(gv_d, v, g)
    for j in range(out.shape[0]):
        s = y[slack_idx[j]] if slack_idx[j] >= 0 else 0.0
        hit = False
        for i in range(starts[j], starts[j + 1]):
            lo, hi = lo_d[i] - s, hi_d[i] + s
            if abs(g[i] + g_aff[i] - hi) <= tol * (1.0 + abs(hi)) or \
                    abs(g[i] + g_aff[i] - lo) <= tol * (1.0 + abs(lo)):
                hit = True
                break
        out[j] = hit


@dataclass
class StageConstraint:
    """``lo_k <= F_z z_k + F_v v_k <= hi_k`` on the steps ``steps`` (0..N; v_N := 0).

    ``lo``/``hi`` (one entry per row, step-major; +-``CondensedMPC.inf`` = no bound on that
    side) are views into
    the QP's preallocated bound vectors, written before each :meth:`CondensedMPC.solve`. A
    ``soft`` group shares one exact-penalty (l-infinity) slack ``s >= 0``:
    ``lo - s <= g <= hi + s``; a hard group is imposed as it is.
    """

    name: str
    f_z: np.ndarray  # r x nz
    f_v: np.ndarray  # r x nv
    steps: np.ndarray  # step indices
    soft: bool = True
    weight: float = 1.0  # of its slack, relative to ``slack_weight`` (a priority among groups)
    lo: np.ndarray = field(default=None)
    hi: np.ndarray = field(default=None)


@dataclass(frozen=True)
class QPSettings:
    """How :class:`CondensedMPC` weighs its slacks and solves its QP."""

    solver: str = "daqp"  # "daqp" (dual active set, hot-started from the previous working
    # set) or "piqp" (interior point, dense backend)
    slack_weight: float = 1e4  # linear exact-penalty weight per unit slack (in normalised
    # cost units: the cost is scaled so its Hessian has unit max diagonal); a small quadratic
    # term slack_weight * 1e-3 keeps the problem strictly convex in s
    eps_abs: float = 1e-7  # PIQP's absolute tolerance
    eps_rel: float = 1e-8  # PIQP's relative tolerance
    max_iter: int = 60  # PIQP's iteration cap
    reuse_preconditioner: bool = True  # PIQP's preconditioner_reuse_on_update
    daqp_iter_limit: int = 1000  # DAQP's iteration cap
    hessian_reg: float = HESSIAN_REG  # added to the diagonal of the (normalised) Hessian,
    # for every solver: the QP solved has the input weight R + hessian_reg / cost_scale
    retry_reg: float = RETRY_REG  # DAQP only: a failed solve is repeated once on a second
    # DAQP model whose Hessian carries this regularisation instead (``retried``), and if that
    # fails too, cold by PIQP (``rescued`` when PIQP solved it); 0 = no retry
    daqp_direct: bool = True  # DAQP only: call its C API directly (pneuarm.control.daqp_c,
    # the same functions on the same data as ``daqp.Model``, without the wrapper's per-call
    # conversions) where it checks out equal to ``daqp.Model``; False = ``daqp.Model``

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"solver = {self.solver!r}: must be one of {list(SOLVERS)}")


class CondensedMPC:
    """Finite-horizon linear MPC as a dense condensed QP, set up once, solved by DAQP or PIQP.

    Model ``z_{k+1} = A z_k + B v_k + E o_k`` (``o_k``: known offsets such as the reference or a
    predicted disturbance, mapped by ``offset_map`` E); cost
    ``sum_{k=1..N} |y_k - y_ref,k|^2_Qy + sum_{k=0..N-1} |v_k|^2_R + |z_N - z_ref,N|^2_Qbar``
    with ``y = C z``; box ``v_min <= v_k <= v_max`` (hard) and stage constraints.

    Everything that does not depend on the data of a step is built here. A step writes its data
    into the preallocated views ``z0``, ``offsets`` (N x no), ``y_ref`` (N x ny) and
    ``z_ref_terminal`` (or passes them to :meth:`build`), then :meth:`build` forms the linear
    term, the affine prediction and the constraint offsets in one matrix-vector product, the
    caller writes the groups' ``lo``/``hi``, and :meth:`solve` updates the solver (the constraint
    matrix never changes) and writes the solution and the plan into preallocated arrays.

    Parameters
    ----------
    a, b : discrete model (nz x nz, nz x nv).
    c_out, q_out : output map (ny x nz) and its weight (ny x ny).
    r : input weight (nv x nv), may be zero.
    horizon : N_p = N_c.
    v_min, v_max : input (Δu) box.
    constraints : stage constraints.
    q_terminal : terminal weight Q_bar (nz x nz) or None.
    offset_map : E (nz x no); default the identity (o_k = d_k, the full offset).
    settings : the slack weight and the solvers' settings (:class:`QPSettings`).
    """

    def __init__(self, a, b, c_out, q_out, r, horizon: int, v_min, v_max,
                 constraints: list[StageConstraint] | None = None, q_terminal=None,
                 offset_map=None, settings: QPSettings = QPSettings()) -> None:
        if horizon < 1:
            raise ValueError(f"horizon = {horizon!r}: must be >= 1")
        self.settings = settings
        self.solver_name = settings.solver
        self._daqp = settings.solver == "daqp"
        # "no bound" as the solver spells it (DAQP: 1e30; an np.inf bound in its working set
        # after an update returned NaN with an "optimal" flag); callers write +-``inf``
        self.inf = DAQP_INF if self._daqp else np.inf
        self.a = np.asarray(a, float)
        self.b = np.asarray(b, float).reshape(self.a.shape[0], -1)
        self.c_out = np.atleast_2d(np.asarray(c_out, float))
        self.q_out = np.atleast_2d(np.asarray(q_out, float))
        self.r = np.atleast_2d(np.asarray(r, float))
        self.n = horizon
        nz, nv = self.b.shape
        self.nz, self.nv = nz, nv
        e_off = np.eye(nz) if offset_map is None else np.asarray(offset_map, float).reshape(nz, -1)
        self.constraints = list(constraints or [])
        self.group_names = [con.name for con in self.constraints]
        sx, so = self._prediction(e_off)
        cbar, qbar, wz, h_v = self._cost(q_terminal)
        fz_d, row_u, row_l = self._constraint_rows()
        self._distinct_bounds()
        self._data_map(sx, so, fz_d, cbar, qbar, wz)
        self._hessian(h_v)
        self._solver_bounds(v_min, v_max, row_u, row_l)
        self._results()
        self._solver_setup()

    def _prediction(self, e_off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Prediction matrices of Z = Sx z0 + Su V + So O (stacked z_0..z_N, O the offsets
        o_0..o_{N-1} mapped by ``e_off``): returns (Sx, So), keeps ``su``."""
        n, nz, nv, no = self.n, self.nz, self.nv, e_off.shape[1]
        sx = np.zeros(((n + 1) * nz, nz))
        su = np.zeros(((n + 1) * nz, n * nv))
        so = np.zeros(((n + 1) * nz, n * no))
        sx[:nz] = np.eye(nz)
        for k in range(n):
            rows, prev = slice((k + 1) * nz, (k + 2) * nz), slice(k * nz, (k + 1) * nz)
            sx[rows] = self.a @ sx[prev]
            su[rows] = self.a @ su[prev]
            su[rows, k * nv:(k + 1) * nv] += self.b
            so[rows] = self.a @ so[prev]
            so[rows, k * no:(k + 1) * no] += e_off
        self.su = su
        return sx, so

    def _cost(self, q_terminal) -> tuple[np.ndarray, ...]:
        """The cost on y_1..y_N (and the terminal weight on z_N): returns (Cbar, Qbar, Wz, H_v),
        the stacked output map and weight, the weight on stacked Z and the Hessian of V;
        keeps ``q_terminal`` and ``cost_scale`` (1 / H_v's max diagonal)."""
        n, nz = self.n, self.nz
        ny = self.c_out.shape[0]
        su = self.su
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
        return cbar, qbar, wz, h_v

    def _constraint_rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The constraint rows: one "distinct" row per condition (its map of V: ``_gv_d``); the
        solver sees a hard row once (two-sided) and a soft row twice (g - s <= hi,
        g + s >= lo): ``g``. Returns the distinct rows' map of Z and, per solver row, the
        distinct row of its upper and of its lower bound (``m_d``: no bound)."""
        n, nz, nv = self.n, self.nz, self.nv
        soft_names = [c.name for c in self.constraints if c.soft]
        self.n_slack = len(soft_names)
        self.nvn = nvn = n * nv
        self.nvar = nvar = nvn + self.n_slack
        fz_d, gv_d, solver_rows, idx_u, idx_l = [], [], [], [], []
        self._group_rows: dict[str, tuple[slice, int | None]] = {}
        m_d = sum(len(c.steps) * c.f_z.shape[0] for c in self.constraints)
        self.m_d = m_d
        row = 0
        for con in self.constraints:
            con.steps = np.asarray(con.steps, int)
            r_ = con.f_z.shape[0]
            fz_full = np.zeros((len(con.steps) * r_, (n + 1) * nz))
            gv = np.zeros((len(con.steps) * r_, nvn))
            for i, k in enumerate(con.steps):
                if not 0 <= k <= n:
                    raise ValueError(f"constraint {con.name!r}: step {k} outside 0..{n}")
                fz_full[i * r_:(i + 1) * r_, k * nz:(k + 1) * nz] = con.f_z
                if k < n:
                    gv[i * r_:(i + 1) * r_, k * nv:(k + 1) * nv] += con.f_v
            gv = gv + fz_full @ self.su
            m = gv.shape[0]
            rows = np.arange(row, row + m)
            j = nvn + soft_names.index(con.name) if con.soft else None
            self._group_rows[con.name] = (slice(row, row + m), j)
            fz_d.append(fz_full)
            gv_d.append(gv)
            if con.soft:
                up = np.zeros((m, nvar))
                up[:, :nvn], up[:, j] = gv, -1.0
                dn = np.zeros((m, nvar))
                dn[:, :nvn], dn[:, j] = gv, 1.0
                solver_rows += [up, dn]
                idx_u += [rows, np.full(m, m_d)]  # index m_d: "no bound"
                idx_l += [np.full(m, m_d), rows]
            else:
                full = np.zeros((m, nvar))
                full[:, :nvn] = gv
                solver_rows.append(full)
                idx_u.append(rows)
                idx_l.append(rows)
            row += m
        self.n_ineq = sum(r_.shape[0] for r_ in solver_rows)
        self.g = np.vstack(solver_rows) if solver_rows else np.zeros((0, nvar))
        self._gv_d = np.vstack(gv_d) if gv_d else np.zeros((0, nvn))
        return (np.vstack(fz_d) if fz_d else np.zeros((0, (n + 1) * nz)),
                np.concatenate(idx_u) if idx_u else np.zeros(0, int),
                np.concatenate(idx_l) if idx_l else np.zeros(0, int))

    def _distinct_bounds(self) -> None:
        """The distinct rows' bounds the caller writes: ``_lohi`` = [lo | hi], handed to the
        groups as their ``lo``/``hi`` views (with the bounds a group came with)."""
        m_d, inf = self.m_d, self.inf
        self._lohi = np.r_[np.full(m_d, -inf), np.full(m_d, inf)]
        self._lo_d, self._hi_d = self._lohi[:m_d], self._lohi[m_d:]
        for con in self.constraints:
            sl, _ = self._group_rows[con.name]
            if con.lo is not None:
                self._lo_d[sl] = np.maximum(con.lo, -inf)
            if con.hi is not None:
                self._hi_d[sl] = np.minimum(con.hi, inf)
            con.lo, con.hi = self._lo_d[sl], self._hi_d[sl]

    def _data_map(self, sx: np.ndarray, so: np.ndarray, fz_d: np.ndarray, cbar: np.ndarray,
                  qbar: np.ndarray, wz: np.ndarray) -> None:
        """The step's data, one vector w = [z0, O, Y_ref, z_ref_N, 1] (``_w`` and its views
        ``z0``, ``offsets``, ``y_ref``, ``z_ref_terminal``), and one matrix (``_fused``) that
        maps it to [linear term c (with the slack weights), constraint offsets twice,
        affine Z] (``_out`` and its views)."""
        n, nz, nvar, nvn, m_d = self.n, self.nz, self.nvar, self.nvn, self.m_d
        su, cs = self.su, self.cost_scale
        no, ny = so.shape[1] // n, self.c_out.shape[0]
        nw = nz + n * no + n * ny + nz + 1
        self._w = np.zeros(nw)
        self._w[-1] = 1.0
        o0, o1 = nz, nz + n * no
        self.z0 = self._w[:nz]
        self.offsets = self._w[o0:o1].reshape(n, no)
        self.y_ref = self._w[o1:o1 + n * ny].reshape(n, ny)
        self.z_ref_terminal = self._w[o1 + n * ny:nw - 1]
        lin_z = cs * (su.T @ wz)
        m_z = np.zeros(((n + 1) * nz, nw))
        m_z[:, :nz], m_z[:, o0:o1] = sx, so
        m_c = np.zeros((nvar, nw))
        m_c[:nvn] = lin_z @ m_z
        m_c[:nvn, o1:o1 + n * ny] = -cs * (su.T @ cbar.T @ qbar)
        if self.q_terminal is not None:
            m_c[:nvn, o1 + n * ny:nw - 1] = -cs * (su[n * nz:].T @ self.q_terminal)
        soft = [c for c in self.constraints if c.soft]
        m_c[nvn:, -1] = [self.settings.slack_weight * c.weight for c in soft]
        g_z = fz_d @ m_z
        # g twice: one subtraction for lo and hi. Dense (BLAS dgemv), though 87 % of it is
        # structurally zero: a sparse product sums in another order, and v2's closed loop
        # moves with round-off (its admittance signs are frozen from the previous plan: a
        # CSR product changed v2's 4 s RMSE from 0.42 to 0.55 mm while v1 moved by 4e-9 N)
        self._fused = np.vstack([m_c, g_z, g_z, m_z])
        self._out = np.zeros(self._fused.shape[0])
        self.c = self._out[:nvar]
        self._g2 = self._out[nvar:nvar + 2 * m_d]
        self._g_aff = self._g2[:m_d]
        self.z_aff = self._out[nvar + 2 * m_d:]

    def _hessian(self, h_v: np.ndarray) -> None:
        """The QP's Hessian ``p`` with the slacks, regularised (``hessian_reg``) so that
        every backend solves the same strictly convex QP."""
        nvn, s = self.nvn, self.settings
        p = np.zeros((self.nvar, self.nvar))
        p[:nvn, :nvn] = self.cost_scale * h_v
        for idx in range(self.n_slack):
            p[nvn + idx, nvn + idx] = 1e-3 * s.slack_weight
        p += s.hessian_reg * np.eye(self.nvar)
        self.p = p if self._daqp else np.asfortranarray(p)

    def _solver_bounds(self, v_min, v_max, row_u: np.ndarray, row_l: np.ndarray) -> None:
        """Solver bounds [x_l, h_l | x_u, h_u] (DAQP's layout: simple bounds first, the
        buffer ``_bounds_buf`` and its views), gathered by one np.take from the table
        [lo - g | hi - g | x_l | x_u | -inf | +inf] (``_table``, ``_gather``)."""
        n, nv, nvar, m_d, inf = self.n, self.nv, self.nvar, self.m_d, self.inf
        v_min = np.broadcast_to(np.asarray(v_min, float), (nv,))
        v_max = np.broadcast_to(np.asarray(v_max, float), (nv,))
        if np.any(v_min > v_max):
            raise ValueError(f"v_min = {v_min} > v_max = {v_max}")
        ni = self.n_ineq
        self._table = np.r_[np.zeros(2 * m_d), np.tile(v_min, n), np.zeros(self.n_slack),
                            np.tile(v_max, n), np.full(self.n_slack, inf), -inf, inf]
        np.clip(self._table, -inf, inf, out=self._table)
        self._tx_l = self._table[2 * m_d:2 * m_d + nvar]
        self._tx_u = self._table[2 * m_d + nvar:2 * m_d + 2 * nvar]
        t_lo, t_hi = len(self._table) - 2, len(self._table) - 1
        idx_l = np.where(row_l == m_d, t_lo, row_l)
        idx_u = np.where(row_u == m_d, t_hi, m_d + row_u)
        self._gather = np.r_[2 * m_d + np.arange(nvar), idx_l,
                             2 * m_d + nvar + np.arange(nvar), idx_u].astype(np.intp)
        self._bounds_buf = self._table[self._gather]
        self._bl, self._bu = self._bounds_buf[:nvar + ni], self._bounds_buf[nvar + ni:]
        self.x_l, self.h_l = self._bl[:nvar], self._bl[nvar:]
        self.x_u, self.h_u = self._bu[:nvar], self._bu[nvar:]

    def _results(self) -> None:
        """The preallocated results: decision y = [V, s], plan Z (N+1 x nz), the status, and
        the buffers of :meth:`active`."""
        n, nz, nvn, m_d = self.n, self.nz, self.nvn, self.m_d
        self.y = np.zeros(self.nvar)
        self._s_max = 0.0
        self.v = self.y[:nvn].reshape(n, self.nv)
        self._y_v = self.y[:nvn]
        # active(): the groups' row ranges and slack indices, and its buffers
        groups = [self._group_rows[con.name] for con in self.constraints]
        self._act_starts = np.array([sl.start for sl, _ in groups] + [m_d], dtype=np.intp)
        self._act_slack = np.array([-1 if j is None else j for _, j in groups], dtype=np.intp)
        self._act_g = np.zeros(m_d)
        self._act_out = np.zeros(len(groups), dtype=np.bool_)
        self._z = np.zeros((n + 1) * nz)
        self.z = self._z.reshape(n + 1, nz)
        self.status = "not solved"
        self.ok = False
        self.infeasible = False
        self.iterations = 0
        self.solve_us = 0.0
        self.retried = self.rescued = False

    def _solver_setup(self) -> None:
        """The solver's object and settings (its setup is the first :meth:`solve`'s)."""
        s = self.settings
        self._setup_done = False
        self._direct: daqp_c.DirectModel | None = None
        self._x_dirty = False
        self._cold = False
        if not self._daqp:
            self._solver = piqp.DenseSolver()
            st = self._solver.settings
            st.eps_abs, st.eps_rel, st.max_iter = s.eps_abs, s.eps_rel, s.max_iter
            st.preconditioner_reuse_on_update = s.reuse_preconditioner
            st.compute_timings = False
            st.verbose = False
            self.g = np.asfortranarray(self.g)
            return
        self._solver = daqp.Model()
        # SPEC.md: proximal regularisation off (the Hessian is definite, HESSIAN_REG)
        self._daqp_settings = {"eps_prox": 0.0, "iter_limit": int(s.daqp_iter_limit)}
        self._solver.settings = self._daqp_settings
        self._sense0 = np.zeros(self.nvar + self.n_ineq, dtype=np.int32)
        self._retry_model = None
        self._rescue_solver = None

    # ----------------------------------------------------------------------------------------
    # ----------------------------------------------------------------------------------------
    def build(self, z0: np.ndarray | None = None, offsets: np.ndarray | None = None,
              y_ref: np.ndarray | None = None, z_ref_terminal: np.ndarray | None = None) -> None:
        """Linear term, constraint offsets and affine prediction (``z_aff``, V = 0) of the step.

        Arguments given are copied into the preallocated views ``z0``, ``offsets`` (N x no),
        ``y_ref`` (N x ny), ``z_ref_terminal``; omitted ones keep what was written there.
        """
        if z0 is not None:
            self.z0[:] = z0
        if offsets is not None:
            self.offsets[:] = offsets
        if y_ref is not None:
            self.y_ref[:] = y_ref
        if z_ref_terminal is not None:
            self.z_ref_terminal[:] = z_ref_terminal
        np.dot(self._fused, self._w, out=self._out)

    def set_input_bounds(self, step: int, lo: np.ndarray | float, hi: np.ndarray | float) -> None:
        """Bounds of the decision variables (Δu) of one step of the horizon."""
        sl = slice(step * self.nv, (step + 1) * self.nv)
        self._tx_l[sl] = np.maximum(lo, -self.inf)
        self._tx_u[sl] = np.minimum(hi, self.inf)
        self._x_dirty = True

    def _bounds(self) -> None:
        """Solver row bounds from the groups' lo/hi and the offsets of :meth:`build`."""
        gather_bounds(self._lohi, self._g2, self._table, self._gather, self._bounds_buf)
        if self.solver_name == "piqp":  # PIQP zeroes a row whose bounds are both infinite
            np.copyto(self.h_u, PIQP_FAR, where=np.isinf(self.h_l) & np.isinf(self.h_u))

    def qp(self) -> dict[str, np.ndarray]:
        """The current QP ``min ½y'Py + c'y, h_l <= Gy <= h_u, x_l <= y <= x_u`` (copies)."""
        self._bounds()
        return dict(P=np.array(self.p), c=self.c.copy(), x_l=self.x_l.copy(),
                    x_u=self.x_u.copy(), G=np.array(self.g), h_l=self.h_l.copy(),
                    h_u=self.h_u.copy())

    @property
    def solver_interface(self) -> str:
        """How the solver is called: "daqp-c" (DAQP's C API, :mod:`pneuarm.control.daqp_c`),
        "daqp-python" (``daqp.Model``) or "piqp"; known after the first solve."""
        if not self._daqp:
            return "piqp"
        return "daqp-c" if self._direct is not None else "daqp-python"

    def kernel_data(self) -> tuple[np.ndarray, ...]:
        """The arrays :meth:`build` and the bound gather work on, for a caller that does both
        in its own compiled step: ``np.dot(fused, w, out)`` (the step's data w to [linear
        term, constraint offsets twice, affine plan]), then
        ``gather_bounds(lohi, g2, table, gather, bounds)`` (then ``solve(bounds_ready=True)``).
        """
        return (self._fused, self._w, self._out, self._lohi, self._g2, self._table,
                self._gather, self._bounds_buf)

    def solve(self, bounds_ready: bool = False) -> bool:
        """Update the solver with this step's data and solve; never raises.

        Sets ``ok``, ``status``, ``infeasible``, ``iterations``, ``solve_us`` (the solver's
        update + solve, µs), the decision ``y`` (``v`` = its Δu part, N x nv) and the plan
        ``z`` ((N+1) x nz). Returns ``ok``. ``bounds_ready``: the caller gathered the
        solver's bounds itself (see :meth:`kernel_data`).
        """
        if not (bounds_ready and self._daqp):
            self._bounds()
        t0 = time.perf_counter_ns()
        try:
            ok = self._solve_daqp() if self._daqp else self._solve_piqp()
        except (RuntimeError, ValueError) as exc:  # e.g. bounds the solver rejects
            ok, self.status, self.iterations, self.infeasible = False, f"error: {exc}", 0, False
        self.solve_us = (time.perf_counter_ns() - t0) * 1e-3
        if ok:
            ok, self._s_max = plan(self.su, self.y, self.nvn, self.z_aff, self._z)
        self.ok = ok
        return ok

    def _solve_daqp(self) -> bool:
        d = self._direct
        if d is not None:  # the C API on our buffers (daqp_c): update + solve, nothing else
            flag, it, _ = d.solve(self._cold)
            return self._daqp_result(d.x, flag, it)
        s = self._solver
        if not self._setup_done:
            if self.settings.daqp_direct and daqp_c.available():
                d = daqp_c.DirectModel(self.p, self.c, self.g, self._bu, self._bl,
                                       self._sense0, self._daqp_settings)
                if d.setup_flag < 0:
                    raise RuntimeError(f"DAQP setup failed with exit flag {d.setup_flag}")
                self._direct = d
                self._setup_done = True
                return self._solve_daqp()
            flag, _ = s.setup(self.p, self.c, self.g, self._bu, self._bl)
            if flag < 0:
                raise RuntimeError(f"DAQP setup failed with exit flag {flag}")
            self._setup_done = True
        elif self._cold:  # after a failure: drop the working set
            s.update(f=self.c, bupper=self._bu, blower=self._bl, sense=self._sense0)
        else:  # hot start: the working set of the previous step is kept
            s.update(f=self.c, bupper=self._bu, blower=self._bl)
        x, _, flag, info = s.solve()
        return self._daqp_result(x, flag, info["iterations"])

    def _daqp_result(self, x: np.ndarray | None, flag: int, iterations: int) -> bool:
        """Status, retry and rescue of a DAQP solve with exit ``flag``; a solution is copied
        to ``y`` (``x`` None: it is there already)."""
        self.iterations = iterations
        self.retried = False
        self.rescued = False
        if flag <= 0 and self.settings.retry_reg > 0.0:
            x, flag, it = self._retry_daqp()
            self.iterations += it
            self.retried = True
        status = DAQP_STATUS.get(flag)
        self.status = status if status is not None else f"DAQP_{flag}"
        self.infeasible = flag == -1
        ok = flag > 0
        if not ok and self.settings.retry_reg > 0.0:
            # DAQP cycles or declares infeasible on some ill-conditioned steps of problems that
            # are feasible by construction (hard set = rate and force limits around the current
            # input): measured on the arm's v2 MPCs of the property suite, 188 failed steps in
            # 4 runs, 2 left with this interior-point rescue (docs/mpc.md "Solvers")
            ok, x = self._rescue_piqp()
            self.rescued = ok
        self._cold = not ok
        if ok and x is not None:
            self.y[:] = x
        return ok

    @property
    def direct(self) -> daqp_c.DirectModel | None:
        """The DAQP C API model once set up (None before the first solve, or on
        ``daqp.Model``/PIQP), for a compiled caller: see :meth:`finish_direct`."""
        return self._direct

    @property
    def cold(self) -> bool:
        """The next DAQP solve starts from an empty working set (after a failure)."""
        return self._cold

    def finish_direct(self, flag: int, iterations: int, solve_us: float, finite: bool,
                      s_max: float) -> bool:
        """Book a solve a compiled caller did through ``daqp_c.solve_into(*direct.handle,
        direct.fresh, cold, y)`` followed, if ``flag > 0``, by ``plan(su, y, nvn, z_aff, z)``
        (``finite``, ``s_max`` its result): status, the retry and rescue of a failed solve,
        ``ok``; the same as :meth:`solve` from there. Returns ``ok``."""
        self._direct.fresh = False
        t0 = time.perf_counter_ns()
        try:
            ok = self._daqp_result(None, flag, iterations)
        except (RuntimeError, ValueError) as exc:
            ok, self.status, self.iterations, self.infeasible = False, f"error: {exc}", 0, False
        if flag <= 0:  # the retry's or rescue's solution: its time and plan
            solve_us += (time.perf_counter_ns() - t0) * 1e-3
            if ok:
                finite, s_max = plan(self.su, self.y, self.nvn, self.z_aff, self._z)
        self.solve_us = solve_us
        self.ok = ok = ok and finite
        self._s_max = s_max
        return ok

    def book_direct(self, flag: int, iterations: int, solve_us: float, s_max: float) -> None:
        """Book a compiled caller's successful solve (``flag > 0``, finite, planned): what
        :meth:`finish_direct` does for it, without the failure paths."""
        self.iterations = iterations
        self.retried = self.rescued = self.infeasible = self._cold = False
        self.status = DAQP_STATUS.get(flag) or f"DAQP_{flag}"
        self.solve_us = solve_us
        self.ok = True
        self._s_max = s_max

    def _rescue_piqp(self) -> tuple[bool, np.ndarray]:
        """The same QP solved cold by PIQP (dense), when both DAQP solves failed."""
        s = self._rescue_solver
        if s is None:
            s = self._rescue_solver = piqp.DenseSolver()
            s.settings.verbose = False
            s.settings.compute_timings = False
            qs = self.settings
            s.settings.eps_abs, s.settings.eps_rel = qs.eps_abs, qs.eps_rel
            s.settings.max_iter = qs.max_iter
        bl = np.where(self._bl <= -DAQP_INF, -np.inf, self._bl)
        bu = np.where(self._bu >= DAQP_INF, np.inf, self._bu)
        n = self.nvar
        h_l, h_u = bl[n:], bu[n:]
        h_u[np.isinf(h_l) & np.isinf(h_u)] = PIQP_FAR  # PIQP would drop the row for good
        s.setup(self.p, self.c, None, None, np.asfortranarray(self.g), h_l, h_u, bl[:n], bu[:n])
        status = s.solve()
        self.iterations += int(s.result.info.iter)
        if status != piqp.PIQP_SOLVED:
            self.status += f"+PIQP_{status.name}"
            return False, self.y
        self.status += "+PIQP_SOLVED"
        return True, np.asarray(s.result.x)

    def _retry_daqp(self) -> tuple[np.ndarray, int, int]:
        """The same QP, cold, on a DAQP model with the Hessian regularised by ``retry_reg``."""
        m = self._retry_model
        if m is None:
            m = self._retry_model = daqp.Model()
            m.settings = self._daqp_settings
            qs = self.settings
            p = self.p + (qs.retry_reg - qs.hessian_reg) * np.eye(self.nvar)
            flag, _ = m.setup(p, self.c, self.g, self._bu, self._bl)
            if flag < 0:
                return self.y, flag, 0
        else:
            m.update(f=self.c, bupper=self._bu, blower=self._bl, sense=self._sense0)
        x, _, flag, info = m.solve()
        return x, flag, int(info["iterations"])

    def _solve_piqp(self) -> bool:
        s = self._solver
        if not self._setup_done:
            if self.n_ineq:
                s.setup(self.p, self.c, None, None, self.g, self.h_l, self.h_u, self.x_l,
                        self.x_u)
            else:
                s.setup(self.p, self.c, x_l=self.x_l, x_u=self.x_u)
            self._setup_done = True
        else:
            bounds = dict(x_l=self.x_l, x_u=self.x_u) if self._x_dirty else {}
            if self.n_ineq:
                s.update(c=self.c, h_l=self.h_l, h_u=self.h_u, **bounds)
            else:
                s.update(c=self.c, **bounds)
        self._x_dirty = False
        status = s.solve()
        self.iterations = int(s.result.info.iter)
        self.status = status.name
        self.infeasible = "INFEASIBLE" in status.name
        ok = status == piqp.PIQP_SOLVED
        if ok:
            self.y[:] = s.result.x
        return ok

    # ----------------------------------------------------------------------------------------
    def slack_index(self, name: str) -> int | None:
        """Index in the decision y of group ``name``'s slack (None for a hard group)."""
        return self._group_rows[name][1]

    def slack(self, name: str) -> float:
        """Slack of soft group ``name`` in the last solution (0 for a hard group)."""
        j = self.slack_index(name)
        return 0.0 if j is None else float(self.y[j])

    def max_slack(self) -> float:
        """Largest slack of the last solution (0 without soft groups)."""
        if not self.n_slack:
            return 0.0
        return self._s_max if self.ok else float(self.y[self.nvn:].max())

    def active(self, tol: float = ACTIVE_TOL) -> dict[str, bool]:
        """Per group: is any row at a bound in the last solution (for diagnostics)."""
        return dict(zip(self.group_names, self.active_flags(tol)))

    def active_data(self) -> tuple[np.ndarray, ...]:
        """What :meth:`active_flags` works on after the QP's data, for a compiled caller
        (``active_rows``): the rows' map of V, the groups' row starts and slack indices,
        and its two buffers (the rows' values, the flags)."""
        return self._gv_d, self._act_starts, self._act_slack, self._act_g, self._act_out

    def active_flags(self, tol: float = ACTIVE_TOL) -> list[bool]:
        """:meth:`active`'s values in the groups' order (``constraints``)."""
        active_rows(self._gv_d, self._y_v, self._g_aff, self._lo_d, self._hi_d, self.y,
                     self._act_starts, self._act_slack, tol, self._act_g, self._act_out)
        return self._act_out.tolist()

    def predict(self, z0: np.ndarray, offsets: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Predicted (N+1) x nz states for a given input sequence v (N x nv) (overwrites the
        step's data)."""
        self.build(z0, offsets)
        return (self.z_aff + self.su @ np.asarray(v).reshape(-1)).reshape(self.n + 1, self.nz)


__all__ = ["QPSettings", "StageConstraint", "CondensedMPC", "SOLVERS", "gather_bounds", "plan",
           "active_rows"]
