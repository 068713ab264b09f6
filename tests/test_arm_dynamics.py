"""Arm dynamics: Pinocchio full (App. D.3) and simplified (App. D.4.1) models vs MuJoCo."""

import math

import mujoco
import numpy as np
import pytest

from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import (
    FullArmDynamics,
    SimplifiedArmDynamics,
    joint_linearisation,
    linearisation_grid,
)
from pneuarm.plants.arm.model import arm_model, set_configuration
from pneuarm.plants.arm.params import default_arm_params

P = default_arm_params()
R13, R35 = geo.theta13_range(P), geo.theta35_range(P)
GRID = [(a, b) for a in np.linspace(R13[0] + 0.02, R13[1] - 0.02, 4)
        for b in np.linspace(R35[0] + 0.02, R35[1] - 0.02, 4)]


@pytest.fixture(scope="module")
def full():
    return FullArmDynamics(P)


@pytest.fixture(scope="module")
def mj():
    m = arm_model(P)
    return m, mujoco.MjData(m)


def _mj_qacc(mj, theta, theta_dot, f_piston, f_ee=None):
    m, d = mj
    set_configuration(m, d, *theta, P, *theta_dot)
    d.ctrl[:] = f_piston
    d.qfrc_applied[:] = 0.0
    if f_ee is not None:
        mujoco.mj_applyFT(m, d, np.asarray(f_ee, float), np.zeros(3), d.site("end_effector").xpos,
                          m.site("end_effector").bodyid[0], d.qfrc_applied)
    mujoco.mj_forward(m, d)
    return np.array([d.qacc[m.joint(n).dofadr[0]] for n in ("theta13", "theta35")])


def test_pinocchio_reads_the_whole_tree_and_places_it_like_mujoco(full, mj):
    m, d = mj
    assert full.model.nq == 6
    for theta in GRID[::5]:
        set_configuration(m, d, *theta, P)
        for site in ("end_effector", "push_link3", "push_link5"):
            np.testing.assert_allclose(full.site_position(theta, site), d.site(site).xpos,
                                       atol=1e-12)


def test_cross_engine_accelerations_within_1_percent(full, mj):
    rng = np.random.default_rng(11)
    worst = 0.0
    for theta in GRID:
        for theta_dot in ((0.0, 0.0), tuple(rng.normal(0, 2.0, 2))):
            f = rng.uniform(-150, 150, 2)
            f_ee = rng.normal(0, 5.0, 3) * np.array([1, 0, 1])
            a_mj = _mj_qacc(mj, theta, theta_dot, f, f_ee)
            a_pin = full.forward_dynamics(theta, theta_dot, f, f_ee)
            worst = max(worst, np.linalg.norm(a_mj - a_pin) / np.linalg.norm(a_pin))
    # MuJoCo's soft loop constraints (impedance 0.9999) leave ~1e-4 relative error
    assert worst < 1e-3


def test_cross_engine_gravity_and_mass_matrix(full, mj):
    m, d = mj
    for theta in GRID:
        set_configuration(m, d, *theta, P)
        q, _, jac, _ = full.tree_state(theta)
        # reorder Pinocchio's tree columns to MuJoCo's dofs (same joint names)
        order = [full.model.idx_vs[full.model.getJointId(m.joint(i).name)] for i in range(m.njnt)]
        g_mj = jac[order].T @ d.qfrc_bias
        np.testing.assert_allclose(g_mj, full.gravity(theta), atol=1e-10)
        mfull = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, mfull)
        np.testing.assert_allclose(jac[order].T @ mfull @ jac[order], full.mass_matrix(theta),
                                   atol=1e-12)
        # gravity as MuJoCo sees it through the loops: the holding forces give no acceleration
        a_free = _mj_qacc(mj, theta, (0, 0), (0, 0))
        a_held = _mj_qacc(mj, theta, (0, 0), full.holding_forces(theta))
        assert np.max(np.abs(a_held)) < 3e-4 * np.max(np.abs(a_free))


def _lagrange_coriolis(dyn, theta, theta_dot, h=1e-6):
    """c_i = Σ_jk (∂M_ij/∂θ_k - ½ ∂M_jk/∂θ_i) θ̇_j θ̇_k from finite differences of M."""
    dm = []
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        dm.append((dyn.mass_matrix(np.add(theta, e)) - dyn.mass_matrix(np.subtract(theta, e)))
                  / (2 * h))
    v = np.asarray(theta_dot)
    return np.array([sum((dm[k][i, j] - 0.5 * dm[i][j, k]) * v[j] * v[k]
                         for j in range(2) for k in range(2)) for i in range(2)])


