"""Closed-loop bandwidth (§4.1.1): chirp references, averaged Y/R, the +-3 dB crossing."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pneuarm.experiments.base import Result, Setup, make_result
from pneuarm.experiments.fits import bandwidth
from pneuarm.experiments.registry import register_experiment
from pneuarm.experiments.spectral import average_responses, frequency_response
from pneuarm.params import ParamSet, param
from pneuarm.tracking import rmse


@dataclass(frozen=True)
class BandwidthParams(ParamSet):
    """Settings of the bandwidth test."""

    _name: ClassVar[str] = "experiment"
    f_start_hz: float = param(0.2, "Hz", "assumed: chirp start, below every bandwidth of §4.3.3", 0.0, lo_open=True)
    f_end_hz: float = param(15.0, "Hz", "assumed: chirp end, above the 4-10 Hz bandwidths of §4.3.3", 0.0, lo_open=True)
    chirp_duration_s: float = param(30.0, "s", "assumed: linear chirp length (~0.5 Hz/s)", 1.0)
    settle_s: float = param(1.0, "s", "assumed: hold at the bias before the chirp", 0.0)
    amplitude_scale: float = param(0.5, "-", "assumed: chirp amplitude = operating-point amplitude times this (keeps a 15 Hz chirp near the cylinder's force limit)", 0.0, 1.0, lo_open=True)
    n_trials: int = param(2, "-", "App. A.2.1: trials averaged with coherence^2 weights", 1, 10)
    trial_amplitude_step: float = param(0.25, "-", "assumed: trial k uses amplitude (1 - k step) (several sweeps, §4.1.1)", 0.0, 0.5)
    segment_s: float = param(5.0, "s", "assumed: Welch segment length (0.2 Hz resolution)", 0.5)
    band_db: float = param(3.0, "dB", "§4.1.1: bandwidth where |Y/R| leaves [-3, +3] dB", 0.0, lo_open=True)

    def _check(self) -> None:
        if self.f_end_hz <= self.f_start_hz:
            raise ValueError(f"experiment.f_end_hz = {self.f_end_hz}: must exceed f_start_hz = {self.f_start_hz}")
        if self.segment_s > self.chirp_duration_s:
            raise ValueError(f"experiment.segment_s = {self.segment_s}: longer than the chirp ({self.chirp_duration_s} s)")
        if self.trial_amplitude_step * (self.n_trials - 1) >= 1.0:
            raise ValueError(f"experiment.trial_amplitude_step = {self.trial_amplitude_step}: leaves "
                             f"trial {self.n_trials - 1} without amplitude")


@register_experiment("bandwidth", BandwidthParams, ("bandwidth_hz",))
def run(setup: Setup, p: BandwidthParams) -> Result:
    """Position chirps as references; bandwidth of the averaged Y/R (App. A.1-A.2.2)."""
    from pneuarm.references import Chirp
    from pneuarm.sim.loop import simulate

    bias, amp = setup.bias_amplitude_m(p.amplitude_scale)
    responses, traces, errors = [], [], []
    for k in range(p.n_trials):
        ref = Chirp(bias, amp * (1.0 - k * p.trial_amplitude_step), p.f_start_hz, p.f_end_hz,
                    p.chirp_duration_s, t0_s=p.settle_s)
        trace = simulate(setup.plant(), setup.controller(), ref, p.settle_s + p.chirp_duration_s,
                         seed=setup.seed + k)
        w = trace.window(p.settle_s)
        fs = 1.0 / trace.dt_s
        responses.append(frequency_response(w["x_ref"], w["x"], fs, int(round(p.segment_s * fs)),
                                            f_excited_hz=(p.f_start_hz, p.f_end_hz)))
        errors.append(rmse(w["x"], w["x_ref"]))
        traces.append(trace)
    avg = average_responses(responses)
    bw = bandwidth(avg.f_hz, avg.h, (p.f_start_hz, p.f_end_hz), p.band_db)
    band = (avg.f_hz >= p.f_start_hz) & (avg.f_hz <= p.f_end_hz) & (avg.weight > 0)
    metrics = dict(
        bandwidth_hz=bw.hz,
        bandwidth_crossed=bw.crossed,
        bandwidth_direction=bw.direction,
        chirp_rmse_mm=1e3 * float(np.mean(errors)),
        chirp_mean_coherence=float(np.mean(avg.coherence[band])),
    )
    return make_result("bandwidth", setup, p, metrics, traces, avg)
