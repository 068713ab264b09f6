"""Kinematic maps of the CRR arm's slider-cranks (§6.2.2, App. D.1, eqs. 97-102, 146-174).

Two distances describe each cylinder (App. D.1): the thesis's ``d1 = l_PQ`` (pivot P to piston
Q) and ``d2 = l_ST``, and the piston *stroke* ``s = d - d_retracted`` that the MuJoCo slide
joints ``piston1``/``piston2`` measure: 0 = fully retracted, ``cylinder.stroke_m`` = fully
extended, positive force extends. Signs follow the thesis: extending cylinder 1 *lowers* θ13
(eq. 168: ∂d1/∂θ13 < 0), extending cylinder 2 *raises* θ35 (eq. 169: ∂d2/∂θ35 > 0; θ35 < 0).

The maps are evaluated from the triangle vectors (P, A, R) and (S, B, U) in the base and link-3
frames, with first and second derivatives in closed form; the thesis's law-of-cosines forms
(eqs. 158-169) are kept beside them and tested against them. Every function accepts scalars
or arrays; inputs outside the reachable range raise ``ValueError`` naming value and range.

The "moment arm" of a joint is the exact virtual-work ratio ∂s/∂θ (= ∂d/∂θ): a piston force
F produces the joint torque τ = F ∂s/∂θ. The simplified arms of eqs. 101-102 are
``-l_AR sin θ13`` and ``-l_BU sin θ35``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from pneuarm.plants.arm.params import ArmParams

_RANGE_TOL_RAD = 1e-9
_STROKE_TOL_M = 1e-12
class SliderCrank(NamedTuple):
    """State of one slider-crank at a joint angle: lengths, angles and their derivatives."""

    d: np.ndarray
    """Thesis distance d (pivot to piston, m): d1 = l_PQ or d2 = l_ST."""
    stroke: np.ndarray
    """Piston stroke s = d - d_retracted (m), the MuJoCo slide-joint coordinate."""
    phi: np.ndarray
    """Cylinder angle φ12 or φ34 (rad), relative to the base / link-3 x axis."""
    dd: np.ndarray
    """∂d/∂θ (m/rad): the exact moment arm."""
    dphi: np.ndarray
    """∂φ/∂θ (-)."""
    ddd: np.ndarray
    """∂²d/∂θ² (m/rad²)."""
    ddphi: np.ndarray
    """∂²φ/∂θ² (1/rad)."""


# --------------------------------------------------------------------------------------------
# Fixed points of the triangles (App. D.1, Figs. 79-80)
# --------------------------------------------------------------------------------------------
def point_p(p: ArmParams) -> np.ndarray:
    """Pivot P of cylinder 1 in the base frame (origin A): at angle π - γA1 from x1."""
    return p.l_pa_m * np.array([-math.cos(p.gamma_a1_rad), math.sin(p.gamma_a1_rad)])


def point_r(p: ArmParams) -> np.ndarray:
    """Rod end R of cylinder 1 in the link-3 frame (origin A): at angle γA2 from x3 (AB)."""
    return p.l_ar_m * np.array([math.cos(p.gamma_a2_rad), math.sin(p.gamma_a2_rad)])


def point_b(p: ArmParams) -> np.ndarray:
    """Hinge B in the link-3 frame: on the x3 axis at l_AB (eq. 194)."""
    return np.array([p.l_ab_m, 0.0])


def point_s(p: ArmParams) -> np.ndarray:
    """Pivot S of cylinder 2 in the link-3 frame: BS at angle π + γB from x3."""
    return point_b(p) - p.l_sb_m * np.array([math.cos(p.gamma_b_rad), math.sin(p.gamma_b_rad)])


def point_u(p: ArmParams) -> np.ndarray:
    """Rod end U of cylinder 2 in the link-5 frame (origin B): on the x5 axis at l_BU."""
    return np.array([p.l_bu_m, 0.0])


def point_c(p: ArmParams) -> np.ndarray:
    """End point C in the link-5 frame (eq. 196: (l_BC)_x5, (l_BC)_y5)."""
    return np.array([p.l_bc_x_m, p.l_bc_y_m])


# --------------------------------------------------------------------------------------------
# Joint 1: triangle P-A-R
# --------------------------------------------------------------------------------------------
def joint1(theta13: np.ndarray | float, p: ArmParams, *, check: bool = True) -> SliderCrank:
    """Slider-crank of joint 1 at θ13 (rad): d1, s1, φ12 and their θ-derivatives.

    From the vector v = R(θ13) - P in the base frame (eqs. 150, 151, 168, 172 in vector form).
    """
    th = np.asarray(theta13, dtype=float)
    if check:
        _check_range("theta13", th, theta13_range(p), "rad")
    a = th + p.gamma_a2_rad
    rx, ry = p.l_ar_m * np.cos(a), p.l_ar_m * np.sin(a)  # R - A, rotating with link 3
    px, py = point_p(p)
    return _crank(rx - px, ry - py, -ry, rx, -rx, -ry, p.l_qr_m, p.d1_retracted_m)


def joint2(theta35: np.ndarray | float, p: ArmParams, *, check: bool = True) -> SliderCrank:
    """Slider-crank of joint 2 at θ35 (rad): d2, s2, φ34 and their θ-derivatives.

    From the vector v = U(θ35) - S in the link-3 frame (eqs. 156, 157, 169, 174 in vector form).
    """
    th = np.asarray(theta35, dtype=float)
    if check:
        _check_range("theta35", th, theta35_range(p), "rad")
    ux, uy = p.l_bu_m * np.cos(th), p.l_bu_m * np.sin(th)  # U - B, rotating with link 5
    bx, by = point_b(p)
    sx, sy = point_s(p)
    return _crank(bx + ux - sx, by + uy - sy, -uy, ux, -ux, -uy, p.l_tu_m, p.d2_retracted_m)


def _crank(vx, vy, v1x, v1y, v2x, v2y, l_rod: float, d_retracted: float) -> SliderCrank:
    """Length and angle of v(θ) with derivatives, given v, v' and v''."""
    l2 = vx * vx + vy * vy
    l = np.sqrt(l2)
    vdv1 = vx * v1x + vy * v1y
    vxv1 = vx * v1y - vy * v1x
    vxv2 = vx * v2y - vy * v2x
    dl = vdv1 / l
    ddl = (v1x * v1x + v1y * v1y + vx * v2x + vy * v2y) / l - vdv1 * vdv1 / (l2 * l)
    dphi = vxv1 / l2
    ddphi = vxv2 / l2 - 2.0 * vxv1 * vdv1 / (l2 * l2)
    d = l - l_rod
    return SliderCrank(d=d, stroke=d - d_retracted, phi=np.arctan2(vy, vx), dd=dl,
                       dphi=dphi, ddd=ddl, ddphi=ddphi)


