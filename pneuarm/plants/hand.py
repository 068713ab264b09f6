"""The hand that strikes a robot (§6.4.2, Fig. 58): a compliant human hand, not a kinematic one.

The hand is a sphere with the mass of a human hand on three world-axis slides, pulled along the
strike's path by a spring-damper with velocity feedforward (the person's arm, one ``general``
actuator per axis: F = K_d (x_path - x) + B_d (v_path - v)), weightless (``gravcomp``). Its
contact with a link has the hand's own stiffness (ISO/TS 15066 body model). So a strike carries
the hand's momentum (0.48 N s at 0.8 m/s), and a link that cannot give way (on its end stop) is
pressed by the drive spring (at most K_d times how far the path runs past the link), not
crushed by a body of infinite mass: a kinematic mocap hand running 3 cm past a link pinned in
its stop reported 9.6 kN (issue 26), with the penetration, not the strike, setting the number.

MuJoCo's contact is mass-normalised: ``solref`` (-K_c / m_h, -B_c / m_h) makes the contact
force m_eff (K_c/m_h d + B_c/m_h d'), which is the hand's spring K_c d + B_c d' when the link's
side is much heavier than the hand (a link on its stop), and softer with a light link (the
frequency sqrt(K_c/m_h) and damping ratio stay the hand's). The hand's ``priority`` makes its
contact parameters the pair's.

The arm carries it always (``with_hand``, its MJCF); a user's robot gets it when its run has
strikes (``add_hand``: attached to its ``MjSpec``, its links' geoms made to collide with it). On
both, ``Hand`` is what the plant does with it (park, drive, contact force), and the compiled
ticks gather its contact force and position in the kernel (``SliderHandKernel``,
``TransmissionHandKernel``), so a strike runs compiled. Between strikes the compiled ticks of a
user's robot step its model alone (``RobotAlone``): the parked hand's three DOFs cost MuJoCo
more than a one-DOF robot's own.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
from numba import njit, types
from numba.extending import register_jitable

from pneuarm.plants.kernel import (
    SliderKernel,
    TransmissionKernel,
    advance_kernel,
    slider_substeps,
    transmission_substeps,
)

HAND_RADIUS_M = 0.02  # assumed: a fist-sized striker
HAND_MASS_KG = 0.6  # ISO/TS 15066:2016, Table A.3: effective mass of the hands and fingers
HAND_STIFFNESS_N_PER_M = 75e3  # ISO/TS 15066:2016, Table A.2: hands and fingers, 75 N/mm
HAND_DAMPING_RATIO = 0.5  # assumed: soft tissue is lossy (restitution exp(-pi z/sqrt(1-z^2)) = 0.16)
HAND_DAMPING_NS_PER_M = 2.0 * HAND_DAMPING_RATIO * math.sqrt(HAND_STIFFNESS_N_PER_M * HAND_MASS_KG)
HAND_DRIVE_N_PER_M = 1000.0  # assumed: endpoint stiffness of a human arm, a few hundred to about
# 1000 N/m (Mussa-Ivaldi, Hogan & Bizzi 1985); 30 N against a link blocked 3 cm before the path's end
HAND_DRIVE_NS_PER_M = 2.0 * math.sqrt(HAND_DRIVE_N_PER_M * HAND_MASS_KG)  # critically damped
HAND_CONTACT_IMPEDANCE = 0.99  # solimp d: hard enough that a pressed hand sinks < 0.1 mm
HAND_PARK = np.array([0.6, 0.0, 0.05])  # out of reach of the arm
HAND_JOINTS = ("hand_x", "hand_y", "hand_z")
HAND_GEOM = "hand"
HAND_CONTACT_SENSOR = "hand_contact"  # MuJoCo's contact sensor on the hand: (found, force) per slot
HAND_CONTACT_SLOTS = 8  # assumed: a fist meets at most a few link geoms at once (2 in the strikes)
HAND_CONTACT_BIT = 2  # the hand's contype; the struck geoms' conaffinity has it
ROBOT_HAND_PREFIX = "pneuarm_"  # a user's robot's hand's names (clear of the model's own)
PARK_DISTANCE = 3.0  # a robot's parked hand: this many model extents above its centre


def _f(x: float) -> str:
    return f"{x:.10g}"


def _parts(contact_sensor: bool, park: np.ndarray) -> tuple[str, str, str]:
    """The hand's MJCF: its body (parked at ``park``), its drive's actuators and, with
    ``contact_sensor``, its contact sensor (``HAND_CONTACT_SENSOR``)."""
    k, b, m = HAND_STIFFNESS_N_PER_M, HAND_DAMPING_NS_PER_M, HAND_MASS_KG
    inertia = 0.4 * m * HAND_RADIUS_M**2  # a solid sphere
    d = HAND_CONTACT_IMPEDANCE
    axes = ("1 0 0", "0 1 0", "0 0 1")
    joints = "".join(f'\n      <joint name="{j}" type="slide" axis="{a}" limited="false"/>'
                     for j, a in zip(HAND_JOINTS, axes))
    body = f"""
    <body name="hand" pos="{' '.join(_f(v) for v in park)}" gravcomp="1">{joints}
      <inertial pos="0 0 0" mass="{_f(m)}" diaginertia="{_f(inertia)} {_f(inertia)} {_f(inertia)}"/>
      <geom name="{HAND_GEOM}" type="sphere" size="{_f(HAND_RADIUS_M)}" contype="{HAND_CONTACT_BIT}" conaffinity="0"
            priority="1" solref="{_f(-k / m)} {_f(-b / m)}" solimp="{_f(d)} {_f(d)} 0.001"
            rgba="0.9 0.6 0.4 1"/>
    </body>"""
    drive = "".join(
        f'\n    <general name="{j}_drive" joint="{j}" ctrllimited="false" gainprm="{_f(HAND_DRIVE_N_PER_M)}" '
        f'biastype="affine" biasprm="0 {_f(-HAND_DRIVE_N_PER_M)} {_f(-HAND_DRIVE_NS_PER_M)}"/>'
        for j in HAND_JOINTS)
    sensor = (f'\n    <contact name="{HAND_CONTACT_SENSOR}" geom1="{HAND_GEOM}" '
              f'num="{HAND_CONTACT_SLOTS}" data="found force"/>') if contact_sensor else ""
    return body, drive, sensor


def with_hand(xml: str, contact_sensor: bool = False) -> str:
    """The arm's MJCF (``build_arm_mjcf``) with the hand body and its drive added, and with
    ``contact_sensor`` the hand's contact sensor (``HAND_CONTACT_SENSOR``: the contact forces
    the trace shows, readable in compiled code)."""
    body, drive, sensor = _parts(contact_sensor, HAND_PARK)
    if xml.count("</worldbody>") != 1 or xml.count("</actuator>") != 1:
        raise ValueError("the arm's MJCF must have one <worldbody> and one <actuator> section")
    xml = xml.replace("\n  </worldbody>", body + "\n  </worldbody>", 1)
    if contact_sensor:
        if xml.count("</sensor>") != 1:
            raise ValueError("the arm's MJCF must have one <sensor> section")
        xml = xml.replace("\n  </sensor>", sensor + "\n  </sensor>", 1)
    return xml.replace("\n  </actuator>", drive + "\n  </actuator>", 1)


def add_hand(spec: mujoco.MjSpec, park: np.ndarray, struck_bodies: list[str]) -> mujoco.MjSpec:
    """A user's robot's ``spec`` (changed in place, and returned) with the hand, its drive and
    contact sensor attached (names prefixed ``ROBOT_HAND_PREFIX``), parked at ``park``, and the
    geoms of ``struck_bodies`` colliding with it (their ``conaffinity`` given
    ``HAND_CONTACT_BIT``; nothing else meets the hand)."""
    body, drive, sensor = _parts(True, park)
    hand = mujoco.MjSpec.from_string(f"<mujoco><worldbody>{body}</worldbody><actuator>{drive}"
                                     f"</actuator><sensor>{sensor}</sensor></mujoco>")
    spec.attach(hand, prefix=ROBOT_HAND_PREFIX, frame=spec.worldbody.add_frame())
    for name in struck_bodies:
        for geom in spec.body(name).geoms:
            geom.conaffinity |= HAND_CONTACT_BIT
    return spec


def park_above(model: mujoco.MjModel) -> np.ndarray:
    """Where a robot's hand waits: ``PARK_DISTANCE`` extents above the model's centre."""
    return model.stat.center + np.array([0.0, 0.0, PARK_DISTANCE * model.stat.extent])


def drive_command(pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray,
                  park: np.ndarray = HAND_PARK) -> np.ndarray:
    """The drive's ``ctrl`` for a path point and velocity (world frame): the slide coordinates
    are offsets from the park ``park``; the velocity enters as feedforward, B_d/K_d v."""
    return (np.asarray(pos_world_m, float) - park
            + HAND_DRIVE_NS_PER_M / HAND_DRIVE_N_PER_M * np.asarray(vel_world_m_per_s, float))


def strike_force_bound_n(speed_m_per_s: float, overtravel_m: float) -> float:
    """An upper bound of the contact force of a strike: the hand's spring-damper meeting an
    immovable link at the strike speed (peak of m x'' + B_c x' + K_c x = 0 from x'(0) = v, below
    v (B_c + sqrt(K_c m_h)) for damping ratios under 1), plus the drive's spring over the path's
    overtravel and the hand's radius (how far the path can run past the link's surface) and its
    damper at the strike speed."""
    impact = speed_m_per_s * (HAND_DAMPING_NS_PER_M + math.sqrt(HAND_STIFFNESS_N_PER_M * HAND_MASS_KG))
    drive = (HAND_DRIVE_N_PER_M * (overtravel_m + 2 * HAND_RADIUS_M)
             + HAND_DRIVE_NS_PER_M * speed_m_per_s)
    return impact + drive


@register_jitable
def contact_force_n(sensordata: np.ndarray, adr: int) -> float:
    """The summed magnitudes of the hand's contact forces, from its contact sensor at
    ``adr`` (slots of (found, f_normal, f_tangent1, f_tangent2): MuJoCo's ``mj_contactForce``
    of each contact with the hand; the Python and the compiled ticks add them alike)."""
    total = 0.0
    found = min(int(sensordata[adr]), HAND_CONTACT_SLOTS)
    for s in range(found):
        f0, f1, f2 = sensordata[adr + 4 * s + 1], sensordata[adr + 4 * s + 2], sensordata[adr + 4 * s + 3]
        total += math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    return total


_HAND_FIELDS = [("sensordata", np.ndarray), ("contact_adr", int), ("hand_qadr", np.ndarray),
                ("park", np.ndarray), ("hand_at", int)]
SliderHandKernel = NamedTuple("SliderHandKernel", [*SliderKernel.__annotations__.items(), *_HAND_FIELDS])
SliderHandKernel.__doc__ = """The arm's kernel record in the compiled ticks: a ``SliderKernel``
whose ``aux`` holds, after each tick's substeps, the hand's contact force
(``contact_force_n``) and its position ``park + qpos[hand_qadr]`` (from ``aux[hand_at]``: what
the trace row shows, gathered as ``SRC_AUX``), so that the ticks of a strike run compiled."""
TransmissionHandKernel = NamedTuple("TransmissionHandKernel",
                                    [*TransmissionKernel.__annotations__.items(), *_HAND_FIELDS])
TransmissionHandKernel.__doc__ = """A user's robot's kernel record with the hand: a
``TransmissionKernel`` whose ``aux`` holds the strokes, then (from ``hand_at``) the hand's
contact force and position, as ``SliderHandKernel``'s."""


