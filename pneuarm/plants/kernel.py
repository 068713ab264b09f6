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

``advance_transmission`` (``TransmissionStepper``) is the same for cylinders on any MuJoCo
transmission (a user's robot, pneuarm.plants.custom): the stroke is the motor's length (a slide
joint, or a tendon between two sites), each substep is ``mj_step2`` then ``mj_step1`` so that
tendon lengths belong to the current qpos, and the friction slope goes into the motor's
velocity bias.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types

from pneuarm import invariants as inv
from pneuarm.pneumatics.cylinder import (
    ActuatorConst,
    actuator_substep,
    check_actuator,
    compress,
    describe_violation,
    friction_force,
    friction_scale,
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
                         row[23], row[24], row[25], row[26], row[27], row[28], row[29],
                         row[30], row[31], row[32], row[33], row[34], row[35], row[36],
                         row[37], row[38], row[39], row[40])


def const_rows(consts: tuple) -> np.ndarray:
    """Actuator constants as a float array, one row per actuator: numba dispatches an array
    argument in well under a microsecond, a tuple of NamedTuples in several."""
    if (ActuatorConst._fields[5] != "isothermal" or ActuatorConst._fields[13] != "underlapped"
            or len(ActuatorConst._fields) != 41):
        raise RuntimeError("ActuatorConst changed: update _const")
    return np.array([[float(v) for v in c] for c in consts])


@njit(cache=True)
def advance(m_addr, d_addr, n, dt, qpos, qvel, ctrl, dof_damping, states, const_rows, u_cmd,
            qadr, dadr, cadr, site_xpos, loops, loop_tol_m, branches, branch_sign, normal,
            report):
    """Run ``n`` substeps of pneumatics + ``mj_step``; states are updated in place.

    const_rows holds one actuator's constants per row (``const_rows``); qadr/dadr/cadr give
    each actuator's piston joint qpos address, dof address and motor ctrl index. After every
    substep the invariants are checked (``check_invariants``); on the first broken one the
    run stops there and its code is returned (0: all held), with ``report`` = (code, index of
    the actuator/loop/branch, value, chamber or -1).
    """
    code = 0
    for _ in range(n):
        pneumatics_substep(qpos, qvel, ctrl, dof_damping, states, const_rows, u_cmd, qadr, dadr,
                           cadr, dt)
        _mj_step(m_addr, d_addr)
        code = check_invariants(qpos, qvel, states, const_rows, qadr, site_xpos, loops,
                                loop_tol_m, branches, branch_sign, normal, report)
        if code != 0:
            return code
    sync_chambers(qpos, states, const_rows, qadr)
    return code


@njit(cache=True)
def sync_chambers(qpos, states, const_rows, qadr) -> None:
    """Bring every actuator's chambers to the piston position MuJoCo is at now (``compress``),
    so that pressures and forces read between substeps belong to the current qpos."""
    for i in range(const_rows.shape[0]):
        compress(states[i], qpos[qadr[i]], _const(const_rows[i]))


@njit(cache=True)
def check_invariants(qpos, qvel, states, const_rows, qadr, site_xpos, loops, loop_tol_m,
                     branches, branch_sign, normal, report) -> int:
    """The invariants of one substep; returns the first broken one's code (0 if none).

    Finite qpos/qvel; per actuator: its piston within the stops' allowance and its chambers
    physical (``check_actuator``); per loop (a pair of sites that an equality connects): the
    residual distance below ``loop_tol_m``; per branch (sites a, b, c of a triangle whose
    orientation is the linkage's assembly mode): the sign of ((b - a) x (c - a)) . normal
    unchanged (value: the signed angle at a, rad; it passes 0 at the toggle).
    """
    for j in range(qpos.shape[0]):
        if not math.isfinite(qpos[j]):
            return _report(report, inv.FINITE, j, qpos[j], -1)
    for j in range(qvel.shape[0]):
        if not math.isfinite(qvel[j]):
            return _report(report, inv.FINITE, j, qvel[j], -1)
    for i in range(const_rows.shape[0]):
        c = _const(const_rows[i])
        x = qpos[qadr[i]]
        if x < c.x_lo or x > c.x_hi:
            return _report(report, inv.PISTON_POSITION, i, x, -1)
        code, value, chamber = check_actuator(states[i], c)
        if code != 0:
            return _report(report, code, i, value, chamber)
    for k in range(loops.shape[0]):
        a, b = loops[k, 0], loops[k, 1]
        d2 = 0.0
        for j in range(3):
            d2 += (site_xpos[a, j] - site_xpos[b, j]) ** 2
        if math.sqrt(d2) > loop_tol_m:
            return _report(report, inv.LOOP_RESIDUAL, k, math.sqrt(d2), -1)
    for k in range(branches.shape[0]):
        a, b, c3 = branches[k, 0], branches[k, 1], branches[k, 2]
        u0 = site_xpos[b, 0] - site_xpos[a, 0]
        u1 = site_xpos[b, 1] - site_xpos[a, 1]
        u2 = site_xpos[b, 2] - site_xpos[a, 2]
        w0 = site_xpos[c3, 0] - site_xpos[a, 0]
        w1 = site_xpos[c3, 1] - site_xpos[a, 1]
        w2 = site_xpos[c3, 2] - site_xpos[a, 2]
        cross_n = ((u1 * w2 - u2 * w1) * normal[0] + (u2 * w0 - u0 * w2) * normal[1]
                   + (u0 * w1 - u1 * w0) * normal[2])
        sine = branch_sign[k] * cross_n / math.sqrt((u0 * u0 + u1 * u1 + u2 * u2)
                                                    * (w0 * w0 + w1 * w1 + w2 * w2))
        if not sine > 0.0:
            return _report(report, inv.ASSEMBLY_BRANCH, k, math.asin(min(max(sine, -1.0), 1.0)), -1)
    return 0


@njit(cache=True)
def _report(report, code, index, value, chamber) -> int:
    report[0], report[1], report[2], report[3] = code, index, value, chamber
    return code


@njit(cache=True)
def piston_drive(state, x, v, u_cmd, c, dt):
    """Valve and chambers of one substep at stroke ``x`` (§3.1), then the motor command: the
    pressure force less the seal friction (eq. 12) linearised about ``v``, whose slope the
    caller integrates implicitly (a dof damping or a velocity bias). Returns (command, slope)."""
    f = actuator_substep(state, x, u_cmd, c, dt)
    slope = max(friction_slope(v, c), 0.0)
    fr = friction_force(v, c)
    if c.fric_kp != 0.0 or c.fric_kx != 0.0:  # realism: pressure/stroke-dependent seals
        k = friction_scale(state, x, c)
        slope *= k
        fr *= k
    return f - (fr - slope * v), slope


@njit(cache=True)
def pneumatics_substep(qpos, qvel, ctrl, dof_damping, states, const_rows, u_cmd, qadr, dadr,
                       cadr, dt):
    """The pneumatics of one substep, before its ``mj_step``: valve and chambers (§3.1), the
    pressure force into each motor, seal friction (eq. 12) linearly implicit through the
    piston's ``dof_damping``. Also the body of the dm-control environment's ``before_substep``."""
    for i in range(const_rows.shape[0]):
        c = _const(const_rows[i])
        ctrl[cadr[i]], dof_damping[dadr[i]] = piston_drive(states[i], qpos[qadr[i]],
                                                           qvel[dadr[i]], u_cmd[i], c, dt)


@njit(cache=True)
def joint_control_state(qpos, qvel, qj, dj, arm_table, g_ax0, g_ax1, g_table, out) -> None:
    """A two-joint arm's control state (``ArmPlant.control_state``) into out = (θ, θ̇, ds/dθ,
    g(θ)), each per joint: the joint angles and rates at qpos[qj], qvel[dj], the moment arms
    interpolated in their tables (arm_table[k] = grid, arm), g bilinearly in its grid
    (g_ax0 x g_ax1, g_table[i, j] = both joints' torques) clipped to the ranges (as
    ``ArmPlant.moment_arms`` and ``gravity_torque``)."""
    for k in range(2):
        out[0, k] = qpos[qj[k]]
        out[1, k] = qvel[dj[k]]
        out[2, k] = np.interp(out[0, k], arm_table[k, 0], arm_table[k, 1])
    idx = np.empty(2, np.int64)
    frac = np.empty(2)
    for k in range(2):
        ax = g_ax0 if k == 0 else g_ax1
        x = min(max(out[0, k], ax[0]), ax[-1])
        i = min(int((x - ax[0]) / (ax[1] - ax[0])), len(ax) - 2)
        idx[k], frac[k] = i, (x - ax[i]) / (ax[i + 1] - ax[i])
    i, j, u, v = idx[0], idx[1], frac[0], frac[1]
    for c in range(2):
        out[3, c] = ((1 - u) * (1 - v) * g_table[i, j, c] + u * (1 - v) * g_table[i + 1, j, c]
                     + (1 - u) * v * g_table[i, j + 1, c] + u * v * g_table[i + 1, j + 1, c])


# How a plant's trace row is gathered in compiled code (pneuarm.sim.compiled): per column,
SRC_CONST, SRC_QPOS, SRC_QVEL, SRC_STATE, SRC_SITE, SRC_AUX, SRC_SPRING = range(7)
# constants[column] (refreshed by the plant), qpos[a], qvel[a], states[a, b], site_xpos[a, b],
# the kernel's own per-actuator values (the transmission kernel's strokes)[a], and tendon a's
# spring force k (length - l0) + c velocity with (k, l0, c) = springs[b] (refreshed).


NO_JOINTS = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2, 2)), np.zeros(2),
             np.zeros(2), np.zeros((2, 2, 2)))  # CompiledTicks.joints of a plant without


