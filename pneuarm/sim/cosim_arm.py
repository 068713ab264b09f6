"""Closed loop of the pneumatic arm: one joint-space controller per joint (§6.3).

    every fast tick (1 kHz):        pushes and hand motion; per cylinder force loop -> voltage
        every controller tick:      tau_j = adapter_j.step(...)   (joint controller + feedforward)
                                    F_ref_j = tau_j / (ds_j/dθ_j)  (exact moment arm, §6.3.2)
        plant.advance(5 substeps)   pneumatics + MuJoCo at 5 kHz

A joint controller is any registered 1-DoF controller, run in joint units: position = angle
(rad), force = torque (N m), mass = the joint's inertia from Pinocchio (eq. 105). The
adapter adds the gravity torque g(θ) as feedforward (the linearised gravity stiffness of
eq. 105 is then compensated too), and optionally the cross-joint terms of eq. 105
(Coriolis and the other joint's inertial coupling), and can refresh the controller's inertia
from Pinocchio while running (LTV).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pneuarm.control.base import Controller, Measurement, PlantInfo, Reference
from pneuarm.control.force_loop import make_force_loop
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import joint_linearisation
from pneuarm.plants.arm.plant import JOINTS, ArmPlant
from pneuarm.pneumatics.cylinder import STATE_SPOOL
from pneuarm.pneumatics.valve import voltage_for_area
from pneuarm.sim.cosim import SimulationDiverged

FRAME_SITES = ("A", "B", "end_effector", "P", "R", "S", "U", "piston1_site", "piston2_site",
               "push_link3", "push_link5")
COLUMNS = ("t", "theta13", "theta35", "ref13", "ref35", "theta13_dot", "theta35_dot",
           "s1", "s2", "p1a", "p1b", "p2a", "p2b", "u1", "u2", "spool1", "spool2",
           "f1", "f2", "f1_ref", "f2_ref", "tau13", "tau35", "push_n", "contact_n",
           "hand_x", "hand_y", "hand_z", "ee_x", "ee_y", "ee_z", "k_max13", "k_max35")


@dataclass(frozen=True)
class Push:
    """A prescribed push at a link's push site (the spring scale of §6.4.2).

    The force ramps up over ``ramp_s`` (a human push, not a step), holds, and ramps down.
    ``force_n`` is the world-frame force vector (the arm moves in the world x-z plane).
    """

    link: str
    start_s: float
    duration_s: float
    force_n: tuple[float, float, float]
    ramp_s: float = 0.2

    def magnitude(self, t: float) -> float:
        """Profile factor in [0, 1] at t."""
        tau = t - self.start_s
        if tau <= 0 or tau >= self.duration_s:
            return 0.0
        r = self.ramp_s
        return min(1.0, tau / r, (self.duration_s - tau) / r) if r > 0 else 1.0


@dataclass(frozen=True)
class Impact:
    """A rigid hand moving along a straight line through a link's push site and back.

    The hand starts ``approach_m`` before the site (along -direction), moves at ``speed`` for
    ``approach_m + overtravel_m`` (past where the link was at the start), then returns. The
    contact force depends on how the arm gives way: its impedance.
    """

    link: str
    start_s: float
    speed_m_per_s: float
    direction: tuple[float, float, float]
    approach_m: float = 0.05
    overtravel_m: float = 0.03

    def position(self, t: float, origin: np.ndarray) -> np.ndarray | None:
        """Hand position at t given the site position at the start (None: not active)."""
        d = np.asarray(self.direction, float)
        d = d / np.linalg.norm(d)
        travel = self.approach_m + self.overtravel_m
        t_out = travel / self.speed_m_per_s
        tau = t - self.start_s
        if tau < 0 or tau > 2 * t_out:
            return None
        s = self.speed_m_per_s * (tau if tau <= t_out else 2 * t_out - tau)
        return origin + d * (s - self.approach_m)


@dataclass(frozen=True)
class BoundChange:
    """Change a joint controller's parameters at time t (e.g. the stiffness bound, Fig. 61)."""

    t_s: float
    joint: str
    params: dict[str, float]


