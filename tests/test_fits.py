"""Impedance fit and bandwidth detection against systems simulated with scipy.signal."""

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import brentq

from pneuarm.experiments.fits import bandwidth, fit_impedance, impedance_magnitude_db
from pneuarm.experiments.metrics import NRMSVE_BOUND, release_response
from pneuarm.experiments.spectral import average_responses, frequency_response
from pneuarm.tracking import nrmsve, rmse, second_half

FS = 1000.0
NPERSEG = 5000  # 0.2 Hz resolution


def chirp_record(f0, f1, duration_s, amplitude):
    t = np.arange(0.0, duration_s, 1.0 / FS)
    return t, amplitude * signal.chirp(t, f0, duration_s, f1, method="linear", phi=-90)


@pytest.mark.parametrize("k,b,m", [(2000.0, 40.0, 3.0), (8000.0, 150.0, 3.3), (500.0, 20.0, 1.0)])
def test_impedance_pipeline_recovers_mass_spring_damper(k, b, m):
    """Force chirps into 1/(M s^2 + B s + K), simulated by scipy.signal.lsim; Z = F/X fitted."""
    plant = signal.lti([1.0], [m, b, k])
    responses = []
    for amp, seed in ((20.0, 1), (12.0, 2)):
        t, f = chirp_record(0.2, 15.0, 40.0, amp)
        f = f + 0.2 * np.random.default_rng(seed).standard_normal(t.size)  # sensor noise
        _, x, _ = signal.lsim(plant, f, t)
        responses.append(frequency_response(x, f, FS, NPERSEG, f_excited_hz=(0.2, 15.0)))
    z = average_responses(responses)
    fit = fit_impedance(z.f_hz, z.h, f_lo_hz=0.5, f_hi_range_hz=(5.0, 10.0))
    assert fit.stiffness_n_per_m == pytest.approx(k, rel=0.05)
    assert fit.damping_ns_per_m == pytest.approx(b, rel=0.05)
    assert fit.mass_kg == pytest.approx(m, rel=0.05)
    assert 5.0 <= fit.f_hi_hz <= 10.0 and fit.f_lo_hz > 0.5
    assert fit.rmse_db < 0.5


def test_impedance_fit_exact_on_model_curve():
    f = np.linspace(0.1, 20.0, 200)
    k, wn, zeta = 3000.0, 2 * np.pi * 3.0, 0.4
    z = 10 ** (impedance_magnitude_db(f, k, wn, zeta) / 20)
    fit = fit_impedance(f, z)
    assert fit.stiffness_n_per_m == pytest.approx(k, rel=1e-4)
    assert fit.wn_rad_s == pytest.approx(wn, rel=1e-4)
    assert fit.zeta == pytest.approx(zeta, rel=1e-3)
    assert fit.rmse_db < 1e-4
    with pytest.raises(ValueError, match="f_hi_range_hz"):
        fit_impedance(f, z, f_lo_hz=6.0, f_hi_range_hz=(5.0, 10.0))


def _analytic_bandwidth(wn, zeta):
    """First frequency where |wn^2/(s^2 + 2 zeta wn s + wn^2)| leaves [-3, 3] dB."""
    def mag_db(f):
        w = 2 * np.pi * f
        return 20 * np.log10(wn**2 / abs(complex(wn**2 - w**2, 2 * zeta * wn * w)))

    f_grid = np.linspace(1e-3, 10 * wn / (2 * np.pi), 200_001)
    out = np.flatnonzero(np.abs([mag_db(f) for f in f_grid[::100]]) > 3.0)[0] * 100
    lo, hi = f_grid[max(out - 100, 0)], f_grid[out]
    bound = 3.0 if mag_db(hi) > 0 else -3.0
    return brentq(lambda f: mag_db(f) - bound, lo, hi)


