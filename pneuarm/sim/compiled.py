"""The closed loop's 1 kHz ticks between two Python ticks, in compiled code.

Between the loop's Python ticks nothing needs Python: each fast tick runs the controllers
that have a compiled step (pneuarm.control.base.compiled_step) and are due, the pushes
(``pneuarm.sim.events.PushRecord``), the actuator commands (``CtrlProgram``: the shaker),
the inner force loops (``pneuarm.control.force_loop.force_pid_step``) or the held inputs,
the plant's substeps (its kernel: ``pneuarm.plants.kernel.advance_kernel``), and writes the
trace row, the loop's per-axis columns and the 3-D frames. ``run_ticks`` does that for a run
of ticks in one call, so Python runs only at events and at the ticks of controllers without
a compiled step (``pneuarm.sim.loop.ClosedLoop`` decides when it may; the two give the same
trace bit for bit, tests/test_loop.py).

The runner knows no controller and no plant: it calls the generic compiled functions on the
records they handed it (``pneuarm.dispatch``): ``compiled_step`` on each controller's record,
``control_state`` on the plant's control record (what the controllers see: positions, moment
arms, gravity, the ideal measurement), ``advance_kernel`` on the plant's kernel record. numba
compiles one runner per combination of record types and caches it on disk (the runner
that calls an implementation outside pneuarm is compiled afresh in each process:
``run_ticks_fresh``). The functions that see the controllers' records are inlined into the
runner (``njit(inline="always")``), not cached functions of their own: numba's index of a
cached function would name an outside record's module, and a later process that cannot
import it would fail to load the index.

A compiled step that cannot finish (an MPC whose solve failed) hands its tick back to Python,
which finishes the step (``Controller.finish_compiled``) and the tick.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import literal_unroll, njit, types

from pneuarm.control.base import D_FF, D_STEP, D_T, compiled_step
from pneuarm.control.force_loop import force_pid_step
from pneuarm.plants.kernel import (
    SRC_AUX,
    SRC_QPOS,
    SRC_QVEL,
    SRC_SITE,
    SRC_SPRING,
    SRC_STATE,
    advance_kernel,
    control_state,
)
from pneuarm.plants.sensing import measure_axes
from pneuarm.pneumatics.valve import voltage_for_area
from pneuarm.references import spec_derivatives
from pneuarm.signals import Y_CMD, Y_F, Y_PA, Y_PB, Y_R, Y_RD, Y_RDD, Y_T
from pneuarm.sim.adapters import (
    A_A_MAX,
    A_AREA_A,
    A_AREA_B,
    A_GRAVITY,
    A_JOINT,
    A_P_ATM,
    A_PISTON,
    A_U_MAX,
    A_U_MIN,
    A_U_OFF,
    A_VALVE_AREA,
)
from pneuarm.sim.events import MAGNITUDE, PUSHED, push_tick
from pneuarm.sim.output_timing import release_outputs, schedule_output

HOLD, FORCE_PID = 0, 1  # per axis: hold the input u, or run the force PID on f_ref
# ``Controllers.status[0]`` after a call: all ticks ran (or an invariant broke: the kernel's
# report), a step handed its tick back (``status[1]``: its axis; -1: the state is not
# finite, the whole tick is Python's), a command was not finite (its axis)
RAN, HANDED_BACK, NOT_FINITE = 0, 1, 2

# MuJoCo's mj_applyFT (m, d, force, torque, point, body, qfrc_target), pointers as integers
# (the library is loaded by pneuarm.plants.kernel)
_mj_applyFT = types.ExternalFunction("mj_applyFT", types.void(
    types.intp, types.intp, types.intp, types.intp, types.intp, types.intc, types.intp))


class ForceLoops(NamedTuple):
    """The axes' inner loops and inputs (``ClosedLoop``): per axis ``HOLD`` or ``FORCE_PID``,
    the plant's input array, the force references acting and as computed (the same array
    without output timing; else ``OutputQueue.f_new``), the force PIDs' gains and states."""

    mode: np.ndarray
    u_cmd: np.ndarray
    f_ref: np.ndarray
    f_new: np.ndarray
    pid_gains: np.ndarray
    pid_state: np.ndarray


