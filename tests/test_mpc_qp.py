"""MPC machinery: discretisation, condensed QP vs independent solvers, eq. 88, dual mode."""

import numpy as np
import pytest
import qpsolvers
import scipy.linalg as sla
from scipy.signal import cont2discrete

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
from pneuarm.bench.mpc import run_model_loop
from pneuarm.control.base import make_controller
from pneuarm.control.condensed_qp import HESSIAN_REG, CondensedMPC, QPSettings, StageConstraint
from pneuarm.control.dual_mode import B2_LP_BOX, lqr_terminal, terminal_horizon
from pneuarm.control.linear_models import tracking_model, zoh_discretize
from pneuarm.params import TestbedParams
from pneuarm.plants.force_loop_model import (
    FORCE_LOOP_OMEGA_N_RAD_S,
    FORCE_LOOP_ZETA,
    force_loop_model,
)
from pneuarm.plants.model import ModelPlant


def test_zoh_matches_scipy_cont2discrete():
    """eqs. 62-64 on the eq. 61 model equal scipy's ZOH; the mass comes from the parameters."""
    m = TestbedParams().moving_mass_kg
    a, b, _ = force_loop_model(m, FORCE_LOOP_OMEGA_N_RAD_S, FORCE_LOOP_ZETA)
    for dt in (0.01, 0.005, 0.0033):
        g, h = zoh_discretize(a, b, dt)
        gs, hs, *_ = cont2discrete((a, b, np.eye(4), np.zeros((4, 1))), dt, method="zoh")
        np.testing.assert_allclose(g, gs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(h, hs, rtol=1e-12, atol=1e-14)
    # DC gain of the force loop is 1: a constant F_d gives F = F_d, accelerating m at F_d/m.
    g, h = zoh_discretize(a, b, 0.01)
    x = np.zeros(4)
    for _ in range(2000):
        x = g @ x + h[:, 0] * 6.0
    assert x[2] == pytest.approx(6.0, rel=1e-9)


def test_tracking_model_integral_and_velocity_form():
    """The augmented model (eqs. 73-74) integrates r - x and applies u_prev + Δu this period."""
    a, b, e = force_loop_model(3.0, FORCE_LOOP_OMEGA_N_RAD_S, FORCE_LOOP_ZETA)
    mdl = tracking_model(a, b, e, 0.01)
    g, h = zoh_discretize(a, b, 0.01)
    z = np.array([0.01, 0.02, 3.0, 10.0, 0.001, 4.0])
    dv, r = 1.5, 0.02
    z1 = mdl.a @ z + mdl.b[:, 0] * dv + mdl.e_ref * r
    np.testing.assert_allclose(z1[:4], g @ z[:4] + h[:, 0] * (4.0 + dv), rtol=1e-13)
    assert z1[4] == pytest.approx(0.001 + 0.01 * (r - 0.01))
    assert z1[5] == pytest.approx(5.5)


def _eq89(dt, tau):
    a = np.array([[1, dt, 0], [0, 1, dt], [0, 0, 1 - dt / tau]])
    b = np.array([[0.0], [0.0], [dt / tau]])
    return a, b


@pytest.mark.parametrize("solver", ["daqp", "piqp"])
@pytest.mark.parametrize("r_w,q_w,n", [(1e-3, 1.0, 4), (0.0, 1.0, 4), (2e-2, 3.0, 8)])
def test_unconstrained_gain_equals_eq88(r_w, q_w, n, solver):
    """U = (M'QM + R)^-1 M'Q (Y_c - K_CA x - M_CA D) (eq. 88) on the eq. 89 model, with R the
    QP's input weight plus its Hessian regularisation (``hessian_reg / cost_scale``)."""
    dt, tau = 0.01, 0.05
    a, b = _eq89(dt, tau)
    c = np.array([[1.0, 0.0, 0.0]])
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=3) * [1e-3, 1e-2, 1.0]
    dist = np.zeros((n, 3))
    dist[:, 1] = rng.normal(size=n) * 1e-3  # D_k enters the velocity row (eq. 89)
    y_c = rng.normal(size=n) * 1e-3
    # Eq. 80 matrices, by explicit powers (independent of the condensing recursion).
    k_ca = np.vstack([c @ np.linalg.matrix_power(a, i + 1) for i in range(n)])
    m_cab = np.zeros((n, n))
    m_ca = np.zeros((n, 3 * n))
    for i in range(n):
        for j in range(i + 1):
            m_cab[i, j] = (c @ np.linalg.matrix_power(a, i - j) @ b)[0, 0]
            m_ca[i, 3 * j:3 * j + 3] = c @ np.linalg.matrix_power(a, i - j)
    mpc = CondensedMPC(a, b, c, [[q_w]], [[r_w]], n, -np.inf, np.inf,
                       settings=QPSettings(solver=solver))
    q = q_w * np.eye(n)
    r = (r_w + HESSIAN_REG / mpc.cost_scale) * np.eye(n)
    lhs = m_cab.T @ q @ m_cab + r
    u_closed = np.linalg.lstsq(lhs, m_cab.T @ q @ (y_c - k_ca @ x0 - m_ca @ dist.ravel()),
                               rcond=None)[0]
    mpc.build(x0, dist, y_c[:, None])
    assert mpc.solve(), mpc.status
    z = mpc.z
    np.testing.assert_allclose(z, mpc.predict(x0, dist, mpc.v), atol=1e-12)
    # Compare the input where it affects the outputs (relative degree 3: the last two inputs of
    # a horizon are nearly free when R = 0) and the predicted outputs.
    np.testing.assert_allclose((c @ z[1:].T).ravel(), m_cab @ u_closed + k_ca @ x0
                               + m_ca @ dist.ravel(), atol=1e-9)
    if r_w > 0:
        np.testing.assert_allclose(mpc.v[:, 0], u_closed, rtol=1e-5, atol=1e-6)
    else:
        np.testing.assert_allclose(mpc.v[:n - 2, 0], u_closed[:n - 2], rtol=1e-5, atol=1e-6)


