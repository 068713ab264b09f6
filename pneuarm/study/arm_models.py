"""App. D.4.3: the simplified (App. D.4.1) and full arm models under force chirps, in time and
frequency (Figs. 82-90).

    nice -n 10 python -m pneuarm.study.arm_models --out runs/arm_models --figures docs/figures

The thesis drove its models with piston *forces* (no pneumatics): "PID controllers were applied
to each model to force a setpoint. Feedforward chirp excitations were added to the control
input to act as a force disturbance" (App. D.4.3). Here the same controller and the same
excitation drive

- the full arm: the MuJoCo model (closed slider-cranks, barrels and pistons; the role of the
  thesis's SimMechanics model), by ``mj_step`` with the force on the piston motors; and
- the simplified arm: the double pendulum of App. D.4.1 with the moment arms of eqs. 101-102
  (:class:`~pneuarm.plants.arm.dynamics.SimplifiedArmDynamics`), integrated by RK4.

The cases (``CASES``): each joint excited alone with both joints PID-held (Figs. 82-85), both
at once (Figs. 86-88; joint 1 sweeps up while joint 2 sweeps down so the two inputs are
uncorrelated and the 2x2 frequency response is identifiable), and each joint free under gravity
with the other locked (a joint equality in MuJoCo, zero acceleration in the simplified model)
under light forcing (Figs. 89-90; for θ13 the base is turned so gravity holds link 3 mid-range).
Frequency responses (rad/N: joint angle per piston force) are H1 estimates of
:mod:`pneuarm.experiments.spectral`; the linearised models about the operating point give the
same responses analytically (:func:`linear_response`), an independent check of both.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numpy as np

from pneuarm.experiments.spectral import (
    FrequencyResponse,
    cross_spectral_density,
    frequency_response,
)
from pneuarm.params import ParamSet, param
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import FullArmDynamics, SimplifiedArmDynamics
from pneuarm.plants.arm.model import build_arm_mjcf, set_configuration
from pneuarm.plants.arm.params import ArmParams, default_arm_params
from pneuarm.references import Chirp, Sine
from pneuarm.signals import Reference

DEG = math.pi / 180.0
JOINTS = ("theta13", "theta35")
JOINT_SYMBOLS = ("θ13", "θ35")  # as the figures name them
MOTORS = ("piston1_force", "piston2_force")


@dataclass(frozen=True)
class ArmModelsParams(ParamSet):
    """Settings of the App. D.4.3 comparison (the thesis gives the amplitudes, not the rest)."""

    _name: ClassVar[str] = "study"
    theta13_deg: float = param(40.0, "deg", "assumed: operating point θ13, mid-stroke of cylinder 1 (the arm's home keyframe)", 11.0, 72.0)
    theta35_deg: float = param(-120.0, "deg", "assumed: operating point θ35, mid-stroke of cylinder 2 (home keyframe)", -160.0, -77.0)
    amp1_single_n: float = param(20.0, "N", "App. D.4.3, Figs. 82-83: 20 N force chirp on θ13's cylinder", 0.0, 300.0)
    amp2_single_n: float = param(60.0, "N", "App. D.4.3, Figs. 84-85: 60 N force chirp on θ35's cylinder", 0.0, 300.0)
    amp1_both_n: float = param(60.0, "N", "App. D.4.3, Fig. 86: θ13 'to a 60 N force chirp when both angles are excited' (the captions swap 20/60 N against Figs. 82-85; taken as printed)", 0.0, 300.0)
    amp2_both_n: float = param(20.0, "N", "App. D.4.3, Fig. 87: θ35 'to a 20 N force chirp when both angles are excited'", 0.0, 300.0)
    f_start_hz: float = param(0.2, "Hz", "assumed: chirp start, below the closed-loop resonance", 0.0, lo_open=True)
    f_end_hz: float = param(15.0, "Hz", "assumed: chirp end, 3x the closed-loop resonance (as the bandwidth chirps, docs/experiments.md)", 0.0, lo_open=True)
    chirp_duration_s: float = param(30.0, "s", "assumed: linear chirp length (~0.5 Hz/s, as the bandwidth test)", 1.0)
    settle_s: float = param(1.0, "s", "assumed: hold before the chirp starts", 0.0)
    segment_s: float = param(5.0, "s", "assumed: Welch segment length (0.2 Hz resolution)", 0.5)
    sample_hz: float = param(1000.0, "Hz", "assumed: record rate (the controllers' 1 kHz, §3.3.2)", 10.0, 5000.0)
    pid_natural_hz: float = param(5.0, "Hz", "assumed: the thesis gives no gains; both joint PIDs are placed for this closed-loop natural frequency on the full model at the operating point (keeps the 60 N chirps within ±16° of it)", 0.0, lo_open=True)
    pid_damping: float = param(0.7, "-", "assumed: closed-loop damping ratio of the PID placement", 0.0, 5.0, lo_open=True)
    pid_integral_hz: float = param(0.05, "Hz", "assumed: integral corner Ki/Kp, below the chirp band so the integrator only holds gravity", 0.0)
    free_amp1_n: float = param(3.0, "N", "assumed: 'light sinusoidal forcing' of Fig. 90 on cylinder 1 (θ13 free): a few degrees of swing", 0.0, 50.0, lo_open=True)
    free_amp2_n: float = param(0.5, "N", "assumed: 'light sinusoidal forcing' of Fig. 89 on cylinder 2 (θ35 free): a few degrees of swing", 0.0, 50.0, lo_open=True)
    free_f_hz: float = param(0.5, "Hz", "assumed: light-forcing frequency, half the gravity pendulum's ~1 Hz (gravity, not inertia, sets the swing)", 0.0, lo_open=True)
    free_duration_s: float = param(20.0, "s", "assumed: light-forcing time (10 periods; the undamped models ring on at their own natural frequencies)", 1.0)
    coherence_min: float = param(0.9, "-", "assumed: bins compared only where both models' coherence exceeds this", 0.0, 1.0)

    def _check(self) -> None:
        if self.f_end_hz <= self.f_start_hz:
            raise ValueError(f"study.f_end_hz = {self.f_end_hz}: must exceed f_start_hz = {self.f_start_hz}")
        if self.segment_s > self.chirp_duration_s:
            raise ValueError(f"study.segment_s = {self.segment_s}: longer than the chirp ({self.chirp_duration_s} s)")
        if self.f_end_hz >= 0.5 * self.sample_hz:
            raise ValueError(f"study.f_end_hz = {self.f_end_hz}: must be below the Nyquist frequency {0.5 * self.sample_hz} Hz")

    @property
    def theta0(self) -> np.ndarray:
        return np.array([self.theta13_deg, self.theta35_deg]) * DEG


@dataclass(frozen=True)
class Case:
    """One excitation of App. D.4.3."""

    name: str
    figures: str
    amp_n: tuple[float, float]
    """Chirp amplitude on cylinders 1 and 2 (N; 0 = that cylinder is not excited)."""
    free_joint: int = 0
    """0: both joints PID-held; 1 or 2: that joint swings under gravity, the other is locked."""


def cases(sp: ArmModelsParams) -> dict[str, Case]:
    """The five cases of Figs. 82-90."""
    return {c.name: c for c in (
        Case("joint1", "Figs. 82-83", (sp.amp1_single_n, 0.0)),
        Case("joint2", "Figs. 84-85", (0.0, sp.amp2_single_n)),
        Case("both", "Figs. 86-88", (sp.amp1_both_n, sp.amp2_both_n)),
        Case("free35", "Fig. 89", (0.0, sp.free_amp2_n), free_joint=2),
        Case("free13", "Fig. 90", (sp.free_amp1_n, 0.0), free_joint=1),
    )}


# ------------------------------------------------------------------------------------------
# Linear terms, the PID and the analytic responses
# ------------------------------------------------------------------------------------------
def linear_terms(dyn, theta0, f_hold_n, step_rad: float = 1e-6):
    """(M, G, b) of the linearisation M δθ̈ + G δθ = b ∘ δF about θ0 with piston forces F0.

    G = ∂g/∂θ - diag(∂b/∂θ F0): gravity stiffness plus the moment arms' change under the holding
    forces (the geometry of the slider-cranks, which the simplified arms of eqs. 101-102 get
    differently). Velocity terms vanish at rest.
    """
    th = np.asarray(theta0, float)
    g_jac = np.zeros((2, 2))
    db = np.zeros(2)
    for k in range(2):
        e = np.zeros(2)
        e[k] = step_rad
        g_jac[:, k] = (dyn.gravity(th + e) - dyn.gravity(th - e)) / (2 * step_rad)
        db[k] = (dyn.piston_moment_arms(th + e)[k] - dyn.piston_moment_arms(th - e)[k]) / (2 * step_rad)
    return dyn.mass_matrix(th), g_jac - np.diag(db * np.asarray(f_hold_n, float)), dyn.piston_moment_arms(th)


@dataclass(frozen=True)
class PidGains:
    """Joint PIDs in piston-force units: F = F_hold - (kp e + kd θ̇ + ki ∫e), e = θ - θ0."""

    kp_n_per_rad: np.ndarray
    kd_n_s_per_rad: np.ndarray
    ki_n_per_rad_s: np.ndarray

    def transfer(self, s: np.ndarray) -> np.ndarray:
        """C(s) (N/rad) of each joint, shape (len(s), 2)."""
        s = np.asarray(s)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.kp_n_per_rad + self.kd_n_s_per_rad * s + self.ki_n_per_rad_s / s


def place_pid(full: FullArmDynamics, theta0, sp: ArmModelsParams) -> PidGains:
    """Gains giving each joint of the full model, the other held, the closed-loop natural
    frequency ``pid_natural_hz`` and damping ``pid_damping``; the same gains drive both models
    (the thesis's controller acts on the force input of each model)."""
    m, g, b = linear_terms(full, theta0, full.holding_forces(theta0))
    w = 2 * math.pi * sp.pid_natural_hz
    kp_tau = np.diag(m) * w**2 - np.diag(g)
    kd_tau = 2 * sp.pid_damping * w * np.diag(m)
    ki_tau = kp_tau * 2 * math.pi * sp.pid_integral_hz
    return PidGains(kp_tau / b, kd_tau / b, ki_tau / b)  # torque = b F: signed by the moment arm


def linear_response(dyn, theta0, f_hz: np.ndarray, gains: PidGains | None, f_hold_n,
                    free_joint: int = 0, decoupled: bool = False) -> np.ndarray:
    """Analytic δθ/δF (rad/N), shape (len(f_hz), 2 outputs, 2 inputs), of the linearised model:
    (M s² + G + b C(s)) δθ = b δF; with ``free_joint`` only that joint moves and no controller
    acts; ``decoupled`` drops M12 and G12 (the per-joint model of eq. 105)."""
    m, g, b = linear_terms(dyn, theta0, f_hold_n)
    if decoupled:
        m, g = np.diag(np.diag(m)), np.diag(np.diag(g))
    s = 2j * math.pi * np.asarray(f_hz, float)
    out = np.zeros((len(s), 2, 2), complex)
    if free_joint:
        j = free_joint - 1
        out[:, j, j] = b[j] / (m[j, j] * s**2 + g[j, j])
        return out
    c = gains.transfer(s)
    for i, si in enumerate(s):
        if si == 0:  # the integrator: no static compliance
            continue
        out[i] = np.linalg.solve(m * si**2 + g + np.diag(b * c[i]), np.diag(b))
    return out


def natural_frequency_hz(dyn, theta0, f_hold_n, joint: int, gains: PidGains | None = None) -> float:
    """sqrt((G_jj + b_j kp_j) / M_jj) / 2π of one joint with the other held: the free pendulum's
    frequency, or with ``gains`` the PID-held joint's closed-loop natural frequency."""
    m, g, b = linear_terms(dyn, theta0, f_hold_n)
    j = joint - 1
    k = g[j, j] + (b[j] * gains.kp_n_per_rad[j] if gains is not None else 0.0)
    return math.sqrt(max(k, 0.0) / m[j, j]) / (2 * math.pi)


def gravity_equilibrium(dyn, theta0, joint: int) -> np.ndarray:
    """θ with g_joint(θ) = 0, the other joint at θ0 (bisection over the joint's range)."""
    j = joint - 1
    lo, hi = (geo.theta13_range if joint == 1 else geo.theta35_range)(dyn.p)
    th = np.asarray(theta0, float).copy()

    def g_at(x):
        th[j] = x
        return float(dyn.gravity(th)[j])

    a, b = lo + 1e-6, hi - 1e-6
    ga, gb = g_at(a), g_at(b)
    if ga * gb > 0:
        raise ValueError(f"joint {joint}: gravity torque does not change sign over its range "
                         f"({ga:.3f}, {gb:.3f} N m): no hanging equilibrium")
    for _ in range(60):
        mid = 0.5 * (a + b)
        gm = g_at(mid)
        if gm * ga > 0:
            a, ga = mid, gm
        else:
            b = mid
    th[j] = 0.5 * (a + b)
    return th


def rotated_base(p: ArmParams, theta0, joint: int = 1) -> ArmParams:
    """The arm with θ01 turned so that gravity holds ``joint`` at rest at θ0 (g_joint(θ0) = 0,
    restoring): Fig. 90's "rotated so that gravity can be used to keep it inside a realistic
    operating range". The torque g13 is a sinusoid of θ01; the stable zero is taken."""
    j = joint - 1
    grid = np.linspace(-math.pi, math.pi, 73)
    vals = [float(FullArmDynamics(p.replace(theta01_rad=float(x))).gravity(theta0)[j]) for x in grid]
    for a, b, ga, gb in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
        if ga * gb > 0:
            continue
        for _ in range(40):
            mid = 0.5 * (a + b)
            gm = float(FullArmDynamics(p.replace(theta01_rad=mid)).gravity(theta0)[j])
            if gm * ga > 0:
                a, ga = mid, gm
            else:
                b = mid
        q = p.replace(theta01_rad=0.5 * (a + b))
        _, g, _ = linear_terms(FullArmDynamics(q), theta0, (0.0, 0.0))
        if g[j, j] > 0:  # restoring
            return q
    raise ValueError(f"no base rotation holds joint {joint} at {np.degrees(theta0)} deg")


# ------------------------------------------------------------------------------------------
# Excitation and the two simulations
# ------------------------------------------------------------------------------------------
def excitation(case: Case, sp: ArmModelsParams) -> tuple[Reference, Reference]:
    """The forces on cylinders 1 and 2 (N, zero before ``settle_s``): chirps on the held arm; on
    a free joint a light sine (Figs. 89-90). In the two-input case joint 2 sweeps down while
    joint 1 sweeps up: equal sweeps would make the inputs identical in frequency and the 2x2
    response unidentifiable."""
    if case.free_joint:
        return tuple(Sine(0.0, a, sp.free_f_hz, t0_s=sp.settle_s) for a in case.amp_n)
    f0, f1 = sp.f_start_hz, sp.f_end_hz
    down = all(a > 0 for a in case.amp_n)
    return (Chirp(0.0, case.amp_n[0], f0, f1, sp.chirp_duration_s, t0_s=sp.settle_s),
            Chirp(0.0, case.amp_n[1], f1 if down else f0, f0 if down else f1, sp.chirp_duration_s,
                  t0_s=sp.settle_s))


def forces(case: Case, sp: ArmModelsParams, t: np.ndarray) -> np.ndarray:
    """The excitation at the times t, shape (len(t), 2)."""
    a, b = excitation(case, sp)
    return np.stack([a(t), b(t)], axis=-1)


def duration_s(case: Case, sp: ArmModelsParams) -> float:
    """Length of a run: the hold plus the chirp (or the light-forcing time)."""
    return sp.settle_s + (sp.free_duration_s if case.free_joint else sp.chirp_duration_s)


@dataclass
class Record:
    """One simulated run, sampled at ``sample_hz``: time, joint angles (rad), chirp forces (N)."""

    t: np.ndarray
    theta: np.ndarray  # (n, 2)
    u: np.ndarray  # (n, 2)
    theta_start: np.ndarray  # the run's rest position (rad)


def _locked_mjcf(p: ArmParams, joint: int, value_rad: float) -> str:
    """The arm MJCF with ``joint`` (1 or 2) welded at ``value_rad`` (a joint equality)."""
    xml = build_arm_mjcf(p)
    lock = (f'    <joint name="lock" joint1="{JOINTS[joint - 1]}" polycoef="{value_rad:.12g} 0 0 0 0" '
            f'solref="{p.loop_timeconst_s:.10g} 1" solimp="0.9999 0.9999 0.0001"/>\n  </equality>')
    if xml.count("</equality>") != 1:
        raise RuntimeError("the arm MJCF has no single <equality> block to add the joint lock to")
    return xml.replace("  </equality>", lock)


def _record_length(case: Case, sp: ArmModelsParams) -> int:
    return int(round(duration_s(case, sp) * sp.sample_hz))


def simulate_mujoco(p: ArmParams, theta_start, case: Case, sp: ArmModelsParams,
                    gains: PidGains | None, f_hold_n) -> Record:
    """The full arm in MuJoCo: the piston motors take F_hold + PID + excitation at every 5 kHz
    step; a free joint's partner is welded (a joint equality)."""
    free = case.free_joint
    xml = _locked_mjcf(p, 3 - free, theta_start[2 - free]) if free else build_arm_mjcf(p)
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    set_configuration(m, d, *theta_start, p)
    qa = [int(m.joint(n).qposadr[0]) for n in JOINTS]
    da = [int(m.joint(n).dofadr[0]) for n in JOINTS]
    act = [int(m.actuator(n).id) for n in MOTORS]
    dt = m.opt.timestep
    sub = int(round(1.0 / (sp.sample_hz * dt)))
    if abs(sub * dt * sp.sample_hz - 1.0) > 1e-9:
        raise ValueError(f"study.sample_hz = {sp.sample_hz}: must divide the physics rate {1 / dt:g} Hz")
    n = _record_length(case, sp)
    u_all = forces(case, sp, np.arange(n * sub) * dt)
    th0 = np.asarray(theta_start, float)
    f_hold = np.asarray(f_hold_n, float)
    z = np.zeros(2)
    th_out = np.empty((n, 2))
    for k in range(n):
        th_out[k] = d.qpos[qa]
        for i in range(k * sub, (k + 1) * sub):
            f = f_hold + u_all[i]
            if gains is not None:
                e = d.qpos[qa] - th0
                f -= gains.kp_n_per_rad * e + gains.kd_n_s_per_rad * d.qvel[da] + gains.ki_n_per_rad_s * z
                z += e * dt
            d.ctrl[act] = f
            mujoco.mj_step(m, d)
    return Record(np.arange(n) * sub * dt, th_out, u_all[::sub].copy(), th0)


def simulate_simplified(dyn: SimplifiedArmDynamics, theta_start, case: Case, sp: ArmModelsParams,
                        gains: PidGains | None, f_hold_n) -> Record:
    """The simplified model, RK4 at ``sample_hz`` with the PID inside the ODE (continuous, as
    the 5 kHz MuJoCo loop nearly is); a free joint's partner has zero acceleration."""
    th0 = np.asarray(theta_start, float)
    f_hold = np.asarray(f_hold_n, float)
    free = case.free_joint - 1
    h = 1.0 / sp.sample_hz
    n = _record_length(case, sp)
    u_half = forces(case, sp, np.arange(2 * n + 1) * 0.5 * h)  # RK4 reads t, t + h/2, t + h

    def rhs(x, u):
        th, thd, z = x[:2], x[2:4], x[4:]
        f = f_hold + u
        if gains is not None:
            f = f - (gains.kp_n_per_rad * (th - th0) + gains.kd_n_s_per_rad * thd + gains.ki_n_per_rad_s * z)
        tau = dyn.piston_moment_arms(th) * f - dyn.bias(th, thd)
        m = dyn.mass_matrix(th)
        if free >= 0:
            acc = np.zeros(2)
            acc[free] = tau[free] / m[free, free]
        else:  # 2x2 solve in closed form (eq. 224)
            det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
            acc = np.array([m[1, 1] * tau[0] - m[0, 1] * tau[1], m[0, 0] * tau[1] - m[1, 0] * tau[0]]) / det
        return np.concatenate([thd, acc, th - th0])

    x = np.concatenate([th0, np.zeros(4)])
    th_out = np.empty((n, 2))
    for k in range(n):
        th_out[k] = x[:2]
        u0, u1, u2 = u_half[2 * k], u_half[2 * k + 1], u_half[2 * k + 2]
        k1 = rhs(x, u0)
        k2 = rhs(x + 0.5 * h * k1, u1)
        k3 = rhs(x + 0.5 * h * k2, u1)
        k4 = rhs(x + h * k3, u2)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return Record(np.arange(n) * h, th_out, u_half[::2][:n].copy(), th0)


# ------------------------------------------------------------------------------------------
# Estimation and comparison
# ------------------------------------------------------------------------------------------
def estimate(rec: Record, case: Case, sp: ArmModelsParams) -> dict[tuple[int, int], FrequencyResponse]:
    """H1 estimates {(output joint, input cylinder): response} over the chirp (App. A.1).

    One input: the scalar H1 of :func:`~pneuarm.experiments.spectral.frequency_response`. Two
    inputs: the 2x2 H1, h = S_uu⁻¹ S_uy at each bin from the same Welch cross spectra, with the
    multiple coherence S_uyᴴ S_uu⁻¹ S_uy / S_yy."""
    if case.free_joint:
        raise ValueError(f"case {case.name}: a free joint is forced by one sine, use lock_in")
    w = rec.t >= sp.settle_s
    nper = int(round(sp.segment_s * sp.sample_hz))
    band = (sp.f_start_hz, sp.f_end_hz)
    inputs = [k for k in range(2) if case.amp_n[k] > 0]
    out = {}
    if len(inputs) == 1:
        (k,) = inputs
        for i in range(2):
            out[(i, k)] = frequency_response(rec.u[w, k], rec.theta[w, i], sp.sample_hz, nper, f_excited_hz=band)
        return out
    u = rec.u[w]
    f, s11 = cross_spectral_density(u[:, 0], u[:, 0], sp.sample_hz, nper)
    s12 = cross_spectral_density(u[:, 0], u[:, 1], sp.sample_hz, nper)[1]
    s22 = cross_spectral_density(u[:, 1], u[:, 1], sp.sample_hz, nper)[1]
    suu = np.stack([np.stack([s11, s12], -1), np.stack([np.conj(s12), s22], -1)], -2)
    ok = (f >= band[0]) & (f <= band[1]) & (np.abs(np.linalg.det(suu)) > 0)
    for i in range(2):
        y = rec.theta[w, i]
        suy = np.stack([cross_spectral_density(u[:, k], y, sp.sample_hz, nper)[1] for k in range(2)], -1)
        syy = cross_spectral_density(y, y, sp.sample_hz, nper)[1].real
        h = np.full((len(f), 2), np.nan + 0j)
        coh = np.zeros(len(f))
        h[ok] = np.linalg.solve(suu[ok], suy[ok][..., None])[..., 0]
        coh[ok] = np.clip(np.real(np.einsum("fk,fk->f", np.conj(suy[ok]), h[ok])) / syy[ok], 0.0, 1.0)
        for k in range(2):
            out[(i, k)] = FrequencyResponse(f, h[:, k], coh, np.where(ok, coh**2, 0.0))
    return out


def lock_in(rec: Record, joint: int, f_hz: float, t0_s: float) -> complex:
    """θ/F (rad/N) at the forcing frequency: Hann-weighted projections of output and input onto
    e^{-jωt} after t0_s (the window's sidelobes keep the undamped ringing at the natural
    frequency out)."""
    w = rec.t >= t0_s
    t = rec.t[w]
    win = 0.5 - 0.5 * np.cos(2 * np.pi * (t - t[0]) / (t[-1] - t[0]))
    e = win * np.exp(-2j * np.pi * f_hz * t)
    j = joint - 1
    return complex(np.sum(e * (rec.theta[w, j] - rec.theta_start[j])) / np.sum(e * rec.u[w, j]))


def lag_s(a: np.ndarray, b: np.ndarray, fs_hz: float, max_lag_s: float) -> float:
    """Delay of b behind a (s) that maximises their cross-correlation (means removed)."""
    a, b = a - a.mean(), b - b.mean()
    n = int(round(max_lag_s * fs_hz))
    lags = np.arange(-n, n + 1)
    corr = [np.dot(a[max(0, -k):len(a) - max(0, k)], b[max(0, k):len(b) - max(0, -k)]) for k in lags]
    return float(lags[int(np.argmax(corr))] / fs_hz)


def band_edges_hz(sp: ArmModelsParams, f_res_hz: float) -> tuple[float, ...]:
    """Below, around and above the closed-loop resonance: (start, f_res/2, 2 f_res, end)."""
    return (sp.f_start_hz, max(sp.f_start_hz, 0.5 * f_res_hz), min(sp.f_end_hz, 2.0 * f_res_hz), sp.f_end_hz)


def _db(h):
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(h))


