"""The environments' physics: a dm_control ``Physics`` whose step is a whole control step of the
closed loop, run through the loop's compiled ticks.

dm_control lets a domain own its stepping through its ``Physics``: ``rl.control.Environment``
calls ``physics.step(n_sub_steps)`` once per control step, and composer calls
``physics.step()`` once per substep of ``Task.physics_steps_per_control_step``. The arm's
tasks declare one physics step per control step, and :class:`LoopPhysics` (an
``mjcf.Physics``) advances the control period in that one step: the fast ticks of the
task's :class:`pneuarm.sim.loop.ClosedLoop` (events, the held action, the inner force
loops, the 5 kHz pneumatics and MuJoCo substeps) through ``ClosedLoop.run_ticks``, which
runs them in compiled code up to the next Python tick (``ClosedLoop.compiled_span``), as
``run_loop`` does. No Python runs per substep.

:class:`TickRunner` is that stepping without dm_control (``ScenarioTracking-v0`` uses it on
its plant's own MuJoCo data).
"""

from __future__ import annotations

import numpy as np

from pneuarm.gl import quiet_backend_probe
from pneuarm.invariants import SimulationDiverged
from pneuarm.sim.loop import ClosedLoop, TickRecord

with quiet_backend_probe():  # dm_control probes GLFW at import (no MUJOCO_GL is set for it)
    from dm_control import composer, mjcf
    from dm_control.composer.observation import updater
    from dm_control.rl import control

# The environments keep no 3-D frames: a frame interval longer than any episode (one frame
# row, at tick 0) keeps the records of run_loop's type (its compiled runner is reused)
NO_FRAMES_TICKS = 2**62


class TickRunner:
    """Runs the fast ticks of a started :class:`ClosedLoop`, ``k`` at a time, from tick 0.

    The rows the ticks write (``TickRecord``; the environments read the plant, not the rows)
    go to a record that grows to twice the ticks run when they pass its end, and may be
    handed on from an earlier episode (``record``): about 270 B per tick on the arm.

    Parameters
    ----------
    loop : the loop, after ``loop.start``.
    compiled : run the ticks in compiled code where the loop allows it (False: every tick
        in Python; the numbers are equal).
    record : a ``TickRecord`` of the same plant and axes to reuse, or None.
    """

    def __init__(self, loop: ClosedLoop, compiled: bool = True, record: TickRecord | None = None) -> None:
        self.loop, self.compiled = loop, bool(compiled)
        self.tick = 0  # the next tick to run
        self.compiled_ticks = 0  # of the ticks run, those run in compiled code
        self.record = record if record is not None else self._new_record(1)

    def _new_record(self, n_ticks: int) -> TickRecord:
        loop = self.loop
        return TickRecord(loop.plant, len(loop.axes), n_ticks, loop.fast_hz,
                          loop.fast_hz / NO_FRAMES_TICKS)

    def advance(self, k: int) -> None:
        """Run ticks ``tick .. tick + k - 1`` (``ClosedLoop.run_ticks``)."""
        end = self.tick + k
        if end > len(self.record.rows):
            self.record = self._new_record(2 * end)
        self.compiled_ticks += self.loop.run_ticks(self.tick, end, self.record, self.compiled)
        self.tick = end


class LoopPhysics(mjcf.Physics):
    """An ``mjcf.Physics`` whose ``step()`` is one control step of the loop it drives.

    ``drive(runner, ticks_per_step, substeps_per_tick)`` binds a :class:`TickRunner` of a
    loop on this physics' model and data. Then ``step()`` (composer's call, once per control
    step) runs ``ticks_per_step`` fast ticks, and ``step(n)`` runs ``n`` MuJoCo timesteps, a
    whole number of fast ticks. A MuJoCo warning raised in them, or a state the loop finds
    not finite, raises dm_control's ``PhysicsError`` (composer ends the episode or raises, as
    it does for its own stepping). Without a loop bound it is a plain ``mjcf.Physics``.
    """

    _runner: TickRunner | None = None
    _ticks_per_step = 1
    _substeps_per_tick = 1

    def drive(self, runner: TickRunner, ticks_per_step: int, substeps_per_tick: int) -> None:
        self._runner = runner
        self._ticks_per_step, self._substeps_per_tick = int(ticks_per_step), int(substeps_per_tick)

    @property
    def runner(self) -> TickRunner | None:
        return self._runner

    def step(self, nstep: int | None = None) -> None:
        runner = self._runner
        if runner is None:
            super().step(1 if nstep is None else nstep)
            return
        ticks = self._ticks_per_step
        if nstep is not None:
            ticks, rest = divmod(int(nstep), self._substeps_per_tick)
            if rest or ticks < 1:
                raise ValueError(f"nstep = {nstep!r}: must be a positive multiple of the "
                                 f"{self._substeps_per_tick} MuJoCo timesteps of one fast tick")
        warnings = self._warnings  # MuJoCo's warning counters (dm_control's view of them)
        before = warnings.tolist()
        try:
            runner.advance(ticks)
        except SimulationDiverged as exc:
            raise control.PhysicsError(str(exc)) from exc
        if warnings.tolist() != before:  # dm_control's check on the counters before the ticks
            check = self.check_invalid_state()  # (its exit raises PhysicsError, or logs it
            check.__enter__()  # inside suppress_physics_errors; ~4 us a call, paid only here)
            self._warnings_before[:] = before
            check.__exit__(None, None, None)