def _to_qpsolvers(qp):
    g, hl, hu = qp["G"], qp["h_l"], qp["h_u"]
    up, lo = np.isfinite(hu), np.isfinite(hl)
    gg = np.vstack([g[up], -g[lo]])
    hh = np.r_[hu[up], -hl[lo]]
    ub = np.where(np.isfinite(qp["x_u"]), qp["x_u"], 1e20)
    return dict(P=qp["P"], q=qp["c"], G=gg, h=hh, lb=qp["x_l"], ub=ub)


TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, tol_ktratio=1e-8,
             max_iter=500)


def _random_instance(rng, soft, solver):
    nz, n = 4, 10
    a = sla.expm(rng.normal(size=(nz, nz)) * 0.05)
    b = rng.normal(size=(nz, 1)) * 0.1
    c_out = rng.normal(size=(2, nz))
    f_z = rng.normal(size=(2, nz))
    con = StageConstraint("g", f_z, rng.normal(size=(2, 1)), np.arange(1, n + 1), soft=soft)
    mpc = CondensedMPC(a, b, c_out, np.diag(rng.uniform(0.5, 2, 2)), [[rng.uniform(0, 0.1)]],
                       n, -0.5, 0.5, [con], settings=QPSettings(solver=solver))
    z0 = rng.normal(size=nz)
    y_ref = rng.normal(size=(n, 2)) * 2.0
    mpc.build(z0, np.zeros((n, nz)), y_ref)
    g_aff = (f_z @ mpc.z_aff.reshape(n + 1, nz)[1:].T).T
    # Bounds tight around the unconstrained prediction: many constraints active.
    con.lo[:] = (g_aff - rng.uniform(0.0, 0.3, g_aff.shape)).ravel()
    con.hi[:] = (g_aff + rng.uniform(0.0, 0.3, g_aff.shape)).ravel()
    return mpc


@pytest.mark.parametrize("build,match", [
    (lambda a, b: QPSettings(solver="osqp"), r"solver = 'osqp': must be one of \['daqp', 'piqp'\]"),
    (lambda a, b: CondensedMPC(a, b, np.eye(2), np.eye(2), [[0.0]], 0, -1.0, 1.0),
     r"horizon = 0: must be >= 1"),
    (lambda a, b: CondensedMPC(a, b, np.eye(2), np.eye(2), [[0.0]], 3, 1.0, -1.0),
     r"v_min = \[1.\] > v_max = \[-1.\]"),
    (lambda a, b: CondensedMPC(a, b, np.eye(2), np.eye(2), [[0.0]], 3, -1.0, 1.0,
                               [StageConstraint("late", np.eye(2), np.zeros((2, 1)), [4])]),
     r"constraint 'late': step 4 outside 0..3"),
])
def test_condensed_qp_rejects_bad_input_by_name(build, match):
    """A bad solver, horizon, input box or constraint step is a ValueError naming it."""
    a, b = np.array([[1.0, 0.01], [0.0, 1.0]]), np.array([[0.0], [0.01]])
    with pytest.raises(ValueError, match=match):
        build(a, b)


