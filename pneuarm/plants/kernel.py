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
from collections.abc import Callable
from typing import NamedTuple, get_type_hints

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types
from numba.extending import register_jitable

from pneuarm import invariants as inv
from pneuarm.dispatch import compiled_entry, generic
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


def _actuator_dtype() -> np.dtype:
    hints = get_type_hints(ActuatorConst)  # the annotations are strings (future annotations)
    return np.dtype([(name, np.bool_ if hints[name] is bool else np.float64)
                     for name in ActuatorConst._fields])


ACTUATOR_DTYPE = _actuator_dtype()
"""The actuator constants as a typed record (one ``ActuatorConst`` per row, the same fields
and types): numba dispatches an array argument in well under a microsecond, a tuple of
NamedTuples in several, and ``table[i].area_a`` reads the field where ``ActuatorConst`` has
it. ``actuator(table, i)`` is then of the same numba type as ``actuator_const``'s result, so
a function of it compiles once for the kernels and for its Python callers."""


def actuator_table(consts: tuple) -> np.ndarray:
    """The ``ActuatorConst``s of a plant's actuators as an ``ACTUATOR_DTYPE`` array."""
    table = np.zeros(len(consts), ACTUATOR_DTYPE)
    for i, c in enumerate(consts):
        for name in ActuatorConst._fields:
            table[i][name] = getattr(c, name)
    return table


def _actuator_reader():
    """``actuator(consts, i)``: row ``i`` of an ``ACTUATOR_DTYPE`` table as an
    ``ActuatorConst``, for compiled code (inlined: read once per substep into values that
    LLVM keeps in registers, as the kernel's float rows were before the typed record; code
    reading the row's fields in memory reloads them after every store into the chamber
    states and recomputes what it derived from them)."""
    fields = ", ".join(f"row.{name}" for name in ActuatorConst._fields)
    ns = {"ActuatorConst": ActuatorConst}
    exec(f"def actuator(consts, i):\n    row = consts[i]\n    return ActuatorConst({fields})", ns)
    return njit(inline="always")(ns["actuator"])


actuator = _actuator_reader()


advance_kernel = generic("advance_kernel", ("kernel", "n", "u_cmd"))
"""``code = advance_kernel(kernel, n, u_cmd)``: ``n`` physics substeps of a plant's kernel
record (``SliderKernel``, ``TransmissionKernel``) holding the inputs ``u_cmd``; returns the
first broken invariant's code (0: all held)."""

control_state = generic("control_state", ("control", "kernel", "cs"))
"""``ok = control_state(control, kernel, cs)``: what the controllers stepping now see, in
compiled code (``Plant.control_state``): ``cs`` = (q, q_dot, moment arms, gravity) per axis,
from the plant's control record; False if the state is not finite."""


@control_state.register(types.NoneType)
@njit(cache=True)
def _no_control_state(control, kernel, cs) -> bool:
    """A plant without a compiled control state (``CompiledTicks.control`` None): its
    controllers step in Python, so this is never called."""
    return False


class Checks(NamedTuple):
    """The kernel's geometric invariants (``check_invariants``): the sites' world positions,
    the closed loops (site pairs) and their tolerance, the assembly-branch triangles, their
    signs and the plane's normal."""

    site_xpos: np.ndarray
    loops: np.ndarray
    loop_tol_m: float
    branches: np.ndarray
    branch_sign: np.ndarray
    normal: np.ndarray


def no_checks() -> Checks:
    """``Checks`` with nothing to check."""
    return Checks(np.zeros((0, 3)), np.zeros((0, 2), np.int64), math.inf,
                  np.zeros((0, 3), np.int64), np.zeros(0), np.zeros(3))


