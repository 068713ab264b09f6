"""The closed loop's 1 kHz ticks between two controller steps, in compiled code.

Between controller ticks nothing of the loop needs Python: each fast tick runs the pushes
(``pneuarm.sim.events.PushProgram``), the inner force loops (``pneuarm.control.force_loop.force_pid_step``) or holds the axis's constant input, the
plant's substeps (``pneuarm.plants.kernel``), and writes the trace row, the loop's per-axis
input and the 3-D frames. A runner does that for a run of ticks in one call, so Python runs
only at the controller rate (``pneuarm.sim.loop.run_loop`` decides when it may: no
controller due, no strike, no shaker switching, ideal sensors, no output timing; otherwise the
tick is the Python one, and the two give the same trace bit for bit, tests/test_loop.py).

Controllers step here too (``ClosedLoop._bind_controllers``), the same compiled steps as their
Python ``step``, on the reference's compiled form: a position PID (pneuarm.control.pid) on an
axis that is its piston, and the impedance-bounded MPCs (pneuarm.control.mpc,
``lean_step_at``), on the arm through their joint adapters and its compiled control state, on
the testbed on the piston's own position, once DAQP's C model is set up; each MPC step's diagnostics go to a row that Python turns into the
step's dict after the call (``book_compiled``). A solve that fails hands its tick back to
Python, which finishes the step (DAQP's retry, PIQP's rescue, the fallback) and the tick. So a
testbed run under the PID, and the arm's main job, need Python only at events and every
``pneuarm.sim.loop.COMPILED_SPAN_S`` (so that Ctrl-C is heard).

A plant that supports it offers ``compiled_ticks()`` (a ``pneuarm.plants.kernel.CompiledTicks``:
its kernel's arguments, which runner takes them, and how its trace row is gathered).
``run_ticks`` drives the slider-crank kernel (testbed, arm), ``run_transmission_ticks`` the
kernel of cylinders on any MuJoCo transmission (a user's robot).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from pneuarm.control.force_loop import force_pid_step
from pneuarm.control.mpc import O_F, diagnostics_row, lean_step_at
from pneuarm.control.pid import position_pid_step
from pneuarm.plants.kernel import (
    SRC_AUX,
    SRC_QPOS,
    SRC_QVEL,
    SRC_SITE,
    SRC_SPRING,
    SRC_STATE,
    advance,
    advance_transmission,
    joint_control_state,
)
from pneuarm.pneumatics.cylinder import STATE_P_A, STATE_P_B
from pneuarm.sim.references import spec_derivatives

HOLD, FORCE_PID = 0, 1  # per axis: hold the input u, or run the force PID on f_ref
# per axis: its controller steps in Python (the span ends before its next tick), or it is the
# position PID (pneuarm.control.pid) or an MPC (pneuarm.control.mpc), stepped here as well
PYTHON, POSITION_PID, MPC = 0, 1, 2
# an MPC axis's adapter (ClosedLoop._ctl's adapt rows): a joint adapter's effort from the
# pressures (else the measurement's: eq. 9 in the MPC), gravity fed forward, the cylinder's
A_JOINT, A_GRAVITY, A_AREA_A, A_AREA_B, A_P_ATM = range(5)  # areas and the atmosphere
# push state (PushProgram.state): a push acted at the last tick, qfrc_applied holds pushes,
ACTIVE, PUSHED, MAGNITUDE = range(3)  # the summed push force (N)

# MuJoCo's mj_applyFT (m, d, force, torque, point, body, qfrc_target), pointers as integers
# (the library is loaded by pneuarm.plants.kernel)
_mj_applyFT = types.ExternalFunction("mj_applyFT", types.void(
    types.intp, types.intp, types.intp, types.intp, types.intp, types.intc, types.intp))


@njit(cache=True)
def _push_tick(t, timing, vecs, norms, link_of, totals, on, state) -> None:
    """``pneuarm.sim.events.Push.schedule``'s tick at time ``t``: each push's profile
    (``Push.magnitude``), summed per link (``totals``, ``on``: a link with a non-zero force)
    and in magnitude, if any push acts now or did at the last tick."""
    n = timing.shape[0]
    if n == 0:  # a run without pushes: nothing to evaluate (and no allocation per tick)
        return
    scales = np.zeros(n)
    any_s = False
    for p in range(n):
        start, duration, r = timing[p, 0], timing[p, 1], timing[p, 2]
        tau = t - start
        if tau <= 0 or tau >= duration:
            continue
        scales[p] = min(1.0, tau / r, (duration - tau) / r) if r > 0 else 1.0
        any_s = any_s or scales[p] != 0.0
    if not (state[ACTIVE] != 0.0 or any_s):
        return
    totals[:] = 0.0
    mag = 0.0
    for p in range(n):
        for c in range(3):
            totals[link_of[p], c] += scales[p] * vecs[p, c]
        mag += scales[p] * norms[p]
    for k in range(totals.shape[0]):
        on[k] = totals[k, 0] != 0.0 or totals[k, 1] != 0.0 or totals[k, 2] != 0.0
    state[MAGNITUDE] = mag
    state[ACTIVE] = any_s


@njit(cache=True)
def _apply_pushes(m_addr, d_addr, totals, on, sites, bodies, site_xpos, qfrc, state) -> None:
    """The plant's ``apply_pushes``: the links' forces at their sites into ``qfrc_applied``
    (cleared once after the last push ends), in link order."""
    acting = False
    for k in range(on.shape[0]):
        acting = acting or on[k]
    if not (acting or state[PUSHED] != 0.0):
        return
    state[PUSHED] = acting
    qfrc[:] = 0.0
    torque = np.zeros(3)
    for k in range(on.shape[0]):
        if on[k]:
            force = totals[k].copy()
            point = site_xpos[sites[k]].copy()
            _mj_applyFT(m_addr, d_addr, force.ctypes.data, torque.ctypes.data, point.ctypes.data,
                        bodies[k], qfrc.ctypes.data)


@njit(cache=True)
def _controllers(i, fast_hz, qpos, ctl_kind, ctl_div, ctl_gains, ctl_state, ref_specs, axis_qpos,
                 cmd, f_ref) -> None:
    """Tick ``i``'s steps of the position PIDs compiled here (``ctl_kind``), each every
    ``ctl_div[j]`` ticks as ``ClosedLoop.head`` steps it: the PID on the ideal sensor's
    reading (``qpos[axis_qpos[j]]``), against the reference's compiled form
    (pneuarm.sim.references.spec_derivatives) at the tick's time; its command is the piston
    force (the axis is the piston: unit moment arm, eq. 106)."""
    for j in range(ctl_kind.shape[0]):
        if ctl_kind[j] == POSITION_PID and i % ctl_div[j] == 0:
            r, r_dot, _ = spec_derivatives(ref_specs[j], i / fast_hz)
            cmd[j] = position_pid_step(ctl_gains[j], ctl_state[j], r, r_dot, qpos[axis_qpos[j]])
            f_ref[j] = cmd[j]


@njit(cache=True)
def _mpcs(i, fast_hz, qpos, qvel, states, ctl, cmd, f_ref) -> bool:
    """Tick ``i``'s steps of the MPCs compiled here (``ctl``: see ``ClosedLoop._ctl``), each
    every ``div[j]`` ticks as ``ClosedLoop.head`` steps it (a plant's compiled controllers
    are PIDs, ``_controllers``, or MPCs, not both: ``ClosedLoop._bind_controllers``).

    An MPC (pneuarm.control.mpc, ``lean_step_at``) reads the joint angle and its cylinder's
    pressures with the arm's control state (``joint_control_state``: moment arms, gravity), through the joint
    adapter: the effort of eq. 9 through the moment arm less the gravity feedforward, the
    torque its output plus the feedforward, the piston force that over the moment arm (eq.
    106); on an axis that is its piston (the testbed) it reads ``qpos[axis_qpos[j]]``, with
    a unit moment arm; its diagnostics go to a row of ``diag``.
    Returns False to hand the tick back to Python: the state is not finite (nothing of the
    tick ran; ``status`` = 1, -1), an MPC's solve failed (``status`` = 1, its axis: the
    axes before it stepped) or its output is not finite (2, its axis)."""
    kind, div, axis_qpos, joints, mpc = ctl[0], ctl[1], ctl[5], ctl[6], ctl[7]
    qj, dj, arm_table, g_ax0, g_ax1, g_table = joints
    structs, slot, adapt, cold, diag, count, status, cs = mpc
    t = i / fast_hz
    have_cs = False
    for j in range(kind.shape[0]):
        if kind[j] != MPC or i % div[j] != 0:
            continue
        if not have_cs:  # the state every controller stepping now sees (ClosedLoop.head)
            total = states.sum()
            if qj.shape[0]:  # the arm's joints
                joint_control_state(qpos, qvel, qj, dj, arm_table, g_ax0, g_ax1, g_table, cs)
                total += cs[0].sum()
            else:  # axes that are their pistons (the testbed): unit moment arms, no gravity
                for a in range(axis_qpos.shape[0]):
                    if axis_qpos[a] >= 0:
                        cs[0, a], cs[2, a], cs[3, a] = qpos[axis_qpos[a]], 1.0, 0.0
                        total += cs[0, a]
            if not math.isfinite(total):
                status[0], status[1] = 1, -1
                return False
            have_cs = True
        p_a, p_b = states[j, STATE_P_A], states[j, STATE_P_B]
        a = adapt[j]
        ff = cs[3, j] if a[A_GRAVITY] != 0.0 else 0.0
        f_n = math.nan
        if a[A_JOINT] != 0.0:  # JointAdapter.step: eq. 9 through the moment arm, less g
            f_n = cs[2, j] * (p_a * a[A_AREA_A] - p_b * a[A_AREA_B]
                              - a[A_P_ATM] * (a[A_AREA_A] - a[A_AREA_B])) - ff
        k = structs[slot[j]]
        if not lean_step_at(k, t, cs[0, j], p_a, p_b, f_n, cold[j] != 0):
            status[0], status[1] = 1, j
            return False
        cold[j] = 0
        effort = k.io[O_F] + ff
        cmd[j] = effort
        if not math.isfinite(effort):
            status[0], status[1] = 2, j
            return False
        f_ref[j] = effort / cs[2, j]
        diagnostics_row(k, diag[j, count[j]], t, ff)
        count[j] += 1
    return True


@njit(cache=True)
def _inputs(i, mode, f_ref, pid_gains, pid_state, states, u_cmd, u_rows, cmd, f_ref_rows,
            cmd_rows) -> None:
    """Tick ``i``'s per-axis inputs: the force PID (eq. 9 on the chambers' pressures, ideal
    sensors) or the held input; recorded in ``u_rows[i]``, with the loop's force reference
    and command (``f_ref_rows[i]``, ``cmd_rows[i]``)."""
    for j in range(mode.shape[0]):
        if mode[j] == FORCE_PID:
            g, z = pid_gains[j], pid_state[j]
            u_cmd[j], z[0], z[1], z[2] = force_pid_step(
                f_ref[j], states[j, STATE_P_A], states[j, STATE_P_B], z[0], z[1], g[0], g[1],
                g[2], g[3], g[4], g[5], g[6], g[7], g[8], g[9], g[10], g[11])
        u_rows[i, j] = u_cmd[j]
        f_ref_rows[i, j] = f_ref[j]
        cmd_rows[i, j] = cmd[j]


@njit(cache=True)
def _commands(k, ctrl, qpos, index, source, values) -> None:
    """Tick ``k``'s actuator commands (``pneuarm.sim.events.CtrlProgram``: the shaker)."""
    for w in range(index.shape[0]):
        ctrl[index[w]] = values[k, w] if source[w] < 0 else qpos[source[w]]