@njit(cache=True, inline="always")
def _hand_values(k) -> None:
    """The hand's contact force and position into ``k.aux[hand_at:hand_at + 4]``."""
    k.aux[k.hand_at] = contact_force_n(k.sensordata, k.contact_adr)
    for c in range(3):
        k.aux[k.hand_at + 1 + c] = k.park[c] + k.qpos[k.hand_qadr[c]]


@advance_kernel.register(SliderHandKernel)
@njit(cache=True)
def advance_with_hand(k, n, u_cmd):
    """``advance`` (pneumatics + ``mj_step``), then the hand's trace values."""
    code = slider_substeps(k, n, u_cmd)
    _hand_values(k)
    return code


@advance_kernel.register(TransmissionHandKernel)
@njit(cache=True)
def advance_transmission_with_hand(k, n, u_cmd):
    """``advance_transmission``, then the hand's trace values."""
    code = transmission_substeps(k, n, u_cmd)
    _hand_values(k)
    return code


# the mjData arrays a robot's model alone shares with its model with the hand (``RobotAlone``
# copies their robot part): the state and inputs, then what the position, velocity and
# acceleration stages derive from them (what the kernel, the plant's readers, its renderers and
# recordings read). Not the constraint solver's arena (contacts, efc_*: rebuilt every substep)
ALONE_FIELDS = (
    "qpos", "qvel", "act", "qacc_warmstart", "ctrl", "qfrc_applied", "xfrc_applied", "mocap_pos",
    "mocap_quat", "eq_active", "userdata", "plugin_state",
    "xpos", "xquat", "xmat", "xipos", "ximat", "xiquat", "xanchor", "xaxis", "geom_xpos",
    "geom_xmat", "geom_xquat", "site_xpos", "site_xmat", "site_xquat", "cam_xpos", "cam_xmat",
    "light_xpos", "light_xdir", "subtree_com", "cdof", "cinert", "crb", "ten_wrapadr",
    "ten_wrapnum", "ten_J", "ten_length", "wrap_obj", "wrap_xpos", "actuator_length",
    "moment_rownnz", "moment_rowadr", "moment_colind", "actuator_moment", "M", "qLD", "qLDiagInv",
    "ten_velocity", "actuator_velocity", "cvel", "cdof_dot", "qfrc_bias", "qfrc_spring",
    "qfrc_damper", "qfrc_gravcomp", "qfrc_fluid", "qfrc_passive", "subtree_linvel",
    "subtree_angmom",
    "act_dot", "actuator_force", "qfrc_actuator", "qfrc_smooth", "qacc_smooth", "qfrc_constraint",
    "qacc", "cacc", "cfrc_int", "cfrc_ext", "sensordata",
)
# the world's row of these is the whole model's (the parked hand's mass in it): not copied (nor
# mjData.energy, the whole model's sums): they stay at the last step of the model with the hand
WHOLE_MODEL_ROW = ("subtree_com", "subtree_linvel", "subtree_angmom")
_memmove = types.ExternalFunction("memmove", types.intp(types.intp, types.intp, types.uintp))