class Controllers(NamedTuple):
    """The axes' controllers as the compiled ticks step them. Per axis: its period in ticks,
    its adapter (``pneuarm.sim.adapters.A_*``), its reference's compiled form, its command;
    the control state ``cs`` (q, q_dot, moment arms, gravity); per compiled step (the
    runner's ``steps``, in axis order) its axis; the diagnostics rows of the steps made,
    their count per axis, and ``status`` (``RAN`` ...). (Each axis's measurement row is the
    plant's: ``PlantTicks.y``.)"""

    div: np.ndarray
    adapt: np.ndarray
    specs: np.ndarray
    cmd: np.ndarray
    cs: np.ndarray
    step_axis: np.ndarray
    diag: np.ndarray
    count: np.ndarray
    status: np.ndarray


class Recorder(NamedTuple):
    """Where tick ``i``'s row goes: the plant's trace row (gathered by ``RowSources``), the
    loop's per-axis input, force reference and command, and every ``frame_div`` ticks the
    frame sites' world positions and the model's ``qpos`` (the recording's body poses)."""

    rows: np.ndarray
    u_rows: np.ndarray
    f_ref_rows: np.ndarray
    cmd_rows: np.ndarray
    frames: np.ndarray
    frame_div: int
    frame_qpos: np.ndarray


class Clock(NamedTuple):
    """The fast tick's rate and the plant's substeps per tick."""

    fast_hz: float
    substeps: int


class EventTicks(NamedTuple):
    """The events the compiled ticks run: the pushes and the actuator commands (the shaker)."""

    pushes: tuple  # pneuarm.sim.events.PushRecord
    commands: tuple  # pneuarm.sim.events.CtrlProgram


@compiled_step.register(types.NoneType)
@njit(cache=True)
def _no_step(data, y, row) -> int:
    """The placeholder of a run without compiled steps (``NO_STEPS``): never called."""
    return 0


NO_STEPS = (None,)  # numba cannot unroll an empty tuple; its step axis is -1


@njit(cache=True, inline="always")
def _push_tick(t, p) -> None:
    """``pneuarm.sim.events.Push.schedule``'s tick at time ``t``: the same code as its Python
    tick (``pneuarm.sim.events.push_tick``: each push's profile and wrench, summed per link)."""
    push_tick(t, p)


@njit(cache=True, inline="always")
def _apply_pushes(kernel, p) -> None:
    """The plant's ``apply_pushes``: the links' forces and torques (about their push sites)
    at their sites into ``qfrc_applied`` (cleared once after the last push ends), in link
    order."""
    acting = False
    for k in range(p.on.shape[0]):
        acting = acting or p.on[k]
    if not (acting or p.state[PUSHED] != 0.0):
        return
    p.state[PUSHED] = acting
    p.qfrc[:] = 0.0
    force, torque, point = p.scratch[0], p.scratch[1], p.scratch[2]
    for k in range(p.on.shape[0]):
        if p.on[k]:
            for x in range(3):  # (loops: a slice assignment compiles in its error message)
                force[x] = p.totals[k, x]
                torque[x] = p.totals[k, 3 + x]
                point[x] = kernel.site_xpos[p.sites[k], x]
            _mj_applyFT(kernel.m_addr, kernel.d_addr, force.ctypes.data, torque.ctypes.data,
                        point.ctypes.data, p.bodies[k], p.qfrc.ctypes.data)