# --------------------------------------------------------------------------------------------
# Ranges and validity
# --------------------------------------------------------------------------------------------
def theta13_range(p: ArmParams) -> tuple[float, float]:
    """(min, max) of θ13 (rad): full extension of cylinder 1 to full retraction (eq. 158)."""
    return (float(_theta13_from_d1(p.d1_retracted_m + p.cylinder1.stroke_m, p)),
            float(_theta13_from_d1(p.d1_retracted_m, p)))


def theta35_range(p: ArmParams) -> tuple[float, float]:
    """(min, max) of θ35 (rad): full retraction of cylinder 2 to full extension (eq. 159)."""
    return (float(_theta35_from_d2(p.d2_retracted_m, p)),
            float(_theta35_from_d2(p.d2_retracted_m + p.cylinder2.stroke_m, p)))


def _check_range(name: str, x: np.ndarray, rng: tuple[float, float], unit: str,
                 tol: float = _RANGE_TOL_RAD) -> None:
    lo, hi = rng
    if not np.all(np.isfinite(x)):
        bad = np.asarray(x).ravel()[~np.isfinite(np.asarray(x).ravel())][0]
        raise ValueError(f"{name} = {bad}: must be finite")
    if np.any(x < lo - tol) or np.any(x > hi + tol):
        bad = x[(x < lo - tol) | (x > hi + tol)] if x.ndim else x
        raise ValueError(f"{name} = {np.asarray(bad).ravel()[0]:.9g} {unit}: outside the "
                         f"reachable range [{lo:.9g}, {hi:.9g}] {unit}")


def _check_stroke(name: str, s: np.ndarray, stroke_m: float) -> None:
    _check_range(name, s, (0.0, stroke_m), "m", _STROKE_TOL_M)


def _acos_checked(c: np.ndarray, what: str) -> np.ndarray:
    if np.any(np.abs(c) > 1.0):
        bad = np.asarray(c).ravel()[np.argmax(np.abs(np.asarray(c)).ravel())]
        raise ValueError(f"{what}: triangle cannot close (law-of-cosines argument {bad:.9g} "
                         f"outside [-1, 1])")
    return np.arccos(c)


