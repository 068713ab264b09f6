"""Chambers, force balance, friction and stiffness of the cylinder; the 5 kHz actuator substep.

Coordinates: x is the piston position from the cap end (0 = retracted) to the stroke;
chamber a (cap) has volume V_a = V_dead,a + A_a x, chamber b (rod) V_b = V_dead,b + A_b (L - x).
A positive pneumatic force extends the piston.

The substep state of one actuator is a float64 array (see ``STATE_*`` indices): the spool
position (in volts), the two chamber air masses and pressures, the last step's mass flows
and force for logging, and the piston position the chamber state belongs to; then the state of
realism options (valve hysteresis, supply droop, and from ``STATE_TUBE`` on the last
``TUBE_SLOTS`` spool positions that the tubing's transport delay holds back).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from pneuarm import invariants as inv
from pneuarm.params import ActuatorParams
from pneuarm.pneumatics.orifice import flow_constants, orifice_flow, psi
from pneuarm.pneumatics.valve import equivalent_area, port_pressures, spool_step

STATE_SPOOL, STATE_M_A, STATE_M_B, STATE_P_A, STATE_P_B, STATE_MDOT_A, STATE_MDOT_B, \
    STATE_F, STATE_X, STATE_U_HYST, STATE_P_S, STATE_MDOT_S = range(12)
STATE_TUBE = 12  # first of the transport delay's ring of spool positions (newest first)
TUBE_SLOTS = 32  # the longest transport delay in substeps (6.4 ms at 5 kHz: 2.2 m of tubing)
STATE_SIZE = STATE_TUBE + TUBE_SLOTS  # from STATE_U_HYST on: realism options
P_FLOOR_PA = 100.0  # numerical floor; a chamber never reaches vacuum through an orifice flow
ISOTHERMAL_T_REL_TOL = 1e-6
"""Isothermal chambers: the gas is at the wall temperature t_supply_k by definition (eq. 28's
assumption), and the state's P V / (m R) differs from it by round-off only (the volume step
multiplies P by V_old/V_new, the flow step sets P = m R T_s / V: ~1e-16 relative per substep).
A relative band of 1e-6 (0.3 mK) is far below any temperature difference that matters
physically and 1e10 times that round-off: outside it, P, m and V no longer agree."""


class ActuatorConst(NamedTuple):
    """Flat, numba-friendly constants of one actuator (built from ``ActuatorParams``)."""

    k: float
    r_gas: float
    r_cr: float
    t_supply: float
    p_atm: float
    isothermal: bool
    u_off: float
    u_min: float
    u_max: float
    spool_hz: float
    a_max: float
    a_leak: float
    half_width: float
    underlapped: bool
    area_a: float
    area_b: float
    stroke: float
    v_dead_a: float
    v_dead_b: float
    p_s: float
    p_e: float
    f_s: float
    f_c: float
    c_v: float
    fric_i: float
    v_s: float
    k_tanh: float
    x_lo: float  # invariant bounds (``check_actuator``)
    x_hi: float
    p_max: float
    t_min: float
    t_max: float
    # realism options (pneuarm.params "realism"); all 0 and a_flow == a_max in the ideal plant
    a_flow: float  # the valve's real max area (a_max stays the controllers' design value)
    dead_band: float
    hysteresis: float
    spool_rate: float
    droop: float
    heat_tau: float
    fric_kp: float
    fric_kx: float
    tube_delay_s: float  # valve -> chamber transport delay of the tubing (0 = none)
    # the gas's constants of the flow function (``orifice.flow_constants``: per substep they
    # cost two pow() calls per orifice)
    flow_c1: float
    flow_c2: float
    flow_edge: float


def actuator_const(p: ActuatorParams) -> ActuatorConst:
    """Flatten a validated parameter set for the numba kernels.

    Also the physically reachable bounds that ``check_actuator`` enforces. The piston may pass
    a stop by at most half that chamber's dead length (a stop that lets it go further has
    failed). No gas enters above supply pressure or below supply entropy, and a closed chamber
    compressed from its largest to its smallest volume V_max/V_min reaches at most
    p_s (V_max/V_min)^k and k T_s (V_max/V_min)^(k-1) (k T_s: charging an empty chamber);
    the coldest gas is supply air expanded isentropically to the pressure floor. Isothermal
    chambers hold the wall temperature: t_supply_k within ``ISOTHERMAL_T_REL_TOL``.
    """
    g, v, c, f = p.gas, p.valve, p.cylinder, p.friction
    a_a = c.area_cap_m2
    x_lo = -0.5 * c.dead_volume_cap_m3 / a_a  # the cylinder's own dead lengths (not the tubing's)
    x_hi = c.stroke_m + 0.5 * c.dead_volume_rod_m3 / c.area_rod_m2
    v_tube = c.tube_volume_m3  # realism: the tubing adds to both chambers (0 in the ideal plant)
    v_dead_a, v_dead_b = c.dead_volume_cap_m3 + v_tube, c.dead_volume_rod_m3 + v_tube
    ratio = max((v_dead_a + a_a * x_hi) / (v_dead_a + a_a * x_lo),
                (v_dead_b + c.area_rod_m2 * (c.stroke_m - x_lo))
                / (v_dead_b + c.area_rod_m2 * (c.stroke_m - x_hi)))
    p_top = max(c.p_supply_pa, g.p_atm_pa)
    isothermal = g.thermo == "isothermal"
    k = 1.0 if isothermal else g.k
    if isothermal:  # T = T_wall by definition: a band of round-off about it, not an equal bound
        t_min = g.t_supply_k * (1.0 - ISOTHERMAL_T_REL_TOL)
        t_max = g.t_supply_k * (1.0 + ISOTHERMAL_T_REL_TOL)
    else:
        t_min = g.t_supply_k * (P_FLOOR_PA / p_top) ** ((g.k - 1.0) / g.k)
        t_max = g.t_supply_k * g.k * ratio ** (g.k - 1.0)
    flow_c1, flow_c2, flow_edge = flow_constants(g.k, g.r_j_per_kg_k, g.critical_ratio)
    return ActuatorConst(
        k=g.k, r_gas=g.r_j_per_kg_k, r_cr=g.critical_ratio, t_supply=g.t_supply_k,
        p_atm=g.p_atm_pa, isothermal=isothermal,
        u_off=v.u_offset_v, u_min=v.u_min_v, u_max=v.u_max_v, spool_hz=v.spool_cutoff_hz,
        a_max=v.area_max_m2, a_leak=v.leak_area_m2, half_width=v.underlap_half_width_v,
        underlapped=v.model == "underlapped",
        area_a=c.area_cap_m2, area_b=c.area_rod_m2, stroke=c.stroke_m,
        v_dead_a=v_dead_a, v_dead_b=v_dead_b,
        p_s=c.p_supply_pa, p_e=c.p_exhaust_pa,
        f_s=f.f_static_n, f_c=f.f_coulomb_n, c_v=f.c_viscous_kg_per_s, fric_i=f.exponent,
        v_s=f.v_stribeck_m_per_s, k_tanh=f.k_tanh_s_per_m,
        x_lo=x_lo, x_hi=x_hi, p_max=p_top * ratio**k, t_min=t_min, t_max=t_max,
        a_flow=v.plant_area_max_m2 or v.area_max_m2, dead_band=v.dead_band_v,
        hysteresis=v.hysteresis_v, spool_rate=v.spool_rate_v_per_s,
        droop=c.supply_droop_pa_s_per_kg, heat_tau=g.heat_time_constant_s,
        fric_kp=f.pressure_gain, fric_kx=f.stroke_gain,
        tube_delay_s=c.tube_length_m / math.sqrt(g.k * g.r_j_per_kg_k * g.t_supply_k),
        flow_c1=flow_c1, flow_c2=flow_c2, flow_edge=flow_edge,
    )


def transport_delay_substeps(c: ActuatorConst, dt_s: float, where: str = "cylinder.tube_length_m") -> int:
    """The tubing's transport delay in physics substeps of ``dt_s`` (rounded to the nearest);
    a ``ValueError`` naming ``where`` if the state's ring (``TUBE_SLOTS``) cannot hold it."""
    n = int(c.tube_delay_s / dt_s + 0.5)
    if n > TUBE_SLOTS:
        raise ValueError(f"{where}: a transport delay of {1e3 * c.tube_delay_s:.3g} ms is {n} substeps of "
                         f"{dt_s:g} s, more than the {TUBE_SLOTS} the actuator state holds")
    return n