@njit(cache=True)
def _record(i, sources, constants, qpos, qvel, states, site_xpos, aux, ten_length,
            ten_velocity, springs, rows, frame_ids, frame_div, frames) -> None:
    """Tick ``i``'s trace row (``sources``: one (SRC_*, a, b) per column) and, every
    ``frame_div`` ticks, the world positions of the frame sites."""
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
            rows[i, c] = aux[a]
        elif kind == SRC_SPRING:
            stretch = ten_length[a] - springs[b, 1]
            rows[i, c] = springs[b, 0] * stretch + springs[b, 2] * ten_velocity[a]
        else:
            rows[i, c] = constants[c]
    if frames.shape[0] and i % frame_div == 0:
        for s in range(frame_ids.shape[0]):
            for x in range(3):
                frames[i // frame_div, s, x] = site_xpos[frame_ids[s], x]


@njit(cache=True)
def _tick_start(k, i, m_addr, d_addr, ctrl, qpos, qvel, states, site_xpos, u_cmd, mode, f_ref,
                pid_gains, pid_state, constants, u_rows, fast_hz, timing, vecs, norms, link_of,
                totals, on, sites, bodies, qfrc, state, push_col, ctrl_index, ctrl_source,
                ctrl_values, cmd, f_ref_rows, cmd_rows, ctl, mpcs) -> bool:
    """Tick ``i`` (the ``k``-th of a run) up to its substeps: the compiled MPCs, the pushes,
    actuator commands and compiled PIDs (from the second tick on: the first one's ran in
    Python, in the loop's head), the inputs, the pushes applied and the traced push force.
    ``ctl``: the compiled controllers (``_mpcs``, ``_controllers``); ``mpcs``: None when no
    MPC steps in these ticks (numba then compiles a runner without them: with the MPCs'
    code in it the testbed's ticks under the PID took 1.18x as long). Returns False, with
    nothing else of the tick done, when the MPCs hand the tick back to Python."""
    if k > 0:
        if mpcs is not None:  # (None: no MPC steps here, and none is compiled in)
            if not _mpcs(i, fast_hz, qpos, qvel, states, ctl, cmd, f_ref):
                return False
        _push_tick(i / fast_hz, timing, vecs, norms, link_of, totals, on, state)
        _commands(k, ctrl, qpos, ctrl_index, ctrl_source, ctrl_values)
        _controllers(i, fast_hz, qpos, ctl[0], ctl[1], ctl[2], ctl[3], ctl[4], ctl[5], cmd, f_ref)
    _inputs(i, mode, f_ref, pid_gains, pid_state, states, u_cmd, u_rows, cmd, f_ref_rows,
            cmd_rows)
    _apply_pushes(m_addr, d_addr, totals, on, sites, bodies, site_xpos, qfrc, state)
    if push_col >= 0:
        constants[push_col] = state[MAGNITUDE]
    return True


@njit(cache=True)
def run_ticks(i0, n_ticks, substeps, m_addr, d_addr, dt, qpos, qvel, ctrl, dof_damping, states,
              const_rows, qadr, dadr, cadr, site_xpos, loops, loop_tol_m, branches, branch_sign,
              normal, report, u_cmd, mode, f_ref, pid_gains, pid_state, sources, constants,
              rows, u_rows, frame_ids, frame_div, frames, fast_hz, timing, vecs, norms, link_of,
              totals, on, sites, bodies, qfrc, state, push_col, ctrl_index, ctrl_source,
              ctrl_values, ten_length, ten_velocity, springs, cmd, f_ref_rows, cmd_rows, ctl,
              mpcs):
    """Fast ticks ``i0 .. i0 + n_ticks - 1`` on the slider-crank kernel (``advance``): per tick
    the pushes (``PushProgram``: timing, vectors, ..., ``state``) and actuator commands
    (``CtrlProgram``: ctrl_index, ...; both from the second tick on: the first one's ran in
    Python), the inputs, the pushes applied, ``substeps`` physics substeps, the trace row
    ``rows[i]`` and input ``u_rows[i]``.
    Returns the number of ticks completed: fewer than ``n_ticks`` when an invariant broke in
    the last one (its code in ``report[0]``) or the controllers handed the next one back to
    Python (``_mpcs``)."""
    for k in range(n_ticks):
        i = i0 + k
        if not _tick_start(k, i, m_addr, d_addr, ctrl, qpos, qvel, states, site_xpos, u_cmd,
                           mode, f_ref, pid_gains, pid_state, constants, u_rows, fast_hz, timing,
                           vecs, norms, link_of, totals, on, sites, bodies, qfrc, state,
                           push_col, ctrl_index, ctrl_source, ctrl_values, cmd, f_ref_rows,
                           cmd_rows, ctl, mpcs):
            return k
        code = advance(m_addr, d_addr, substeps, dt, qpos, qvel, ctrl, dof_damping, states,
                       const_rows, u_cmd, qadr, dadr, cadr, site_xpos, loops, loop_tol_m,
                       branches, branch_sign, normal, report)
        if code != 0:
            return k
        _record(i, sources, constants, qpos, qvel, states, site_xpos, qpos[:0], ten_length,
                ten_velocity, springs, rows, frame_ids, frame_div, frames)
    return n_ticks


@njit(cache=True)
def run_transmission_ticks(i0, n_ticks, substeps, m_addr, d_addr, dt, qpos, qvel, act_length,
                           act_velocity, ctrl, biasprm, states, const_rows, aadr, cadr, length0,
                           strokes, report, site_xpos, u_cmd, mode, f_ref, pid_gains, pid_state,
                           sources, constants, rows, u_rows, frame_ids, frame_div, frames, fast_hz,
                           timing, vecs, norms, link_of, totals, on, sites, bodies, qfrc, state,
                           push_col, ctrl_index, ctrl_source, ctrl_values, ten_length,
                           ten_velocity, springs, cmd, f_ref_rows, cmd_rows, ctl, mpcs):
    """``run_ticks`` on the kernel of cylinders on any transmission (``advance_transmission``);
    the trace's ``SRC_AUX`` columns are the strokes."""
    for k in range(n_ticks):
        i = i0 + k
        if not _tick_start(k, i, m_addr, d_addr, ctrl, qpos, qvel, states, site_xpos, u_cmd,
                           mode, f_ref, pid_gains, pid_state, constants, u_rows, fast_hz, timing,
                           vecs, norms, link_of, totals, on, sites, bodies, qfrc, state,
                           push_col, ctrl_index, ctrl_source, ctrl_values, cmd, f_ref_rows,
                           cmd_rows, ctl, mpcs):
            return k
        code = advance_transmission(m_addr, d_addr, substeps, dt, qpos, qvel, act_length,
                                    act_velocity, ctrl, biasprm, states, const_rows, u_cmd, aadr,
                                    cadr, length0, strokes, report)
        if code != 0:
            return k
        _record(i, sources, constants, qpos, qvel, states, site_xpos, strokes, ten_length,
                ten_velocity, springs, rows, frame_ids, frame_div, frames)
    return n_ticks


RUNNERS = {"slider": run_ticks, "transmission": run_transmission_ticks}