# --------------------------------------------------------------------------------------------
# Thesis closed forms (eqs. 158-165)
# --------------------------------------------------------------------------------------------
def _theta13_from_d1(d1: np.ndarray | float, p: ArmParams) -> np.ndarray:
    """Eq. 158 (= 99, 147), without the stroke check."""
    l_pr = np.asarray(d1, dtype=float) + p.l_qr_m
    c = (p.l_pa_m**2 + p.l_ar_m**2 - l_pr**2) / (2.0 * p.l_pa_m * p.l_ar_m)
    alpha_a = _acos_checked(c, f"d1 = {np.asarray(d1).ravel()[0]:.9g} m")  # eq. 146
    return math.pi - (p.gamma_a1_rad + p.gamma_a2_rad) - alpha_a


def _theta35_from_d2(d2: np.ndarray | float, p: ArmParams) -> np.ndarray:
    """Eq. 159 (= 100, 153), without the stroke check."""
    l_su = np.asarray(d2, dtype=float) + p.l_tu_m
    c = (p.l_sb_m**2 + p.l_bu_m**2 - l_su**2) / (2.0 * p.l_sb_m * p.l_bu_m)
    alpha_b = _acos_checked(c, f"d2 = {np.asarray(d2).ravel()[0]:.9g} m")  # eq. 152
    return -math.pi + p.gamma_b_rad + alpha_b


def d1_from_theta13(theta13, p: ArmParams) -> np.ndarray:
    """Thesis distance d1 = l_PQ (m) from θ13 (rad), eq. 160 (= 97, 150)."""
    th = np.asarray(theta13, dtype=float)
    _check_range("theta13", th, theta13_range(p), "rad")
    g = p.gamma_a1_rad + p.gamma_a2_rad
    return np.sqrt(p.l_pa_m**2 + p.l_ar_m**2
                   + 2.0 * p.l_pa_m * p.l_ar_m * np.cos(th + g)) - p.l_qr_m


def d2_from_theta35(theta35, p: ArmParams) -> np.ndarray:
    """Thesis distance d2 = l_ST (m) from θ35 (rad), eq. 161 (= 98, 156)."""
    th = np.asarray(theta35, dtype=float)
    _check_range("theta35", th, theta35_range(p), "rad")
    return np.sqrt(p.l_sb_m**2 + p.l_bu_m**2
                   + 2.0 * p.l_sb_m * p.l_bu_m * np.cos(th - p.gamma_b_rad)) - p.l_tu_m


def theta13_from_d1(d1, p: ArmParams) -> np.ndarray:
    """θ13 (rad) from the thesis distance d1 = l_PQ (m), eq. 158."""
    d1 = np.asarray(d1, dtype=float)
    _check_range("d1", d1, (p.d1_retracted_m, p.d1_retracted_m + p.cylinder1.stroke_m), "m",
                 _STROKE_TOL_M)
    return _theta13_from_d1(d1, p)


def theta35_from_d2(d2, p: ArmParams) -> np.ndarray:
    """θ35 (rad) from the thesis distance d2 = l_ST (m), eq. 159."""
    d2 = np.asarray(d2, dtype=float)
    _check_range("d2", d2, (p.d2_retracted_m, p.d2_retracted_m + p.cylinder2.stroke_m), "m",
                 _STROKE_TOL_M)
    return _theta35_from_d2(d2, p)


def phi12_from_d1(d1, p: ArmParams) -> np.ndarray:
    """Cylinder-1 angle φ12 (rad) from d1 (m), eq. 162."""
    d1 = np.asarray(d1, dtype=float)
    _check_range("d1", d1, (p.d1_retracted_m, p.d1_retracted_m + p.cylinder1.stroke_m), "m",
                 _STROKE_TOL_M)
    l_pr = d1 + p.l_qr_m
    c = (p.l_pa_m**2 + l_pr**2 - p.l_ar_m**2) / (2.0 * p.l_pa_m * l_pr)
    return _acos_checked(c, "phi12") - p.gamma_a1_rad


def phi34_from_d2(d2, p: ArmParams) -> np.ndarray:
    """Cylinder-2 angle φ34 (rad) from d2 (m), eq. 164."""
    d2 = np.asarray(d2, dtype=float)
    _check_range("d2", d2, (p.d2_retracted_m, p.d2_retracted_m + p.cylinder2.stroke_m), "m",
                 _STROKE_TOL_M)
    l_su = d2 + p.l_tu_m
    c = (p.l_sb_m**2 + l_su**2 - p.l_bu_m**2) / (2.0 * p.l_sb_m * l_su)
    return p.gamma_b_rad - _acos_checked(c, "phi34")


