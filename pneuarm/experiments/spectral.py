"""Welch spectra, frequency-response estimates and coherence-weighted averaging (App. A.1-A.2.1).

The estimates follow the thesis's MATLAB pipeline (``tfestimate``/``mscohere``): the mean is
removed from each record (App. A.1.1, eq. 114), the record is cut into overlapping windowed
segments (Welch), each segment's DFT gives auto and cross spectra (eqs. 116-117) that are averaged
over segments, and the transfer function is the H1 estimate P_uy / P_uu (eq. 118). Several trials
are combined by a weighted mean of their transfer functions with weights equal to the square of
their magnitude-squared coherence (eq. 122), restricted to each trial's excited band
(``Plot_AvgFreqResp.m``, App. A.2.1).

All functions are plain numpy; ``scipy.signal.csd``/``welch``/``coherence`` with a periodic Hann
window, constant detrending and density scaling give the same numbers (tests/test_spectral.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def _check_record(name: str, x: np.ndarray, nperseg: int) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or inf")
    if x.size < nperseg:
        raise ValueError(f"{name} has {x.size} samples: fewer than nperseg = {nperseg}")
    return x


def _segment_spectra(x: np.ndarray, nperseg: int, noverlap: int) -> np.ndarray:
    """One-sided DFTs of the Hann-windowed, mean-removed segments of x (rows = segments)."""
    step = nperseg - noverlap
    n_seg = 1 + (x.size - nperseg) // step
    index = np.arange(nperseg)[None, :] + step * np.arange(n_seg)[:, None]
    seg = x[index]
    seg = seg - seg.mean(axis=1, keepdims=True)  # constant detrend per segment
    return np.fft.rfft(seg * hann(nperseg)[None, :], axis=1)


def hann(n: int) -> np.ndarray:
    """Periodic Hann window of length n (the DFT-even window Welch's method uses)."""
    return 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)


def _params(nperseg: int, noverlap: int | None) -> tuple[int, int]:
    if isinstance(nperseg, bool) or not isinstance(nperseg, int | np.integer) or nperseg < 8:
        raise ValueError(f"nperseg = {nperseg!r}: must be an integer >= 8")
    noverlap = nperseg // 2 if noverlap is None else noverlap
    if not 0 <= noverlap < nperseg:
        raise ValueError(f"noverlap = {noverlap!r}: must be in [0, nperseg = {nperseg})")
    return int(nperseg), int(noverlap)