class SliderKernel(NamedTuple):
    """``advance``'s record: pistons on slide joints of a model/data pair (testbed, arm)."""

    m_addr: int  # the mjModel and mjData (their addresses)
    d_addr: int
    dt: float  # the physics time step, s
    qpos: np.ndarray  # views of mjData / mjModel
    qvel: np.ndarray
    ctrl: np.ndarray
    dof_damping: np.ndarray
    site_xpos: np.ndarray
    states: np.ndarray  # per actuator: the chamber state (pneuarm.pneumatics.cylinder)
    consts: np.ndarray  # ACTUATOR_DTYPE, per actuator
    qadr: np.ndarray  # per actuator: its piston joint's qpos and dof addresses, its motor
    dadr: np.ndarray
    cadr: np.ndarray
    checks: Checks
    report: np.ndarray  # (code, index, value, chamber) of a broken invariant
    aux: np.ndarray  # the kernel's own per-actuator values a trace may gather (none here)
    clock: np.ndarray  # (1,) mjData.time, advanced with it (the sensors' clock)


@register_jitable
def slider_substeps(k, n, u_cmd):
    """Run ``n`` substeps of pneumatics + ``mj_step``; states are updated in place.

    After every substep the invariants are checked (``check_invariants``); on the first
    broken one the run stops there and its code is returned (0: all held), with
    ``k.report`` = (code, index of the actuator/loop/branch, value, chamber or -1).
    Compiled code that extends a ``SliderKernel`` (the arm's ``advance_with_hand``) calls
    this (no Python entry point of its own to build for its record); Python and the
    compiled ticks of a plain ``SliderKernel`` call ``advance``.
    """
    code = 0
    for _ in range(n):
        pneumatics_substep(k.qpos, k.qvel, k.ctrl, k.dof_damping, k.states, k.consts, u_cmd,
                           k.qadr, k.dadr, k.cadr, k.dt)
        _mj_step(k.m_addr, k.d_addr)
        k.clock[0] += k.dt  # as mj_step advances mjData.time
        code = check_invariants(k.qpos, k.qvel, k.states, k.consts, k.qadr, k.checks, k.report)
        if code != 0:
            return code
    sync_chambers(k.qpos, k.states, k.consts, k.qadr)
    return code


advance = advance_kernel.register(SliderKernel)(njit(cache=True)(slider_substeps))
"""``slider_substeps`` as a compiled function: ``advance(kernel, n, u_cmd)`` -> code."""


@njit(cache=True, inline="always")
def sync_chambers(qpos, states, consts, qadr) -> None:
    """Bring every actuator's chambers to the piston position MuJoCo is at now (``compress``),
    so that pressures and forces read between substeps belong to the current qpos."""
    for i in range(consts.shape[0]):
        compress(states[i], qpos[qadr[i]], actuator(consts, i))


@njit(cache=True, inline="always")
def check_invariants(x, qvel, states, consts, qadr, checks, report) -> int:
    """The invariants of one substep; returns the first broken one's code (0 if none).

    Finite x (the positions: qpos) and qvel; per actuator: its piston ``x[qadr[i]]`` within
    the stops' allowance and its chambers physical (``check_actuator``); per loop of
    ``checks`` (a pair of sites that an equality connects): the residual distance below its
    tolerance; per branch (sites a, b, c of a triangle whose orientation is the linkage's
    assembly mode): the sign of ((b - a) x (c - a)) . normal unchanged (value: the signed
    angle at a, rad; it passes 0 at the toggle).
    """
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return _report(report, inv.FINITE, j, x[j], -1)
    for j in range(qvel.shape[0]):
        if not math.isfinite(qvel[j]):
            return _report(report, inv.FINITE, j, qvel[j], -1)
    for i in range(consts.shape[0]):
        c = actuator(consts, i)
        xi = x[qadr[i]]
        if xi < c.x_lo or xi > c.x_hi:
            return _report(report, inv.PISTON_POSITION, i, xi, -1)
        code, value, chamber = check_actuator(states[i], c)
        if code != 0:
            return _report(report, code, i, value, chamber)
    site_xpos, loops, normal = checks.site_xpos, checks.loops, checks.normal
    for k in range(loops.shape[0]):
        a, b = loops[k, 0], loops[k, 1]
        d2 = 0.0
        for j in range(3):
            d2 += (site_xpos[a, j] - site_xpos[b, j]) ** 2
        if math.sqrt(d2) > checks.loop_tol_m:
            return _report(report, inv.LOOP_RESIDUAL, k, math.sqrt(d2), -1)
    branches = checks.branches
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
        sine = checks.branch_sign[k] * cross_n / math.sqrt((u0 * u0 + u1 * u1 + u2 * u2)
                                                           * (w0 * w0 + w1 * w1 + w2 * w2))
        if not sine > 0.0:
            return _report(report, inv.ASSEMBLY_BRANCH, k, math.asin(min(max(sine, -1.0), 1.0)), -1)
    return 0


