"""THE closed loop, for every plant: controllers at their rates, inner force loops at the fast
rate, the plant's physics at its substep rate.

    every fast tick (1 kHz):          measure; events (pushes, strikes, shaker, bound changes)
        every controller tick:        effort_j = adapter_j.step(...)   (controller + feedforward)
                                      F_ref_j = effort_j / (ds_j/dq_j)  (eq. 106; 1 on the testbed)
        per axis                      force loop F_ref -> valve voltage (or area/voltage outputs)
        plant.advance(substeps)       pneumatics + MuJoCo at 5 kHz (plants/kernel.py)
        record the tick

Signals are kept in memory at the fast tick as a ``pneuarm.signals.Trace``; ``sim/record.py``
writes it to Rerun (.rrd) and Parquet.

``run_loop`` runs the ticks between Python ticks in compiled code where it may
(``pneuarm.sim.compiled``, ``ClosedLoop.compiled_span``): each span's first tick's ``head``
(measure, events, controllers) is Python; the rest of that tick and the following ticks up to
the next tick of a controller stepped in Python (force loops, substeps, trace; controllers
with a compiled step, ``pneuarm.control.base.Controller.compiled_step``, step inside them)
are one compiled call. The loop knows no concrete controller: it asks each for its compiled
step, its rate, its force loop and its stiffness bound through ``Controller``'s methods.
Ticks that need Python (a strike's first tick and the tick after it, where the hand is placed
and parked; the shaker engaging or releasing) run through ``tail`` one by one; pushes, the
hand's drive along a strike, the shaker's commands, the sensors (noise,
quantisation, filters: ``pneuarm.plants.sensing``) and the output timing (delays, jitter,
lost steps: ``pneuarm.sim.output_timing``) run in the compiled ticks.
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pneuarm import arguments as check
from pneuarm.control.base import D_FF, D_STEP, D_T, Controller, compiled_step
from pneuarm.control.force_loop import make_force_loop
from pneuarm.dispatch import compiled_entry
from pneuarm.invariants import SimulationDiverged
from pneuarm.pneumatics.valve import voltage_for_area
from pneuarm.references import kernel_spec
from pneuarm.signals import AXIS_COLUMNS, Reference, Trace
from pneuarm.sim.adapters import (
    A_A_MAX,
    A_U_MAX,
    A_U_MIN,
    A_U_OFF,
    A_VALVE_AREA,
    ADAPTER_SIZE,
    AxisAdapter,
)
from pneuarm.sim.compiled import (
    FORCE_PID,
    HOLD,
    NO_STEPS,
    NOT_FINITE,
    RAN,
    Clock,
    Controllers,
    EventTicks,
    ForceLoops,
    Recorder,
    run_ticks,
    run_ticks_fresh,
)
from pneuarm.sim.events import CtrlProgram, PushProgram, schedules
from pneuarm.sim.output_timing import output_queue, release_outputs, schedule_output

LOOP_COLUMNS = ("_u", "_f_ref", "_cmd", "_k_max")  # per axis, written by the loop (and "_ref")
# The longest run of compiled ticks, in simulated seconds: Python handles a signal (Ctrl-C)
# only between compiled calls, and a testbed run under the compiled PID would otherwise be one
# call (a 600 s run took 40 s to answer Ctrl-C); 0.25 s is ~10 ms of wall time there
COMPILED_SPAN_S = 0.25
# The shortest run of compiled ticks: one tick costs less in Python than a compiled call's
# set-up (a Python PID at 1 kHz: 80 -> 60 us per tick on the testbed, 123 -> 110 on the arm;
# two ticks are cheaper compiled: 47 against 51 us; `pneuarm bench sim`)
MIN_COMPILED_TICKS = 2


@dataclass
class AxisLoop:
    """What drives one axis: a controller tracking a reference, through an adapter."""

    controller: Controller
    reference: Reference
    adapter: AxisAdapter | None = None  # default: the identity

    def __post_init__(self) -> None:
        check.instance("AxisLoop controller", self.controller, Controller)
        if not (callable(self.reference) and callable(getattr(self.reference, "derivatives", None))):
            raise TypeError(f"AxisLoop reference = {self.reference!r}: must be a "
                            "pneuarm.signals.Reference (callable, with derivatives(t))")
        check.instance("AxisLoop adapter", self.adapter, AxisAdapter, optional=True)
        if self.adapter is None:
            self.adapter = AxisAdapter(self.controller)
        elif self.adapter.controller is not self.controller:
            raise ValueError("AxisLoop: the adapter must wrap the axis's controller")


@dataclass
class _LoopState:
    """What the event schedules may touch: the axes' controllers and recorded bounds."""

    axes: Sequence[AxisLoop]
    k_max: np.ndarray = field(default_factory=lambda: np.zeros(0))