@njit(cache=True)
def copy_blocks(plan: np.ndarray) -> None:
    """Copy each row's (destination address, source address, bytes) of ``plan``."""
    for r in range(plan.shape[0]):
        _memmove(plan[r, 0], plan[r, 1], plan[r, 2])


class RobotAlone:
    """A user's robot's model without the hand, stepped by the compiled ticks while the hand is
    parked: out of reach, at rest at its slides' origin with its drive at 0 (exactly: no force
    on it, none from it), three DOFs the robot's physics does not see but MuJoCo pays for
    (pendulum-hold: 2.9 us a substep alone, 3.4 with the parked hand; ``pneuarm bench robots``).

    The hand is a kinematic tree of its own added after the robot's elements (``add_hand``), so
    every robot quantity of the two models comes out of the same operations: the robot's
    trajectory alone is the one with the parked hand bit for bit (tests/test_robot_strikes.py).
    ``enter`` copies the robot's part of the data with the hand (``ALONE_FIELDS``: the leading
    block of each array; the time) into ``data`` before a run of compiled ticks, ``leave``
    copies it back after: what the plant's Python ticks, renderers, the viewer and recordings
    read is what stepping the model with the hand leaves there (the hand's part as the park
    left it). Raises ValueError naming an array whose robot part is not its leading block.
    """

    def __init__(self, robot_model: mujoco.MjModel, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        for kind, count in (("BODY", "nbody"), ("JOINT", "njnt"), ("ACTUATOR", "nu"), ("SENSOR", "nsensor"),
                            ("SITE", "nsite"), ("TENDON", "ntendon"), ("GEOM", "ngeom")):
            n, obj = getattr(robot_model, count), getattr(mujoco.mjtObj, f"mjOBJ_{kind}")
            if n > getattr(model, count) or any(mujoco.mj_id2name(robot_model, obj, i)
                                                != mujoco.mj_id2name(model, obj, i) for i in range(n)):
                raise ValueError(f"the robot's {count} = {n} elements are not the first ones of the model "
                                 "with the hand")
        self.model, self.data, self.full_data = robot_model, mujoco.MjData(robot_model), data
        plan = []
        for name in ALONE_FIELDS:
            src, dst = getattr(self.data, name), getattr(data, name)
            if not src.size:
                continue
            if (src.dtype != dst.dtype or src.shape[1:] != dst.shape[1:] or src.shape[0] > dst.shape[0]
                    or not (src.flags.c_contiguous and dst.flags.c_contiguous)):
                raise ValueError(f"mjData.{name}: the robot's {src.shape} is not the leading block of "
                                 f"the model with the hand's {dst.shape}")
            row = src.nbytes // src.shape[0]
            skip = row if name in WHOLE_MODEL_ROW else 0
            plan.append((dst.ctypes.data + skip, src.ctypes.data + skip, src.nbytes - skip))
        self._leave = np.array(plan, np.int64).reshape(-1, 3)  # (robot alone -> with the hand)
        self._enter = np.ascontiguousarray(self._leave[:, [1, 0, 2]])

    def enter(self) -> None:
        """The data with the hand's robot part, and its time, into ``data``."""
        copy_blocks(self._enter)
        self.data.time = self.full_data.time

    def leave(self) -> None:
        """``data``'s robot part and time back into the data with the hand."""
        copy_blocks(self._leave)
        self.full_data.time = self.data.time


class Hand:
    """The hand of a plant's model: parked out of reach, or driven along a strike's path.

    Parameters
    ----------
    model, data : the plant's model (with the hand: ``with_hand`` or ``add_hand``) and data.
    park : where the hand waits (world frame, m), its slides' origin.
    prefix : its names' prefix in the model ("" on the arm).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, park: np.ndarray,
                 prefix: str = "") -> None:
        self.model, self.data, self.park_m = model, data, np.asarray(park, float).copy()
        m = model
        self.geom = m.geom(prefix + HAND_GEOM).id
        self.contype = int(m.geom_contype[self.geom])
        self.body = int(m.geom_bodyid[self.geom])
        self.body_contype = int(m.body_contype[self.body])
        self.qadr = np.array([m.joint(prefix + j).qposadr[0] for j in HAND_JOINTS], np.int64)
        self.dadr = np.array([m.joint(prefix + j).dofadr[0] for j in HAND_JOINTS], np.int64)
        self.ctrl = np.array([m.actuator_ctrladr[m.actuator(f"{prefix}{j}_drive").id]
                              for j in HAND_JOINTS], np.int64)  # the drive's ctrl indices
        sensor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, prefix + HAND_CONTACT_SENSOR)
        self.contact_adr = int(m.sensor_adr[sensor]) if sensor >= 0 else -1
        self._force6 = np.zeros(6)
        self.park()

    def kernel(self, kernel: SliderKernel | TransmissionKernel,
               hand_at: int) -> SliderHandKernel | TransmissionHandKernel:
        """``kernel`` with the hand's trace values gathered after each tick (at ``aux[hand_at:]``,
        ``aux`` grown by 4); needs the contact sensor."""
        if self.contact_adr < 0:
            raise ValueError("the hand's kernel needs its contact sensor (HAND_CONTACT_SENSOR)")
        kind = SliderHandKernel if isinstance(kernel, SliderKernel) else TransmissionHandKernel
        aux = np.zeros(hand_at + 4)
        aux[:hand_at] = kernel.aux[:hand_at]
        return kind(*kernel._replace(aux=aux), self.data.sensordata, self.contact_adr, self.qadr,
                    self.park_m.copy(), hand_at)

    def park(self) -> None:
        """Withdraw the hand out of reach (where it waits before a strike), at rest with its
        drive holding it there; parked, it does not collide, so that its contact force is 0 by
        construction (and the ticks can run compiled)."""
        d = self.data
        d.qpos[self.qadr] = 0.0
        d.qvel[self.dadr] = 0.0
        d.ctrl[self.ctrl] = 0.0
        self.position_m = self.park_m.copy()
        # out of collision: the geom, and its body, which MuJoCo's broadphase reads (the OR of
        # its geoms' flags at compile time; left set, it costs a parked hand 0.25 us a substep)
        self.model.geom_contype[self.geom] = 0
        self.model.body_contype[self.body] = 0
        self.parked = True
        # the data's hand part is the parked state as MuJoCo leaves it (its derived values and
        # solver warm start, 0) once the model with the hand has stepped since: the plant says
        # so (a robot's model may step alone only then, RobotAlone)
        self.steady = False

    def drive(self, pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray | None = None) -> None:
        """Drive the hand along a strike's path: its spring pulls it to ``pos_world_m`` moving
        at ``vel_world_m_per_s`` (default at rest); the first call after the park puts it
        there with that velocity (the strike begins out of contact, at speed)."""
        vel = np.zeros(3) if vel_world_m_per_s is None else np.asarray(vel_world_m_per_s, float)
        d = self.data
        if self.parked:
            d.qpos[self.qadr] = np.asarray(pos_world_m, float) - self.park_m
            d.qvel[self.dadr] = vel
        d.ctrl[self.ctrl] = self.command(pos_world_m, vel)
        self.position_m = self.park_m + d.qpos[self.qadr]
        self.model.geom_contype[self.geom] = self.contype
        self.model.body_contype[self.body] = self.body_contype
        self.parked = self.steady = False

    def command(self, pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray) -> np.ndarray:
        """What ``drive`` writes into the drive's ``ctrl`` for a path point and velocity."""
        return drive_command(pos_world_m, vel_world_m_per_s, self.park_m)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand's position and velocity now (world frame, m and m/s)."""
        d = self.data
        return self.park_m + d.qpos[self.qadr], d.qvel[self.dadr].copy()

    def contact_force_n(self) -> float:
        """Magnitude of the hand's contact force on the robot (0 when not touching)."""
        d, total = self.data, 0.0
        if self.contact_adr >= 0:  # the hand's contact sensor (as the compiled ticks read it)
            return contact_force_n(d.sensordata, self.contact_adr)
        for i in range(d.ncon):
            con = d.contact[i]
            if self.geom in (con.geom1, con.geom2):
                mujoco.mj_contactForce(self.model, d, i, self._force6)
                total += math.hypot(*self._force6[:3])
        return total


