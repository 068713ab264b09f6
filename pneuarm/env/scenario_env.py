"""Any scenario's plant as a Gymnasium environment: the agent drives every axis's effort.

Registered (on ``import pneuarm.env``) as ``pneuarm/ScenarioTracking-v0`` with
``max_episode_steps`` = ``DEFAULT_EPISODE_STEPS`` (the default scenario's 9 s at 100 Hz; for
another scenario, duration or rate pass ``gym.make(..., max_episode_steps=n)`` with its
steps, or -1); it runs on every plant a scenario can name (the testbed, the CRR arm, a custom
MJCF robot of ``docs/your_robot.md``):

    import gymnasium as gym
    import pneuarm.env  # noqa: F401  (registers the ids)

    env = gym.make("pneuarm/ScenarioTracking-v0", scenario="leg-hold", max_episode_steps=-1)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The scenario gives the plant, each axis's reference, the adapters (an arm or robot joint keeps
its gravity feedforward) and the events (pushes, strikes, bound changes act as in
``pneuarm run``); its controllers are replaced by the agent. Each step holds the action, one
effort per axis in the axis's own units (N on a linear axis, N m on a joint; bounded by
``effort_limit``), for one control period through the same closed loop as ``pneuarm run``
(``pneuarm.sim.loop.ClosedLoop``: adapter, moment arm, inner force loop, valve, 5 kHz
pneumatics), its ticks in compiled code up to the next Python tick
(``pneuarm.env.physics.TickRunner``). Observation, per axis: position, velocity, the two
chamber pressures (Pa absolute: SI, as the arm environments) and the reference. Reward: minus
the sum over axes of the squared tracking error relative to the axis's range. ``info``:
``"distance"``, the largest tracking error as a fraction of its axis's range, and
``"is_success"``, every axis within ``success_fraction`` of its range. The episode lasts the
scenario's ``duration_s`` (``truncated``); a run that breaks a physical invariant ends
``terminated`` with the violation in ``info["invariant"]``.

``normalize=True``: float32 observations in [-1, 1] from each component's physical bounds
(``observation_bounds``: the axis range for position and reference, ``speed_bounds`` for the
velocity, exhaust to supply pressure; clipped) and float32 actions in [-1, 1] times
``effort_limit``. ``render_mode="rgb_array"``: the plant's front camera (or MuJoCo's free
camera) with the plant at the references drawn as a translucent ghost
(``pneuarm.env.render.PlantFrames``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pneuarm import arguments as arg
from pneuarm.env.arm_env import HeldAction, HeldActionParams
from pneuarm.env.physics import TickRunner
from pneuarm.env.render import PlantFrames
from pneuarm.env.spaces import Scale
from pneuarm.invariants import SimulationDiverged
from pneuarm.pneumatics.cylinder import STATE_P_A, STATE_P_B
from pneuarm.sim.adapters import JointAdapter
from pneuarm.sim.events import BoundChange
from pneuarm.sim.loop import AxisLoop, ClosedLoop

ENV_ID = "pneuarm/ScenarioTracking-v0"
DEFAULT_SCENARIO = "pendulum-hold"
DEFAULT_CONTROL_HZ = 100.0
DEFAULT_EPISODE_STEPS = 900  # DEFAULT_SCENARIO's duration_s (9 s) at DEFAULT_CONTROL_HZ (a test checks)
FAST_HZ = 1000.0  # the loop's fast tick (force loops, events)
OBS_PER_AXIS = ("position", "velocity", "p_a_pa", "p_b_pa", "reference")
RENDER_HEIGHT_PX, RENDER_WIDTH_PX = 480, 640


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
    normalize : float32 observations and actions in [-1, 1] (module docstring).
    success_fraction : the tracking error, as a fraction of each axis's range, within which
        the step counts as a success (assumed: 2 % of the range, about 1 deg on the arm).
    render_mode : None or "rgb_array".
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(self, scenario: str = DEFAULT_SCENARIO, sets: Sequence[str] = (),
                 control_hz: float = DEFAULT_CONTROL_HZ, effort_limit: Sequence[float] | None = None,
                 compiled: bool = True, normalize: bool = False, success_fraction: float = 0.02,
                 render_mode: str | None = None, **unknown: Any) -> None:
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
        self.normalize = arg.flag("normalize", normalize)
        self.success_fraction = arg.number("success_fraction", success_fraction, 0.0, 1.0, lo_open=True)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.spec_ = load_scenario(scenario, list(sets))
        self.plant, axes, events, self.x0 = build_run(self.spec_)
        # the scenario's bound changes retune the controllers the agent replaces: left out
        self.dropped_events = [e for e in events if isinstance(e, BoundChange)]
        self.events = [e for e in events if not isinstance(e, BoundChange)]
        self._build_loop(axes, float(control_hz))
        limits = self._default_limits(axes) if effort_limit is None else list(effort_limit)
        if len(limits) != len(self.axes):
            raise ValueError(f"effort_limit = {effort_limit!r}: needs one positive finite value "
                             f"per axis ({', '.join(ax.name for ax in self.plant.axes)})")
        self.effort_limit = np.asarray(limits, np.float64)
        self._effort_lo = -self.effort_limit
        self.metadata = {**self.metadata, "render_fps": round(float(control_hz))}
        self.spans = np.array([ax.hi - ax.lo for ax in self.plant.axes])
        self._span_list = self.spans.tolist()
        self._spaces()
        self.compiled = bool(compiled)  # the ticks between actions in compiled code where the
        # loop allows it (ClosedLoop.run_ticks; False: every tick in Python, the same numbers)
        self.runner: TickRunner | None = None
        self._frames = None

    def _build_loop(self, axes: Sequence[AxisLoop], control_hz: float) -> None:
        """The closed loop of the scenario's axes with held efforts for controllers."""
        held = HeldActionParams(rate_hz=control_hz)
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
        self.control_period_s = self.ticks_per_step / FAST_HZ
        self.n_steps = int(round(self.spec_.duration_s * control_hz))

    def _default_limits(self, axes: Sequence[AxisLoop]) -> list[float]:
        out = []
        q0 = np.array([float(ax.reference(0.0)) for ax in axes] if self.x0 is None else self.x0)
        self.plant.reset(q0, np.random.default_rng(0))
        arms = self.plant.control_state().moment_arms
        for j, ax in enumerate(axes):
            lim = ax.controller.effort_limit()
            if math.isnan(lim):  # the supply force on the cap side, through the moment arm
                c = self.plant.axes[j].actuator.cylinder
                lim = c.p_supply_pa * np.pi * c.bore_m**2 / 4 * abs(float(arms[j]))
            out.append(float(lim))
        return out

    def speed_bounds(self) -> np.ndarray:
        """Per axis (m/s or rad/s): sqrt(2 F Δq / m), the speed the largest effort F (the
        action's bound) reaches accelerating the axis's moving mass or inertia m (at
        mid-range, ``plant.info``) across its whole range Δq from rest; the joints' gravity
        is cancelled by their feedforward, friction only slows it."""
        out = []
        for j in range(len(self.axes)):
            mass = self.plant.info(j, self.control_period_s).moving_mass_kg
            out.append(np.sqrt(2.0 * self.effort_limit[j] * self.spans[j] / mass))
        return np.asarray(out)

    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the observation vector in physical units: per axis its range, minus or
        plus ``speed_bounds``, exhaust to supply pressure for both chambers, its range."""
        v = self.speed_bounds()
        lo, hi = [], []
        for j, ax in enumerate(self.plant.axes):
            cyl = ax.actuator.cylinder
            p_lo = min(cyl.p_exhaust_pa, ax.actuator.gas.p_atm_pa)
            lo += [ax.lo, -v[j], p_lo, p_lo, ax.lo]
            hi += [ax.hi, v[j], cyl.p_supply_pa, cyl.p_supply_pa, ax.hi]
        return np.asarray(lo), np.asarray(hi)

    def _spaces(self) -> None:
        n_ax, lim = len(self.axes), self.effort_limit
        names = [f"{ax.name}_{k}" for ax in self.plant.axes for k in OBS_PER_AXIS]
        if self.normalize:
            self.obs_scale = Scale(*self.observation_bounds(), names)
            self.action_scale = Scale(-lim, lim, [f"{ax.name}_effort" for ax in self.plant.axes])
            self.action_space, self.observation_space = self.action_scale.box(), self.obs_scale.box()
        else:
            self.action_space = spaces.Box(-lim, lim, (n_ax,), np.float64)
            self.observation_space = spaces.Box(-np.inf, np.inf, (len(names),), np.float64)
        self.observation_names = tuple(names)

    def _state(self) -> np.ndarray:
        """The observation vector in physical units."""
        ctx = self.plant.control_state()
        t = self.runner.tick / FAST_HZ
        q, q_dot = ctx.q.tolist(), ctx.q_dot.tolist()
        pressures = self.plant.states[:, STATE_P_A:STATE_P_B + 1].tolist()  # (adjacent columns)
        rows = []
        for j, ax in enumerate(self.axes):
            rows += [q[j], q_dot[j], *pressures[j], float(ax.reference(t))]
        return np.array(rows)

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return self.obs_scale.to_unit(state) if self.normalize else state

    def _errors(self, state: np.ndarray) -> list[float]:
        """Per axis, position less reference over the axis's range (floats: an environment
        step's few numbers cost numpy more than they cost Python)."""
        k, rows = len(OBS_PER_AXIS), state.tolist()
        return [(rows[k * j] - rows[k * j + 4]) / span for j, span in enumerate(self._span_list)]

    def _info(self, state: np.ndarray, errors: list[float] | None = None) -> dict[str, Any]:
        dist = max(abs(e) for e in (self._errors(state) if errors is None else errors))
        return {"distance": dist, "is_success": dist <= self.success_fraction}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        arg.seed("seed", seed)
        arg.instance("options", options, dict, optional=True)
        super().reset(seed=seed)
        rng_seed = self.spec_.seed if seed is None else seed
        for c in self.held:
            c.value = 0.0
        self.loop.start(np.random.default_rng(rng_seed), self.x0)
        self.runner = TickRunner(self.loop, self.compiled,
                                 self.runner.record if self.runner is not None else None)
        self._last_state = self._state()
        return self._observe(self._last_state), self._info(self._last_state)

    @property
    def compiled_ticks(self) -> int:
        """Of the ticks since reset, those run in compiled code."""
        return 0 if self.runner is None else self.runner.compiled_ticks

    def step(self, action):
        if self.runner is None:
            raise RuntimeError("step() before reset()")
        a = arg.vector("action", action, len(self.held))
        a = (self.action_scale.from_unit(a) if self.normalize
             else np.minimum(np.maximum(a, self._effort_lo), self.effort_limit))  # (np.clip's, cheaper)
        for c, v in zip(self.held, a.tolist()):
            c.value = v
        try:
            self.runner.advance(self.ticks_per_step)
        except SimulationDiverged as exc:
            self.runner = None
            info = {**self._info(self._last_state), "invariant": str(exc)}
            return self._observe(self._last_state.copy()), -float(len(self.axes)), True, False, info
        state = self._last_state = self._state()
        err = self._errors(state)
        reward = -math.fsum(e * e for e in err)
        truncated = self.runner.tick >= self.n_steps * self.ticks_per_step
        return self._observe(state), reward, False, truncated, self._info(state, err)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from pneuarm.scenarios.run import build_run

        if self._frames is None:  # the ghost: a plant of the same scenario at the references
            self._frames = PlantFrames(self.plant, build_run(self.spec_)[0],
                                       RENDER_HEIGHT_PX, RENDER_WIDTH_PX)
        t = 0.0 if self.runner is None else self.runner.tick / FAST_HZ
        return self._frames.frame(t, [float(ax.reference(t)) for ax in self.axes], self.events)

    def close(self) -> None:
        if self._frames is not None:
            self._frames.close()
            self._frames = None


def register_env() -> None:
    """Register ``ENV_ID`` with Gymnasium (once per process)."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="pneuarm.env.scenario_env:ScenarioGymEnv",
                     max_episode_steps=DEFAULT_EPISODE_STEPS)