@njit(cache=True)
def chamber_volumes(x: float, c: ActuatorConst) -> tuple[float, float]:
    """(V_a, V_b), m^3, including dead volumes (§3.1.1: x_abs includes the dead space)."""
    return c.v_dead_a + c.area_a * x, c.v_dead_b + c.area_b * (c.stroke - x)


@njit(cache=True)
def pneumatic_force(p_a: float, p_b: float, c: ActuatorConst) -> float:
    """Net pressure force, N (eq. 9 without friction).

    F = P_cap A_cap - P_rod A_rod - P_atm (A_cap - A_rod): the atmosphere acts on the rod's
    cross-section (the "A_piston" of eq. 9 read as the area not balanced by the rod side).
    """
    return p_a * c.area_a - p_b * c.area_b - c.p_atm * (c.area_a - c.area_b)


@njit(cache=True)
def friction_force(v: float, c: ActuatorConst) -> float:
    """Stribeck-tanh friction opposing the velocity, N (eq. 12); the piston feels -F."""
    return stribeck_tanh(v, c.f_c, c.f_s, c.v_s, c.fric_i, c.k_tanh, c.c_v)


@njit(cache=True)
def stribeck_tanh(v: float, f_c: float, f_s: float, v_s: float, fric_i: float, k_tanh: float,
                  c_v: float) -> float:
    """Eq. 12 on its coefficients (:func:`friction_force`, for callers without the constants)."""
    stribeck = f_c + (f_s - f_c) * math.exp(-((abs(v) / v_s) ** fric_i))
    return stribeck * math.tanh(k_tanh * v) + c_v * v


