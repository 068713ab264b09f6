"""Pressure-sensor realism shared by the plants: a constant offset per sensor and a first-order
bandwidth (``SensorParams.pressure_offset_pa``, ``pressure_cutoff_hz``; both off by default).

The plants apply them to the true chamber pressures before noise and quantisation, in this
order: bandwidth, offset, noise, quantisation (the transducer's own dynamics and calibration
error, then the electrical noise and the A/D converter).
"""

from __future__ import annotations

import math

import numpy as np

from pneuarm.params import SensorParams


class PressureSensors:
    """The pressure transducers of ``n_axes`` cylinders (two chambers each)."""

    def __init__(self, sensors: SensorParams, n_axes: int) -> None:
        self.offset_std_pa = sensors.pressure_offset_pa
        self.cutoff_hz = sensors.pressure_cutoff_hz
        self.active = bool(self.offset_std_pa or self.cutoff_hz)
        self.offset = np.zeros((n_axes, 2))
        self.y = np.zeros((n_axes, 2))
        self.t_last = np.zeros(n_axes)

    def reset(self, rng: np.random.Generator, p_true: np.ndarray, t_s: float = 0.0) -> None:
        """Offsets drawn from ``rng`` (only if enabled), filters at the true pressures (n, 2)."""
        if self.offset_std_pa:
            self.offset = self.offset_std_pa * rng.standard_normal(self.offset.shape)
        self.y = np.array(p_true, float).reshape(self.offset.shape)
        self.t_last[:] = t_s

    def read(self, axis: int, t_s: float, p_a_pa: float, p_b_pa: float) -> tuple[float, float]:
        """The two readings of ``axis`` at time ``t_s`` (the filter steps by the time since the
        last read: exact for a first-order lag under a zero-order hold of the input)."""
        y = self.y[axis]
        if self.cutoff_hz:
            dt = t_s - self.t_last[axis]
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt) if dt > 0.0 else 0.0
            y[0] += alpha * (p_a_pa - y[0])
            y[1] += alpha * (p_b_pa - y[1])
        else:
            y[0], y[1] = p_a_pa, p_b_pa
        self.t_last[axis] = t_s
        off = self.offset[axis]
        return y[0] + off[0], y[1] + off[1]