class HandPlant:
    """What a plant with a hand (``self.hand``) offers the strikes (``Impact.schedule``):
    ``set_hand``, ``park_hand``, the drive's controls and commands (the compiled ticks write
    them), the hand's state and contact force; ``track_contact`` says whether the trace shows
    it."""

    hand: Hand
    track_contact: bool

    def park_hand(self) -> None:
        """``Hand.park``."""
        self.hand.park()

    def set_hand(self, pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray | None = None) -> None:
        """``Hand.drive``; the trace shows the contact force from now on."""
        self.hand.drive(pos_world_m, vel_world_m_per_s)
        self.track_contact = True

    def hand_controls(self) -> np.ndarray:
        """The ``ctrl`` indices of the hand's drive (``hand_command`` writes them)."""
        return self.hand.ctrl.copy()

    def hand_command(self, pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray) -> np.ndarray:
        """What ``set_hand`` writes into the drive's ``ctrl`` for a path point and velocity
        (the compiled ticks of a strike write the same values: ``Impact.schedule``)."""
        return self.hand.command(pos_world_m, vel_world_m_per_s)

    def hand_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.hand.state()

    def contact_force_n(self) -> float:
        return self.hand.contact_force_n()

    def site_position(self, site: str) -> np.ndarray:
        return self.data.site(site).xpos.copy()
