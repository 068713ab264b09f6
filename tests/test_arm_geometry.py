"""Kinematic maps of the CRR arm (App. D.1, eqs. 97-102, 146-174)."""

import math

import numpy as np
import pytest

from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.params import DEG, ArmParams, default_arm_params

P = default_arm_params()
TH13 = np.linspace(*geo.theta13_range(P), 201)
TH35 = np.linspace(*geo.theta35_range(P), 201)


def test_design_targets_of_section_6_4_2():
    lo, hi = np.degrees(geo.theta13_range(P))
    assert lo == pytest.approx(11.0, abs=0.5) and hi == pytest.approx(72.0, abs=0.5)
    arm1 = np.abs(geo.moment_arm_1(TH13, P))
    arm2 = np.abs(geo.moment_arm_2(TH35, P))
    for arm in (arm1, arm2):  # §6.4.2: moment arms of 5-50 mm
        assert 5e-3 <= arm.min() and arm.max() <= 50e-3
    # the minimum moment arm of joint 1 is at full extension (θ13 -> 11°)
    assert np.argmin(arm1) == 0
    assert geo.stroke_from_theta13(TH13[0], P) == pytest.approx(P.cylinder1.stroke_m, abs=1e-12)


def test_round_trips_over_the_whole_range():
    s1 = geo.stroke_from_theta13(TH13, P)
    s2 = geo.stroke_from_theta35(TH35, P)
    np.testing.assert_allclose(geo.theta13_from_stroke(s1, P), TH13, atol=1e-10)
    np.testing.assert_allclose(geo.theta35_from_stroke(s2, P), TH35, atol=1e-10)
    strokes = np.linspace(0.0, P.cylinder1.stroke_m, 101)
    np.testing.assert_allclose(geo.stroke_from_theta13(geo.theta13_from_stroke(strokes, P), P),
                               strokes, atol=1e-12)
    # both strokes span exactly the cylinder
    assert s1.min() == pytest.approx(0.0, abs=1e-12)
    assert s2.max() == pytest.approx(P.cylinder2.stroke_m, abs=1e-12)


@pytest.mark.parametrize("p", [P, ArmParams(gamma_a1_rad=10 * DEG, gamma_a2_rad=-12 * DEG,
                                            gamma_b_rad=8 * DEG, l_tu_m=0.07)])
def test_vector_maps_equal_the_thesis_closed_forms(p):
    t13 = np.linspace(*geo.theta13_range(p), 51)
    t35 = np.linspace(*geo.theta35_range(p), 51)
    j1, j2 = geo.joint1(t13, p), geo.joint2(t35, p)
    np.testing.assert_allclose(j1.d, geo.d1_from_theta13(t13, p), atol=1e-13)  # eq. 160
    np.testing.assert_allclose(j2.d, geo.d2_from_theta35(t35, p), atol=1e-13)  # eq. 161
    np.testing.assert_allclose(j1.phi, geo.phi12_from_d1(j1.d, p), atol=1e-10)  # eq. 162
    np.testing.assert_allclose(j2.phi, geo.phi34_from_d2(j2.d, p), atol=1e-10)  # eq. 164
    np.testing.assert_allclose(geo.theta13_from_d1(j1.d, p), t13, atol=1e-10)  # eq. 158
    np.testing.assert_allclose(geo.theta35_from_d2(j2.d, p), t35, atol=1e-10)  # eq. 159
    # eq. 168, thesis form of the exact moment arm
    g = p.gamma_a1_rad + p.gamma_a2_rad
    l_pr = j1.d + p.l_qr_m
    np.testing.assert_allclose(j1.dd, -p.l_ar_m * p.l_pa_m * np.sin(g + t13) / l_pr, atol=1e-13)
    l_su = j2.d + p.l_tu_m
    np.testing.assert_allclose(j2.dd, -p.l_bu_m * p.l_sb_m * np.sin(t35 - p.gamma_b_rad) / l_su,
                               atol=1e-13)  # eq. 169


def test_moment_arm_is_the_distance_from_the_hinge_to_the_cylinder_line():
    j1 = geo.joint1(TH13, P)
    pp = geo.point_p(P)
    r = P.l_ar_m * np.stack([np.cos(TH13 + P.gamma_a2_rad), np.sin(TH13 + P.gamma_a2_rad)], -1)
    axis = (r - pp) / np.linalg.norm(r - pp, axis=-1, keepdims=True)
    # perpendicular distance from A (origin) to line P-R = |P x axis|
    dist = np.abs(pp[0] * axis[:, 1] - pp[1] * axis[:, 0])
    np.testing.assert_allclose(np.abs(j1.dd), dist, rtol=1e-12)