def compare_bands(est_a: FrequencyResponse, est_b: FrequencyResponse, edges, coherence_min: float
                  ) -> list[dict[str, float]]:
    """Per band: median and largest |dB| of b/a and the median phase difference b - a (deg),
    over the bins where both estimates are coherent."""
    f = est_a.f_hz
    ok = (est_a.coherence >= coherence_min) & (est_b.coherence >= coherence_min)
    ok &= np.isfinite(est_a.h) & np.isfinite(est_b.h)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = ok & (f >= lo) & (f <= hi)
        if not sel.any():
            rows.append({"lo_hz": float(lo), "hi_hz": float(hi), "bins": 0})
            continue
        ddb = _db(est_b.h[sel]) - _db(est_a.h[sel])
        dph = np.degrees(np.angle(est_b.h[sel] / est_a.h[sel]))
        rows.append({"lo_hz": float(lo), "hi_hz": float(hi), "bins": int(sel.sum()),
                     "median_db": float(np.median(ddb)), "max_abs_db": float(np.max(np.abs(ddb))),
                     "median_phase_deg": float(np.median(dph))})
    return rows


def time_metrics(a: Record, b: Record, sp: ArmModelsParams, outputs) -> dict[str, dict[str, float]]:
    """Per joint after the hold: each model's peak excursion about its start, the RMS of the
    difference of the two excursions relative to the full model's RMS excursion, and the delay
    of the simplified model behind the full one over the first and the last quarter."""
    w = a.t >= sp.settle_s
    out = {}
    for i in outputs:
        xa = a.theta[w, i] - a.theta_start[i]
        xb = b.theta[w, i] - b.theta_start[i]
        q = len(xa) // 4
        out[JOINTS[i]] = {"full_peak_deg": float(np.degrees(np.abs(xa).max())),
                          "simplified_peak_deg": float(np.degrees(np.abs(xb).max())),
                          "rms_difference_rel": float(np.sqrt(np.mean((xb - xa) ** 2)) / np.sqrt(np.mean(xa**2))),
                          "lag_first_quarter_s": lag_s(xa[:q], xb[:q], sp.sample_hz, 0.5),
                          "lag_last_quarter_s": lag_s(xa[-q:], xb[-q:], sp.sample_hz, 0.5)}
    return out


