"""Physics of the valve, orifice, chambers and cylinder (§3.1-3.4), each against a law."""

import math

import numpy as np
import pytest
from numba import njit

from pneuarm.params import ActuatorParams, GasParams, ValveParams
from pneuarm.pneumatics.cylinder import (
    STATE_M_A,
    STATE_M_B,
    STATE_MDOT_A,
    STATE_MDOT_B,
    STATE_P_A,
    STATE_P_B,
    actuator_const,
    actuator_substep,
    chamber_volumes,
    equilibrium_state,
    friction_force,
    friction_slope,
    pneumatic_force,
    pneumatic_stiffness,
)
from pneuarm.pneumatics.massflow_fit import exact_chamber_flow, fit_mass_flow
from pneuarm.pneumatics.orifice import (
    R_LAMINAR,
    flow_coefficients,
    flow_function,
    orifice_flow,
    orifice_mass_flow,
)
from pneuarm.pneumatics.valve import (
    equivalent_area,
    port_pressures,
    segment_depth,
    segment_fraction,
    voltage_for_area,
)

GAS = GasParams()
K, R, RCR = GAS.k, GAS.r_j_per_kg_k, GAS.critical_ratio
T = 293.15


def psi(p_up, p_down):
    return flow_function(p_up, p_down, T, K, R, RCR)


def test_choked_flow_independent_of_downstream_pressure():
    p_up = 6e5
    values = [psi(p_up, r * p_up) for r in np.linspace(0.05, RCR, 12)]
    assert np.ptp(values) == pytest.approx(0.0, abs=1e-12 * values[0])
    # eq. 5 with eq. 7's C2 agrees with the continuous choked value within 0.1 %
    _, c2 = flow_coefficients(K, R)
    assert values[0] == pytest.approx(c2 * p_up / math.sqrt(T), rel=1e-3)


def test_flow_continuous_at_critical_ratio_and_monotone():
    p_up = 6e5
    eps = 1e-9
    below, above = psi(p_up, (RCR - eps) * p_up), psi(p_up, (RCR + eps) * p_up)
    assert above == pytest.approx(below, rel=1e-6)
    r = np.linspace(0.0, 1.0, 2001)
    flows = np.array([psi(p_up, x * p_up) for x in r])
    # more back-pressure never more flow (up to 1e-7 relative between 0.528 and the exact
    # critical ratio 0.5283 of k = 1.4, where eq. 4 peaks)
    assert np.all(np.diff(flows) <= 1e-7 * flows[0])
    assert flows[-1] == 0.0  # zero flow at equal pressures


def test_laminar_secant_changes_flow_by_less_than_1p7_percent():
    p_up = 6e5
    c1, _ = flow_coefficients(K, R)
    choked = psi(p_up, 0.1 * p_up)
    for r in np.linspace(R_LAMINAR, 1.0, 50):
        exact = c1 * r ** (1 / K) * math.sqrt(max(1 - r ** ((K - 1) / K), 0.0)) * p_up / math.sqrt(T)
        assert abs(psi(p_up, r * p_up) - exact) < 0.017 * choked  # measured max 1.63 %


def test_mass_flow_sign_per_direction():
    a = 1e-6
    assert orifice_mass_flow(a, 6e5, T, 3e5, T, K, R, RCR) > 0  # charging from supply
    assert orifice_mass_flow(a, 1e5, T, 3e5, T, K, R, RCR) < 0  # venting to exhaust
    assert orifice_mass_flow(a, 3e5, T, 3e5, T, K, R, RCR) == 0.0
    # flow is proportional to area (eq. 1)
    assert orifice_mass_flow(2 * a, 6e5, T, 3e5, T, K, R, RCR) == pytest.approx(
        2 * orifice_mass_flow(a, 6e5, T, 3e5, T, K, R, RCR))


C = actuator_const(ActuatorParams())
C_OVER = actuator_const(ActuatorParams(valve=ValveParams(model="overlapped")))
C_ISO = actuator_const(ActuatorParams(gas=GasParams(thermo="isothermal"), valve=ValveParams(model="overlapped")))
DT = 2e-4


