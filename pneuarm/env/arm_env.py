"""The pneumatic CRR arm as a ``dm_control.composer`` environment (``dm_env`` interface).

The environment composes the pieces of ``pneuarm run``: the arm's MJCF
(``pneuarm.plants.arm.model.build_arm_mjcf`` plus the striking hand, ``pneuarm.plants.hand``) is a composer
:class:`ArmEntity`, and an :class:`pneuarm.plants.arm.plant.ArmPlant` is bound to the
environment's own MuJoCo model and data. Its ``reset``, ``measure`` (angle and pressure noise),
tabulated moment arms, pushes, hand and contact force are the plant's; the fast tick (events,
measurement, the action as a controller, the inner force loops) is
:class:`pneuarm.sim.loop.ClosedLoop`'s. The task declares one physics step per control step,
and the environment's physics (:class:`pneuarm.env.physics.LoopPhysics`) runs the control
period's fast ticks in that step through ``ClosedLoop.run_ticks``: in compiled code up to the
next Python tick, as ``run_loop`` does (pneumatics and ``mj_step`` at every 5 kHz substep in
the compiled kernel). So an episode equals ``run_loop`` on ``ArmPlant`` with the same inputs,
in every action mode, with or without sensor noise (tests/test_env.py), and the trajectories
of aac5cbe, which stepped every substep in Python (tests/test_env_trajectories.py).

Time scales: physics substeps at the arm's timestep (0.2 ms, 5 kHz); a fast tick (1 kHz, the
rate of the inner force loops and of the disturbance profiles, as in ``run_loop``); the agent's
control step (default 10 ms, 100 Hz, the thesis's position-controller rate). The action is a
controller of the loop that runs at the control step.

Actions (``action`` of :class:`ArmTaskParams`):

- ``"voltage"``: the two valve voltages (V), bounded by the valve's range [u_min, u_max];
- ``"force"``: the two piston force references (N), tracked by the inner force PID loops
  (§4.2.1) at the fast tick, bounded by the pressure force the chambers can deliver;
- ``"torque"``: the two joint torque references (N m), divided by the moment arms ds/dθ
  (§6.3.2, eq. 106) at the control step (as ``run_loop`` does for a joint controller) and then
  tracked by the force loops.

Tasks: :class:`JointTracking` (follow a joint-space reference; Gaussian reward on the
tracking error, minus a compliance penalty on the interaction force) and :class:`Reaching`
(bring the end effector to a target point in the arm plane; a reward falling linearly with
the distance over the whole workspace plus a Gaussian term within a few centimetres). Each
task has a distance to its goal and a success (``distance()``, ``success()``: tracking, the
largest joint error within ``tracking.success_rad``; reaching, the end effector within
``reaching.success_radius_m`` of the target) and a goal point for the rendered marker
(``goal_point()``). ``observation_bounds()`` gives each observation's physical bounds
(``pneuarm.env.arm_bounds``: the joint speeds from the actuators' work). Both take optional prescribed
pushes (``pneuarm.sim.events.Push``) and impacts of the striking hand (``Impact``), and random
pushes drawn per episode. All randomness comes from the environment's random state: the
sensor noise of an episode from ``numpy.random.default_rng(task.noise_seed)``, a seed drawn
from it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from dm_env import specs

from pneuarm import arguments as arg
from pneuarm.control.base import Controller
from pneuarm.env import arm_bounds
from pneuarm.env.physics import LoopEnvironment, TickRunner
from pneuarm.gl import quiet_backend_probe, use_headless_gl
from pneuarm.params import ActuatorParams, ParamSet, SensorParams, param
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.model import ARM_JOINTS, build_arm_mjcf
from pneuarm.plants.arm.params import ArmParams, default_arm_params
from pneuarm.plants.arm.plant import PISTONS, PUSH_SITES, ArmPlant
from pneuarm.plants.hand import with_hand
from pneuarm.pneumatics.cylinder import STATE_P_A, STATE_P_B, actuator_const, pneumatic_force
from pneuarm.references import Constant
from pneuarm.signals import Measurement, Reference
from pneuarm.sim.adapters import AxisAdapter, PistonAdapter
from pneuarm.sim.events import Impact, Push
from pneuarm.sim.loop import AxisLoop, ClosedLoop

with quiet_backend_probe():  # dm_control probes GLFW at import (no MUJOCO_GL is set for it)
    from dm_control import composer, mjcf
    from dm_control.composer.observation import observable

ACTIONS = ("voltage", "force", "torque")
FRONT_CAMERA = "front"  # the camera of the arm's MJCF that pixel observations come from


@dataclass(frozen=True)
class ArmTaskParams(ParamSet):
    """Tunables shared by the arm tasks (action mode, rates, initial state, perturbations)."""

    _name: ClassVar[str] = "env"
    action: str = param("voltage", "-", "valve voltages, piston force references or joint torque references", choices=ACTIONS)
    control_timestep_s: float = param(0.01, "s", "§6.3: the joint controllers run at 100 Hz", 1e-3, 1.0)
    fast_hz: float = param(1000.0, "Hz", "§4.2.1: the inner force loop's rate (as in simulate_arm)", 1.0, 5000.0)
    time_limit_s: float = param(5.0, "s", "assumed: episode length of a few reference periods", 0.0, 3600.0, lo_open=True)
    init_margin_rad: float = param(0.15, "rad", "assumed: initial angles drawn this far inside the joint ranges", 0.0, 1.0)
    random_init: bool = param(True, "-", "draw the initial angles (else start at the middle of the ranges)", choices=(True, False))
    random_push_n: float = param(0.0, "N", "assumed: largest random push per episode (0 = none); the thesis's spring-scale pushes were up to about 20 N (§6.4.2)", 0.0, 200.0)
    random_push_s: float = param(0.5, "s", "assumed: duration of a random push", 0.0, 10.0, lo_open=True)
    compliance_weight: float = param(0.1, "-", "assumed: weight of the interaction-force penalty in the reward", 0.0)
    force_scale_n: float = param(10.0, "N", "assumed: interaction force that costs compliance_weight", 0.0, lo_open=True)
    observe_interaction: bool = param(True, "-", "add the interaction-force observation", choices=(True, False))
    pixels: bool = param(False, "-", "add the observation \"pixels\": an RGB image from the model's front camera", choices=(True, False))
    pixels_height_px: int = param(84, "px", "assumed: the usual size of pixel observations in RL (dm_control suite, Atari)", 16, 720)
    pixels_width_px: int = param(84, "px", "assumed: as pixels_height_px", 16, 1280)


@dataclass(frozen=True)
class TrackingParams(ParamSet):
    """Joint-space tracking: random sine references about the initial pose."""

    _name: ClassVar[str] = "tracking"
    amplitude_max_rad: float = param(0.2, "rad", "assumed: about 11 deg, within the §6.4 tracking experiments", 0.0)
    freq_min_hz: float = param(0.1, "Hz", "assumed: slow end of the §6.4 references", 0.0)
    freq_max_hz: float = param(0.5, "Hz", "assumed: well inside the arm's position bandwidth", 0.0)
    error_scale_rad: float = param(0.035, "rad", "assumed: 2 deg tracking error halves the reward term exp(-e^2/2s^2) to 0.61", 0.0, lo_open=True)
    success_rad: float = param(0.035, "rad", "assumed: success when every joint is within 2 deg of its reference (the reward's error scale)", 0.0, lo_open=True)

    def _check(self) -> None:
        if self.freq_max_hz < self.freq_min_hz:
            raise ValueError(f"tracking.freq_max_hz = {self.freq_max_hz}: must be >= freq_min_hz = {self.freq_min_hz}")


@dataclass(frozen=True)
class ReachingParams(ParamSet):
    """Reaching: a target end-effector point drawn from the reachable workspace."""

    _name: ClassVar[str] = "reaching"
    distance_scale_m: float = param(0.02, "m", "assumed: a 2 cm miss costs the Gaussian (precision) term exp(-1/2)", 0.0, lo_open=True)
    linear_weight: float = param(0.5, "-", "assumed: weight of the term 1 - d/D falling linearly with the distance d over the workspace's diameter D (a gradient everywhere); the Gaussian term has the rest", 0.0, 1.0)
    success_radius_m: float = param(0.02, "m", "assumed: success when the end effector is within 2 cm of the target", 0.0, lo_open=True)


@dataclass(frozen=True)
class HeldActionParams(ParamSet):
    """The agent's action as a controller of the loop: held over each control step."""

    _name: ClassVar[str] = "action"
    rate_hz: float = param(100.0, "Hz", "1 / the environment's control step", 1.0, 5000.0)
    force_loop: str = param("pid", "-", "§4.2.1: the inner force loop of force/torque actions", choices=("pid",))


