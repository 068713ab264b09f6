"""Position PID with an inner force loop (§4.2.1, Fig. 28)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from pneuarm.control.base import Controller, Measurement, PlantInfo, Reference, register
from pneuarm.params import ParamSet, param


@dataclass(frozen=True)
class PositionPIDParams(ParamSet):
    """Position PID -> force reference. Dominant tuning parameter: kp_n_per_m (§4.3.1)."""

    _name: ClassVar[str] = "controller"
    kp_n_per_m: float = param(6000.0, "N/m", "assumed: default tuned here for ~0.1 s rise (§4.2.1); Fig. 32 range 1e3-2e4", 0.0)
    ki_n_per_m_s: float = param(30000.0, "N/(m s)", "assumed: integral gain for zero steady-state error (§4.2.1)", 0.0)
    kd_ns_per_m: float = param(80.0, "N s/m", "assumed: derivative gain (well-damped step)", 0.0)
    derivative_cutoff_hz: float = param(25.0, "Hz", "assumed: first-order filter on the position derivative (§4.2.6)", 0.1)
    force_limit_n: float = param(250.0, "N", "assumed: output limit, near the cylinder's force at 6.5 bar", 0.0, lo_open=True)
    rate_hz: float = param(100.0, "Hz", "§3.3.2: controllers at 100 Hz (100-300 Hz)", 1.0, 5000.0)
    force_loop: str = param("pid", "-", "inner force loop (§4.2.2)", choices=("pid", "iol"))


@register("pid")
class PositionPID(Controller):
    """Position PID on the measured position; integral clamped against windup."""

    output = "force"
    Params = PositionPIDParams
    dominant = "kp_n_per_m"

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        p = self.params
        self.dt = plant.dt_s
        self.integral = 0.0
        self.prev_x = None
        self.dx_filt = 0.0
        self.alpha = 1.0 - math.exp(-2 * math.pi * p.derivative_cutoff_hz * self.dt)

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        p = self.params
        r, r_dot, _ = ref.derivatives(t)
        e = r - y.x_m
        if self.prev_x is None:
            self.prev_x = y.x_m
        self.dx_filt += self.alpha * ((y.x_m - self.prev_x) / self.dt - self.dx_filt)
        self.prev_x = y.x_m
        e_dot = r_dot - self.dx_filt
        f = p.kp_n_per_m * e + p.kd_ns_per_m * e_dot + self.integral
        f_sat = min(max(f, -p.force_limit_n), p.force_limit_n)
        if f == f_sat or (e > 0) != (f > 0):  # conditional integration (anti-windup)
            self.integral += p.ki_n_per_m_s * e * self.dt
            self.integral = min(max(self.integral, -p.force_limit_n), p.force_limit_n)
        return f_sat