@pytest.mark.parametrize("f_n,zeta", [(4.0, 0.7), (6.0, 1.0), (3.0, 0.2)])
def test_bandwidth_of_second_order_system(f_n, zeta):
    """Position chirp through a known 2nd-order loop (scipy.signal.lsim): bandwidth within 5 %."""
    wn = 2 * np.pi * f_n
    loop = signal.lti([wn**2], [1.0, 2 * zeta * wn, wn**2])
    t, r = chirp_record(0.2, 20.0, 40.0, 0.01)
    r = r + 0.02  # a bias (operating point); the mean is removed by the estimator
    _, y, _ = signal.lsim(loop.to_ss(), r, t, X0=[0.0, 0.02 / wn**2])  # at rest at the bias
    resp = frequency_response(r, y, FS, NPERSEG, f_excited_hz=(0.2, 20.0))
    bw = bandwidth(resp.f_hz, resp.h, f_range_hz=(0.2, 20.0))
    expected = _analytic_bandwidth(wn, zeta)
    assert bw.crossed
    assert bw.direction == (1 if zeta < 0.38 else -1)
    assert bw.hz == pytest.approx(expected, rel=0.05)


def test_bandwidth_not_crossed_reports_top_frequency():
    f = np.linspace(0, 10, 101)
    bw = bandwidth(f, np.ones_like(f), (0.5, 8.0))
    assert not bw.crossed and bw.hz == pytest.approx(8.0) and bw.direction == 0


def test_rmse_and_nrmsve_hand_computed():
    # errors 3, -4, 0, 0 -> RMSE = sqrt(25/4) = 2.5
    assert rmse(np.array([3.0, -4.0, 1.0, 2.0]), np.array([0.0, 0.0, 1.0, 2.0])) == 2.5
    # velocity errors 1, -1, 1, -1 -> RMS 1; F_norm = A_ref = 0.5 -> 2.0
    assert nrmsve(np.array([1.0, -1.0, 2.0, 0.0]), np.array([0.0, 0.0, 1.0, 1.0]), 0.5) == 2.0
    # a 90-degree-lagging 1 Hz sine: velocity error amplitude sqrt(2) * 2 pi A -> RMS 2 pi A
    t = np.arange(0, 10, 1e-3)
    a = 0.01
    w = 2 * np.pi
    v_ref, v = a * w * np.cos(w * t), a * w * np.cos(w * t - np.pi / 2)
    assert nrmsve(v, v_ref, a) == pytest.approx(2 * np.pi, rel=1e-3)
    assert 2 * np.pi < NRMSVE_BOUND
    mask = second_half(t)
    assert mask.sum() == pytest.approx(t.size / 2, abs=2) and mask[-1] and not mask[0]
    with pytest.raises(ValueError, match="f_norm"):
        nrmsve(v, v_ref, 0.0)


def test_release_response_of_damped_oscillator():
    """x - r = d e^{-zeta wn t} cos(wd t): overshoot = -d exp(-pi zeta / sqrt(1 - zeta^2))."""
    t = np.arange(0, 6, 1e-3)
    d, zeta, wn = 0.01, 0.3, 2 * np.pi * 2.0
    wd = wn * np.sqrt(1 - zeta**2)
    t_rel = 1.0
    tau = np.maximum(t - t_rel, 0)
    e = d * np.exp(-zeta * wn * tau) * (np.cos(wd * tau) + zeta * wn / wd * np.sin(wd * tau))
    x = 0.02 + np.where(t >= t_rel, e, d)
    r = np.full_like(t, 0.02)
    out = release_response(t, x, r, t_rel, direction=+1, band_fraction=0.05)
    assert out.overshoot == pytest.approx(-d * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=1e-3)
    # 5 % envelope: exp(-zeta wn ts) / sqrt(1 - zeta^2) = 0.05 bounds the settling time
    ts_env = -np.log(0.05 * np.sqrt(1 - zeta**2)) / (zeta * wn)
    assert out.settled and 0.6 * ts_env < out.settling_time_s <= ts_env
    assert out.steady_state_error < 1e-5
    # over-damped return from the other side: positive overshoot (Fig. 37 convention)
    slow = 0.02 - np.where(t >= t_rel, d * np.exp(-0.5 * tau), d)
    over = release_response(t, slow, r, t_rel, direction=-1)
    assert over.overshoot > 0
    assert over.rmse == pytest.approx(np.sqrt(np.mean((d * np.exp(-0.5 * tau[t >= t_rel])) ** 2)), rel=1e-9)