class CompiledTicks(NamedTuple):
    """What a plant hands the compiled loop (``plant.compiled_ticks()``, pneuarm.sim.compiled):
    the arguments of its kernel and the gathering of its trace row (``SRC_*`` above)."""

    stepper: Stepper | TransmissionStepper  # ``violation`` explains a broken invariant
    kernel: tuple  # ``stepper.kernel_args(plant.states)``
    runner: str  # "slider" (``advance``) or "transmission" (``advance_transmission``)
    u_cmd: np.ndarray  # the plant's per-axis input array, written in place
    sources: np.ndarray  # (n_columns, 3) int64: (SRC_*, a, b) per trace column
    constants: np.ndarray  # (n_columns,) the SRC_CONST values now
    frame_ids: np.ndarray  # site ids of ``plant.frame_sites``
    push_col: int  # the trace column of the summed push force (-1: none), written per tick
    qfrc_applied: np.ndarray  # the data's applied generalised forces (the pushes act there)
    springs: np.ndarray  # (n, 3) the SRC_SPRING tendons' stiffness, rest length, damping
    # per axis: the qpos address of its reading with ideal sensors where that reading is the
    # piston's own position (unit moment arm: a position PID may step in the compiled ticks,
    # pneuarm.sim.loop.ClosedLoop._bind_controllers), else -1
    axis_qpos: np.ndarray
    # a two-joint arm's control state in compiled code (``joint_control_state``'s qj, dj,
    # arm_table, g_ax0, g_ax1, g_table: an MPC may step in the compiled ticks), else
    # ``NO_JOINTS`` (the same types, qj empty)
    joints: tuple = NO_JOINTS


