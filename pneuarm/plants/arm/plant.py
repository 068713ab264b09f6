"""The pneumatic CRR arm as a plant: MuJoCo arm + two valve/cylinder actuators at 5 kHz (§6.2).

Each cylinder is the actuator of pneuarm.pneumatics (its own bore and stroke from
``ArmParams.cylinder1/2``; gas, valve and seal friction shared), coupled exactly as on the
1-DoF testbed: the compiled kernel reads each piston's stroke and velocity from MuJoCo every
substep and writes its force into the piston motor.

Disturbances: prescribed pushes at the link sites (the thesis's spring scale, §6.4.2) through
``qfrc_applied``, and a compliant hand (``pneuarm.plants.hand``: a human hand's mass and
stiffness, driven along the strike's path by a spring) that strikes the links through contact,
so that the impact force depends on the arm's impedance (``contact_force_n`` measures it). The events of
``pneuarm.sim.events`` (``Push``, ``Impact``) drive them. A ``pneuarm.plants.base.Plant`` with
the axes ``theta13`` and ``theta35`` (rad).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import mujoco
import numpy as np

from pneuarm import arguments as arg
from pneuarm.dispatch import DirectCall
from pneuarm.entity_table import EntityTable
from pneuarm.params import ActuatorParams, SensorParams, TimingParams
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import FullArmDynamics, SimplifiedArmDynamics, joint_linearisation
from pneuarm.plants.arm.model import build_arm_mjcf, set_configuration
from pneuarm.plants.arm.params import ArmDesignParams, ArmParams, default_arm_params
from pneuarm.plants.arm.readout import (
    ArmReadout,
    JointTables,
    arm_measure,
    joint_control_state,
)
from pneuarm.plants.base import Axis, ControlState, SitePushes
from pneuarm.plants.hand import HAND_CONTACT_BIT, HAND_PARK, Hand, HandPlant, with_hand
from pneuarm.plants.kernel import (
    SRC_AUX,
    SRC_CONST,
    SRC_QPOS,
    SRC_QVEL,
    SRC_SITE,
    SRC_STATE,
    CompiledTicks,
    PlantTicks,
    RowSources,
    Stepper,
    pneumatics_substep,
    sync_chambers,
)
from pneuarm.plants.sensing import (
    differentiated,
    is_ideal,
    make_sensing,
    measurements,
    reset_sensing,
)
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

JOINTS = ("theta13", "theta35")
LOOPS = (("R (piston1 - link3)", ("piston1_R", "R")), ("U (piston2 - link5)", ("piston2_U", "U")))
BRANCHES = (("theta13", ("A", "P", "R")), ("theta35", ("B", "S", "U")))
"""The slider-crank triangles (vertex at the joint) whose orientation is the assembly mode."""
LOOP_RESIDUAL_LIMIT_M = 5e-4
"""Invariant: a loop open by more than this has failed. The soft connect constraint opens with the
load it carries: measured at most 2.1e-5 m under 300 N force steps into the stops
(tests/test_end_stops.py) and 1.23e-4 m with an arm LQT driving theta35 from stop to stop at
24 rad/s (randomised property suite, case 128 of ``pneuarm.study.properties``; the residual halves
with ``arm.loop_timeconst_s`` = 4e-4). 5e-4 m is 7 % of the smallest moment arm (7 mm): beyond it
the kinematic maps no longer describe the linkage; a flip is caught by the branch check."""
PISTONS = ("piston1", "piston2")
PUSH_SITES = {"link3": "push_link3", "link5": "push_link5"}
LINK_ENDS = {"link3": ("A", "B"), "link5": ("B", "end_effector")}
"""Each link's proximal joint and distal end (sites): a push's ``at`` and link frame."""
MOMENT_ARM_TABLE_POINTS = 4001
GRAVITY_TABLE_POINTS = 41
STROKE_TABLE_POINTS = 20001  # θ(stroke) for quantised readings: 1.6-2.5 um spacing, error < 3e-8 rad
FRAME_SITES = ("A", "B", "end_effector", "P", "R", "S", "U", "piston1_site", "piston2_site",
               "push_link3", "push_link5")
_LOOP_SUFFIXES = ("_ref", "_u", "_f_ref", "_cmd", "_k_max")
EXTRA_COLUMNS = ("push_n", "contact_n", "hand_x", "hand_y", "hand_z", "ee_x", "ee_y", "ee_z")
RECORDING = EntityTable(
    app_id="pneuarm-arm", view="arm", view_name="CRR arm (from the MJCF's geoms)",
    series={  # entity -> (trace columns, names, scale, view title)
        "joints/theta13_deg": (("theta13", "theta13_ref"), ("θ13", "reference"), 180 / math.pi, "joint angle θ13 (deg)"),
        "joints/theta35_deg": (("theta35", "theta35_ref"), ("θ35", "reference"), 180 / math.pi, "joint angle θ35 (deg)"),
        "pistons/stroke_mm": (("theta13_stroke", "theta35_stroke"), ("piston 1", "piston 2"), 1e3, "piston strokes (mm)"),
        "pressures/cylinder1_bar": (("theta13_p_a", "theta13_p_b"), ("cap (a)", "rod (b)"), 1e-5, "cylinder 1 chamber pressures (bar abs.)"),
        "pressures/cylinder2_bar": (("theta35_p_a", "theta35_p_b"), ("cap (a)", "rod (b)"), 1e-5, "cylinder 2 chamber pressures (bar abs.)"),
        "valves/voltage_v": (("theta13_u", "theta35_u"), ("valve 1", "valve 2"), 1.0, "valve voltages (V)"),
        "forces/piston1_n": (("theta13_f", "theta13_f_ref"), ("pressure force", "reference"), 1.0, "piston 1 force (N)"),
        "forces/piston2_n": (("theta35_f", "theta35_f_ref"), ("pressure force", "reference"), 1.0, "piston 2 force (N)"),
        "forces/joint_torque_nm": (("theta13_cmd", "theta35_cmd"), ("τ13", "τ35"), 1.0, "joint torque commands (N m)"),
        "forces/interaction_n": (("push_n", "contact_n"), ("push", "hand contact"), 1.0, "interaction forces on the arm (N)"),
        "bounds/k_max_nm_per_rad": (("theta13_k_max", "theta35_k_max"), ("θ13 K_max", "θ35 K_max"), 1.0, "stiffness bounds K_max (N m/rad)"),
    },
    tabs={"motion": 5, "valves & forces": 6},
    pushes="arm/pushes", strikes=("arm/strikes", ("hand_x", "hand_y", "hand_z"), "contact_n"),
    side_by_side=False,
    show_if_event={"hand": "Impact"})  # the hand waits out of reach: drawn only in runs with strikes


def arm_actuators(arm: ArmParams, actuator: ActuatorParams) -> tuple[ActuatorParams, ActuatorParams]:
    """The two actuators: shared gas/valve/friction, each with its own cylinder."""
    return (dataclasses.replace(actuator, cylinder=arm.cylinder1),
            dataclasses.replace(actuator, cylinder=arm.cylinder2))


class ArmPlant(HandPlant, SitePushes):
    """Step the arm with two valve voltages; read joint angles, strokes, pressures, forces."""

    name = "arm"
    input = "voltage"
    state_columns = tuple(c for j in JOINTS for c in axis_columns(j)
                          if not any(c == j + suf for suf in _LOOP_SUFFIXES)) + EXTRA_COLUMNS
    frame_sites = FRAME_SITES
    recording = RECORDING
    piston_motors = tuple(f"{p}_force" for p in PISTONS)  # per axis: the pressure force's motor

    def __init__(self, arm: ArmParams | None = None, actuator: ActuatorParams | None = None,
                 sensors: SensorParams | None = None, *, model: mujoco.MjModel | None = None,
                 data: mujoco.MjData | None = None, timing: TimingParams | None = None,
                 design: ArmDesignParams | None = None) -> None:
        """The plant on its own MuJoCo model, or bound to ``model``/``data`` compiled elsewhere
        from the same MJCF (the dm-control environment's physics). ``timing``: the controller
        output delay the closed loop applies (default: none). ``design``: the controllers'
        design model (``info``, the control state's moment arms and gravity; default: the
        full model, exact arms)."""
        for name, value, kind in (("arm", arm, ArmParams), ("actuator", actuator, ActuatorParams),
                                  ("sensors", sensors, SensorParams), ("timing", timing, TimingParams),
                                  ("model", model, mujoco.MjModel), ("data", data, mujoco.MjData),
                                  ("design", design, ArmDesignParams)):
            arg.instance(name, value, kind, optional=True)
        if (model is None) != (data is None):
            raise ValueError(f"model = {model!r}, data = {data!r}: give both or neither")
        self.arm = arm or default_arm_params()
        self.actuator = actuator or ActuatorParams()
        self.sensors = sensors or SensorParams()
        self.timing = timing or TimingParams()
        self.design = design or ArmDesignParams()
        self._sensing = make_sensing(self.sensors, 2)  # realism: noise, A/D, transducers, velocity
        self._ideal_sensors = is_ideal(self._sensing, force_sensor=False)
        self.actuators = arm_actuators(self.arm, self.actuator)
        self.consts = tuple(actuator_const(a) for a in self.actuators)
        if model is None:
            spec = mujoco.MjSpec.from_string(with_hand(build_arm_mjcf(self.arm), contact_sensor=True))
            for link in ("link3", "link5"):  # only the hand collides, and only with the links
                spec.geom(link).conaffinity = HAND_CONTACT_BIT
            model = spec.compile()
            data = mujoco.MjData(model)
        self.model, self.data = model, data
        self.dynamics = FullArmDynamics(self.arm)
        # the controllers' model of the arm (§6.3): the full one, or App. D.4.1's double pendulum
        self.design_dynamics = (self.dynamics if self.design.dynamics == "full" else
                                SimplifiedArmDynamics(self.arm, moment_arms=self.design.moment_arms))
        for i, c in enumerate(self.consts):
            transport_delay_substeps(c, model.opt.timestep, f"plant.arm.cylinder{i + 1}.tube_length_m")
        self.states = np.zeros((2, STATE_SIZE))
        self.u_cmd = np.zeros(2)
        self._advance = Stepper(self.model, self.data, self.consts, list(PISTONS),
                                list(self.piston_motors), self.states, loops=LOOPS,
                                loop_tol_m=LOOP_RESIDUAL_LIMIT_M, branches=BRANCHES)
        self._base = self.model.body("base").id
        m = self.model
        self._const_table = self._advance.kernel.consts
        self._qadr = np.array([m.joint(p).qposadr[0] for p in PISTONS], np.int64)
        self._dadr = np.array([m.joint(p).dofadr[0] for p in PISTONS], np.int64)
        self._cadr = np.array([m.actuator(f"{p}_force").id for p in PISTONS], np.int64)
        self._qj = [int(m.joint(j).qposadr[0]) for j in JOINTS]
        self._dj = [int(m.joint(j).dofadr[0]) for j in JOINTS]
        self._qp = [int(m.joint(p).qposadr[0]) for p in PISTONS]
        self._at = tuple(np.array(a, np.int64) for a in (self._qj, self._dj, self._qp))  # (take)
        self.hand = Hand(m, self.data, HAND_PARK)
        self._push_body = {k: m.site(s).bodyid[0] for k, s in PUSH_SITES.items()}
        self._push_site = {k: m.site(s).id for k, s in PUSH_SITES.items()}
        self.ranges = (geo.theta13_range(self.arm), geo.theta35_range(self.arm))
        # Exact moment arms ds/dθ tabulated over each joint's range: the controllers need
        # them at every tick, and the vectorised maps cost ~100 us a call.
        self._arm_grid = []
        for j, (lo, hi) in enumerate(self.ranges):
            grid = np.linspace(lo, hi, MOMENT_ARM_TABLE_POINTS)
            fn = geo.moment_arm_1 if j == 0 else geo.moment_arm_2
            self._arm_grid.append((grid, np.asarray(fn(grid, self.arm), float)))
        # Gravity torques g(θ) of the full model (App. D.3) tabulated over the workspace for
        # the controllers' feedforward: bilinear interpolation, error < 1e-3 N m (tests).
        self._g_axes = tuple(np.linspace(lo, hi, GRAVITY_TABLE_POINTS) for lo, hi in self.ranges)
        self._g_table = self.dynamics.gravity_grid(*self._g_axes)
        self._arm_table = np.array([[grid, arm] for grid, arm in self._arm_grid])  # (2, 2, n)
        self._joint_tables = JointTables(np.array(self._qj, np.int64), np.array(self._dj, np.int64),
                                         np.ascontiguousarray(self._arm_table, float),
                                         *(np.ascontiguousarray(a, float) for a in self._g_axes),
                                         np.ascontiguousarray(self._g_table, float))
        self.pushes: dict[str, np.ndarray] = {}
        self._force6 = np.zeros(6)
        self.axes = tuple(Axis(j, "rad", lo, hi, act)
                          for j, (lo, hi), act in zip(JOINTS, self.ranges, self.actuators))
        theta_of_stroke = np.zeros((2, 2, 2))  # θ(stroke) tables for the quantised readings
        if self.sensors.position_quantum_m:
            theta_of_stroke = np.array([
                [grid, np.asarray(fn(grid, self.arm), float)]
                for fn, grid in ((geo.theta13_from_stroke, np.linspace(0.0, self.arm.cylinder1.stroke_m, STROKE_TABLE_POINTS)),
                                 (geo.theta35_from_stroke, np.linspace(0.0, self.arm.cylinder2.stroke_m, STROKE_TABLE_POINTS)))])
        self._readout = ArmReadout(self._sensing, self._joint_tables, np.array(self._qp, np.int64),
                                   theta_of_stroke)
        self._control_tables, self._control = self._design_tables()
        self._control_state_call = DirectCall(joint_control_state, records=(2,))
        self._y = np.zeros((2, Y_SIZE))  # the measurement rows (measure, the compiled ticks)
        self._ee_site = m.site("end_effector").id
        self._frame_ids = [m.site(name).id for name in FRAME_SITES]
        self.push_force_n = 0.0
        self.track_contact = False
        self._compiled = self._make_compiled_ticks()

    def _make_compiled_ticks(self) -> CompiledTicks:
        """The compiled ticks' records: the kernel (with the hand's contact sensor, a
        ``SliderHandKernel``), the readout, the control state and trace_row()'s columns gathered in
        compiled code."""
        state = (STATE_P_A, STATE_P_B, STATE_SPOOL, STATE_F, STATE_MDOT_A, STATE_MDOT_B)
        sources = []
        for i in range(2):
            sources += ([(SRC_QPOS, self._qj[i], 0), (SRC_QVEL, self._dj[i], 0)]
                        + [(SRC_STATE, i, k) for k in state] + [(SRC_QPOS, self._qp[i], 0)])
        # the push force (the runner's), then the hand's contact force and position: with the
        # hand's contact sensor the kernel gathers them (``SliderHandKernel``: a strike runs
        # compiled)
        kernel = self._advance.kernel
        if self.hand.contact_adr >= 0:
            kernel = self.hand.kernel(kernel, 0)
            self._advance.extend(kernel)  # the Python ticks step it too: one compiled kernel
            sources += [(SRC_CONST, 0, 0)] + [(SRC_AUX, k, 0) for k in range(4)]
        else:
            sources += [(SRC_CONST, 0, 0)] * 5
        sources += [(SRC_SITE, self._ee_site, k) for k in range(3)]
        d = self.data
        gather = RowSources(np.array(sources, np.int64), np.zeros(len(sources)), np.zeros((0, 3)),
                            d.ten_length, d.ten_velocity, np.array(self._frame_ids, np.int64), 18)
        ticks = PlantTicks(kernel, self._readout, self._control, gather, self._y)
        return CompiledTicks(self._advance, ticks, self.u_cmd, None)

    def _design_tables(self) -> tuple[JointTables, ArmReadout]:
        """The controllers' control-state tables and record (``control_state``): the plant's
        own (exact arms, the full model's gravity) unless ``design`` says otherwise (then the
        moment arms of eqs. 101-102 and/or the simplified model's g(θ))."""
        d = self.design
        if d.dynamics == "full" and d.moment_arms == "exact":
            return self._joint_tables, self._readout
        arm_table = self._arm_table
        if d.moment_arms == "simplified":
            fns = (geo.moment_arm_1_simplified, geo.moment_arm_2_simplified)
            arm_table = np.array([[grid, np.asarray(fn(grid, self.arm), float)]
                                  for (grid, _), fn in zip(self._arm_grid, fns)])
        g_table = self._g_table
        if d.dynamics == "simplified":
            g_table = np.array([[self.design_dynamics.gravity((a, b)) for b in self._g_axes[1]]
                                for a in self._g_axes[0]])
        tables = self._joint_tables._replace(arm_table=np.ascontiguousarray(arm_table, float),
                                             g_table=np.ascontiguousarray(g_table, float))
        return tables, self._readout._replace(tables=tables)

    def info(self, axis: int, dt_s: float, at: np.ndarray | None = None) -> PlantInfo:
        """A joint controller's design model at configuration ``at`` (rad; default the middle
        of the ranges): the joint's inertia and gravity stiffness of eq. 105 from the design
        dynamics (``design``: App. D.3 or D.4.1), K read as the tangent or the secant."""
        q = np.array([0.5 * (lo + hi) for lo, hi in self.ranges]) if at is None else np.asarray(at, float)
        lin = joint_linearisation(self.design_dynamics, q, axis + 1)
        k = lin.k_gravity_nm_per_rad
        if self.design.stiffness == "secant":  # K θ0 = -g(θ0): gravity as a spring through θ = 0
            k = -lin.gravity_torque_nm / float(q[axis])
        lo, hi = self.ranges[axis]
        arm = np.interp(q[axis], *self._control_tables.arm_table[axis])
        return PlantInfo(actuator=self.actuators[axis], moving_mass_kg=lin.inertia_kg_m2,
                         x_min_m=lo, x_max_m=hi, dt_s=dt_s, stiffness_n_per_m=k,
                         stroke_per_unit=abs(float(arm)))

    def cross_coupling(self, j: int, q: np.ndarray, q_dot: np.ndarray) -> tuple[float, float]:
        """Eq. 105's cross-joint terms on joint j: (Coriolis torque, inertia coupling M_jk).

        Evaluated at θ clamped to the joint ranges, like ``gravity_torque``: at an end stop
        the pistons pass the stroke by the stops' allowance, where the linkage model is not
        defined (the geometry raises)."""
        q = np.array([min(max(float(q[k]), lo), hi) for k, (lo, hi) in enumerate(self.ranges)])
        return (float(self.design_dynamics.coriolis(q, q_dot)[j]),
                float(self.design_dynamics.mass_matrix(q)[j, 1 - j]))

    @property
    def substeps_per_s(self) -> float:
        return 1.0 / self.model.opt.timestep

    def reset(self, theta: Sequence[float], rng: np.random.Generator,
              pressurised: bool = True) -> None:
        """Arm at rest at θ = (θ13, θ35), chambers holding it against gravity (or at
        atmosphere with ``pressurised=False``), hand parked, no pushes."""
        for j, (lo, hi) in enumerate(self.ranges):
            if not lo <= theta[j] <= hi:
                raise ValueError(f"{JOINTS[j]} starts at {math.degrees(theta[j]):.2f} deg, outside the "
                                 f"joint range [{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg")
        mujoco.mj_resetData(self.model, self.data)
        set_configuration(self.model, self.data, theta[0], theta[1], self.arm)
        hold = self.dynamics.holding_forces(np.asarray(theta, float))
        for i, c in enumerate(self.consts):
            stroke = float(self.data.qpos[self._qp[i]])
            if pressurised:
                self.states[i] = equilibrium_state(c, stroke, force_n=float(hold[i]))
            else:
                self.states[i] = equilibrium_state(c, stroke, p_b_pa=c.p_atm)
                self.states[i, STATE_P_A] = c.p_atm
                self.states[i, 1] = c.p_atm * (c.v_dead_a + c.area_a * stroke) / (c.r_gas * c.t_supply)
            self.u_cmd[i] = c.u_off
        self.park_hand()
        self.pushes = {}
        self._pushed = False
        self.push_force_n = 0.0
        self.track_contact = False
        self.rng = rng
        reset_sensing(self._sensing, rng, self.states[:, STATE_P_A:STATE_P_B + 1], self.data.time)
        self._compiled = self._compiled._replace(rng=None if self._ideal_sensors else rng)
        mujoco.mj_forward(self.model, self.data)
        # the assembly mode to keep: orientations about the arm plane's normal (base z)
        self._advance.reference_branches(self.data.xmat[self._base].reshape(3, 3)[:, 2])

    # -- disturbances --------------------------------------------------------------------
    def check_link(self, link: str) -> None:
        """A link that pushes and strikes can act on."""
        if link not in PUSH_SITES:
            raise ValueError(f"perturbation link {link!r}: must be one of {sorted(PUSH_SITES)}")

    def link_ends(self, link: str) -> tuple[int, int]:
        """(proximal, distal) site ids of ``link``: link3 A -> B, link5 B -> C."""
        self.check_link(link)
        return tuple(int(self.model.site(name).id) for name in LINK_ENDS[link])

    # -- stepping and sensing --------------------------------------------------------------
    def advance(self, n_substeps: int, u_volts: np.ndarray) -> None:
        """Hold the two valve voltages for n physics substeps."""
        self.apply_pushes()
        self.u_cmd[:] = u_volts
        self._advance(n_substeps, self.u_cmd)

    def sync_chambers(self) -> None:
        """Bring the chambers to the piston positions MuJoCo is at now (``advance`` ends so)."""
        sync_chambers(self.data.qpos, self.states, self._const_table, self._qadr)

    def pneumatics_substep(self, u_volts: np.ndarray) -> None:
        """The pneumatics of one substep before an ``mj_step`` made elsewhere (the environment's
        ``before_substep``): what ``advance`` does in each of its substeps."""
        pneumatics_substep(self.data.qpos, self.data.qvel, self.data.ctrl, self.model.dof_damping,
                           self.states, self._const_table, u_volts, self._qadr, self._dadr,
                           self._cadr, self.model.opt.timestep)

    def compiled_ticks(self) -> CompiledTicks | None:
        """The compiled loop's view of the arm (pneuarm.sim.compiled). With the hand's contact
        sensor (the plant's own model) its kernel gathers the hand's contact force and position,
        so a strike runs compiled (the hand's drive commands: ``Impact.schedule``); on a model
        without it (None) the ticks with the hand out of its park are Python's. (Pushes run
        compiled: the loop hands over its Push program.)"""
        if not self.hand.parked and self.hand.contact_adr < 0:  # no sensor: the hand's ticks are Python's
            return None
        c = self._compiled.ticks.gather.constants  # contact force (no hand traced), hand
        c[19], c[20:23] = 0.0, self.hand.position_m  # position; the push force (18) is the runner's
        self._advance.kernel.clock[0] = self.data.time
        return self._compiled

    def control_state(self) -> ControlState:
        """Angles, rates (the differentiated measurement with that option), tabulated moment
        arms and gravity torques, once per controller tick (compiled: the same tables as
        ``moment_arms`` and ``gravity_torque``)."""
        out = np.empty((4, 2))
        self._control_state_call(self.data.qpos, self.data.qvel, self._control_tables, out)
        if differentiated(self._sensing):
            out[1] = self._sensing.v
        return ControlState(out[0], out[1], out[2], out[3])

    def trace_row(self) -> tuple[float, ...]:
        """The values of ``state_columns`` now."""
        q, qd, st = self.data.qpos, self.data.qvel, self.states
        qj0, qj1 = self._qj
        qp0, qp1 = self._qp
        dj0, dj1 = self._dj
        s0, s1 = st[0], st[1]
        ee = self.data.site_xpos[self._ee_site]
        hand = (self.hand.position_m if self.hand.parked and self.hand.contact_adr < 0
                else HAND_PARK + self.data.qpos[self.hand.qadr])
        return (q[qj0], qd[dj0], s0[STATE_P_A], s0[STATE_P_B], s0[STATE_SPOOL], s0[STATE_F],
                s0[STATE_MDOT_A], s0[STATE_MDOT_B], q[qp0],
                q[qj1], qd[dj1], s1[STATE_P_A], s1[STATE_P_B], s1[STATE_SPOOL], s1[STATE_F],
                s1[STATE_MDOT_A], s1[STATE_MDOT_B], q[qp1],
                self.push_force_n, self.contact_force_n() if self.track_contact else 0.0,
                hand[0], hand[1], hand[2], ee[0], ee[1], ee[2])

    def site_positions(self) -> np.ndarray:
        """World positions of ``FRAME_SITES`` now, (k, 3)."""
        return self.data.site_xpos[self._frame_ids]

    @property
    def theta(self) -> np.ndarray:
        return self.data.qpos.take(self._at[0])  # (a copy)

    def theta_now(self) -> tuple[float, float]:
        """The two joint angles now, rad, as floats."""
        q = self.data.qpos
        return float(q[self._qj[0]]), float(q[self._qj[1]])

    @property
    def theta_dot(self) -> np.ndarray:
        return self.data.qvel.take(self._at[1])

    @property
    def strokes(self) -> np.ndarray:
        return self.data.qpos.take(self._at[2])

    def moment_arms(self, theta: np.ndarray | None = None) -> np.ndarray:
        """Exact moment arms ds/dθ (m/rad) at θ (default: the measured angles).

        Interpolated in a table of the exact maps (``MOMENT_ARM_TABLE_POINTS`` per joint,
        error < 1e-8 m/rad, tests/test_arm_control.py); clipped to the joint ranges, so a piston
        a few micrometres past its end cap sees the end-of-range arm.
        """
        th = self.theta if theta is None else np.asarray(theta, float)
        return np.array([np.interp(th[j], *self._arm_grid[j]) for j in range(2)])

    def gravity_torque(self, theta: np.ndarray) -> np.ndarray:
        """g(θ), N m: the joint torques that hold the arm against gravity (tabulated)."""
        out = []
        idx = []
        for k in range(2):
            ax = self._g_axes[k]
            x = min(max(float(theta[k]), ax[0]), ax[-1])
            i = min(int((x - ax[0]) / (ax[1] - ax[0])), len(ax) - 2)
            idx.append((i, (x - ax[i]) / (ax[i + 1] - ax[i])))
        (i, u), (j, v) = idx
        g = self._g_table
        out = ((1 - u) * (1 - v) * g[i, j] + u * (1 - v) * g[i + 1, j]
               + (1 - u) * v * g[i, j + 1] + u * v * g[i + 1, j + 1])
        return out

    def measure(self) -> list[Measurement]:
        """Per joint: angle (as ``x_m``, rad) and that cylinder's two chamber pressures
        (``pneuarm.plants.arm.readout.arm_measure``).

        With ``position_quantum_m`` the stroke (the potentiometer's reading) is noised and
        quantised and the angle is its exact image; otherwise position noise is the stroke
        noise through the moment arm.
        """
        t = self.data.time
        arm_measure(self._readout, self._advance.kernel, t, self.rng, self._y)
        return measurements(t, self._y)

