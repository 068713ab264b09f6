"""A first estimate of the seal friction and the moving mass from the force balance (eq. 9).

In the free phases the piston obeys m(s) s'' + m'(s) s'^2 / 2 + d(s) s' + g(s) = F_p - F_f(s'), with F_p
the pressure force of eq. 9 from the *measured* chamber pressures (less the sensor offsets the
pneumatic stage found) and F_f eq. 12. For a fixed Stribeck velocity v_S, eq. 12 is linear in
F_C, F_S - F_C and C_v, and the balance linear in the mass too: a linear least-squares problem
per v_S (``scipy.optimize.lsq_linear``, F_C, F_S - F_C, C_v and the mass non-negative), the
best few v_S of a grid. The velocity and acceleration come from Savitzky-Golay derivatives of the logged
position, the pressure force through the same filter (no phase between them). This is the
thesis's own way to its friction values ("the force difference at the start of the motion ...
the viscous friction as a function of steady state velocity", §3.2.2); here it only starts the
fit that replays the log (``pneuarm.identify.estimate``), whose cost in the friction parameters has
local minima that this estimate does not have.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear
from scipy.signal import savgol_filter

from pneuarm.identify.fit import Problem
from pneuarm.identify.replay import END_CAP_BAND_M, IMPACT_S

SAVGOL_S = 0.021  # assumed: 21 ms windows of a cubic for the derivatives of a 6 um-quantised position
SAVGOL_ORDER = 3
V_MIN = 0.005  # assumed: slower samples are left out (eq. 12's tanh there is steeper than the noise)
V_STRIBECK_GRID = np.geomspace(0.005, 0.5, 31)  # the grid v_S is chosen on, m/s
C_V_FACTORS = (1.0 / 3.0, 3.0)  # assumed: the other starts' viscous slopes, relative to the best's


def unfiltered(y: np.ndarray, alpha: float) -> np.ndarray:
    """The pressures before the sensors' first-order lag: the exact inverse of its step
    y_k = y_(k-1) + alpha (p_k - y_(k-1)) (the replay's sensor model); without it the pressure
    force lags the acceleration by the sensors' 1 ms, some 10 N in the fast runs."""
    if alpha >= 1.0:
        return y
    p = y.copy()
    p[1:] = y[:-1] + (y[1:] - y[:-1]) / alpha
    return p


def _samples(prob: Problem, k0: int, k1: int) -> dict[str, np.ndarray] | None:
    """Velocity, acceleration, pressure force, position of the usable free samples in [k0, k1)."""
    log, c = prob.log, prob.base
    dt = log.interval_s
    w = int(round(SAVGOL_S / dt)) | 1
    p_a = unfiltered(log["p_a_pa"], prob.inp.alpha) - prob.offsets.get("p_a", 0.0)
    p_b = unfiltered(log["p_b_pa"], prob.inp.alpha) - prob.offsets.get("p_b", 0.0)
    force = p_a * c.area_a - p_b * c.area_b - c.p_atm * (c.area_a - c.area_b)
    keep = prob.inp.fit_x.copy()
    keep[:k0] = False
    keep[k1:] = False
    parts: dict[str, list[np.ndarray]] = {"v": [], "a": [], "f": [], "x": []}
    margin = int(round(IMPACT_S / dt))
    for a, b, label in log.segments():
        if not label.startswith("free/") or b - a < w + 2 * margin:
            continue
        x = log["x_m"][a:b]
        v = savgol_filter(x, w, SAVGOL_ORDER, deriv=1, delta=dt)
        acc = savgol_filter(x, w, SAVGOL_ORDER, deriv=2, delta=dt)
        f = savgol_filter(force[a:b], w, SAVGOL_ORDER)
        m = keep[a:b] & (np.abs(v) > V_MIN) & (x > END_CAP_BAND_M) & (x < c.stroke - END_CAP_BAND_M)
        m[:w] = False  # the filter's edges
        m[-w:] = False
        for key, val in (("v", v), ("a", acc), ("f", f), ("x", x)):
            parts[key].append(val[m])
    if not parts["v"] or sum(len(p) for p in parts["v"]) < 50:
        return None
    return {k: np.concatenate(v) for k, v in parts.items()}


def friction_from_force_balance(prob: Problem, k0: int, k1: int, fit_mass: bool,
                                n_best: int = 3) -> list[dict[str, float]]:
    """F_S, F_C, C_v, v_S (and the mass if ``fit_mass``) by the force balance on [k0, k1): the
    best estimate over the v_S grid, then the best with C_v held at each of ``C_V_FACTORS``
    times its value (the fit that follows starts from each: where C_v v is small against F_C
    the two trade, and a start on the wrong side of that valley stayed there: measured); empty
    when too few free samples move."""
    s = _samples(prob, k0, k1)
    if s is None:
        return []
    c = prob.base
    load = prob.target.load
    m_tab = np.interp(s["x"], load.s_m, load.mass_kg)
    dm = np.interp(s["x"], load.s_m, load.dmass_kg_per_m)
    g = np.interp(s["x"], load.s_m, load.gravity_n) + np.interp(s["x"], load.s_m, load.damping_ns_per_m) * s["v"]
    v = s["v"]
    inertia = m_tab * s["a"] + 0.5 * dm * v * v  # at the load table's mass (factor 1)
    th = np.tanh(c.k_tanh * v)
    rhs = s["f"] - g - (0.0 if fit_mass else inertia)

    def solve(v_s: float, c_v: float | None) -> tuple[float, dict[str, float]]:
        cols = [th, np.exp(-((np.abs(v) / v_s) ** c.fric_i)) * th]
        b = rhs
        if c_v is None:
            cols.append(v)
        else:  # the viscous slope held: the others solved for
            b = rhs - c_v * v
        if fit_mass:
            cols.append(inertia)
        sol = lsq_linear(np.column_stack(cols), b, bounds=(0.0, np.inf), method="bvls")
        x = list(sol.x)
        f_c, d_s = x[0], x[1]
        out = {"f_coulomb": f_c, "f_static": f_c + d_s, "v_stribeck": float(v_s),
               "c_viscous": x[2] if c_v is None else c_v}
        if fit_mass:
            out["mass"] = x[-1] * float(load.mass_kg[0])
        return float(sol.cost), out

    costs, fits = zip(*(solve(v_s, None) for v_s in V_STRIBECK_GRID))
    best = fits[int(np.argmin(costs))]
    out = [best]
    for factor in C_V_FACTORS:  # the viscous slope is the weakly seen direction: starts either side
        cost_v, fit_v = min((solve(v_s, best["c_viscous"] * factor) for v_s in V_STRIBECK_GRID),
                            key=lambda cf: cf[0])
        out.append(fit_v)
    return out[:n_best]
