"""Benchmark controllers (§4.2): LQT gains, estimators, tracking at the ten operating points,
impedance stiffness, the SMC-vs-PID stiffness ordering (Fig. 34)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.signal import sosfilt, sosfilt_zi

from pneuarm.control import make_controller
from pneuarm.control.base import Measurement
from pneuarm.control.estimators import Butterworth, make_estimator
from pneuarm.control.lqt import dlqr, solve_dare
from pneuarm.experiments.metrics import NRMSVE_BOUND
from pneuarm.experiments.operating_points import OPERATING_POINTS
from pneuarm.experiments.registry import run_experiment
from pneuarm.params import SensorParams
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.references import Constant, Sine
from pneuarm.sim.loop import simulate

BENCHMARKS = ("pid", "lqt", "impedance", "smc")
NOISE = {"sensors.position_noise_m": 2e-5, "sensors.pressure_noise_pa": 500.0}


# -- LQT ----------------------------------------------------------------------------------------
def test_solve_dare_matches_scipy_on_random_systems():
    rng = np.random.default_rng(4)
    for n, m in ((2, 1), (4, 2), (6, 1)):
        a = rng.normal(size=(n, n))
        a *= 1.2 / max(abs(np.linalg.eigvals(a)))  # open-loop unstable
        b = rng.normal(size=(n, m))
        q = np.diag(rng.uniform(0.1, 10.0, n))
        r = np.diag(rng.uniform(0.1, 2.0, m))
        s = solve_dare(a, b, q, r)
        np.testing.assert_allclose(s, solve_discrete_are(a, b, q, r), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("q_position", [1e6, 3e7, 1e9])
def test_lqt_gain_equals_scipy_dare_and_closed_loop_is_stable(q_position):
    ctrl = make_controller("lqt", {"q_position": q_position, "q_integral": 10 * q_position})
    info = Testbed().info(0, 0.01)
    a, b, k = ctrl.design(info)
    p = ctrl.params
    q = np.diag([p.q_position, p.q_velocity, 0.0, 0.0, p.q_integral])
    r = np.array([[p.r_force]])
    s = solve_discrete_are(a, b, q, r)
    k_scipy = np.linalg.solve(b.T @ s @ b + r, b.T @ s @ a)  # eq. 42
    np.testing.assert_allclose(k, k_scipy, rtol=1e-7)
    poles = np.linalg.eigvals(a - b @ k)
    assert np.max(np.abs(poles)) < 1.0
    # eq. 46: the integral row integrates the position with the controller period
    assert a[4, 0] == pytest.approx(0.01) and a[4, 4] == 1.0
    # the position gain grows with Q (the dominant parameter)
    k_low, _ = dlqr(a, b, np.diag([1e5, 0, 0, 0, 1e6]), r)
    assert k[0, 0] > k_low[0, 0]


# -- estimators ---------------------------------------------------------------------------------
def test_streaming_butterworth_equals_scipy_sosfilt():
    rng = np.random.default_rng(1)
    x = 0.3 + np.cumsum(rng.normal(size=400)) * 0.01
    filt = Butterworth(2, 20.0, 100.0)
    ours = np.array([filt(v) for v in x])
    zi = sosfilt_zi(filt.sos) * x[0]
    ref, _ = sosfilt(filt.sos, x, zi=zi)
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", ["kalman", "fd"])
def test_estimators_recover_velocity_and_acceleration_from_noisy_sensors(kind):
    """Replay a noisy run's 100 Hz measurements (fresh noise); compare with the true velocity
    and acceleration (gradient of the true velocity)."""
    sensors = SensorParams(position_noise_m=2e-5, pressure_noise_pa=500.0)
    amp, w = 0.0154, 2 * math.pi
    tr = simulate(Testbed(sensors=sensors), make_controller("pid"), Sine(0.0254, amp, 1.0), 3.0,
                  seed=3)
    rng = np.random.default_rng(5)
    info = Testbed().info(0, 0.01)
    est = make_estimator(kind, info, 20.0)
    idx = np.arange(0, len(tr["t"]), 10)
    v_est, a_est = [], []
    for i in idx:
        y = Measurement(t=tr["t"][i], x_m=tr["x"][i] + 2e-5 * rng.standard_normal(),
                        p_a_pa=tr["x_p_a"][i] + 500 * rng.standard_normal(),
                        p_b_pa=tr["x_p_b"][i] + 500 * rng.standard_normal())
        e = est.update(y)
        v_est.append(e.v)
        a_est.append(e.a)
    v_true = tr["x_dot"][idx]
    a_true = np.gradient(tr["x_dot"], tr["t"])[idx]
    keep = tr["t"][idx] > 1.0
    v_err = np.sqrt(np.mean((np.array(v_est) - v_true)[keep] ** 2))
    a_err = np.sqrt(np.mean((np.array(a_est) - a_true)[keep] ** 2))
    v_peak, a_peak = amp * w, amp * w * w
    # measured: velocity 5.9 % (Kalman) and 9.6 % (differences) of its peak. The acceleration
    # of a 1 Hz, 15 mm sine (0.6 m/s^2 peak) is of the order of the friction's 1.8 m/s^2, so
    # both estimates err by about the signal itself (1.0 and 0.9 of the peak, docs/benchmarks.md)
    if kind == "kalman":  # the model-based filter is tighter on velocity
        assert v_err < 0.08 * v_peak and a_err < 1.5 * a_peak
    else:  # the 20 Hz Butterworths lag in phase
        assert v_err < 0.15 * v_peak and a_err < 1.5 * a_peak


def test_kalman_step_agrees_with_the_matrix_form():
    """``kalman_step`` (plain loops, compiled) against the filter's matrix equations in numpy
    (prediction, gain by a linear solve, Joseph form) over 300 noisy steps: the same state
    and covariance to rounding."""
    info = Testbed().info(0, 0.01)
    est = make_estimator("kalman", info, 20.0)
    rng = np.random.default_rng(2)
    z = p_cov = None
    for k in range(300):
        x_m = 0.03 + 0.01 * math.sin(0.05 * k) + 2e-5 * rng.standard_normal()
        f_meas = 40.0 * math.cos(0.05 * k) + rng.standard_normal()
        p = est.params
        if z is None:
            u0 = -p.coulomb_n * math.tanh(0.0 / est.v_eps) + est.gravity_n  # (the model's input at v = 0)
            z = np.array([x_m, 0.0, f_meas, 0.0, -f_meas - u0])
            p_cov = est.p_cov.copy()
        else:
            u = -p.coulomb_n * math.tanh(z[1] / est.v_eps) + est.gravity_n
            z = est.a_d @ z + est.b_d * u
            p_cov = est.a_d @ p_cov @ est.a_d.T + est.q_d
        h = est.h
        gain = np.linalg.solve(h @ p_cov @ h.T + est.r, h @ p_cov).T
        z = z + gain @ (np.array([x_m, f_meas]) - h @ z)
        ikh = np.eye(5) - gain @ h
        p_cov = ikh @ p_cov @ ikh.T + gain @ est.r @ gain.T
        est.update(Measurement(t=0.01 * k, x_m=x_m, p_a_pa=math.nan, p_b_pa=math.nan, f_n=f_meas))
        np.testing.assert_allclose(est.z, z, rtol=1e-9, atol=1e-12 * np.abs(z).max())
        np.testing.assert_allclose(est.p_cov, p_cov, rtol=1e-9, atol=1e-12 * np.abs(p_cov).max())


def test_kalman_velocity_unbiased_under_a_steady_push():
    """The lumped-disturbance state absorbs a constant unmeasured force (contact)."""
    info = Testbed().info(0, 0.01)
    est = make_estimator("kalman", info, 20.0)
    tb = Testbed()
    c = tb.const
    # cart at rest, pressures giving -30 N that an (unmeasured) contact force balances
    p_b = 0.5 * (c.p_s + c.p_e)
    p_a = (-30.0 + p_b * c.area_b + c.p_atm * (c.area_a - c.area_b)) / c.area_a
    for k in range(200):
        e = est.update(Measurement(t=0.01 * k, x_m=0.03, p_a_pa=p_a, p_b_pa=p_b))
    assert abs(e.v) < 1e-5 and abs(e.a) < 1e-3
    assert est.disturbance_n == pytest.approx(30.0, abs=0.5)


# -- tracking at the ten operating points --------------------------------------------------------
CASES = [(name, {}, noisy) for name in BENCHMARKS for noisy in (False, True)]
CASES += [(name, {"controller.force_loop": "iol"}, False) for name in ("pid", "lqt", "impedance")]


@pytest.mark.parametrize(("name", "overrides", "noisy"), CASES)
def test_tracks_1hz_sine_at_all_operating_points(name, overrides, noisy):
    """Bounded error and valid nRMSvE at the defaults (§4.1.2, §4.3.2); measured worst RMSE
    1.5 mm (LQT), worst max error 2.7 mm, worst nRMSvE 4.0."""
    settings = {**overrides, "experiment.duration_s": 4.0, **(NOISE if noisy else {})}
    for op in OPERATING_POINTS:
        m = run_experiment("sine", name, settings, operating_point=op.index, seed=op.index).metrics
        assert m["rmse_mm"] < 2.0, (op.name, m)
        assert m["max_error_mm"] < 3.5, (op.name, m)
        assert m["valid"] and m["nrmsve"] < NRMSVE_BOUND, (op.name, m)


def test_dominant_parameters_order_accuracy():
    """Fig. 32: error falls as the dominant parameter grows (centre-large, 1 Hz)."""
    def rmse(name, overrides):
        s = {**overrides, "experiment.duration_s": 4.0}
        return run_experiment("sine", name, s, operating_point=1).metrics["rmse_mm"]

    assert rmse("lqt", {"controller.q_position": 1e6, "controller.q_integral": 1e7}) > rmse("lqt", {}) \
        > rmse("lqt", {"controller.q_position": 1e9, "controller.q_integral": 1e10})
    assert rmse("smc", {"controller.lambda_per_s": 20.0}) > rmse("smc", {})
    assert rmse("pid", {"controller.kp_n_per_m": 2000.0}) > rmse("pid", {})
    assert rmse("impedance", {"controller.stiffness_n_per_m": 500.0}) > rmse("impedance", {})


@pytest.mark.parametrize("name", BENCHMARKS)
def test_saturation_never_produces_nan(name):
    """A reference far outside what the loop can follow drives every output into its limits."""
    tb = Testbed()
    ctrl = make_controller(name)
    tr = simulate(tb, ctrl, Constant(tb.x_max_m), 1.0, x0=[tb.x_min_m])
    assert np.all(np.isfinite(tr["x_u"]))
    assert np.all((tr["x_u"] >= tb.const.u_min) & (tr["x_u"] <= tb.const.u_max))
    if ctrl.output == "force":  # the declared effort limit is the one the output meets
        lim = ctrl.effort_limit()
        assert lim == ctrl.params.force_limit_n
        assert np.max(np.abs(tr["x_f_ref"])) <= lim
    assert abs(tr["x"][-1] - tb.x_max_m) < 2e-3  # and it still gets there


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="estimator"):
        make_controller("smc", {"estimator": "magic"})
    with pytest.raises(ValueError, match="force_loop"):
        make_controller("impedance", {"force_loop": "bang-bang"})
    with pytest.raises(ValueError, match="stiffness_n_per_m"):
        make_controller("impedance", {"stiffness_n_per_m": -5.0})
    with pytest.raises(ValueError, match="derivative_cutoff_hz"):
        make_controller("lqt", {"estimator": "fd", "derivative_cutoff_hz": 80.0}).reset(
            Testbed().info(0, 0.01))


# -- compliance ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("force_loop", "push_m", "rel"), [("pid", 0.01 * 0.0254, 0.02),
                                                      ("pid", 0.015, 0.02),
                                                      ("iol", 0.015, 0.05)])
def test_impedance_perturbation_stiffness_matches_target(force_loop, push_m, rel):
    """Release test (§4.1.4) at the centre; force over displacement during the hold.

    Measured: exact to 0.1 % with the PID force loop (its integrator removes any force offset;
    the tanh friction of eq. 12 vanishes at rest), 2.5-3 % low with the IOL loop at a 15 mm
    push. At the thesis's 0.01-in push the IOL loop's ~0.1 N offset (the underlapped valve
    breaks its overlapped-valve model) is comparable to k d = 0.25-1.3 N: 0.62-0.91 of the
    target, so that case is not asserted. The issue asks 25 %; asserted 2 % and 5 %.
    """
    for k in (1000.0, 2000.0, 3000.0, 5000.0):
        settings = {"controller.stiffness_n_per_m": k, "controller.force_loop": force_loop, "experiment.push_m": push_m}
        m = run_experiment("release", "impedance", settings, operating_point=1).metrics
        assert m["perturbation_stiffness_n_per_m"] == pytest.approx(k, rel=rel), (k, m)


def test_smc_is_stiffer_than_pid_at_comparable_accuracy():
    """Fig. 34 ordering: PID's fitted stiffness, interpolated to SMC's 1 Hz RMSE along PID's
    K_p, stays below SMC's (measured: SMC 4.2 kN/m at 1.33 mm, PID ~3.4 kN/m there)."""
    imp = {"experiment.n_trials": 1, "experiment.chirp_duration_s": 15.0}

    def point(name, overrides):
        rmse = run_experiment("sine", name, {**overrides, "experiment.duration_s": 4.0},
                              operating_point=1).metrics["rmse_mm"]
        k = run_experiment("impedance", name, {**overrides, **imp},
                           operating_point=1).metrics["stiffness_n_per_m"]
        return rmse, k

    smc_rmse, smc_k = point("smc", {})
    pid = sorted(point("pid", {"controller.kp_n_per_m": kp}) for kp in (3000.0, 6000.0))
    (e_lo, k_hi), (e_hi, k_lo) = pid  # lower error <-> higher gain and stiffness
    assert e_lo <= smc_rmse <= e_hi  # SMC's accuracy lies within the PID range compared
    k_pid_at_smc = k_hi + (smc_rmse - e_lo) / (e_hi - e_lo) * (k_lo - k_hi)
    assert smc_k > 1.1 * k_pid_at_smc