@njit(cache=True)
def friction_slope(v: float, c: ActuatorConst) -> float:
    """dF_friction/dv of eq. 12, N s/m (for the linearly implicit friction update)."""
    av = abs(v)
    e = math.exp(-((av / c.v_s) ** c.fric_i))
    stribeck = c.f_c + (c.f_s - c.f_c) * e
    th = math.tanh(c.k_tanh * v)
    d_stribeck = 0.0
    if av > 0.0:
        d_stribeck = -(c.f_s - c.f_c) * e * c.fric_i * (av / c.v_s) ** (c.fric_i - 1.0) / c.v_s
        d_stribeck *= 1.0 if v > 0.0 else -1.0
    return stribeck * c.k_tanh * (1.0 - th * th) + d_stribeck * th + c.c_v


@njit(cache=True)
def friction_scale(s: np.ndarray, x: float, c: ActuatorConst) -> float:
    """Factor on the seal friction of eq. 12 for the realism options ``fric_kp`` (mean chamber
    pressure against the centred valve's mid pressure) and ``fric_kx`` (along the stroke);
    1 when both are 0, never negative."""
    scale = 1.0
    if c.fric_kp != 0.0:
        p_mid = 0.5 * (c.p_s + c.p_e)
        scale += c.fric_kp * (0.5 * (s[STATE_P_A] + s[STATE_P_B]) - p_mid) / p_mid
    if c.fric_kx != 0.0:
        scale += c.fric_kx * (2.0 * x / c.stroke - 1.0)
    return max(scale, 0.0)


@njit(cache=True)
def pneumatic_stiffness(x: float, p_a: float, p_b: float, c: ActuatorConst,
                        adiabatic: bool) -> float:
    """Pneumatic stiffness -dF/dx at fixed chamber masses, N/m (§4.1.5, eqs. 29-30).

    eq. 30 with the chamber lengths L/2 +- x written as V/A (dead volume included):
    K = P_a A_a^2 / V_a + P_b A_b^2 / V_b (isothermal, eq. 28). At fixed mass and entropy
    (adiabatic compression) the pressures follow P V^k and the stiffness is k times larger.
    """
    v_a, v_b = chamber_volumes(x, c)
    k_iso = p_a * c.area_a**2 / v_a + p_b * c.area_b**2 / v_b
    return c.k * k_iso if adiabatic else k_iso