# --------------------------------------------------------------------------------------------
# Stroke maps (MuJoCo slide-joint coordinates) and cylinder angles
# --------------------------------------------------------------------------------------------
def stroke_from_theta13(theta13, p: ArmParams) -> np.ndarray:
    """Piston-1 stroke s1 = d1 - d1_retracted (m, 0 = retracted) from θ13 (rad)."""
    return joint1(theta13, p).stroke


def stroke_from_theta35(theta35, p: ArmParams) -> np.ndarray:
    """Piston-2 stroke s2 = d2 - d2_retracted (m, 0 = retracted) from θ35 (rad)."""
    return joint2(theta35, p).stroke


def theta13_from_stroke(s1, p: ArmParams) -> np.ndarray:
    """θ13 (rad) from the piston-1 stroke s1 (m) in [0, stroke], eq. 158."""
    s1 = np.asarray(s1, dtype=float)
    _check_stroke("s1", s1, p.cylinder1.stroke_m)
    return _theta13_from_d1(p.d1_retracted_m + s1, p)


def theta35_from_stroke(s2, p: ArmParams) -> np.ndarray:
    """θ35 (rad) from the piston-2 stroke s2 (m) in [0, stroke], eq. 159."""
    s2 = np.asarray(s2, dtype=float)
    _check_stroke("s2", s2, p.cylinder2.stroke_m)
    return _theta35_from_d2(p.d2_retracted_m + s2, p)


def phi12_from_theta13(theta13, p: ArmParams) -> np.ndarray:
    """Cylinder-1 angle φ12 (rad) from θ13, eq. 163."""
    return joint1(theta13, p).phi


def phi34_from_theta35(theta35, p: ArmParams) -> np.ndarray:
    """Cylinder-2 angle φ34 (rad) from θ35, eq. 165."""
    return joint2(theta35, p).phi


# --------------------------------------------------------------------------------------------
# Velocity maps (eqs. 166-174) and moment arms
# --------------------------------------------------------------------------------------------
def moment_arm_1(theta13, p: ArmParams) -> np.ndarray:
    """Exact moment arm ∂s1/∂θ13 = ∂d1/∂θ13 (m/rad) of cylinder 1, eq. 168 (negative)."""
    return joint1(theta13, p).dd


def moment_arm_2(theta35, p: ArmParams) -> np.ndarray:
    """Exact moment arm ∂s2/∂θ35 = ∂d2/∂θ35 (m/rad) of cylinder 2, eq. 169 (positive)."""
    return joint2(theta35, p).dd


def moment_arm_1_simplified(theta13, p: ArmParams) -> np.ndarray:
    """Simplified moment arm -l_AR sin θ13 (m/rad), eq. 101."""
    return -p.l_ar_m * np.sin(np.asarray(theta13, dtype=float))


def moment_arm_2_simplified(theta35, p: ArmParams) -> np.ndarray:
    """Simplified moment arm -l_BU sin θ35 (m/rad), eq. 102."""
    return -p.l_bu_m * np.sin(np.asarray(theta35, dtype=float))


def stroke_rate_1(theta13, theta13_dot, p: ArmParams) -> np.ndarray:
    """ḋ1 = ṡ1 (m/s) from θ13, θ̇13, eq. 168."""
    return joint1(theta13, p).dd * np.asarray(theta13_dot, dtype=float)


def stroke_rate_2(theta35, theta35_dot, p: ArmParams) -> np.ndarray:
    """ḋ2 = ṡ2 (m/s) from θ35, θ̇35, eq. 169."""
    return joint2(theta35, p).dd * np.asarray(theta35_dot, dtype=float)


def theta13_rate(s1, s1_dot, p: ArmParams) -> np.ndarray:
    """θ̇13 (rad/s) from the stroke s1 (m) and its rate (m/s), eq. 166."""
    l_pr = p.d1_retracted_m + np.asarray(s1, dtype=float) + p.l_qr_m
    _check_stroke("s1", np.asarray(s1, dtype=float), p.cylinder1.stroke_m)
    c = (p.l_ar_m**2 - l_pr**2 + p.l_pa_m**2) / (2.0 * p.l_ar_m * p.l_pa_m)
    return -np.asarray(s1_dot) * l_pr / (p.l_ar_m * p.l_pa_m * np.sqrt(1.0 - c * c))


