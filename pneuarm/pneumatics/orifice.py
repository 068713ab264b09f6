"""Compressible flow through an orifice, choked and unchoked (§3.1.1, eqs. 1-7)."""

from __future__ import annotations

import math

from numba import njit

# Above this pressure ratio the flow function is replaced by its secant to zero at r = 1.
# eq. 4 has an infinite slope at r -> 1 (sqrt(1 - r^((k-1)/k))), which makes explicit
# integration chatter at equilibrium; the secant keeps the flow continuous and monotone and
# changes it by at most 1.63 % of the choked flow, only within 0.1 % of pressure equality
# (tests/test_pneumatics.py measures it).
R_LAMINAR = 0.999


@njit(cache=True)
def flow_coefficients(k: float, r_gas: float) -> tuple[float, float]:
    """C1, C2 of eq. 7 for a gas with ratio of specific heats k and gas constant R."""
    c1 = math.sqrt(2.0 * k / (r_gas * (k - 1.0)))
    c2 = math.sqrt(k / r_gas * (2.0 / (k + 1.0)) ** ((k + 1.0) / (k - 1.0)))
    return c1, c2


@njit(cache=True)
def _psi_ratio(r: float, k: float, c1: float, c2: float, r_cr: float) -> float:
    """Flow function per unit P_u/sqrt(T_u) at pressure ratio r = P_d/P_u <= 1 (eqs. 4-5)."""
    if r <= r_cr:
        return c2  # eq. 5: choked
    if r < R_LAMINAR:
        return c1 * r ** (1.0 / k) * math.sqrt(1.0 - r ** ((k - 1.0) / k))  # eq. 4
    edge = c1 * R_LAMINAR ** (1.0 / k) * math.sqrt(1.0 - R_LAMINAR ** ((k - 1.0) / k))
    return edge * (1.0 - r) / (1.0 - R_LAMINAR)


@njit(cache=True)
def flow_function(p_up: float, p_down: float, t_up: float, k: float, r_gas: float,
                  r_cr: float) -> float:
    """Psi(P_d, P_u) of eqs. 4-5, kg/(s m^2); zero for p_down >= p_up."""
    if p_up <= 0.0 or p_down >= p_up:
        return 0.0
    c1, c2 = flow_coefficients(k, r_gas)
    # eq. 4 and eq. 5 meet at the critical ratio only if r_cr is the gas's own critical ratio;
    # with the rounded 0.528 of §3.1 the choked value is taken from eq. 4 at r_cr so that the
    # flow stays continuous there (the difference to eq. 7's C2 is 0.02 %).
    c2 = c1 * r_cr ** (1.0 / k) * math.sqrt(1.0 - r_cr ** ((k - 1.0) / k))
    r = max(p_down / p_up, 0.0)
    return _psi_ratio(r, k, c1, c2, r_cr) * p_up / math.sqrt(t_up)


@njit(cache=True)
def orifice_mass_flow(area_m2: float, p_port: float, t_port: float, p_chamber: float,
                      t_chamber: float, k: float, r_gas: float, r_cr: float) -> float:
    """Mass flow into a chamber (kg/s, negative = out) through an orifice of area c_d A.

    eq. 1: mdot = A c_d Psi(P_d, P_u); the direction follows the pressures (eqs. 2-3): the
    port (supply or exhaust side) is upstream when its pressure is higher.
    """
    if p_port >= p_chamber:
        return area_m2 * flow_function(p_port, p_chamber, t_port, k, r_gas, r_cr)
    return -area_m2 * flow_function(p_chamber, p_port, t_chamber, k, r_gas, r_cr)
