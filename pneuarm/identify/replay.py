"""The logged phases simulated with candidate parameters: pneuarm's own compiled pneumatics.

``replay`` runs the log's voltages through ``pneuarm.pneumatics.cylinder.actuator_substep``
(valve, spool, transport delay, orifice flows of eqs. 1-7, chambers of eq. 8) at the plant's
physics substep, and the piston through the same update the MuJoCo plants apply: eq. 9's force
less the seal friction of eq. 12, linearly implicit in the friction slope as MuJoCo's
``implicitfast`` integrates the kernel's ``dof_damping`` (pneuarm.plants.kernel), against the
load's effective mass and gravity (``pneuarm.identify.target.LoadTable``), with inelastic end caps at 0
and the stroke.

**Clamped phases** are the chambers at a fixed piston position: the substep is called with x
held where the log says the clamp is (the mechanics are not integrated). **Move phases** (the
rig's positioning, not fitted) drive the piston along the logged positions (linear between
samples): the chambers follow the volumes the rig went through, whatever controller moved it,
so the next clamp phase starts from their state. With ``window_s`` the free phases restart from
the log every window too (``window_restarts``). **Segment starts**: the
pneumatic state (masses, temperatures, spool, delay line) runs on continuously through the
whole log, as on the rig; the piston's position is set from the log at the start of every
segment (where the clamp held it, or the logged position), its velocity to rest where a clamp
releases it and to the log's central difference after a move
(elsewhere the replay keeps its own), so a position error in one phase does not carry into the
next.
The simulated pressures pass through the sensors' first-order bandwidth (``pneuarm.plants.sensing.read_pressures``'
zero-order-hold step) at the log's samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from pneuarm.identify.logfile import Log
from pneuarm.identify.target import LoadTable
from pneuarm.pneumatics.cylinder import (
    STATE_P_A,
    STATE_P_B,
    STATE_P_S,
    ActuatorConst,
    actuator_substep,
    compress,
    equilibrium_state,
    friction_force,
    friction_slope,
)

FREE, CLAMPED, DRIVEN = 0.0, 1.0, 2.0  # how the replay moves the piston in a sample
WINDOW_CAP_M = 3e-3  # assumed: no window restart within 3 mm of an end cap (an impact may follow)
WINDOW_SG = 9  # samples of the cubic a window restart's position and velocity come from (9 ms: the chirp's 20 Hz)
END_CAP_BAND_M = 3e-4  # assumed: the piston is at an end cap within 0.3 mm of it
IMPACT_S = 0.03  # assumed: samples this long after an end-cap arrival are not fitted (MuJoCo's soft stop against the replay's inelastic one)


@njit(cache=True)
def _segment_loop(c, dt, n_sub, alpha, samples, load, s, start, out):
    """Samples ``start[0]`` to ``start[1]`` (excluded) from the state (s, start[2:6] = x, v,
    sensor readings a, b); the state is left in s and start[2:6]. ``samples`` rows: voltage,
    mode (FREE, CLAMPED, DRIVEN), segment start, its x (a driven sample's own) and v (NaN: keep
    the replay's); ``load`` rows: stroke grid, mass, its slope, gravity load, joint damping;
    ``out`` rows: x, p_a, p_b, p_s."""
    x, v, ya, yb = start[2], start[3], start[4], start[5]
    s_grid, m_tab, dm_tab, fg_tab, c_tab = load[0], load[1], load[2], load[3], load[4]
    uniform = (s_grid.shape[0] == 2 and dm_tab[0] == 0.0 and fg_tab[0] == 0.0 and fg_tab[1] == 0.0
               and c_tab[0] == 0.0 and c_tab[1] == 0.0)
    for k in range(int(start[0]), int(start[1])):
        if samples[k, 1] == DRIVEN:
            x = samples[k, 3]
        elif samples[k, 2] != 0.0:
            x = samples[k, 3]
            if not math.isnan(samples[k, 4]):  # NaN: the piston keeps the replay's velocity
                v = samples[k, 4]
        compress(s, x, c)
        ya += alpha * (s[STATE_P_A] - ya)
        yb += alpha * (s[STATE_P_B] - yb)
        out[k, 0], out[k, 1], out[k, 2] = x, ya, yb
        out[k, 3] = s[STATE_P_S] if c.droop > 0.0 else c.p_s
        mode = samples[k, 1]
        if mode == DRIVEN:  # the piston follows the log (a move: the chambers see its volumes)
            x0, x1 = x, samples[k + 1, 3] if k + 1 < samples.shape[0] else x
            v = (x1 - x0) / (n_sub * dt)  # what a free phase after the move starts with
        for j in range(n_sub):
            if mode == DRIVEN:
                x = x0 + (x1 - x0) * (j + 1) / n_sub
            f = actuator_substep(s, x, samples[k, 0], c, dt)
            if mode != FREE:
                continue
            slope = max(friction_slope(v, c), 0.0)
            if uniform:
                m, dm, fg, cd = m_tab[0], 0.0, 0.0, 0.0
            else:
                m = np.interp(x, s_grid, m_tab)
                dm = np.interp(x, s_grid, dm_tab)
                fg = np.interp(x, s_grid, fg_tab)
                cd = np.interp(x, s_grid, c_tab)
            # implicit in the friction slope and the joint's damping, as implicitfast integrates both
            v += dt * (f - friction_force(v, c) - fg - 0.5 * dm * v * v - cd * v) / (m + dt * (slope + cd))
            x += dt * v
            if x < 0.0:
                x, v = 0.0, 0.0
            elif x > c.stroke:
                x, v = c.stroke, 0.0
    compress(s, x, c)
    start[2], start[3], start[4], start[5] = x, v, ya, yb


@dataclass
class Checkpoint:
    """The replay's state before sample ``k``: chambers and valve, piston, sensor readings."""

    k: int
    state: np.ndarray
    x_m: float
    v_m_per_s: float
    y_a: float
    y_b: float


@dataclass(frozen=True)
class ReplayInput:
    """What the replay needs from a log: per sample the voltage, clamp flag, segment resets."""

    u_v: np.ndarray
    clamp: np.ndarray
    reset: np.ndarray
    x_set: np.ndarray
    v_set: np.ndarray
    n_substeps: int
    substep_s: float
    alpha: float  # the pressure sensors' first-order step per sample
    fit_x: np.ndarray  # samples whose position is compared (free phases, not after an impact)
    fit_p: np.ndarray  # samples whose pressures are compared (not move phases, not impacts)
    p0_pa: tuple[float, float]  # the first samples' pressures (the initial chambers)
    samples: np.ndarray  # (n, 5) the compiled loop's view: u, mode (FREE, CLAMPED, DRIVEN), reset, x, v

    @property
    def n(self) -> int:
        return len(self.u_v)


def replay_input(log: Log, stroke_m: float, substep_s: float, pressure_cutoff_hz: float,
                 window_s: float | None = None) -> ReplayInput:
    """The replay's view of a checked log (``pneuarm.identify.logfile.check_log``); with ``window_s``
    the free phases restart from the log every ``window_s`` (``window_restarts``)."""
    n = len(log)
    x, interval = log["x_m"], log.interval_s
    n_sub = int(round(interval / substep_s))
    clamp = np.zeros(n, bool)
    mode = np.full(n, FREE)
    reset = np.zeros(n, bool)
    x_set, v_set = np.zeros(n), np.zeros(n)
    fit_x, fit_p = np.zeros(n, bool), np.ones(n, bool)
    last_clamp = 0
    for a, b, label in log.segments():
        kind = label.split("/", 1)[0]
        reset[a] = True
        if kind == "clamp":
            clamp[a:b] = True
            mode[a:b] = CLAMPED
            x_set[a] = min(max(float(np.median(x[a:b])), 0.0), stroke_m)
            last_clamp = a
            continue
        if a > 0 and clamp[a - 1]:  # released from a clamp: at rest where it was clamped
            x_set[a], v_set[a] = x_set[last_clamp], 0.0
        else:  # moving on (or the log's start): the logged position (a fit around it is biased
            x_set[a] = float(x[a])  # where the piston turns), the replay's own velocity
            v_set[a] = 0.0 if a == 0 else math.nan
            if a > 0 and mode[a - 1] == DRIVEN and a + 1 < b:  # after a move: a central difference
                v_set[a] = float(x[a + 1] - x[a - 1]) / (2.0 * interval)
        x_set[a] = min(max(x_set[a], 0.0), stroke_m)
        if window_s is not None and kind == "free":
            window_restarts(x, a, b, max(int(round(window_s / interval)), 2), interval, stroke_m, reset, x_set, v_set)
        if kind == "move":  # driven along the log's positions, not fitted
            fit_p[a:b] = False
            mode[a:b] = DRIVEN
            x_set[a:b] = np.clip(x[a:b], 0.0, stroke_m)
        else:
            fit_x[a + 1:b] = True
    at_end = (x < END_CAP_BAND_M) | (x > stroke_m - END_CAP_BAND_M)
    arrivals = np.flatnonzero(at_end[1:] & ~at_end[:-1] & ~clamp[1:]) + 1
    k_imp = int(round(IMPACT_S / interval))
    for k in arrivals:
        fit_x[k:k + k_imp] = False
        fit_p[k:k + k_imp] = False
    alpha = 1.0 - math.exp(-2.0 * math.pi * pressure_cutoff_hz * interval) if pressure_cutoff_hz > 0 else 1.0
    p0 = (float(log["p_a_pa"][0]), float(log["p_b_pa"][0]))
    u = np.ascontiguousarray(log["u_v"], float)
    samples = np.ascontiguousarray(np.column_stack([u, mode, reset, x_set, v_set]), float)
    return ReplayInput(u, clamp, reset, x_set, v_set, n_sub, substep_s, alpha, fit_x, fit_p, p0, samples)


def window_restarts(x: np.ndarray, a: int, b: int, w: int, interval: float, stroke_m: float,
                    reset: np.ndarray, x_set: np.ndarray, v_set: np.ndarray) -> None:
    """Restart the free segment [a, b) every ``w`` samples from the log: its position and
    velocity there from a cubic through the WINDOW_SG samples around (Savitzky-Golay). Short
    predictions keep the cost smooth in the friction parameters where a stick-slip episode
    would otherwise shift everything after it (the first pass of their fit, pneuarm.identify.estimate);
    none near an end cap, where the restart's velocity error would decide an impact."""
    from scipy.signal import savgol_filter

    if b - a < 2 * WINDOW_SG:
        return
    xs = savgol_filter(x[a:b], WINDOW_SG, 3)
    vs = savgol_filter(x[a:b], WINDOW_SG, 3, deriv=1, delta=interval)
    for k in range(w, b - a - WINDOW_SG // 2, w):
        if WINDOW_CAP_M < xs[k] < stroke_m - WINDOW_CAP_M:  # not where an impact may follow
            reset[a + k], x_set[a + k], v_set[a + k] = True, xs[k], vs[k]


def initial_checkpoint(c: ActuatorConst, inp: ReplayInput, offsets_pa: tuple[float, float]) -> Checkpoint:
    """At rest at the first sample's position, the chambers at its pressures (less the sensor
    offsets), the air at supply temperature, the spool centred (the log must start at rest)."""
    x0 = float(inp.x_set[0])
    p_a, p_b = inp.p0_pa[0] - offsets_pa[0], inp.p0_pa[1] - offsets_pa[1]
    s = equilibrium_state(c, x0, p_b_pa=max(p_b, 1e3))
    v_a = c.v_dead_a + c.area_a * x0
    s[STATE_P_A] = max(p_a, 1e3)
    s[1] = s[STATE_P_A] * v_a / (c.r_gas * c.t_supply)  # the cap chamber's mass at that pressure
    return Checkpoint(0, s, x0, float(inp.v_set[0]), s[STATE_P_A], s[STATE_P_B])


def replay(c: ActuatorConst, inp: ReplayInput, load: LoadTable, start: Checkpoint, k_end: int,
           out: np.ndarray) -> Checkpoint:
    """Simulate samples ``start.k`` to ``k_end`` into ``out`` (rows x, p_a, p_b, p_s as the
    sensors read them, without offsets); returns the checkpoint at ``k_end``."""
    s = start.state.copy()
    carry = np.array([start.k, k_end, start.x_m, start.v_m_per_s, start.y_a, start.y_b], float)
    _segment_loop(c, inp.substep_s, inp.n_substeps, inp.alpha, inp.samples, load.rows, s, carry, out)
    return Checkpoint(k_end, s, carry[2], carry[3], carry[4], carry[5])
