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
def flow_constants(k: float, r_gas: float, r_cr: float) -> tuple[float, float, float]:
    """A gas's constants of eqs. 4-5, computed once per actuator (``ActuatorConst.flow_c1``,
    ``flow_c2``, ``flow_edge``): C1 of eq. 7; the choked value, eq. 4 at r_cr (eq. 4 and eq. 5
    meet at the critical ratio only if r_cr is the gas's own critical ratio; with the rounded
    0.528 of §3.1 the choked value is taken from eq. 4 at r_cr so that the flow stays
    continuous there: the difference to eq. 7's C2 is 0.02 %); and eq. 4 at ``R_LAMINAR``,
    where the secant to r = 1 starts."""
    c1, _ = flow_coefficients(k, r_gas)
    c2 = c1 * r_cr ** (1.0 / k) * math.sqrt(1.0 - r_cr ** ((k - 1.0) / k))
    edge = c1 * R_LAMINAR ** (1.0 / k) * math.sqrt(1.0 - R_LAMINAR ** ((k - 1.0) / k))
    return c1, c2, edge


@njit(cache=True)
def psi(p_up: float, p_down: float, t_up: float, k: float, c1: float, c2: float, edge: float,
        r_cr: float) -> float:
    """Psi(P_d, P_u) of eqs. 4-5, kg/(s m^2), with the gas's ``flow_constants``; zero for
    p_down >= p_up."""
    if p_up <= 0.0 or p_down >= p_up:
        return 0.0
    r = max(p_down / p_up, 0.0)
    if r <= r_cr:
        ratio = c2  # eq. 5: choked
    elif r < R_LAMINAR:
        ratio = c1 * r ** (1.0 / k) * math.sqrt(1.0 - r ** ((k - 1.0) / k))  # eq. 4
    else:
        ratio = edge * (1.0 - r) / (1.0 - R_LAMINAR)
    return ratio * p_up / math.sqrt(t_up)


@njit(cache=True)
def flow_function(p_up: float, p_down: float, t_up: float, k: float, r_gas: float,
                  r_cr: float) -> float:
    """Psi(P_d, P_u) of eqs. 4-5, kg/(s m^2), of a gas (k, R, r_cr); zero for p_down >= p_up."""
    c1, c2, edge = flow_constants(k, r_gas, r_cr)
    return psi(p_up, p_down, t_up, k, c1, c2, edge, r_cr)


@njit(cache=True)
def orifice_flow(area_m2: float, p_port: float, t_port: float, p_chamber: float,
                 t_chamber: float, k: float, c1: float, c2: float, edge: float,
                 r_cr: float) -> float:
    """``orifice_mass_flow`` with the gas's ``flow_constants`` (c1, c2, edge) given: the
    kernel's, whose actuators hold them."""
    if p_port >= p_chamber:
        return area_m2 * psi(p_port, p_chamber, t_port, k, c1, c2, edge, r_cr)
    return -area_m2 * psi(p_chamber, p_port, t_chamber, k, c1, c2, edge, r_cr)


@njit(cache=True)
def orifice_mass_flow(area_m2: float, p_port: float, t_port: float, p_chamber: float,
                      t_chamber: float, k: float, r_gas: float, r_cr: float) -> float:
    """Mass flow into a chamber (kg/s, negative = out) through an orifice of area c_d A.

    eq. 1: mdot = A c_d Psi(P_d, P_u); the direction follows the pressures (eqs. 2-3): the
    port (supply or exhaust side) is upstream when its pressure is higher.
    """
    c1, c2, edge = flow_constants(k, r_gas, r_cr)
    return orifice_flow(area_m2, p_port, t_port, p_chamber, t_chamber, k, c1, c2, edge, r_cr)
