"""The flow-area map over the spool range: each clamped valve step's own effective area.

The fit gives one flow area for the valve, spread over the spool range by the circle-segment
geometry of eq. 11 (``pneuarm.pneumatics.valve.equivalent_area``). Each step of a clamp phase is
fitted again on its own, with everything else at the fitted values: a factor on the area for
that step alone (from the replay's state at the step, over the rest of the segment). Factors
near 1 at every opening say eq. 11's shape holds for this valve; a trend says it does not
(the thesis fitted its curves with splines for that reason, §3.2.1, Fig. 8).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from pneuarm.identify.fit import STEP_V, Problem, const_of
from pneuarm.identify.replay import replay
from pneuarm.pneumatics.valve import equivalent_area, spool_opening

MIN_OPENING = 0.02  # steps to a smaller opening (the centred valve) have no area of eq. 11 to scale


def step_starts(prob: Problem) -> list[tuple[int, int, str]]:
    """(first sample after the step, segment end, label) of every clamped step in the fit part."""
    u = prob.inp.u_v
    out = []
    for a, b, label in prob.log.segments():
        if a >= prob.fit_end or not label.startswith("clamp/"):
            continue
        jumps = np.flatnonzero(np.abs(np.diff(u[a:b])) > STEP_V)
        if len(jumps):
            k = a + int(jumps[-1]) + 1
            c = prob.base
            if abs(spool_opening(float(u[k]), c.u_off, c.u_min, c.u_max)) >= MIN_OPENING:
                out.append((k, min(b, prob.fit_end), label))
    return out


def flow_area_map(prob: Problem) -> list[dict]:
    """One entry per clamped step: voltage, spool opening, the model's area there, the fitted
    factor on it and its standard deviation."""
    v = dict(prob.values)
    c = const_of(prob.base, v, prob.inp.substep_s)
    load = prob.load(v)
    steps = step_starts(prob)
    ck = prob.simulate(v, None, 0)
    out = []
    for ks, end, label in steps:
        ck = replay(c, prob.inp, load, ck, ks, prob.out)
        start = ck

        def fun(theta: np.ndarray, start=start, ks=ks, end=end) -> np.ndarray:
            cc = c._replace(a_flow=c.a_flow * math.exp(theta[0]))
            replay(cc, prob.inp, load, start, end, prob.out)
            r = []
            for j, ch in ((1, "p_a"), (2, "p_b")):
                y = prob.channels.y[ch][ks:end] - prob.offsets.get(ch, 0.0)
                m = prob.channels.use[ch][ks:end]
                r.append((y - prob.out[ks:end, j])[m] / prob.channels.sigma[ch])
            return np.concatenate(r)

        sol = least_squares(fun, np.zeros(1), diff_step=1e-4, xtol=1e-6)
        jtj = float(sol.jac[:, 0] @ sol.jac[:, 0])
        s2 = 2.0 * sol.cost / max(len(sol.fun) - 1, 1)
        sd = math.sqrt(s2 / jtj) if jtj > 0 else math.inf
        u = float(prob.inp.u_v[ks])
        model = abs(equivalent_area(u, c.u_off, c.u_min, c.u_max, c.a_flow))
        out.append({"phase": label, "u_v": u, "opening": float(spool_opening(u, c.u_off, c.u_min, c.u_max)),
                    "model_area_m2": model, "factor": math.exp(sol.x[0]),
                    "factor_sd": math.exp(sol.x[0]) * sd, "area_m2": model * math.exp(sol.x[0])})
    return out
