"""The 5 kHz co-simulation kernel: pneumatics and MuJoCo stepped together in compiled code.

Between two ticks of the Python loop, ``advance`` runs ``n`` physics substeps. In each one,
every actuator reads its piston position and velocity from ``mjData``, advances its valve and
chambers (pneuarm.pneumatics), and writes its force into its motor's ``ctrl``; then
``mj_step`` is called through MuJoCo's C API, so the pneumatic model sees every substep exactly
as a Python loop of ``mj_step`` would, at a fraction of the cost.

Seal friction (eq. 12) is stiff (slope F_S k_tanh ~ 8400 N s/m against a 3 kg cart: a time
constant close to the 0.2 ms step), so it is integrated linearly implicitly: its local slope
goes into the joint's ``dof_damping``, which MuJoCo's ``implicitfast`` integrator treats
implicitly, and only the remainder F(v) - slope * v is applied explicitly.
"""

from __future__ import annotations

import os

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types

from pneuarm.pneumatics.cylinder import (
    ActuatorConst,
    actuator_substep,
    compress,
    friction_force,
    friction_slope,
)


def _load_mujoco_symbols() -> types.ExternalFunction:
    """``mj_step`` of MuJoCo's C library as a numba external function.

    The library is loaded into the process's symbol table, so compiled code calls it by name:
    unlike a ctypes pointer, that lets numba cache the kernel on disk (no JIT at start-up).
    """
    here = os.path.dirname(mujoco.__file__)
    names = sorted(n for n in os.listdir(here)
                   if n.startswith("libmujoco.so") or (n.startswith("libmujoco") and n.endswith(".dylib")))
    if not names:
        raise RuntimeError(f"cannot find MuJoCo's shared library in {here}")
    llvm.load_library_permanently(os.path.join(here, names[0]))
    return types.ExternalFunction("mj_step", types.void(types.intp, types.intp))


_mj_step = _load_mujoco_symbols()


@njit(cache=True)
def _const(row) -> ActuatorConst:
    """An ``ActuatorConst`` from its row of floats (see ``const_rows``)."""
    return ActuatorConst(row[0], row[1], row[2], row[3], row[4], row[5] != 0.0, row[6], row[7],
                         row[8], row[9], row[10], row[11], row[12], row[13] != 0.0, row[14],
                         row[15], row[16], row[17], row[18], row[19], row[20], row[21], row[22],
                         row[23], row[24], row[25], row[26])


def const_rows(consts: tuple) -> np.ndarray:
    """Actuator constants as a float array, one row per actuator: numba dispatches an array
    argument in well under a microsecond, a tuple of NamedTuples in several."""
    if ActuatorConst._fields[5] != "isothermal" or ActuatorConst._fields[13] != "underlapped":
        raise RuntimeError("ActuatorConst changed: update _const")
    return np.array([[float(v) for v in c] for c in consts])


@njit(cache=True)
def advance(m_addr, d_addr, n, dt, qpos, qvel, ctrl, dof_damping, states, const_rows, u_cmd,
            qadr, dadr, cadr):
    """Run ``n`` substeps of pneumatics + ``mj_step``; states are updated in place.

    const_rows holds one actuator's constants per row (``const_rows``); qadr/dadr/cadr give
    each actuator's piston joint qpos address, dof address and motor ctrl index.
    """
    for _ in range(n):
        pneumatics_substep(qpos, qvel, ctrl, dof_damping, states, const_rows, u_cmd, qadr, dadr,
                           cadr, dt)
        _mj_step(m_addr, d_addr)
    for i in range(const_rows.shape[0]):  # chambers at the position MuJoCo ended on
        compress(states[i], qpos[qadr[i]], _const(const_rows[i]))


@njit(cache=True)
def pneumatics_substep(qpos, qvel, ctrl, dof_damping, states, const_rows, u_cmd, qadr, dadr,
                       cadr, dt):
    """The pneumatics of one substep, before its ``mj_step``: valve and chambers (§3.1), the
    pressure force into each motor, seal friction (eq. 12) linearly implicit through the
    piston's ``dof_damping``. Also the body of the dm-control environment's ``before_substep``."""
    for i in range(const_rows.shape[0]):
        c = _const(const_rows[i])
        x = qpos[qadr[i]]
        v = qvel[dadr[i]]
        f = actuator_substep(states[i], x, u_cmd[i], c, dt)
        slope = max(friction_slope(v, c), 0.0)
        dof_damping[dadr[i]] = slope
        ctrl[cadr[i]] = f - (friction_force(v, c) - slope * v)


def make_advance(model: mujoco.MjModel, data: mujoco.MjData, consts: tuple,
                 piston_joints: list[str], piston_motors: list[str]):
    """Bind ``advance`` to a model/data pair; returns ``step(n, u_cmd, states)``."""
    qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in piston_joints], np.int64)
    dadr = np.array([model.jnt_dofadr[model.joint(j).id] for j in piston_joints], np.int64)
    cadr = np.array([model.actuator(a).id for a in piston_motors], np.int64)
    if not (len(consts) == len(qadr) == len(cadr)):
        raise ValueError("one ActuatorConst, piston joint and motor per actuator")
    m_addr, d_addr, dt = model._address, data._address, float(model.opt.timestep)
    qpos, qvel, ctrl, damping = data.qpos, data.qvel, data.ctrl, model.dof_damping
    rows = const_rows(consts)

    def step(n: int, u_cmd: np.ndarray, states: np.ndarray) -> None:
        advance(m_addr, d_addr, n, dt, qpos, qvel, ctrl, damping, states, rows, u_cmd,
                qadr, dadr, cadr)

    step.keep_alive = (model, data)  # the raw addresses above must outlive the closure

    return step
