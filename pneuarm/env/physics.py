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
        with self.check_invalid_state():
            try:
                runner.advance(ticks)
            except SimulationDiverged as exc:
                raise control.PhysicsError(str(exc)) from exc


class _ControlStepUpdater(updater.Updater):
    """composer's observation updater, with its shortcut for an observable read once per
    control step (every step, undelayed, one value buffered: scheduled for the step's end)
    also when a control step is one physics step; composer plans those through its general
    schedule (a fifth of a control step's Python on the arm). The others go that way."""

    def prepare_for_next_control_step(self) -> None:
        general = []
        for enabled in self._enabled_list or ():
            if (enabled.update_interval == updater.DEFAULT_UPDATE_INTERVAL
                    and enabled.delay == updater.DEFAULT_DELAY and enabled.buffer_size == 1
                    and not enabled.update_schedule):
                enabled.update_schedule.append((self._step_counter + 1, updater.DEFAULT_DELAY))
            else:
                general.append(enabled)
        if general or self._enabled_list is None:
            everything, self._enabled_list = self._enabled_list, general
            try:
                super().prepare_for_next_control_step()
            finally:
                self._enabled_list = everything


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