@njit(inline="always")  # inlined per step type into the runner: no library of its own
def _step_axis(t, j, data, ctl, yj, loops) -> bool:
    """Axis ``j``'s compiled step at ``t`` on its measurement ``yj``: its reference (its
    compiled form) and adapter (a joint adapter's effort from eq. 9 through the moment arm
    less the gravity feedforward), the step (``compiled_step``), the command plus the
    feedforward, the piston force reference over the moment arm (eq. 106), its diagnostics
    row. False: handed back."""
    a, cs, status = ctl.adapt[j], ctl.cs, ctl.status
    yj[Y_T] = t
    yj[Y_R], yj[Y_RD], yj[Y_RDD] = spec_derivatives(ctl.specs[j], t)
    ff = cs[3, j] if a[A_GRAVITY] != 0.0 else 0.0
    if a[A_JOINT] != 0.0:  # JointAdapter.step: eq. 9 through the moment arm, less g
        p_a, p_b = yj[Y_PA], yj[Y_PB]
        yj[Y_F] = cs[2, j] * (p_a * a[A_AREA_A] - p_b * a[A_AREA_B]
                              - a[A_P_ATM] * (a[A_AREA_A] - a[A_AREA_B])) - ff
    row = ctl.diag[j, ctl.count[j]]
    if compiled_step(data, yj, row[D_STEP:]) != 0:
        status[0], status[1] = HANDED_BACK, j
        return False
    effort = yj[Y_CMD] + ff if a[A_JOINT] != 0.0 else yj[Y_CMD]
    ctl.cmd[j] = effort
    if not math.isfinite(effort):
        status[0], status[1] = NOT_FINITE, j
        return False
    if a[A_VALVE_AREA] != 0.0:  # a valve area (SMC): held as the voltage of the valve inverse
        loops.u_cmd[j] = voltage_for_area(effort, a[A_U_OFF], a[A_U_MIN], a[A_U_MAX], a[A_A_MAX])
    else:  # a force reference for the force loop
        loops.f_new[j] = effort if a[A_PISTON] != 0.0 else effort / cs[2, j]
    row[D_T], row[D_FF] = t, ff
    ctl.count[j] += 1
    return True


@njit(cache=True, inline="always")
def _inputs(i, loops, y, cmd, rec, queue) -> None:
    """Tick ``i``'s per-axis inputs: the outputs due (``release_outputs``, where the plant
    delays them), then the force PID (eq. 9 on the measured pressures) or the held input;
    recorded with the loop's force reference and command."""
    mode, f_ref, u_cmd = loops.mode, loops.f_ref, loops.u_cmd
    for j in range(mode.shape[0]):
        if queue is not None:
            release_outputs(queue, j, i, f_ref)
        if mode[j] == FORCE_PID:
            u_cmd[j] = force_pid_step(loops.pid_gains[j], loops.pid_state[j], f_ref[j],
                                      y[j, Y_PA], y[j, Y_PB])
        rec.u_rows[i, j] = u_cmd[j]
        rec.f_ref_rows[i, j] = f_ref[j]
        rec.cmd_rows[i, j] = cmd[j]


@njit(cache=True, inline="always")
def _commands(k, ctrl, qpos, commands) -> None:
    """Tick ``k``'s actuator commands (``pneuarm.sim.events.CtrlProgram``: the shaker)."""
    index, source, values = commands.index, commands.source, commands.values
    for w in range(index.shape[0]):
        ctrl[index[w]] = values[k, w] if source[w] < 0 else qpos[source[w]]


@njit(cache=True, inline="always")
def _record(i, kernel, gather, rec) -> None:
    """Tick ``i``'s trace row (``gather.sources``: one (SRC_*, a, b) per column) and, every
    ``frame_div`` ticks, the world positions of the frame sites and ``qpos``."""
    qpos, qvel, states, site_xpos = kernel.qpos, kernel.qvel, kernel.states, kernel.site_xpos
    sources, rows = gather.sources, rec.rows
    for c in range(sources.shape[0]):
        kind, a, b = sources[c, 0], sources[c, 1], sources[c, 2]
        if kind == SRC_QPOS:
            rows[i, c] = qpos[a]
        elif kind == SRC_QVEL:
            rows[i, c] = qvel[a]
        elif kind == SRC_STATE:
            rows[i, c] = states[a, b]
        elif kind == SRC_SITE:
            rows[i, c] = site_xpos[a, b]
        elif kind == SRC_AUX:
            rows[i, c] = kernel.aux[a]
        elif kind == SRC_SPRING:
            sp = gather.springs[b]
            stretch = gather.ten_length[a] - sp[1]
            rows[i, c] = sp[0] * stretch + sp[2] * gather.ten_velocity[a]
        else:
            rows[i, c] = gather.constants[c]
    frames, frame_ids, frame_qpos = rec.frames, gather.frame_ids, rec.frame_qpos
    if i % rec.frame_div == 0:
        f = i // rec.frame_div
        if frames.shape[0]:
            for s in range(frame_ids.shape[0]):
                for x in range(3):
                    frames[f, s, x] = site_xpos[frame_ids[s], x]
        if frame_qpos.shape[0]:
            for q in range(qpos.shape[0]):
                frame_qpos[f, q] = qpos[q]


