"""The fit: the actuator's parameters from a log, by least squares on the replayed phases.

``scipy.optimize.least_squares`` (trust-region reflective) minimises the weighted differences
between the log and its replay (``pneuarm.identify.replay``) in three stages, each a subset of the
parameters over the part of the log that informs them:

1. **pneumatics** on the clamped phases: the valve's flow area, both dead volumes (chamber plus
   tubing), the spool's cut-off, the supply pressure and its droop; the transport delay, a whole
   number of substeps, by profiling the cost over neighbouring delays (each refitted);
2. **mechanics** on the free phases (from a checkpoint of the replay where they start): eq. 12's
   F_S, F_C, C_v, v_S and, on the testbed, the moving mass;
3. **all together** on the whole fit part, from stages 1-2's values.

Channel weights are the residuals' own RMS (the noise of each sensor and what the model misses),
re-estimated between stages. The pressure sensors' constant offsets are fitted by projection:
for any parameters the best offset of a channel is its mean residual. Uncertainties come from
the Jacobian at the optimum, by a delete-one-segment jackknife (``covariance``); a parameter whose relative standard deviation
exceeds ``UNDETERMINED_REL`` (for the droop: ``UNDETERMINED_DROOP``) is reported as undetermined,
put back to its base value and the others fitted again without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from pneuarm.identify.logfile import Log
from pneuarm.identify.replay import Checkpoint, ReplayInput, initial_checkpoint, replay
from pneuarm.identify.target import Target
from pneuarm.pneumatics.cylinder import ActuatorConst, actuator_const

UNDETERMINED_REL = 0.25  # assumed: above 25 % relative standard deviation a value says nothing
UNDETERMINED_DROOP = 1e7  # assumed: a droop known no better than 1e7 Pa s/kg (0.2 bar at 100 l/min)
NOISE_FLOOR = {"p": 20.0, "x": 5e-5}  # assumed: weights never finer than 20 Pa, 50 um (see reweight)
# the search coordinates' scale for the trust region: started at 0, trf's first radius is one
# scaled unit, so 0.1 = a first step of at most ~10 % (a radius of 1 jumped a factor e at once,
# into another basin of the friction's cost: measured)
X_SCALE = 0.1
FINE_STEP = 0.1  # the steps' factor where the cost is smooth but steep (whole free segments)
COLUMN = {"x": 0, "p_a": 1, "p_b": 2, "p_s": 3}  # the replay's output columns
STEP_V = 1.0  # a change of the voltage by more than 1 V from one sample to the next is a step


@dataclass(frozen=True)
class ParamSpec:
    """One fitted parameter: its group, how it is searched (log or linear, in units of
    ``scale``), its unit, bounds and finite-difference step."""

    name: str
    group: str
    log: bool
    scale: float
    unit: str
    lo: float
    hi: float
    step: float  # finite-difference step in the search coordinate


PARAMS = (
    ParamSpec("area", "valve", True, 1.0, "m^2", 1e-8, 1e-3, 0.02),
    ParamSpec("spool_hz", "valve", True, 1.0, "Hz", 2.0, 2000.0, 0.05),
    ParamSpec("p_supply", "valve", False, 1e4, "Pa", 1.2e5, 2e6, 0.1),
    ParamSpec("droop", "valve", False, 1e7, "Pa s/kg", 0.0, 1e9, 0.2),
    ParamSpec("v_dead_a", "volumes", True, 1.0, "m^3", 1e-8, 1e-3, 0.02),
    ParamSpec("v_dead_b", "volumes", True, 1.0, "m^3", 1e-8, 1e-3, 0.02),
    ParamSpec("f_static", "friction", True, 1.0, "N", 0.05, 500.0, 0.03),
    ParamSpec("f_coulomb", "friction", True, 1.0, "N", 0.05, 500.0, 0.03),
    ParamSpec("c_viscous", "friction", True, 1.0, "kg/s", 0.01, 1000.0, 0.05),
    ParamSpec("v_stribeck", "friction", True, 1.0, "m/s", 1e-3, 2.0, 0.05),
    ParamSpec("mass", "mass", True, 1.0, "kg", 0.05, 500.0, 0.01),
)
SPECS = {p.name: p for p in PARAMS}
GROUPS = ("valve", "volumes", "friction", "mass")  # the delay is in "valve"
STAGE_PNEUMATIC = ("area", "spool_hz", "p_supply", "droop", "v_dead_a", "v_dead_b")
STAGE_MECHANIC = ("f_static", "f_coulomb", "c_viscous", "v_stribeck", "mass")


def base_values(target: Target) -> dict[str, float]:
    """The base (known or default) value of every parameter, the delay in substeps."""
    c = actuator_const(target.actuator)
    return {"area": c.a_flow, "spool_hz": c.spool_hz, "p_supply": c.p_s, "droop": c.droop,
            "v_dead_a": c.v_dead_a, "v_dead_b": c.v_dead_b, "f_static": c.f_s, "f_coulomb": c.f_c,
            "c_viscous": c.c_v, "v_stribeck": c.v_s, "mass": float(target.load.mass_kg[0]),
            "delay": float(int(c.tube_delay_s / target.substep_s + 0.5))}


def const_of(base: ActuatorConst, v: dict[str, float], substep_s: float) -> ActuatorConst:
    """The base constants with the parameter values ``v`` in them (the delay as a whole
    number of substeps; the dead volumes are the totals, tubing included)."""
    return base._replace(a_flow=v["area"], spool_hz=v["spool_hz"], p_s=v["p_supply"], droop=v["droop"],
                         v_dead_a=v["v_dead_a"], v_dead_b=v["v_dead_b"], f_s=v["f_static"],
                         f_c=v["f_coulomb"], c_v=v["c_viscous"], v_s=v["v_stribeck"],
                         tube_delay_s=v["delay"] * substep_s)


@dataclass
class Channels:
    """The measured channels the fit compares, which samples of each it uses, their weights.

    Residuals are compared as means of sample pairs (2j, 2j + 1): while a chamber sits at
    supply, the droop of the supply model (its pressure set from the previous substep's draw)
    alternates from one substep to the next, and with an odd number of substeps per sample the
    replay and the log see it with either sign; a pair's mean cancels that alternation, which
    otherwise makes the cost jump with any parameter (by some 1 % at the optimum: measured).
    """

    y: dict[str, np.ndarray]  # "x", "p_a", "p_b"
    use: dict[str, np.ndarray]  # boolean masks over the samples
    sigma: dict[str, float]  # weights: the pair residuals' current RMS per channel

    def masked(self, k0: int, k1: int) -> dict[str, np.ndarray]:
        """Per channel, the pairs of samples in [k0, k1) that are both used."""
        out = {}
        for ch, m in self.use.items():
            mm = np.zeros_like(m)
            mm[k0:k1] = m[k0:k1]
            n2 = len(mm) // 2 * 2
            out[ch] = mm[:n2].reshape(-1, 2).all(axis=1)
        return out


def pair_mean(r: np.ndarray) -> np.ndarray:
    """Means of the sample pairs (2j, 2j + 1)."""
    n2 = len(r) // 2 * 2
    return r[:n2].reshape(-1, 2).mean(axis=1)


def noise_estimate(y: np.ndarray, mask: np.ndarray) -> float:
    """A signal's noise from its second differences (robust: their median absolute value)."""
    d2 = y[2:] - 2.0 * y[1:-1] + y[:-2]
    d2 = d2[mask[2:] & mask[1:-1] & mask[:-2]]
    if len(d2) < 10:
        return math.nan
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


@dataclass
class Problem:
    """A log, its replay input and the target, with the state every stage shares."""

    target: Target
    inp: ReplayInput
    log: Log
    fit_end: int  # samples [0, fit_end) are fitted, the rest held out
    channels: Channels
    base: ActuatorConst
    values: dict[str, float]  # current values (delay included)
    pressure_cutoff_hz: float = 0.0
    free: list[str] = field(default_factory=list)  # the parameters being fitted
    offsets: dict[str, float] = field(default_factory=dict)
    evaluations: int = 0
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.out = np.zeros((self.inp.n, 4))

    def load(self, v: dict[str, float]):
        if self.target.mass_key:
            return self.target.load.scaled(v["mass"] / float(self.target.load.mass_kg[0]))
        return self.target.load

    def simulate(self, v: dict[str, float], start: Checkpoint | None, k_end: int) -> Checkpoint:
        """Replay up to ``k_end`` from ``start`` (None: the log's first sample) into ``self.out``."""
        c = const_of(self.base, v, self.inp.substep_s)
        if start is None:
            start = initial_checkpoint(c, self.inp, (self.offsets.get("p_a", 0.0), self.offsets.get("p_b", 0.0)))
        self.evaluations += 1
        return replay(c, self.inp, self.load(v), start, k_end, self.out)

    def groups(self, masks: dict[str, np.ndarray]) -> np.ndarray:
        """The segment index of every row of ``residuals(masks)`` (the clusters of ``covariance``)."""
        seg = np.zeros(self.inp.n, np.int64)
        for i, (a, b, _) in enumerate(self.log.segments()):
            seg[a:b] = i
        return np.concatenate([seg[2 * np.flatnonzero(m)] for m in masks.values() if m.any()] or [seg[:0]])

    def residuals(self, masks: dict[str, np.ndarray], project: bool = True) -> np.ndarray:
        """Weighted pair residuals of the channels over ``masks`` (offsets projected out)."""
        parts = []
        for ch, m in masks.items():
            if not m.any():
                continue
            r = pair_mean(self.channels.y[ch] - self.out[:, COLUMN[ch]])[m]
            if ch != "x":
                if project:
                    self.offsets[ch] = float(np.mean(r))
                r = r - self.offsets.get(ch, 0.0)
            parts.append(r / self.channels.sigma[ch])
        return np.concatenate(parts) if parts else np.zeros(0)


def theta_of(names: list[str], v: dict[str, float], ref: dict[str, float]) -> np.ndarray:
    """Search coordinates: log(v / ref) for positive parameters, (v - ref) / scale for the rest
    (0 at ``ref``, so that ``DIFF_STEP`` is an absolute step in them)."""
    return np.array([math.log(v[n] / ref[n]) if SPECS[n].log else (v[n] - ref[n]) / SPECS[n].scale
                     for n in names])


def values_of(names: list[str], theta: np.ndarray, ref: dict[str, float]) -> dict[str, float]:
    out = dict(ref)
    for n, t in zip(names, theta):
        out[n] = ref[n] * math.exp(t) if SPECS[n].log else ref[n] + t * SPECS[n].scale
    return out


def bounds_of(names: list[str], ref: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    lo = [math.log(SPECS[n].lo / ref[n]) if SPECS[n].log else (SPECS[n].lo - ref[n]) / SPECS[n].scale
          for n in names]
    hi = [math.log(SPECS[n].hi / ref[n]) if SPECS[n].log else (SPECS[n].hi - ref[n]) / SPECS[n].scale
          for n in names]
    return np.array(lo), np.array(hi)


def jacobian_at(prob: Problem, names: list[str], k1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Jacobian of the residuals on [0, k1) in ``names`` at the current values (the
    finite-difference steps of the fit), the residuals and their segments."""
    masks = prob.channels.masked(0, k1)
    v0 = dict(prob.values)
    last: dict[str, np.ndarray] = {}

    def fun(theta: np.ndarray) -> np.ndarray:
        prob.simulate(values_of(names, theta, v0), None, k1)
        return prob.residuals(masks)

    theta = np.zeros(len(names))
    r0 = fun(theta)
    last["theta"], last["r"] = theta, r0
    jac = forward_jacobian(fun, theta, last, np.array([SPECS[n].step for n in names]), bounds_of(names, v0)[1])
    fun(theta)  # the offsets at these values
    return jac, r0, prob.groups(masks)


@dataclass
class StageResult:
    """A stage's optimum: values, cost, its Jacobian (for the uncertainties)."""

    names: list[str]
    values: dict[str, float]
    cost: float
    jac: np.ndarray
    n_residuals: int


def fit_stage(prob: Problem, names: list[str], k0: int, k1: int, start: Checkpoint | None,
              max_nfev: int | None = None, fine: bool = False) -> StageResult:
    """Least squares over ``names`` on samples [k0, k1), the replay started at ``start``."""
    masks = prob.channels.masked(k0, k1)
    v0 = dict(prob.values)
    lo, hi = bounds_of(names, v0)
    last: dict[str, np.ndarray] = {}

    def fun(theta: np.ndarray) -> np.ndarray:
        v = values_of(names, theta, v0)
        prob.simulate(v, start, k1)
        last["theta"], last["r"] = theta.copy(), prob.residuals(masks)
        return last["r"]

    def jac(theta: np.ndarray) -> np.ndarray:
        steps = np.array([SPECS[n].step * (FINE_STEP if fine else 1.0) for n in names])
        return forward_jacobian(fun, theta, last, steps, hi)

    sol = least_squares(fun, np.clip(np.zeros(len(names)), lo, hi), jac=jac, bounds=(lo, hi),
                        x_scale=X_SCALE, method="trf", max_nfev=max_nfev, xtol=1e-6, ftol=1e-8)
    v = values_of(names, sol.x, v0)
    prob.values = v
    fun(sol.x)  # leave the offsets at the optimum's
    return StageResult(list(names), v, float(sol.cost), sol.jac, len(sol.fun))


def forward_jacobian(fun, theta: np.ndarray, last: dict[str, np.ndarray], steps: np.ndarray,
                     hi: np.ndarray) -> np.ndarray:
    """Forward differences with the absolute steps ``steps`` in the search coordinates (backward
    next to an upper bound). Steps this large (2-5 % of a value) on purpose: the replay's cost
    has small jumps (rate limits, the chambers' port-pressure limiter, the supply's droop) that
    smaller differences read as slopes; with 0.2 % steps the trust region collapsed far from
    the optimum on a fast valve (cost 3316 against 1466 after the same start with these)."""
    r0 = last["r"] if "theta" in last and np.array_equal(last["theta"], theta) else fun(theta)
    cols = []
    for i, h in enumerate(steps):
        t = theta.copy()
        h = -h if t[i] + h > hi[i] else h
        t[i] += h
        cols.append((fun(t) - r0) / h)
    last["theta"], last["r"] = theta.copy(), r0
    return np.column_stack(cols)


def reweight(prob: Problem, k0: int, k1: int) -> None:
    """Channel weights := the pair residuals' RMS of the current replay over [k0, k1) (floored)."""
    masks = prob.channels.masked(k0, k1)
    prob.residuals(masks)  # the offsets of this replay
    for ch, m in masks.items():
        if m.sum() > 20:
            r = pair_mean(prob.channels.y[ch] - prob.out[:, COLUMN[ch]])[m]
            r = r - (prob.offsets.get(ch, 0.0) if ch != "x" else 0.0)
            floor = NOISE_FLOOR["x" if ch == "x" else "p"]
            prob.channels.sigma[ch] = max(float(np.sqrt(np.mean(r * r))), floor)


DELAY_SCAN = 24  # assumed: delays profiled up to 24 substeps (1.4 m of tubing at 5 kHz; the ring holds 32)
DELAY_REFIT = 3  # the delays refitted further after the scan
DELAY_SCAN_NFEV = 2  # the brief refit at every delay of the scan
PROFILE_WITH = ("area", "spool_hz")  # refitted at each delay of the profile: the spool lag trades with it


AREA_GRID_M2 = np.geomspace(3e-7, 1e-4, 21)  # assumed: flow areas the fit may start from


def start_area(prob: Problem, k1: int) -> dict[float, float]:
    """The flow area to start the pneumatic stage from: the best of ``AREA_GRID_M2`` at the
    other values (the cost in the area is far from quadratic across its decades, and a start
    several times off converged to wrong dead volumes: measured). Returns area -> cost."""
    masks = prob.channels.masked(0, k1)
    costs = {}
    for a in AREA_GRID_M2:
        prob.simulate({**prob.values, "area": float(a)}, None, k1)
        r = prob.residuals(masks)
        costs[float(a)] = 0.5 * float(r @ r)
    prob.values["area"] = min(costs, key=costs.get)
    return costs


def profile_delay(prob: Problem, names: list[str], k1: int, max_nfev: int = 8,
                  delays: range = range(0, DELAY_SCAN + 1), quick: bool = True) -> dict[int, float]:
    """The cost of the pneumatic stage at every whole-substep delay of ``delays``, refitted.
    ``quick``: the flow area and spool cut-off (the spool's lag trades with the delay), briefly
    for every delay, then further for the best ``DELAY_REFIT``; else every parameter of
    ``names`` for ``max_nfev``. Leaves the best delay, refitted, in ``prob``; returns the cost
    of each delay."""
    if quick:
        names = [n for n in names if n in PROFILE_WITH] or names
    start = dict(prob.values)
    costs: dict[int, float] = {}
    for d in delays:
        prob.values = {**start, "delay": float(d)}
        costs[d] = fit_stage(prob, names, 0, k1, None, DELAY_SCAN_NFEV if quick else max_nfev).cost
    if not quick:
        best_d = min(costs, key=costs.get)
        prob.values = {**start, "delay": float(best_d)}
        fit_stage(prob, names, 0, k1, None, max_nfev)
        return costs
    ranked = sorted(costs, key=costs.get)[:DELAY_REFIT]
    best: tuple[float, dict[str, float]] = (math.inf, start)
    for d in ranked:
        prob.values = {**start, "delay": float(d)}
        costs[d] = fit_stage(prob, names, 0, k1, None, max_nfev).cost
        if costs[d] < best[0]:
            best = (costs[d], dict(prob.values))
    prob.values = best[1]
    return costs


def covariance(jac: np.ndarray, r: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """The delete-one-segment jackknife covariance, linearised: with the log's segment g left
    out, Gauss-Newton moves the optimum by d_g = (J^T J - J_g^T J_g)^-1 J_g^T r_g, and
    C = (G - 1) / G sum_g (d_g - mean d)(d_g - mean d)^T over the G segments.

    Why not s^2 (J^T J)^-1, nor the cluster-robust sandwich it replaced: residuals within a
    segment share what the model misses (they are not independent), and with the few free
    segments that inform the friction (some 15) the sandwich understated the spread (recovery
    set 11's viscous slope: an error of 10 % at a standard deviation of 0.8 %; measured,
    docs/identification.md has the coverage now). The jackknife asks how much the answer depends on each segment,
    which is what a segment the model fits worse than the rest moves. A direction the data do
    not see (J^T J singular), or only one segment sees (singular without it), has an infinite
    variance."""
    jtj = jac.T @ jac
    scale = float(np.max(np.abs(np.diag(jtj)))) if jtj.size else 0.0
    flat: list[np.ndarray] = []

    def inverse(a: np.ndarray) -> np.ndarray:
        w, v = np.linalg.eigh(0.5 * (a + a.T))
        ok = w > 1e-13 * scale if scale > 0 else np.zeros(len(w), bool)
        flat.extend(v[:, ~ok].T)
        return (v[:, ok] / w[ok]) @ v[:, ok].T

    inverse(jtj)
    deltas = []
    for g in np.unique(groups):
        jg, rg = jac[groups == g], r[groups == g]
        deltas.append(inverse(jtj - jg.T @ jg) @ (jg.T @ rg))
    d = np.array(deltas).reshape(-1, jac.shape[1])
    n_g = len(d)
    cov = (n_g - 1) / n_g * (d - d.mean(axis=0)).T @ (d - d.mean(axis=0)) if n_g > 1 else np.zeros_like(jtj)
    for f in flat:  # directions the data do not see, or one segment alone sees
        cov = cov + 1e30 * np.outer(f, f)
    return cov


def uncertainty(names: list[str], values: dict[str, float], cov: np.ndarray) -> dict[str, tuple[float, float]]:
    """(standard deviation in the parameter's unit, relative standard deviation) per name."""
    out = {}
    for i, n in enumerate(names):
        sd_theta = math.sqrt(max(cov[i, i], 0.0))
        if SPECS[n].log:
            rel = math.expm1(sd_theta) if sd_theta < 50 else math.inf
            out[n] = (values[n] * rel, rel)
        else:
            sd = sd_theta * SPECS[n].scale
            out[n] = (sd, sd / abs(values[n]) if values[n] else math.inf)
    return out


def is_undetermined(name: str, sd: float, rel: float) -> bool:
    if name == "droop":
        return not sd < UNDETERMINED_DROOP
    return not rel < UNDETERMINED_REL
