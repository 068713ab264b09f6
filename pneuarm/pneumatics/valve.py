"""Proportional 5/3 valve: spool dynamics, equivalent orifice area and port pressures (§3.2.1).

Voltage u (0-10 V, centre u_off = 5.25 V) moves the spool; the spool opening maps to the signed
equivalent orifice area A_eq = c_d A(u) through the circle-segment geometry of eq. 11
(positive: supply -> cap chamber a and rod chamber b -> exhaust). The underlapped valve's
ports see pressures that vary continuously with voltage (eq. 10, the thesis's method 4).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def segment_fraction(h: float) -> float:
    """Open fraction of a circular port uncovered to depth h in [0, 1] of its diameter (eq. 11).

    A_geom = R^2 acos((R - h)/R) - (R - h) sqrt(2 R h - h^2), normalised by the full circle
    pi R^2, with the depth written as a fraction of the diameter 2R.
    """
    if h <= 0.0:
        return 0.0
    if h >= 1.0:
        return 1.0
    hh = 2.0 * h  # depth in units of R
    return (math.acos(1.0 - hh) - (1.0 - hh) * math.sqrt(2.0 * hh - hh * hh)) / math.pi


@njit(cache=True)
def spool_opening(u: float, u_off: float, u_min: float, u_max: float) -> float:
    """Signed spool opening in [-1, 1]: 0 at the offset voltage, +-1 at the range ends."""
    if u >= u_off:
        return min((u - u_off) / (u_max - u_off), 1.0)
    return max((u - u_off) / (u_off - u_min), -1.0)


@njit(cache=True)
def equivalent_area(u: float, u_off: float, u_min: float, u_max: float, a_max: float) -> float:
    """Signed equivalent orifice area A_eq(u) = c_d A(u), m^2 (eq. 11, limited to +-a_max)."""
    s = spool_opening(u, u_off, u_min, u_max)
    f = segment_fraction(abs(s))
    return a_max * f if s >= 0.0 else -a_max * f


@njit(cache=True)
def voltage_for_area(area: float, u_off: float, u_min: float, u_max: float,
                     a_max: float) -> float:
    """Inverse of ``equivalent_area`` (§3.4.1): the voltage giving A_eq = area.

    Saturates at u_min/u_max outside +-a_max. Bisection on the monotone segment map (60
    halvings: exact to 1e-18 of the opening), robust where the derivative vanishes at u_off.
    """
    if area >= a_max:
        return u_max
    if area <= -a_max:
        return u_min
    target = abs(area) / a_max
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if segment_fraction(mid) < target:
            lo = mid
        else:
            hi = mid
    s = 0.5 * (lo + hi)
    if area >= 0.0:
        return u_off + s * (u_max - u_off)
    return u_off - s * (u_off - u_min)


@njit(cache=True)
def port_pressures(u: float, u_off: float, half_width: float, p_s: float, p_e: float,
                   underlapped: bool) -> tuple[float, float]:
    """Pressures (P_in,a, P_in,b) that the valve presents to chambers a and b.

    Underlapped: eq. 10, P_input = y_off + C_scale tanh(K_press (u - x_off)) with
    C_LP, C_HP = u_off -+ half_width, so y_off = (P_S + P_E)/2, x_off = u_off,
    C_scale = (P_S - P_E)/2, K_press = 2 pi / |C_LP - C_HP|; chamber b sees the mirror image.
    Overlapped: each chamber sees supply or exhaust, switched at u_off (§3.2.1).
    """
    if underlapped:
        y_off = 0.5 * (p_s + p_e)
        c_scale = 0.5 * (p_s - p_e)
        t = math.tanh(2.0 * math.pi / (2.0 * half_width) * (u - u_off))
        return y_off + c_scale * t, y_off - c_scale * t
    if u >= u_off:
        return p_s, p_e
    return p_e, p_s


@njit(cache=True)
def spool_step(u_spool: float, u_cmd: float, cutoff_hz: float, dt: float) -> float:
    """Exact zero-order-hold step of the first-order spool low-pass (§3.3.2, 45 Hz)."""
    alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
    return u_spool + alpha * (u_cmd - u_spool)
