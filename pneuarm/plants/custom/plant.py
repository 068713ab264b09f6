"""A user's robot as a plant: any MJCF plus an actuator table, on the one kernel and loop.

One axis per cylinder (``pneuarm.plants.custom.robot``), named by its table entry, in rad (a
hinge) or m (a slide joint). The compiled kernel (``plants/kernel.advance_transmission``) runs
the valve and chambers of every cylinder at the physics rate with the stroke read from its
motor's length, so a tendon cylinder sees exactly the length MuJoCo applies its force along.

Everything a joint controller needs comes from MuJoCo at run time, not from hand-derived maps:
the moment arms d(stroke)/dq are the motors' rows of ``actuator_moment`` (the tendon Jacobian)
after the position stage, the gravity torques g(q) come from ``mj_rne`` at zero velocity, the
design inertia of an axis is the diagonal of ``mj_fullM`` and its gravity stiffness -dg/dq
(eq. 105) a central difference. Pushes act at the ``push_<link>`` sites of the table's
``[links]`` (``pneuarm.sim.events.Push``); with ``strikes`` the robot gets the compliant hand
(``pneuarm.plants.hand``), which strikes through the same sites and collides only with the
links' geoms (``pneuarm.sim.events.Impact``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from pneuarm import arguments as arg
from pneuarm.dispatch import DirectCall
from pneuarm.entity_table import EntityTable
from pneuarm.params import SensorParams
from pneuarm.plants.base import Axis, ControlState, SitePushes
from pneuarm.plants.custom.readout import (
    CylinderControl,
    CylinderReadout,
    control_state_now,
    cylinder_measure,
)
from pneuarm.plants.custom.robot import Robot, show_position
from pneuarm.plants.hand import ROBOT_HAND_PREFIX, Hand, HandPlant, RobotAlone, add_hand, park_above
from pneuarm.plants.kernel import (
    SRC_AUX,
    SRC_CONST,
    SRC_QPOS,
    SRC_QVEL,
    SRC_STATE,
    CompiledTicks,
    PlantTicks,
    RowSources,
    TransmissionStepper,
)
from pneuarm.plants.scene import dress
from pneuarm.plants.sensing import is_ideal, make_sensing, measurements, reset_sensing
from pneuarm.pneumatics.cylinder import (
    STATE_F,
    STATE_MDOT_A,
    STATE_MDOT_B,
    STATE_P_A,
    STATE_P_B,
    STATE_SIZE,
    STATE_SPOOL,
    actuator_const,
    equilibrium_state,
    transport_delay_substeps,
)
from pneuarm.signals import Y_SIZE, Measurement, PlantInfo, axis_columns

_LOOP_SUFFIXES = ("_ref", "_u", "_f_ref", "_cmd", "_k_max")
HAND_COLUMNS = ("contact_n", "hand_x", "hand_y", "hand_z")  # with strikes, after push_n
GRAVITY_STEP = 1e-6  # rad or m: central difference of g(q) for the gravity stiffness
_PALETTE = ((60, 110, 200), (90, 160, 90), (200, 120, 60), (150, 90, 180))
_ROD = (230, 140, 40)


def recording_table(robot: Robot, model: mujoco.MjModel, strikes: bool = False) -> EntityTable:
    """What a recording of the robot shows: per axis position, stroke, pressures, valve, forces
    and bound, the push (and the hand's contact) force; in 3-D each cylinder pin to pin, each
    body through its sites (and the strikes at the hand)."""
    series = {}
    for name, unit in zip(robot.axes, robot.units):
        scale, shown = (180 / math.pi, "deg") if unit == "rad" else (1e3, "mm")
        series[f"{name}/position_{shown}"] = ((name, name + "_ref"), (name, "reference"), scale,
                                              f"{name} {'angle' if unit == 'rad' else 'position'} ({shown})")
    for name, unit in zip(robot.axes, robot.units):
        k_suffix, k_unit = ("nm_per_rad", "N m/rad") if unit == "rad" else ("n_per_m", "N/m")
        series[f"{name}/stroke_mm"] = ((name + "_stroke",), ("stroke",), 1e3, f"{name} piston stroke (mm)")
        series[f"{name}/pressures_bar"] = ((name + "_p_a", name + "_p_b"), ("cap (a)", "rod (b)"), 1e-5,
                                           f"{name} chamber pressures (bar abs.)")
        series[f"{name}/valve_v"] = ((name + "_u",), ("valve",), 1.0, f"{name} valve voltage (V)")
        series[f"{name}/piston_force_n"] = ((name + "_f", name + "_f_ref"), ("pressure force", "reference"), 1.0,
                                            f"{name} piston force (N)")
        series[f"{name}/k_max_{k_suffix}"] = ((name + "_k_max",), ("K_max",), 1.0, f"{name} stiffness bound K_max ({k_unit})")
    series["interaction/push_n"] = ((("push_n", "contact_n"), ("push", "hand contact"), 1.0,
                                     "interaction forces on the robot (N)") if strikes else
                                    (("push_n",), ("push",), 1.0, "push force on the robot (N)"))
    strips: dict[str, tuple[tuple[str, ...], tuple[int, int, int]]] = {}
    for k, body in enumerate(range(1, model.nbody)):
        names = tuple(model.site(i).name for i in range(model.nsite)
                      if model.site_bodyid[i] == body and model.site(i).name
                      and not model.site(i).name.startswith("push_"))
        if len(names) >= 2:
            strips[f"robot/{model.body(body).name or f'body{body}'}"] = (names, _PALETTE[k % len(_PALETTE)])
    for c in robot.cylinders:
        if c.kind == "tendon":
            t = model.tendon(c.tendon).id
            adr, num = model.tendon_adr[t], model.tendon_num[t]
            pins = tuple(model.site(model.wrap_objid[w]).name for w in range(adr, adr + num)
                         if model.wrap_type[w] == mujoco.mjtWrap.mjWRAP_SITE)
            strips[f"robot/cylinders/{c.name}"] = (pins, _ROD)
    return EntityTable(app_id=f"pneuarm-{robot.name}", view="robot", view_name=robot.name,
                       series=series, tabs={"motion": len(robot.axes)}, strips=strips,
                       pushes="robot/pushes" if robot.links else "", side_by_side=True,
                       strikes=("robot/strikes", HAND_COLUMNS[1:], HAND_COLUMNS[0]) if strikes else ())


class CustomPlant(HandPlant, SitePushes):
    """Step a user's robot with one valve voltage per cylinder; a ``Plant``. With ``strikes``
    the model has the striking hand (``hand``; ``None`` without), and between strikes the
    compiled ticks step the robot's model alone (``alone``, a ``RobotAlone``; ``alone=False``:
    the model with the hand throughout, the same trace bit for bit at MuJoCo's cost of the
    parked hand, ``pneuarm bench robots`` compares the two)."""

    name = "custom"
    input = "voltage"

    def __init__(self, robot: Robot, sensors: SensorParams | None = None, strikes: bool = False,
                 alone: bool = True) -> None:
        arg.instance("robot", robot, Robot)
        arg.instance("sensors", sensors, SensorParams, optional=True)
        arg.instance("strikes", strikes, bool)
        arg.instance("alone", alone, bool)
        self.robot = robot
        self.sensors = sensors or SensorParams()
        self.timing = robot.timing  # read by the closed loop (output delay, jitter, overruns)
        self.model = m = robot_alone = robot.compile()
        if strikes:  # the hand waits above the robot, struck bodies: the links' sites' bodies
            park = park_above(m)
            bodies = [m.body(m.site_bodyid[m.site(site).id]).name for site in robot.links.values()]
            self.model = m = add_hand(dress(robot.spec.copy()), park, bodies).compile()
        self.data = mujoco.MjData(m)
        self.hand = Hand(m, self.data, park, ROBOT_HAND_PREFIX) if strikes else None
        # between strikes the compiled ticks step the robot alone (RobotAlone)
        self.alone = RobotAlone(robot_alone, m, self.data) if strikes and alone else None
        self.track_contact = False
        self._scratch = mujoco.MjData(m)  # configurations for g(q), M(q) (never stepped)
        cyl = robot.cylinders
        self.actuators = tuple(c.actuator for c in cyl)
        self.consts = tuple(actuator_const(a) for a in self.actuators)
        for c, cy in zip(self.consts, cyl):
            transport_delay_substeps(c, m.opt.timestep, f"cylinders.{cy.name}.actuator.cylinder.tube_length_m")
        self.states = np.zeros((len(cyl), STATE_SIZE))
        self.u_cmd = np.zeros(len(cyl))
        self._advance = TransmissionStepper(m, self.data, self.consts, [c.motor for c in cyl],
                                            np.array([c.length0_m for c in cyl]), self.states)
        self.axes = tuple(Axis(c.name, unit, *c.range, c.actuator) for c, unit in zip(cyl, robot.units))
        self.ranges = tuple(c.range for c in cyl)
        self._qadr = np.array([m.joint(c.joint).qposadr[0] for c in cyl])
        self._dadr = np.array([m.joint(c.joint).dofadr[0] for c in cyl])
        self._aadr = np.array([m.actuator(c.motor).id for c in cyl])
        self._length0 = np.array([c.length0_m for c in cyl])
        self.state_columns = tuple(col for c in cyl for col in axis_columns(c.name)
                                   if not any(col == c.name + s for s in _LOOP_SUFFIXES)) + ("push_n",)
        if strikes:
            self.state_columns += HAND_COLUMNS
        self.frame_sites = tuple(m.site(i).name for i in range(m.nsite) if m.site(i).name)
        self._frame_ids = [m.site(n).id for n in self.frame_sites]
        self.recording = recording_table(robot, m, strikes)
        self._push_site = {k: m.site(f"push_{k}").id for k in robot.links}
        self._push_body = {k: m.site_bodyid[i] for k, i in self._push_site.items()}
        self.pushes: dict[str, np.ndarray] = {}
        self._pushed = False
        self.push_force_n = 0.0
        self._gbuf = np.zeros(m.nv)
        d = self.data
        self._moment_views = (d.moment_rowadr, d.moment_rownnz, d.moment_colind, d.actuator_moment)
        self._aadr_list, self._dadr_list = self._aadr.tolist(), self._dadr.tolist()
        # trace_row()'s columns gathered in compiled code (compiled_ticks); SRC_AUX: the strokes
        state = (STATE_P_A, STATE_P_B, STATE_SPOOL, STATE_F, STATE_MDOT_A, STATE_MDOT_B)
        sources = []
        for i in range(len(cyl)):
            sources += ([(SRC_QPOS, self._qadr[i], 0), (SRC_QVEL, self._dadr[i], 0)]
                        + [(SRC_STATE, i, k) for k in state] + [(SRC_AUX, i, 0)])
        sources.append((SRC_CONST, 0, 0))  # the push force
        push_col = len(sources) - 1
        kernel = self._advance.kernel
        self._sensing = make_sensing(self.sensors, len(cyl))
        self._ideal_sensors = is_ideal(self._sensing, force_sensor=False)
        self._y = np.zeros((len(cyl), Y_SIZE))  # the measurement rows (measure, the compiled ticks)
        # the control state's scratch data: its own (configure() may move the other one's
        # axes between ticks; never stepped, its hand stays at its slides' origin)
        self._control_data = mujoco.MjData(m)
        self._control_state_call = DirectCall(control_state_now, records=(0, 1))
        self._compiled_alone = None
        if strikes:  # the hand's contact force and position, after the strokes in aux
            kernel = self.hand.kernel(kernel, len(cyl))
            self._advance.extend(kernel)  # the Python ticks step it too: one compiled kernel
        if self.alone is not None:  # its own stepper on the chamber states, the hand's columns its park
            alone_stepper = TransmissionStepper(robot_alone, self.alone.data, self.consts,
                                                [c.motor for c in cyl], self._length0, self.states)
            parked = (0.0, *self.hand.park_m.tolist())
            sources_alone = sources + [(SRC_CONST, 0, 0)] * 4
            ticks = self._ticks(self.alone.data, alone_stepper.kernel, sources_alone, push_col,
                                dict(zip(range(len(sources), len(sources) + 4), parked)))
            self._compiled_alone = CompiledTicks(alone_stepper, ticks, self.u_cmd, None,
                                                 data=self.alone.data, after=self.alone.leave)
        if strikes:
            sources += [(SRC_AUX, len(cyl) + k, 0) for k in range(4)]
        ticks = self._ticks(d, kernel, sources, push_col, {})
        self._readout, self._control = ticks.sensing, ticks.control
        self._compiled = CompiledTicks(self._advance, ticks, self.u_cmd, None)

    def _ticks(self, d: mujoco.MjData, kernel, sources: list, push_col: int,
               constants: dict[int, float]) -> PlantTicks:
        """The compiled ticks' records of the robot on the data ``d`` stepped by ``kernel``
        (the trace row's ``sources``, the SRC_CONST columns' values ``constants``); the
        sensors' state, the measurement rows and the control state's scratch data are the
        plant's one set."""
        values = np.zeros(len(sources))
        values[list(constants)] = list(constants.values())
        gather = RowSources(np.array(sources, np.int64), values, np.zeros((0, 3)), d.ten_length,
                            d.ten_velocity, np.array(self._frame_ids, np.int64), push_col)
        readout = CylinderReadout(self._sensing, self._qadr.astype(np.int64), self._dadr.astype(np.int64),
                                  self._aadr.astype(np.int64), d.moment_rowadr, d.moment_rownnz,
                                  d.moment_colind, d.actuator_moment)
        m, sd = self.model, self._control_data
        control = CylinderControl(readout, m._address, sd._address, sd.qpos, sd.qvel, np.zeros(m.nv))
        return PlantTicks(kernel, readout, control, gather, self._y)

    @property
    def substeps_per_s(self) -> float:
        return 1.0 / self.model.opt.timestep

    # -- MuJoCo's joint-space maps ------------------------------------------------------------
    def _configure(self, q_axes: np.ndarray, stage: str = "position") -> mujoco.MjData:
        """The scratch data at the current state with the axes at ``q_axes``: its position
        stage (``"position"``: tendons, moment arms, inertia) or only the kinematics and
        centres of mass that ``mj_rne`` needs (``"kinematics"``)."""
        d = self._scratch
        d.qpos[:] = self.data.qpos
        d.qpos[self._qadr] = q_axes
        if stage == "position":
            mujoco.mj_fwdPosition(self.model, d)
        else:
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_comPos(self.model, d)
        return d

    def _gravity_of(self, d: mujoco.MjData) -> np.ndarray:
        """g(q) at the configuration in ``d`` (kinematics done): ``mj_rne`` at rest."""
        d.qvel[:] = 0.0
        mujoco.mj_comVel(self.model, d)  # no velocity terms (cross_coupling sets some)
        mujoco.mj_rne(self.model, d, 0, self._gbuf)
        return self._gbuf[self._dadr]

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q), N m (N on a slide): the axis loads that hold the robot against gravity."""
        return self._gravity_of(self._configure(np.asarray(q, float), "kinematics"))

    def moment_arms(self, q: np.ndarray | None = None) -> np.ndarray:
        """d(stroke)/dq per axis from MuJoCo's actuator moment (m/rad; 1 on a slide), at the
        axis positions ``q`` (default: now)."""
        d = self.data if q is None else self._configure(np.asarray(q, float))
        rowadr, rownnz, colind, moment = ((d.moment_rowadr, d.moment_rownnz, d.moment_colind, d.actuator_moment)
                                          if q is not None else self._moment_views)
        out = np.zeros(len(self._aadr))
        for i, (a, k) in enumerate(zip(self._aadr_list, self._dadr_list)):
            adr = rowadr[a]
            for e in range(adr, adr + rownnz[a]):
                if colind[e] == k:
                    out[i] = moment[e]
        return out

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """The joint-space inertia of the axes at ``q`` (the other joints held)."""
        d = self._configure(np.asarray(q, float))
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, d, full)
        return full[np.ix_(self._dadr, self._dadr)]

    def info(self, axis: int, dt_s: float, at: np.ndarray | None = None) -> PlantInfo:
        """A joint controller's design model at ``at`` (default: the middle of the ranges): the
        axis's inertia and gravity stiffness -dg/dq (eq. 105)."""
        q = np.array([0.5 * (lo + hi) for lo, hi in self.ranges]) if at is None else np.asarray(at, float)
        lo, hi = self.ranges[axis]
        a, b = q.copy(), q.copy()
        a[axis] = max(q[axis] - GRAVITY_STEP, lo)
        b[axis] = min(q[axis] + GRAVITY_STEP, hi)
        dg = (self.gravity_torque(b)[axis] - self.gravity_torque(a)[axis]) / (b[axis] - a[axis])
        return PlantInfo(actuator=self.actuators[axis], moving_mass_kg=float(self.mass_matrix(q)[axis, axis]),
                         x_min_m=lo, x_max_m=hi, dt_s=dt_s, stiffness_n_per_m=float(-dg))

    def cross_coupling(self, j: int, q: np.ndarray, q_dot: np.ndarray) -> tuple[float, float]:
        """Eq. 105's cross-joint terms on axis j of a two-axis robot: (Coriolis, M_jk)."""
        if len(self.axes) != 2:
            raise ValueError(f"feedforward 'full': needs two axes, {self.robot.name} has {len(self.axes)}")
        d = self._configure(np.asarray(q, float))
        g = self._gravity_of(d).copy()
        d.qvel[self._dadr] = q_dot
        mujoco.mj_fwdVelocity(self.model, d)
        mujoco.mj_rne(self.model, d, 0, self._gbuf)
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, d, full)
        return float(self._gbuf[self._dadr[j]] - g[j]), float(full[self._dadr[j], self._dadr[1 - j]])

    # -- reset, disturbances ---------------------------------------------------------------------
    def reset(self, q0: Sequence[float], rng: np.random.Generator, pressurised: bool = True) -> None:
        """At rest at the axis positions ``q0``, chambers holding the robot against gravity."""
        q0 = np.asarray(q0, float)
        for j, (lo, hi) in enumerate(self.ranges):
            if not lo <= q0[j] <= hi:
                unit = self.axes[j].unit
                raise ValueError(f"{self.axes[j].name} starts at {show_position(unit, q0[j])}, outside its "
                                 f"stroke's range [{show_position(unit, lo)}, {show_position(unit, hi)}]")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._qadr] = q0
        self._advance.forward()
        hold = self.gravity_torque(q0) / self.moment_arms()
        for i, c in enumerate(self.consts):
            stroke = float(d.actuator_length[self._aadr[i]] - self._length0[i])
            if pressurised:
                self.states[i] = equilibrium_state(c, stroke, force_n=float(hold[i]))
            else:
                self.states[i] = equilibrium_state(c, stroke, p_b_pa=c.p_atm)
                self.states[i, STATE_P_A] = c.p_atm
                self.states[i, 1] = c.p_atm * (c.v_dead_a + c.area_a * stroke) / (c.r_gas * c.t_supply)
            self.u_cmd[i] = c.u_off
        self.pushes, self._pushed, self.push_force_n = {}, False, 0.0
        if self.hand is not None:
            self.park_hand()
        self.track_contact = False
        self.rng = rng
        reset_sensing(self._sensing, rng, self.states[:, STATE_P_A:STATE_P_B + 1], self.data.time)
        self._compiled = self._compiled._replace(rng=None if self._ideal_sensors else rng)
        if self._compiled_alone is not None:
            self._compiled_alone = self._compiled_alone._replace(rng=self._compiled.rng)

    def park_hand(self) -> None:
        """``Hand.park``, and the position and velocity stages at the parked hand (the
        substeps run ``mj_step2`` first: its drive must act on the hand where it now is)."""
        self.hand.park()
        self._advance.forward()

    def set_hand(self, pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray | None = None) -> None:
        """``HandPlant.set_hand``; the hand set off from its park: the position and velocity
        stages at its path's start (without them its drive's first substep pulled on its
        parked length: 2.5 kN on pendulum-hold's strike, sending the hand off at 1.3 m/s
        instead of 0.5)."""
        jump = self.hand.parked
        super().set_hand(pos_world_m, vel_world_m_per_s)
        if jump:
            self._advance.forward()

    def check_link(self, link: str) -> None:
        if link not in self._push_site:
            raise ValueError(f"push link {link!r}: {self.robot.name} has "
                             + (f"the links {sorted(self._push_site)}" if self._push_site else
                                "no links (declare them in the actuator table's [links])"))

    def push_torques(self, link: str, force_world_n: np.ndarray, q: np.ndarray | None = None) -> np.ndarray:
        """The axis loads J^T F of a force at the site of ``link`` (at ``q``, default now)."""
        self.check_link(link)
        d = self.data if q is None else self._configure(np.asarray(q, float))
        jac = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, d, jac, None, self._push_site[link])
        return (jac.T @ np.asarray(force_world_n, float))[self._dadr]

    # -- stepping and sensing ------------------------------------------------------------------
    def advance(self, n_substeps: int, u_volts: np.ndarray) -> None:
        """Hold the valve voltages (one per cylinder) for n physics substeps."""
        self.apply_pushes()
        self.u_cmd[:] = u_volts
        self._advance(n_substeps, self.u_cmd)
        if self.hand is not None:
            self.hand.steady = self.hand.parked

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    @property
    def q_dot(self) -> np.ndarray:
        return self.data.qvel[self._dadr].copy()

    @property
    def strokes(self) -> np.ndarray:
        return self.data.actuator_length[self._aadr] - self._length0

    def compiled_ticks(self) -> CompiledTicks | None:
        """The compiled loop's view of the robot (pneuarm.sim.compiled); its push-force column
        is written by the runner, per tick. While the hand is parked: the ticks on the
        robot's model alone (``RobotAlone``: its data brought up to now, and the plant's back
        after the ticks, ``CompiledTicks.after``), from the tick after the park on (None at
        the park's tick: a Python tick steps the model with the hand once, which leaves the
        hand's part of the data as every later step would)."""
        ticks = self._compiled
        if self._compiled_alone is not None and self.hand.parked:
            if not self.hand.steady:
                return None
            self.alone.enter()
            ticks = self._compiled_alone
        ticks.stepper.kernel.clock[0] = self.data.time
        return ticks

    def control_state(self) -> ControlState:
        """Axis positions, rates (the differentiated measurement with that option), MuJoCo's
        moment arms and gravity loads now: the compiled ticks' code
        (``pneuarm.plants.custom.readout.cylinder_control_state``; ``gravity_torque`` and
        ``moment_arms`` give the same numbers)."""
        out = np.full((4, len(self.axes)), math.nan)
        self._control_state_call(self._control, self._advance.kernel, out)
        return ControlState(out[0], out[1], out[2], out[3])

    def trace_row(self) -> tuple[float, ...]:
        q, qd, st, strokes = self.data.qpos, self.data.qvel, self.states, self.strokes
        row: list[float] = []
        for i in range(len(self.axes)):
            s = st[i]
            row += (q[self._qadr[i]], qd[self._dadr[i]], s[STATE_P_A], s[STATE_P_B], s[STATE_SPOOL],
                    s[STATE_F], s[STATE_MDOT_A], s[STATE_MDOT_B], strokes[i])
        row.append(self.push_force_n)
        if self.hand is not None:
            row.append(self.contact_force_n() if self.track_contact else 0.0)
            row += self.hand.state()[0].tolist()
        return tuple(row)

    def site_positions(self) -> np.ndarray:
        return self.data.site_xpos[self._frame_ids]

    def measure(self) -> list[Measurement]:
        """Per axis: position (rad or m) and its cylinder's two chamber pressures
        (``pneuarm.plants.custom.readout.cylinder_measure``)."""
        t = self.data.time
        cylinder_measure(self._readout, self._advance.kernel, t, self.rng, self._y)
        return measurements(t, self._y)

