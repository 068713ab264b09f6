"""Position references: sines, chirps, set points and smooth transitions.

Every reference is vectorised (``ref(t_array)``) so that a predictive controller can read it
over its horizon, and gives analytic derivatives for controllers that need them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Constant:
    """A set point."""

    value_m: float

    def __call__(self, t):
        return np.full_like(np.asarray(t, float), self.value_m) if np.ndim(t) else self.value_m

    def derivatives(self, t: float) -> tuple[float, float, float]:
        return self.value_m, 0.0, 0.0


@dataclass(frozen=True)
class Sine:
    """bias + amplitude sin(2 pi f (t - t0)), starting at t0 (constant bias before)."""

    bias_m: float
    amplitude_m: float
    freq_hz: float
    t0_s: float = 0.0

    def __call__(self, t):
        tt = np.maximum(np.asarray(t, float) - self.t0_s, 0.0)
        out = self.bias_m + self.amplitude_m * np.sin(2 * np.pi * self.freq_hz * tt)
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        if t < self.t0_s:
            return self.bias_m, 0.0, 0.0
        w = 2 * math.pi * self.freq_hz
        ph = w * (t - self.t0_s)
        a = self.amplitude_m
        return self.bias_m + a * math.sin(ph), a * w * math.cos(ph), -a * w * w * math.sin(ph)


@dataclass(frozen=True)
class Chirp:
    """Linear chirp bias + amplitude sin(phi(t)) from f0 to f1 over [t0, t0 + duration]."""

    bias_m: float
    amplitude_m: float
    f0_hz: float
    f1_hz: float
    duration_s: float
    t0_s: float = 0.0

    def _phase(self, tau):
        rate = (self.f1_hz - self.f0_hz) / self.duration_s
        return 2 * np.pi * (self.f0_hz * tau + 0.5 * rate * tau**2)

    def __call__(self, t):
        tau = np.clip(np.asarray(t, float) - self.t0_s, 0.0, self.duration_s)
        active = (np.asarray(t, float) >= self.t0_s) & (np.asarray(t, float) <= self.t0_s + self.duration_s)
        out = self.bias_m + active * self.amplitude_m * np.sin(self._phase(tau))
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        tau = t - self.t0_s
        if tau < 0 or tau > self.duration_s:
            return float(self(t)), 0.0, 0.0
        rate = (self.f1_hz - self.f0_hz) / self.duration_s
        w = 2 * math.pi * (self.f0_hz + rate * tau)
        ph = float(self._phase(tau))
        a = self.amplitude_m
        return (self.bias_m + a * math.sin(ph), a * w * math.cos(ph),
                -a * w * w * math.sin(ph) + a * 2 * math.pi * rate * math.cos(ph))


def smooth_step(t, t_start: float, t_rise: float):
    """0 -> 1 over [t_start, t_start + t_rise] with a square-acceleration (bang-bang) profile.

    The §4.1.4 disturbance profile: constant acceleration for the first half of the rise, the
    opposite for the second; continuous position and velocity.
    """
    s = np.clip((np.asarray(t, float) - t_start) / t_rise, 0.0, 1.0)
    out = np.where(s < 0.5, 2 * s**2, 1 - 2 * (1 - s) ** 2)
    return out if np.ndim(t) else float(out)


@dataclass(frozen=True)
class Steps:
    """Piecewise-constant levels, each held for ``period_s`` (e.g. open-loop voltages)."""

    levels_v: tuple[float, ...] | list[float]
    period_s: float

    def __call__(self, t):
        idx = np.clip((np.asarray(t, float) // self.period_s).astype(int), 0, len(self.levels_v) - 1)
        out = np.asarray(self.levels_v, float)[idx]
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        return float(self(t)), 0.0, 0.0