def theta35_rate(s2, s2_dot, p: ArmParams) -> np.ndarray:
    """θ̇35 (rad/s) from the stroke s2 (m) and its rate (m/s), eq. 167 (sign: ∂θ35/∂d2 > 0)."""
    l_su = p.d2_retracted_m + np.asarray(s2, dtype=float) + p.l_tu_m
    _check_stroke("s2", np.asarray(s2, dtype=float), p.cylinder2.stroke_m)
    c = (p.l_bu_m**2 - l_su**2 + p.l_sb_m**2) / (2.0 * p.l_bu_m * p.l_sb_m)
    # eq. 167 prints a leading minus; with θ35 = -π + γB + αB (eq. 159) θ35 grows with d2.
    return np.asarray(s2_dot) * l_su / (p.l_bu_m * p.l_sb_m * np.sqrt(1.0 - c * c))


def phi12_rate(theta13, theta13_dot, p: ArmParams) -> np.ndarray:
    """φ̇12 (rad/s) from θ13, θ̇13, eq. 172."""
    return joint1(theta13, p).dphi * np.asarray(theta13_dot, dtype=float)


def phi34_rate(theta35, theta35_dot, p: ArmParams) -> np.ndarray:
    """φ̇34 (rad/s) from θ35, θ̇35, eq. 174."""
    return joint2(theta35, p).dphi * np.asarray(theta35_dot, dtype=float)


# --------------------------------------------------------------------------------------------
# Torque <-> force conversions for the controllers (§6.3, eqs. 101-102, 106-111)
# --------------------------------------------------------------------------------------------
def _arm(joint: int, theta, p: ArmParams, model: str) -> np.ndarray:
    if joint not in (1, 2):
        raise ValueError(f"joint = {joint!r}: must be 1 (θ13) or 2 (θ35)")
    if model == "exact":
        return moment_arm_1(theta, p) if joint == 1 else moment_arm_2(theta, p)
    if model == "simplified":
        if joint == 1:
            return moment_arm_1_simplified(theta, p)
        return moment_arm_2_simplified(theta, p)
    raise ValueError(f"model = {model!r}: must be 'exact' or 'simplified'")


def torque_from_force(joint: int, force_n, theta, p: ArmParams,
                      model: str = "exact") -> np.ndarray:
    """Joint torque (N m) of a piston force (N, + extends): τ = F ∂s/∂θ (virtual work).

    ``model="simplified"`` uses eqs. 101-102 instead of the exact moment arm.
    """
    return np.asarray(force_n, dtype=float) * _arm(joint, theta, p, model)


def force_from_torque(joint: int, torque_nm, theta, p: ArmParams,
                      model: str = "exact") -> np.ndarray:
    """Piston force (N) that produces the joint torque (N m): F = τ / (∂s/∂θ).

    Finite over the whole reachable range (the moment arm stays away from zero there), but it
    grows as 1/arm towards the minimum-moment-arm end of joint 1 (θ13 -> 11°, §6.4.2).
    """
    return np.asarray(torque_nm, dtype=float) / _arm(joint, theta, p, model)


def torque_limit(joint: int, force_max_n: float, theta, p: ArmParams,
                 model: str = "simplified") -> np.ndarray:
    """Largest joint torque (N m) for a force limit: l sin θ F_max, eqs. 106-107 (or exact)."""
    return np.abs(_arm(joint, theta, p, model)) * force_max_n


def torque_rate_limit(joint: int, force_rate_max_n_per_s: float, p: ArmParams) -> float:
    """Constant torque-rate limit l_AR (dF/dt)_max or l_BU (dF/dt)_max (N m/s), eqs. 110-111."""
    if joint not in (1, 2):
        raise ValueError(f"joint = {joint!r}: must be 1 (θ13) or 2 (θ35)")
    return (p.l_ar_m if joint == 1 else p.l_bu_m) * force_rate_max_n_per_s


def torque_rate(joint: int, force_n, force_rate_n_per_s, theta, theta_dot, p: ArmParams,
                model: str = "exact") -> np.ndarray:
    """dτ/dt (N m/s) of a changing force at a moving joint, the full forms of eqs. 108-109."""
    force_n = np.asarray(force_n, dtype=float)
    theta_dot = np.asarray(theta_dot, dtype=float)
    if model == "simplified":
        length = p.l_ar_m if joint == 1 else p.l_bu_m
        th = np.asarray(theta, dtype=float)
        darm = -length * np.cos(th)
    else:
        darm = (joint1(theta, p) if joint == 1 else joint2(theta, p)).ddd
    arm = _arm(joint, theta, p, model)
    return arm * np.asarray(force_rate_n_per_s, dtype=float) + darm * theta_dot * force_n