class HeldAction(Controller):
    """Returns the latest action of its axis (V, N or N m by ``output``) at every step."""

    name = "action"
    Params = HeldActionParams

    def __init__(self, output: str, params: HeldActionParams) -> None:
        super().__init__(params)
        self.output = output
        self.value = 0.0

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        return self.value


class ArmEntity(composer.Entity):
    """The CRR arm (two links, two cylinders, closed loops) and the striking hand."""

    def _build(self, arm: ArmParams | None = None) -> None:
        self.arm = arm or default_arm_params()
        root = mjcf.from_xml_string(with_hand(build_arm_mjcf(self.arm)))
        for link in ("link3", "link5"):  # as in ArmPlant: only the hand collides, with the links
            root.find("geom", link).conaffinity = 2
        self._mjcf_root = root

    @property
    def mjcf_model(self) -> mjcf.RootElement:
        return self._mjcf_root

    @property
    def joints(self) -> list:
        return [self._mjcf_root.find("joint", j) for j in ARM_JOINTS]

    @property
    def pistons(self) -> list:
        return [self._mjcf_root.find("joint", p) for p in PISTONS]


def _force_bounds(c) -> tuple[float, float]:
    """(min, max) pressure force of one cylinder, N: one chamber at supply, the other at exhaust."""
    return pneumatic_force(c.p_e, c.p_s, c), pneumatic_force(c.p_s, c.p_e, c)