# ------------------------------------------------------------------------------------------
# The study
# ------------------------------------------------------------------------------------------
@dataclass
class CaseResult:
    """Everything one case produced (records, estimates, analytic responses, metrics)."""

    case: Case
    records: dict[str, Record]
    estimates: dict[str, dict[tuple[int, int], FrequencyResponse]]
    """Held cases: the H1 estimates per model; free cases: empty (see metrics["lock_in"])."""
    f_hz: np.ndarray
    analytic: dict[str, np.ndarray]
    """Linearised δθ/δF (len(f_hz), 2, 2) per model variant."""
    metrics: dict[str, Any]


def _in_range(rec: Record, p: ArmParams) -> bool:
    r13, r35 = geo.theta13_range(p), geo.theta35_range(p)
    return bool(np.all((rec.theta[:, 0] > r13[0]) & (rec.theta[:, 0] < r13[1]))
                and np.all((rec.theta[:, 1] > r35[0]) & (rec.theta[:, 1] < r35[1])))


def run_case(case: Case, sp: ArmModelsParams, p: ArmParams | None = None) -> CaseResult:
    """Simulate one case on both models, estimate the responses and compare them."""
    p = p or default_arm_params()
    theta0 = sp.theta0
    if case.free_joint == 1:
        p = rotated_base(p, theta0, 1)
    dyn = {"full": FullArmDynamics(p), "simplified": SimplifiedArmDynamics(p),
           "simplified_exact_arms": SimplifiedArmDynamics(p, moment_arms="exact")}
    gains = None if case.free_joint else place_pid(dyn["full"], theta0, sp)
    if case.free_joint:
        start = {k: gravity_equilibrium(d, theta0, case.free_joint) for k, d in dyn.items()}
        hold = {k: np.zeros(2) for k in dyn}
    else:
        start = {k: theta0 for k in dyn}
        hold = {k: d.holding_forces(theta0) for k, d in dyn.items()}
    recs = {"full": simulate_mujoco(p, start["full"], case, sp, gains, hold["full"]),
            "simplified": simulate_simplified(dyn["simplified"], start["simplified"], case, sp, gains,
                                              hold["simplified"])}
    for name, r in recs.items():
        if not _in_range(r, p):
            raise RuntimeError(f"case {case.name}: the {name} model left the joint ranges "
                               "(lower the amplitudes or raise study.pid_natural_hz)")
    if case.free_joint:
        f = np.linspace(0.1, 5.0, 491)
    else:
        est = {name: estimate(r, case, sp) for name, r in recs.items()}
        f = next(iter(est["full"].values())).f_hz
    analytic = {k: linear_response(d, start[k], f, gains, hold[k], case.free_joint) for k, d in dyn.items()}
    if not case.free_joint:
        analytic["decoupled"] = linear_response(dyn["full"], theta0, f, gains, hold["full"], decoupled=True)
    outputs = [case.free_joint - 1] if case.free_joint else [0, 1]
    f_res = {k: {JOINTS[i]: natural_frequency_hz(dyn[k], start[k], hold[k], i + 1, gains) for i in outputs}
             for k in ("full", "simplified")}
    metrics: dict[str, Any] = {
        "case": asdict(case), "theta01_deg": math.degrees(p.theta01_rad),
        "start_deg": {k: np.degrees(v).tolist() for k, v in start.items()},
        "hold_n": {k: np.asarray(v).tolist() for k, v in hold.items()},
        "natural_hz": f_res, "time": time_metrics(recs["full"], recs["simplified"], sp, outputs)}
    if case.free_joint:
        j = case.free_joint - 1
        est = {}
        lock = {}
        for name, r in recs.items():
            h = lock_in(r, case.free_joint, sp.free_f_hz, sp.settle_s)
            lin = linear_response(dyn[name], start[name], np.array([sp.free_f_hz]), None, hold[name],
                                  case.free_joint)[0, j, j]
            lock[name] = {"db": float(_db(h)), "phase_deg": float(np.degrees(np.angle(h))),
                          "linear_db": float(_db(lin)), "linear_phase_deg": float(np.degrees(np.angle(lin)))}
        lock["simplified_minus_full_db"] = lock["simplified"]["db"] - lock["full"]["db"]
        metrics["lock_in"] = lock
    else:
        edges = band_edges_hz(sp, sp.pid_natural_hz)
        metrics["bands_hz"] = list(edges)
        pairs = {}
        ones = np.ones_like(f)
        for (i, k), ea in est["full"].items():
            eb = est["simplified"][(i, k)]
            lin_full = FrequencyResponse(f, analytic["full"][:, i, k], ones, ones)
            pairs[f"{JOINTS[i]}/F{k + 1}"] = {
                "simplified_vs_full": compare_bands(ea, eb, edges, sp.coherence_min),
                "full_vs_linear": compare_bands(lin_full, ea, edges, sp.coherence_min),
                "simplified_vs_linear": compare_bands(
                    FrequencyResponse(f, analytic["simplified"][:, i, k], ones, ones), eb, edges, sp.coherence_min),
                # the cause switched off: the simplified model with the exact moment arms
                "linear_simplified_vs_full": compare_bands(lin_full, FrequencyResponse(
                    f, analytic["simplified"][:, i, k], ones, ones), edges, 0.0),
                "linear_exact_arms_vs_full": compare_bands(lin_full, FrequencyResponse(
                    f, analytic["simplified_exact_arms"][:, i, k], ones, ones), edges, 0.0),
            }
        metrics["pairs"] = pairs
        metrics["pid"] = {k: np.asarray(v).tolist() for k, v in asdict(gains).items()}
    return CaseResult(case, recs, est, f, analytic, metrics)