@register_jitable  # compiled code only: no Python entry (a wrapper unboxing ActuatorConst) to build
def _chamber_update(m: float, p: float, v: float, mdot: float, p_port: float,
                    c: ActuatorConst, dt: float) -> tuple[float, float, float]:
    """One step of a chamber's mass and energy balance at fixed volume v; returns (m, p, mdot
    actually used).

    The flow term of eq. 8 (adiabatic): dP = k R T_in mdot dt / V. Inflow enters at the supply
    temperature, outflow leaves at the chamber temperature T = P V / (m R) (eq. 6).
    Isothermal: P = m R T_s / V. The volume-change term is applied separately and exactly by
    ``compress``. The flow term may not carry the pressure past the port's pressure within
    one step (it cannot physically), which keeps the update stable when the chamber is small or
    the orifice large; the mass balance uses the same limited flow, so mass is conserved
    exactly.
    """
    if c.isothermal:
        gain = c.r_gas * c.t_supply / v
    else:
        t_flow = c.t_supply if mdot > 0.0 else p * v / (m * c.r_gas)
        gain = c.k * c.r_gas * t_flow / v
    dp = gain * mdot * dt
    if dp > 0.0 and p + dp > p_port and p < p_port:
        scale = (p_port - p) / dp
        dp *= scale
        mdot *= scale
    elif dp < 0.0 and p + dp < p_port and p > p_port:
        scale = (p_port - p) / dp
        dp *= scale
        mdot *= scale
    m_new = m + mdot * dt
    if m_new < 1e-12:  # cannot empty below a trace of air
        m_new = 1e-12
        mdot = (m_new - m) / dt
    p_new = p + dp
    if c.isothermal:
        p_new = m_new * c.r_gas * c.t_supply / v
    elif c.heat_tau > 0.0:  # wall heat transfer: T -> T_wall at fixed m, V (so P -> P_iso)
        p_iso = m_new * c.r_gas * c.t_supply / v
        p_new = p_iso + (p_new - p_iso) * math.exp(-dt / c.heat_tau)
    return m_new, max(p_new, P_FLOOR_PA), mdot


@njit(cache=True)
def compress(s: np.ndarray, x: float, c: ActuatorConst) -> None:
    """Move both chambers, at fixed mass, from the piston position they hold (``STATE_X``) to x.

    The volume term of eq. 8, -k P Vdot / V, integrated exactly: P V^k = const (isothermal:
    P V = const). Its factor k is eq. 8's kR/c_p + 1 for an ideal gas (c_p = kR/(k-1)). The
    volumes are the true ones, V = V_dead + A x, also past the stroke (a piston in a soft end
    stop), so a closed chamber is isentropic to round-off whatever path the piston takes.
    Updates the force ``STATE_F`` to the new pressures.
    """
    x_old = s[STATE_X]
    if x == x_old:
        return
    va0, vb0 = chamber_volumes(x_old, c)
    va1, vb1 = chamber_volumes(x, c)
    expo = 1.0 if c.isothermal else c.k
    s[STATE_P_A] *= (va0 / va1) ** expo
    s[STATE_P_B] *= (vb0 / vb1) ** expo
    s[STATE_X] = x
    s[STATE_F] = pneumatic_force(s[STATE_P_A], s[STATE_P_B], c)