def test_derivatives_against_finite_differences():
    h = 1e-6
    for joint, th in ((geo.joint1, TH13[1:-1]), (geo.joint2, TH35[1:-1])):
        a, b, c = joint(th - h, P), joint(th, P), joint(th + h, P)
        np.testing.assert_allclose(b.dd, (c.stroke - a.stroke) / (2 * h), atol=1e-9)
        np.testing.assert_allclose(b.dphi, (c.phi - a.phi) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(b.ddd, (c.dd - a.dd) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(b.ddphi, (c.dphi - a.dphi) / (2 * h), atol=1e-7)


def test_velocity_maps_eqs_166_to_174():
    rng = np.random.default_rng(6)
    thd = rng.normal(0.0, 2.0, TH13.size)
    s1d = geo.stroke_rate_1(TH13, thd, P)
    np.testing.assert_allclose(geo.theta13_rate(geo.stroke_from_theta13(TH13, P), s1d, P)[1:-1],
                               thd[1:-1], rtol=1e-9)
    s2d = geo.stroke_rate_2(TH35, thd, P)
    np.testing.assert_allclose(geo.theta35_rate(geo.stroke_from_theta35(TH35, P), s2d, P)[1:-1],
                               thd[1:-1], rtol=1e-9)
    # along a trajectory θ(t): the rates equal d/dt of the position maps
    t = np.linspace(0.0, 1.0, 2001)
    th = np.mean(geo.theta13_range(P)) + 0.4 * np.sin(2 * np.pi * t)
    thdot = 0.4 * 2 * np.pi * np.cos(2 * np.pi * t)
    np.testing.assert_allclose(geo.stroke_rate_1(th, thdot, P)[1:-1],
                               np.gradient(geo.stroke_from_theta13(th, P), t)[1:-1], atol=2e-5)
    np.testing.assert_allclose(geo.phi12_rate(th, thdot, P)[1:-1],
                               np.gradient(geo.phi12_from_theta13(th, P), t)[1:-1], atol=2e-5)


def test_simplified_moment_arms_are_eqs_101_102_and_differ_from_exact():
    np.testing.assert_allclose(geo.moment_arm_1_simplified(TH13, P), -P.l_ar_m * np.sin(TH13))
    np.testing.assert_allclose(geo.moment_arm_2_simplified(TH35, P), -P.l_bu_m * np.sin(TH35))
    # same sign everywhere, and they agree where the crank is near-perpendicular
    assert np.all(geo.moment_arm_1_simplified(TH13, P) * geo.moment_arm_1(TH13, P) > 0)
    assert np.all(geo.moment_arm_2_simplified(TH35, P) * geo.moment_arm_2(TH35, P) > 0)


def test_torque_force_conversions_and_virtual_work():
    th, f = TH13[50], 120.0
    tau = geo.torque_from_force(1, f, th, P)
    # virtual work: F δs = τ δθ
    h = 1e-7
    ds = geo.stroke_from_theta13(th + h, P) - geo.stroke_from_theta13(th - h, P)
    assert tau * 2 * h == pytest.approx(f * ds, rel=1e-7)
    for joint, angles in ((1, TH13), (2, TH35)):
        for model in ("exact", "simplified"):
            back = geo.force_from_torque(joint, geo.torque_from_force(joint, f, angles, P, model),
                                         angles, P, model)
            np.testing.assert_allclose(back, f, rtol=1e-12)
    # eqs. 106 and 110
    assert geo.torque_limit(1, 100.0, th, P) == pytest.approx(P.l_ar_m * math.sin(th) * 100.0)
    assert geo.torque_rate_limit(2, 1000.0, P) == pytest.approx(P.l_bu_m * 1000.0)


def test_torque_rate_eq_108_against_finite_differences():
    t = np.linspace(0.0, 0.5, 5001)
    th = 0.8 + 0.3 * np.sin(4 * t)
    thd = 1.2 * np.cos(4 * t)
    f = 50.0 + 30.0 * np.sin(7 * t)
    fd = 210.0 * np.cos(7 * t)
    for model in ("exact", "simplified"):
        tau = geo.torque_from_force(1, f, th, P, model)
        rate = geo.torque_rate(1, f, fd, th, thd, P, model)
        np.testing.assert_allclose(rate[1:-1], np.gradient(tau, t)[1:-1], atol=1e-3)


def test_near_minimum_moment_arm_maps_stay_finite():
    th = geo.theta13_range(P)[0]  # full extension, smallest moment arm
    arm = geo.moment_arm_1(th, P)
    assert 5e-3 < abs(arm) < 8e-3
    force = geo.force_from_torque(1, 1.0, th, P)
    assert np.isfinite(force) and abs(force) == pytest.approx(1.0 / abs(arm))
    assert np.isfinite(geo.theta13_rate(P.cylinder1.stroke_m - 1e-9, 0.1, P))


def test_out_of_range_inputs_raise_naming_value_and_range():
    with pytest.raises(ValueError, match=r"s1 = 0\.04.*\[0, 0\.03175\]"):
        geo.theta13_from_stroke(0.04, P)
    with pytest.raises(ValueError, match="s2 = -0.001"):
        geo.theta35_from_stroke(-0.001, P)
    with pytest.raises(ValueError, match=r"theta13 = 1\.5 rad: outside the reachable range"):
        geo.stroke_from_theta13(1.5, P)
    with pytest.raises(ValueError, match="theta35"):
        geo.moment_arm_2(np.array([-2.0, 0.0]), P)
    with pytest.raises(ValueError, match="theta13 = nan"):
        geo.joint1(float("nan"), P)
    with pytest.raises(ValueError, match="triangle P-A-R closes only"):
        ArmParams(l_qr_m=0.3)
    with pytest.raises(ValueError, match="triangle S-B-U closes only"):
        ArmParams(l_tu_m=0.01)
    with pytest.raises(ValueError, match="joint = 3"):
        geo.torque_from_force(3, 1.0, 0.5, P)