_STYLE = {"full": ("tab:blue", "-", "full (MuJoCo)"), "simplified": ("tab:orange", "-", "simplified (D.4.1)"),
          "simplified_exact_arms": ("tab:green", "--", "simplified, exact moment arms"),
          "decoupled": ("tab:gray", ":", "decoupled (eq. 105 per joint)")}


def figure(res: CaseResult, sp: ArmModelsParams, path: Path) -> None:
    """Time response (top), magnitude and phase (below) per output/input pair: the two models'
    estimates as dots, the linearised models as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneuarm.figure import save_figure

    if res.case.free_joint:
        j = res.case.free_joint - 1
        keys = [(j, j)]
    else:
        keys = [(i, k) for k in range(2) if res.case.amp_n[k] > 0 for i in range(2)]
    fig, axes = plt.subplots(3, len(keys), figsize=(max(6.5, 4.4 * len(keys)), 8.0), squeeze=False)
    f = res.f_hz
    for col, (i, k) in enumerate(keys):
        ax_t, ax_m, ax_p = axes[:, col]
        for name, rec in res.records.items():
            c, _, lab = _STYLE[name]
            ax_t.plot(rec.t, np.degrees(rec.theta[:, i] - rec.theta_start[i]), lw=0.6, color=c, label=lab)
        ax_t.set_title(f"{JOINT_SYMBOLS[i]} driven by piston force F{k + 1} ({res.case.amp_n[k]:g} N chirp)", fontsize=9)
        ax_t.set_xlabel("time (s)")
        ax_t.set_ylabel(f"{JOINT_SYMBOLS[i]} - start (deg)")
        for name, est in res.estimates.items():
            e = est[(i, k)]
            ok = e.coherence >= sp.coherence_min
            c = _STYLE[name][0]
            ax_m.semilogx(e.f_hz[ok], _db(e.h[ok]), ".", ms=3, color=c)
            ax_p.semilogx(e.f_hz[ok], np.degrees(np.angle(e.h[ok])), ".", ms=3, color=c)
        band = (f >= sp.f_start_hz) & (f <= sp.f_end_hz) if not res.case.free_joint else f > 0
        for name, h in res.analytic.items():
            hh = h[band, i, k]
            if not np.any(np.abs(hh) > 0):
                continue
            c, ls, lab = _STYLE[name]
            ax_m.semilogx(f[band], _db(hh), ls, lw=0.8, color=c, label=f"linear: {lab}")
            ax_p.semilogx(f[band], np.degrees(np.angle(hh)), ls, lw=0.8, color=c)
        if res.case.free_joint:
            for name in res.records:
                m = res.metrics["lock_in"][name]
                ax_m.semilogx([sp.free_f_hz], [m["db"]], "o", color=_STYLE[name][0], ms=5)
                ax_p.semilogx([sp.free_f_hz], [m["phase_deg"]], "o", color=_STYLE[name][0], ms=5)
        ax_m.set_ylabel(f"|{JOINT_SYMBOLS[i]}/F{k + 1}| (dB re 1 rad/N)")
        ax_p.set_ylabel(f"phase of {JOINT_SYMBOLS[i]}/F{k + 1} (deg)")
        ax_m.set_xlabel("frequency (Hz)")
        ax_p.set_xlabel("frequency (Hz)")
        for ax in (ax_m, ax_p):
            ax.grid(True, which="both", lw=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].legend(fontsize=6)
    fig.suptitle(f"App. D.4.3 {res.case.figures} (case {res.case.name})\n"
                 "dots: estimates from the runs; lines: linearised models", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def markdown(results: dict[str, CaseResult]) -> str:
    """The tables of docs/arm_models.md."""
    lines = ["| case | response | band (Hz) | bins | simplified − full: median dB | max abs dB | median phase deg "
             "| full run − linear full: median dB | linear: simplified − full / exact arms − full, dB |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        for pair, cmp in r.metrics.get("pairs", {}).items():
            for row, lin, gs, gx in zip(cmp["simplified_vs_full"], cmp["full_vs_linear"],
                                        cmp["linear_simplified_vs_full"], cmp["linear_exact_arms_vs_full"]):
                gap = f"{gs['median_db']:+.2f} / {gx['median_db']:+.2f}" if gs["bins"] else "–"
                if not row["bins"]:
                    lines.append(f"| {name} | {pair} | {row['lo_hz']:.1f}–{row['hi_hz']:.1f} | 0 | – | – | – | – | {gap} |")
                    continue
                lin_db = f"{lin['median_db']:+.2f}" if lin["bins"] else "–"
                lines.append(f"| {name} | {pair} | {row['lo_hz']:.1f}–{row['hi_hz']:.1f} | {row['bins']} | "
                             f"{row['median_db']:+.2f} | {row['max_abs_db']:.2f} | {row['median_phase_deg']:+.1f} | {lin_db} "
                             f"| {gap} |")
    lines += ["", "| case | joint | peak deviation full / simplified (deg) | RMS(simplified − full) / RMS(full) | "
              "delay of simplified, first / last quarter (ms) | natural frequency full / simplified (Hz) | "
              "start full / simplified (deg) |", "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        m = r.metrics
        for joint, t in m["time"].items():
            j = JOINTS.index(joint)
            lines.append(f"| {name} | {joint} | {t['full_peak_deg']:.2f} / {t['simplified_peak_deg']:.2f} | "
                         f"{t['rms_difference_rel']:.2f} | {1e3 * t['lag_first_quarter_s']:+.0f} / "
                         f"{1e3 * t['lag_last_quarter_s']:+.0f} | {m['natural_hz']['full'][joint]:.2f} / "
                         f"{m['natural_hz']['simplified'][joint]:.2f} | {m['start_deg']['full'][j]:.1f} / "
                         f"{m['start_deg']['simplified'][j]:.1f} |")
    free = {n: r for n, r in results.items() if "lock_in" in r.metrics}
    if free:
        lines += ["", "| case | θ/F at the forcing frequency: full run / linear (dB, deg) | simplified run / linear (dB, deg) "
                  "| simplified − full (dB) |", "|---|---|---|---|"]
        for name, r in free.items():
            lk = r.metrics["lock_in"]
            cells = [f"{lk[k]['db']:.1f} / {lk[k]['linear_db']:.1f} dB, {lk[k]['phase_deg']:+.0f} / "
                     f"{lk[k]['linear_phase_deg']:+.0f}°" for k in ("full", "simplified")]
            lines.append(f"| {name} | {cells[0]} | {cells[1]} | {lk['simplified_minus_full_db']:+.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.arm_models", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="write results.json here")
    ap.add_argument("--figures", type=Path, default=None, help="write arm_models_<case>.png here")
    ap.add_argument("--cases", nargs="*", default=None, metavar="CASE", help="a subset of the cases (default all)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a study parameter, e.g. --set chirp_duration_s=10")
    args = ap.parse_args(argv)
    overrides = {}
    try:
        for item in args.set:
            key, sep, value = item.partition("=")
            try:
                overrides[key.strip()] = json.loads(value)
            except json.JSONDecodeError:
                raise ValueError(f"--set {item!r}: expected KEY=NUMBER") from None
            if not sep:
                raise ValueError(f"--set {item!r}: expected KEY=NUMBER")
        sp = ArmModelsParams().with_overrides(overrides)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    all_cases = cases(sp)
    names = args.cases or list(all_cases)
    unknown = [n for n in names if n not in all_cases]
    if unknown:
        print(f"error: --cases {unknown}: must be among {list(all_cases)}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    results = {}
    for name in names:
        try:
            results[name] = run_case(all_cases[name], sp)
        except (ValueError, RuntimeError) as exc:  # e.g. a setting that drives a joint out of its range
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"{name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        if args.figures is not None:
            args.figures.mkdir(parents=True, exist_ok=True)
            figure(results[name], sp, args.figures / f"arm_models_{name}.png")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").write_text(json.dumps(
            {"params": asdict(sp), "cases": {n: r.metrics for n, r in results.items()}}, indent=1))
    print(markdown(results))
    print(f"\n(total {time.perf_counter() - t0:.0f} s wall)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
