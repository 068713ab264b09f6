"""Frequency-response fits: the mass-spring-damper impedance model and the +-3 dB bandwidth.

- :func:`fit_impedance` fits |Z(jw)| = |K + B jw - M w^2| in dB (§4.1.3, eq. 26), written as
  k |1 - (w/w_n)^2 + 2 j zeta w/w_n| with parameters (k, w_n, zeta) as ``Plot_FRF_FitVariable.m``
  (App. A.2.3) does, from 0.5 Hz to an upper bound chosen within a range by the best RMSE.
- :func:`bandwidth` is the first frequency where |Y/R| leaves [-3 dB, +3 dB] (§4.1.1,
  ``Get_Bandwidth.m``, App. A.2.2), interpolated between the two bins around the crossing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


def impedance_magnitude_db(f_hz: np.ndarray, k: float, wn_rad_s: float, zeta: float) -> np.ndarray:
    """20 log10 |k (1 - (w/w_n)^2 + 2 j zeta w/w_n)| (App. A.2.3, ``f2ndorder``)."""
    s = 2.0 * np.pi * np.asarray(f_hz, dtype=float) / wn_rad_s
    return 20.0 * np.log10(k * np.sqrt((1.0 - s * s) ** 2 + 4.0 * zeta * zeta * s * s))


@dataclass(frozen=True)
class ImpedanceFit:
    """Fitted Z(s) = K + B s + M s^2 (eq. 26) and the frequency range that fitted best."""

    stiffness_n_per_m: float  # K = k
    damping_ns_per_m: float  # B = 2 zeta w_n M
    mass_kg: float  # M = k / w_n^2
    wn_rad_s: float
    zeta: float
    f_lo_hz: float  # first frequency used
    f_hi_hz: float  # chosen upper bound
    rmse_db: float  # RMSE of the fit in dB over [f_lo_hz, f_hi_hz]
    n_points: int


def _initial_guesses(f_hz: np.ndarray, mag: np.ndarray) -> list[np.ndarray]:
    """Start points (sqrt k, w_n, zeta) from a linear fit of |Z|^2 = K^2 + (B^2 - 2KM) w^2 + M^2 w^4."""
    w2 = (2.0 * np.pi * f_hz) ** 2
    a = np.column_stack([np.ones_like(w2), w2, w2 * w2])
    c, *_ = np.linalg.lstsq(a / mag[:, None] ** 2, np.ones_like(w2), rcond=None)  # relative LS
    k0 = np.sqrt(c[0]) if c[0] > 0 else float(mag[0])
    m0 = np.sqrt(c[2]) if c[2] > 0 else 0.0
    b2 = c[1] + 2.0 * k0 * m0
    guesses = []
    if m0 > 0:
        wn0 = np.sqrt(k0 / m0)
        zeta0 = np.sqrt(max(b2, 0.0)) / (2.0 * m0 * wn0)
        guesses.append(np.array([np.sqrt(k0), wn0, max(zeta0, 1e-3)]))
    w_top = 2.0 * np.pi * f_hz[-1]
    for wn0, zeta0 in ((0.5 * w_top, 0.3), (2.0 * w_top, 1.0), (0.2 * w_top, 0.1)):
        guesses.append(np.array([np.sqrt(float(mag[0])), wn0, zeta0]))
    return guesses


def _fit_once(f_hz: np.ndarray, mag_db: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares fit in dB of (sqrt k, w_n, zeta); returns parameters and RMSE (dB)."""
    best_p, best_rmse = None, np.inf
    for p0 in _initial_guesses(f_hz, 10.0 ** (mag_db / 20.0)):
        def residual(p):
            return impedance_magnitude_db(f_hz, p[0] ** 2, p[1], p[2]) - mag_db

        sol = least_squares(residual, p0, bounds=([0.0, 1e-6, 0.0], [np.inf, np.inf, np.inf]),
                            x_scale="jac", max_nfev=2000)
        rmse = float(np.sqrt(np.mean(sol.fun**2)))
        if rmse < best_rmse:
            best_p, best_rmse = sol.x, rmse
    return best_p, best_rmse


