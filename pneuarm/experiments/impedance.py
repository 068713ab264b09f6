"""Output impedance (§4.1.3): chirp disturbance at a held set point, |K + Bs + Ms^2| fit.

Method 1 ("position"): the shaker, PD-controlled in position, drives the cart along
set point + chirp; Z = F_l / X_l from the measured interaction force F_l and the load
displacement X_l = x - r (the H1 estimate with X_l as input). Method 2 ("force"): the shaker is a
force source driving a force chirp; X_l / F_l is estimated with F_l as input and inverted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pneuarm.experiments.base import Result, Setup, make_result
from pneuarm.experiments.fits import fit_impedance
from pneuarm.experiments.registry import register_experiment
from pneuarm.experiments.spectral import (
    FrequencyResponse,
    average_responses,
    frequency_response,
)
from pneuarm.params import ParamSet, param

IMPEDANCE_KEYS = ("stiffness_n_per_m", "damping_ns_per_m", "mass_kg", "fit_range_hz",
                  "fit_rmse_db")


@dataclass(frozen=True)
class ImpedanceParams(ParamSet):
    """Settings of the output-impedance test."""

    _name: ClassVar[str] = "experiment"
    method: str = param("position", "-", "§4.1.3: 'position' = PD shaker position chirp (method 1), 'force' = force chirp (method 2)", choices=("position", "force"))
    f_start_hz: float = param(0.2, "Hz", "assumed: chirp start, below the 0.5 Hz fit start (App. A.2.3)", 0.0, lo_open=True)
    f_end_hz: float = param(12.0, "Hz", "assumed: chirp end, above the 10 Hz largest fit bound", 0.0, lo_open=True)
    chirp_duration_s: float = param(30.0, "s", "assumed: linear chirp length", 1.0)
    settle_s: float = param(1.5, "s", "assumed: reach the set point before the shaker engages", 0.1)
    engage_lead_s: float = param(0.5, "s", "assumed: stinger engaged this long before the chirp starts", 0.0)
    amplitude_scale: float = param(0.25, "-", "assumed: position chirp = operating-point amplitude times this (a 15 Hz chirp at full amplitude would exceed the shaker's force)", 0.0, 1.0, lo_open=True)
    force_amplitude_n: float = param(20.0, "N", "assumed: force-chirp amplitude (method 2)", 0.0, lo_open=True)
    n_trials: int = param(2, "-", "App. A.2.3: trials averaged with coherence^2 weights (Fig. 25: three sweeps)", 1, 10)
    trial_amplitude_step: float = param(0.25, "-", "assumed: trial k uses amplitude (1 - k step)", 0.0, 0.5)
    segment_s: float = param(5.0, "s", "assumed: Welch segment length (0.2 Hz resolution)", 0.5)
    fit_lo_hz: float = param(0.5, "Hz", "App. A.2.3: fits start at 0.5 Hz", 0.0, lo_open=True)
    fit_hi_min_hz: float = param(5.0, "Hz", "§4.1.3: upper bound chosen in 5-10 Hz by best RMSE", 0.0, lo_open=True)
    fit_hi_max_hz: float = param(10.0, "Hz", "§4.1.3: upper bound chosen in 5-10 Hz by best RMSE", 0.0, lo_open=True)

    def _check(self) -> None:
        if not self.f_start_hz < self.fit_lo_hz < self.fit_hi_min_hz <= self.fit_hi_max_hz <= self.f_end_hz:
            raise ValueError("experiment: need f_start_hz < fit_lo_hz < fit_hi_min_hz <= "
                             f"fit_hi_max_hz <= f_end_hz, got {self.f_start_hz}, {self.fit_lo_hz}, "
                             f"{self.fit_hi_min_hz}, {self.fit_hi_max_hz}, {self.f_end_hz}")
        if self.engage_lead_s > self.settle_s:
            raise ValueError(f"experiment.engage_lead_s = {self.engage_lead_s}: longer than settle_s = {self.settle_s}")
        if self.trial_amplitude_step * (self.n_trials - 1) >= 1.0:
            raise ValueError(f"experiment.trial_amplitude_step = {self.trial_amplitude_step}: leaves "
                             f"trial {self.n_trials - 1} without amplitude")


@register_experiment("impedance", ImpedanceParams, IMPEDANCE_KEYS)
def run(setup: Setup, p: ImpedanceParams) -> Result:
    """Hold a set point under a chirp disturbance; fit Z = F_l/X_l (eqs. 25-26, App. A.2.3)."""
    from pneuarm.references import Chirp, Constant
    from pneuarm.sim.events import Shaker
    from pneuarm.sim.loop import simulate

    bias, amp = setup.bias_amplitude_m(p.amplitude_scale)
    t_end = p.settle_s + p.chirp_duration_s
    responses, traces = [], []
    for k in range(p.n_trials):
        scale = 1.0 - k * p.trial_amplitude_step
        if p.method == "position":
            signal = Chirp(bias, scale * amp, p.f_start_hz, p.f_end_hz, p.chirp_duration_s,
                           t0_s=p.settle_s)
        else:
            signal = Chirp(0.0, scale * p.force_amplitude_n, p.f_start_hz, p.f_end_hz,
                           p.chirp_duration_s, t0_s=p.settle_s)
        shaker = Shaker(mode=p.method, signal=signal, engage_s=p.settle_s - p.engage_lead_s)
        trace = simulate(setup.plant(), setup.controller(), Constant(bias), t_end, events=[shaker],
                         seed=setup.seed + k)
        w = trace.window(p.settle_s)
        fs = 1.0 / trace.dt_s
        x_l, f_l = w["x"] - w["x_ref"], w["f_interaction"]
        nperseg = int(round(p.segment_s * fs))
        band = (p.f_start_hz, p.f_end_hz)
        if p.method == "position":
            responses.append(frequency_response(x_l, f_l, fs, nperseg, f_excited_hz=band))
        else:
            admittance = frequency_response(f_l, x_l, fs, nperseg, f_excited_hz=band)
            with np.errstate(divide="ignore", invalid="ignore"):
                responses.append(FrequencyResponse(admittance.f_hz, 1.0 / admittance.h,
                                                   admittance.coherence, admittance.weight))
        traces.append(trace)
    z = average_responses(responses)
    fit = fit_impedance(z.f_hz, z.h, p.fit_lo_hz, (p.fit_hi_min_hz, p.fit_hi_max_hz))
    metrics = dict(
        stiffness_n_per_m=fit.stiffness_n_per_m,
        damping_ns_per_m=fit.damping_ns_per_m,
        mass_kg=fit.mass_kg,
        fit_range_hz=fit.f_hi_hz,
        fit_range_lo_hz=fit.f_lo_hz,
        fit_rmse_db=fit.rmse_db,
        impedance_wn_rad_s=fit.wn_rad_s,
        impedance_zeta=fit.zeta,
    )
    return make_result("impedance", setup, p, metrics, traces, z)
