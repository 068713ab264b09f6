"""Derivatives and filters for the benchmark controllers (§4.2.6).

- :class:`Butterworth`: a streaming low-pass (second-order sections) applied sample by sample.
- :class:`FilteredDifferences`: velocity, acceleration and jerk of the position by two-step
  (backward) differences, each stage Butterworth-filtered (§4.2.6, "two-step derivatives and
  ... low pass filters, enforced via Butterworth filters").
- :class:`KalmanDerivatives`: a Kalman filter on a linear model of the cart with a
  Coulomb-viscous friction term, fed by position and the net pressure force (§4.2.6: "a Kalman
  Filter was used to obtain acceleration and jerk, using a linear model that approximated the
  static friction with high coulomb-viscous terms").
- :class:`ReferenceDerivatives`: reference velocity, acceleration and jerk, either from the
  reference's analytic derivatives (jerk by a central difference of the known acceleration),
  or by Butterworth-filtered finite differences of the sampled reference as in §4.2.6.
- :class:`ForceLoopKalman`: the MPC's steady-state Kalman filter on its own force-loop model
  (eq. 60) with a random-walk force disturbance; its step is one matrix-vector product in the
  MPC's compiled step (``pneuarm.control.mpc_kernel.estimate``).

Every estimator works at the controller's rate on the ``Measurement`` only: the testbed has no
velocity sensor. Where the plant supplies a velocity signal (``Measurement.v_m_per_s`` finite:
the rig's differentiated position, ``SensorParams.velocity = "differentiated"``), the state
estimators return it as their velocity, as on the thesis's hardware ("velocity was obtained by
differentiating position, but acceleration was measured via the Kalman filter", §4.2.6).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import ClassVar, NamedTuple

import numpy as np
import scipy.linalg as sla
from numba import njit
from numba.extending import register_jitable

from pneuarm.control.base import CompiledStep, Controller, Measurement, PlantInfo, Reference
from pneuarm.control.linear_models import zoh_discretize
from pneuarm.dispatch import entry_point
from pneuarm.params import ParamSet, param
from pneuarm.plants.force_loop_model import force_loop_model
from pneuarm.pneumatics.cylinder import ActuatorConst, actuator_const, pneumatic_force
from pneuarm.references import kernel_spec, spec_derivatives
from pneuarm.signals import Y_F, Y_PA, Y_PB, Y_V, Y_X

ESTIMATORS = ("kalman", "fd")
REFERENCE_DERIVATIVES = ("analytic", "filtered")


@dataclass(frozen=True)
class EstimatedStateParams(ParamSet):
    """Settings every benchmark controller shares: its rate and how it obtains derivatives."""

    _name: ClassVar[str] = "controller"
    rate_hz: float = param(100.0, "Hz", "§3.3.2: controllers at 100 Hz (100-300 Hz)", 1.0, 5000.0)
    estimator: str = param("kalman", "-", "§4.2.6: state velocity/acceleration/jerk from a Kalman filter ('kalman') or Butterworth-filtered differences ('fd')", choices=ESTIMATORS)
    derivative_cutoff_hz: float = param(20.0, "Hz", "assumed: Butterworth cutoff of the filtered differences (estimator = 'fd', reference_derivatives = 'filtered'), below the 50 Hz Nyquist at 100 Hz", 0.1)
    reference_derivatives: str = param("analytic", "-", "§4.2.6: reference derivatives from the reference itself ('analytic') or Butterworth-filtered differences ('filtered')", choices=REFERENCE_DERIVATIVES)


class StateEstimate(NamedTuple):
    """Position (m), velocity (m/s), acceleration (m/s^2), jerk (m/s^3), pressure force (N)
    and its rate (N/s)."""

    x: float
    v: float
    a: float
    j: float
    f_pneu: float
    f_dot: float


class Butterworth:
    """Causal Butterworth low-pass of a scalar stream (direct form II transposed sections).

    Parameters
    ----------
    order : int
        Filter order (>= 1).
    cutoff_hz, rate_hz : float
        -3 dB frequency and sample rate; the cutoff must lie below Nyquist.
    """

    def __init__(self, order: int, cutoff_hz: float, rate_hz: float) -> None:
        if not 0 < cutoff_hz < 0.5 * rate_hz:
            raise ValueError(f"cutoff_hz = {cutoff_hz}: must lie in (0, {0.5 * rate_hz}) Hz "
                             f"(Nyquist at rate_hz = {rate_hz})")
        if order < 1:
            raise ValueError(f"order = {order}: must be >= 1")
        from scipy.signal import butter  # lazily: scipy.signal costs ~0.5 s to import
        self.sos = butter(order, cutoff_hz, fs=rate_hz, output="sos")
        self.z = np.zeros((self.sos.shape[0], 2))
        self.primed = False

    def reset(self, value: float) -> None:
        """Set the internal state to the steady state of a constant input ``value``."""
        self.z[:] = 0.0
        x = value
        for i, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            # steady state of one section for constant input x: output y = x (unit DC gain)
            gain = (b0 + b1 + b2) / (1.0 + a1 + a2)
            y = gain * x
            self.z[i, 1] = b2 * x - a2 * y
            self.z[i, 0] = b1 * x - a1 * y + self.z[i, 1]
            x = y
        self.primed = True

    def __call__(self, x: float) -> float:
        if not self.primed:
            self.reset(x)
        z = self.z
        for i, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            y = b0 * x + z[i, 0]
            z[i, 0] = b1 * x - a1 * y + z[i, 1]
            z[i, 1] = b2 * x - a2 * y
            x = y
        return x


class FilteredDifferences:
    """x -> (v, a, j) by cascaded two-step differences, each Butterworth low-passed (§4.2.6)."""

    def __init__(self, cutoff_hz: float, rate_hz: float, order: int = 2) -> None:
        self.dt = 1.0 / rate_hz
        self.filters = [Butterworth(order, cutoff_hz, rate_hz) for _ in range(3)]
        self.prev = [math.nan, math.nan, math.nan]  # previous x, v, a

    def update(self, x: float) -> tuple[float, float, float]:
        out = []
        value = x
        for k in range(3):
            prev = self.prev[k]
            self.prev[k] = value
            raw = 0.0 if math.isnan(prev) else (value - prev) / self.dt
            value = self.filters[k](raw)
            out.append(value)
        return out[0], out[1], out[2]


@dataclass(frozen=True)
class KalmanParams(ParamSet):
    """Noise model of the derivative Kalman filter (§4.2.6)."""

    _name: ClassVar[str] = "kalman"
    position_std_m: float = param(2.0e-5, "m", "assumed: position measurement noise, at least the pot's noise (SensorParams suggests 2e-5)", 0.0, lo_open=True)
    force_std_n: float = param(1.0, "N", "assumed: pressure-force measurement noise (2 x 500 Pa on ~5.5 cm^2 is ~0.4 N) plus model error", 0.0, lo_open=True)
    accel_std_m_per_s2: float = param(3.0, "m/s^2", "assumed: unmodelled acceleration (friction mismatch, contact forces of ~10 N on 3 kg)", 0.0, lo_open=True)
    force_jerk_std_n_per_s2: float = param(2.0e5, "N/s^2", "assumed: random-walk intensity of dF/dt; the 45 Hz force loop moves 100 N in ~10 ms", 0.0, lo_open=True)
    disturbance_rate_std_n_per_s: float = param(300.0, "N/s^0.5", "assumed: random-walk intensity of the unmeasured force d (contact forces of tens of N build up in ~0.1 s)", 0.0, lo_open=True)
    coulomb_n: float = param(5.3, "N", "§4.2.6: Coulomb term of the linear model (the friction fit's F_C, §3.3.2)", 0.0)
    viscous_kg_per_s: float = param(5.3, "kg/s", "§4.2.6: viscous term of the linear model (the friction fit's C_v, §3.3.2)", 0.0)
    coulomb_smoothing_m_per_s: float = param(0.005, "m/s", "assumed: the sign of v is smoothed as tanh(v / this) so the model stays continuous at rest (raised to 2 F_C dt / m if smaller, see KalmanDerivatives)", 0.0, lo_open=True)


def measured_effort(y: Measurement, c) -> float:
    """The actuator effort in the controller's units: ``y.f_n`` where the axis adapter set it
    (an arm joint's torque, N m), else the piston force of the two pressures (eq. 9, N)."""
    # (pneumatic_force's own body in Python: the same operations, without numba's dispatch)
    return y.f_n if math.isfinite(y.f_n) else pneumatic_force.py_func(y.p_a_pa, y.p_b_pa, c)


class KalmanDerivatives:
    """Kalman filter on z = [x, v, F, dF/dt, d] with measurements y = [x, F_pressure] (§4.2.6).

    Model (discretised exactly by ZOH at the controller period):
    m dv/dt = F + d - c_v v - F_C tanh(v / v_eps), dF/dt = F_dot, dF_dot/dt = white noise,
    dd/dt = white noise. d lumps the forces the pressures do not see (contact, friction
    mismatch), so that a steady push leaves no bias in the velocity. The Coulomb term enters as
    a known input evaluated at the current velocity estimate. Acceleration and jerk follow from
    the model: a = (F + d - c_v v - F_C tanh)/m, j = (F_dot - c_v a)/m.
    """

    def __init__(self, plant: PlantInfo, params: KalmanParams | None = None) -> None:
        # KalmanParams are piston figures (m, N); on a joint (stroke_per_unit = moment arm L,
        # m/rad) they are converted to the axis's units: x = s/L, torque = F L, c_v -> c_v L^2.
        p = params or KalmanParams()
        arm = plant.stroke_per_unit
        if arm != 1.0:
            p = replace(p, position_std_m=p.position_std_m / arm, force_std_n=p.force_std_n * arm,
                        accel_std_m_per_s2=p.accel_std_m_per_s2 / arm,
                        force_jerk_std_n_per_s2=p.force_jerk_std_n_per_s2 * arm,
                        disturbance_rate_std_n_per_s=p.disturbance_rate_std_n_per_s * arm,
                        coulomb_n=p.coulomb_n * arm, viscous_kg_per_s=p.viscous_kg_per_s * arm**2,
                        coulomb_smoothing_m_per_s=p.coulomb_smoothing_m_per_s / arm)
        self.params = p
        self.c = actuator_const(plant.actuator)
        m, dt, b = plant.moving_mass_kg, plant.dt_s, p.viscous_kg_per_s
        self.m, self.dt = m, dt
        n = 5
        a_c = np.array([[0.0, 1.0, 0.0, 0.0, 0.0],
                        [0.0, -b / m, 1.0 / m, 0.0, 1.0 / m],
                        [0.0, 0.0, 0.0, 1.0, 0.0],
                        [0.0, 0.0, 0.0, 0.0, 0.0],
                        [0.0, 0.0, 0.0, 0.0, 0.0]])
        b_c = np.array([0.0, 1.0 / m, 0.0, 0.0, 0.0])  # input: Coulomb force and the constant load
        # Van Loan: discrete transition and process-noise covariance together
        g = np.diag([0.0, p.accel_std_m_per_s2**2, 0.0, p.force_jerk_std_n_per_s2**2,
                     p.disturbance_rate_std_n_per_s**2])
        big = np.zeros((2 * n, 2 * n))
        big[:n, :n] = -a_c
        big[:n, n:] = g
        big[n:, n:] = a_c.T
        e = sla.expm(big * dt)
        self.a_d = e[n:, n:].T
        self.q_d = self.a_d @ e[:n, n:]
        aug = np.zeros((n + 1, n + 1))
        aug[:n, :n] = a_c
        aug[:n, n] = b_c
        self.b_d = sla.expm(aug * dt)[:n, n]
        self.h = np.array([[1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0]])
        self.r = np.diag([p.position_std_m**2, p.force_std_n**2])
        self.gravity_n = plant.gravity_n
        # the Coulomb input is applied explicitly over a step; its slope F_C / v_eps must not
        # overturn the velocity within one period (|dt F_C / (v_eps m)| <= 1/2), else v = 0
        # turns into a limit cycle of the filter
        self.v_eps = max(p.coulomb_smoothing_m_per_s, 2.0 * p.coulomb_n * dt / m)
        self.z: np.ndarray | None = None
        self.p_cov = np.diag([p.position_std_m**2, 1e-2, p.force_std_n**2, 1e4, 1e2])

    def update(self, y: Measurement) -> StateEstimate:
        f_meas = measured_effort(y, self.c)
        p = self.params
        if self.z is None:
            self._model = KalmanModel(self.a_d, self.b_d, self.q_d, self.r, float(p.coulomb_n),
                                      float(self.v_eps), float(self.gravity_n), np.zeros((3, 5, 5)))
            self.z = np.array([y.x_m, 0.0, f_meas, 0.0, -f_meas - friction_input(self._model, 0.0)])
            # kalman_step's entry point (compiled on copies: its first call steps them)
            self._step = entry_point(kalman_step, self._model, self.z.copy(), self.p_cov.copy(),
                                     0.0, 0.0, False)
            self._step(self._model, self.z, self.p_cov, float(y.x_m), float(f_meas), False)
        else:
            self._step(self._model, self.z, self.p_cov, float(y.x_m), float(f_meas), True)
        x, v, f, f_dot, d = self.z.tolist()
        a, j = model_rates(self._model, p.viscous_kg_per_s, self.m, v, f, f_dot, d)
        if math.isfinite(y.v_m_per_s):  # the rig's velocity signal (see the module docstring)
            v = y.v_m_per_s
        return StateEstimate(x, v, a, j, float(f_meas), f_dot)

    @property
    def disturbance_n(self) -> float:
        """Current estimate of the unmeasured force d, N."""
        return float(self.z[4]) if self.z is not None else 0.0

    def compiled(self) -> KalmanEstimate | None:
        """The filter as a compiled step reads it (``kalman_estimate``: the same state and
        covariance arrays, stepped in place), None before its first ``update`` (which
        initialises the state from the first measurement)."""
        if self.z is None:
            return None
        if getattr(self, "_compiled", None) is None:
            self._compiled = KalmanEstimate(self._model, self.z, self.p_cov, self.c,
                                            float(self.params.viscous_kg_per_s), float(self.m))
        return self._compiled


class KalmanModel(NamedTuple):
    """``KalmanDerivatives``' discrete model as ``kalman_step`` reads it."""

    a_d: np.ndarray  # (5, 5) transition
    b_d: np.ndarray  # (5,) input (the Coulomb and gravity force)
    q_d: np.ndarray  # (5, 5) process noise covariance
    r: np.ndarray  # (2, 2) measurement noise covariance
    coulomb_n: float
    v_eps: float  # the Coulomb term's smoothing velocity
    gravity_n: float
    work: np.ndarray  # (3, 5, 5) scratch


@register_jitable
def friction_input(model, v):
    """The model's known input at the velocity ``v``: the smoothed Coulomb term and gravity."""
    return -model.coulomb_n * math.tanh(v / model.v_eps) + model.gravity_n


@register_jitable
def model_rates(model, viscous, mass, v, f, f_dot, d):
    """The acceleration and jerk of ``KalmanDerivatives``' model at its state (v, F, F', d):
    a = (F + d - c_v v + u(v)) / m, j = (F' - c_v a) / m (in Python and compiled code)."""
    a = (f + d - viscous * v + friction_input(model, v)) / mass
    return a, (f_dot - viscous * a) / mass


@njit(cache=True)
def kalman_step(model, z, p_cov, x_m, f_meas, predict) -> None:
    """One step of ``KalmanDerivatives`` in place on the state ``z`` and covariance ``p_cov``:
    with ``predict`` the prediction (z = A z + b u(v), u the Coulomb and gravity input at the
    estimated velocity; P = A P A' + Q), then the update on the measurements (x_m, f_meas) of
    z[0] and z[2] (H selects them: S = H P H' + R is 2 x 2, the gain P H' S^-1), its covariance
    in Joseph form. Plain loops on the 5 x 5 matrices: numpy's per-call cost was most of a
    benchmark controller's step (~40 us of it in Python)."""
    n = 5
    a_d, b_d, q_d, r, work = model.a_d, model.b_d, model.q_d, model.r, model.work
    tmp, ikh = work[0], work[1]
    if predict:
        u = friction_input(model, z[1])
        zn = work[2, 0]
        for i in range(n):
            acc = 0.0
            for k in range(n):
                acc += a_d[i, k] * z[k]
            zn[i] = acc + b_d[i] * u
        z[:] = zn
        for i in range(n):  # tmp = A P
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += a_d[i, k] * p_cov[k, j]
                tmp[i, j] = acc
        for i in range(n):  # P = tmp A' + Q
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += tmp[i, k] * a_d[j, k]
                p_cov[i, j] = acc + q_d[i, j]
    # S = H P H' + R on the measured states 0 and 2; its inverse by the 2 x 2 formula
    s00, s01 = p_cov[0, 0] + r[0, 0], p_cov[0, 2] + r[0, 1]
    s10, s11 = p_cov[2, 0] + r[1, 0], p_cov[2, 2] + r[1, 1]
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    gain = work[2, 1:3]  # (2, 5): the gain's transpose
    for i in range(n):
        ph0, ph2 = p_cov[i, 0], p_cov[i, 2]  # (P H')[i]
        gain[0, i] = ph0 * i00 + ph2 * i10
        gain[1, i] = ph0 * i01 + ph2 * i11
    e0, e1 = x_m - z[0], f_meas - z[2]
    for i in range(n):
        z[i] += gain[0, i] * e0 + gain[1, i] * e1
    for i in range(n):  # I - K H
        for j in range(n):
            ikh[i, j] = (1.0 if i == j else 0.0)
        ikh[i, 0] -= gain[0, i]
        ikh[i, 2] -= gain[1, i]
    for i in range(n):  # tmp = (I - K H) P
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += ikh[i, k] * p_cov[k, j]
            tmp[i, j] = acc
    for i in range(n):  # P = tmp (I - K H)' + K R K'
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += tmp[i, k] * ikh[j, k]
            krk = (gain[0, i] * (r[0, 0] * gain[0, j] + r[0, 1] * gain[1, j])
                   + gain[1, i] * (r[1, 0] * gain[0, j] + r[1, 1] * gain[1, j]))
            p_cov[i, j] = acc + krk


class KalmanEstimate(NamedTuple):
    """``KalmanDerivatives`` as a compiled step reads it (``kalman_estimate``)."""

    model: KalmanModel
    z: np.ndarray  # (5,) the state, shared with the Python filter
    p_cov: np.ndarray  # (5, 5) its covariance, shared
    c: ActuatorConst  # the cylinder (eq. 9 on the pressures)
    viscous: float  # c_v of the model, in the axis's units
    mass: float  # the moving mass, in the axis's units


@register_jitable
def kalman_estimate(k, y):
    """``KalmanDerivatives.update`` on an axis's measurement row ``y`` (pneuarm.signals
    ``Y_*``) in compiled code, after its first update: (x, v, a, j, f_meas, f_dot) in the same
    operations (so the same numbers)."""
    f_meas = y[Y_F] if math.isfinite(y[Y_F]) else pneumatic_force(y[Y_PA], y[Y_PB], k.c)
    kalman_step(k.model, k.z, k.p_cov, y[Y_X], f_meas, True)
    z = k.z
    x, v, f, f_dot, d = z[0], z[1], z[2], z[3], z[4]
    a, j = model_rates(k.model, k.viscous, k.mass, v, f, f_dot, d)
    if math.isfinite(y[Y_V]):  # the rig's velocity signal
        v = y[Y_V]
    return x, v, a, j, f_meas, f_dot


class DifferenceEstimator:
    """:class:`FilteredDifferences` behind the same ``update(y)`` interface as the Kalman filter."""

    def __init__(self, plant: PlantInfo, cutoff_hz: float) -> None:
        self.c = actuator_const(plant.actuator)
        self.fd = FilteredDifferences(cutoff_hz, 1.0 / plant.dt_s)
        self.f_fd = FilteredDifferences(cutoff_hz, 1.0 / plant.dt_s)

    def update(self, y: Measurement) -> StateEstimate:
        v, a, j = self.fd.update(y.x_m)
        if math.isfinite(y.v_m_per_s):  # the rig's velocity signal (see the module docstring)
            v = y.v_m_per_s
        f = measured_effort(y, self.c)
        f_dot = self.f_fd.update(f)[0]
        return StateEstimate(y.x_m, v, a, j, f, f_dot)


def make_estimator(kind: str, plant: PlantInfo, cutoff_hz: float,
                   kalman: KalmanParams | None = None) -> KalmanDerivatives | DifferenceEstimator:
    """The state-derivative estimator named ``kind`` ("kalman" or "fd")."""
    if kind == "kalman":
        return KalmanDerivatives(plant, kalman)
    if kind == "fd":
        if not 0 < cutoff_hz < 0.5 / plant.dt_s:
            raise ValueError(f"controller.derivative_cutoff_hz = {cutoff_hz}: must lie below "
                             f"the controller's Nyquist frequency {0.5 / plant.dt_s} Hz")
        return DifferenceEstimator(plant, cutoff_hz)
    raise ValueError(f"controller.estimator = {kind!r}: must be one of {list(ESTIMATORS)}")


class ReferenceDerivatives:
    """(r, r_dot, r_ddot, r_dddot) of a reference at the controller ticks (§4.2.6).

    mode "analytic": the reference's own derivatives; jerk by a central difference of the
    known acceleration over one controller period (the reference is known in advance).
    mode "filtered": two-step differences of the sampled reference, each Butterworth
    low-passed, as the thesis did (adds the filter's phase lag).
    """

    def __init__(self, mode: str, dt_s: float, cutoff_hz: float) -> None:
        if mode not in REFERENCE_DERIVATIVES:
            raise ValueError(f"controller.reference_derivatives = {mode!r}: must be one of "
                             f"{list(REFERENCE_DERIVATIVES)}")
        self.mode, self.dt = mode, dt_s
        self.fd = FilteredDifferences(cutoff_hz, 1.0 / dt_s) if mode == "filtered" else None
        self._ref = None
        self.spec: np.ndarray | None = None  # the last reference's compiled program (or None)

    def __call__(self, t: float, ref: Reference) -> tuple[float, float, float, float]:
        if ref is not self._ref:  # its compiled program: a compiled step's jerk (reference_jerk)
            self._ref, self.spec = ref, kernel_spec(ref)
        if self.fd is not None:
            r = float(ref(t))
            v, a, j = self.fd.update(r)
            return r, v, a, j
        r, r_dot, r_ddot = ref.derivatives(t)
        h = self.dt
        jerk = (ref.derivatives(t + h)[2] - ref.derivatives(max(t - h, 0.0))[2]) / (t + h - max(t - h, 0.0))
        return r, r_dot, r_ddot, jerk


@register_jitable
def reference_jerk(spec, t, h):
    """``ReferenceDerivatives``' analytic jerk in compiled code, on the reference's compiled
    program: the central difference of r'' over one period ``h`` (one-sided at t < h)."""
    before = max(t - h, 0.0)
    return (spec_derivatives(spec, t + h)[2] - spec_derivatives(spec, before)[2]) / (t + h - before)


class CompiledLaw:
    """A benchmark controller's compiled step (impedance, LQT, SMC): its record, made by
    ``make(kalman, spec, numbers)`` from the filter's record (``KalmanDerivatives.compiled``), the
    reference's compiled program and an array of ``size`` floats, made again when the
    reference changes; the array refilled with ``numbers(params)`` whenever the controller's
    parameters change (``update_params`` replaces them)."""

    def __init__(self, make: Callable, numbers: Callable, size: int) -> None:
        self.make, self.numbers, self.size = make, numbers, size
        self._step: CompiledStep | None = None
        self._spec = self._params = None

    @staticmethod
    def compiles(params) -> bool:
        """``controller.compiles()`` for its parameters: with the Kalman filter and the
        reference's own derivatives (the difference estimator and filtered derivatives step in
        Python)."""
        return params.estimator == "kalman" and params.reference_derivatives == "analytic"

    def step(self, controller) -> CompiledStep | None:
        """``controller.compiled_step()``: the step, or None where it stays in Python (not
        ``compiles``, a reference without a compiled program, before the filter's first
        update)."""
        spec = controller.ref_derivs.spec
        if not self.compiles(controller.params) or spec is None:
            return None
        kalman = controller.estimator.compiled()
        if kalman is None:
            return None
        if self._step is None or spec is not self._spec:
            self._numbers = np.zeros(self.size)
            self._step = CompiledStep(self.make(kalman, spec, self._numbers))
            self._spec, self._params = spec, None
        if controller.params is not self._params:
            self._numbers[:] = self.numbers(controller.params)
            self._params = controller.params
        return self._step


class LawController(Controller):
    """A benchmark controller of §4.2 (impedance, LQT, SMC) that steps compiled through its
    ``CompiledLaw`` (``_law``, made by its ``reset``)."""

    _law: CompiledLaw

    def compiled_step(self) -> CompiledStep | None:
        """The compiled step where its estimator allows (``CompiledLaw``), else None."""
        return self._law.step(self)

    def compiles(self) -> bool:
        """With the Kalman filter and the reference's own derivatives (``CompiledLaw``)."""
        return CompiledLaw.compiles(self.params)


class ForceLoopKalman:
    """Steady-state Kalman filter on [x, v, F, Fdot, d] (eq. 60 plus a random-walk force d).

    The MPC's estimator, on its own design model (``force_loop_model``), discretised by ZOH at
    the controller period; y = [x] or [x, F from the chamber pressures] (``measure_force``).
    One step is one matrix-vector product: ``s+ = (I - L C) A s + (I - L C) b u + L y`` on the
    preallocated vector ``work = [s, u, y]`` by ``step_map`` into ``next_state``
    (``pneuarm.control.mpc_kernel.estimate``); ``state`` is ``work``'s first five entries.

    Parameters
    ----------
    mass_kg, omega_n_rad_s, zeta : the force-loop model's mass and its force loop's natural
        frequency and damping ratio (eqs. 60-61).
    dt_s : the controller period, s.
    sigma_x_m, sigma_f_n : noise of the position and of the pressure-derived force.
    sigma_d_n_per_s : random-walk intensity of the unmodelled force d, N/s^0.5.
    sigma_u_n : force-loop model error as input noise, N.
    measure_force : the force from the chamber pressures is measured besides x.
    """

    def __init__(self, mass_kg: float, omega_n_rad_s: float, zeta: float, dt_s: float, *,
                 sigma_x_m: float, sigma_f_n: float, sigma_d_n_per_s: float, sigma_u_n: float,
                 measure_force: bool) -> None:
        a, b, e = force_loop_model(mass_kg, omega_n_rad_s, zeta)
        ac = np.zeros((5, 5))
        ac[:4, :4] = a
        ac[:4, 4] = e[:, 0]
        bc = np.zeros((5, 2))
        bc[:4, 0] = b[:, 0]
        bc[:4, 1] = b[:, 0]  # input noise enters like the input
        bc_d = np.zeros((5, 1))
        bc_d[4, 0] = 1.0
        g, h = zoh_discretize(ac, np.hstack([bc, bc_d]), dt_s)
        self.a = g
        self.b = h[:, 0]
        qn = (h[:, 1:2] @ h[:, 1:2].T) * sigma_u_n**2 \
            + (h[:, 2:3] @ h[:, 2:3].T) * sigma_d_n_per_s**2 / dt_s
        qn += 1e-16 * np.eye(5)
        c_rows = [np.eye(5)[0]]
        r_diag = [sigma_x_m**2]
        if measure_force:
            c_rows.append(np.eye(5)[2])
            r_diag.append(sigma_f_n**2)
        self.c = np.array(c_rows)
        rn = np.diag(r_diag)
        pp = sla.solve_discrete_are(g.T, self.c.T, qn, rn)
        s = self.c @ pp @ self.c.T + rn
        self.gain = pp @ self.c.T @ np.linalg.inv(s)
        ikc = np.eye(5) - self.gain @ self.c
        self.step_map = np.hstack([ikc @ g, (ikc @ self.b)[:, None], self.gain])
        self.work = np.zeros(6 + len(c_rows))
        self.state = self.work[:5]
        self.next_state = np.zeros(5)