@njit(cache=True)
def actuator_substep(s: np.ndarray, x: float, u_cmd: float, c: ActuatorConst,
                     dt: float) -> float:
    """Advance one actuator by dt with the piston at x (where the physics engine has put it);
    return the force, N.

    First the chambers follow the piston from the position of the last substep to x
    (``compress``: the piston's real motion, whatever the integrator did); then, at the volume
    of x, the valve spool (first order), port pressures (eq. 10 or overlapped), orifice flows
    (eqs. 1-7) and the flow terms of the chamber balances (eq. 8) over dt. The returned force
    is the pressure force of eq. 9 at the new state (friction is applied by the caller,
    implicitly); it acts while the engine moves the piston on to the next x.
    """
    compress(s, x, c)
    if c.hysteresis > 0.0:  # backlash of width h on the command
        half = 0.5 * c.hysteresis
        y = s[STATE_U_HYST]
        if u_cmd > y + half:
            y = u_cmd - half
        elif u_cmd < y - half:
            y = u_cmd + half
        s[STATE_U_HYST] = y
        u_cmd = y
    u = spool_step(s[STATE_SPOOL], u_cmd, c.spool_hz, dt)
    if c.spool_rate > 0.0:
        du = c.spool_rate * dt
        u = min(max(u, s[STATE_SPOOL] - du), s[STATE_SPOOL] + du)
    s[STATE_SPOOL] = u
    if c.tube_delay_s > 0.0:  # transport delay: the chamber sees the opening of d substeps ago
        d = int(c.tube_delay_s / dt + 0.5)  # (transport_delay_substeps checked d <= TUBE_SLOTS)
        if d > 0:
            u_now = u
            u = s[STATE_TUBE + d - 1]
            for k in range(d - 1, 0, -1):
                s[STATE_TUBE + k] = s[STATE_TUBE + k - 1]
            s[STATE_TUBE] = u_now
    if c.dead_band > 0.0:  # no port opens within +-dead_band of the offset
        if u > c.u_off + c.dead_band:
            u -= c.dead_band
        elif u < c.u_off - c.dead_band:
            u += c.dead_band
        else:
            u = c.u_off
    a_eq = equivalent_area(u, c.u_off, c.u_min, c.u_max, c.a_flow)
    p_s = c.p_s
    if c.droop > 0.0:  # regulator droop under the previous substep's draw
        p_s = max(c.p_s - c.droop * s[STATE_MDOT_S], c.p_e)
        s[STATE_P_S] = p_s
    p_in_a, p_in_b = port_pressures(u, c.u_off, c.half_width, p_s, c.p_e, c.underlapped)
    if c.underlapped:
        area = abs(a_eq) + c.a_leak
    else:
        area = abs(a_eq)
    m_a, m_b, p_a, p_b = s[STATE_M_A], s[STATE_M_B], s[STATE_P_A], s[STATE_P_B]
    va, vb = chamber_volumes(x, c)
    t_a = p_a * va / (m_a * c.r_gas)
    t_b = p_b * vb / (m_b * c.r_gas)
    k, c1, c2, edge, r_cr = c.k, c.flow_c1, c.flow_c2, c.flow_edge, c.r_cr
    mdot_a = orifice_flow(area, p_in_a, c.t_supply, p_a, t_a, k, c1, c2, edge, r_cr)
    mdot_b = orifice_flow(area, p_in_b, c.t_supply, p_b, t_b, k, c1, c2, edge, r_cr)
    m_a, p_a, mdot_a = _chamber_update(m_a, p_a, va, mdot_a, p_in_a, c, dt)
    m_b, p_b, mdot_b = _chamber_update(m_b, p_b, vb, mdot_b, p_in_b, c, dt)
    s[STATE_M_A], s[STATE_M_B], s[STATE_P_A], s[STATE_P_B] = m_a, m_b, p_a, p_b
    s[STATE_MDOT_A], s[STATE_MDOT_B] = mdot_a, mdot_b
    if c.droop > 0.0:  # inflows come from the supply side of the valve
        s[STATE_MDOT_S] = max(mdot_a, 0.0) + max(mdot_b, 0.0)
    f = pneumatic_force(p_a, p_b, c)
    s[STATE_F] = f
    return f


@njit(cache=True)
def check_actuator(s: np.ndarray, c: ActuatorConst) -> tuple[int, float, int]:
    """The first broken invariant of one actuator's state: (code, value, chamber 0 = cap,
    1 = rod, -1 = none/both); code 0 (``invariants.OK``) if all hold.

    Finite state, piston within [x_lo, x_hi] (``actuator_const``), masses above the 1e-12 kg
    trace, pressures in (floor, p_max], temperatures (eq. 6) in [t_min, t_max].
    """
    for j in range(STATE_TUBE):  # the tube's ring holds copies of the (checked) spool position
        if not math.isfinite(s[j]):
            return inv.FINITE, s[j], -1
    x = s[STATE_X]
    if x < c.x_lo or x > c.x_hi:
        return inv.PISTON_POSITION, x, -1
    va, vb = chamber_volumes(x, c)
    for j in range(2):
        m = s[STATE_M_A + j]
        p = s[STATE_P_A + j]
        if m <= 1e-12:
            return inv.MASS, m, j
        if p <= P_FLOOR_PA or p > c.p_max:
            return inv.PRESSURE, p, j
        t = p * (va if j == 0 else vb) / (m * c.r_gas)
        if t < c.t_min or t > c.t_max:
            return inv.TEMPERATURE, t, j
    return inv.OK, 0.0, -1


