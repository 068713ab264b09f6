"""The testbed's sensors and control state, for its Python ``measure`` and in compiled code.

The cart is the piston (one axis, unit moment arm, no gravity along the rail); the force
sensor reads the stinger (§3.3: its spring and damper, 0 while it is disengaged). What the
Python ticks and the compiled ticks (pneuarm.sim.compiled) read is the same code
(``register_jitable``) on the same arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from pneuarm.plants.kernel import control_state
from pneuarm.plants.sensing import (
    S_FORCE_NOISE,
    S_POSITION_QUANTUM,
    S_PRESSURE_CUTOFF,
    S_PRESSURE_OFFSET,
    S_VELOCITY,
    Sensing,
    gauss,
    measure_axes,
    noisy_position,
    noisy_pressures,
    put_measurement,
    read_pressures,
    read_velocity,
)
from pneuarm.pneumatics.cylinder import STATE_P_A, STATE_P_B


class CartReadout(NamedTuple):
    """The cart's sensors (``Sensing``), its qpos and dof addresses, and the stinger: its
    tendon, the model's tendon springs (views: live), whether it is engaged, the data's
    tendon lengths and velocities."""

    sensing: Sensing
    q_cart: int
    v_cart: int
    tendon: int
    stiffness: np.ndarray
    lengthspring: np.ndarray
    damping: np.ndarray
    engaged: np.ndarray  # (1,) bool
    ten_length: np.ndarray
    ten_velocity: np.ndarray


@register_jitable
def stinger_force(r) -> float:
    """Force of the stinger on the cart along +x (the force sensor of §3.3)."""
    if not r.engaged[0]:
        return 0.0
    t = r.tendon
    stretch = r.ten_length[t] - r.lengthspring[t, 0]
    return r.stiffness[t] * stretch + r.damping[t] * r.ten_velocity[t]


@register_jitable
def cart_measure(r, kernel, t, rng, y) -> None:
    """``Testbed.measure``: the cart's position, pressures and stinger force with the
    configured sensors (transducers, then noise: position, pressures, force; then the A/D
    steps), the differentiated velocity (NaN: none)."""
    s = r.sensing
    par = s.par
    x = kernel.qpos[r.q_cart]
    p_a, p_b = kernel.states[0, STATE_P_A], kernel.states[0, STATE_P_B]
    f = stinger_force(r)
    if par[S_PRESSURE_OFFSET] or par[S_PRESSURE_CUTOFF]:
        p_a, p_b = read_pressures(s, 0, t, p_a, p_b)
    x = noisy_position(s, rng, x, 1.0)
    p_a, p_b = noisy_pressures(s, rng, p_a, p_b)
    if par[S_FORCE_NOISE]:
        f += par[S_FORCE_NOISE] * gauss(rng)
    q = par[S_POSITION_QUANTUM]
    if q:
        x = q * round(x / q)
    v = read_velocity(s, 0, t, x) if par[S_VELOCITY] else math.nan
    put_measurement(y[0], x, p_a, p_b, f, v)


@register_jitable
def cart_control_state(r, kernel, cs) -> bool:
    """``Testbed.control_state``: the cart's position and velocity (the differentiated
    measurement with that option), unit moment arm, no gravity."""
    x = kernel.qpos[r.q_cart]
    v = r.sensing.v[0] if r.sensing.par[S_VELOCITY] else kernel.qvel[r.v_cart]
    cs[0, 0], cs[1, 0], cs[2, 0], cs[3, 0] = x, v, 1.0, 0.0
    return math.isfinite(kernel.states.sum() + x)


@measure_axes.register(CartReadout)
@njit(cache=True)
def _measure(r, kernel, t, rng, y) -> None:
    cart_measure(r, kernel, t, rng, y)


@control_state.register(CartReadout)
@njit(cache=True)
def _control_state(r, kernel, cs) -> bool:
    return cart_control_state(r, kernel, cs)