class JointAdapter:
    """Runs a 1-DoF controller on one arm joint (angles in rad, torques in N m)."""

    def __init__(self, j: int, controller: Controller, feedforward: str = "gravity",
                 model_update_s: float = 0.0) -> None:
        if feedforward not in ("none", "gravity", "full"):
            raise ValueError(f"feedforward = {feedforward!r}: must be none, gravity or full")
        if model_update_s and not hasattr(controller, "update_plant"):
            raise ValueError(f"model_update_s = {model_update_s}: controller {controller.name!r} "
                             "has no model to update (only the MPCs do)")
        self.j, self.controller, self.feedforward = j, controller, feedforward
        self.model_update_s = model_update_s

    def reset(self, plant: ArmPlant, theta0: np.ndarray) -> None:
        self.plant = plant
        rate_hz = getattr(self.controller.params, "rate_hz", 100.0)
        self.dt = 1.0 / rate_hz
        self.info = self._info(theta0)
        self.controller.reset(self.info)
        self.last_update = 0.0
        self.tau_ff = 0.0
        self.tau_ctrl = 0.0

    def _info(self, theta: np.ndarray) -> PlantInfo:
        lin = joint_linearisation(self.plant.dynamics, theta, self.j + 1)
        lo, hi = self.plant.ranges[self.j]
        # Without feedforward the controller's model carries gravity as the constant stiffness
        # of eq. 105 (θ̈ = (K(g) θ + τ)/I, the thesis's choice); the offset is left to the
        # integral action. With feedforward, g(θ) is cancelled and the model has K = 0.
        k_g = lin.k_gravity_nm_per_rad if self.feedforward == "none" else 0.0
        return PlantInfo(actuator=self.plant.actuators[self.j], moving_mass_kg=lin.inertia_kg_m2,
                         x_min_m=lo, x_max_m=hi, dt_s=self.dt, stiffness_n_per_m=k_g)

    def step(self, t: float, y: Measurement, theta: np.ndarray, theta_dot: np.ndarray,
             ref: Reference, other_ref_acc: float, arms: np.ndarray, gravity: np.ndarray) -> float:
        """The joint torque to apply (controller output + feedforward), N m.

        ``arms`` and ``gravity`` are the plant's moment arms and g(θ) at ``theta``, computed
        once per tick for both joints by the caller."""
        dyn, j = self.plant.dynamics, self.j
        if self.model_update_s and t - self.last_update >= self.model_update_s:
            self._refresh(theta)
            self.last_update = t
        ff = 0.0
        if self.feedforward != "none":
            ff = float(gravity[j])
        if self.feedforward == "full":  # eq. 105's cross-joint terms as a known disturbance
            k = 1 - j
            ff += float(dyn.coriolis(theta, theta_dot)[j])
            ff += float(dyn.mass_matrix(theta)[j, k]) * other_ref_acc
        c = self.plant.consts[j]  # eq. 9 inline (numba's dispatch of c costs more than this)
        f_piston = y.p_a_pa * c.area_a - y.p_b_pa * c.area_b - c.p_atm * (c.area_a - c.area_b)
        tau_meas = arms[j] * f_piston - ff
        yj = y._replace(f_n=tau_meas)
        self.tau_ctrl = float(self.controller.step(t, yj, ref))
        self.tau_ff = ff
        return self.tau_ctrl + ff

    def _refresh(self, theta: np.ndarray) -> None:
        """LTV: re-linearise the joint's inertia at the current configuration (controllers
        with a model, i.e. the MPCs, set themselves up again keeping their state)."""
        info = self._info(theta)
        if abs(info.moving_mass_kg - self.info.moving_mass_kg) > 0.02 * self.info.moving_mass_kg:
            self.controller.update_plant(info)
            self.info = info


@dataclass
class ArmTrace:
    """Signals at the fast tick (``COLUMNS``) and per-joint controller diagnostics."""

    data: dict[str, np.ndarray]
    dt_s: float
    wall_s: float
    diagnostics: list[list[dict[str, Any]]] = field(default_factory=lambda: [[], []])
    run_metrics: list[dict[str, Any]] = field(default_factory=lambda: [{}, {}])
    push_windows: list[tuple[float, float]] = field(default_factory=list)
    """(start, end) of every push and every strike of the hand (the disturbance windows)."""
    frame_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frames: np.ndarray = field(default_factory=lambda: np.zeros((0, len(FRAME_SITES), 3)))
    """World positions of ``FRAME_SITES`` at ``frame_t`` (for the 3-D view)."""
    pushes: list[Push] = field(default_factory=list)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.data[key]

    @property
    def duration_s(self) -> float:
        return float(len(self.data["t"]) * self.dt_s)

    @property
    def real_time_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf


def simulate_arm(plant: ArmPlant, adapters: list[JointAdapter], references: list[Reference],
                 duration_s: float, *, pushes: list[Push] = (), impacts: list[Impact] = (),
                 bound_changes: list[BoundChange] = (), seed: int = 0,
                 fast_hz: float = 1000.0, keep_plans: bool = True,
                 frame_hz: float = 50.0) -> ArmTrace:
    """Run the arm with one adapter (joint controller) per joint, tracking ``references``."""
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s = {duration_s}: must be a positive finite number")
    if len(adapters) != 2 or len(references) != 2:
        raise ValueError("one adapter and one reference per joint (theta13, theta35)")
    sub = int(round(plant.substeps_per_s / fast_hz))
    rng = np.random.default_rng(seed)
    theta0 = np.array([float(references[0](0.0)), float(references[1](0.0))])
    for j, (lo, hi) in enumerate(plant.ranges):
        if not lo <= theta0[j] <= hi:
            raise ValueError(f"reference of {JOINTS[j]} starts at {math.degrees(theta0[j]):.2f} deg, "
                             f"outside the joint range [{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg")
    plant.reset(tuple(theta0), rng)
    loops = []
    divs = []
    for j, ad in enumerate(adapters):
        ad.reset(plant, theta0)
        rate = getattr(ad.controller.params, "rate_hz", 100.0)
        div = fast_hz / rate
        if abs(div - round(div)) > 1e-9:
            raise ValueError(f"joint {JOINTS[j]} controller rate_hz = {rate}: must divide {fast_hz}")
        divs.append(int(round(div)))
        fl = make_force_loop(getattr(ad.controller.params, "force_loop", "pid"))
        fl.reset(PlantInfo(actuator=plant.actuators[j], moving_mass_kg=1.0, x_min_m=0.0,
                           x_max_m=plant.actuators[j].cylinder.stroke_m, dt_s=1.0 / fast_hz),
                 1.0 / fast_hz)
        loops.append(fl)
    changes = sorted(bound_changes, key=lambda c: c.t_s)
    n = int(round(duration_s * fast_hz))
    buf = np.empty((n, len(COLUMNS)))
    diags: list[list[dict[str, Any]]] = [[], []]
    tau = np.zeros(2)
    f_ref = np.zeros(2)
    u = np.zeros(2)
    k_max = [getattr(ad.controller.params, "k_max_n_per_m", math.nan) for ad in adapters]
    impact_origin: dict[int, np.ndarray] = {}
    hand = plant.data.mocap_pos[0].copy()
    ee_site = plant.model.site("end_effector").id
    frame_ids = [plant.model.site(name).id for name in FRAME_SITES]
    frame_div = max(int(round(fast_hz / frame_hz)), 1)
    frames = np.empty(((n + frame_div - 1) // frame_div, len(frame_ids), 3))
    push_norms = {push: float(np.linalg.norm(push.force_n)) for push in pushes}
    push_vectors = {push: np.asarray(push.force_n, float) for push in pushes}
    push_links = sorted({push.link for push in pushes})
    outputs = [ad.controller.output for ad in adapters]
    qpos, qvel, site_xpos = plant.data.qpos, plant.data.qvel, plant.data.site_xpos
    qj0, qj1 = plant._qj
    dj0, dj1 = plant._dj
    qp0, qp1 = plant._qp
    theta = theta_dot = arms = gravity = None
    wall0 = time.perf_counter()
    for i in range(n):
        t = i / fast_hz
        while changes and changes[0].t_s <= t:
            ch = changes.pop(0)
            ad = adapters[JOINTS.index(ch.joint)]
            if hasattr(ad.controller, "set_bounds"):
                ad.controller.set_bounds(**ch.params)
            else:
                ad.controller.params = ad.controller.params.replace(**ch.params)
            k_max[JOINTS.index(ch.joint)] = getattr(ad.controller.params, "k_max_n_per_m", math.nan)
        push_mag = 0.0
        if pushes:
            total = {link: np.zeros(3) for link in push_links}
            for push in pushes:
                s = push.magnitude(t)
                total[push.link] += s * push_vectors[push]
                push_mag += s * push_norms[push]
            for link, f in total.items():
                plant.set_push(link, f if f.any() else None)
        for k, imp in enumerate(impacts):
            if t >= imp.start_s and k not in impact_origin:
                impact_origin[k] = plant.site_position(f"push_{imp.link}")
            if k in impact_origin:
                pos = imp.position(t, impact_origin[k])
                if pos is not None:
                    hand = pos
                    plant.set_hand(pos)
        ys = plant.measure()
        stepping = [i % div == 0 for div in divs]
        if any(stepping):  # the state both joints' controllers see this tick
            theta, theta_dot = plant.theta, plant.theta_dot
            if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(plant.states))):
                raise SimulationDiverged(f"non-finite arm state at t = {t:.4f} s")
            arms = plant.moment_arms(theta)
            gravity = plant.gravity_torque(theta)
        for j, ad in enumerate(adapters):
            if stepping[j]:
                other = references[1 - j].derivatives(t)[2]
                tau[j] = ad.step(t, ys[j], theta, theta_dot, references[j], other, arms, gravity)
                if not math.isfinite(tau[j]):
                    raise SimulationDiverged(f"joint {JOINTS[j]} controller returned {tau[j]} at t = {t:.4f} s")
                d = ad.controller.diagnostics()
                if d and keep_plans:
                    diags[j].append({"t": t, "tau_ff": ad.tau_ff, **d})
                f_ref[j] = tau[j] / arms[j]  # torque -> piston force via the moment arm (eq. 106)
            c = plant.consts[j]
            if outputs[j] == "force":
                u[j] = loops[j].step(f_ref[j], ys[j])
            elif outputs[j] == "area":
                u[j] = voltage_for_area(tau[j], c.u_off, c.u_min, c.u_max, c.a_max)
            else:
                u[j] = min(max(tau[j], c.u_min), c.u_max)
        plant.advance(sub, u)
        st = plant.states
        ee = site_xpos[ee_site]
        buf[i] = (t, qpos[qj0], qpos[qj1], 0.0, 0.0, qvel[dj0], qvel[dj1], qpos[qp0], qpos[qp1],
                  st[0, 3], st[0, 4], st[1, 3], st[1, 4], u[0], u[1], st[0, STATE_SPOOL],
                  st[1, STATE_SPOOL], st[0, 7], st[1, 7], f_ref[0], f_ref[1], tau[0], tau[1],
                  push_mag, plant.contact_force_n() if impacts else 0.0, hand[0], hand[1], hand[2],
                  ee[0], ee[1], ee[2], k_max[0], k_max[1])
        if i % frame_div == 0:
            frames[i // frame_div] = plant.data.site_xpos[frame_ids]
    wall = time.perf_counter() - wall0
    buf[:, 0] = np.arange(1, n + 1) / fast_hz
    buf[:, 3] = references[0](buf[:, 0])
    buf[:, 4] = references[1](buf[:, 0])
    data = {name: buf[:, k].copy() for k, name in enumerate(COLUMNS)}
    windows = [(p.start_s, p.start_s + p.duration_s) for p in pushes]
    windows += [(imp.start_s, imp.start_s + 2 * (imp.approach_m + imp.overtravel_m) / imp.speed_m_per_s)
                for imp in impacts]
    return ArmTrace(data=data, dt_s=1.0 / fast_hz, wall_s=wall, diagnostics=diags,
                    run_metrics=[ad.controller.run_metrics() for ad in adapters],
                    push_windows=windows, frame_t=(np.arange(len(frames)) * frame_div + 1) / fast_hz,
                    frames=frames, pushes=list(pushes))


def stroke_error_m(trace: ArmTrace, plant: ArmPlant) -> tuple[np.ndarray, np.ndarray]:
    """Tracking error at the pistons: stroke(θ) - stroke(θ_ref), m, per joint."""
    p = plant.arm
    lo13, hi13 = plant.ranges[0]
    lo35, hi35 = plant.ranges[1]
    e1 = (geo.stroke_from_theta13(np.clip(trace["theta13"], lo13, hi13), p)
          - geo.stroke_from_theta13(np.clip(trace["ref13"], lo13, hi13), p))
    e2 = (geo.stroke_from_theta35(np.clip(trace["theta35"], lo35, hi35), p)
          - geo.stroke_from_theta35(np.clip(trace["ref35"], lo35, hi35), p))
    return np.asarray(e1, float), np.asarray(e2, float)