@njit
def _plain_bisection_voltage(area, u_off, u_min, u_max, a_max):
    """voltage_for_area as it was: 60 halvings, each evaluating the segment map."""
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
    return u_off + s * (u_max - u_off) if area >= 0.0 else u_off - s * (u_off - u_min)


@njit
def _both_inverses(areas, a_max, out):
    for i in range(areas.shape[0]):
        out[i, 0] = _plain_bisection_voltage(areas[i], 5.25, 0.0, 10.0, a_max)
        out[i, 1] = voltage_for_area(areas[i], 5.25, 0.0, 10.0, a_max)


def test_area_inverse_skips_only_the_halvings_it_may():
    """voltage_for_area skips evaluating the segment map where the exact inverse decides the
    halving: its voltages equal the plain bisection's bit for bit, on openings from 1e-20 of
    the port to full (log-uniform, uniform, within 1e-17 of full, subnormal), both signs."""
    rng = np.random.default_rng(7)
    fraction = np.concatenate([10 ** rng.uniform(-20, 0, 100_000), rng.uniform(0, 1, 100_000),
                               1 - 10 ** rng.uniform(-17, -1, 20_000), np.arange(1, 100) * 5e-324,
                               [0.0, 0.5, 1.0]])
    a_max = C.a_max
    areas = fraction * a_max * np.where(rng.random(fraction.size) < 0.5, -1.0, 1.0)
    out = np.empty((areas.size, 2))
    _both_inverses(areas, a_max, out)
    assert np.array_equal(out[:, 0], out[:, 1])


def test_segment_depth_inverts_the_segment_map():
    """segment_depth is the exact inverse of eq. 11's segment map: the half port at half depth,
    and the map of the inverse back to the fraction to round-off where the map is
    well-conditioned (away from the port's edges, where the map itself cancels)."""
    assert segment_depth(0.5) == pytest.approx(0.5, abs=2e-16)
    assert segment_depth(0.0) == 0.0 and segment_depth(1.0) == 1.0
    for f in np.concatenate([10 ** np.linspace(-3, -0.01, 300), 1 - 10 ** np.linspace(-6, -0.5, 100)]):
        assert segment_fraction(segment_depth(f)) == pytest.approx(f, rel=1e-12)
    for h in (1e-6, 1e-9, 1e-12):  # small depths: the map ~ 16 h^1.5 / (3 pi) (leading term)
        assert segment_depth(16.0 / (3.0 * math.pi) * h ** 1.5) == pytest.approx(h, rel=2e-6)


def test_area_inverse_round_trips_and_saturates():
    lo, hi = C.u_min, C.u_max
    for u in np.linspace(lo, hi, 401):
        a = equivalent_area(u, C.u_off, lo, hi, C.a_max)
        assert abs(a) <= C.a_max
        u_back = voltage_for_area(a, C.u_off, lo, hi, C.a_max)
        # round trip exact in area (the map is flat at the offset, so compare areas)
        assert equivalent_area(u_back, C.u_off, lo, hi, C.a_max) == pytest.approx(a, abs=1e-15)
        if abs(u - C.u_off) > 0.05:
            assert u_back == pytest.approx(u, abs=1e-9)
    assert voltage_for_area(2 * C.a_max, C.u_off, lo, hi, C.a_max) == hi
    assert voltage_for_area(-2 * C.a_max, C.u_off, lo, hi, C.a_max) == lo
    areas = [equivalent_area(u, C.u_off, lo, hi, C.a_max) for u in np.linspace(lo, hi, 200)]
    assert np.all(np.diff(areas) >= 0)  # monotone
    assert equivalent_area(hi, C.u_off, lo, hi, C.a_max) == pytest.approx(1.05e-5)