@pytest.mark.parametrize("which", ["full", "simplified"])
def test_coriolis_is_the_christoffel_form_of_the_mass_matrix(which, full):
    dyn = full if which == "full" else SimplifiedArmDynamics(P)
    for theta in GRID[::3]:
        thd = (1.3, -2.1)
        np.testing.assert_allclose(dyn.coriolis(theta, thd), _lagrange_coriolis(dyn, theta, thd),
                                   atol=1e-8)
        # c is quadratic in the velocities
        np.testing.assert_allclose(dyn.coriolis(theta, (0, 0)), 0.0, atol=1e-14)


def test_simplified_model_equals_the_thesis_equations_221_222():
    dyn = SimplifiedArmDynamics(P)
    g, m5, lab = P.gravity_m_per_s2, P.m5_kg, P.l_ab_m
    bx, by = P.l_bg5_x_m, P.l_bg5_y_m
    for t13, t35 in GRID:
        c, s = math.cos(t35), math.sin(t35)
        m11 = (P.i3_lumped_a_kg_m2 + P.i5_g5_kg_m2
               + m5 * ((bx + lab * c) ** 2 + (by - lab * s) ** 2))
        m12 = P.i5_g5_kg_m2 + m5 * (bx * (bx + lab * c) + by * (by - lab * s))
        m22 = P.i5_g5_kg_m2 + m5 * (bx**2 + by**2)
        np.testing.assert_allclose(dyn.mass_matrix((t13, t35)), [[m11, m12], [m12, m22]],
                                   rtol=1e-12)
        t03, t05 = P.theta01_rad + t13, P.theta01_rad + t13 + t35
        g1 = (P.m3_lumped_kg * g * P.l_ag3_lumped_m * math.cos(t03)  # eq. 217 with y3 = 0
              + m5 * g * (lab * math.cos(t03) + bx * math.cos(t05) - by * math.sin(t05)))
        g2 = m5 * g * (bx * math.cos(t05) - by * math.sin(t05))  # eq. 218
        np.testing.assert_allclose(dyn.gravity((t13, t35)), [g1, g2], rtol=1e-10)


def test_generalised_forces_by_virtual_work(full):
    theta = GRID[6]
    q = full.generalized_force(theta, (100.0, 0.0))
    assert q[1] == 0.0 and q[0] == pytest.approx(100.0 * geo.moment_arm_1(theta[0], P))
    q = full.generalized_force(theta, (0.0, 40.0))
    assert q[0] == 0.0 and q[1] == pytest.approx(40.0 * geo.moment_arm_2(theta[1], P))
    # F3 at C: Q = J_C^T F3, J_C from finite differences of the end-point position
    h = 1e-7
    jac = np.column_stack([(full.site_position(np.add(theta, e)) - full.site_position(
        np.subtract(theta, e))) / (2 * h) for e in (np.array([h, 0]), np.array([0, h]))])
    f3 = np.array([3.0, 0.0, -9.0])
    np.testing.assert_allclose(full.generalized_force(theta, f_ee_n=f3), jac.T @ f3, atol=1e-7)


def test_linearisation_eq_105(full):
    theta = (0.7, -2.0)
    for joint in (1, 2):
        lin = joint_linearisation(full, theta, joint)
        assert lin.inertia_kg_m2 == pytest.approx(full.mass_matrix(theta)[joint - 1, joint - 1])
        assert lin.gravity_torque_nm == pytest.approx(full.gravity(theta)[joint - 1])
        # the linear model predicts the gravity torque at a nearby angle
        e = np.zeros(2)
        e[joint - 1] = 0.01
        pred = lin.gravity_torque_nm - lin.k_gravity_nm_per_rad * 0.01
        assert full.gravity(np.add(theta, e))[joint - 1] == pytest.approx(pred, abs=2e-4)
        assert lin.a21_per_s2 == pytest.approx(lin.k_gravity_nm_per_rad / lin.inertia_kg_m2)
    rows = linearisation_grid(full, 3)
    assert len(rows) == 9 and all(r["I13_kg_m2"] > r["I35_kg_m2"] > 0 for r in rows)
    with pytest.raises(ValueError, match="joint = 0"):
        joint_linearisation(full, theta, 0)


def test_simplified_vs_full_differences_are_bounded(full):
    simp = SimplifiedArmDynamics(P)
    rel_m, rel_g = [], []
    for theta in GRID:
        mf, ms = full.mass_matrix(theta), simp.mass_matrix(theta)
        rel_m.append(np.abs(np.diag(ms) / np.diag(mf) - 1.0).max())
        gf, gs = full.gravity(theta), simp.gravity(theta)
        rel_g.append(abs(gs[0] / gf[0] - 1.0))
    # App. D.4.3: close enough for control, not equal (the cylinders move)
    assert 1e-3 < max(rel_m) < 0.35
    assert max(rel_g) < 0.35


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="theta"):
        FullArmDynamics(P).mass_matrix((0.5,))
    with pytest.raises(ValueError, match="moment_arms"):
        SimplifiedArmDynamics(P, moment_arms="thesis")
    with pytest.raises(ValueError, match="site"):
        FullArmDynamics(P).site_jacobian((0.5, -2.0), "knee")