class PneumaticArmTask(composer.Task):
    """Base task: the pneumatics in ``before_substep``, the action modes, perturbations.

    Subclasses define the goal (``_sample_goal``, ``_goal_observation``, ``_goal_reward``).
    """

    def __init__(self, params: ArmTaskParams | None = None, *, arm: ArmParams | None = None,
                 actuator: ActuatorParams | None = None, sensors: SensorParams | None = None,
                 pushes: Sequence[Push] = (), impacts: Sequence[Impact] = ()) -> None:
        self.params = p = params or ArmTaskParams()
        self._arm = ArmEntity(arm)
        self.arm = self._arm.arm
        self.sensors = sensors or SensorParams()
        self.actuator = actuator or ActuatorParams()
        self.consts = tuple(actuator_const(a) for a in (
            dataclasses.replace(self.actuator, cylinder=self.arm.cylinder1),
            dataclasses.replace(self.actuator, cylinder=self.arm.cylinder2)))
        self.ranges = (geo.theta13_range(self.arm), geo.theta35_range(self.arm))
        for link in [q.link for q in pushes] + [q.link for q in impacts]:
            if link not in PUSH_SITES:
                raise ValueError(f"perturbation link {link!r}: must be one of {sorted(PUSH_SITES)}")
        self.fixed_pushes, self.impacts = tuple(pushes), tuple(impacts)
        self.plant: ArmPlant | None = None
        dt = self.arm.timestep_s
        self.substeps_per_tick = int(round(1.0 / (p.fast_hz * dt)))
        if self.substeps_per_tick < 1 or abs(self.substeps_per_tick * p.fast_hz * dt - 1.0) > 1e-9:
            raise ValueError(f"env.fast_hz = {p.fast_hz}: the physics rate {1 / dt:g} Hz must be a multiple of it")
        ticks = p.control_timestep_s * p.fast_hz
        if abs(ticks - round(ticks)) > 1e-9:
            raise ValueError(f"env.control_timestep_s = {p.control_timestep_s}: must be a multiple of 1/fast_hz = {1 / p.fast_hz:g} s")
        self.ticks_per_step = int(round(ticks))
        self.runner: TickRunner | None = None
        self.set_timesteps(control_timestep=p.control_timestep_s, physics_timestep=dt)
        self.pushes: tuple[Push, ...] = self.fixed_pushes
        self.noise_seed = 0
        self._bounds: dict[str, tuple[np.ndarray, np.ndarray]] | None = None
        self._build_observables()

    # -- composer plumbing --------------------------------------------------------------
    @property
    def root_entity(self) -> ArmEntity:
        return self._arm

    @property
    def task_observables(self) -> dict:
        return self._observables

    def after_compile(self, physics, random_state) -> None:
        """Bind the arm plant to this environment's model and data."""
        self.plant = ArmPlant(self.arm, self.actuator, self.sensors,
                              model=physics.model.ptr, data=physics.data.ptr)
        self.dynamics = self.plant.dynamics
        self._d = physics.data.ptr
        self._ee_site = physics.model.ptr.site("end_effector").id
        width = self.plant.states.shape[1]
        self._pressures_at = np.array([STATE_P_A, STATE_P_B, width + STATE_P_A, width + STATE_P_B])

    @property
    def states(self) -> np.ndarray:
        """The chamber states of the two cylinders (the plant's)."""
        return self.plant.states

    def action_spec(self, physics) -> specs.BoundedArray:
        mode = self.params.action
        if mode == "voltage":
            lo = [c.u_min for c in self.consts]
            hi = [c.u_max for c in self.consts]
            names = "u1_volts\tu2_volts"
        elif mode == "force":
            lo, hi = zip(*(_force_bounds(c) for c in self.consts), strict=True)
            names = "f1_ref_n\tf2_ref_n"
        else:
            hi = [self._torque_bound(j) for j in range(2)]
            lo = [-h for h in hi]
            names = "tau13_ref_nm\ttau35_ref_nm"
        return specs.BoundedArray((2,), np.float64, np.asarray(lo, float), np.asarray(hi, float),
                                  name=names)

    def _torque_bound(self, j: int) -> float:
        """Largest torque the cylinder can exert on joint j over its range, N m."""
        th = np.linspace(*self.ranges[j], 201)
        arm = geo.moment_arm_1(th, self.arm) if j == 0 else geo.moment_arm_2(th, self.arm)
        return float(np.max(np.abs(arm)) * max(abs(f) for f in _force_bounds(self.consts[j])))

    # -- episode ------------------------------------------------------------------------
    def initialize_episode(self, physics, random_state) -> None:
        p = self.params
        theta0 = self._initial_theta(random_state)
        self.noise_seed = int(random_state.randint(2**31))
        pushes = list(self.fixed_pushes)
        if p.random_push_n > 0:
            t_start = random_state.uniform(0.0, max(p.time_limit_s - p.random_push_s, 0.0))
            link = ("link3", "link5")[random_state.randint(2)]
            ang = random_state.uniform(0.0, 2 * math.pi)  # in the arm's x-z plane
            mag = random_state.uniform(0.0, p.random_push_n)
            pushes.append(Push(link, t_start, p.random_push_s,
                               (mag * math.cos(ang), 0.0, mag * math.sin(ang))))
        self.pushes = tuple(pushes)
        self.reset_state(physics, theta0)
        self._sample_goal(physics, random_state, theta0)

    def _initial_theta(self, random_state) -> np.ndarray:
        p = self.params
        return self._sample_theta(random_state, p.init_margin_rad if p.random_init else None)

    def _sample_theta(self, random_state, margin_rad: float | None) -> np.ndarray:
        """Joint angles uniform in the ranges shrunk by ``margin_rad`` (None: the mid-range)."""
        out = np.zeros(2)
        for j, (lo, hi) in enumerate(self.ranges):
            if margin_rad is None:
                out[j] = 0.5 * (lo + hi)
            else:
                m = min(margin_rad, 0.45 * (hi - lo))
                out[j] = random_state.uniform(lo + m, hi - m)
        return out

    def reset_state(self, physics, theta0: np.ndarray) -> None:
        """Arm at rest at θ0, chambers holding it against gravity (``ArmPlant.reset``), and the
        loop of the action mode started (force loops, events, the episode's sensor noise)."""
        p = self.params
        output = "voltage" if p.action == "voltage" else "force"
        hold = HeldActionParams(rate_hz=1.0 / p.control_timestep_s)
        axes = []
        for q in theta0:
            ctrl = HeldAction(output, hold)
            adapter = PistonAdapter(ctrl) if p.action == "force" else AxisAdapter(ctrl)
            axes.append(AxisLoop(ctrl, Constant(float(q)), adapter))  # the start pose: x0, design range
        self.actions = [ax.controller for ax in axes]
        self.loop = ClosedLoop(self.plant, axes, events=self.pushes + self.impacts,
                               fast_hz=p.fast_hz, keep_diagnostics=False)
        self.loop.start(np.random.default_rng(self.noise_seed), theta0)
        record = self.runner.record if self.runner is not None else None
        self.runner = TickRunner(self.loop, record=record)  # the episode's ticks, from 0
        physics.drive(self.runner, self.ticks_per_step, self.substeps_per_tick)

    # -- stepping -----------------------------------------------------------------------
    @property
    def physics_steps_per_control_step(self) -> int:
        """One: ``LoopPhysics.step`` advances the whole control step (the loop's ticks)."""
        return 1

    def before_step(self, physics, action, random_state) -> None:
        action = np.asarray(action, float)
        if action.shape != (2,):
            raise ValueError(f"action = {action!r}: must be two finite numbers")
        a0, a1 = action.tolist()
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action = {action!r}: must be two finite numbers")
        self.actions[0].value, self.actions[1].value = a0, a1

    @property
    def u_volts(self) -> np.ndarray:
        return self.loop.u

    @property
    def f_ref_n(self) -> np.ndarray:
        return self.loop.f_ref

    # -- state ---------------------------------------------------------------------------
    def theta(self) -> np.ndarray:
        return self.plant.theta

    def theta_dot(self) -> np.ndarray:
        return self.plant.theta_dot

    def strokes(self) -> np.ndarray:
        return self.plant.strokes

    def pressures(self) -> np.ndarray:
        """[p1a, p1b, p2a, p2b], Pa (absolute)."""
        states = self.plant.states  # (2, STATE_SIZE): the flat indices of the four pressures
        return states.take(self._pressures_at)  # (a copy)

    def moment_arms(self) -> np.ndarray:
        """Moment arms ds/dθ at the current angles (the plant's table), m/rad."""
        return self.plant.moment_arms()

    def end_effector(self) -> np.ndarray:
        return self._d.site_xpos[self._ee_site].copy()

    def contact_force_n(self) -> float:
        """Magnitude of the hand's contact force on the arm (0 when not touching)."""
        return self.plant.contact_force_n()

    def interaction_force_n(self) -> float:
        """Pushes plus hand contact on the arm, N (the force the compliance term penalises)."""
        return self.plant.push_force_n + self.plant.contact_force_n()

    # -- observations and reward ---------------------------------------------------------
    def _build_observables(self) -> None:
        s = self.sensors

        def noisy(std: float):
            if not std:
                return None
            return lambda value, random_state: value + std * random_state.standard_normal(np.shape(value))

        obs = {
            "theta_rad": observable.Generic(lambda physics: self.theta()),
            "theta_dot_rad_per_s": observable.Generic(lambda physics: self.theta_dot()),
            "stroke_m": observable.Generic(lambda physics: self.strokes(),
                                           corruptor=noisy(s.position_noise_m)),
            "pressure_pa": observable.Generic(lambda physics: self.pressures(),
                                              corruptor=noisy(s.pressure_noise_pa)),
            self.goal_name: observable.Generic(lambda physics: self._goal_observation()),
        }
        if self.params.observe_interaction:
            obs["interaction_force_n"] = observable.Generic(
                lambda physics: np.array([self.interaction_force_n()]),
                corruptor=noisy(s.force_noise_n))
        if self.params.pixels:  # rendered once per control step (composer drops unseen updates)
            use_headless_gl()
            obs["pixels"] = observable.MJCFCamera(
                self._arm.mjcf_model.find("camera", FRONT_CAMERA),
                height=self.params.pixels_height_px, width=self.params.pixels_width_px)
        for o in obs.values():
            o.enabled = True
        self._observables = obs

    goal_name: ClassVar[str] = "reference"

    def _sample_goal(self, physics, random_state, theta0: np.ndarray) -> None:
        raise NotImplementedError

    def _goal_observation(self) -> np.ndarray:
        raise NotImplementedError

    def _goal_reward(self) -> float:
        raise NotImplementedError

    def _goal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _range_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) ends of the two joint ranges, rad."""
        return np.array([a for a, _ in self.ranges]), np.array([b for _, b in self.ranges])

    def distance(self) -> float:
        """The distance to the goal now (tracking: rad, reaching: m)."""
        raise NotImplementedError

    success_tolerance: float  # the distance within which the goal is met (task units)

    def success(self) -> bool:
        """Whether the goal is met now: ``distance() <= success_tolerance``."""
        return self.distance() <= self.success_tolerance

    def goal_point(self) -> np.ndarray:
        """The goal as a world point (m): where the rendered marker is drawn."""
        raise NotImplementedError

    def observation_bounds(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each observation's physical bounds (lo, hi), by observation name (not ``pixels``):
        the joint ranges; the joint speed bounds of ``pneuarm.env.arm_bounds``; the strokes;
        each chamber between the exhaust (atmosphere) and the supply pressure; the goal's
        (the joint ranges of a reference, a cube about the workspace for a target); the
        interaction force up to the largest pressure force of a cylinder (what the arm can
        resist at most). Values can pass them (end stops, pushes, a compressed chamber)."""
        if self._bounds is None:
            w = arm_bounds.joint_speed_bounds(self.dynamics, self.ranges, [self._torque_bound(j) for j in range(2)])
            p_lo = np.repeat([min(c.p_e, c.p_atm) for c in self.consts], 2)
            p_hi = np.repeat([c.p_s for c in self.consts], 2)
            bounds = {"theta_rad": self._range_bounds(), "theta_dot_rad_per_s": (-w, w),
                      "stroke_m": (np.zeros(2), np.array([c.stroke for c in self.consts])),
                      "pressure_pa": (p_lo, p_hi), self.goal_name: self._goal_bounds()}
            if self.params.observe_interaction:
                f_max = max(abs(f) for c in self.consts for f in _force_bounds(c))
                bounds["interaction_force_n"] = (np.zeros(1), np.array([f_max]))
            self._bounds = bounds
        return self._bounds

    def get_reward(self, physics) -> float:
        """Goal term in [0, 1] minus the compliance penalty w (F_int / F_scale)^2."""
        p = self.params
        penalty = p.compliance_weight * (self.interaction_force_n() / p.force_scale_n) ** 2
        return float(self._goal_reward() - penalty)


