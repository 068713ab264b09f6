"""Friction compensation on a generic force-lag plant (§5.4.1.2, eq. 93, Fig. 43).

The plant of eq. 93 is a mass driven by a force that follows its reference with the rate
``β0``::

    ẋ1 = x2,   ẋ2 = (F + F_f(x2)) / m,   Ḟ = Ḟ_d - β0 (F - F_d)

with the Stribeck-tanh friction F_f of eq. 12. The reference F_d comes from a controller at a
fixed rate and is held between samples (zero-order hold), so Ḟ_d = 0 inside every period and
the force is the first-order lag ``F(s) = F_d(s) / (s/β0 + 1)`` of the analysis in §5.4.1.1
(τ = 1/β0, eq. 89). Small β0 is a slow actuator.

One tracking MPC (:class:`pneuarm.control.condensed_qp.CondensedMPC`, velocity form with integral
error, eqs. 73-74) on the exact ZOH model of this plant is run with three compensations, the
friction model of the controller being the plant's own (the best case the thesis describes):

- ``none``: friction is an unmodelled disturbance, left to the integral action;
- ``additive``: ``F_d,act = F_d - F_f(x2)`` with the instantaneous velocity (eq. 94);
- ``cascaded``: a first solve predicts the velocities over the horizon, the friction model
  turns them into the disturbance sequence D_k, a second solve uses it (eq. 77).

The plant is integrated at ``sim_dt_s`` with the force lag solved exactly over each substep
and the velocity updated linearly implicitly in the (very stiff, k_tanh) friction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pneuarm.control.condensed_qp import CondensedMPC, QPSettings, StageConstraint
from pneuarm.control.linear_models import tracking_model
from pneuarm.params import ActuatorParams, FrictionParams, ParamSet, param
from pneuarm.pneumatics.cylinder import actuator_const, friction_force, friction_slope

COMPENSATIONS = ("none", "additive", "cascaded")


@dataclass(frozen=True)
class GenericPlantParams(ParamSet):
    """Plant, reference and MPC of the generic friction-compensation study (§5.4.1.2)."""

    _name: ClassVar[str] = "generic"
    beta0_per_s: float = param(30.0, "1/s", "eq. 93: force-loop rate β0 (assumed: the thesis gives no values; the study uses 200, 30, 5)", 0.0, lo_open=True)
    mass_kg: float = param(3.0, "kg", "App. B.2: moving mass of the testbed cart", 0.0, lo_open=True)
    friction_fit: str = param("older", "-", "§3.2.2: Stribeck-tanh fit, 'older' (F_S 20 N, F_C 13.3 N) or 'current' (5.3 N), or 'none' (frictionless check); assumed: the larger stiction makes the effect visible", choices=("older", "current", "none"))
    amplitude_m: float = param(0.01, "m", "assumed: 10 mm sine, like the testbed's 1 Hz test (§4.1.2)", 0.0, lo_open=True)
    frequency_hz: float = param(1.0, "Hz", "§4.1.2: 1 Hz sine", 0.0, lo_open=True)
    duration_s: float = param(4.0, "s", "assumed: RMSE over the second half, as the sine test", 0.5)
    rate_hz: float = param(100.0, "Hz", "§5.3.5.2: MPC at 100 Hz", 1.0, 2000.0)
    horizon: int = param(20, "steps", "assumed: 200 ms, near the 15 steps of eq. 75 but longer than the slowest lag's settling", 1, 200)
    q_pos: float = param(1.0e6, "1/m^2", "assumed: position-error weight (1 mm error ~ 1 cost unit)", 0.0, lo_open=True)
    q_int: float = param(1.0e5, "1/(m s)^2", "assumed: integral-error weight (removes the residual friction bias)", 0.0)
    r_du: float = param(1.0e-4, "1/N^2", "assumed: small Δu weight keeping the QP well conditioned", 0.0, lo_open=True)
    du_max_n: float = param(100.0, "N/step", "assumed: generous rate limit (this study has no compliance bounds)", 0.0, lo_open=True)
    f_max_n: float = param(300.0, "N", "assumed: force limit near the cylinder's force at 6.5 bar", 0.0, lo_open=True)
    sim_dt_s: float = param(1.0e-4, "s", "assumed: plant substep (10 kHz)", 1e-6, 1e-3)

    def _check(self) -> None:
        if self.sim_dt_s * self.rate_hz > 1.0 + 1e-9:
            raise ValueError(f"generic.sim_dt_s = {self.sim_dt_s}: must not exceed the control period 1/{self.rate_hz} s")


@dataclass(frozen=True)
class GenericResult:
    """Time series (at the control rate) and metrics of one run."""

    t_s: np.ndarray
    x_m: np.ndarray
    r_m: np.ndarray
    f_d_n: np.ndarray  # force reference applied (with any compensation)
    friction_n: np.ndarray  # friction on the cart at the sample instants
    rmse_mm: float  # second half
    max_error_mm: float  # second half


def friction_const(p: GenericPlantParams):
    """Flattened Stribeck-tanh constants (eq. 12) of the chosen fit, for the numba kernels."""
    fric = {"older": FrictionParams.older_fit(), "current": FrictionParams(),
            "none": FrictionParams(f_static_n=0.0, f_coulomb_n=0.0, c_viscous_kg_per_s=0.0)}
    return actuator_const(ActuatorParams(friction=fric[p.friction_fit]))


def plant_step(x: float, v: float, f: float, f_d: float, h: float, n_sub: int, lag: float,
               mass_kg: float, c) -> tuple[float, float, float]:
    """Advance eq. 93 by ``n_sub`` substeps of ``h`` with F_d held (``lag = exp(-β0 h)``).

    The force lag is solved exactly, the velocity linearly implicitly in the friction (whose
    slope k_tanh F_S makes explicit steps unstable), the position by the new velocity.
    """
    for _ in range(n_sub):
        f_new = f_d + (f - f_d) * lag
        f_mid = 0.5 * (f + f_new)
        slope = friction_slope(v, c)
        v_new = v + h * (f_mid - friction_force(v, c)) / mass_kg / (1.0 + h * slope / mass_kg)
        x += 0.5 * h * (v + v_new)
        v = v_new
        f = f_new
    return x, v, f


def plant_model(p: GenericPlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous A, B (input F_d), E (friction force) of eq. 93 with F_d held (ZOH)."""
    a = np.array([[0.0, 1.0, 0.0],
                  [0.0, 0.0, 1.0 / p.mass_kg],
                  [0.0, 0.0, -p.beta0_per_s]])
    b = np.array([[0.0], [0.0], [p.beta0_per_s]])
    e = np.array([[0.0], [1.0 / p.mass_kg], [0.0]])
    return a, b, e