def cross_spectral_density(x: np.ndarray, y: np.ndarray, fs_hz: float, nperseg: int,
                           noverlap: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch cross spectral density P_xy = E[conj(X) Y] (App. A.1.1, eq. 117).

    Parameters
    ----------
    x, y : array
        Equally long records sampled at ``fs_hz``; their means are removed first (eq. 114).
    fs_hz : float
        Sampling rate, Hz.
    nperseg : int
        Segment length in samples (frequency resolution fs_hz / nperseg).
    noverlap : int, optional
        Overlap in samples (default nperseg // 2).

    Returns
    -------
    f_hz, p_xy : array
        Frequencies 0 ... fs_hz/2 and the complex density, (unit_x unit_y)/Hz.
    """
    if fs_hz <= 0:
        raise ValueError(f"fs_hz = {fs_hz!r}: must be > 0")
    nperseg, noverlap = _params(nperseg, noverlap)
    x = _check_record("x", x, nperseg)
    y = _check_record("y", y, nperseg)
    if x.size != y.size:
        raise ValueError(f"x and y differ in length: {x.size} != {y.size}")
    fx = _segment_spectra(x - x.mean(), nperseg, noverlap)
    fy = _segment_spectra(y - y.mean(), nperseg, noverlap)
    w = hann(nperseg)
    p = (np.conj(fx) * fy).mean(axis=0) / (fs_hz * np.sum(w * w))
    # one-sided: fold negative frequencies onto positive ones, except DC (and Nyquist)
    last = -1 if nperseg % 2 == 0 else None
    p[1:last] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs_hz), p


def power_spectral_density(x: np.ndarray, fs_hz: float, nperseg: int,
                           noverlap: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch power spectral density P_xx (App. A.1.1, eq. 116), real, unit_x^2/Hz."""
    f, p = cross_spectral_density(x, x, fs_hz, nperseg, noverlap)
    return f, p.real


@dataclass(frozen=True)
class FrequencyResponse:
    """An estimated transfer function on a frequency grid, with its coherence.

    ``weight`` is zero outside the band the input excited, and the averaging weight
    (coherence^2) inside it (App. A.2.1).
    """

    f_hz: np.ndarray
    h: np.ndarray  # complex output/input ratio
    coherence: np.ndarray  # magnitude-squared coherence in [0, 1] (eq. 122)
    weight: np.ndarray

    @property
    def magnitude_db(self) -> np.ndarray:
        """20 log10 |h|."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.h))

    @property
    def phase_deg(self) -> np.ndarray:
        """Phase of h, degrees."""
        return np.degrees(np.angle(self.h))


def frequency_response(u: np.ndarray, y: np.ndarray, fs_hz: float, nperseg: int,
                       noverlap: int | None = None, f_excited_hz: tuple[float, float] | None = None
                       ) -> FrequencyResponse:
    """H1 estimate Y/U = P_uy / P_uu and coherence |P_uy|^2 / (P_uu P_yy) (eqs. 118, 122).

    Parameters
    ----------
    u, y : array
        Input and output records (same length, sampled at ``fs_hz``).
    fs_hz, nperseg, noverlap
        As in :func:`cross_spectral_density`.
    f_excited_hz : (float, float), optional
        Band the input excited (e.g. the chirp's start and end frequencies); bins outside it get
        zero averaging weight. Default: every bin but DC.
    """
    f, p_uy = cross_spectral_density(u, y, fs_hz, nperseg, noverlap)
    _, p_uu = power_spectral_density(u, fs_hz, nperseg, noverlap)
    _, p_yy = power_spectral_density(y, fs_hz, nperseg, noverlap)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = p_uy / p_uu
        coh = np.abs(p_uy) ** 2 / (p_uu * p_yy)
    coh = np.where(np.isfinite(coh), np.clip(coh, 0.0, 1.0), 0.0)
    if f_excited_hz is None:
        excited = f > 0.0
    else:
        lo, hi = f_excited_hz
        if not 0.0 <= lo < hi:
            raise ValueError(f"f_excited_hz = {f_excited_hz!r}: need 0 <= lo < hi")
        excited = (f >= lo) & (f <= hi)
    weight = np.where(excited & np.isfinite(h), coh**2, 0.0)
    return FrequencyResponse(f, h, coh, weight)


def average_responses(responses: Sequence[FrequencyResponse]) -> FrequencyResponse:
    """Coherence^2-weighted mean over trials (App. A.1.2, ``Plot_AvgFreqResp.m``).

    h_avg = sum(w h) / sum(w), coh_avg = sum(w coh) / sum(w) with w = coh^2 on each trial's
    excited band; bins with no weight are NaN in ``h`` and zero in ``weight``.
    """
    if not responses:
        raise ValueError("responses is empty: need at least one trial")
    f = responses[0].f_hz
    for i, r in enumerate(responses[1:], start=1):
        if r.f_hz.shape != f.shape or not np.allclose(r.f_hz, f):
            raise ValueError(f"trial {i} has a different frequency grid: use the same fs_hz "
                             "and nperseg for every trial")
    w = np.stack([r.weight for r in responses])
    h = np.stack([np.where(r.weight > 0, r.h, 0.0) for r in responses])
    c = np.stack([r.coherence for r in responses])
    w_sum = w.sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        h_avg = np.where(w_sum > 0, (w * h).sum(axis=0) / w_sum, np.nan + 0j)
        c_avg = np.where(w_sum > 0, (w * c).sum(axis=0) / w_sum, 0.0)
    return FrequencyResponse(f, h_avg, c_avg, w_sum / len(responses))
