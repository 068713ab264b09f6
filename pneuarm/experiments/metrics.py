"""Time-domain metrics of the benchmark tests (§4.1.2, §4.1.4, §4.3.2); RMSE, nRMSvE and the
second half of a record are in :mod:`pneuarm.tracking`.

Position errors are returned in the units of the inputs; the experiments convert to mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pneuarm.tracking import paired

NRMSVE_BOUND = 15.5  # §4.3.2: runs with nRMSvE above this are oscillatory and dropped


@dataclass(frozen=True)
class ReleaseResponse:
    """Return to the set point after a disturbance is released (§4.1.4, Fig. 37)."""

    overshoot: float  # min of the error signed so the perturbation is positive (< 0: overshoot)
    settling_time_s: float  # time after release until x stays within the band of its final value
    settled: bool  # False: x never stayed inside the band (settling_time_s = window length)
    steady_state_error: float  # RMS of x - r over the final window
    rmse: float  # RMS of x - r over the whole post-release window


def release_response(t: np.ndarray, x: np.ndarray, r: np.ndarray, t_release_s: float,
                     direction: float, final_window_s: float = 0.5,
                     band_fraction: float = 0.05, band_min: float = 0.0) -> ReleaseResponse:
    """Overshoot, settling time, steady-state and RMS error after a release (§4.1.4).

    Parameters
    ----------
    t, x, r : array
        Time (s), position and set point.
    t_release_s : float
        Time of release; only samples with t >= t_release_s are used.
    direction : float
        Sign of the perturbation (+1 if the disturbance pushed x above r). The error is signed
        by it, so the overshoot follows Fig. 37: negative = the response crossed the set point
        (under-damped), positive = it stayed on the perturbed side (over-damped).
    final_window_s : float
        Length of the final window that defines the final value and steady-state error.
    band_fraction, band_min : float
        Settling band: max(band_fraction * |x(release) - x_final|, band_min) about x_final.
    """
    t = np.asarray(t, dtype=float)
    x, r = paired(x, r, ("x", "r"))
    if t.shape != x.shape:
        raise ValueError(f"t and x differ in shape: {t.shape} != {x.shape}")
    if direction == 0 or not np.isfinite(direction):
        raise ValueError(f"direction = {direction!r}: must be +1 or -1")
    post = t >= t_release_s
    if post.sum() < 2:
        raise ValueError(f"t_release_s = {t_release_s}: fewer than 2 samples after release")
    tp, xp, rp = t[post], x[post], r[post]
    if not 0 < final_window_s < tp[-1] - tp[0]:
        raise ValueError(f"final_window_s = {final_window_s!r}: must be shorter than the "
                         f"post-release record ({tp[-1] - tp[0]:.3f} s)")
    e = xp - rp
    final = tp >= tp[-1] - final_window_s
    x_final = float(np.mean(xp[final]))
    band = max(band_fraction * abs(xp[0] - x_final), band_min)
    outside = np.flatnonzero(np.abs(xp - x_final) > band)
    if outside.size == 0:
        settling, settled = 0.0, True
    elif outside[-1] == xp.size - 1:
        settling, settled = float(tp[-1] - tp[0]), False
    else:
        settling, settled = float(tp[outside[-1] + 1] - tp[0]), True
    return ReleaseResponse(
        overshoot=float(np.min(np.sign(direction) * e)),
        settling_time_s=settling,
        settled=settled,
        steady_state_error=float(np.sqrt(np.mean(e[final] ** 2))),
        rmse=float(np.sqrt(np.mean(e**2))),
    )


def pressure_stiffness(x_m: np.ndarray, p_a_pa: np.ndarray, p_b_pa: np.ndarray, const) -> np.ndarray:
    """Pneumatic stiffness from pressures and position, N/m (§4.1.5, eq. 30), per sample.

    K = P_a A_a / l_a + P_b A_b / l_b with the chamber lengths l = V / A (dead volume
    included): eq. 30's L/2 +- x for a cylinder without dead volume. The isothermal form
    (eq. 28); an adiabatic chamber is k times stiffer (``cylinder.pneumatic_stiffness``).
    """
    x = np.asarray(x_m, float)
    v_a = const.v_dead_a + const.area_a * x
    v_b = const.v_dead_b + const.area_b * (const.stroke - x)
    return np.asarray(p_a_pa) * const.area_a**2 / v_a + np.asarray(p_b_pa) * const.area_b**2 / v_b
