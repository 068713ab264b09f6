"""The 1-DoF testbed plant: MuJoCo cart + pneumatic cylinder + shaker on a stinger (§3.3).

One axis, ``x`` (the cart, m); a ``pneuarm.plants.base.Plant``. The shaker program of a run is
the ``pneuarm.sim.events.Shaker`` event, which drives the shaker API below; a
``pneuarm.sim.events.Push`` on the link ``cart`` is a force on the cart body at its site
``push_cart`` (``qfrc_applied``, as the arm's pushes).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from pneuarm import arguments as arg
from pneuarm.entity_table import EntityTable
from pneuarm.gl import quiet_backend_probe
from pneuarm.params import SensorParams, TestbedParams, end_stop_solimp, end_stop_solref
from pneuarm.plants.base import Axis, ControlState, SitePushes
from pneuarm.plants.kernel import (
    SRC_CONST,
    SRC_QPOS,
    SRC_QVEL,
    SRC_SPRING,
    SRC_STATE,
    CompiledTicks,
    PlantTicks,
    RowSources,
    Stepper,
)
from pneuarm.plants.sensing import (
    differentiated,
    is_ideal,
    make_sensing,
    measurements,
    reset_sensing,
)
from pneuarm.plants.testbed.readout import CartReadout, cart_measure, stinger_force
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

with quiet_backend_probe():  # dm_control probes GLFW at import (no MUJOCO_GL is set for it)
    from dm_control import mjcf

MODELS_DIR = Path(__file__).resolve().parent  # the MJCF lives beside its code
TESTBED_XML = MODELS_DIR / "testbed_1dof.xml"
# Usable position range, App. B.2: 0...0.044 m of the stroke, centred in our 2" cylinder.
RANGE_MARGIN_M = 0.0034
PUSH_SITES = {"cart": "push_cart"}  # link -> the MJCF site where a push acts

RECORDING = EntityTable(
    app_id="pneuarm-testbed", view="world", view_name="testbed (from the MJCF's geoms)",
    series={  # entity -> (trace columns, series names, scale to display units, view title)
        "pistons/position_mm": (("x", "x_ref"), ("x", "reference"), 1e3, "cart (piston) position (mm)"),
        "pressures/chambers_bar": (("x_p_a", "x_p_b"), ("cap (a)", "rod (b)"), 1e-5, "chamber pressures (bar abs.)"),
        "valves/voltage_v": (("x_u", "x_spool"), ("command", "spool"), 1.0, "valve voltage and spool (V)"),
        "forces/piston_n": (("x_f", "x_f_ref"), ("pressure force", "force reference"), 1.0, "piston force (N)"),
        "forces/interaction_n": (("f_interaction", "push_n"), ("stinger", "push"), 1.0, "stinger force and push on the cart (N)"),
        "flows/mass_flow_g_per_s": (("x_mdot_a", "x_mdot_b"), ("into a", "into b"), 1e3, "mass flows into the chambers (g/s)"),
    })


def build_testbed_mjcf(p: TestbedParams) -> mjcf.RootElement:
    """The testbed MJCF with every number taken from the parameter set ``p``."""
    root = mjcf.from_path(str(TESTBED_XML))
    cyl = p.actuator.cylinder
    root.option.timestep = p.timestep_s
    cart = root.find("body", "cart")
    cart.inertial.mass = p.moving_mass_kg
    joint = root.find("joint", "cart_x")
    joint.range = [0.0, cyl.stroke_m]
    # End stops at the cart's joint, where its mass is (params.END_STOP_IMPEDANCE)
    joint.solreflimit = end_stop_solref(p.timestep_s)
    joint.solimplimit = end_stop_solimp()
    root.find("body", "shaker").inertial.mass = p.shaker_mass_kg
    stinger = root.find("tendon", "stinger")
    stinger.stiffness = p.stinger_stiffness_n_per_m
    stinger.damping = p.stinger_damping_ns_per_m
    servo = root.find("actuator", "shaker_servo")
    servo.gainprm = [p.shaker_kp_n_per_m]
    servo.biasprm = [0.0, -p.shaker_kp_n_per_m, -p.shaker_kd_ns_per_m]
    servo.forcerange = [-p.shaker_force_max_n, p.shaker_force_max_n]
    root.find("actuator", "shaker_force").ctrlrange = [-p.shaker_force_max_n, p.shaker_force_max_n]
    root.keyframe.key[0].qpos = [0.5 * cyl.stroke_m, 0.5 * cyl.stroke_m]
    return root


class Testbed(SitePushes):
    """The simulated testbed: step it with valve voltages, read its sensors."""

    __test__ = False  # not a pytest class
    name = "testbed"
    piston_joint = "cart_x"
    piston_motors = ("piston_force",)  # per axis: the motor the pressure force drives
    input = "voltage"
    state_columns = tuple(c for c in axis_columns("x") if c not in
                          ("x_ref", "x_u", "x_f_ref", "x_cmd", "x_k_max")) + ("f_interaction", "shaker_x", "push_n")
    frame_sites: tuple[str, ...] = ()
    recording = RECORDING

    def __init__(self, params: TestbedParams | None = None,
                 sensors: SensorParams | None = None) -> None:
        arg.instance("params", params, TestbedParams, optional=True)
        arg.instance("sensors", sensors, SensorParams, optional=True)
        self.params = params or TestbedParams()
        self.sensors = sensors or SensorParams()
        self.mjcf_root = build_testbed_mjcf(self.params)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf_root.to_xml_string(),
                                                    self.mjcf_root.get_assets())
        self.data = mujoco.MjData(self.model)
        self.const = actuator_const(self.params.actuator)
        transport_delay_substeps(self.const, self.params.timestep_s, "plant.actuator.cylinder.tube_length_m")
        self.states = np.zeros((1, STATE_SIZE))
        self._advance = Stepper(self.model, self.data, (self.const,), [self.piston_joint],
                                list(self.piston_motors), self.states)
        m = self.model
        self._q_cart = m.jnt_qposadr[m.joint("cart_x").id]
        self._q_shaker = m.jnt_qposadr[m.joint("shaker_x").id]
        self._v_cart = m.jnt_dofadr[m.joint("cart_x").id]
        self._servo = m.actuator("shaker_servo").id
        self._shaker_motor = m.actuator("shaker_force").id
        self._tendon = m.tendon("stinger").id
        self._push_site = {k: m.site(s).id for k, s in PUSH_SITES.items()}
        self._push_body = {k: m.site_bodyid[i] for k, i in self._push_site.items()}
        self.pushes: dict[str, np.ndarray] = {}
        self._pushed = False
        self.push_force_n = 0.0
        self._servo_gain = (m.actuator_gainprm[self._servo, 0], m.actuator_biasprm[self._servo, :3].copy())
        self._stinger = (m.tendon_stiffness[self._tendon], m.tendon_damping[self._tendon])
        self.u_cmd = np.zeros(1)
        cyl = self.params.actuator.cylinder
        self.x_min_m, self.x_max_m = RANGE_MARGIN_M, cyl.stroke_m - RANGE_MARGIN_M
        self.axes = (Axis("x", "m", self.x_min_m, self.x_max_m, self.params.actuator),)
        self.consts = (self.const,)
        self._unit = np.ones(1)
        self.timing = self.params.timing  # read by the closed loop (output delay, jitter)
        self._sensing = make_sensing(self.sensors, 1)  # realism: noise, A/D, transducers, velocity
        self._ideal_sensors = is_ideal(self._sensing)
        # trace_row()'s columns gathered in compiled code (compiled_ticks)
        state = (STATE_P_A, STATE_P_B, STATE_SPOOL, STATE_F, STATE_MDOT_A, STATE_MDOT_B)
        sources = ([(SRC_QPOS, self._q_cart, 0), (SRC_QVEL, self._v_cart, 0)]
                   + [(SRC_STATE, 0, k) for k in state]
                   + [(SRC_QPOS, self._q_cart, 0), (SRC_CONST, self._tendon, 0),
                      (SRC_QPOS, self._q_shaker, 0), (SRC_CONST, 0, 0)])  # the push force last
        self._springs = np.zeros((1, 3))  # the stinger (SRC_SPRING row 0)
        d = self.data
        gather = RowSources(np.array(sources, np.int64), np.zeros(len(sources)), self._springs,
                            d.ten_length, d.ten_velocity, np.zeros(0, np.int64), len(sources) - 1)
        # the cart is the piston; the force sensor reads the stinger
        self._stinger_on = np.zeros(1, bool)
        self._readout = CartReadout(self._sensing, int(self._q_cart), int(self._v_cart),
                                    int(self._tendon), m.tendon_stiffness, m.tendon_lengthspring,
                                    m.tendon_damping, self._stinger_on, d.ten_length,
                                    d.ten_velocity)
        self._y = np.zeros((1, Y_SIZE))  # the measurement rows (measure, the compiled ticks)
        ticks = PlantTicks(self._advance.kernel, self._readout, self._readout, gather, self._y)
        self._compiled = CompiledTicks(self._advance, ticks, self.u_cmd, None)

    def info(self, axis: int, dt_s: float, at: np.ndarray | None = None) -> PlantInfo:
        """The controller's view of the cart (one axis; the same everywhere in the stroke)."""
        return PlantInfo(actuator=self.params.actuator, moving_mass_kg=self.params.moving_mass_kg,
                         x_min_m=self.x_min_m, x_max_m=self.x_max_m, dt_s=dt_s)

    @property
    def substeps_per_s(self) -> float:
        return 1.0 / self.model.opt.timestep

    def reset(self, x0: Sequence[float], rng: np.random.Generator, p_b_pa: float | None = None) -> None:
        """Cart at rest at x0 = (x0_m,) with balanced chambers (centred spool), stinger disengaged."""
        (x0_m,) = (float(v) for v in x0)
        if not 0.0 <= x0_m <= self.params.actuator.cylinder.stroke_m:
            raise ValueError(f"x0_m = {x0_m}: must lie in [0, {self.params.actuator.cylinder.stroke_m}] m")
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._q_cart] = x0_m
        self.data.qpos[self._q_shaker] = x0_m
        self.data.ctrl[self._servo] = x0_m
        self.states[0] = equilibrium_state(self.const, x0_m, p_b_pa)
        self.u_cmd[0] = self.const.u_off
        self.rng = rng
        self.track_contact = False
        self.pushes, self._pushed, self.push_force_n = {}, False, 0.0
        self.set_stinger(False)
        self.set_shaker_servo(True)
        reset_sensing(self._sensing, rng, self.states[:, STATE_P_A:STATE_P_B + 1], self.data.time)
        self._compiled = self._compiled._replace(rng=None if self._ideal_sensors else rng)
        mujoco.mj_forward(self.model, self.data)

    # -- shaker and stinger -------------------------------------------------------------
    def set_stinger(self, engaged: bool) -> None:
        """Engage (force-free at the current configuration) or release the stinger."""
        m, d, t = self.model, self.data, self._tendon
        if engaged:
            length = d.qpos[self._q_shaker] - d.qpos[self._q_cart]
            m.tendon_lengthspring[t] = [length, length]
            m.tendon_stiffness[t], m.tendon_damping[t] = self._stinger
        else:
            m.tendon_stiffness[t] = 0.0
            m.tendon_damping[t] = 0.0
        self.stinger_engaged = engaged
        self._stinger_on[0] = engaged

    def set_shaker_servo(self, on: bool) -> None:
        """Switch the shaker's PD position servo on (method 1) or off (force source)."""
        m, a = self.model, self._servo
        kp, bias = self._servo_gain
        m.actuator_gainprm[a, 0] = kp if on else 0.0
        m.actuator_biasprm[a, :3] = bias if on else 0.0

    def shaker_controls(self) -> tuple[int, int, int]:
        """(servo ctrl index, force-source ctrl index, the cart's qpos address): what the
        compiled ticks write for the shaker (pneuarm.sim.events.CtrlProgram)."""
        return int(self._servo), int(self._shaker_motor), int(self._q_cart)

    def shaker_command(self, position_m: float | None = None, force_n: float = 0.0) -> None:
        if position_m is not None:
            self.data.ctrl[self._servo] = position_m
        self.data.ctrl[self._shaker_motor] = force_n

    # -- stepping and sensing -------------------------------------------------------------
    def advance(self, n_substeps: int, u_volts: np.ndarray) -> None:
        """Hold the valve voltage (one per axis: ``[u]``) for n physics substeps (with the
        pushes acting)."""
        self.apply_pushes()
        self.u_cmd[:] = u_volts
        self._advance(n_substeps, self.u_cmd)

    def compiled_ticks(self) -> CompiledTicks | None:
        """The compiled loop's view of the testbed (pneuarm.sim.compiled). The stinger's force
        is gathered as a spring (stiffness, rest length, damping now)."""
        m, t = self.model, self._tendon  # the stinger's force (0 disengaged) as in the trace
        self._compiled.ticks.gather.sources[9, 0] = SRC_SPRING if self.stinger_engaged else SRC_CONST
        self._springs[0] = m.tendon_stiffness[t], m.tendon_lengthspring[t, 0], m.tendon_damping[t]
        self._advance.kernel.clock[0] = self.data.time
        return self._compiled

    def control_state(self) -> ControlState:
        """Cart position and velocity (the differentiated measurement with that option);
        unit moment arm, no gravity along the rail."""
        v = self._sensing.v.copy() if differentiated(self._sensing) else np.array([self.v_m_per_s])
        return ControlState(np.array([self.x_m]), v, self._unit, self._unit * 0.0)

    def trace_row(self) -> tuple[float, ...]:
        """The values of ``state_columns`` now."""
        s, x = self.states[0], self.data.qpos[self._q_cart]
        return (x, self.data.qvel[self._v_cart], s[STATE_P_A], s[STATE_P_B], s[STATE_SPOOL], s[STATE_F],
                s[STATE_MDOT_A], s[STATE_MDOT_B], x, self.interaction_force_n(), self.shaker_x_m,
                self.push_force_n)

    def site_positions(self) -> np.ndarray:
        return np.zeros((0, 3))

    # -- pushes on the cart ---------------------------------------------------------------
    def check_link(self, link: str) -> None:
        """A link a push can act at: the cart (the testbed has no hand to strike with)."""
        if link not in PUSH_SITES:
            raise ValueError(f"push link {link!r}: the testbed's only link is 'cart'")

    @property
    def time_s(self) -> float:
        return self.data.time

    @property
    def x_m(self) -> float:
        return self.data.qpos[self._q_cart]

    @property
    def v_m_per_s(self) -> float:
        return self.data.qvel[self._v_cart]

    @property
    def shaker_x_m(self) -> float:
        return self.data.qpos[self._q_shaker]

    def interaction_force_n(self) -> float:
        """Force of the stinger on the cart along +x (the force sensor of §3.3)."""
        return stinger_force(self._readout)

    def measure(self) -> list[Measurement]:
        """Sensor readings (one axis) with the configured noise and quantisation
        (``pneuarm.plants.testbed.readout.cart_measure``)."""
        t = self.data.time
        cart_measure(self._readout, self._advance.kernel, t, self.rng, self._y)
        return measurements(t, self._y)