class _ControlStepUpdater(updater.Updater):
    """composer's observation updater, with a direct path for an observable read once per
    control step when a control step is one physics step (every step, undelayed, one value
    buffered, no aggregator, the singleton buffer dimension stripped: every observable of the
    arm's tasks): its value is evaluated at the step's end (``update``, in the observables'
    order: a corruptor's draws are composer's) and handed out as composer's buffer would, a
    fresh array of the callable's value (composer plans such an observable through its general
    schedule and a buffer of one: a third of a control step's Python on the arm). The others
    go composer's way."""

    _direct: dict | None = None  # name -> the latest value of each direct observable
    _fresh = False  # whether no get_observation has handed out the latest values yet

    def reset(self, physics, random_state) -> None:
        super().reset(physics, random_state)
        self._plan, self._direct = [], None
        if self._is_nested or not self._strip_singleton_buffer_dim:
            return
        direct = {}
        for name, enabled in self._enabled_structure.items():
            simple = (enabled.update_interval == updater.DEFAULT_UPDATE_INTERVAL
                      and enabled.delay == updater.DEFAULT_DELAY and enabled.buffer_size == 1
                      and enabled.observable.aggregator is None)
            if simple:  # the value reset inserted, as the buffer's read gives it
                direct[name] = enabled.buffer.read(0)
            self._plan.append((name, enabled, simple))
        self._direct, self._fresh = direct, True
        self._general = [enabled for _, enabled, simple in self._plan if not simple]

    def prepare_for_next_control_step(self) -> None:
        if self._direct is None:
            super().prepare_for_next_control_step()
            return
        everything, self._enabled_list = self._enabled_list, self._general
        try:
            super().prepare_for_next_control_step()
        finally:
            self._enabled_list = everything

    def update(self) -> None:
        if self._direct is None:
            super().update()
            return
        self._step_counter += 1
        step, direct = self._step_counter, self._direct
        for name, enabled, simple in self._plan:
            if simple:
                direct[name] = np.array(enabled.observation_callable())
            elif enabled.update_schedule and enabled.update_schedule[0][0] == step:
                timestamp, delay = enabled.update_schedule.popleft()
                enabled.buffer.insert(timestamp, delay, enabled.observation_callable())
        self._fresh = True

    def get_observation(self):
        if self._direct is None:
            return super().get_observation()
        direct, fresh, step = self._direct, self._fresh, self._step_counter
        out = type(self._enabled_structure)()
        for name, enabled, simple in self._plan:
            if simple:  # handed out once as is, then as copies (composer's reads are fresh)
                out[name] = direct[name] if fresh else direct[name].copy()
            else:
                value = enabled.buffer.read(step)
                agg = enabled.observable.aggregator
                out[name] = agg(value) if agg else value
        self._fresh = False
        return out


class LoopEnvironment(composer.Environment):
    """A composer environment on :class:`LoopPhysics` (its task declares one physics step per
    control step and binds the loop in ``initialize_episode``). It replaces three of composer's
    private seams: the physics it compiles, the observation updater it makes, and the reset
    of an environment made with ``recompile_mjcf_every_episode=False``, which keeps the random
    draws of the recompile it skips (the observation updater's reset: a noisy observable's
    corruptor draws from the environment's random state), so that every episode draws what
    it drew with composer's default."""

    def _reset_attempt(self):
        if not (self._recompile_mjcf_every_episode or self._mjcf_never_compiled):
            self._observation_updater.reset(self._physics_proxy, self._random_state)
        return super()._reset_attempt()

    def _make_observation_updater(self) -> updater.Updater:
        if self._task.physics_steps_per_control_step != 1:
            return super()._make_observation_updater()
        pad = self._delayed_observation_padding == composer.ObservationPadding.INITIAL_VALUE
        return _ControlStepUpdater(self._task.observables, 1, self._strip_singleton_obs_buffer_dim, pad)

    def _recompile_physics(self) -> None:
        physics = getattr(self, "_physics", None)
        if physics:
            physics.free()
        self._physics = LoopPhysics.from_mjcf_model(self._task.root_entity.mjcf_model)
        self._physics.legacy_step = self._legacy_step
