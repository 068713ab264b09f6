"""Any scenario's plant as a Gymnasium environment: the agent drives every axis's effort.

Registered (on ``import pneuarm.env``) as ``pneuarm/ScenarioTracking-v0``; it runs on every
plant a scenario can name (the testbed, the CRR arm, a custom MJCF robot of
``docs/your_robot.md``):

    import gymnasium as gym
    import pneuarm.env  # noqa: F401  (registers the ids)

    env = gym.make("pneuarm/ScenarioTracking-v0", scenario="leg-hold")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The scenario gives the plant, each axis's reference, the adapters (an arm or robot joint keeps
its gravity feedforward) and the events (pushes, strikes, bound changes act as in
``pneuarm run``); its controllers are replaced by the agent. Each step holds the action, one
effort per axis in the axis's own units (N on a linear axis, N m on a joint; bounded by
``effort_limit``), for one control period through the same closed loop as ``pneuarm run``
(``pneuarm.sim.loop.ClosedLoop``: adapter, moment arm, inner force loop, valve, 5 kHz
pneumatics). Observation, per axis: position, velocity, the two chamber pressures (bar) and
the reference. Reward: minus the sum over axes of the squared tracking error relative to the
axis's range. The episode lasts the scenario's ``duration_s`` (``truncated``); a run that
breaks a physical invariant ends ``terminated`` with the violation in ``info["invariant"]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pneuarm import arguments as arg
from pneuarm.env.arm_env import HeldAction, HeldActionParams
from pneuarm.invariants import SimulationDiverged
from pneuarm.pneumatics.cylinder import STATE_P_A, STATE_P_B
from pneuarm.sim.adapters import JointAdapter
from pneuarm.sim.events import BoundChange
from pneuarm.sim.loop import AxisLoop, ClosedLoop, TickRecord

ENV_ID = "pneuarm/ScenarioTracking-v0"
FAST_HZ = 1000.0  # the loop's fast tick (force loops, events)
FRAME_HZ = 50.0  # the 3-D frames of the plant's sites the loop keeps (as run_loop's default)
OBS_PER_AXIS = ("position", "velocity", "p_a_bar", "p_b_bar", "reference")


class ScenarioGymEnv(gym.Env):
    """The plant of scenario ``scenario`` (a name or a .toml path, with ``sets`` overrides)
    driven by an agent's per-axis efforts.

    The scenario's events act on the plant as in ``pneuarm run`` (pushes, strikes, the
    shaker), except its bound changes (``dropped_events``): they retune the scenario's
    controllers, which the agent replaces.

    Parameters
    ----------
    scenario, sets : as ``pneuarm run --scenario NAME --set key=value``.
    control_hz : the agent's rate; must divide the 1 kHz fast tick.
    effort_limit : per-axis bound of the action (N or N m); default: each axis's scenario
        controller's ``f_max_n`` or ``force_limit_n`` if it has one, else the actuator's
        supply force times its moment arm at the start.
    compiled : run the ticks of an action in compiled code where the loop allows it
        (``ClosedLoop.run_ticks``); False runs every tick in Python. The numbers are equal.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, scenario: str = "pendulum-hold", sets: Sequence[str] = (),
                 control_hz: float = 100.0, effort_limit: Sequence[float] | None = None,
                 compiled: bool = True, **unknown: Any) -> None:
        from pneuarm.scenarios.run import build_run
        from pneuarm.scenarios.schema import load_scenario

        arg.known_keywords("ScenarioGymEnv", unknown, ())  # named here, not by Python's call
        arg.text("scenario", scenario)
        sets = arg.sequence("sets", sets, lambda name, v: arg.text(name, v))
        arg.number("control_hz", control_hz, 0.0, FAST_HZ, lo_open=True, unit="Hz")
        ticks = FAST_HZ / float(control_hz)
        if abs(ticks - round(ticks)) > 1e-9:
            raise ValueError(f"control_hz = {control_hz!r}: must divide the {FAST_HZ:g} Hz fast tick "
                             f"(e.g. 100, 200, 250, 500 Hz)")
        if effort_limit is not None:
            effort_limit = arg.sequence("effort_limit", effort_limit,
                                        lambda name, v: arg.number(name, v, 0.0, lo_open=True))
        arg.flag("compiled", compiled)
        self.spec_ = load_scenario(scenario, list(sets))
        self.plant, axes, events, self.x0 = build_run(self.spec_)
        # the scenario's bound changes retune the controllers the agent replaces: left out
        self.dropped_events = [e for e in events if isinstance(e, BoundChange)]
        self.events = [e for e in events if not isinstance(e, BoundChange)]
        held = HeldActionParams(rate_hz=float(control_hz))
        self.held: list[HeldAction] = []
        loops = []
        for ax in axes:
            ctrl = HeldAction("force", held)
            if isinstance(ax.adapter, JointAdapter):
                adapter = JointAdapter(ctrl, ax.adapter.feedforward)
            else:
                adapter = type(ax.adapter)(ctrl)
            self.held.append(ctrl)
            loops.append(AxisLoop(ctrl, ax.reference, adapter))
        self.axes = loops
        self.loop = ClosedLoop(self.plant, loops, events=self.events, fast_hz=FAST_HZ,
                               keep_diagnostics=False)
        self.ticks_per_step = int(round(FAST_HZ / control_hz))
        self.n_steps = int(round(self.spec_.duration_s * control_hz))
        limits = self._default_limits(axes) if effort_limit is None else list(effort_limit)
        if len(limits) != len(loops):
            raise ValueError(f"effort_limit = {effort_limit!r}: needs one positive finite value "
                             f"per axis ({', '.join(ax.name for ax in self.plant.axes)})")
        lim = np.asarray(limits, np.float64)
        self.action_space = spaces.Box(-lim, lim, (len(loops),), np.float64)
        n_obs = len(OBS_PER_AXIS) * len(loops)
        self.observation_space = spaces.Box(-np.inf, np.inf, (n_obs,), np.float64)
        self.spans = np.array([ax.hi - ax.lo for ax in self.plant.axes])
        self.compiled = bool(compiled)  # the ticks between actions in compiled code where the
        # loop allows it (ClosedLoop.run_ticks; False: every tick in Python, the same numbers)
        self._rec = TickRecord(self.plant, len(loops), self.n_steps * self.ticks_per_step,
                               FAST_HZ, FRAME_HZ)
        self._tick = None
        self._i = self.compiled_ticks = 0  # ticks since reset, of them run compiled

    def _default_limits(self, axes: Sequence[AxisLoop]) -> list[float]:
        out = []
        q0 = np.array([float(ax.reference(0.0)) for ax in axes] if self.x0 is None else self.x0)
        self.plant.reset(q0, np.random.default_rng(0))
        arms = self.plant.control_state().moment_arms
        for j, ax in enumerate(axes):
            p = ax.controller.params
            lim = getattr(p, "f_max_n", None) or getattr(p, "force_limit_n", None)
            if lim is None:  # the supply force on the cap side, through the moment arm
                c = self.plant.axes[j].actuator.cylinder
                lim = c.p_supply_pa * np.pi * c.bore_m**2 / 4 * abs(float(arms[j]))
            out.append(float(lim))
        return out

    def _obs(self) -> np.ndarray:
        ctx = self.plant.control_state()
        t = self._i / FAST_HZ
        rows = []
        for j, ax in enumerate(self.axes):
            s = self.plant.states[j]
            rows += [ctx.q[j], ctx.q_dot[j], s[STATE_P_A] * 1e-5, s[STATE_P_B] * 1e-5,
                     float(ax.reference(t))]
        return np.asarray(rows, np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        arg.seed("seed", seed)
        arg.instance("options", options, dict, optional=True)
        super().reset(seed=seed)
        rng_seed = self.spec_.seed if seed is None else seed
        for c in self.held:
            c.value = 0.0
        self._tick = self.loop.start(np.random.default_rng(rng_seed), self.x0)
        self._i = self.compiled_ticks = 0
        self._last_obs = self._obs()
        return self._last_obs, {}

    def step(self, action):
        if self._tick is None:
            raise RuntimeError("step() before reset()")
        a = np.clip(arg.vector("action", action, len(self.held)), self.action_space.low,
                    self.action_space.high)
        for c, v in zip(self.held, a):
            c.value = float(v)
        info: dict[str, Any] = {}
        end = self._i + self.ticks_per_step
        if end > len(self._rec.rows):  # stepped past the scenario's duration
            self._rec = TickRecord(self.plant, len(self.axes), 2 * end, FAST_HZ, FRAME_HZ)
        try:
            self.compiled_ticks += self.loop.run_ticks(self._i, end, self._rec, self.compiled)
            self._i = end
        except SimulationDiverged as exc:
            self._tick = None
            info["invariant"] = str(exc)
            return self._last_obs, -float(len(self.axes)), True, False, info
        obs = self._last_obs = self._obs()
        err = (obs[0::len(OBS_PER_AXIS)] - obs[4::len(OBS_PER_AXIS)]) / self.spans
        reward = -float(np.sum(err**2))
        truncated = self._i >= self.n_steps * self.ticks_per_step
        return obs, reward, False, truncated, info


def register_env() -> None:
    """Register ``ENV_ID`` with Gymnasium (once per process)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="pneuarm.env.scenario_env:ScenarioGymEnv")