class JointTracking(PneumaticArmTask):
    """Track joint references: sines about the initial pose drawn per episode, or given ones.

    ``references`` (optional): two callables ``r(t) -> rad`` (e.g. ``pneuarm.references``
    objects); the arm then starts at rest at ``(r13(0), r35(0))``.
    """

    goal_name = "reference_rad"

    def __init__(self, params: ArmTaskParams | None = None, tracking: TrackingParams | None = None,
                 references: Sequence | None = None, **kwargs) -> None:
        self.tracking = tracking or TrackingParams()
        if references is not None and len(references) != 2:
            raise ValueError(f"references: one per joint (theta13, theta35), got {len(references)}")
        self.fixed_references = references
        super().__init__(params, **kwargs)
        mid = self._sample_theta(None, None)
        self.references = [_SineRad(float(mid[j]), 0.0, 0.0) for j in range(2)]

    def _initial_theta(self, random_state) -> np.ndarray:
        if self.fixed_references is None:
            return super()._initial_theta(random_state)
        theta0 = np.array([float(r(0.0)) for r in self.fixed_references])
        for j, (lo, hi) in enumerate(self.ranges):
            if not lo <= theta0[j] <= hi:
                raise ValueError(f"reference of {ARM_JOINTS[j]} starts at {theta0[j]:.4f} rad, "
                                 f"outside [{lo:.4f}, {hi:.4f}] rad")
        return theta0

    def _sample_goal(self, physics, random_state, theta0: np.ndarray) -> None:
        if self.fixed_references is not None:
            self.references = list(self.fixed_references)
            return
        tp, refs = self.tracking, []
        for j, (lo, hi) in enumerate(self.ranges):
            room = min(theta0[j] - lo, hi - theta0[j])
            amp = random_state.uniform(0.0, min(tp.amplitude_max_rad, room))
            freq = random_state.uniform(tp.freq_min_hz, tp.freq_max_hz)
            refs.append(_SineRad(float(theta0[j]), float(amp), float(freq)))
        self.references = refs

    def reference(self) -> np.ndarray:
        return np.array(self._references_now())

    def _references_now(self) -> tuple[float, float]:
        t = self._d.time
        r0, r1 = self.references
        return float(r0(t)), float(r1(t))

    def _errors_now(self) -> tuple[float, float]:
        """The two joint tracking errors now, rad (floats: numpy's values)."""
        (q0, q1), (r0, r1) = self.plant.theta_now(), self._references_now()
        return q0 - r0, q1 - r1

    def _goal_observation(self) -> np.ndarray:
        return self.reference()

    def _goal_reward(self) -> float:
        s = self.tracking.error_scale_rad
        e0, e1 = self._errors_now()
        e0, e1 = e0 / s, e1 / s
        # numpy's e**2 is e * e (Python's pow differs in the last bit), and numpy's exp
        # (math.exp differs from it in the last bit for about 1 value in 2000)
        g0, g1 = np.exp(np.array((-0.5 * (e0 * e0), -0.5 * (e1 * e1)))).tolist()
        return (g0 + g1) / 2.0  # the mean of the two (as np.mean sums two: exactly)

    def _goal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._range_bounds()

    def distance(self) -> float:
        """The largest joint tracking error now, rad."""
        e0, e1 = self._errors_now()
        return max(abs(e0), abs(e1))

    @property
    def success_tolerance(self) -> float:
        """``distance`` within which the goal is met: ``tracking.success_rad``."""
        return self.tracking.success_rad

    def goal_point(self) -> np.ndarray:
        """Where the end effector is at the reference angles now (m)."""
        ref = np.clip(self.reference(), *self._goal_bounds())
        return np.asarray(self.dynamics.site_position(ref, "end_effector"), float)