@njit(cache=True, inline="always")
def _report(report, code, index, value, chamber) -> int:
    report[0], report[1], report[2], report[3] = code, index, value, chamber
    return code


@njit(cache=True, inline="always")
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


@njit(cache=True, inline="always")
def pneumatics_substep(qpos, qvel, ctrl, dof_damping, states, consts, u_cmd, qadr, dadr,
                       cadr, dt):
    """The pneumatics of one substep, before its ``mj_step``: valve and chambers (§3.1), the
    pressure force into each motor, seal friction (eq. 12) linearly implicit through the
    piston's ``dof_damping``. Also the body of the dm-control environment's ``before_substep``."""
    for i in range(consts.shape[0]):
        ctrl[cadr[i]], dof_damping[dadr[i]] = piston_drive(states[i], qpos[qadr[i]],
                                                           qvel[dadr[i]], u_cmd[i],
                                                           actuator(consts, i), dt)


# How a plant's trace row is gathered in compiled code (pneuarm.sim.compiled): per column,
SRC_CONST, SRC_QPOS, SRC_QVEL, SRC_STATE, SRC_SITE, SRC_AUX, SRC_SPRING = range(7)
# constants[column] (refreshed by the plant), qpos[a], qvel[a], states[a, b], site_xpos[a, b],
# the kernel's own per-actuator values (the transmission kernel's strokes)[a], and tendon a's
# spring force k (length - l0) + c velocity with (k, l0, c) = springs[b] (refreshed).


class RowSources(NamedTuple):
    """How the compiled ticks gather a plant's trace row and 3-D frames (``SRC_*``)."""

    sources: np.ndarray  # (n_columns, 3) int64: (SRC_*, a, b) per trace column
    constants: np.ndarray  # (n_columns,) the SRC_CONST values now
    springs: np.ndarray  # (n, 3) the SRC_SPRING tendons' stiffness, rest length, damping
    ten_length: np.ndarray  # mjData's tendon lengths and velocities
    ten_velocity: np.ndarray
    frame_ids: np.ndarray  # site ids of ``plant.frame_sites``
    push_col: int  # the column of the summed push force (-1: none), written per tick


class PlantTicks(NamedTuple):
    """A plant's records as the compiled ticks take them: its kernel's (``advance_kernel``),
    its sensors' (``pneuarm.plants.sensing.measure_axes``), its control state's
    (``control_state``; None: its controllers step in Python), how its trace row is gathered;
    its measurement rows (``pneuarm.signals.Y_*``, one per axis, written by its Python
    ``measure`` too)."""

    kernel: SliderKernel | TransmissionKernel
    sensing: tuple
    control: tuple | None
    gather: RowSources
    y: np.ndarray


class CompiledTicks(NamedTuple):
    """What a plant hands the compiled loop (``plant.compiled_ticks()``, pneuarm.sim.compiled):
    its records, its input array and random stream, and who explains a broken invariant."""

    stepper: Stepper | TransmissionStepper  # ``violation`` explains a broken invariant
    ticks: PlantTicks
    u_cmd: np.ndarray  # the plant's per-axis input array, written in place
    rng: np.random.Generator | None  # the sensors' random stream (None: ideal sensors)
    # the MuJoCo data the kernel steps where it is not the plant's ``data`` (the pushes act on
    # it: pneuarm.plants.hand.RobotAlone), and what brings the plant's data up to date after
    data: mujoco.MjData | None = None
    after: Callable[[], None] | None = None


