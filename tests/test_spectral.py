"""Welch spectra and FRF averaging against scipy.signal and known systems (App. A.1-A.2.1)."""

import numpy as np
import pytest
from scipy import signal

from pneuarm.experiments.spectral import (
    average_responses,
    cross_spectral_density,
    frequency_response,
    power_spectral_density,
)

FS = 1000.0


@pytest.fixture
def records():
    rng = np.random.default_rng(7)
    u = rng.standard_normal(20_000) + 0.3  # non-zero mean: removed first (eq. 114)
    b, a = signal.butter(2, 40.0, fs=FS)
    y = signal.lfilter(b, a, u) + 0.05 * rng.standard_normal(u.size) - 1.0
    return u, y


@pytest.mark.parametrize("nperseg,noverlap", [(1024, None), (1000, 250), (777, 0)])
def test_spectra_match_scipy(records, nperseg, noverlap):
    u, y = records
    kw = dict(fs=FS, nperseg=nperseg, noverlap=noverlap, window="hann", detrend="constant")
    f_ref, p_ref = signal.csd(u, y, **kw)
    f, p = cross_spectral_density(u, y, FS, nperseg, noverlap)
    np.testing.assert_allclose(f, f_ref)
    np.testing.assert_allclose(p, p_ref, rtol=1e-10, atol=1e-14 * np.abs(p_ref).max())
    _, puu_ref = signal.welch(u, **kw)
    _, puu = power_spectral_density(u, FS, nperseg, noverlap)
    np.testing.assert_allclose(puu, puu_ref, rtol=1e-10)
    _, c_ref = signal.coherence(u, y, **kw)
    c = frequency_response(u, y, FS, nperseg, noverlap).coherence
    np.testing.assert_allclose(c, c_ref, rtol=1e-9, atol=1e-12)


def test_h1_estimate_recovers_filter(records):
    u, y = records
    b, a = signal.butter(2, 40.0, fs=FS)
    resp = frequency_response(u, y, FS, 2048, f_excited_hz=(1.0, 100.0))
    _, h_true = signal.freqz(b, a, worN=resp.f_hz, fs=FS)
    band = (resp.f_hz > 1.0) & (resp.f_hz < 100.0)
    # the 0.05 output noise leaves an error of about 0.05 / sqrt(2 * n_segments) per bin
    assert np.max(np.abs(resp.h[band] - h_true[band])) < 0.04
    assert np.median(np.abs(resp.h[band] - h_true[band])) < 0.02
    assert np.all(resp.weight[~((resp.f_hz >= 1.0) & (resp.f_hz <= 100.0))] == 0.0)


def test_weighted_average_favours_coherent_trial():
    """Two trials of a pure gain 2: the noisy trial's bins get less weight (App. A.1.2)."""
    rng = np.random.default_rng(3)
    u1, u2 = rng.standard_normal((2, 16_000))
    clean = frequency_response(u1, 2.0 * u1 + 0.01 * rng.standard_normal(u1.size), FS, 1000)
    noisy = frequency_response(u2, 2.0 * u2 + 3.0 * rng.standard_normal(u2.size), FS, 1000)
    avg = average_responses([clean, noisy])
    band = avg.f_hz > 0
    err_avg = np.abs(avg.h[band] - 2.0)
    err_noisy = np.abs(noisy.h[band] - 2.0)
    plain = 0.5 * (clean.h + noisy.h)
    assert np.median(err_avg) < 0.2 * np.median(err_noisy)
    assert np.median(err_avg) < 0.5 * np.median(np.abs(plain[band] - 2.0))
    # the weights are coherence squared (thesis: weight = cxy.^2)
    w_clean, w_noisy = clean.coherence**2, noisy.coherence**2
    manual = (w_clean * clean.h + w_noisy * noisy.h) / (w_clean + w_noisy)
    np.testing.assert_allclose(avg.h[band], manual[band], rtol=1e-12)


def test_unexcited_bins_are_nan_and_grids_must_match():
    rng = np.random.default_rng(0)
    u = rng.standard_normal(8000)
    r = frequency_response(u, u, FS, 500, f_excited_hz=(10.0, 50.0))
    avg = average_responses([r, r])
    assert np.all(np.isnan(avg.h[avg.f_hz < 10.0]))
    assert np.allclose(avg.h[(avg.f_hz >= 10.0) & (avg.f_hz <= 50.0)], 1.0)
    other = frequency_response(u, u, FS, 400)
    with pytest.raises(ValueError, match="frequency grid"):
        average_responses([r, other])
    with pytest.raises(ValueError, match="nperseg"):
        cross_spectral_density(u[:100], u[:100], FS, 500)
    with pytest.raises(ValueError, match="NaN"):
        cross_spectral_density(np.full(600, np.nan), u[:600], FS, 500)