def simulate_generic(compensation: str, p: GenericPlantParams | None = None) -> GenericResult:
    """Track ``A sin(2π f t)`` on the eq. 93 plant with one friction compensation (§5.4.1.2).

    Parameters
    ----------
    compensation : "none", "additive" or "cascaded".
    p : plant, reference and MPC settings (defaults: :class:`GenericPlantParams`).
    """
    if compensation not in COMPENSATIONS:
        raise ValueError(f"compensation = {compensation!r}: must be one of {list(COMPENSATIONS)}")
    p = p or GenericPlantParams()
    c = friction_const(p)
    dt = 1.0 / p.rate_hz
    n_sub = max(1, round(dt / p.sim_dt_s))
    h = dt / n_sub
    lag = math.exp(-p.beta0_per_s * h)
    lag_dt = math.exp(-p.beta0_per_s * dt)
    mdl = tracking_model(*plant_model(p), dt)
    nz, n = mdl.nz, p.horizon
    c_out = np.zeros((2, nz))
    c_out[0, 0], c_out[1, mdl.i_int] = 1.0, 1.0
    f_u = np.eye(nz)[mdl.i_u][None, :]
    force = StageConstraint("force", f_u, np.ones((1, 1)), np.arange(n), soft=True)
    qp = CondensedMPC(mdl.a, mdl.b, c_out, np.diag([p.q_pos, p.q_int]), np.array([[p.r_du]]),
                      n, -p.du_max_n, p.du_max_n, [force],
                      settings=QPSettings(eps_abs=1e-8, eps_rel=1e-9, max_iter=100,
                                          hessian_reg=1e-10))  # R > 0: definite without more
    force.lo[:], force.hi[:] = -p.f_max_n, p.f_max_n
    n_steps = round(p.duration_s * p.rate_hz)
    w = 2.0 * math.pi * p.frequency_hz

    def ref(t: np.ndarray | float) -> np.ndarray | float:
        return p.amplitude_m * np.sin(w * np.asarray(t))

    x = f = 0.0
    v = p.amplitude_m * w  # start on the reference trajectory (x = r, v = ṙ)
    e_int = u_prev = comp_lag = 0.0
    d = np.zeros((n, nz))
    out = {k: np.zeros(n_steps) for k in ("t", "x", "r", "fd", "fric")}
    for k in range(n_steps):
        t = k * dt
        r_seq = ref(t + dt * np.arange(n + 1))
        e_int += dt * (float(r_seq[0]) - x)
        # The MPC's force state: the part of F due to its own input (additive: the lagged
        # compensation is assumed to cancel friction and is taken out; §5.4.2).
        z0 = np.array([x, v, f - comp_lag, e_int, u_prev])
        d[:] = 0.0
        d[:, mdl.i_int] = mdl.e_ref[mdl.i_int] * r_seq[:n]
        y_ref = np.column_stack([r_seq[1:], np.zeros(n)])
        if compensation == "cascaded":  # eq. 77: D_k from the first solve's velocities
            qp.build(z0, d, y_ref)
            v_pred = qp.z[:n, 1] if qp.solve() else np.full(n, v)
            d_fric = np.array([-friction_force(float(vi), c) for vi in v_pred])
            d += np.outer(d_fric, mdl.e_dist[:, 0])
        qp.build(z0, d, y_ref)
        dv = float(qp.v[0, 0]) if qp.solve() else 0.0
        u_prev = min(max(u_prev + dv, -p.f_max_n), p.f_max_n)
        comp = friction_force(v, c) if compensation == "additive" else 0.0  # eq. 94
        f_d = min(max(u_prev + comp, -p.f_max_n), p.f_max_n)
        comp = f_d - u_prev
        comp_lag = lag_dt * comp_lag + (1.0 - lag_dt) * comp
        out["t"][k], out["x"][k], out["r"][k] = t, x, float(r_seq[0])
        out["fd"][k], out["fric"][k] = f_d, -friction_force(v, c)
        x, v, f = plant_step(x, v, f, f_d, h, n_sub, lag, p.mass_kg, c)
    half = out["t"] >= 0.5 * p.duration_s
    err = out["x"][half] - out["r"][half]
    return GenericResult(t_s=out["t"], x_m=out["x"], r_m=out["r"], f_d_n=out["fd"],
                         friction_n=out["fric"], rmse_mm=1e3 * float(np.sqrt(np.mean(err**2))),
                         max_error_mm=1e3 * float(np.max(np.abs(err))))