@pytest.mark.filterwarnings("ignore:Converted matrix")
@pytest.mark.parametrize("solver", ["daqp", "piqp"])
def test_condensed_qp_equals_independent_solver_random(solver):
    """Random condensed MPC QPs with active constraints: DAQP / PIQP == Clarabel within 1e-5."""
    rng = np.random.default_rng(11)
    n_active = 0
    for i in range(20):
        mpc = _random_instance(rng, soft=bool(i % 2), solver=solver)
        assert mpc.solve(), mpc.status
        qp = mpc.qp()
        x_ref = qpsolvers.solve_qp(**_to_qpsolvers(qp), solver="clarabel", **TIGHT)
        np.testing.assert_allclose(mpc.y, x_ref, atol=1e-5)
        n_active += int(any(mpc.active().values()))
    assert n_active >= 15  # the comparison covered active constraints


def test_terminal_weight_solves_lyapunov_eq70():
    """Q_bar - (A+BK)' Q_bar (A+BK) = Q + K'RK (eq. 70) for the DARE gain."""
    a, b, e = force_loop_model(3.0, FORCE_LOOP_OMEGA_N_RAD_S, FORCE_LOOP_ZETA)
    mdl = tracking_model(a, b, e, 0.01)
    q = np.diag([100.0, 0, 0, 0, 1.0, 0])
    r = np.array([[1e-4]])
    k, qbar = lqr_terminal(mdl.a, mdl.b, q, r)
    phi = mdl.a + mdl.b @ k
    assert np.max(np.abs(np.linalg.eigvals(phi))) < 1.0
    np.testing.assert_allclose(qbar - phi.T @ qbar @ phi, q + k.T @ r @ k, rtol=1e-6,
                               atol=1e-6 * np.max(np.abs(qbar)))


def _b2_script_model():
    """The continuous augmented model of the App. B.2 script, discretised by expm."""
    dt, m, wf, zf = 0.01, 3.0, 2 * np.pi * 45, 0.5
    ac = np.zeros((7, 7))
    ac[0, 1], ac[1, 2], ac[2, 3] = 1, 1 / m, 1
    ac[3, 2], ac[3, 3], ac[3, 5] = -wf**2, -2 * zf * wf, wf**2
    ac[4, 0], ac[5, 6] = 1, 1
    g1 = sla.expm(ac * dt)
    return g1[:6, :6], g1[:6, 6:7]


def test_dual_mode_horizons_of_b2():
    """The LPs of eqs. 71-72 on the B.2 setup give the thesis's k_u = 4, k_x = 3.

    ``terminal_horizon`` returns the number of mode-2 steps that must be constrained; the B.2
    script prints that number minus one (its final ``i = i - 1``, then ``Nc = i - 1``), which is
    the thesis's count.
    """
    g, h = _b2_script_model()
    k, _ = lqr_terminal(g, h, np.diag([100.0, 0, 0, 0, 1, 0]), np.zeros((1, 1)))
    phi = g + h @ k
    k_u, ext = terminal_horizon(phi, k, np.array([-10.0]), np.array([10.0]), B2_LP_BOX)
    assert k_u - 1 == 4
    assert ext[k_u - 1][0, 0] <= 10.0 < ext[k_u - 2][0, 0]  # the LP max crosses u_max
    xmax = np.array([0.044, 1e10, 100, 1e10, 1e10, 10])
    xmin = -xmax
    xmin[0] = 0.0
    sel = np.array([[0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 1], [1, 0, 0, 0, 0, 0.0]])
    k_x, _ = terminal_horizon(phi, sel, sel @ xmin, sel @ xmax, B2_LP_BOX)
    assert k_x - 1 == 3


def test_controller_dual_mode_horizons_and_terminal_rows():
    """The controller computes its own k_u, k_x (our velocity-form model) and adds the rows."""
    ctrl = make_controller("mpc-v1", {"dual_mode": True})
    plant = ModelPlant()
    ctrl.reset(plant.info(0, 0.01))
    assert 1 <= ctrl.k_u <= 10 and 1 <= ctrl.k_x <= 10
    assert {"terminal_du", "terminal_x"} <= set(ctrl.cons)
    assert ctrl.qp.q_terminal is not None


def test_reuse_preconditioner_same_solution():
    """PIQP's preconditioner reuse changes the time, not the solution."""
    sols = []
    for reuse in (False, True):
        ctrl = make_controller("mpc-v2", {"solver": "piqp", "reuse_preconditioner": reuse,
                                          "r_du": 1e-6})
        run_model_loop(ctrl, 1.0)
        sols.append(ctrl.prev_v.copy())
    np.testing.assert_allclose(sols[0], sols[1], atol=1e-4)
