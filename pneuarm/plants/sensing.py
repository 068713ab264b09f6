"""Sensor realism shared by the plants (``SensorParams``; everything off by default).

- The pressure transducers: a constant offset per sensor and a first-order bandwidth
  (``pressure_offset_pa``, ``pressure_cutoff_hz``, :func:`read_pressures`). The plants apply
  them to the true chamber pressures before noise and quantisation, in this order:
  bandwidth, offset, noise, quantisation (the transducer's own dynamics and calibration
  error, then the electrical noise and the A/D converter).
- The differentiated velocity (``velocity = "differentiated"``, §4.2.6, §5.4.2,
  :func:`read_velocity`): the backward difference of the *measured* position, averaged over
  ``velocity_average_ticks`` samples and low-passed at ``velocity_cutoff_hz``. The plants feed
  it every position reading ``measure()`` returns and hand its output to the controller side
  as ``Measurement.v_m_per_s`` and ``ControlState.q_dot``.

Their parameters and state are the arrays of a :class:`Sensing` record, and the functions are
numba's ``register_jitable``: plain Python in the plants' Python ``measure``, machine code in
the compiled ticks (pneuarm.sim.compiled), on the same state and the same random stream (a
``numpy.random.Generator``, which numba draws from exactly as numpy does), so a noisy run is
the same bit for bit whichever ticks are compiled (tests/test_sensing.py).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba.core import types
from numba.extending import overload, register_jitable

from pneuarm.dispatch import generic
from pneuarm.params import SensorParams
from pneuarm.signals import Y_F, Y_FI, Y_PA, Y_PB, Y_V, Y_X, Measurement

# Sensing.par: the SensorParams figures the measurements use
(S_POSITION_NOISE, S_PRESSURE_NOISE, S_FORCE_NOISE, S_POSITION_QUANTUM, S_PRESSURE_QUANTUM,
 S_PRESSURE_OFFSET, S_PRESSURE_CUTOFF, S_VELOCITY, S_VELOCITY_CUTOFF) = range(9)
S_SIZE = 9


class Sensing(NamedTuple):
    """A plant's sensors: the figures (``par``, ``S_*``), the pressure transducers' offsets,
    filter outputs and last read times, the differentiated velocity's last readings (a ring
    of (t, x) per axis: ``ring_n`` = count, next slot) and its output ``v``."""

    par: np.ndarray
    offset: np.ndarray  # (n, 2) Pa
    filt: np.ndarray  # (n, 2) Pa
    t_last: np.ndarray  # (n,) s
    ring_t: np.ndarray  # (n, velocity_average_ticks + 1) s
    ring_x: np.ndarray  # (n, velocity_average_ticks + 1) m or rad
    ring_n: np.ndarray  # (n, 2) int64
    v: np.ndarray  # (n,) m/s or rad/s


def make_sensing(sensors: SensorParams, n_axes: int) -> Sensing:
    """The ``Sensing`` record of ``n_axes`` axes with the figures of ``sensors``."""
    s = sensors
    par = np.zeros(S_SIZE)
    par[:] = (s.position_noise_m, s.pressure_noise_pa, s.force_noise_n, s.position_quantum_m,
              s.pressure_quantum_pa, s.pressure_offset_pa, s.pressure_cutoff_hz,
              s.velocity == "differentiated", s.velocity_cutoff_hz)
    m = s.velocity_average_ticks + 1
    return Sensing(par, np.zeros((n_axes, 2)), np.zeros((n_axes, 2)), np.zeros(n_axes),
                   np.zeros((n_axes, m)), np.zeros((n_axes, m)), np.zeros((n_axes, 2), np.int64),
                   np.zeros(n_axes))


def is_ideal(s: Sensing, force_sensor: bool = True) -> bool:
    """No noise, quantisation, transducer dynamics or differentiated velocity (of a force
    sensor too, if the plant has one)."""
    par = s.par.copy()
    if not force_sensor:
        par[S_FORCE_NOISE] = 0.0
    return not par.any()


def pressure_transducers(s: Sensing) -> bool:
    """Whether the pressure readings pass the transducers' offsets or bandwidth."""
    return bool(s.par[S_PRESSURE_OFFSET] or s.par[S_PRESSURE_CUTOFF])


def differentiated(s: Sensing) -> bool:
    """Whether the velocity is the differentiated measured position."""
    return bool(s.par[S_VELOCITY])


def reset_sensing(s: Sensing, rng: np.random.Generator, p_true: np.ndarray, t_s: float) -> None:
    """A run's start: offsets drawn from ``rng`` (only if enabled), filters at the true
    pressures ``p_true`` (n, 2), the velocity's readings forgotten (its next reading starts
    the difference: velocity 0)."""
    if s.par[S_PRESSURE_OFFSET]:
        s.offset[:] = s.par[S_PRESSURE_OFFSET] * rng.standard_normal(s.offset.shape)
    s.filt[:] = np.asarray(p_true, float).reshape(s.filt.shape)
    s.t_last[:] = t_s
    s.ring_n[:] = 0
    s.v[:] = 0.0


