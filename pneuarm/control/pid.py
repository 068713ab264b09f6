"""Position PID with an inner force loop (§4.2.1, Fig. 28)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
from numba import njit

from pneuarm.control.base import (
    CompiledStep,
    Controller,
    Measurement,
    PlantInfo,
    Reference,
    compiled_step,
    register,
)
from pneuarm.params import ParamSet, param
from pneuarm.signals import Y_CMD, Y_R, Y_RD, Y_X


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


# PositionPID's gains (``gains``) and state (``state``) as arrays: the Python step and the
# compiled loop's controller ticks (pneuarm.sim.compiled) run the same compiled function
G_KP, G_KI, G_KD, G_ALPHA, G_DT, G_LIMIT = range(6)
Z_INTEGRAL, Z_PREV_X, Z_DX = range(3)  # Z_PREV_X: NaN before the first step


@njit(cache=True)
def position_pid_step(g, z, r, r_dot, x) -> float:
    """One step of the position PID on the position ``x`` against the reference ``r`` (rate
    ``r_dot``): the force reference, saturated; ``z`` is updated in place. The derivative is
    the filtered difference of the measured position; the integral is clamped and
    integrates conditionally (anti-windup)."""
    e = r - x
    if math.isnan(z[Z_PREV_X]):
        z[Z_PREV_X] = x
    z[Z_DX] += g[G_ALPHA] * ((x - z[Z_PREV_X]) / g[G_DT] - z[Z_DX])
    z[Z_PREV_X] = x
    e_dot = r_dot - z[Z_DX]
    f = g[G_KP] * e + g[G_KD] * e_dot + z[Z_INTEGRAL]
    lim = g[G_LIMIT]
    f_sat = min(max(f, -lim), lim)
    if f == f_sat or (e > 0) != (f > 0):  # conditional integration (anti-windup)
        z[Z_INTEGRAL] = min(max(z[Z_INTEGRAL] + g[G_KI] * e * g[G_DT], -lim), lim)
    return f_sat


class PIDData(NamedTuple):
    """The compiled step's record: the gains and the state, shared with the Python step."""

    gains: np.ndarray
    state: np.ndarray


@compiled_step.register(PIDData)
@njit(cache=True)
def pid_compiled_step(data, y, row) -> int:
    """``PositionPID.step`` in the compiled ticks (pneuarm.control.base.compiled_step)."""
    y[Y_CMD] = position_pid_step(data.gains, data.state, y[Y_R], y[Y_RD], y[Y_X])
    return 0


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
        alpha = 1.0 - math.exp(-2 * math.pi * p.derivative_cutoff_hz * self.dt)
        self.gains = np.array([p.kp_n_per_m, p.ki_n_per_m_s, p.kd_ns_per_m, alpha, self.dt,
                               p.force_limit_n])
        self.state = np.array([0.0, math.nan, 0.0])
        self._compiled = CompiledStep(PIDData(self.gains, self.state))

    def update_params(self, **changes: Any) -> None:
        """New gains during a run; the integral and the derivative filter are kept."""
        state = self.state.copy()
        self.params = self.params.replace(**changes)
        self.reset(self.plant)
        self.state[:] = state

    def compiled_step(self) -> CompiledStep:
        return self._compiled

    integral = property(lambda self: float(self.state[Z_INTEGRAL]), doc="integral term, N")
    dx_filt = property(lambda self: float(self.state[Z_DX]), doc="filtered velocity, m/s")

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        r, r_dot, _ = ref.derivatives(t)
        return position_pid_step(self.gains, self.state, r, r_dot, y.x_m)
