"""Time-domain metrics of the benchmark tests (§4.1.2, §4.1.4, §4.3.2).

Position errors are returned in the units of the inputs; the experiments convert to mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NRMSVE_BOUND = 15.5  # §4.3.2: runs with nRMSvE above this are oscillatory and dropped


def _pair(a: np.ndarray, b: np.ndarray, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"{names[0]} and {names[1]} must be 1-D of equal length, got "
                         f"{a.shape} and {b.shape}")
    if a.size == 0:
        raise ValueError(f"{names[0]} is empty")
    return a, b


def rmse(x: np.ndarray, r: np.ndarray) -> float:
    """Root-mean-square of x - r."""
    x, r = _pair(x, r, ("x", "r"))
    return float(np.sqrt(np.mean((x - r) ** 2)))


def second_half(t: np.ndarray) -> np.ndarray:
    """Boolean mask of the second half of a record in time (§4.1.2: ignore start-up)."""
    t = np.asarray(t, dtype=float)
    return t >= t[0] + 0.5 * (t[-1] - t[0])


def nrmsve(v: np.ndarray, r_dot: np.ndarray, f_norm: float) -> float:
    """Normalised RMS velocity error, §4.1.2 eq. 22: sqrt(mean((v - r_dot)^2)) / F_norm.

    For the 1 Hz sine the thesis takes F_norm = A_ref (eqs. 23-24), so the value has units of
    1/s and does not depend on the length unit. Compare with :data:`NRMSVE_BOUND`.
    """
    if not f_norm > 0:
        raise ValueError(f"f_norm = {f_norm!r}: must be > 0 (the reference amplitude)")
    v, r_dot = _pair(v, r_dot, ("v", "r_dot"))
    return float(np.sqrt(np.mean((v - r_dot) ** 2)) / f_norm)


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
    x, r = _pair(x, r, ("x", "r"))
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