def rate_divisor(slow_hz: float, fast_hz: float, what: str) -> int:
    """fast_hz / slow_hz as an integer >= 1, or a ValueError naming ``what``."""
    div = fast_hz / slow_hz
    if not (math.isfinite(div) and abs(div - round(div)) <= 1e-9 and round(div) >= 1):
        raise ValueError(f"{what}: must divide {fast_hz:g} Hz")
    return int(round(div))


class TickRecord:
    """Where ``ClosedLoop.run_ticks`` writes tick ``i``'s row: the plant's trace row
    (``rows[i]``), the loop's columns (``loop[m, i]``, ``LOOP_COLUMNS``) and, every
    ``frame_div`` ticks, the 3-D frame of the plant's sites and its model's ``qpos`` (a plant
    with a MuJoCo model: the recording's body poses, ``pneuarm.sim.record.BodyPoses``)."""

    def __init__(self, plant, n_axes: int, n_ticks: int, fast_hz: float, frame_hz: float) -> None:
        self.rows = np.empty((n_ticks, len(plant.state_columns)))
        self.loop = np.empty((len(LOOP_COLUMNS), n_ticks, n_axes))
        self.frame_div = max(int(round(fast_hz / frame_hz)), 1)
        n_frames = (n_ticks + self.frame_div - 1) // self.frame_div if plant.frame_sites else 0
        self.frames = np.empty((n_frames, len(plant.frame_sites), 3))
        data = getattr(plant, "data", None)
        n_poses = (n_ticks + self.frame_div - 1) // self.frame_div if data is not None else 0
        # (zeros: compiled ticks stepping a robot's model alone write its leading columns; the
        # parked hand's, at its slides' origin, are 0: pneuarm.plants.hand.RobotAlone)
        self.frame_qpos = np.zeros((n_poses, 0 if data is None else len(data.qpos)))
        self.compiled = Recorder(self.rows, self.loop[0], self.loop[1], self.loop[2],
                                 self.frames, self.frame_div, self.frame_qpos)  # the compiled ticks' view