def compare_compensations(beta0_values: tuple[float, ...] = (200.0, 30.0, 5.0),
                          p: GenericPlantParams | None = None) -> dict[float, dict[str, GenericResult]]:
    """Every compensation at every β0 (Fig. 43): ``{β0: {compensation: result}}``."""
    p = p or GenericPlantParams()
    return {b: {comp: simulate_generic(comp, p.replace(beta0_per_s=b)) for comp in COMPENSATIONS}
            for b in beta0_values}


def plot_comparison(results: dict[float, dict[str, GenericResult]], out_png: str) -> None:
    """Tracking error per β0 and compensation (the left column of Fig. 43) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneuarm.figure import save_figure

    fig, axes = plt.subplots(len(results), 1, figsize=(7, 2.2 * len(results) + 0.6), dpi=80,
                             sharex=True)
    for ax, (beta0, runs) in zip(np.atleast_1d(axes), results.items()):
        for comp, res in runs.items():
            ax.plot(res.t_s, 1e3 * (res.x_m - res.r_m), lw=0.9,
                    label=f"{comp} (RMSE {res.rmse_mm:.2f} mm)")
        ax.set_ylabel("error x - r (mm)")
        ax.set_title(f"force lag rate β0 = {beta0:g} 1/s", fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(title="friction compensation", title_fontsize=7, fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.suptitle("§5.4.1.2, Fig. 43: tracking error of one MPC on the generic plant (eq. 93)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out_png)


__all__ = ["GenericPlantParams", "GenericResult", "COMPENSATIONS", "plant_model",
           "friction_const", "plant_step", "simulate_generic", "compare_compensations", "plot_comparison"]