class KernelStepper:
    """A kernel record bound to its model/data pair: ``stepper(n, u_cmd)`` runs ``n``
    substeps with its ``advance_kernel`` implementation (``_step``), raising its
    ``violation`` on a broken invariant; ``extend`` swaps the record for a larger one."""

    kernel: NamedTuple
    _step: object

    def extend(self, kernel: NamedTuple) -> None:
        """Step ``kernel`` from now on: a record holding this stepper's arrays and more of its
        own (a plant's hand: ``pneuarm.plants.hand``), advanced by its ``advance_kernel``
        implementation, the one the compiled ticks run (the Python ticks then compile no
        second specialisation)."""
        step = advance_kernel.implementation(kernel)
        if step is None or not all(getattr(kernel, f) is getattr(self.kernel, f)
                                   for f in ("states", "consts", "report", "clock")):
            raise TypeError(f"{type(self).__name__}.extend: kernel = {type(kernel).__name__}: must be a "
                            "registered advance_kernel record holding this stepper's arrays")
        self.kernel, self._step = kernel, step

    _entry: tuple | None = None  # (kernel, u_cmd, the compiled entry point they were typed for)

    def __call__(self, n: int, u_cmd: np.ndarray) -> None:
        # numba's dispatcher types the kernel record on every call (~8 us: a Python tick pays it
        # once); while the kernel and input are the last call's objects, the call goes to the
        # entry point they were typed for (as ClosedLoop._call_runner does for the runner)
        entry = self._entry
        if entry is not None and entry[0] is self.kernel and entry[1] is u_cmd and type(n) is int:
            code = entry[2](self.kernel, n, u_cmd)
        else:
            code = self._step(self.kernel, n, u_cmd)
            entry = compiled_entry(self._step, (self.kernel, n, u_cmd)) if type(n) is int else None
            self._entry = None if entry is None else (self.kernel, u_cmd, entry)
        if code:
            raise self.violation(code)


class Stepper(KernelStepper):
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
                 piston_joints: list[str], piston_motors: list[str], states: np.ndarray, *,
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
        self.kernel = SliderKernel(
            model._address, data._address, float(model.opt.timestep), data.qpos, data.qvel,
            data.ctrl, model.dof_damping, data.site_xpos, states, actuator_table(consts),
            qadr, dadr, cadr, Checks(data.site_xpos, loop_ids, self.loop_tol_m, branch_ids,
                                     self.branch_sign, self._normal), self.report,
            np.zeros(0), np.zeros(1))
        self._branch_ids = branch_ids
        self._step = advance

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


# --------------------------------------------------------------------------------------------
# Cylinders on any MuJoCo transmission (pneuarm.plants.custom): stroke = actuator length
# --------------------------------------------------------------------------------------------
_mj_step1 = types.ExternalFunction("mj_step1", types.void(types.intp, types.intp))
_mj_step2 = types.ExternalFunction("mj_step2", types.void(types.intp, types.intp))


class TransmissionKernel(NamedTuple):
    """``advance_transmission``'s record: cylinders on MuJoCo transmissions (a user's robot)."""

    m_addr: int
    d_addr: int
    dt: float
    qpos: np.ndarray
    qvel: np.ndarray
    act_length: np.ndarray  # mjData's actuator lengths and velocities
    act_velocity: np.ndarray
    ctrl: np.ndarray
    biasprm: np.ndarray  # mjModel's actuator bias parameters (the friction slope goes there)
    site_xpos: np.ndarray
    states: np.ndarray
    consts: np.ndarray  # ACTUATOR_DTYPE, per cylinder
    aadr: np.ndarray  # per cylinder: its motor's actuator id and ctrl index
    cadr: np.ndarray
    length0: np.ndarray  # per cylinder: the motor length at full retraction (stroke 0)
    iota: np.ndarray  # 0 .. n - 1 (the strokes are their own positions in the checks)
    checks: Checks  # none: the model's own loops are MuJoCo's business here
    report: np.ndarray
    aux: np.ndarray  # per cylinder: its stroke after the last substep
    clock: np.ndarray  # (1,) mjData.time, advanced with it (the sensors' clock)


