"""The arm's sensors and control state, for its Python ``measure`` and in compiled code.

The controller side sees per joint its angle (the potentiometer reads the piston stroke: with
an A/D step the stroke is quantised and mapped to the angle; otherwise position noise is the
stroke noise through the moment arm), that cylinder's two pressures, and the control state:
angles, rates, the tabulated moment arms ds/dθ and gravity torques g(θ) (App. D.3). What the
Python ticks and the compiled ticks (pneuarm.sim.compiled) read is the same code
on the same arrays: ``arm_measure`` as plain Python in the Python ``measure`` and as
``_measure`` in the compiled ticks, ``joint_control_state`` compiled in both.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from pneuarm.plants.kernel import control_state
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


class JointTables(NamedTuple):
    """A two-joint arm's control-state tables (``joint_control_state``): the joints' qpos
    and dof addresses, the moment-arm tables (``arm_table[k]`` = grid, arm) and the gravity
    grid (``g_ax0`` x ``g_ax1``, ``g_table[i, j]`` = both joints' torques)."""

    qj: np.ndarray
    dj: np.ndarray
    arm_table: np.ndarray
    g_ax0: np.ndarray
    g_ax1: np.ndarray
    g_table: np.ndarray


class ArmReadout(NamedTuple):
    """The arm's sensors (``Sensing``), its joint tables, the pistons' qpos addresses and the
    θ(stroke) tables of the quantised readings (``theta_of_stroke[k]`` = grid, θ; empty
    without an A/D step)."""

    sensing: Sensing
    tables: JointTables
    qp: np.ndarray
    theta_of_stroke: np.ndarray


@njit(cache=True)
def table_interp(x, xp, fp):
    """``np.interp(x, xp, fp)`` for a scalar ``x`` on a non-decreasing ``xp``: numpy's own
    arithmetic and cases (its ``arr_interp``, as numba's ``np.interp`` copies it), so the
    values are equal bit for bit, at a fraction of the compile time of numba's general one
    (one compiled specialisation for every caller: the plain and the ``register_jitable`` ones)."""
    n = xp.shape[0]
    if math.isnan(x):
        return x
    if x < xp[0]:
        return fp[0]
    if x >= xp[n - 1]:
        return fp[n - 1]
    lo, hi = 0, n - 1  # xp[lo] <= x < xp[hi]: lo becomes the last j with xp[j] <= x
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    if xp[lo] == x:
        return fp[lo]
    slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo])
    y = slope * (x - xp[lo]) + fp[lo]
    if math.isnan(y):  # numpy: if nan one way, try the other
        y = slope * (x - xp[lo + 1]) + fp[lo + 1]
        if math.isnan(y) and fp[lo] == fp[lo + 1]:
            y = fp[lo]
    return y


@njit(cache=True)
def joint_control_state(qpos, qvel, tables, out) -> None:
    """A two-joint arm's control state (``ArmPlant.control_state``) into out = (θ, θ̇, ds/dθ,
    g(θ)), each per joint: the joint angles and rates at qpos[qj], qvel[dj], the moment arms
    interpolated in their tables, g bilinearly in its grid, clipped to the ranges (as
    ``ArmPlant.moment_arms`` and ``gravity_torque``). One compiled function for the Python
    ticks (called on these few arrays: dispatching the plant's whole records costs numba
    ~10 us a call) and the compiled ticks (``arm_control_state``)."""
    qj, dj, arm_table = tables.qj, tables.dj, tables.arm_table
    g_ax0, g_ax1, g_table = tables.g_ax0, tables.g_ax1, tables.g_table
    for k in range(2):
        out[0, k] = qpos[qj[k]]
        out[1, k] = qvel[dj[k]]
        out[2, k] = table_interp(out[0, k], arm_table[k, 0], arm_table[k, 1])
    i, u = _grid_cell(g_ax0, out[0, 0])
    j, v = _grid_cell(g_ax1, out[0, 1])
    for c in range(2):
        out[3, c] = ((1 - u) * (1 - v) * g_table[i, j, c] + u * (1 - v) * g_table[i + 1, j, c]
                     + (1 - u) * v * g_table[i, j + 1, c] + u * v * g_table[i + 1, j + 1, c])


@register_jitable(inline="always")
def _grid_cell(ax, x):
    """The cell of the uniform grid ``ax`` holding ``x`` (clipped to it) and where in it."""
    x = min(max(x, ax[0]), ax[-1])
    i = min(int((x - ax[0]) / (ax[1] - ax[0])), len(ax) - 2)
    return i, (x - ax[i]) / (ax[i + 1] - ax[i])


def arm_measure(r, kernel, t, rng, y) -> None:
    """``ArmPlant.measure``: per joint its angle, that cylinder's pressures (transducers,
    noise, A/D step) and the differentiated velocity (NaN: none)."""
    s, tables = r.sensing, r.tables
    par = s.par
    qpos = kernel.qpos
    for i in range(2):
        th = qpos[tables.qj[i]]
        p_a, p_b = kernel.states[i, STATE_P_A], kernel.states[i, STATE_P_B]
        if par[S_PRESSURE_OFFSET] or par[S_PRESSURE_CUTOFF]:
            p_a, p_b = read_pressures(s, i, t, p_a, p_b)
        q = par[S_POSITION_QUANTUM]
        if q:
            stroke = qpos[r.qp[i]]
            if par[S_POSITION_NOISE]:
                stroke += par[S_POSITION_NOISE] * gauss(rng)
            th = table_interp(q * round(stroke / q), r.theta_of_stroke[i, 0], r.theta_of_stroke[i, 1])
        elif par[S_POSITION_NOISE]:  # angle noise: the stroke noise through the moment arm
            arm = table_interp(th, tables.arm_table[i, 0], tables.arm_table[i, 1])
            th = noisy_position(s, rng, th, arm)
        p_a, p_b = noisy_pressures(s, rng, p_a, p_b)
        v = read_velocity(s, i, t, th) if par[S_VELOCITY] else math.nan
        put_measurement(y[i], th, p_a, p_b, 0.0, v)


def arm_control_state(r, kernel, cs) -> bool:
    """``ArmPlant.control_state``: ``joint_control_state``, the rates the differentiated
    measurement's with that option."""
    joint_control_state(kernel.qpos, kernel.qvel, r.tables, cs)
    if r.sensing.par[S_VELOCITY]:
        cs[1, 0], cs[1, 1] = r.sensing.v[0], r.sensing.v[1]
    return math.isfinite(cs[0].sum() + kernel.states.sum())


_measure = measure_axes.register(ArmReadout)(njit(cache=True)(arm_measure))
"""``arm_measure`` in the compiled ticks (compiled as itself: no wrapper around a
``register_jitable`` copy, which would be a second library of the same code)."""

_control_state = control_state.register(ArmReadout)(njit(cache=True)(arm_control_state))
"""``arm_control_state`` in the compiled ticks."""
