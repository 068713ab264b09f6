"""Position references: sines, chirps, set points, steps, their sums and smooth transitions.

Every reference is vectorised (``ref(t_array)``) so that a predictive controller can read it
over its horizon, and gives analytic derivatives for controllers that need them. The built-in
kinds (and their sums) also have a compiled form: ``kernel_spec(ref)`` encodes one as a flat
float64 array, which ``spec_samples`` and ``spec_derivatives`` evaluate inside numba kernels
bit for bit as ``ref(t_array)`` and ``ref.derivatives(t)`` do.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

_INT64_END = 9223372036854775808.0  # 2**63: numpy's float -> int cast is INT64_MIN from here


def _check_finite(ref) -> None:
    """ValueError naming the first non-finite numeric field of the dataclass ``ref``."""
    for f in fields(ref):
        value = getattr(ref, f.name)
        if isinstance(value, numbers.Real) and not math.isfinite(value):
            raise ValueError(f"{type(ref).__name__}.{f.name} = {value!r}: must be finite")


@dataclass(frozen=True)
class Constant:
    """A set point."""

    value_m: float

    def __post_init__(self) -> None:
        _check_finite(self)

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

    def __post_init__(self) -> None:
        _check_finite(self)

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

    def __post_init__(self) -> None:
        _check_finite(self)
        if not self.duration_s > 0:
            raise ValueError(f"Chirp.duration_s = {self.duration_s!r}: must be > 0 s")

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
    """Piecewise-constant levels, each held for ``period_s`` (e.g. open-loop voltages, or
    positions); the first level before t = 0, the last one after the last period."""

    levels_v: tuple[float, ...] | list[float]
    period_s: float

    def __post_init__(self) -> None:
        if len(self.levels_v) == 0:
            raise ValueError(f"Steps.levels_v = {self.levels_v!r}: must hold at least one level")
        for i, v in enumerate(self.levels_v):
            if not math.isfinite(v):
                raise ValueError(f"Steps.levels_v[{i}] = {v!r}: must be finite")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"Steps.period_s = {self.period_s!r}: must be finite and > 0 s")
        levels = np.array(self.levels_v, float)
        levels.flags.writeable = False
        object.__setattr__(self, "_levels", levels)

    def __call__(self, t):
        if not np.ndim(t):
            return self._level(float(t))
        idx = (np.asarray(t, float) // self.period_s).astype(int)
        return self._levels[np.minimum(np.maximum(idx, 0), len(self._levels) - 1)]  # np.clip, faster

    def _level(self, t: float) -> float:
        """The scalar call without numpy's overhead: Python's float // is numpy's floor
        division, and an index numpy's int cast makes INT64_MIN (NaN, beyond 2**63) clips to 0."""
        q = t // self.period_s
        i = min(int(q), len(self._levels) - 1) if 0.0 <= q < _INT64_END else 0
        return float(self._levels[i])

    def derivatives(self, t: float) -> tuple[float, float, float]:
        return self._level(float(t)), 0.0, 0.0


@dataclass(frozen=True)
class Sum:
    """The parts' values (and derivatives) added in order, e.g. a sine plus level steps.

    Nested sums are flattened on construction: ``Sum((a, Sum((b, c))))`` is ``a + b + c``
    added left to right (so the compiled form adds in the same order).
    """

    parts: tuple

    def __post_init__(self) -> None:
        flat = []
        for i, p in enumerate(self.parts):
            if isinstance(p, Sum):
                flat.extend(p.parts)
            elif callable(p) and callable(getattr(p, "derivatives", None)):
                flat.append(p)
            else:
                raise ValueError(f"Sum.parts[{i}] = {p!r}: must be a reference (callable, "
                                 f"with derivatives(t))")
        if not flat:
            raise ValueError(f"Sum.parts = {self.parts!r}: must hold at least one reference")
        object.__setattr__(self, "parts", tuple(flat))

    def __call__(self, t):
        out = self.parts[0](t)
        for p in self.parts[1:]:
            out = out + p(t)
        return out

    def derivatives(self, t: float) -> tuple[float, float, float]:
        r, rd, rdd = self.parts[0].derivatives(t)
        for p in self.parts[1:]:
            a, ad, add = p.derivatives(t)
            r, rd, rdd = r + a, rd + ad, rdd + add
        return r, rd, rdd


# --------------------------------------------------------------------------------------------
# compiled form: [n_terms, kind_0, n_par_0, par_0..., kind_1, n_par_1, par_1..., ...]
#   CONSTANT: value_m | SINE: bias_m, amplitude_m, freq_hz, t0_s
#   CHIRP: bias_m, amplitude_m, f0_hz, f1_hz, duration_s, t0_s | STEPS: period_s, levels...
# --------------------------------------------------------------------------------------------
CONSTANT, SINE, CHIRP, STEPS = 0, 1, 2, 3


def _term(ref) -> list[float] | None:
    """[kind, n_par, par...] of one reference, None if it has no compiled form."""
    kind = type(ref)  # exact types: a subclass may evaluate differently
    if kind is Constant:
        k, par = CONSTANT, [ref.value_m]
    elif kind is Sine:
        k, par = SINE, [ref.bias_m, ref.amplitude_m, ref.freq_hz, ref.t0_s]
    elif kind is Chirp:
        k, par = CHIRP, [ref.bias_m, ref.amplitude_m, ref.f0_hz, ref.f1_hz, ref.duration_s,
                         ref.t0_s]
    elif kind is Steps:
        k, par = STEPS, [ref.period_s, *ref.levels_v]
    else:
        return None
    return [k, len(par), *par]


