"""Inner force loops: net pressure force -> valve voltage (§4.2.1-4.2.2).

A force loop runs at the plant's fast rate (1 kHz by default), between the position
controller's ticks, and turns a force reference into a valve voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from pneuarm.control.base import Measurement, PlantInfo
from pneuarm.params import ParamSet, param
from pneuarm.pneumatics.cylinder import actuator_const, force_rate_terms, pneumatic_force
from pneuarm.pneumatics.valve import voltage_for_area


@dataclass(frozen=True)
class ForcePIDParams(ParamSet):
    """PID on net pressure force (§4.2.1), acting through the valve inverse A_eq -> u."""

    _name: ClassVar[str] = "force_loop"
    bandwidth_hz: float = param(45.0, "Hz", "App. B.2: the force loop behaves like w_n = 2 pi 45 rad/s, zeta = 0.5; P gain = 2 pi f / (dF/dA_eq) at mid-stroke gives exactly that with the 45 Hz spool", 0.1, 500.0)
    integral_hz: float = param(3.0, "Hz", "assumed: integral corner, removes the underlap/leak offset without eroding the phase margin", 0.0, 100.0)
    derivative_s: float = param(0.0, "s", "assumed: no derivative (pressure derivative is noisy)", 0.0, 1.0)
    area_limit_fraction: float = param(1.0, "-", "fraction of the valve's max |A_eq| the loop may command", 0.0, 1.0, lo_open=True)


class ForceLoop:
    """Interface: ``reset(plant, dt)``; ``step(f_ref_n, y) -> valve voltage``."""

    def reset(self, plant: PlantInfo, dt_s: float) -> None:
        raise NotImplementedError

    def step(self, f_ref_n: float, y: Measurement) -> float:
        raise NotImplementedError

    def compiled(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(gains, state) if the compiled ticks can step this loop (``force_pid_step``), else
        None (the axis's ticks run in Python)."""
        return None


class ForcePID(ForceLoop):
    """PID on net pressure force with anti-windup by back-calculation at the area limit."""

    def __init__(self, params: ForcePIDParams | None = None) -> None:
        self.params = params or ForcePIDParams()

    def reset(self, plant: PlantInfo, dt_s: float) -> None:
        c = actuator_const(plant.actuator)
        self.c, self.dt = c, dt_s
        x_mid = 0.5 * c.stroke
        p_mid = 0.5 * (c.p_s + c.p_e)
        p_a = (p_mid * c.area_b + c.p_atm * (c.area_a - c.area_b)) / c.area_a
        g_ext, _ = force_rate_terms(x_mid, 0.0, p_a, p_mid, c, True)
        g_ret, _ = force_rate_terms(x_mid, 0.0, p_a, p_mid, c, False)
        gain = 0.5 * (g_ext + g_ret)  # N/s per m^2 of A_eq
        p = self.params
        kp = 2 * math.pi * p.bandwidth_hz / gain  # m^2 per N
        # the gains and the loop's state as arrays: the compiled 1 kHz loop
        # (pneuarm.plants.kernel.run_ticks) steps the same state as ``step``
        self.gains = np.array([kp, kp * 2 * math.pi * p.integral_hz, kp * p.derivative_s,
                               p.area_limit_fraction * c.a_max, dt_s, c.area_a, c.area_b,
                               c.p_atm, c.u_off, c.u_min, c.u_max, c.a_max])
        self.state = np.zeros(3)  # integral (m^2), previous error (N), commanded area (m^2)

    @property
    def area(self) -> float:
        """The signed valve area last commanded (m^2)."""
        return float(self.state[2])

    def force_of(self, y: Measurement) -> float:
        """Net pressure force from the two pressure sensors (eq. 9 without friction)."""
        return pneumatic_force.py_func(y.p_a_pa, y.p_b_pa, self.c)  # (without numba's dispatch)

    def step(self, f_ref_n: float, y: Measurement) -> float:
        return force_pid_step(self.gains, self.state, f_ref_n, y.p_a_pa, y.p_b_pa)

    def compiled(self) -> tuple[np.ndarray, np.ndarray]:
        """The gains and state the compiled ticks step with ``force_pid_step``."""
        return self.gains, self.state


# ForcePID's gains: PID, the area limit, the period, eq. 9's areas and atmosphere, the valve
(G_KP, G_KI, G_KD, G_A_LIM, G_DT, G_AREA_A, G_AREA_B, G_P_ATM, G_U_OFF, G_U_MIN, G_U_MAX,
 G_A_MAX) = range(12)  # inverse's offset, range and area


@njit(cache=True)
def force_pid_step(g, z, f_ref, p_a, p_b) -> float:
    """One PID step on force, compiled (it runs at 1 kHz per cylinder): gains ``g`` (``G_*``),
    state ``z`` = (integral, previous error, commanded area) updated in place. Returns the
    valve voltage."""
    area_a, area_b = g[G_AREA_A], g[G_AREA_B]
    e = f_ref - (p_a * area_a - p_b * area_b - g[G_P_ATM] * (area_a - area_b))  # eq. 9
    a = g[G_KP] * e + z[0] + g[G_KD] * (e - z[1]) / g[G_DT]
    a_lim = g[G_A_LIM]
    a_sat = min(max(a, -a_lim), a_lim)
    # back-calculation: the integrator only accumulates what the valve can deliver
    z[0] += g[G_KI] * e * g[G_DT] + (a_sat - a) * 0.5
    z[1], z[2] = e, a_sat
    return voltage_for_area(a_sat, g[G_U_OFF], g[G_U_MIN], g[G_U_MAX], g[G_A_MAX])


def make_force_loop(kind: str, overrides: dict | None = None) -> ForceLoop:
    """A force loop by name (``pid``; ``iol`` where registered)."""
    loops = force_loops()
    if kind not in loops:
        raise ValueError(f"controller.force_loop = {kind!r}: must be one of {sorted(loops)}")
    cls, params_cls = loops[kind]
    return cls(params_cls().with_overrides(overrides or {}, prefix="force_loop"))


_LOOPS: dict[str, tuple[type, type]] = {"pid": (ForcePID, ForcePIDParams)}


def register_force_loop(name: str, cls: type, params_cls: type) -> None:
    """Add a force loop (e.g. input-output linearisation) selectable by name."""
    _LOOPS[name] = (cls, params_cls)


def force_loops() -> dict[str, tuple[type, type]]:
    return dict(_LOOPS)
