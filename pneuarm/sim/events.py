"""Events of a closed-loop run: pushes, strikes of a (compliant) hand, the testbed's shaker, and
changes of a controller's parameters (the stiffness bound of Fig. 61).

An event acts only through the plant's API (``set_push``, ``set_hand``, the shaker) or, for a
``BoundChange``, through the controller of its axis. ``run_loop`` asks each event type for one
``schedule(events, plant, loop)``: a callable run at the start of every fast tick, or None.
A schedule that can tell when it next acts carries ``next_busy(t)``: the first time >= t at
which it may act (before it, its ticks do nothing, and the loop runs them compiled); the
pushes carry a ``program`` that the compiled ticks run themselves (``PushProgram``).

Event types are registered (:func:`register_event`), in the order their schedules run within
a tick. A type that a scenario file can name (a :class:`ScenarioEvent`) declares, on its
class, everything the scenario schema needs: ``scenario_key`` (its ``[[key]]`` array of
tables), ``requires`` (the plant capability it needs,
``pneuarm.plants.scenario.PlantScenario.capabilities``; "" = any plant), ``max_count`` (0 =
any number), its fields as a :class:`pneuarm.params.ParamSet` (unit, range, source,
``required``) and ``for_run(ctx, where)``, the checks against the run (:class:`EventContext`)
that return the event the loop runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from pneuarm.hinge_units import piston_names, user_name
from pneuarm.params import ParamSet, nearest, param

MAX_SPEED_M_PER_S = 10.0  # a hand faster than this is no longer an impact of §6.4.2
END_MARGIN_S = 1e-6  # a strike's last compiled tick ends this much before the strike: below a tick
MAX_FORCE_N = 1000.0  # a scenario's push: beyond it no longer a push by hand (§6.4.2: 9 N)

_EVENT_TYPES: list[type] = []


def register_event(cls: type) -> type:
    """Class decorator: an event type. With ``schedule`` the loop runs it (registration order
    is the order within a tick); with ``scenario_key`` scenario files name it."""
    key = getattr(cls, "scenario_key", "")
    if cls in _EVENT_TYPES or (key and key in scenario_events()):
        raise ValueError(f"event type {cls.__name__} ({key or 'no scenario key'}) registered twice")
    _EVENT_TYPES.append(cls)
    return cls


def unregister_event(cls: type) -> None:
    """Remove a registered event type (a test's own)."""
    _EVENT_TYPES.remove(cls)


def event_types() -> tuple[type, ...]:
    """Every registered event type the loop runs, in the order its schedule runs in a tick."""
    return tuple(c for c in _EVENT_TYPES if hasattr(c, "schedule"))


def scenario_events() -> dict[str, type]:
    """Scenario key -> event type, for every type a scenario file can name."""
    return {c.scenario_key: c for c in _EVENT_TYPES if getattr(c, "scenario_key", "")}


BOUNDS = ("k_max_n_per_m", "b_max_ns_per_m", "m_max_kg")
"""What a ``BoundChange`` may change: the impedance bounds of a controller with ``set_bounds``
(the MPCs, §6.4.3); other controllers derive their internals from their parameters once, at
reset (a PID's gains), so a change during a run would be ignored or half applied."""


def changeable_params(controller_cls: type, rotary: bool = False) -> tuple[str, ...]:
    """The parameters a ``BoundChange`` may change on a controller of this class, by the
    names its user writes on the axis (a hinge's units on a hinge: ``pneuarm.hinge_units``)."""
    if not hasattr(controller_cls, "set_bounds"):
        return ()
    return tuple(user_name(controller_cls.Params, n, rotary) for n in BOUNDS)


class EventAxis(NamedTuple):
    """An axis as a scenario's events see it."""

    where: str  # how messages name it: "joints.theta13", or "axis x" on a one-axis plant
    controller: str  # its controller's registered name
    params: ParamSet  # that controller's parameters in this scenario, in the axis's units
    lo: float  # its usable range (m or rad)
    hi: float
    changeable: tuple[str, ...] = ()  # what a BoundChange may change (``changeable_params``)


@dataclass(frozen=True)
class EventContext:
    """What a scenario's events are checked against (``for_run``)."""

    duration_s: float  # the run as its file writes it: every event lies inside [0, duration_s)
    links: tuple[str, ...]  # the plant's links, where pushes and strikes act
    axes: Mapping[str, EventAxis]


class ScenarioEvent(ParamSet):
    """An event type a scenario file names (the fields are the set's, ``param`` with unit,
    range, source and ``required``); subclasses set the class attributes and ``for_run``."""

    scenario_key: ClassVar[str] = ""  # its [[key]] array of tables in a scenario file
    requires: ClassVar[str] = ""  # the plant capability it needs ("" = any plant)
    max_count: ClassVar[int] = 0  # entries a scenario may have (0 = any number)

    def for_run(self, ctx: EventContext, where: str) -> Any:
        """The event the loop runs, checked against the run (``where``: how errors name it)."""
        return self


def _in_run(value: float, ctx: EventContext, where: str) -> float:
    if not 0.0 <= value < ctx.duration_s:
        raise ValueError(f"{where} = {value!r}: must lie in the run, [0, {ctx.duration_s:g}) s")
    return value


def _link(link: str, ctx: EventContext, where: str) -> str:
    if not ctx.links:
        raise ValueError(f"{where} = {link!r}: the plant has no links to act at")
    if link not in ctx.links:
        raise ValueError(f"{where} = {link!r}: must be one of {list(ctx.links)}{nearest(link, ctx.links)}")
    return link


PROFILES = ("hold", "ramp")
FRAMES = ("world", "link")


@dataclass(frozen=True)
class Push(ScenarioEvent):
    """A prescribed push on a link (the spring scale of §6.4.2).

    Profile "hold": the force ramps up over ``ramp_s`` (a human push, not a step), holds, and
    ramps down. Profile "ramp": it rises linearly until the scale would read |F| at
    ``start_s + duration_s - ramp_s`` (a hand pulling a spring scale at a steady rate), then
    is released over ``ramp_s``. It acts at the link's push site (its centre of mass) or,
    with ``at``, at that fraction of the way along the link (``plant.link_ends``); ``force_n``
    is a world-frame vector or, with ``frame = "link"``, (along the link towards its distal
    end, normal to it in the arm plane, along the plane normal), turning with the link.
    """

    _name: ClassVar[str] = "push"
    scenario_key: ClassVar[str] = "pushes"
    requires: ClassVar[str] = "links"
    link: str = param("", "-", "the link whose push site the force acts at (the plant's links)", required=True)
    start_s: float = param(0.0, "s", "when the push starts (inside the run)", required=True)
    duration_s: float = param(1.0, "s", "how long it lasts, both ramps included", 0.0, lo_open=True, required=True)
    force_n: tuple[float, float, float] = param((0.0, 0.0, 0.0), "N", f"force vector (x, y, z) at its peak, in ``frame``; |F| <= {MAX_FORCE_N:g} N in a scenario", required=True)
    ramp_s: float = param(0.2, "s", "assumed: a push by hand (a spring scale, §6.4.2) rises and falls linearly over 0.2 s, not a step (profile 'ramp': the release)", 0.0)
    profile: str = param("hold", "-", "'hold': up over ramp_s, held, down over ramp_s; 'ramp': up linearly until the scale reads |F| (at duration_s - ramp_s), released over ramp_s", choices=PROFILES)
    at: float = param(math.nan, "-", "where along the link it acts: the fraction of the way from the link's proximal joint (0) to its distal end (1; the arm: link3 A to B, link5 B to C); not given: the link's push site (its centre of mass)", 0.0, 1.0)
    frame: str = param("world", "-", "'world': force_n in world coordinates; 'link': along the link (proximal to distal), normal to it in the plane (+90° about the plane normal), along the plane normal", choices=FRAMES)

    def for_run(self, ctx: EventContext, where: str) -> Push:
        """The push, checked against the run: its link, inside the run, ramps that fit, |F|."""
        _link(self.link, ctx, f"{where}.link")
        _in_run(self.start_s, ctx, f"{where}.start_s")
        ramps = 2 * self.ramp_s if self.profile == "hold" else self.ramp_s
        if ramps > self.duration_s or (self.profile == "ramp" and ramps == self.duration_s):
            raise ValueError(f"{where}.ramp_s = {self.ramp_s!r}: the ramp{'s up and down' if self.profile == 'hold' else ' down'} "
                             f"must fit in duration_s = {self.duration_s!r} s"
                             + (" (with time to rise)" if self.profile == "ramp" else ""))
        if self.start_s + self.duration_s > ctx.duration_s:
            raise ValueError(f"{where}.duration_s = {self.duration_s!r}: the push ends at "
                             f"{self.start_s + self.duration_s:g} s, after the run ({ctx.duration_s:g} s)")
        norm = math.sqrt(sum(v * v for v in self.force_n))
        if norm > MAX_FORCE_N:
            raise ValueError(f"{where}.force_n = {list(self.force_n)!r}: |F| = {norm:g} N exceeds "
                             f"{MAX_FORCE_N:g} N")
        return self

    @property
    def rise_s(self) -> float:
        """How long the force rises: ``ramp_s`` (profile "hold") or until the scale reads |F|."""
        return self.ramp_s if self.profile == "hold" else self.duration_s - self.ramp_s

    def magnitude(self, t: float) -> float:
        """Profile factor in [0, 1] at t (``push_profile``)."""
        return push_profile(t - self.start_s, self.duration_s, self.ramp_s, self.rise_s)

    def window(self) -> tuple[float, float]:
        return (self.start_s, self.start_s + self.duration_s)

    @staticmethod
    def schedule(pushes: list[Push], plant, loop) -> Callable[[float], None]:
        """Sum the pushes per link each tick (``push_tick``, the compiled ticks' code, on the
        program's record); the plant applies them (``set_push``: the force and its torque
        about the link's push site) and shows the summed magnitudes as ``push_force_n``."""
        for push in pushes:
            plant.check_link(push.link)
        links = sorted({p.link for p in pushes})
        active = [False]  # whether any push acted at the previous tick
        program = PushProgram(pushes, links, active, plant)
        rec = program.record

        def tick(t: float) -> None:
            if not push_tick_compiled(t, rec):  # nothing acts now or did: nothing to change
                return
            for k, link in enumerate(links):
                force, torque = rec.totals[k, :3], rec.totals[k, 3:]
                plant.set_push(link, force.copy() if rec.on[k] else None,
                               torque.copy() if rec.on[k] and torque.any() else None)
            plant.push_force_n = float(rec.state[MAGNITUDE])
            active[0] = bool(rec.state[ACTIVE])

        tick.program = program  # the same, compiled
        return tick


@register_jitable
def push_profile(tau: float, duration: float, ramp: float, rise: float) -> float:
    """A push's profile factor ``tau`` s after its start: up over ``rise``, down over ``ramp``
    before ``duration`` ends (0 outside it)."""
    if tau <= 0 or tau >= duration:
        return 0.0
    if ramp > 0:
        return min(1.0, tau / rise, (duration - tau) / ramp)
    return min(1.0, tau / rise) if rise > 0 else 1.0


class PushRecord(NamedTuple):
    """The pushes of a run as the compiled ticks read them (pneuarm.sim.compiled) and the
    Python tick computes them (``push_tick``): per push (start, duration, ramp, rise), its
    force vector, magnitude and link, and (``at``, frame: 0 world, 1 link); per link its summed
    force and torque about its push site, whether it is pushed, its push site, its ends
    (proximal, distal site; -1: none) and body; MuJoCo's site positions and frames and
    ``qfrc_applied`` (the pushes act there); the shared state (``ACTIVE``, ``PUSHED``,
    ``MAGNITUDE``) and scratch arrays (nothing is allocated per tick)."""

    timing: np.ndarray
    vecs: np.ndarray
    norms: np.ndarray
    link_of: np.ndarray
    where: np.ndarray
    totals: np.ndarray
    on: np.ndarray
    sites: np.ndarray
    ends: np.ndarray
    bodies: np.ndarray
    site_xpos: np.ndarray
    site_xmat: np.ndarray
    qfrc: np.ndarray  # the data's qfrc_applied (the pushes act there)
    state: np.ndarray
    scales: np.ndarray  # per push: its profile now
    scratch: np.ndarray  # (3, 3): force, torque and point of one mj_applyFT call


# the shared state of the pushes (``PushRecord.state``): a push acted at the last tick,
ACTIVE, PUSHED, MAGNITUDE = range(3)  # qfrc_applied holds pushes, the summed push force (N)
WORLD, LINK = 0, 1  # a push's frame (``PushRecord.where[q, 1]``)


@register_jitable
def _push_wrench(p, q, k) -> None:
    """Push ``q`` (on link ``k``) added to its link's totals: its force F (world frame, scaled
    by its profile) and, acting at a point x other than the push site s, the torque
    (x - s) x F about s (the same wrench on the rigid link)."""
    s, vec, tot = p.scales[q], p.vecs[q], p.totals[k]
    at, frame = p.where[q, 0], p.where[q, 1]
    if frame == WORLD and math.isnan(at):  # at the site, world frame (the default)
        for c in range(3):
            tot[c] += s * vec[c]
        return
    x, a, b, site = p.site_xpos, p.ends[k, 0], p.ends[k, 1], p.sites[k]
    f0, f1, f2 = s * vec[0], s * vec[1], s * vec[2]
    if frame == LINK:  # e1 along the link, e3 the plane normal (the site frame's z), e2 = e3 x e1
        u0, u1, u2 = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
        norm = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        u0, u1, u2 = u0 / norm, u1 / norm, u2 / norm
        r = p.site_xmat[site]  # row-major 3x3: the z axis is its third column
        n0, n1, n2 = r[2], r[5], r[8]
        w0, w1, w2 = n1 * u2 - n2 * u1, n2 * u0 - n0 * u2, n0 * u1 - n1 * u0
        f0 = s * (vec[0] * u0 + vec[1] * w0 + vec[2] * n0)
        f1 = s * (vec[0] * u1 + vec[1] * w1 + vec[2] * n1)
        f2 = s * (vec[0] * u2 + vec[1] * w2 + vec[2] * n2)
    tot[0] += f0
    tot[1] += f1
    tot[2] += f2
    if not math.isnan(at):  # the lever from the push site to the point of action
        r0 = x[a, 0] + at * (x[b, 0] - x[a, 0]) - x[site, 0]
        r1 = x[a, 1] + at * (x[b, 1] - x[a, 1]) - x[site, 1]
        r2 = x[a, 2] + at * (x[b, 2] - x[a, 2]) - x[site, 2]
        tot[3] += r1 * f2 - r2 * f1
        tot[4] += r2 * f0 - r0 * f2
        tot[5] += r0 * f1 - r1 * f0


@register_jitable
def push_tick(t, p) -> bool:
    """``Push.schedule``'s tick at time ``t``: each push's profile (``push_profile``), its
    wrench summed per link (``totals``, ``on``: a link with a non-zero force or torque) and
    the magnitudes summed, if any push acts now or did at the last tick (then True)."""
    n = p.timing.shape[0]
    if n == 0:  # a run without pushes: nothing to evaluate
        return False
    timing, scales, state = p.timing, p.scales, p.state
    any_s = False
    for q in range(n):
        scales[q] = push_profile(t - timing[q, 0], timing[q, 1], timing[q, 2], timing[q, 3])
        any_s = any_s or scales[q] != 0.0
    if not (state[ACTIVE] != 0.0 or any_s):
        return False
    totals = p.totals
    totals[:] = 0.0
    mag = 0.0
    for q in range(n):
        _push_wrench(p, q, p.link_of[q])
        mag += scales[q] * p.norms[q]
    for k in range(totals.shape[0]):
        on = False
        for c in range(6):
            on = on or totals[k, c] != 0.0
        p.on[k] = on
    state[MAGNITUDE] = mag
    state[ACTIVE] = any_s
    return True


push_tick_compiled = njit(cache=True)(push_tick)
"""``push_tick`` as machine code, for the Python tick (the compiled ticks inline it)."""


class PushProgram:
    """``Push.schedule``'s pushes as a ``PushRecord`` for the compiled ticks
    (pneuarm.sim.compiled), and the state they share with the Python tick: ``load`` before a
    compiled run of ticks, ``store`` after it (the plant's pushes, its ``_pushed`` flag and
    ``push_force_n``, and whether a push acted at the last tick)."""

    def __init__(self, pushes: list[Push], links: list[str], active: list[bool], plant) -> None:
        self.links, self.active = links, active
        self._on: dict[int, tuple] = {}  # (data, the record acting on it): record_on
        index = {link: k for k, link in enumerate(links)}
        points = [plant.push_point(link) for link in links]
        needs_ends = {p.link for p in pushes if p.frame == "link" or not math.isnan(p.at)}
        ends = [plant.link_ends(link) if link in needs_ends else (-1, -1) for link in links]
        data = getattr(plant, "data", None)
        self.record = PushRecord(
            np.array([(p.start_s, p.duration_s, p.ramp_s, p.rise_s) for p in pushes], float).reshape(-1, 4),
            np.array([p.force_n for p in pushes], float).reshape(-1, 3),
            np.array([float(np.linalg.norm(p.force_n)) for p in pushes]),
            np.array([index[p.link] for p in pushes], np.int64),
            np.array([(p.at, FRAMES.index(p.frame)) for p in pushes], float).reshape(-1, 2),
            np.zeros((len(links), 6)), np.zeros(len(links), bool),
            np.array([s for s, _ in points], np.int64), np.array(ends, np.int64).reshape(-1, 2),
            np.array([b for _, b in points], np.int32),
            data.site_xpos if data is not None else np.zeros((0, 3)),
            data.site_xmat if data is not None else np.zeros((0, 9)),
            data.qfrc_applied if data is not None else np.zeros(0), np.zeros(3),
            np.zeros(len(pushes)), np.zeros((3, 3)))

    def record_on(self, data) -> PushRecord:
        """``record`` acting on the MuJoCo data ``data`` (its site frames and ``qfrc_applied``)
        instead of the plant's: a kernel stepping a model of its own (the robot alone,
        pneuarm.plants.hand.RobotAlone); the pushes' state is the one ``record`` holds."""
        on = self._on.get(id(data))
        if on is None or on[0] is not data:
            on = self._on[id(data)] = (data, self.record._replace(
                site_xpos=data.site_xpos, site_xmat=data.site_xmat, qfrc=data.qfrc_applied))
        return on[1]

    def load(self, plant) -> None:
        pushes, rec = getattr(plant, "pushes", {}), self.record
        for k, link in enumerate(self.links):
            rec.on[k] = link in pushes
            rec.totals[k] = 0.0
            if link in pushes:
                rec.totals[k, :len(pushes[link])] = pushes[link]
        rec.state[:] = (self.active[0], getattr(plant, "_pushed", False),
                        getattr(plant, "push_force_n", 0.0))

    def store(self, plant) -> None:
        rec = self.record
        if not len(self.links) and not rec.state[PUSHED]:
            return  # nothing was pushed: nothing to hand back
        plant.pushes = {link: (rec.totals[k].copy() if rec.totals[k, 3:].any() else rec.totals[k, :3].copy())
                        for k, link in enumerate(self.links) if rec.on[k]}
        plant._pushed = bool(rec.state[PUSHED])
        plant.push_force_n = float(rec.state[MAGNITUDE])
        self.active[0] = bool(rec.state[ACTIVE])


@dataclass(frozen=True)
class Impact(ScenarioEvent):
    """A hand driven along a straight line through a link's push site and back.

    The hand (``pneuarm.plants.hand``: a human hand's mass and contact stiffness, pulled
    along the path by the spring of the person's arm) starts ``approach_m`` before the site (along -direction), moves at ``speed`` for
    ``approach_m + overtravel_m`` (past where the link was at the start), returns, and then
    withdraws out of reach (``park_hand``): a hand left standing where the strike began would
    be struck again by the arm swinging back (389 N against the θ35 end stop in arm-impacts,
    2 s after the 7 s strike had ended). Parked, the hand does not collide; the ticks of a
    strike run compiled too, but for its first and its last (``schedule``). The contact force depends on how the arm
    gives way, its impedance, and on the hand's own compliance.
    """

    _name: ClassVar[str] = "impact"
    scenario_key: ClassVar[str] = "impacts"
    requires: ClassVar[str] = "hand"
    link: str = param("", "-", "the link whose push site the hand strikes through", required=True)
    start_s: float = param(0.0, "s", "when the hand starts to move (inside the run)", required=True)
    speed_m_per_s: float = param(0.5, "m/s", f"the hand's speed, out and back (a scenario's at most {MAX_SPEED_M_PER_S:g} m/s)", 0.0, lo_open=True, required=True)
    direction: tuple[float, float, float] = param((1.0, 0.0, 0.0), "-", "world-frame direction of the strike (x, y, z; not zero, normalised)", required=True)
    approach_m: float = param(0.05, "m", "assumed: the hand starts 5 cm before the push site (out of contact)", 0.0)
    overtravel_m: float = param(0.03, "m", "assumed: the hand moves 3 cm past where the site was at the start (a firm strike)", 0.0)

    def _check(self) -> None:
        if not any(self.direction):
            raise ValueError(f"impact.direction = {list(self.direction)!r}: must not be zero (a direction)")

    def for_run(self, ctx: EventContext, where: str) -> Impact:
        """The strike, checked against the run: its link, its start inside the run, its speed."""
        _link(self.link, ctx, f"{where}.link")
        _in_run(self.start_s, ctx, f"{where}.start_s")
        if self.speed_m_per_s > MAX_SPEED_M_PER_S:
            raise ValueError(f"{where}.speed_m_per_s = {self.speed_m_per_s!r}: must be > 0 and <= "
                             f"{MAX_SPEED_M_PER_S:g} m/s")
        return self

    def path(self, times: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hand's path at ``times`` (s) given the site position at the start: positions
        and velocities (m, m/s; one row per time: out along ``direction`` at ``speed``, then
        back), and which times lie inside the strike."""
        d = np.asarray(self.direction, float)
        d = d / np.linalg.norm(d)
        t_out = (self.approach_m + self.overtravel_m) / self.speed_m_per_s
        tau = np.asarray(times, float) - self.start_s
        out = tau <= t_out
        s = self.speed_m_per_s * np.where(out, tau, 2 * t_out - tau)
        pos = origin + d * (s - self.approach_m)[:, None]
        vel = d * np.where(out, self.speed_m_per_s, -self.speed_m_per_s)[:, None]
        return pos, vel, (tau >= 0) & (tau <= 2 * t_out)

    def position(self, t: float, origin: np.ndarray) -> np.ndarray | None:
        """Hand position at t given the site position at the start (None: not active)."""
        pos, _, active = self.path(np.array([t]), origin)
        return pos[0] if active[0] else None

    def velocity(self, t: float) -> np.ndarray:
        """Velocity of the hand's path at t, m/s (out along ``direction``, then back)."""
        return self.path(np.array([t]), np.zeros(3))[1][0]

    def window(self) -> tuple[float, float]:
        return (self.start_s, self.start_s + 2 * (self.approach_m + self.overtravel_m) / self.speed_m_per_s)

    @staticmethod
    def schedule(impacts: list[Impact], plant, loop) -> Callable[[float], None]:
        """Move the plant's hand (``set_hand``) from each strike's start. Python acts at a
        strike's first tick (where the hand sets off from the site's position then) and at the
        tick after its end (the hand parked); between them the compiled ticks write the
        drive's commands along the path (``commands``: ``plant.hand_command``, the values
        ``set_hand`` writes), if the plant runs its ticks compiled with the hand out."""
        if getattr(plant, "hand", None) is None:  # (a scenario with [[impacts]] builds it one)
            raise ValueError(f"impacts: the {plant.name} plant has no striking hand (a custom "
                             "robot gets one with CustomPlant(robot, strikes=True))")
        for imp in impacts:
            plant.check_link(imp.link)
        plant.track_contact = True
        origin: dict[int, np.ndarray] = {}
        done: set[int] = set()

        def tick(t: float) -> None:
            for k, imp in enumerate(impacts):
                if t >= imp.start_s and k not in origin:
                    origin[k] = plant.site_position(f"push_{imp.link}")
                if k in origin and k not in done:
                    pos = imp.position(t, origin[k])
                    if pos is not None:
                        plant.set_hand(pos, imp.velocity(t))
                    elif t > imp.start_s:  # the strike is over: the hand withdraws
                        plant.park_hand()
                        done.add(k)

        def next_busy(t: float) -> float:
            """The first time >= t at which a strike needs Python: its start (not begun), or a
            microsecond before its end (begun; the tick after the end parks the hand)."""
            return min((max(imp.start_s if k not in origin else imp.window()[1] - END_MARGIN_S, t)
                        for k, imp in enumerate(impacts) if k not in done), default=math.inf)

        def commands(times: np.ndarray) -> CtrlProgram:
            """The hand's drive commands at the ticks ``times`` (no strike begins or ends among
            them, ``next_busy``): the last moving strike's, as ``tick`` leaves them."""
            moving = sorted(k for k in origin if k not in done)  # tick: the last one sets the hand
            if not moving:
                return CtrlProgram.of([], [], np.zeros((len(times), 0)))
            for k in moving:
                pos, vel, active = impacts[k].path(times, origin[k])
                if not active.all():
                    raise RuntimeError(f"impact {k}: compiled ticks at t = {times[~active][0]} s, after "
                                       "the strike ended")
            index = plant.hand_controls()
            return CtrlProgram.of(index, np.full(len(index), -1), plant.hand_command(pos, vel))

        tick.next_busy = next_busy
        if hasattr(plant, "hand_command"):
            tick.commands = commands
        return tick


@dataclass(frozen=True)
class BoundChange(ScenarioEvent):
    """Change an axis controller's parameters at time t (e.g. the stiffness bound, Fig. 61)."""

    _name: ClassVar[str] = "bound_change"
    scenario_key: ClassVar[str] = "bound_changes"
    t_s: float = param(0.0, "s", "when the change acts (inside the run)", required=True)
    joint: str = param("", "-", "the axis whose controller changes (a joint, or the testbed's x)", required=True)
    params: dict[str, Any] = param({}, "-", "a table of the axis controller's parameters and their new values (pneuarm controllers NAME)", required=True)

    def for_run(self, ctx: EventContext, where: str) -> BoundChange:
        """The change, checked against the run: its time, its axis, every parameter's name,
        type and range in that axis's controller."""
        _in_run(self.t_s, ctx, f"{where}.t_s")
        if self.joint not in ctx.axes:
            raise ValueError(f"{where}.joint = {self.joint!r}: must be one of {list(ctx.axes)}"
                             f"{nearest(self.joint, ctx.axes)}")
        axis = ctx.axes[self.joint]
        table = self.params
        if not table:
            raise ValueError(f"{where}.params = {table!r}: must be a non-empty table of controller parameters")
        names = [n for n, *_ in axis.params.rows()]
        for k in table:
            if k not in names:
                raise ValueError(f"{where}.params.{k}: not a parameter of {axis.where}'s controller "
                                 f"{axis.controller!r}{nearest(k, names)}")
            if k not in axis.changeable:
                raise ValueError(f"{where}.params.{k}: controller {axis.controller!r} cannot change it "
                                 "during a run" + (f" (it can change {', '.join(axis.changeable)})"
                                                   if axis.changeable else " (only the MPCs' bounds can change)"))
        changed = axis.params.with_overrides(dict(table), prefix=f"{where}.params")
        # the run's change, by the controller's own field names
        return BoundChange(self.t_s, self.joint, piston_names(type(changed), {k: getattr(changed, k) for k in table}))

    @staticmethod
    def schedule(changes: list[BoundChange], plant, loop) -> Callable[[float], None]:
        """Apply each change at the first fast tick at or after ``t_s`` (before the controllers
        step); MPCs re-derive their bounds (``set_bounds``), others get new parameters."""
        names = [ax.name for ax in plant.axes]
        for ch in changes:
            if ch.joint not in names:
                raise ValueError(f"bound change joint = {ch.joint!r}: must be one of {names}")
        pending = sorted(changes, key=lambda c: c.t_s)

        def tick(t: float) -> None:
            while pending and pending[0].t_s <= t:
                ch = pending.pop(0)
                change_axis_params(loop, names.index(ch.joint), ch.params)

        tick.next_busy = lambda t: max(pending[0].t_s, t) if pending else math.inf
        return tick


def change_axis_params(loop, j: int, params: dict[str, float]) -> None:
    """New parameters for axis ``j``'s controller of ``loop`` (``.axes``, ``.k_max``):
    ``Controller.update_params`` (MPCs re-derive their bounds); the recorded bound follows."""
    ctrl = loop.axes[j].controller
    ctrl.update_params(**params)
    loop.k_max[j] = ctrl.stiffness_bound()


@dataclass
class Shaker:
    """What the testbed's shaker does during a run (§4.1.3-4.1.4, App. A.4.3).

    mode "off": stinger disengaged throughout. "position": PD servo to ``signal(t)`` (a cart
    coordinate, m) with the stinger engaged over [engage_s, release_s). "force": ideal force
    source ``signal(t)`` (N, positive pushes the cart towards +x) over the same window.
    Before engagement the servo shadows the cart so that engaging is force-free.
    """

    mode: str = "off"
    signal: Callable[[float], float] | None = None
    engage_s: float = 0.0
    release_s: float = math.inf

    def __post_init__(self) -> None:
        if self.mode not in ("off", "position", "force"):
            raise ValueError(f"shaker.mode = {self.mode!r}: must be off, position or force")
        if self.mode != "off" and self.signal is None:
            raise ValueError(f"shaker.mode = {self.mode!r} needs a signal")
        if self.release_s < self.engage_s:
            raise ValueError(f"shaker.release_s = {self.release_s}: before engage_s = {self.engage_s}")

    @staticmethod
    def schedule(shakers: list[Shaker], plant, loop) -> Callable[[float], None] | None:
        """The shaker program: engage/release the stinger, drive the servo or the force source."""
        if len(shakers) > 1:
            raise ValueError(f"{len(shakers)} shakers: the testbed has one")
        sh = shakers[0]
        if sh.mode == "off":
            return None
        if not hasattr(plant, "set_stinger"):
            raise ValueError(f"a shaker needs the testbed; plant {plant.name!r} has none")
        state = {"engaged": False}

        def tick(t: float) -> None:
            active = sh.engage_s <= t < sh.release_s
            if active != state["engaged"]:
                if active and sh.mode == "force":
                    plant.set_shaker_servo(False)
                plant.set_stinger(active)
                state["engaged"] = active
            if sh.mode == "position":
                plant.shaker_command(position_m=sh.signal(t) if state["engaged"] else plant.x_m)
            else:
                plant.shaker_command(position_m=plant.x_m,
                                     force_n=sh.signal(t) if state["engaged"] else 0.0)

        def next_busy(t: float) -> float:  # engaging and releasing change the model: Python
            return next((s for s in (sh.engage_s, sh.release_s) if s >= t), math.inf)

        servo, motor, cart = plant.shaker_controls()

        def commands(times) -> CtrlProgram:
            """The commands of the ticks at ``times`` (no switch among them): the servo
            follows the signal or shadows the cart; the force source the signal or 0."""
            engaged = state["engaged"]
            if sh.mode == "position":
                if engaged:
                    return CtrlProgram.of([servo], [-1], np.array([[sh.signal(t)] for t in times]))
                return CtrlProgram.of([servo], [cart], np.zeros((len(times), 1)))
            forces = [[sh.signal(t) if engaged else 0.0] for t in times]
            return CtrlProgram.of([servo, motor], [cart, -1],
                               np.hstack([np.zeros((len(times), 1)), np.array(forces, float).reshape(-1, 1)]))

        tick.next_busy, tick.commands = next_busy, commands
        return tick


@dataclass(frozen=True)
class ShakerDrive(ScenarioEvent):
    """What a scenario's shaker does (``[[shakers]]``, the testbed's one shaker): the stinger
    engaged over [engage_s, release_s) with the shaker an ideal force source (mode "force":
    ``force_n`` on the cart, reached over ``ramp_s``) or its PD servo holding the cart at
    ``position_m`` (mode "position", §4.1.3 method 1). ``for_run`` gives the :class:`Shaker`."""

    _name: ClassVar[str] = "shaker"
    scenario_key: ClassVar[str] = "shakers"
    requires: ClassVar[str] = "shaker"
    max_count: ClassVar[int] = 1
    mode: str = param("force", "-", "'force': an ideal force source; 'position': the PD servo holds a position", choices=("force", "position"), required=True)
    engage_s: float = param(0.0, "s", "when the stinger engages (inside the run)", required=True)
    release_s: float = param(math.nan, "s", "when it releases (not given: held to the end of the run)")
    force_n: float = param(0.0, "N", "mode 'force': the force on the cart, + pushes towards +x")
    ramp_s: float = param(0.0, "s", "mode 'force': the force rises linearly over this time from engagement (0 = a step)", 0.0)
    position_m: float = param(math.nan, "m", "mode 'position': where the servo holds the cart (required in that mode; inside the axis range)")

    def for_run(self, ctx: EventContext, where: str) -> Shaker:
        """The :class:`Shaker` of this drive, checked against the run and the mode's fields."""
        _in_run(self.engage_s, ctx, f"{where}.engage_s")
        release = math.inf if math.isnan(self.release_s) else self.release_s
        if not release > self.engage_s:
            raise ValueError(f"{where}.release_s = {self.release_s!r}: must come after engage_s = "
                             f"{self.engage_s!r} s")
        other = {"force": (("position_m", not math.isnan(self.position_m)),),
                 "position": (("force_n", self.force_n != 0.0), ("ramp_s", self.ramp_s != 0.0))}
        for name, given in other[self.mode]:
            if given:
                raise ValueError(f"{where}.{name} = {getattr(self, name)!r}: not a field of mode = "
                                 f"{self.mode!r}")
        if self.mode == "force":
            f, t0, ramp = self.force_n, self.engage_s, self.ramp_s
            signal = (lambda t: f * min(1.0, (t - t0) / ramp)) if ramp > 0 else (lambda t: f)
            return Shaker("force", signal, self.engage_s, release)
        if math.isnan(self.position_m):
            raise ValueError(f"{where}.position_m: missing (mode = 'position' holds the cart there)")
        axis = next(iter(ctx.axes.values()))  # the shaker drives the one axis (the cart)
        if not axis.lo <= self.position_m <= axis.hi:
            raise ValueError(f"{where}.position_m = {self.position_m!r}: outside the axis range "
                             f"[{axis.lo:.4g}, {axis.hi:.4g}] m")
        x = self.position_m
        return Shaker("position", lambda t: x, self.engage_s, release)


class CtrlProgram(NamedTuple):
    """Actuator commands of a run of compiled ticks (pneuarm.sim.compiled): per command its
    ``ctrl`` index and either a qpos address to copy each tick (``source`` >= 0, a servo
    shadowing a joint) or its value per tick (``values[k]``, source -1)."""

    index: np.ndarray
    source: np.ndarray
    values: np.ndarray

    @classmethod
    def of(cls, index, source, values) -> CtrlProgram:
        """The program as the compiled ticks take it: always of one numba type (contiguous
        int64, int64 and float64 arrays), which the loop's call of the runner relies on
        (``ClosedLoop._call_runner``)."""
        index = np.ascontiguousarray(index, np.int64).reshape(-1)
        return cls(index, np.ascontiguousarray(source, np.int64).reshape(-1),
                   np.ascontiguousarray(values, float).reshape(len(values), len(index)))


for _cls in (BoundChange, Push, Impact, Shaker, ShakerDrive):  # a tick's order: bounds, forces, strikes, shaker
    register_event(_cls)


def schedules(events, plant, loop) -> list[Callable[[float], None]]:
    """One tick callable per event type present in ``events`` (unknown types raise)."""
    types = event_types()
    groups: dict[type, list[Any]] = {}
    for ev in events:
        if type(ev) not in types:
            raise ValueError(f"event {ev!r}: not one of {[t.__name__ for t in types]}")
        groups.setdefault(type(ev), []).append(ev)
    out = []
    for cls in types:
        if cls in groups:
            tick = cls.schedule(groups[cls], plant, loop)
            if tick is not None:
                out.append(tick)
    return out