def fit_impedance(f_hz: np.ndarray, z: np.ndarray, f_lo_hz: float = 0.5,
                  f_hi_range_hz: tuple[float, float] = (5.0, 10.0), step_hz: float = 0.1,
                  min_points: int = 5) -> ImpedanceFit:
    """Fit |K + B s + M s^2| to an impedance magnitude (§4.1.3, App. A.2.3).

    For each upper bound f_hi in ``f_hi_range_hz`` (step ``step_hz``) the model is fitted in dB
    to the bins with f_lo_hz < f <= f_hi; the bound with the smallest RMSE wins.

    Parameters
    ----------
    f_hz : array
        Frequencies, Hz.
    z : array
        Impedance F_l/X_l (complex or magnitude), N/m; NaN/zero bins are skipped.
    f_lo_hz : float
        Lower end of the fit (0.5 Hz in the thesis).
    f_hi_range_hz : (float, float)
        Range of candidate upper bounds (the thesis fits up to 5-10 Hz).
    step_hz : float
        Spacing of candidate upper bounds.
    min_points : int
        Minimum number of valid bins a candidate range must hold.
    """
    f_hz = np.asarray(f_hz, dtype=float)
    mag = np.abs(np.asarray(z))
    if f_hz.shape != mag.shape:
        raise ValueError(f"f_hz and z differ in shape: {f_hz.shape} != {mag.shape}")
    lo, hi = f_hi_range_hz
    if not f_lo_hz < lo <= hi:
        raise ValueError(f"f_hi_range_hz = {f_hi_range_hz!r}: need f_lo_hz = {f_lo_hz} < lo <= hi")
    if step_hz <= 0:
        raise ValueError(f"step_hz = {step_hz!r}: must be > 0")
    valid = np.isfinite(mag) & (mag > 0) & (f_hz > f_lo_hz)
    best: ImpedanceFit | None = None
    n_prev = -1
    for f_hi in np.arange(lo, hi + 0.5 * step_hz, step_hz):
        sel = valid & (f_hz <= f_hi)
        n = int(sel.sum())
        if n < min_points or n == n_prev:
            continue  # too few bins, or the same bins as the previous candidate
        n_prev = n
        p, rmse = _fit_once(f_hz[sel], 20.0 * np.log10(mag[sel]))
        if best is None or rmse < best.rmse_db:
            k, wn, zeta = float(p[0] ** 2), float(p[1]), float(p[2])
            m = k / wn**2
            best = ImpedanceFit(k, 2.0 * zeta * wn * m, m, wn, zeta, float(f_hz[sel][0]),
                                float(f_hi), rmse, n)
    if best is None:
        raise ValueError(f"fewer than {min_points} valid impedance bins between {f_lo_hz} and "
                         f"{hi} Hz: lengthen the record (nperseg) or widen the range")
    return best


@dataclass(frozen=True)
class Bandwidth:
    """Closed-loop bandwidth: where |Y/R| first leaves [-band_db, +band_db]."""

    hz: float
    crossed: bool  # False: never left the band, hz is the highest frequency analysed
    direction: int  # +1 left through +band_db, -1 through -band_db, 0 not crossed


def bandwidth(f_hz: np.ndarray, h: np.ndarray, f_range_hz: tuple[float, float],
              band_db: float = 3.0) -> Bandwidth:
    """First frequency in ``f_range_hz`` where 20 log10|h| leaves [-band_db, band_db] (§4.1.1).

    As ``Get_Bandwidth.m`` (App. A.2.2), but the crossing is interpolated linearly in dB between
    the last bin inside the band and the first bin outside it. If the magnitude never leaves the
    band, the highest frequency analysed is returned with ``crossed = False`` (the thesis then
    reports the maximum frequency reached).
    """
    f_hz = np.asarray(f_hz, dtype=float)
    h = np.asarray(h)
    lo, hi = f_range_hz
    if not 0.0 <= lo < hi:
        raise ValueError(f"f_range_hz = {f_range_hz!r}: need 0 <= lo < hi")
    if band_db <= 0:
        raise ValueError(f"band_db = {band_db!r}: must be > 0")
    sel = (f_hz >= lo) & (f_hz <= hi) & np.isfinite(h) & (np.abs(h) > 0)
    f = f_hz[sel]
    if f.size == 0:
        raise ValueError(f"no finite response bins in f_range_hz = {f_range_hz!r}")
    mag_db = 20.0 * np.log10(np.abs(h[sel]))
    outside = np.flatnonzero(np.abs(mag_db) > band_db)
    if outside.size == 0:
        return Bandwidth(float(f[-1]), False, 0)
    i = int(outside[0])
    direction = 1 if mag_db[i] > 0 else -1
    if i == 0:
        return Bandwidth(float(f[0]), True, direction)
    bound = direction * band_db
    frac = (bound - mag_db[i - 1]) / (mag_db[i] - mag_db[i - 1])
    return Bandwidth(float(f[i - 1] + frac * (f[i] - f[i - 1])), True, direction)
