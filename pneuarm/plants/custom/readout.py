"""A custom robot's sensors, for its Python ``measure`` and in compiled code.

Per axis its position (rad on a hinge, m on a slide), its cylinder's two pressures and, with
that option, the differentiated velocity. The potentiometer reads the cylinder's stroke: the
position noise and the A/D step act on the stroke and reach the axis through MuJoCo's moment
arm (d stroke / d q, from the actuator's moment). What the Python ticks and the compiled ticks
(pneuarm.sim.compiled) read is the same code on the same arrays.

The control state (``cylinder_control_state``) is MuJoCo's own, in compiled code too: the
moment arms are the actuator moments of the current state, the gravity loads ``mj_rne`` at
rest on a scratch ``mjData`` at the current positions, called through MuJoCo's C API as
the kernel calls ``mj_step`` (the same calls, in the same order, as
``CustomPlant.gravity_torque``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, types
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

# MuJoCo's C functions (m, d[, flg_acc, result]), pointers as integers (the library is loaded
# by pneuarm.plants.kernel)
_MD = types.void(types.intp, types.intp)
_mj_kinematics = types.ExternalFunction("mj_kinematics", _MD)
_mj_comPos = types.ExternalFunction("mj_comPos", _MD)
_mj_comVel = types.ExternalFunction("mj_comVel", _MD)
_mj_rne = types.ExternalFunction("mj_rne", types.void(types.intp, types.intp, types.intc, types.intp))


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


_measure = measure_axes.register(CylinderReadout)(njit(cache=True)(cylinder_measure))
"""``cylinder_measure`` in the compiled ticks (compiled as itself; Python runs it as Python)."""


class CylinderControl(NamedTuple):
    """The robot's control state's record (``cylinder_control_state``): its readout (axes'
    addresses, actuator moments, sensors), the model's and a scratch ``mjData``'s addresses
    (never stepped), the scratch's qpos and qvel (views) and the rne result (nv)."""

    readout: CylinderReadout
    m_addr: int
    scratch_addr: int
    scratch_qpos: np.ndarray
    scratch_qvel: np.ndarray
    rne: np.ndarray


def cylinder_control_state(c, kernel, cs) -> bool:
    """``CustomPlant.control_state`` into cs = (q, q̇, d stroke/dq, g(q)), each per axis: the
    positions and rates (the differentiated measurement's with that option), the moment arms
    (``moment_arm``), and g(q) = ``mj_rne`` at rest (no acceleration, no velocity) on the
    scratch data at the current positions after ``mj_kinematics`` and ``mj_comPos``. False
    if the state is not finite."""
    r = c.readout
    qpos, sq, sv = kernel.qpos, c.scratch_qpos, c.scratch_qvel
    velocity = r.sensing.par[S_VELOCITY] != 0.0
    for i in range(r.qadr.shape[0]):
        cs[0, i] = qpos[r.qadr[i]]
        cs[1, i] = r.sensing.v[i] if velocity else kernel.qvel[r.dadr[i]]
        cs[2, i] = moment_arm(r, i)
    if not math.isfinite(cs[0].sum() + kernel.states.sum()):
        return False
    for j in range(qpos.shape[0]):
        sq[j] = qpos[j]
    for j in range(sv.shape[0]):
        sv[j] = 0.0
    _mj_kinematics(c.m_addr, c.scratch_addr)
    _mj_comPos(c.m_addr, c.scratch_addr)
    _mj_comVel(c.m_addr, c.scratch_addr)
    _mj_rne(c.m_addr, c.scratch_addr, 0, c.rne.ctypes.data)
    for i in range(r.qadr.shape[0]):
        cs[3, i] = c.rne[r.dadr[i]]
    return True


control_state_now = control_state.register(CylinderControl)(njit(cache=True)(cylinder_control_state))
"""``cylinder_control_state`` compiled, for the compiled ticks and the Python ticks
(``CustomPlant.control_state``: its MuJoCo calls run in compiled code only)."""
