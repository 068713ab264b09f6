"""The hand that strikes the arm (§6.4.2, Fig. 58): a compliant human hand, not a kinematic one.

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
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from pneuarm.plants.kernel import SliderKernel, advance_kernel, slider_substeps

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


def _f(x: float) -> str:
    return f"{x:.10g}"


def with_hand(xml: str, contact_sensor: bool = False) -> str:
    """The arm's MJCF (``build_arm_mjcf``) with the hand body and its drive added, and with
    ``contact_sensor`` the hand's contact sensor (``HAND_CONTACT_SENSOR``: the contact forces
    the trace shows, readable in compiled code)."""
    k, b, m = HAND_STIFFNESS_N_PER_M, HAND_DAMPING_NS_PER_M, HAND_MASS_KG
    inertia = 0.4 * m * HAND_RADIUS_M**2  # a solid sphere
    d = HAND_CONTACT_IMPEDANCE
    axes = ("1 0 0", "0 1 0", "0 0 1")
    joints = "".join(f'\n      <joint name="{j}" type="slide" axis="{a}" limited="false"/>'
                     for j, a in zip(HAND_JOINTS, axes))
    body = f"""
    <body name="hand" pos="{' '.join(_f(v) for v in HAND_PARK)}" gravcomp="1">{joints}
      <inertial pos="0 0 0" mass="{_f(m)}" diaginertia="{_f(inertia)} {_f(inertia)} {_f(inertia)}"/>
      <geom name="{HAND_GEOM}" type="sphere" size="{_f(HAND_RADIUS_M)}" contype="2" conaffinity="0"
            priority="1" solref="{_f(-k / m)} {_f(-b / m)}" solimp="{_f(d)} {_f(d)} 0.001"
            rgba="0.9 0.6 0.4 1"/>
    </body>
  </worldbody>"""
    drive = "".join(
        f'\n    <general name="{j}_drive" joint="{j}" ctrllimited="false" gainprm="{_f(HAND_DRIVE_N_PER_M)}" '
        f'biastype="affine" biasprm="0 {_f(-HAND_DRIVE_N_PER_M)} {_f(-HAND_DRIVE_NS_PER_M)}"/>'
        for j in HAND_JOINTS)
    if xml.count("</worldbody>") != 1 or xml.count("</actuator>") != 1:
        raise ValueError("the arm's MJCF must have one <worldbody> and one <actuator> section")
    xml = xml.replace("\n  </worldbody>", body, 1)
    if contact_sensor:
        if xml.count("</sensor>") != 1:
            raise ValueError("the arm's MJCF must have one <sensor> section")
        xml = xml.replace("\n  </sensor>", f'\n    <contact name="{HAND_CONTACT_SENSOR}" geom1="{HAND_GEOM}" '
                          f'num="{HAND_CONTACT_SLOTS}" data="found force"/>\n  </sensor>', 1)
    return xml.replace("\n  </actuator>", drive + "\n  </actuator>", 1)


def drive_command(pos_world_m: np.ndarray, vel_world_m_per_s: np.ndarray) -> np.ndarray:
    """The drive's ``ctrl`` for a path point and velocity (world frame): the slide coordinates
    are offsets from ``HAND_PARK``; the velocity enters as feedforward, B_d/K_d v."""
    return (np.asarray(pos_world_m, float) - HAND_PARK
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


HandKernel = NamedTuple("HandKernel", [*SliderKernel.__annotations__.items(),
                                       ("sensordata", np.ndarray), ("contact_adr", int),
                                       ("hand_qadr", np.ndarray), ("park", np.ndarray)])
HandKernel.__doc__ = """The arm's kernel record in the compiled ticks: a ``SliderKernel`` whose
``aux`` holds, after each tick's substeps, the hand's contact force (``contact_force_n``) and
its position ``park + qpos[hand_qadr]`` (what the trace row shows, gathered as ``SRC_AUX``),
so that the ticks of a strike run compiled too."""


@advance_kernel.register(HandKernel)
@njit(cache=True)
def advance_with_hand(k, n, u_cmd):
    """``advance`` (pneumatics + ``mj_step``), then the hand's trace values into ``k.aux``."""
    code = slider_substeps(k, n, u_cmd)
    k.aux[0] = contact_force_n(k.sensordata, k.contact_adr)
    for c in range(3):
        k.aux[1 + c] = k.park[c] + k.qpos[k.hand_qadr[c]]
    return code