class ClosedLoop:
    """The per-tick logic of the loop on one plant, shared by ``run_loop`` and the environment.

    ``start(rng, x0)`` resets the plant, the adapters, the force loops and the event schedules
    and returns ``tick(i) -> u``: measure, run the events of fast tick ``i``, step the controllers
    due, and return the per-axis plant inputs (valve voltages, or force references on a plant
    with ``input == "force"``) to hold over the tick's substeps. The latest per-axis command
    (as computed), piston force reference (as acting) and stiffness bound are kept in ``cmd``,
    ``f_ref``, ``k_max``. A plant's ``timing`` (``pneuarm.params.TimingParams``) delays the
    controller outputs: queued, applied ``control_delay_periods`` controller periods plus
    ``delay_ticks`` fast ticks (+ jitter)
    after the measurement they used; ``overruns`` counts the lost ones.
    """

    def __init__(self, plant, axes: Sequence[AxisLoop], *, events: Sequence = (),
                 fast_hz: float = 1000.0, keep_diagnostics: bool = True,
                 on_control: Callable[[int, float], Any] | None = None) -> None:
        missing = [a for a in ("name", "axes", "input", "substeps_per_s", "reset", "advance",
                               "measure", "control_state", "trace_row") if not hasattr(plant, a)]
        if missing:
            raise TypeError(f"plant = {plant!r}: not a pneuarm plant (pneuarm.plants.base.Plant); "
                            f"it has no {', '.join(missing)}")
        axes = check.sequence("axes", axes, check.of_type(AxisLoop))
        events = check.sequence("events", events, lambda n, v: v)
        check.number("fast_hz", fast_hz, 0.0, lo_open=True, unit="Hz")
        check.flag("keep_diagnostics", keep_diagnostics)
        if on_control is not None and not callable(on_control):
            raise TypeError(f"on_control = {on_control!r}: must be callable as on_control(axis, t) or None")
        names = [ax.name for ax in plant.axes]
        if len(axes) != len(names):
            raise ValueError(f"{len(axes)} axis loops for the {len(names)} axes {names} of {plant.name}")
        self.substeps = rate_divisor(fast_hz, plant.substeps_per_s,
                                     f"fast_hz = {fast_hz:g} (the physics rate of {plant.name})")
        self.rates = [ax.controller.rate_hz for ax in axes]
        self.divs = [rate_divisor(r, fast_hz, f"{names[j]} controller rate_hz = {r:g} (fast_hz)")
                     for j, r in enumerate(self.rates)]
        self.outputs = [ax.controller.output for ax in axes]
        if plant.input == "force" and any(o != "force" for o in self.outputs):
            raise ValueError(f"plant {plant.name!r} takes force references: controllers must output force")
        self.plant, self.axes, self.names, self.events = plant, list(axes), names, tuple(events)
        self.fast_hz, self.keep_diagnostics, self.on_control = fast_hz, keep_diagnostics, on_control
        self._span_max = max(int(round(COMPILED_SPAN_S * fast_hz)), 1)  # ticks per compiled call
        n_ax = len(axes)
        self.cmd, self.f_ref, self.u = np.zeros(n_ax), np.full(n_ax, math.nan), np.zeros(n_ax)
        self.k_max = np.full(n_ax, math.nan)
        self.diagnostics: list[list[dict[str, Any]]] = [[] for _ in axes]

    def start(self, rng: np.random.Generator, x0: Sequence[float] | None = None) -> Callable[[int], np.ndarray]:
        """Reset everything at rest at ``x0`` (default: the references at t = 0); the tick function."""
        q0 = np.array([float(ax.reference(0.0)) for ax in self.axes] if x0 is None else x0, float)
        self.plant.reset(q0, rng)
        loops = self._reset_axes(q0)
        ticks = schedules(self.events, self.plant, _LoopState(self.axes, self.k_max))
        self._event_ticks = ticks
        # Output timing (plant.timing): in the ideal loop a controller's output acts in the
        # tick it was computed; with a delay it is queued
        self._queue = output_queue(self.plant, self.divs)
        self.delayed = self._queue is not None
        # its own stream: the sensor noise stays as without it
        self._queue_rng = rng.spawn(1)[0] if self.delayed else None
        self.overruns = self._queue.overruns if self.delayed else np.zeros(len(self.axes), np.int64)
        self._setup_compiled(loops, ticks)
        head, tail = self._tick_functions(loops, ticks)
        return lambda i: tail(i, head(i))

    def _reset_axes(self, q0: np.ndarray) -> list:
        """The adapters (and their controllers) and force loops reset for this run; the
        recorded bounds, commands and diagnostics cleared. Returns the force loops (None on
        an axis without one)."""
        plant, loops = self.plant, []
        for j, ax in enumerate(self.axes):
            info = ax.adapter.reset(plant, j, q0, 1.0 / self.rates[j])
            fl = None
            if self.outputs[j] == "force" and plant.input == "voltage":
                fl = make_force_loop(ax.controller.force_loop)
                fl.reset(info, 1.0 / self.fast_hz)
            loops.append(fl)
        self.k_max[:] = [ax.controller.stiffness_bound() for ax in self.axes]
        self._force_loops = loops
        self.f_ref[:] = math.nan
        self.cmd[:] = 0.0
        self.diagnostics = [[] for _ in self.axes]
        return loops

    def _setup_compiled(self, loops: list, ticks: list) -> None:
        """Whether the ticks between Python ticks may run compiled (pneuarm.sim.compiled): every
        force loop one with a compiled form (every axis with one, with output timing: a held
        input would change within the ticks when its delayed output arrives), every event able
        to say when it next acts, and the plant must offer them (``compiled_ticks``); the
        pushes' and the shaker's programs; the records."""
        pid_loops = [None if fl is None else fl.compiled() for fl in loops]
        self._compiled_ok = ((not self.delayed or all(pl is not None for pl in pid_loops))
                             and hasattr(self.plant, "compiled_ticks")
                             and all(fl is None or pl is not None for fl, pl in zip(loops, pid_loops))
                             and all(hasattr(tk, "next_busy") or hasattr(tk, "program")
                                     for tk in ticks))
        programs = [tk.program for tk in ticks if hasattr(tk, "program")]
        self._push = programs[0] if programs else PushProgram([], [], [False], self.plant)
        self._commanders = [tk.commands for tk in ticks if hasattr(tk, "commands")]
        self._no_commands = CtrlProgram.of([], [], np.zeros((0, 0)))
        self._entry = None  # (runner, its records, their compiled entry point): _call_runner
        if self._compiled_ok:
            self._bind_ticks(pid_loops)

    def _tick_functions(self, loops: list, ticks: list) -> tuple[Callable, Callable]:
        """``head(i, resume=None) -> ys`` and ``tail(i, ys) -> u`` of this run (closures over
        the run's arrays: the Python tick's hot path)."""
        plant, fast_hz, queue, queue_rng = self.plant, self.fast_hz, self._queue, self._queue_rng
        cmd, f_ref, u, diags = self.cmd, self.f_ref, self.u, self.diagnostics
        divs, outputs, names = self.divs, self.outputs, self.names
        refs = [ax.reference for ax in self.axes]
        adapters = [ax.adapter for ax in self.axes]
        controllers = [ax.controller for ax in self.axes]
        needs_other_acc = [ad.feedforward == "full" for ad in adapters]
        consts = plant.consts
        voltage_in = plant.input == "voltage"
        keep_diagnostics, on_control = self.keep_diagnostics, self.on_control
        measure, control_state = plant.measure, plant.control_state
        n_ax = range(len(self.axes))
        f_new, cmd_use = (queue.f_new, queue.cmd_use) if queue is not None else (f_ref, cmd)
        ctx = None

        def head(i: int, resume: int | None = None) -> list:
            """Tick ``i`` up to its inputs: measure, the events, the controllers due.
            ``resume``: the compiled ticks handed tick ``i`` back after the axes before
            ``resume`` stepped and its compiled step did not finish (``run_compiled``):
            those are skipped, its step is finished here."""
            nonlocal ctx
            t = i / fast_hz  # exact tick times (MuJoCo's clock accumulates rounding)
            ys = measure()
            for event_tick in ticks:
                event_tick(t)
            stepping = [i % d == 0 for d in divs]
            if any(stepping):  # the state every controller stepping now sees
                ctx = control_state()
                # a NaN or an infinity anywhere makes the sums non-finite (no overflow at
                # these magnitudes); cheaper than isfinite on each array, and Python's sum of
                # a few dozen floats cheaper than numpy's
                if not math.isfinite(sum(ctx.q.tolist()) + sum(plant.states.ravel().tolist())):
                    raise SimulationDiverged(f"non-finite state of {plant.name} at t = {t:.4f} s")
            for j in n_ax:
                if stepping[j]:
                    if resume is not None and j <= resume:
                        if j < resume:
                            continue  # stepped in the compiled ticks
                        cmd[j] = adapters[j].finish_compiled(t, ctx)
                    else:
                        other = refs[1 - j].derivatives(t)[2] if needs_other_acc[j] else 0.0
                        cmd[j] = adapters[j].step(t, ys[j], refs[j], ctx, other)
                    if not math.isfinite(cmd[j]):
                        raise SimulationDiverged(f"{names[j]} controller {controllers[j].name!r} "
                                                 f"returned {cmd[j]} at t = {t:.4f} s")
                    if keep_diagnostics:
                        d = controllers[j].diagnostics()
                        if d:
                            diags[j].append({"t": t, "tau_ff": adapters[j].tau_ff, **d})
                    if outputs[j] == "force":  # effort -> piston force (eq. 106)
                        f_new[j] = adapters[j].piston_force(cmd[j], ctx)
                    if queue is not None:
                        schedule_output(queue, queue_rng, j, i, cmd[j])
                    if on_control is not None:
                        on_control(j, t)
            return ys

        def axis_input(j: int, y) -> float:
            """Axis ``j``'s plant input over this tick (the force loop steps on ``y``)."""
            if outputs[j] == "force":
                return loops[j].step(f_ref[j], y) if voltage_in else f_ref[j]
            c = consts[j]
            if outputs[j] == "area":
                return voltage_for_area(cmd_use[j], c.u_off, c.u_min, c.u_max, c.a_max)
            return min(max(cmd_use[j], c.u_min), c.u_max)  # "voltage"

        def tail(i: int, ys: list) -> np.ndarray:
            """The per-axis inputs of tick ``i``, after ``head(i)``."""
            for j in n_ax:
                if queue is not None:
                    release_outputs(queue, j, i, f_ref)
                u[j] = axis_input(j, ys[j])
            return u

        self.head, self.tail, self._axis_input = head, tail, axis_input
        return head, tail

    def run_ticks(self, i: int, n: int, rec: TickRecord, compiled: bool = True) -> int:
        """Ticks ``i .. n - 1`` (after ``start``): each tick's ``head``, then either the ticks
        up to the next Python controller tick in compiled code (``compiled_span``) or the Python
        ``tail`` and the plant's substeps; the rows go to ``rec``. Returns how many ticks ran
        compiled."""
        plant, sub, u, f_ref, cmd, k_max = (self.plant, self.substeps, self.u, self.f_ref,
                                            self.cmd, self.k_max)
        advance, trace_row, head, tail = plant.advance, plant.trace_row, self.head, self.tail
        buf, frames, frame_div, frame_qpos = rec.rows, rec.frames, rec.frame_div, rec.frame_qpos
        u_buf, f_ref_buf, cmd_buf, k_max_buf = rec.loop
        span = self.compiled_span if compiled else lambda i, n: None
        n_compiled = 0
        resume = None  # a tick the compiled ticks handed back (run_compiled)
        while i < n:
            ys = head(i, resume if resume is not None and resume >= 0 else None)
            block = span(i, n) if resume is None else None
            resume = None
            if block is not None:  # up to the next Python controller tick, compiled
                k, ct = block
                done, resume = self.run_compiled(ct, i, k, rec)
                k_max_buf[i:i + done] = k_max
                i += done
                n_compiled += done
                continue
            tail(i, ys)
            advance(sub, u)
            buf[i] = trace_row()
            u_buf[i] = u
            f_ref_buf[i] = f_ref
            cmd_buf[i] = cmd
            k_max_buf[i] = k_max
            if i % frame_div == 0:
                if len(frames):
                    frames[i // frame_div] = plant.site_positions()
                if len(frame_qpos):
                    frame_qpos[i // frame_div] = plant.data.qpos
            i += 1
        return n_compiled

    def _bind_ticks(self, pid_loops: list) -> None:
        """The records of the compiled ticks (pneuarm.sim.compiled), once per run: the force
        loops (their gains and one state, stepped by ``ForcePID.step`` and by the runner),
        the controllers' axes, adapters and references, and which axes' controllers may step
        there (``_compilable``): an adapter and a reference with compiled forms, a force loop,
        a plant with a compiled control state, no ``on_control`` callback."""
        n_ax = len(self.axes)
        mode = np.array([HOLD if pl is None else FORCE_PID for pl in pid_loops], np.int64)
        gains = np.array([np.zeros(12) if pl is None else pl[0] for pl in pid_loops])
        pid_state = np.zeros((n_ax, 3))
        for j, pl in enumerate(pid_loops):
            if pl is not None:  # one state, stepped by ForcePID.step and by the runner
                pid_state[j] = pl[1]
                self._force_loops[j].state = pid_state[j]
        # the plant's input array: CompiledTicks.u_cmd, set at each span
        f_new = self._queue.f_new if self.delayed else self.f_ref
        self._loops_rec = ForceLoops(mode, np.zeros(n_ax), self.f_ref, f_new, gains, pid_state)
        specs = [kernel_spec(ax.reference) for ax in self.axes]
        adapt = np.zeros((n_ax, ADAPTER_SIZE))
        self._compilable = np.zeros(n_ax, bool)
        for j, ax in enumerate(self.axes):
            row = ax.adapter.compiled_row()
            if row is None or specs[j] is None or self.on_control is not None:
                continue
            if mode[j] == FORCE_PID and self.outputs[j] == "force":
                adapt[j] = row
                self._compilable[j] = True
            elif (mode[j] == HOLD and self.outputs[j] == "area" and not self.delayed
                  and not row.any()):  # a valve area on a plain axis: the valve inverse
                c = self.plant.consts[j]
                adapt[j, A_VALVE_AREA] = 1.0
                adapt[j, [A_U_OFF, A_U_MIN, A_U_MAX, A_A_MAX]] = c.u_off, c.u_min, c.u_max, c.a_max
                self._compilable[j] = True
        # what every span reads, as plain lists (a span's Python is what an environment's
        # step and a Python controller's tick pay, once each)
        self._compilable_axes = [int(j) for j in np.flatnonzero(self._compilable)]
        self._hold_axes = [j for j in range(n_ax) if mode[j] == HOLD]
        self._busy_ticks = [tk for tk in self._event_ticks if hasattr(tk, "next_busy")]  # (the
        # pushes run in the compiled ticks)
        self._events_rec = EventTicks(self._push.record, self._no_commands)
        self._events_alone = None  # the events' record with the pushes acting on other data
        # than the plant's (a kernel stepping a robot's model alone: CompiledTicks.data)
        spec_rows = np.zeros((n_ax, max([1] + [len(sp) for sp in specs if sp is not None])))
        for j, sp in enumerate(specs):
            if sp is not None:
                spec_rows[j, :len(sp)] = sp
        rows = self._span_max // min(self.divs) + 2  # the most steps of one axis in a span
        self._ctl_rec = Controllers(np.array(self.divs, np.int64), adapt, spec_rows,
                                    self.cmd, np.zeros((4, n_ax)),
                                    np.full(1, -1, np.int64), np.zeros((n_ax, rows, D_STEP)),
                                    np.zeros(n_ax, np.int64), np.zeros(2, np.int64))
        self._steps = NO_STEPS
        self._step_axes = [-1]  # ctl.step_axis's entries, as a list
        self._widths = np.zeros(n_ax, np.int64)
        # the compiled ticks wait up to three periods of the slowest axis whose controller offers
        # a compiled step (``Controller.compiles``) for every such step to be ready (an MPC's
        # from its third step): numba would otherwise compile a second runner specialisation
        # for the first periods
        self._all_ready = False
        declared = [j for j in np.flatnonzero(self._compilable) if self.axes[j].controller.compiles()]
        self._ready_wait = 3 * max([int(self.divs[j]) for j in declared], default=0)
        self._clock = Clock(float(self.fast_hz), int(self.substeps))

    def compiled_span(self, i: int, n: int):
        """After ``head(i)``: (k, the plant's ``CompiledTicks``) if ticks ``i .. i + k - 1`` may run
        compiled (``run_compiled``): up to the next tick of a controller stepped in Python
        (the compiled ones step inside: ``Controller.compiled_step``), the next tick an event
        acts, ``COMPILED_SPAN_S`` on, or ``n``. None when tick ``i`` needs the Python ``tail``,
        and when the next tick is a Python controller's (``MIN_COMPILED_TICKS``)."""
        if not self._compiled_ok:
            return None
        ct = self.plant.compiled_ticks()
        if ct is None:
            return None
        steps, axes_now, widths, divs = [], [], self._widths, self.divs
        compilable = self._compilable_axes if ct.ticks.control is not None else ()
        for j in compilable:
            cstep = self.axes[j].controller.compiled_step()
            if cstep is not None:
                steps.append(cstep.data)
                axes_now.append(j)
                widths[j] = cstep.diagnostics_width
        if len(axes_now) < len(compilable) and not self._all_ready and i < self._ready_wait:
            return None
        self._all_ready = True
        self._axes_now = axes_now
        python_next = i + self._span_max  # the next tick of a controller stepped in Python
        for j, d in enumerate(divs):
            if j not in axes_now and (i // d + 1) * d < python_next:
                python_next = (i // d + 1) * d
        if python_next - i < MIN_COMPILED_TICKS:
            return None  # the next tick is a Python controller's: this one is Python's too
        stop = min(n, python_next)
        if self._busy_ticks:
            t_next = (i + 1) / self.fast_hz
            for event_tick in self._busy_ticks:  # conservative: a tick early is only slower
                busy = event_tick.next_busy(t_next) * self.fast_hz
                if busy < stop:
                    stop = max(i + 1, math.floor(busy))
        if steps:
            self._steps = tuple(steps)
            self._external = any(compiled_step.is_external(d) for d in steps)
        else:
            self._steps, self._external = NO_STEPS, False
        return stop - i, ct

    def _controllers_now(self) -> Controllers:
        """The controllers' record of this span: the step axes, a diagnostics buffer as wide
        as the widest step (grown when a step needs more), cleared counts and status."""
        ctl = self._ctl_rec
        axes_now = self._axes_now or [-1]
        width = D_STEP + max([int(self._widths[j]) for j in self._axes_now], default=0)
        if width > ctl.diag.shape[2] or len(axes_now) != len(ctl.step_axis):
            ctl = ctl._replace(
                step_axis=np.array(axes_now, np.int64),
                diag=ctl.diag if width <= ctl.diag.shape[2] else np.zeros(ctl.diag.shape[:2] + (width,)))
            self._ctl_rec = ctl
        elif axes_now != self._step_axes:
            ctl.step_axis[:] = axes_now
        self._step_axes = axes_now
        ctl.count.fill(0)
        ctl.status.fill(0)
        return ctl

    def _call_runner(self, runner, i: int, k: int, records: tuple) -> int:
        """``runner(i, k, *records)``. numba's dispatcher works out the types of the records on
        every call (about 30 us for the loop's: an environment's step pays it once per control
        step); while they are the very objects of the last call, of the types numba compiled
        it for, the call goes to that compilation's entry point directly. (Records are
        immutable tuples of arrays, scalars and records, so the same objects are the same
        types; the steps' tuple is compared element by element, the events by their pushes'
        record: their actuator commands, new for every span of a run with strikes or a
        shaker, are of one type, ``CtrlProgram.of``'s.)"""
        key = records[:4] + records[4] + (records[5].pushes,) + records[6:]
        last = self._entry
        if (last is not None and last[0] is runner and len(last[1]) == len(key)
                and all(map(operator.is_, last[1], key))):
            return last[2](i, k, *records)
        done = runner(i, k, *records)
        entry = compiled_entry(runner, (i, k, *records))  # (None for a test's counting wrapper)
        self._entry = (runner, key, runner if entry is None else entry)
        return done

    def run_compiled(self, ct, i: int, k: int, rec: TickRecord) -> tuple[int, int | None]:
        """Ticks ``i .. i + k - 1`` in compiled code, ``head(i)`` done: the compiled
        controllers' steps, the pushes, force loops or held inputs, the substeps, and in
        ``rec`` the trace rows, the loop's inputs, force references and commands, and the
        frames. Returns how many ticks ran, and None, or the axis whose compiled step handed
        the next tick back (its step is to be finished in Python, ``head``; -1: the whole
        tick is Python's)."""
        loops = self._loops_rec
        if loops.u_cmd is not ct.u_cmd:
            loops = self._loops_rec = loops._replace(u_cmd=ct.u_cmd)
        for j in self._hold_axes:
            loops.u_cmd[j] = self._axis_input(j, None)
        ctl = self._controllers_now()
        pushes = self._push
        pushes.load(self.plant)
        events = self._events_rec
        if ct.data is not None:  # the kernel steps other data than the plant's: the pushes act there
            record = pushes.record_on(ct.data)
            if self._events_alone is None or self._events_alone.pushes is not record:
                self._events_alone = EventTicks(record, self._no_commands)
            events = self._events_alone
        if self._commanders:  # the shaker's commands over these ticks
            events = EventTicks(events.pushes, self._commanders[0](np.arange(i, i + k) / self.fast_hz))
        done = self._call_runner(run_ticks_fresh if self._external else run_ticks, i, k,
                                 (self._clock, ct.ticks, ctl, loops, self._steps, events,
                                  rec.compiled, ct.rng, self._queue, self._queue_rng))
        if ct.after is not None:
            ct.after()
        pushes.store(self.plant)
        self.u[:] = loops.u_cmd
        for j in (np.flatnonzero(ctl.count) if self._axes_now else ()):  # the steps made in there: their bookkeeping
            rows = ctl.diag[j, :ctl.count[j], :D_STEP + self._widths[j]]
            ax = self.axes[j]
            booked = ax.controller.book_compiled(rows, self.keep_diagnostics)
            if self.keep_diagnostics:  # as head keeps a Python step's: its time, feedforward
                self.diagnostics[j].extend({"t": t, "tau_ff": ff, **d} for (t, ff), d in
                                           zip(rows[:, D_T:D_FF + 1].tolist(), booked))
            ax.adapter.tau_ff = float(rows[-1, D_FF])
        if done == k:
            return done, None
        status, j = int(ctl.status[0]), int(ctl.status[1])
        if status == RAN:
            raise ct.stepper.violation(int(ct.stepper.report[0]))
        if status == NOT_FINITE:
            t = (i + done) / self.fast_hz
            raise SimulationDiverged(f"{self.names[j]} controller {self.axes[j].controller.name!r} "
                                     f"returned {self.cmd[j]} at t = {t:.4f} s")
        return done, j


def run_loop(plant, axes: Sequence[AxisLoop], duration_s: float, *, events: Sequence = (),
             seed: int = 0, x0: Sequence[float] | None = None, fast_hz: float = 1000.0,
             keep_diagnostics: bool = True, frame_hz: float = 50.0,
             on_control: Callable[[int, float], Any] | None = None, compiled: bool = True) -> Trace:
    """Run one controller per plant axis for ``duration_s`` seconds.

    Parameters
    ----------
    plant : any ``pneuarm.plants.base.Plant`` (reset here, at rest at ``x0``).
    axes : one ``AxisLoop`` per plant axis, in the plant's axis order.
    events : ``pneuarm.sim.events`` objects (pushes, impacts, shaker, bound changes).
    seed : seeds the sensor noise; same seed and config give identical traces.
    x0 : initial axis positions (default: each reference at t = 0).
    fast_hz : rate of the force loops, events and recording; must divide the physics rate,
        and every controller's ``rate_hz`` must divide it.
    keep_diagnostics : keep each controller's per-step diagnostics (MPC plans).
    frame_hz : rate of the 3-D frames of ``plant.frame_sites`` (if any).
    on_control : called as ``on_control(axis, t)`` after every controller step.
    compiled : run the ticks between controller steps in compiled code where the loop allows
        (``ClosedLoop.compiled_span``); False runs every tick in Python. The traces are equal.
    """
    check.number("duration_s", duration_s, 0.0, lo_open=True, unit="s")
    check.seed("seed", seed)
    check.number("frame_hz", frame_hz, 0.0, lo_open=True, unit="Hz")
    check.flag("compiled", compiled)
    loop = ClosedLoop(plant, axes, events=events, fast_hz=fast_hz,  # checks plant and axes
                      keep_diagnostics=keep_diagnostics, on_control=on_control)
    if x0 is not None:
        x0 = check.vector("x0", x0, len(plant.axes))
        for ax, x in zip(plant.axes, x0):
            if not ax.lo - 1e-9 <= x <= ax.hi + 1e-9:
                raise ValueError(f"x0 = {x0.tolist()}: {ax.name} = {x:g} {ax.unit} is outside "
                                 f"its range [{ax.lo:g}, {ax.hi:g}] {ax.unit}")
    loop.start(np.random.default_rng(seed), x0)
    names, n_ax = loop.names, len(axes)
    n = int(round(duration_s * fast_hz))
    rec = TickRecord(plant, n_ax, n, fast_hz, frame_hz)
    buf, frames, frame_div = rec.rows, rec.frames, rec.frame_div
    wall0 = time.perf_counter()
    n_compiled = loop.run_ticks(0, n, rec, compiled)
    wall = time.perf_counter() - wall0
    # the row at tick i holds the time at its start and the state at its end: shift the time so
    # that every row is one instant (t, state at t + dt) -> (t + dt, ...)
    t_end = np.arange(1, n + 1) / fast_hz
    data: dict[str, np.ndarray] = {"t": t_end}
    state_cols = {name: buf[:, k] for k, name in enumerate(plant.state_columns)}
    for j, name in enumerate(names):
        loop_cols = {name + suf: rec.loop[m, :, j] for m, suf in enumerate(LOOP_COLUMNS)}
        loop_cols[name + "_ref"] = np.asarray(axes[j].reference(t_end), float)
        for suf in AXIS_COLUMNS:
            col = name + suf
            data[col] = (loop_cols[col] if col in loop_cols else state_cols.pop(col)).copy()
        if not np.all(np.isfinite(data[name])):
            raise SimulationDiverged(f"non-finite {name} in the trace of {plant.name}")
    data.update({k: v.copy() for k, v in state_cols.items()})
    return Trace(data=data, dt_s=1.0 / fast_hz, axes=tuple(names),
                 controllers=tuple(ax.controller.name for ax in axes), wall_s=wall,
                 diagnostics=loop.diagnostics, run_metrics=[ax.controller.run_metrics() for ax in axes], events=tuple(events),
                 frame_sites=tuple(plant.frame_sites),
                 frame_t=(np.arange(len(frames)) * frame_div + 1) / fast_hz, frames=frames,
                 frame_qpos=rec.frame_qpos,
                 frame_qpos_t=(np.arange(len(rec.frame_qpos)) * frame_div + 1) / fast_hz,
                 compiled_ticks=n_compiled)


def simulate(plant, controller: Controller, reference: Reference, duration_s: float, *,
             events: Sequence = (), seed: int = 0, x0: Sequence[float] | None = None,
             fast_hz: float = 1000.0, compiled: bool = True) -> Trace:
    """``run_loop`` on a one-axis plant (the testbed): one controller, one reference."""
    return run_loop(plant, [AxisLoop(controller, reference)], duration_s, events=events, seed=seed,
                    x0=x0, fast_hz=fast_hz, compiled=compiled)
