"""Sine tracking (§4.1.2): RMSE over the second half and the nRMSvE validity check (§4.3.2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pneuarm.experiments.base import Result, Setup, make_result
from pneuarm.experiments.metrics import NRMSVE_BOUND, pressure_stiffness
from pneuarm.experiments.registry import register_experiment
from pneuarm.params import ParamSet, param
from pneuarm.tracking import nrmsve, rmse, second_half


@dataclass(frozen=True)
class SineParams(ParamSet):
    """Settings of the sine-tracking test."""

    _name: ClassVar[str] = "experiment"
    freq_hz: float = param(1.0, "Hz", "§4.1.2: a 1 Hz sine (any frequency may be set)", 0.0, lo_open=True)
    duration_s: float = param(10.0, "s", "assumed: 10 s, RMSE over the last 5 s (Fig. 23 runs 25 s, RMSE from 12.5 s)", 0.5)
    amplitude_scale: float = param(1.0, "-", "assumed: sine amplitude = operating-point amplitude times this", 0.0, 1.0, lo_open=True)
    nrmsve_bound: float = param(NRMSVE_BOUND, "1/s", "§4.3.2: runs above the bound are oscillatory", 0.0, lo_open=True)


@register_experiment("sine", SineParams, ("rmse_mm", "nrmsve", "valid"))
def run(setup: Setup, p: SineParams) -> Result:
    """Track bias + A sin(2 pi f t); RMSE and nRMSvE (eq. 22) over the second half."""
    from pneuarm.references import Sine
    from pneuarm.sim.loop import simulate

    bias, amp = setup.bias_amplitude_m(p.amplitude_scale)
    ref = Sine(bias, amp, p.freq_hz)
    plant = setup.plant()
    trace = simulate(plant, setup.controller(), ref, p.duration_s, seed=setup.seed)
    t, x, v, r = trace["t"], trace["x"], trace["x_dot"], trace["x_ref"]
    w = 2.0 * np.pi * p.freq_hz
    r_dot = amp * w * np.cos(w * t)
    keep = second_half(t)
    # eq. 22 with F_norm = A_ref at 1 Hz (eqs. 23-24); scaled by f_ref / 1 Hz at other
    # frequencies so that the 15.5 bound keeps its meaning relative to the peak velocity
    value = nrmsve(v[keep], r_dot[keep], amp * p.freq_hz)
    err = (x - r)[keep]
    metrics = dict(
        rmse_mm=1e3 * rmse(x[keep], r[keep]),
        nrmsve=value,
        valid=bool(value <= p.nrmsve_bound),
        max_error_mm=1e3 * float(np.max(np.abs(err))),
        # eq. 30 from the chamber pressures, mean over the second half (§4.1.5)
        pressure_stiffness_n_per_m=float(np.mean(pressure_stiffness(
            x[keep], trace["x_p_a"][keep], trace["x_p_b"][keep], plant.const))),
    )
    return make_result("sine", setup, p, metrics, [trace])
