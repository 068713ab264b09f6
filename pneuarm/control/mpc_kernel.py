"""The impedance-bounded MPC's step in numba: its index constants, the struct of the arrays it
works on, the step's stages and ``mpc_compiled_step``.

The controller (:mod:`pneuarm.control.mpc`) sets the arrays up and calls these kernels from
``step``; the compiled ticks (pneuarm.sim.compiled) call ``mpc_compiled_step`` on the same
struct (pneuarm.control.base: the compiled step). A step: the estimator (:func:`estimate`),
the integral error, the step's data and the force band (:func:`prepare_step`, eq. 65), the QP
data and v2's admittance bounds (:func:`prepare_qp`, eq. 67), DAQP's hot-started C solve and
the plan (:func:`lean_step`), the input and its bookkeeping (:func:`finish`).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit, types
from numba.experimental import structref

from pneuarm.control.base import D_STEP, compiled_step
from pneuarm.control.condensed_qp import ACTIVE_TOL, active_rows, gather_bounds, plan
from pneuarm.control.daqp_c import clock_us, solve_into
from pneuarm.pneumatics.cylinder import stribeck_tanh
from pneuarm.references import spec_derivatives, spec_samples
from pneuarm.signals import Y_CMD, Y_F, Y_PA, Y_PB, Y_T, Y_V, Y_X

# The step's scalars live in three arrays the compiled kernels read and write (no per-step
# tuples): ``io`` (the measurement and the reference's derivatives in, the step's results out),
# ``st`` (the controller's state between steps) and ``cnt`` (its counters).
I_T, I_X, I_PA, I_PB, I_V, I_F, I_R0, I_RD0, I_RDD0, I_DU_LO, I_DU_HI, I_KF = range(12)
(O_F, O_U, O_BAND, O_LO, O_HI, O_VHAT, O_DHAT, O_COMP, O_FLAG, O_ITERS, O_SOLVE_US, O_FINITE,
 O_SMAX, O_INFEASIBLE, O_KERNEL_US) = range(12, 27)
IO_SIZE = 27
S_E_INT, S_U_PREV, S_F_APPLIED, S_HAS_PLAN, S_PLAN_AGE, S_STARTED, S_COLD = range(7)
C_STEPS, C_INFEASIBLE, C_BAND_VIOLATION, C_BAND_UNREACHABLE, C_SOFT = range(5)  # C_SOFT + j: group j
# par: the step's constants
(P_DT, P_CLAMP, P_K, P_B, P_M, P_MASS, P_U_MIN, P_U_MAX, P_TOL, P_AREA_A, P_AREA_B, P_P_ATM,
 P_PRESSURE_FORCE, P_DIST_MODE, P_FRICTION, P_FRIC_REF_VEL, P_F_C, P_F_S, P_V_S, P_FRIC_I,
 P_K_TANH, P_C_V, P_INF, P_ADM, P_ADM_HOLD) = range(25)
PAR_SIZE = 25


@structref.register
class _StepDataType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class _StepData(structref.StructRefProxy):
    """Every array a step's kernels work on, passed as one argument (numba unboxes one
    struct instead of some fifty arrays: about 7 µs of the step on this machine)."""


structref.define_boxing(_StepDataType, _StepData)
_F1, _F2 = types.float64[::1], types.float64[:, ::1]
_I1 = types.intp[::1]
# name: type; the arrays are the controller's, the QP's and DAQP's own (views, not copies)
STEP_FIELDS = dict(
    io=_F1, st=_F1, cnt=types.int64[::1], par=_F1,
    kf_m=_F2, kf_w=_F1, kf_next=_F1,  # the estimator (estimators.ForceLoopKalman)
    spec=_F1, t_idx=_F1, r=_F1,  # the reference's compiled form (pneuarm.references,
    # empty: evaluated in Python), the offsets of its samples and the samples, steps -1..N+2
    z0=_F1, offsets=_F2, y_ref=_F2, w=_F1,  # the step's data (views of w)
    band_lo=_F1, band_hi=_F1, lim_lo=_F1, lim_hi=_F1, adm_lo=_F1, adm_hi=_F1,  # views of lohi
    reach_up=_F1, lohi=_F1,
    fused=_F2, out=_F1, g2=_F1, table=_F1, gather=_I1, bounds=_F1,  # CondensedMPC.kernel_data
    psi_map=_F2, prev_rows=_F2, aff_rows=_F2, z_row=_F1, psi=_F1, ze=_F1, sig=_F1,  # v2's admittance
    daqp=types.int64[::1], res_i32=types.int32[::1], x=_F1, ts=types.int64[::1],  # DirectModel
    y=_F1, su=_F2, z_aff=_F1, z=_F1,  # the solution and the plan
    slack_idx=_I1, prev_v=_F1, prev_z=_F1,
    gv_d=_F2, act_starts=_I1, act_slack=_I1, act_g=_F1,  # the active groups (diagnostics,
    act_out=types.boolean[::1])  # CondensedMPC.active_data)
STEP_TYPE = _StepDataType(list(STEP_FIELDS.items()))


# The arrays of a struct by name, as the controller hands them to :func:`new_step_data`
StepArrays = namedtuple("StepArrays", STEP_FIELDS)


@njit(cache=True)
def new_step_data(a):
    """A :class:`_StepData` of the arrays of ``a`` (a :data:`StepArrays`, each array
    C-contiguous as ``STEP_FIELDS`` types it): the struct's fields are these arrays, not
    copies."""
    k = structref.new(STEP_TYPE)
    k.io = a.io
    k.st = a.st
    k.cnt = a.cnt
    k.par = a.par
    k.kf_m = a.kf_m
    k.kf_w = a.kf_w
    k.kf_next = a.kf_next
    k.spec = a.spec
    k.t_idx = a.t_idx
    k.r = a.r
    k.z0 = a.z0
    k.offsets = a.offsets
    k.y_ref = a.y_ref
    k.w = a.w
    k.band_lo = a.band_lo
    k.band_hi = a.band_hi
    k.lim_lo = a.lim_lo
    k.lim_hi = a.lim_hi
    k.adm_lo = a.adm_lo
    k.adm_hi = a.adm_hi
    k.reach_up = a.reach_up
    k.lohi = a.lohi
    k.fused = a.fused
    k.out = a.out
    k.g2 = a.g2
    k.table = a.table
    k.gather = a.gather
    k.bounds = a.bounds
    k.psi_map = a.psi_map
    k.prev_rows = a.prev_rows
    k.aff_rows = a.aff_rows
    k.z_row = a.z_row
    k.psi = a.psi
    k.ze = a.ze
    k.sig = a.sig
    k.daqp = a.daqp
    k.res_i32 = a.res_i32
    k.x = a.x
    k.ts = a.ts
    k.y = a.y
    k.su = a.su
    k.z_aff = a.z_aff
    k.z = a.z
    k.slack_idx = a.slack_idx
    k.prev_v = a.prev_v
    k.prev_z = a.prev_z
    k.gv_d = a.gv_d
    k.act_starts = a.act_starts
    k.act_slack = a.act_slack
    k.act_g = a.act_g
    k.act_out = a.act_out
    return k


@njit(inline="always")
def _flag(value):
    """``value`` as a plain bool, the type the Python callers pass: numba types a literal flag
    as a constant and would compile its callee again for it (lean_step, finish, solve_into)."""
    return bool(value)


@njit(cache=True, inline="always")
def _copy_into(dst, at, src, n) -> None:
    """``dst[at:at + n] = src[:n]`` as a loop: numba's slice assignment from an array
    compiles in its shape-mismatch message (string formatting), which LLVM then optimises
    again in every function that calls this one (seconds of a cold compile)."""
    for i in range(n):
        dst[at + i] = src[i]


@njit(cache=True, inline="always")
def estimate(k):
    """The estimator's step: ``kf_w = [s, u, y]`` (its state, input and measurement,
    ``kf_m`` its one-step map) predicted with the input of the last period and corrected with
    y = [x, (F from the chamber pressures, eq. 9)]; the first step starts it at rest at the
    measurement. Clears ``io[I_KF]`` (done for this step)."""
    io, st, par, kf_w = k.io, k.st, k.par, k.kf_w
    x_m = io[I_X]
    f_meas = io[I_F]
    if not math.isfinite(f_meas):  # eq. 9 from the chamber pressures
        a_a, a_b = par[P_AREA_A], par[P_AREA_B]
        f_meas = io[I_PA] * a_a - io[I_PB] * a_b - par[P_P_ATM] * (a_a - a_b)
    if st[S_STARTED] == 0.0:  # at rest at the first measurement
        kf_w[:5] = 0.0
        kf_w[0] = x_m
        kf_w[2] = f_meas if par[P_PRESSURE_FORCE] != 0.0 else 0.0
        st[S_STARTED] = 1.0
    else:
        kf_w[5] = st[S_F_APPLIED]
        kf_w[6] = x_m
        if kf_w.shape[0] > 7:
            kf_w[7] = f_meas
        np.dot(k.kf_m, kf_w, k.kf_next)
        _copy_into(kf_w, 0, k.kf_next, k.kf_next.shape[0])
    io[I_KF] = 0.0


@njit(cache=True)
def prepare_step(k):
    """Estimator step, integral error, the step's data and the band and limit rows (eq. 65).

    :func:`estimate` unless it ran already this step (``io[I_KF]`` clear); ``r`` the
    reference at steps -1..N+2 (and ``io``'s derivatives), from ``spec`` if it is not empty;
    ``par[P_DIST_MODE]`` 0: D_k left as written, 1: D_k = 0 (the
    first cascade solve), 2: D_k = the estimated disturbance. Writes ``z0``, ``offsets``,
    ``y_ref``, the groups' bounds, the integral error and ``io``'s band, bounds and estimates.
    """
    io, st, par, kf_w = k.io, k.st, k.par, k.kf_w
    spec = k.spec
    if spec.shape[0]:  # a built-in reference, evaluated here
        t = io[I_T]
        spec_samples(spec, t, k.t_idx, k.r)
        io[I_R0], io[I_RD0], io[I_RDD0] = spec_derivatives(spec, t)
    if io[I_KF] != 0.0:
        estimate(k)
    x_m = io[I_X]
    v_hat, f_hat, fd_hat, d_hat = kf_w[1], kf_w[2], kf_w[3], kf_w[4]
    if math.isfinite(io[I_V]):  # the rig's velocity signal (differentiated position,
        v_hat = io[I_V]         # SensorParams.velocity): the hardware's, §4.2.6, §5.4.2
    r0, rd0, rdd0 = io[I_R0], io[I_RD0], io[I_RDD0]
    lim, u_min, u_max = par[P_CLAMP], par[P_U_MIN], par[P_U_MAX]
    e_int = min(max(st[S_E_INT] + par[P_DT] * (r0 - x_m), -lim), lim)  # integral clamping (§5.3.3)
    st[S_E_INT] = e_int
    u_prev = st[S_U_PREV]
    z0 = k.z0
    z0[0], z0[1], z0[2], z0[3], z0[4], z0[5] = x_m, v_hat, f_hat, fd_hat, e_int, u_prev
    r, offsets, y_ref = k.r, k.offsets, k.y_ref
    for i in range(offsets.shape[0]):
        offsets[i, 0] = r[i + 1]
        y_ref[i, 0] = r[i + 2]
    dist_mode = par[P_DIST_MODE]
    if dist_mode == 2.0:
        offsets[:, 1] = d_hat
    elif dist_mode == 1.0:
        offsets[:, 1] = 0.0
    # Force band from the impedance of the current error (eq. 65).
    acc_hat = (f_hat + d_hat) / par[P_MASS]
    f_band = abs(par[P_K] * (r0 - x_m) + par[P_B] * (rd0 - v_hat) + par[P_M] * (rdd0 - acc_hat))
    # The band the rate bound can reach (§5.3.2 hard, eq. 65 intersected with it): a band out
    # of reach is relaxed to the reachable edge, so the hard set is never empty.
    du_lo, du_hi = io[I_DU_LO], io[I_DU_HI]
    unreachable = -f_band > u_prev + du_hi or f_band < u_prev + du_lo
    band_lo, band_hi, reach_up = k.band_lo, k.band_hi, k.reach_up
    if unreachable:
        up, dn = u_prev + du_hi, u_prev + du_lo
        for i in range(band_lo.shape[0]):
            band_lo[i] = min(reach_up[i] + up, -f_band)
            band_hi[i] = max(-reach_up[i] + dn, f_band)
    else:
        band_lo[:] = -f_band
        band_hi[:] = f_band
    k.lim_lo[:] = min(u_min, u_prev)
    k.lim_hi[:] = max(u_max, u_prev)
    k.cnt[C_BAND_UNREACHABLE] += unreachable
    io[O_BAND], io[O_LO], io[O_HI] = f_band, max(-f_band, u_min), min(f_band, u_max)
    io[O_VHAT], io[O_DHAT] = v_hat, d_hat


@njit(cache=True, inline="always")
def _admittance_bounds(psi_map, r, plan_rows, z_row, psi, ze, sig, hold, inf, lo, hi):
    """Bounds of v2's admittance rows (eq. 67; see :func:`admittance`).

    ``plan_rows``: z_1..z_{N-1} of the shifted previous plan (or of the affine prediction);
    ``lo``/``hi`` the group's bounds, rows a1 = u + Z z and a2 = u - Z z interleaved per step.
    ``sig``: each stage's sign of the last step (0: none yet), overwritten with this step's;
    where the predicted impedance force is within ``hold`` (N, > 0) of zero, a stage keeps the
    sign its successor had (the plan is shifted by one stage), the last stage its own.
    """
    np.dot(psi_map, r, psi)
    np.dot(plan_rows, z_row, ze)
    n = psi.shape[0]
    for k in range(n):
        ps = psi[k]
        z_e = ps - ze[k]  # the predicted impedance force Z e_k
        negative = z_e < 0.0
        if hold > 0.0 and abs(z_e) < hold:
            held = sig[k + 1] if k + 1 < n else sig[k]
            if held != 0.0:
                negative = held < 0.0
        sig[k] = -1.0 if negative else 1.0
        if negative:  # sigma = -1: a1 >= psi, a2 <= -psi
            lo[2 * k], hi[2 * k] = ps, inf
            lo[2 * k + 1], hi[2 * k + 1] = -inf, -ps
        else:  # sigma = +1: a1 <= psi, a2 >= -psi
            lo[2 * k], hi[2 * k] = -inf, ps
            lo[2 * k + 1], hi[2 * k + 1] = -ps, inf


@njit(cache=True, inline="always")
def admittance(k):
    """Bounds of v2's admittance rows |u_k| <= |Z e_k| with the sign frozen (eq. 67).

    With sigma_k the sign of the predicted impedance force Ze_k = psi_k - Z z_k (from the
    shifted previous plan if it is the last step's, else V = 0), |u| <= sigma Ze is
    a1 = u + Z z <= psi and a2 = u - Z z >= -psi for sigma = +1, a1 >= psi and a2 <= -psi for
    sigma = -1: bounds on fixed rows, so the constraint matrix never changes.
    """
    st = k.st
    fresh_plan = st[S_HAS_PLAN] != 0.0 and st[S_PLAN_AGE] == 0.0
    _admittance_bounds(k.psi_map, k.r, k.prev_rows if fresh_plan else k.aff_rows, k.z_row,
                       k.psi, k.ze, k.sig, k.par[P_ADM_HOLD], k.par[P_INF], k.adm_lo, k.adm_hi)


@njit(cache=True)
def prepare_qp(k):
    """One compiled call for the whole QP of a step (no dual mode): :func:`prepare_step`,
    the QP data (``CondensedMPC.build``: ``out = fused w``), v2's admittance bounds (signs
    from the previous plan if it is the last step's, else from the affine prediction) and the
    solver's bounds (``gather_bounds``)."""
    prepare_step(k)
    np.dot(k.fused, k.w, k.out)
    if k.par[P_ADM] != 0.0:
        admittance(k)
    gather_bounds(k.lohi, k.g2, k.table, k.gather, k.bounds)


@njit(cache=True)
def finish(k, ok, dv, fallback, infeasible):
    """The step's input from its solution (``ok``: Δu = y[0]; else ``dv`` of a fallback, then
    clipped to the band) and its bookkeeping: soft-constraint counts, the plan kept for the
    next step, the rate and force limits, the additive friction compensation (eq. 94:
    F_d,act = F_d - F_frict); returns the force reference sent to the plant."""
    io, st, cnt, par, y = k.io, k.st, k.cnt, k.par, k.y
    tol = par[P_TOL]
    if ok:
        dv = y[0]
        slack_idx = k.slack_idx
        if slack_idx.shape[0] and io[O_SMAX] > tol:
            infeasible = True
            for j in range(slack_idx.shape[0]):
                cnt[C_SOFT + j] += y[slack_idx[j]] > tol
        _copy_into(k.prev_v, 0, y, k.prev_v.shape[0])
        _copy_into(k.prev_z, 0, k.z, k.z.shape[0])
        st[S_HAS_PLAN], st[S_PLAN_AGE] = 1.0, 0.0
    cnt[C_STEPS] += 1
    cnt[C_INFEASIBLE] += infeasible
    u_min, u_max, lo, hi = par[P_U_MIN], par[P_U_MAX], io[O_LO], io[O_HI]
    u = st[S_U_PREV] + dv
    if fallback:
        u = min(max(u, lo), hi)
    u = min(max(u, u_min), u_max)
    st[S_U_PREV] = u
    cnt[C_BAND_VIOLATION] += u > hi + tol or u < lo - tol
    comp = 0.0
    if par[P_FRICTION] == 1.0:  # additive (eq. 94)
        v_f = io[I_RD0] if par[P_FRIC_REF_VEL] != 0.0 else io[O_VHAT]
        comp = stribeck_tanh(v_f, par[P_F_C], par[P_F_S], par[P_V_S], par[P_FRIC_I],
                             par[P_K_TANH], par[P_C_V])
    f_out = min(max(u + comp, u_min), u_max)
    st[S_F_APPLIED] = f_out
    io[O_F], io[O_U], io[O_COMP], io[O_INFEASIBLE] = f_out, u, comp, infeasible
    return f_out


@njit(cache=True)
def lean_step(k, fresh, cold):
    """The whole step in one compiled call: :func:`prepare_qp`, DAQP's hot-started C solve
    (``daqp_c.solve_into``), the plan (``condensed_qp.plan``) and, if the solve succeeded,
    :func:`finish`. Returns whether it did; else the exit flag and the QP are left for the
    caller's retry, rescue or fallback. ``io[O_KERNEL_US]``: this call's own time (what the
    compiled ticks pay for the step; the Python around it in ``step`` not included)."""
    io, daqp = k.io, k.daqp
    t0 = clock_us(k.ts)
    prepare_qp(k)
    flag, iters, solve_us = solve_into(daqp[0], daqp[1], daqp[2], k.res_i32, k.x, k.ts, fresh,
                                       cold, k.y)
    io[O_FLAG], io[O_ITERS], io[O_SOLVE_US] = flag, iters, solve_us
    finite, s_max = False, 0.0
    if flag > 0:
        finite, s_max = plan(k.su, k.y, k.su.shape[1], k.z_aff, k.z)
    io[O_FINITE], io[O_SMAX] = finite, s_max
    if finite:
        finish(k, _flag(True), 0.0, _flag(False), _flag(False))
    io[O_KERNEL_US] = clock_us(k.ts) - t0
    return finite


@compiled_step.register(_StepDataType)
@njit(cache=True)
def mpc_compiled_step(k, y, row) -> int:
    """``step`` in the compiled ticks (pneuarm.control.base.compiled_step): the measurement
    ``y`` (``f_n`` NaN: eq. 9 from the pressures in the kernel), then :func:`lean_step`
    (DAQP's C model set up, not fresh; cold once after a failure, ``st[S_COLD]``), the
    command and the step's diagnostics row. Returns 1 when the solve failed or was not finite:
    the step is finished in Python (``finish_compiled``)."""
    io = k.io
    io[I_X], io[I_PA], io[I_PB], io[I_V], io[I_F] = y[Y_X], y[Y_PA], y[Y_PB], y[Y_V], y[Y_F]
    io[I_T], io[I_KF] = y[Y_T], 1.0
    if not lean_step(k, _flag(False), k.st[S_COLD] != 0.0):
        return 1
    k.st[S_COLD] = 0.0
    y[Y_CMD] = io[O_F]
    diagnostics_row(k, row)
    return 0


# A compiled step's diagnostics row (``diagnostics_row``, after the loop's D_T and D_FF):
# io, the groups' active flags, the decision y and the plan z
D_IO = D_STEP


@njit(cache=True, inline="always")
def diagnostics_row(k, row) -> None:
    """What ``diagnostics()`` reads of a successful step, into ``row`` (built into the
    dict after the compiled ticks, ``book_compiled``): io, the active flags
    (``CondensedMPC.active_flags``), y, z."""
    a = k.io.shape[0]
    _copy_into(row, 0, k.io, a)
    m_d = k.act_g.shape[0]
    active_rows(k.gv_d, k.y[:k.su.shape[1]], k.g2[:m_d], k.lohi[:m_d], k.lohi[m_d:], k.y,
                 k.act_starts, k.act_slack, ACTIVE_TOL, k.act_g, k.act_out)
    for j in range(k.act_out.shape[0]):
        row[a + j] = k.act_out[j]
    a += k.act_out.shape[0]
    _copy_into(row, a, k.y, k.y.shape[0])
    a += k.y.shape[0]
    _copy_into(row, a, k.z, k.z.shape[0])