def describe_violation(code: int, chamber: int, c: ActuatorConst) -> str:
    """Where an actuator invariant broke and its bound, for the message of the error."""
    where = {0: "cap chamber", 1: "rod chamber"}.get(chamber, "piston")
    e = inv.exact  # bounds as exact as the value beside them (a violation must show)
    iso = " (isothermal: the wall temperature)" if c.isothermal else ""
    bound = {inv.FINITE: "must be finite",
             inv.PISTON_POSITION: f"allowed [{e(c.x_lo)}, {e(c.x_hi)}] m (stroke {c.stroke:.6g} m)",
             inv.MASS: "must stay above 1e-12 kg",
             inv.PRESSURE: f"allowed ({P_FLOOR_PA:g}, {e(c.p_max)}] Pa",
             inv.TEMPERATURE: f"allowed [{e(c.t_min)}, {e(c.t_max)}] K{iso}"}.get(code, "")
    return f"{where}: {bound}"


def equilibrium_state(c: ActuatorConst, x: float, p_b_pa: float | None = None,
                      force_n: float = 0.0) -> np.ndarray:
    """A substep state with the piston at x, the spool centred and the net force ``force_n``.

    Rod-side pressure defaults to the mid pressure the centred underlapped valve settles to
    ((P_S + P_E)/2, eq. 10); the cap pressure follows from eq. 9. Air at supply temperature.
    """
    if not 0.0 <= x <= c.stroke:
        raise ValueError(f"piston position x = {x} m: must lie in [0, {c.stroke}] m")
    p_b = 0.5 * (c.p_s + c.p_e) if p_b_pa is None else p_b_pa
    p_a = (force_n + p_b * c.area_b + c.p_atm * (c.area_a - c.area_b)) / c.area_a
    if p_a <= 0.0:
        raise ValueError(f"force_n = {force_n} N: needs a cap pressure {p_a} Pa <= 0")
    v_a, v_b = chamber_volumes(x, c)
    s = np.zeros(STATE_SIZE)
    s[STATE_SPOOL] = c.u_off
    s[STATE_P_A], s[STATE_P_B] = p_a, p_b
    s[STATE_M_A] = p_a * v_a / (c.r_gas * c.t_supply)
    s[STATE_M_B] = p_b * v_b / (c.r_gas * c.t_supply)
    s[STATE_F] = pneumatic_force(p_a, p_b, c)
    s[STATE_X] = x
    s[STATE_U_HYST] = c.u_off
    s[STATE_P_S] = c.p_s
    s[STATE_TUBE:STATE_TUBE + TUBE_SLOTS] = c.u_off
    return s


@njit(cache=True)
def force_rate_terms(x: float, v: float, p_a: float, p_b: float, c: ActuatorConst,
                     extending: bool) -> tuple[float, float]:
    """(gain, drift) with dF_press/dt = gain * A_eq + drift for the overlapped valve (§4.2.2).

    eqs. 33-34 with A_eq,a = -A_eq,b = A_eq: extending (A_eq > 0) charges chamber a from
    supply and vents b to exhaust; retracting the reverse. gain is the (positive) denominator
    of eq. 36 times the areas, drift the volume-change terms of its numerator.
    """
    v_a, v_b = chamber_volumes(x, c)
    t_s = c.t_supply
    k, c1, c2, edge, r_cr = c.k, c.flow_c1, c.flow_c2, c.flow_edge, c.r_cr
    if extending:
        psi_a = psi(c.p_s, p_a, t_s, k, c1, c2, edge, r_cr)
        psi_b = psi(p_b, c.p_e, t_s, k, c1, c2, edge, r_cr)
    else:
        psi_a = psi(p_a, c.p_e, t_s, k, c1, c2, edge, r_cr)
        psi_b = psi(c.p_s, p_b, t_s, k, c1, c2, edge, r_cr)
    kk = 1.0 if c.isothermal else c.k
    gain = kk * c.r_gas * t_s * (c.area_a * psi_a / v_a + c.area_b * psi_b / v_b)
    drift = -kk * (p_a * c.area_a**2 / v_a + p_b * c.area_b**2 / v_b) * v
    return gain, drift
