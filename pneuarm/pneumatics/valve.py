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
def segment_depth(fraction: float) -> float:
    """Inverse of ``segment_fraction``: the depth h in [0, 1] uncovering ``fraction`` of the port.

    With theta the segment's central angle, fraction = (theta - sin theta) / (2 pi) (eq. 11:
    acos(1 - 2h) = theta / 2) and h = sin^2(theta / 4). Kepler's equation theta - sin theta = M
    is solved by Newton's method from theta = (6 M)^(1/3), on M <= pi (the other half by the
    symmetry M(2 pi - theta) = 2 pi - M(theta)); near 0 the series of theta - sin theta and
    2 sin^2(theta / 2) for 1 - cos theta keep full relative precision. Six iterations reach
    the root to round-off from this start (tests/test_pneumatics.py).
    """
    if fraction <= 0.0:
        return 0.0
    if fraction >= 1.0:
        return 1.0
    m = 2.0 * math.pi * fraction
    mirror = m > math.pi
    if mirror:
        m = 2.0 * math.pi - m
    theta = (6.0 * m) ** (1.0 / 3.0)
    for _ in range(6):
        if theta < 1e-2:  # theta - sin theta without cancellation (next term < 1e-20 relative)
            t2 = theta * theta
            g = theta * t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0)))
        else:
            g = theta - math.sin(theta)
        half = math.sin(0.5 * theta)
        step = (g - m) / (2.0 * half * half)  # Newton: d(theta - sin theta) = 1 - cos theta
        theta -= step
        if abs(step) <= 1e-16 * theta:
            break
    if mirror:
        theta = 2.0 * math.pi - theta
    q = math.sin(0.25 * theta)
    return min(max(q * q, 0.0), 1.0)


# segment_fraction's rounding decides a comparison with a target only within this many
# (double) epsilons, scaled by 1 / slope, of the exact crossing; x64 for safety (six more
# evaluations in voltage_for_area; x8 gave the same results on 3.5 million targets)
_DECIDE_EPS = 64.0 * 2.220446049250313e-16


@njit(cache=True)
def voltage_for_area(area: float, u_off: float, u_min: float, u_max: float,
                     a_max: float) -> float:
    """Inverse of ``equivalent_area`` (§3.4.1): the voltage giving A_eq = area.

    Saturates at u_min/u_max outside +-a_max. Bisection on the monotone segment map (60
    halvings: exact to 1e-18 of the opening), robust where the derivative vanishes at u_off.
    The halvings whose comparison the exact inverse (``segment_depth``) decides beyond
    doubt skip evaluating the map: those far from the crossing, some 45 of the 60 at
    mid-range openings. The result is the plain bisection's bit for bit
    (tests/test_pneumatics.py), in about half of its time.
    """
    if area >= a_max:
        return u_max
    if area <= -a_max:
        return u_min
    target = abs(area) / a_max
    h = segment_depth(target)
    # where the map's rounding (~eps relative to its terms, which are ~sqrt(h) and ~sqrt(1 - h)
    # at the ends) may flip a comparison: eps over its slope (4 sin(phi) / pi, phi = acos(1 - 2h))
    band = _DECIDE_EPS * (1.0 + 1.0 / (4.0 * h * (1.0 - h) + 1e-300)) + 1e-300
    below, above = h - band, h + band
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid == lo or mid == hi:  # below the doubles' spacing: the rest would change nothing
            break
        if mid < below or (mid <= above and segment_fraction(mid) < target):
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