def test_underlapped_port_pressures_follow_eq10():
    p_a, p_b = port_pressures(C.u_off, C.u_off, C.half_width, C.p_s, C.p_e, True)
    assert p_a == pytest.approx(0.5 * (C.p_s + C.p_e)) and p_b == pytest.approx(p_a)
    p_a, p_b = port_pressures(C.u_off + C.half_width, C.u_off, C.half_width, C.p_s, C.p_e, True)
    assert p_a == pytest.approx(C.p_s, rel=5e-3) and p_b == pytest.approx(C.p_e, rel=2e-2)
    # overlapped: an ideal switch
    assert port_pressures(C.u_off + 0.01, C.u_off, C.half_width, C.p_s, C.p_e, False) == (C.p_s, C.p_e)
    assert port_pressures(C.u_off - 0.01, C.u_off, C.half_width, C.p_s, C.p_e, False) == (C.p_e, C.p_s)


def test_chamber_mass_conservation_with_moving_piston():
    s = equilibrium_state(C, 0.02)
    m0 = s[[STATE_M_A, STATE_M_B]].copy()
    integrated = np.zeros(2)
    x, rng = 0.02, np.random.default_rng(1)
    for i in range(5000):
        u = 5.25 + 2.0 * math.sin(2 * math.pi * 3 * i * DT) + 0.3 * rng.standard_normal()
        v = 0.05 * math.cos(2 * math.pi * 2 * i * DT)
        actuator_substep(s, x, u, C, DT)
        integrated += DT * s[[STATE_MDOT_A, STATE_MDOT_B]]
        x += v * DT
    assert s[[STATE_M_A, STATE_M_B]] - m0 == pytest.approx(integrated, rel=1e-10, abs=1e-15)
    assert np.all(s[[STATE_P_A, STATE_P_B]] > 0)


def test_closed_adiabatic_chamber_follows_pv_k():
    s = equilibrium_state(C_OVER, 0.01)
    x = 0.01
    pv0 = [s[STATE_P_A] * chamber_volumes(x, C_OVER)[0] ** K, s[STATE_P_B] * chamber_volumes(x, C_OVER)[1] ** K]
    v = 0.1
    for _ in range(1000):  # compress b, expand a over 20 mm
        x += v * DT
        actuator_substep(s, x, C_OVER.u_off, C_OVER, DT)
    va, vb = chamber_volumes(x, C_OVER)
    assert s[STATE_P_A] * va**K == pytest.approx(pv0[0], rel=1e-12)
    assert s[STATE_P_B] * vb**K == pytest.approx(pv0[1], rel=1e-12)
    assert s[STATE_P_B] > 1.5 * 0.5 * (C.p_s + C.p_e)  # really compressed


def test_closed_valve_held_piston_keeps_pressures():
    s = equilibrium_state(C_OVER, 0.03, p_b_pa=4e5)
    p0 = s[[STATE_P_A, STATE_P_B]].copy()
    for _ in range(5000):
        actuator_substep(s, 0.03, C_OVER.u_off, C_OVER, DT)
    assert s[[STATE_P_A, STATE_P_B]] == pytest.approx(p0, rel=1e-12)


@pytest.mark.parametrize("x", [0.005, 0.0254, 0.045])
def test_pneumatic_stiffness_matches_finite_difference(x):
    """eq. 30 (isothermal, fixed masses) and the adiabatic k-times variant, against -dF/dx."""
    s = equilibrium_state(C_ISO, x, p_b_pa=3.5e5)
    m_a, m_b = s[STATE_M_A], s[STATE_M_B]

    def force_iso(xx):
        va, vb = chamber_volumes(xx, C_ISO)
        return pneumatic_force(m_a * R * T / va, m_b * R * T / vb, C_ISO)

    def force_adiabatic(xx):
        va0, vb0 = chamber_volumes(x, C_ISO)
        va, vb = chamber_volumes(xx, C_ISO)
        return pneumatic_force(s[STATE_P_A] * (va0 / va) ** K, s[STATE_P_B] * (vb0 / vb) ** K, C_ISO)

    h = 1e-7
    fd_iso = -(force_iso(x + h) - force_iso(x - h)) / (2 * h)
    fd_ad = -(force_adiabatic(x + h) - force_adiabatic(x - h)) / (2 * h)
    k_iso = pneumatic_stiffness(x, s[STATE_P_A], s[STATE_P_B], C_ISO, False)
    k_ad = pneumatic_stiffness(x, s[STATE_P_A], s[STATE_P_B], C_ISO, True)
    assert k_iso == pytest.approx(fd_iso, rel=1e-5)
    assert k_ad == pytest.approx(fd_ad, rel=1e-5)
    assert k_ad == pytest.approx(K * k_iso)