@dataclass(frozen=True)
class _SineRad:
    bias_rad: float
    amplitude_rad: float
    freq_hz: float

    def __call__(self, t: float) -> float:
        return self.bias_rad + self.amplitude_rad * math.sin(2 * math.pi * self.freq_hz * t)


class Reaching(PneumaticArmTask):
    """Bring the end effector to a target point, drawn per episode from the workspace."""

    goal_name = "target_m"

    def __init__(self, params: ArmTaskParams | None = None, reaching: ReachingParams | None = None,
                 **kwargs) -> None:
        self.reaching = reaching or ReachingParams()
        super().__init__(params, **kwargs)
        self.target_m = np.zeros(3)
        self._workspace = None

    def _sample_goal(self, physics, random_state, theta0: np.ndarray) -> None:
        theta_t = self._sample_theta(random_state, self.params.init_margin_rad)
        self.target_theta = theta_t
        self.target_m = np.asarray(self.dynamics.site_position(theta_t, "end_effector"), float)

    def _goal_observation(self) -> np.ndarray:
        return self.target_m.copy()

    def _goal_reward(self) -> float:
        """w (1 - d/D) + (1 - w) exp(-d^2 / 2 s^2): d the distance to the target, D the
        workspace's diameter (the linear term's slope w/D is the same everywhere in the
        workspace: a gradient towards the target from any pose), s = ``distance_scale_m``
        (the precision term near the target), w = ``linear_weight``. 1 on the target, >= 0."""
        rp = self.reaching
        d = self.distance()
        linear = 1.0 - min(d / self.workspace().diameter_m, 1.0)
        return rp.linear_weight * linear + (1.0 - rp.linear_weight) * math.exp(-0.5 * (d / rp.distance_scale_m) ** 2)

    def workspace(self):
        """The end effector's reachable set (``pneuarm.env.arm_bounds.Workspace``), cached."""
        if self._workspace is None:
            self._workspace = arm_bounds.workspace(self.dynamics, self.ranges)
        return self._workspace

    def _goal_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return arm_bounds.cube_about(self.workspace())

    def distance(self) -> float:
        """The end effector's distance to the target now, m."""
        return math.dist(self._d.site_xpos[self._ee_site], self.target_m)

    @property
    def success_tolerance(self) -> float:
        """``distance`` within which the goal is met: ``reaching.success_radius_m``."""
        return self.reaching.success_radius_m

    def goal_point(self) -> np.ndarray:
        return self.target_m.copy()