def kernel_spec(ref) -> np.ndarray | None:
    """The flat float64 program of ``ref`` for ``spec_samples``/``spec_derivatives``, or None
    if ``ref`` (or a part of a ``Sum``) is not a built-in kind."""
    parts = ref.parts if type(ref) is Sum else (ref,)
    out = [float(len(parts))]
    for p in parts:
        term = _term(p)
        if term is None:
            return None
        out += term
    return np.array(out, dtype=np.float64)


@njit(cache=True)
def _chirp_phase(f0, rate, tau, tau_sq):
    return 2.0 * math.pi * (f0 * tau + 0.5 * rate * tau_sq)  # as Chirp._phase


@njit(cache=True)
def _value(spec, kind, k, t, two):
    """One term's ``__call__`` at time t (parameters from spec[k]): on an array if ``two`` is
    0, else on a scalar (whose tau**2 is libm's pow(tau, two), see spec_derivatives)."""
    if kind == CONSTANT:
        return spec[k]
    if kind == SINE:
        d = t - spec[k + 3]
        tt = d if (d > 0.0 or d != d) else 0.0  # np.maximum(d, 0.0): +0.0 for -0.0, NaN kept
        return spec[k] + spec[k + 1] * math.sin(2.0 * math.pi * spec[k + 2] * tt)
    if kind == CHIRP:
        f0, f1, dur, t0 = spec[k + 2], spec[k + 3], spec[k + 4], spec[k + 5]
        d = t - t0
        tau = 0.0 if d < 0.0 else d  # np.clip: -0.0 and NaN kept
        tau = dur if tau > dur else tau
        active = 1.0 if (t >= t0 and t <= t0 + dur) else 0.0
        tau_sq = tau * tau if two == 0.0 else tau ** two  # an array's tau**2 is tau * tau
        ph = _chirp_phase(f0, (f1 - f0) / dur, tau, tau_sq)
        return spec[k] + active * spec[k + 1] * math.sin(ph)
    # STEPS: levels[clip(int(t // period), 0, n - 1)], numpy's cast of NaN/out of range -> 0
    q = t // spec[k]
    i = 0
    if q >= 0.0 and q < _INT64_END:
        i = min(int(q), int(spec[k - 1]) - 2)
    return spec[k + 1 + i]


@njit(cache=True)
def spec_samples(spec, t, t_offsets, out):
    """out[j] = the reference at ``t_offsets[j] + t`` (as ``ref(np.add(t_offsets, t))``)."""
    k = 1
    for m in range(int(spec[0])):
        kind, n_par = int(spec[k]), int(spec[k + 1])
        for j in range(t_offsets.size):
            v = _value(spec, kind, k + 2, t_offsets[j] + t, 0.0)
            out[j] = v if m == 0 else out[j] + v
        k += 2 + n_par


@njit(cache=True)
def spec_derivatives(spec, t):
    """(r, rd, rdd) at t, as ``ref.derivatives(t)``."""
    # Python's float ** 2 (in Chirp.derivatives) is libm's pow, which differs from tau * tau
    # in the last bit for ~0.1 % of tau; an exponent known only at run time (2.0 exactly,
    # spec[0] is finite) keeps LLVM from folding pow(tau, 2.0) into tau * tau
    two = 2.0 + 0.0 * spec[0]
    r = rd = rdd = 0.0
    k = 1
    for m in range(int(spec[0])):
        kind, n_par = int(spec[k]), int(spec[k + 1])
        p = k + 2
        a = ad = add = 0.0
        if kind == CONSTANT or kind == STEPS:
            a = _value(spec, kind, p, t, two)
        elif kind == SINE:
            bias, amp, t0 = spec[p], spec[p + 1], spec[p + 3]
            a = bias
            if not t < t0:
                w = 2.0 * math.pi * spec[p + 2]
                ph = w * (t - t0)
                a, ad, add = (bias + amp * math.sin(ph), amp * w * math.cos(ph),
                              -amp * w * w * math.sin(ph))
        else:  # CHIRP
            bias, amp, f0, f1, dur, t0 = (spec[p], spec[p + 1], spec[p + 2], spec[p + 3],
                                          spec[p + 4], spec[p + 5])
            tau = t - t0
            if tau < 0 or tau > dur:  # float(self(t))
                a = _value(spec, kind, p, t, two)
            else:
                rate = (f1 - f0) / dur
                w = 2.0 * math.pi * (f0 + rate * tau)
                ph = _chirp_phase(f0, rate, tau, tau ** two)
                a, ad, add = (bias + amp * math.sin(ph), amp * w * math.cos(ph),
                              -amp * w * w * math.sin(ph) + amp * 2.0 * math.pi * rate * math.cos(ph))
        if m == 0:
            r, rd, rdd = a, ad, add
        else:
            r, rd, rdd = r + a, rd + ad, rdd + add
        k += 2 + n_par
    return r, rd, rdd