@register_jitable
def read_pressures(s, axis, t_s, p_a_pa, p_b_pa):
    """The two transducer readings of ``axis`` at ``t_s``: the first-order lag stepped by the
    time since the last read (exact under a zero-order hold of the input), then the offset."""
    y = s.filt[axis]
    cutoff = s.par[S_PRESSURE_CUTOFF]
    if cutoff:
        dt = t_s - s.t_last[axis]
        alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * dt) if dt > 0.0 else 0.0
        y[0] += alpha * (p_a_pa - y[0])
        y[1] += alpha * (p_b_pa - y[1])
    else:
        y[0], y[1] = p_a_pa, p_b_pa
    s.t_last[axis] = t_s
    off = s.offset[axis]
    return y[0] + off[0], y[1] + off[1]


@register_jitable
def read_velocity(s, axis, t_s, x):
    """The velocity of ``axis`` after the measured position ``x`` at ``t_s`` (§4.2.6).

    The raw velocity is the backward difference over the last n = ``velocity_average_ticks``
    readings, (x_k - x_{k-n}) / (t_k - t_{k-n}) (fewer at the start, 0 at the first reading:
    the plants start at rest), then the first-order low-pass
    y_k = y_{k-1} + (1 - exp(-2 pi f_c (t_k - t_{k-1}))) (raw_k - y_{k-1}) if f_c > 0.
    A second reading at the same time returns the value already computed.
    """
    ring_t, ring_x = s.ring_t[axis], s.ring_x[axis]
    m = ring_t.shape[0]
    count, nxt = s.ring_n[axis, 0], s.ring_n[axis, 1]
    last = (nxt - 1) % m
    if count and t_s == ring_t[last]:
        return s.v[axis]
    t_prev = ring_t[last] if count else t_s
    ring_t[nxt], ring_x[nxt] = t_s, x
    nxt = (nxt + 1) % m
    count = min(count + 1, m)
    s.ring_n[axis, 0], s.ring_n[axis, 1] = count, nxt
    oldest = (nxt - count) % m
    t0, x0 = ring_t[oldest], ring_x[oldest]
    raw = (x - x0) / (t_s - t0) if t_s > t0 else 0.0
    cutoff = s.par[S_VELOCITY_CUTOFF]
    if cutoff and count > 1:
        alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * (t_s - t_prev))
        s.v[axis] += alpha * (raw - s.v[axis])
    else:
        s.v[axis] = raw
    return s.v[axis]


def gauss(rng) -> float:
    """A standard normal draw from ``rng`` (in compiled code: 0 where the run has no random
    stream, ``rng`` None: ideal sensors draw nothing)."""
    return rng.standard_normal()


@overload(gauss, jit_options={"cache": True})
def _gauss(rng):
    if isinstance(rng, types.NoneType):
        return lambda rng: 0.0
    return lambda rng: rng.standard_normal()


@register_jitable
def noisy_pressures(s, rng, p_a_pa, p_b_pa):
    """The electrical noise and the A/D step on two pressure readings (in that order)."""
    if s.par[S_PRESSURE_NOISE]:
        p_a_pa += s.par[S_PRESSURE_NOISE] * gauss(rng)
        p_b_pa += s.par[S_PRESSURE_NOISE] * gauss(rng)
    q = s.par[S_PRESSURE_QUANTUM]
    if q:
        p_a_pa, p_b_pa = q * round(p_a_pa / q), q * round(p_b_pa / q)
    return p_a_pa, p_b_pa


@register_jitable
def noisy_position(s, rng, x, stroke_per_unit):
    """The position noise (a stroke noise, through ``stroke_per_unit``: the moment arm on a
    joint, 1 on a piston axis) on a position reading."""
    if s.par[S_POSITION_NOISE]:
        x += s.par[S_POSITION_NOISE] / abs(stroke_per_unit) * gauss(rng)
    return x


@register_jitable
def put_measurement(y, x, p_a_pa, p_b_pa, f_interaction_n, v) -> None:
    """An axis's measurement into its row of ``y`` (pneuarm.signals ``Y_X .. Y_F``; the
    effort ``Y_F`` NaN: an adapter sets it)."""
    y[Y_X], y[Y_PA], y[Y_PB], y[Y_FI], y[Y_V], y[Y_F] = (x, p_a_pa, p_b_pa, f_interaction_n, v,
                                                         math.nan)


def measurements(t_s: float, y: np.ndarray) -> list[Measurement]:
    """The ``Measurement`` of each row of ``y`` at ``t_s``."""
    return [Measurement(t_s, row[Y_X], row[Y_PA], row[Y_PB], row[Y_FI], row[Y_V])
            for row in y.tolist()]


measure_axes = generic("measure_axes", ("sensing", "kernel", "t", "rng", "y"))
"""``measure_axes(sensing, kernel, t, rng, y)``: every axis's measurement at ``t`` into its
row of ``y`` (``put_measurement``), a plant's ``measure`` in compiled code, on its sensing
record (a ``Sensing`` and the plant's addresses), its kernel record and the run's random
stream (None: ideal sensors)."""