TASKS = {"tracking": JointTracking, "reaching": Reaching}
TASK_ARGUMENTS: dict[str, dict[str, type | tuple[type, ...]]] = {
    "tracking": {"tracking": TrackingParams},
    "reaching": {"reaching": ReachingParams},
}
COMMON_ARGUMENTS: dict[str, type | tuple[type, ...]] = {
    "arm": ArmParams, "actuator": ActuatorParams, "sensors": SensorParams}


def check_env_arguments(task: Any, seed: Any, params: Any, kwargs: dict[str, Any]) -> None:
    """TypeError/ValueError naming the first bad argument of ``make_env`` (before anything is
    built): the task's name, the seed, the parameter sets, the events and references."""
    arg.text("task", task, sorted(TASKS))
    arg.seed("seed", seed, random_state=True)
    arg.instance("params", params, ArmTaskParams, optional=True)
    known = {**COMMON_ARGUMENTS, **TASK_ARGUMENTS[task]}
    extra = {"pushes", "impacts"} | ({"references"} if task == "tracking" else set())
    arg.known_keywords(f"make_env({task!r})", kwargs, set(known) | extra)
    for key, value in kwargs.items():
        if key in known:
            arg.instance(key, value, known[key], optional=True)
        elif key == "pushes":
            arg.sequence(key, value, arg.of_type(Push))
        elif key == "impacts":
            arg.sequence(key, value, arg.of_type(Impact))
        elif key == "references" and value is not None:
            refs = arg.sequence(key, value, lambda name, v: v, length=2)
            for k, r in enumerate(refs):
                if not callable(r):
                    raise TypeError(f"references[{k}] = {r!r}: must be a reference (callable of t)")