@register_jitable
def transmission_substeps(k, n, u_cmd):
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
    consts, states, strokes = k.consts, k.states, k.aux
    act_length, length0 = k.act_length, k.length0
    for _ in range(n):
        for i in range(consts.shape[0]):
            a = k.aadr[i]
            k.ctrl[k.cadr[i]], slope = piston_drive(states[i], act_length[a] - length0[i],
                                                    k.act_velocity[a], u_cmd[i],
                                                    actuator(consts, i), k.dt)
            k.biasprm[a, 2] = -slope
        _mj_step2(k.m_addr, k.d_addr)
        _mj_step1(k.m_addr, k.d_addr)
        k.clock[0] += k.dt  # as mj_step2 advances mjData.time
        for j in range(k.qpos.shape[0]):
            if not math.isfinite(k.qpos[j]):
                return _report(k.report, inv.FINITE, j, k.qpos[j], -1)
        for i in range(consts.shape[0]):
            strokes[i] = act_length[k.aadr[i]] - length0[i]
        code = check_invariants(strokes, k.qvel, states, consts, k.iota, k.checks, k.report)
        if code != 0:
            return code
    for i in range(consts.shape[0]):
        compress(states[i], act_length[k.aadr[i]] - length0[i], actuator(consts, i))
    return code


advance_transmission = advance_kernel.register(TransmissionKernel)(njit(cache=True)(transmission_substeps))
"""``transmission_substeps`` as a compiled function (``slider_substeps``'s note holds here
too: a user's robot's ``advance_transmission_with_hand`` calls ``transmission_substeps``)."""


class TransmissionStepper(KernelStepper):
    """``advance_transmission`` bound to a model/data pair: ``stepper(n, u_cmd)``.

    Parameters
    ----------
    consts : one ActuatorConst per cylinder.
    motors : the names of the cylinders' motors (general actuators, gain 1, affine bias; their
        names label the cylinders in errors).
    length0_m : per cylinder, the motor length at full retraction (stroke 0).
    states : the cylinders' chamber states (the kernel advances them in place).

    Call ``forward()`` after setting a state (it runs ``mj_step1``). Raises
    ``InvariantViolation`` (time, invariant, value, where) when the kernel stops on one.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, consts: tuple,
                 motors: list[str], length0_m: np.ndarray, states: np.ndarray) -> None:
        aadr = np.array([model.actuator(a).id for a in motors], np.int64)
        cadr = np.array([model.actuator_ctrladr[a] for a in aadr], np.int64)
        if not (len(consts) == len(aadr) == len(length0_m)):
            raise ValueError("one ActuatorConst, motor and retracted length per cylinder")
        self.consts, self.motors = consts, list(motors)
        self.model, self.data = model, data  # the raw addresses below must outlive self
        self.report = np.zeros(4)
        self.kernel = TransmissionKernel(
            model._address, data._address, float(model.opt.timestep), data.qpos, data.qvel,
            data.actuator_length, data.actuator_velocity, data.ctrl, model.actuator_biasprm,
            data.site_xpos, states, actuator_table(consts), aadr, cadr,
            np.asarray(length0_m, float), np.arange(len(aadr)), no_checks(), self.report,
            np.zeros(len(aadr)), np.zeros(1))
        self._step = advance_transmission

    def forward(self) -> None:
        """Position and velocity stages of the current state (lengths, moment arms, sites)."""
        mujoco.mj_step1(self.model, self.data)


    def violation(self, code: int) -> inv.InvariantViolation:
        _, index, value, chamber = self.report
        index, chamber = int(index), int(chamber)
        if code == inv.FINITE and chamber < 0:
            where = f"qpos/qvel[{index}]"
        else:
            where = (f"cylinder {self.motors[index]}, "
                     f"{describe_violation(code, chamber, self.consts[index])}")
        return inv.violation(code, float(self.data.time), float(value), where)
