"""A custom robot's sensors, for its Python ``measure`` and in compiled code.

Per axis its position (rad on a hinge, m on a slide), its cylinder's two pressures and, with
that option, the differentiated velocity. The potentiometer reads the cylinder's stroke: the
position noise and the A/D step act on the stroke and reach the axis through MuJoCo's moment
arm (d stroke / d q, from the actuator's moment). What the Python ticks and the compiled ticks
(pneuarm.sim.compiled) read is the same code (``register_jitable``) on the same arrays. (Its
control state, MuJoCo's gravity loads, is Python's: its controllers step in Python.)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from pneuarm.plants.sensing import (
    S_POSITION_NOISE,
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


class CylinderReadout(NamedTuple):
    """The robot's sensors (``Sensing``); per axis its joint's qpos and dof addresses and its
    motor's actuator id; the data's sparse actuator moments (row address, row length, columns,
    values: views)."""

    sensing: Sensing
    qadr: np.ndarray
    dadr: np.ndarray
    aadr: np.ndarray
    rowadr: np.ndarray
    rownnz: np.ndarray
    colind: np.ndarray
    moment: np.ndarray


@register_jitable
def moment_arm(r, i) -> float:
    """Axis ``i``'s moment arm d stroke / d q now (MuJoCo's actuator moment on its dof)."""
    a, k = r.aadr[i], r.dadr[i]
    out = 0.0
    adr = r.rowadr[a]
    for e in range(adr, adr + r.rownnz[a]):
        if r.colind[e] == k:
            out = r.moment[e]
    return out


@register_jitable
def cylinder_measure(r, kernel, t, rng, y) -> None:
    """``CustomPlant.measure``: per axis its position (the stroke's noise and A/D step through
    the moment arm), its pressures (transducers, noise, A/D step), the differentiated velocity
    (NaN: none)."""
    s = r.sensing
    par = s.par
    for i in range(r.qadr.shape[0]):
        x = kernel.qpos[r.qadr[i]]
        p_a, p_b = kernel.states[i, STATE_P_A], kernel.states[i, STATE_P_B]
        if par[S_PRESSURE_OFFSET] or par[S_PRESSURE_CUTOFF]:
            p_a, p_b = read_pressures(s, i, t, p_a, p_b)
        q = par[S_POSITION_QUANTUM]
        if q:  # the stroke read, then mapped back through the moment arm
            stroke = kernel.act_length[r.aadr[i]] - kernel.length0[i]
            read = stroke
            if par[S_POSITION_NOISE]:
                read += par[S_POSITION_NOISE] * gauss(rng)
            x += (q * round(read / q) - stroke) / moment_arm(r, i)
        elif par[S_POSITION_NOISE]:
            x = noisy_position(s, rng, x, moment_arm(r, i))
        p_a, p_b = noisy_pressures(s, rng, p_a, p_b)
        v = read_velocity(s, i, t, x) if par[S_VELOCITY] else math.nan
        put_measurement(y[i], x, p_a, p_b, 0.0, v)


@measure_axes.register(CylinderReadout)
@njit(cache=True)
def _measure(r, kernel, t, rng, y) -> None:
    cylinder_measure(r, kernel, t, rng, y)