def make_env(task: str = "tracking", *, seed: int | np.random.RandomState | None = None,
             params: ArmTaskParams | None = None, **kwargs) -> composer.Environment:
    """A composer environment of the pneumatic arm.

    Parameters
    ----------
    task : "tracking" or "reaching".
    seed : the environment's random state (int seed or ``numpy.random.RandomState``); fixes
        initial poses, references/targets, random pushes and sensor noise.
    params : :class:`ArmTaskParams` (action mode, control step, episode length, ...).
    **kwargs : passed to the task (``arm``, ``actuator``, ``sensors``, ``pushes``, ``impacts``,
        ``tracking``/``references`` or ``reaching``).
    """
    check_env_arguments(task, seed, params, kwargs)
    params = params or ArmTaskParams()
    t = TASKS[task](params, **kwargs)
    # legacy_step=False: a step of the physics without a loop bound (before the first reset)
    # is a plain mj_step, as in the compiled kernel (the legacy mj_step2/mj_step1 split would
    # evaluate the friction damping one substep late).
    # Half a substep off the time limit: the summed substep times fall short of it by
    # round-off, which would otherwise add one control step to every episode.
    limit_s = params.time_limit_s - 0.5 * t.physics_timestep
    # The model is the same in every episode: compiled once (composer's default recompiles
    # the MJCF and so rebuilds the plant at every reset: about 0.1 s, 15 % of a 5 s episode)
    return LoopEnvironment(t, time_limit=limit_s, random_state=seed,
                           strip_singleton_obs_buffer_dim=True, legacy_step=False,
                           recompile_mjcf_every_episode=False)


__all__ = ["ACTIONS", "ArmEntity", "ArmTaskParams", "JointTracking", "PneumaticArmTask",
           "Reaching", "ReachingParams", "TrackingParams", "make_env"]