class Stepper:
    """``advance`` bound to a model/data pair: ``stepper(n, u_cmd, states)`` runs n substeps.

    Parameters
    ----------
    consts, piston_joints, piston_motors : one ActuatorConst, piston slide joint and motor per
        actuator (the joint names label the actuators in errors).
    loops : (label, (site1, site2)) per closed loop: the sites an equality connects.
    loop_tol_m : largest loop residual allowed.
    branches : (label, (site_a, site_b, site_c)) per triangle whose orientation is the
        assembly mode; the orientation at the last ``reference_branches`` call is the one kept.

    Raises ``InvariantViolation`` (time, invariant, value, where) when the kernel stops on one.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, consts: tuple,
                 piston_joints: list[str], piston_motors: list[str], *,
                 loops: tuple = (), loop_tol_m: float = math.inf, branches: tuple = ()) -> None:
        qadr = np.array([model.jnt_qposadr[model.joint(j).id] for j in piston_joints], np.int64)
        dadr = np.array([model.jnt_dofadr[model.joint(j).id] for j in piston_joints], np.int64)
        cadr = np.array([model.actuator(a).id for a in piston_motors], np.int64)
        if not (len(consts) == len(qadr) == len(cadr)):
            raise ValueError("one ActuatorConst, piston joint and motor per actuator")
        self.consts, self.piston_joints = consts, list(piston_joints)
        self.loop_labels = [label for label, _ in loops]
        self.branch_labels = [label for label, _ in branches]
        loop_ids = np.array([[model.site(n).id for n in pair] for _, pair in loops],
                            np.int64).reshape(-1, 2)
        branch_ids = np.array([[model.site(n).id for n in tri] for _, tri in branches],
                              np.int64).reshape(-1, 3)
        self.branch_sign = np.ones(len(branches))
        self.loop_tol_m = float(loop_tol_m)
        self.report = np.zeros(4)
        self._normal = np.zeros(3)
        self.model, self.data = model, data  # the raw addresses below must outlive self
        self._args = (model._address, data._address, float(model.opt.timestep), data.qpos,
                      data.qvel, data.ctrl, model.dof_damping)
        self._tail = (const_rows(consts), qadr, dadr, cadr, data.site_xpos, loop_ids,
                      self.loop_tol_m, branch_ids, self.branch_sign, self._normal, self.report)
        self._branch_ids = branch_ids

    def reference_branches(self, normal: np.ndarray) -> None:
        """Take the current configuration's triangle orientations (about ``normal``, world
        frame) as the assembly mode to keep; call after setting a configuration."""
        self._normal[:] = normal
        x = self.data.site_xpos
        for k, (a, b, c) in enumerate(self._branch_ids):
            cross = float(np.dot(np.cross(x[b] - x[a], x[c] - x[a]), self._normal))
            if cross == 0.0:
                raise ValueError(f"branch {self.branch_labels[k]!r}: the configuration is at its toggle")
            self.branch_sign[k] = math.copysign(1.0, cross)

    def __call__(self, n: int, u_cmd: np.ndarray, states: np.ndarray) -> None:
        m_addr, d_addr, dt, qpos, qvel, ctrl, damping = self._args
        rows, qadr, dadr, cadr, sites, loops, tol, branches, sign, normal, report = self._tail
        code = advance(m_addr, d_addr, n, dt, qpos, qvel, ctrl, damping, states, rows, u_cmd,
                       qadr, dadr, cadr, sites, loops, tol, branches, sign, normal, report)
        if code:
            raise self.violation(code)

    def kernel_args(self, states: np.ndarray) -> tuple:
        """``advance``'s arguments after ``n`` and without ``u_cmd``, for compiled callers
        (pneuarm.sim.compiled): model, data, dt, ..., ``states``, the constants, the checks."""
        return self._args + (states,) + self._tail

    def violation(self, code: int) -> inv.InvariantViolation:
        """The error for the broken invariant ``code`` the kernel reported."""
        _, index, value, chamber = self.report
        index, chamber = int(index), int(chamber)
        if code == inv.LOOP_RESIDUAL:
            where = f"loop {self.loop_labels[index]}; allowed <= {self.loop_tol_m:g} m"
        elif code == inv.ASSEMBLY_BRANCH:
            where = (f"joint {self.branch_labels[index]} passed its toggle onto the mirror "
                     f"assembly branch (signed triangle angle, > 0 on the assembled branch)")
        elif code == inv.FINITE and chamber < 0:
            where = f"qpos/qvel[{index}]"
        else:
            where = (f"actuator {self.piston_joints[index]}, "
                     f"{describe_violation(code, chamber, self.consts[index])}")
        return inv.violation(code, float(self.data.time), float(value), where)


def make_advance(model: mujoco.MjModel, data: mujoco.MjData, consts: tuple,
                 piston_joints: list[str], piston_motors: list[str], **checks) -> Stepper:
    """Bind ``advance`` to a model/data pair; returns ``step(n, u_cmd, states)`` (a
    ``Stepper``; ``checks``: its loops, loop_tol_m and branches)."""
    return Stepper(model, data, consts, piston_joints, piston_motors, **checks)


# --------------------------------------------------------------------------------------------
# Cylinders on any MuJoCo transmission (pneuarm.plants.custom): stroke = actuator length
# --------------------------------------------------------------------------------------------
_mj_step1 = types.ExternalFunction("mj_step1", types.void(types.intp, types.intp))
_mj_step2 = types.ExternalFunction("mj_step2", types.void(types.intp, types.intp))


@njit(cache=True)
def advance_transmission(m_addr, d_addr, n, dt, qpos, qvel, act_length, act_velocity, ctrl,
                         biasprm, states, const_rows, u_cmd, aadr, cadr, length0, strokes,
                         report):
    """``advance`` for cylinders whose stroke is their motor's length (a slide joint or a
    tendon between two sites): stroke = ``actuator_length[a] - length0``.

    MuJoCo computes tendon lengths in the position stage of ``mj_step``, before it integrates,
    so after ``mj_step`` they belong to the previous substep. Each substep is therefore split:
    ``mj_step2`` (forces, integration) then ``mj_step1`` (position and velocity stages of the
    new state), between which the lengths, velocities and moment arms are those of ``qpos``.
    The caller keeps ``mj_step1`` applied to the current state before the first call.
    Seal friction is linearly implicit as in ``pneumatics_substep``, through the motor's
    velocity bias (``biasprm[a, 2] = -slope``, affine bias), whose derivative ``implicitfast``
    integrates implicitly. Returns the first broken invariant's code (0: all held).
    """
    code = 0
    iota = np.arange(const_rows.shape[0])
    no_sites, no_pairs = np.zeros((0, 3)), np.zeros((0, 2), np.int64)
    no_triangles, no_signs = np.zeros((0, 3), np.int64), np.zeros(3)
    for _ in range(n):
        for i in range(const_rows.shape[0]):
            c = _const(const_rows[i])
            a = aadr[i]
            ctrl[cadr[i]], slope = piston_drive(states[i], act_length[a] - length0[i],
                                                act_velocity[a], u_cmd[i], c, dt)
            biasprm[a, 2] = -slope
        _mj_step2(m_addr, d_addr)
        _mj_step1(m_addr, d_addr)
        for j in range(qpos.shape[0]):
            if not math.isfinite(qpos[j]):
                return _report(report, inv.FINITE, j, qpos[j], -1)
        for i in range(const_rows.shape[0]):
            strokes[i] = act_length[aadr[i]] - length0[i]
        code = check_invariants(strokes, qvel, states, const_rows, iota, no_sites, no_pairs,
                                math.inf, no_triangles, no_signs, no_signs, report)
        if code != 0:
            return code
    for i in range(const_rows.shape[0]):
        compress(states[i], act_length[aadr[i]] - length0[i], _const(const_rows[i]))
    return code


class TransmissionStepper:
    """``advance_transmission`` bound to a model/data pair: ``stepper(n, u_cmd, states)``.

    Parameters
    ----------
    consts : one ActuatorConst per cylinder.
    motors : the names of the cylinders' motors (general actuators, gain 1, affine bias; their
        names label the cylinders in errors).
    length0_m : per cylinder, the motor length at full retraction (stroke 0).

    Call ``forward()`` after setting a state (it runs ``mj_step1``). Raises
    ``InvariantViolation`` (time, invariant, value, where) when the kernel stops on one.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, consts: tuple,
                 motors: list[str], length0_m: np.ndarray) -> None:
        aadr = np.array([model.actuator(a).id for a in motors], np.int64)
        cadr = np.array([model.actuator_ctrladr[a] for a in aadr], np.int64)
        if not (len(consts) == len(aadr) == len(length0_m)):
            raise ValueError("one ActuatorConst, motor and retracted length per cylinder")
        self.consts, self.motors = consts, list(motors)
        self.model, self.data = model, data  # the raw addresses below must outlive self
        self.report = np.zeros(4)
        self.strokes = np.zeros(len(aadr))
        self._args = (model._address, data._address, float(model.opt.timestep), data.qpos,
                      data.qvel, data.actuator_length, data.actuator_velocity, data.ctrl,
                      model.actuator_biasprm)
        self._tail = (const_rows(consts), aadr, cadr, np.asarray(length0_m, float), self.strokes,
                      self.report)

    def forward(self) -> None:
        """Position and velocity stages of the current state (lengths, moment arms, sites)."""
        mujoco.mj_step1(self.model, self.data)

    def kernel_args(self, states: np.ndarray) -> tuple:
        """``advance_transmission``'s arguments after ``n`` and without ``u_cmd``, then the
        sites' world positions (pneuarm.sim.compiled.run_transmission_ticks)."""
        return self._args + (states,) + self._tail + (self.data.site_xpos,)

    def __call__(self, n: int, u_cmd: np.ndarray, states: np.ndarray) -> None:
        m_addr, d_addr, dt, qpos, qvel, length, velocity, ctrl, biasprm = self._args
        rows, aadr, cadr, length0, strokes, report = self._tail
        code = advance_transmission(m_addr, d_addr, n, dt, qpos, qvel, length, velocity, ctrl,
                                    biasprm, states, rows, u_cmd, aadr, cadr, length0, strokes,
                                    report)
        if code:
            raise self.violation(code)

    def violation(self, code: int) -> inv.InvariantViolation:
        _, index, value, chamber = self.report
        index, chamber = int(index), int(chamber)
        if code == inv.FINITE and chamber < 0:
            where = f"qpos/qvel[{index}]"
        else:
            where = (f"cylinder {self.motors[index]}, "
                     f"{describe_violation(code, chamber, self.consts[index])}")
        return inv.violation(code, float(self.data.time), float(value), where)