def test_friction_model_eq12_and_slope():
    from pneuarm.params import FrictionParams

    old = actuator_const(ActuatorParams(friction=FrictionParams.older_fit()))
    # static peak then Coulomb + viscous at speed
    assert friction_force(0.5, old) == pytest.approx(13.3 * math.tanh(1580 * 0.5) + 4.4 * 0.5, rel=1e-6)
    assert friction_force(-0.01, C) == pytest.approx(-friction_force(0.01, C))
    for cc in (C, old):
        for v in (-0.3, -0.02, 1e-4, 0.003, 0.08, 0.4):
            h = 1e-7
            fd = (friction_force(v + h, cc) - friction_force(v - h, cc)) / (2 * h)
            assert friction_slope(v, cc) == pytest.approx(fd, rel=1e-4, abs=1e-3)


def test_polynomial_mass_flow_fit_error():
    """eq. 19 over the whole (A, P) grid, and tighter in the operating region; reported."""
    fit = fit_mass_flow(C)
    assert fit.rms_error < 0.02 * fit.max_flow  # measured 1.5 %
    assert fit.max_error < 0.12 * fit.max_flow  # measured 10.3 % (at the A = 0 kink)
    area = np.linspace(0.2, 0.8, 7) * C.a_max
    p = np.linspace(2.5e5, 5e5, 7)
    aa, pp = np.meshgrid(area, p)
    rel = np.abs(fit(aa, pp) - exact_chamber_flow(aa, pp, C)) / fit.max_flow
    assert rel.max() < 0.04
    # linearisation (eq. 20) is tangent: matches the polynomial to first order
    k1, k2, m0 = fit.linearise(4e-6, 3.5e5)
    da, dp = 1e-8, 100.0
    lin = k1 * (4e-6 + da) + k2 * (3.5e5 + dp) + m0
    assert lin == pytest.approx(float(fit(4e-6 + da, 3.5e5 + dp)), rel=1e-5)


def test_nearly_empty_chamber_and_end_stop_stay_physical():
    s = equilibrium_state(C, 0.0)
    for _ in range(20000):  # vent the cap chamber, piston pushed 10 um into the end stop
        actuator_substep(s, -1e-5, C.u_min, C, DT)
    assert np.all(np.isfinite(s))
    assert s[STATE_P_A] >= C.p_e * 0.99 and s[STATE_M_A] > 0
    assert s[STATE_P_B] <= C.p_s * 1.01


def test_the_kernels_flow_with_the_actuators_gas_constants_is_the_flow_function_bit_for_bit():
    """The substep's orifice flow (``orifice_flow`` on the constants ``actuator_const`` stored
    once) equals ``orifice_mass_flow`` from the gas's k, R and r_cr, to the last bit, in every
    regime: choked, eq. 4, the secant within 0.1 % of equal pressures, none, and out of the
    chamber."""
    c = actuator_const(ActuatorParams())
    a = 2e-6
    for p_port, p_ch in ((6e5, 1.5e5), (6e5, 4.5e5), (6e5, 5.9995e5), (6e5, 6e5), (1e5, 3e5),
                         (1e5, 1.0004e5), (3e5, 1e5)):
        want = orifice_mass_flow(a, p_port, c.t_supply, p_ch, 310.0, c.k, c.r_gas, c.r_cr)
        got = orifice_flow(a, p_port, c.t_supply, p_ch, 310.0, c.k, c.flow_c1, c.flow_c2, c.flow_edge, c.r_cr)
        assert got == want, (p_port, p_ch, got, want)