def _run_ticks(i0, n_ticks, clock, plant, ctl, loops, steps, events, rec, rng, queue, queue_rng):
    """Fast ticks ``i0 .. i0 + n_ticks - 1`` of a plant (its records ``plant``; the others:
    see the module docstring and ``ClosedLoop.run_compiled``). Per tick ``i`` (the ``k``-th):
    from the second on (the first one's ran in Python, in the loop's head) the measurement
    (``rng``: the sensors' stream, None for ideal sensors), the compiled controllers that are
    due (every ``div[j]`` ticks: the control state once, then each step, ``_step_axis``, in
    axis order; each output queued where the plant delays them: ``queue``, ``queue_rng``),
    the pushes and actuator commands; then the inputs, the pushes applied, ``clock.substeps``
    physics substeps (``advance_kernel``) and the trace row. (One function, not a chain:
    numba optimises a callee again inside each caller.) Returns the number of ticks
    completed: fewer than ``n_ticks`` when an invariant broke in the last one (its code in
    the kernel's ``report[0]``) or a controller handed the next one back to Python
    (``ctl.status``)."""
    # every array the ticks read out of a record, read once here (each read in the loop would
    # count its reference up and down, atomically, every tick)
    kernel, pushes, gather, sensing, control = (plant.kernel, events.pushes, plant.gather,
                                                plant.sensing, plant.control)
    div, status, step_axis, cs, cmd, y = ctl.div, ctl.status, ctl.step_axis, ctl.cs, ctl.cmd, plant.y
    clock_s, ctrl, qpos, commands = kernel.clock, kernel.ctrl, kernel.qpos, events.commands
    constants, push_state, u_cmd = gather.constants, pushes.state, loops.u_cmd
    for k in range(n_ticks):
        i = i0 + k
        if k > 0:
            measure_axes(sensing, kernel, clock_s[0], rng, y)
            have_cs, ok, s = False, True, 0
            # (numba unrolls this loop over the steps' record types: no continue, break or return)
            for data in literal_unroll(steps):
                j = step_axis[s]
                s += 1
                if ok and j >= 0 and i % div[j] == 0:
                    if not have_cs:  # the state every controller stepping now sees
                        have_cs = True
                        if not control_state(control, kernel, cs):
                            status[0], status[1] = HANDED_BACK, -1
                            ok = False
                    if ok:
                        ok = _step_axis(i / clock.fast_hz, j, data, ctl, y[j], loops)
                        if ok and queue is not None:
                            schedule_output(queue, queue_rng, j, i, cmd[j])
            if not ok:
                return k
            _push_tick(i / clock.fast_hz, pushes)
            _commands(k, ctrl, qpos, commands)
        _inputs(i, loops, y, cmd, rec, queue)
        _apply_pushes(kernel, pushes)
        if gather.push_col >= 0:
            constants[gather.push_col] = push_state[MAGNITUDE]
        if advance_kernel(kernel, clock.substeps, u_cmd) != 0:
            return k
        _record(i, kernel, gather, rec)
    return n_ticks


run_ticks = njit(cache=True)(_run_ticks)
# the same runner, not cached: for steps whose implementation lives outside pneuarm (numba's
# cache would keep their old code after an edit of their file)
run_ticks_fresh = njit(cache=False)(_run_ticks)
