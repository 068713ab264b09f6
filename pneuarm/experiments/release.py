"""Steady disturbance & release (§4.1.4, Fig. 27): push, hold, release, return to the set point.

The controller holds a set point; the PD-controlled shaker engages and pushes the cart along a
square-acceleration profile (smooth position and velocity, §4.1.4) to set point + d, holds it,
then the stinger is released and the cart returns on its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pneuarm.experiments.base import Result, Setup, make_result
from pneuarm.experiments.metrics import release_response
from pneuarm.experiments.registry import register_experiment
from pneuarm.params import ParamSet, param

RELEASE_KEYS = ("interaction_force_n", "max_interaction_force_n", "max_perturbation_mm",
                "perturbation_stiffness_n_per_m", "overshoot_mm", "settling_time_s",
                "steady_state_error_mm", "post_release_rmse_mm")


@dataclass(frozen=True)
class ReleaseParams(ParamSet):
    """Settings of the disturbance-and-release test."""

    _name: ClassVar[str] = "experiment"
    settle_s: float = param(1.0, "s", "assumed: reach the set point before the push ('standard initialization period', §4.1.4)", 0.1)
    push_s: float = param(0.5, "s", "assumed: duration of the square-acceleration push", 0.01)
    hold_s: float = param(2.0, "s", "assumed: hold at the disturbed position", 0.1)
    post_s: float = param(3.0, "s", "assumed: observation after release", 0.5)
    push_m: float = param(0.01 * 0.0254, "m", "App. A.4.3: the shaker perturbs the set point by 0.01 in, towards the centre of the stroke", 0.0, 0.02, lo_open=True)
    hold_average_from: float = param(0.5, "-", "assumed: interaction force averaged over the hold's last (1 - this) fraction", 0.0, 0.95)
    final_window_s: float = param(0.5, "s", "assumed: final window for the steady-state error", 0.05)
    settle_band_fraction: float = param(0.05, "-", "assumed: settling band as a fraction of the release offset", 0.0, 1.0, lo_open=True)
    settle_band_min_m: float = param(1e-4, "m", "assumed: settling band floor (0.1 mm)", 0.0)

    def _check(self) -> None:
        if self.final_window_s >= self.post_s:
            raise ValueError(f"experiment.final_window_s = {self.final_window_s}: must be shorter than post_s = {self.post_s}")


@register_experiment("release", ReleaseParams, RELEASE_KEYS)
def run(setup: Setup, p: ReleaseParams) -> Result:
    """Push the held cart with the shaker, hold, release; force and return metrics (§4.1.4)."""
    from pneuarm.references import Constant, smooth_step
    from pneuarm.sim.events import Shaker
    from pneuarm.sim.loop import simulate

    bias, _ = setup.bias_amplitude_m(1.0)
    d = p.push_m
    lo, hi = setup.range_m()
    direction = 1.0 if bias <= 0.5 * (lo + hi) else -1.0  # push towards the centre
    t_push, t_release = p.settle_s, p.settle_s + p.push_s + p.hold_s

    def disturbance(t: float) -> float:
        return bias + direction * d * smooth_step(t, t_push, p.push_s)

    shaker = Shaker(mode="position", signal=disturbance, engage_s=t_push, release_s=t_release)
    trace = simulate(setup.plant(), setup.controller(), Constant(bias), t_release + p.post_s,
                     events=[shaker], seed=setup.seed)
    t, x, r, f = trace["t"], trace["x"], trace["x_ref"], trace["f_interaction"]
    e = x - r
    t_hold = t_push + p.push_s + p.hold_average_from * p.hold_s
    hold = (t >= t_hold) & (t < t_release)
    before = t < t_release
    force_hold = float(np.mean(direction * f[hold]))
    disp_hold = float(np.mean(direction * e[hold]))
    resp = release_response(t, x, r, t_release, direction, p.final_window_s,
                            p.settle_band_fraction, p.settle_band_min_m)
    metrics = dict(
        interaction_force_n=force_hold,
        max_interaction_force_n=float(np.max(np.abs(f[before]))),
        max_perturbation_mm=1e3 * float(np.max(np.abs(e[before]))),
        perturbation_stiffness_n_per_m=force_hold / disp_hold if disp_hold > 0 else float("nan"),
        hold_displacement_mm=1e3 * disp_hold,
        overshoot_mm=1e3 * resp.overshoot,
        settling_time_s=resp.settling_time_s,
        settled=resp.settled,
        steady_state_error_mm=1e3 * resp.steady_state_error,
        post_release_rmse_mm=1e3 * resp.rmse,
    )
    return make_result("release", setup, p, metrics, [trace])
