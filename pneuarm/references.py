"""Position references: sines, chirps, set points, steps, ramps, moves, their sums.

Every reference is vectorised (``ref(t_array)``) so that a predictive controller can read it
over its horizon, and gives analytic derivatives for controllers that need them. The built-in
kinds (and their sums) also have a compiled form: ``kernel_spec(ref)`` encodes one as a flat
float64 array, which ``spec_samples`` and ``spec_derivatives`` evaluate inside numba kernels
bit for bit as ``ref(t_array)`` and ``ref.derivatives(t)`` do.

What each kind guarantees (``derivatives`` gives r, r_dot, r_ddot):

========== ====================================================================================
Constant   constant: every derivative 0
Sine       C-infinity after ``t0_s``; at ``t0_s`` the velocity steps from 0 (unless t0_s = 0)
Chirp      C-infinity inside its window; position steps to ``bias`` at both ends
Steps      piecewise constant (jumps; derivatives 0)
Ramp       continuous position; the velocity steps at both corners; r_ddot 0 (the steps are
           not in it)
Move       C2: position, velocity and acceleration continuous, velocity and acceleration 0 at
           both ends (minimum-jerk quintic); the jerk steps at the ends
SetPoints  with ``rise_s = 0``: jumps (as Steps); with ``rise_s > 0``: each change a Move of
           ``rise_s`` (C2)
========== ====================================================================================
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
        if type(t) is float:  # one time: numpy's sine (its values), without the arrays' cost
            return float(self.bias_m + self.amplitude_m
                         * np.sin(2 * np.pi * self.freq_hz * max(t - self.t0_s, 0.0)))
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


def min_jerk(s):
    """The minimum-jerk quintic p(s) = 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] (p(0) = 0,
    p(1) = 1, p' and p'' 0 at both ends); Horner's form, as the compiled one."""
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _min_jerk_rates(s: float) -> tuple[float, float]:
    """(p'(s), p''(s)) of :func:`min_jerk`."""
    return 30.0 * s * s * (1.0 - s) * (1.0 - s), 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)


@dataclass(frozen=True)
class _Transition:
    """``from_m`` until ``t0_s``, then along a profile p(s) (s = 0 -> 1 over ``duration_s``)
    to ``to_m``, held after."""

    from_m: float
    to_m: float
    t0_s: float
    duration_s: float

    def __post_init__(self) -> None:
        _check_finite(self)
        if not self.duration_s > 0:
            raise ValueError(f"{type(self).__name__}.duration_s = {self.duration_s!r}: must be > 0 s")

    @staticmethod
    def _profile(s):
        """(p, p', p'') at s."""
        raise NotImplementedError

    def __call__(self, t):
        tt = np.asarray(t, float)
        a, b, t0 = self.from_m, self.to_m, self.t0_s
        t1 = t0 + self.duration_s
        moving = ~((tt <= t0) | (tt >= t1))  # NaN: moving, as the compiled branches
        s = np.where(moving, (tt - t0) / self.duration_s, 0.0)
        out = np.where(tt <= t0, a, np.where(tt >= t1, b, a + (b - a) * self._profile(s)[0]))
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        a, b, t0, dur = self.from_m, self.to_m, self.t0_s, self.duration_s
        if t <= t0:
            return a, 0.0, 0.0
        if t >= t0 + dur:
            return b, 0.0, 0.0
        p, dp, ddp = self._profile((t - t0) / dur)
        return a + (b - a) * p, (b - a) * dp / dur, (b - a) * ddp / (dur * dur)


@dataclass(frozen=True)
class Ramp(_Transition):
    """``from_m`` until ``t0_s``, then at constant speed to ``to_m`` over ``duration_s``, held
    after. Continuous position; its velocity steps at both corners (r_ddot is 0: a controller
    that feeds the acceleration forward does not see the steps)."""

    @staticmethod
    def _profile(s):
        return s, 1.0, 0.0


@dataclass(frozen=True)
class Move(_Transition):
    """``from_m`` until ``t0_s``, then a minimum-jerk move to ``to_m`` over ``duration_s``
    (:func:`min_jerk`), held after: C2, at rest at both ends; its peak speed is 1.875 (to -
    from) / duration_s, its peak acceleration 5.77 (to - from) / duration_s^2."""

    @staticmethod
    def _profile(s):
        return min_jerk(s), *_min_jerk_rates(s)


@dataclass(frozen=True)
class SetPoints:
    """Set points ``values_m[i]`` from ``times_s[i]`` on (the first also before); with
    ``rise_s > 0`` each change is a minimum-jerk move over ``rise_s`` from its time (C2, as
    :class:`Move`), with ``rise_s = 0`` a jump. ``times_s`` increase, and a move ends before
    the next begins."""

    times_s: tuple[float, ...] | list[float]
    values_m: tuple[float, ...] | list[float]
    rise_s: float = 0.0

    def __post_init__(self) -> None:
        name = type(self).__name__
        times, values = tuple(float(x) for x in self.times_s), tuple(float(x) for x in self.values_m)
        if not times or len(times) != len(values):
            raise ValueError(f"{name}.times_s = {self.times_s!r}, values_m = {self.values_m!r}: "
                             "must hold as many times as values, at least one")
        for what, seq in (("times_s", times), ("values_m", values)):
            for i, v in enumerate(seq):
                if not math.isfinite(v):
                    raise ValueError(f"{name}.{what}[{i}] = {v!r}: must be finite")
        if not (math.isfinite(self.rise_s) and self.rise_s >= 0):
            raise ValueError(f"{name}.rise_s = {self.rise_s!r}: must be finite and >= 0 s")
        for i in range(1, len(times)):
            if not times[i] > times[i - 1]:
                raise ValueError(f"{name}.times_s[{i}] = {times[i]!r}: must exceed times_s[{i - 1}] = "
                                 f"{times[i - 1]!r}")
            if i >= 2 and times[i - 1] + self.rise_s > times[i]:
                raise ValueError(f"{name}.times_s[{i}] = {times[i]!r}: the move from times_s[{i - 1}] "
                                 f"= {times[i - 1]!r} lasts rise_s = {self.rise_s!r} s and must end first")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "values_m", values)
        for attr, seq in (("_times", times), ("_values", values)):
            arr = np.array(seq, float)
            arr.flags.writeable = False
            object.__setattr__(self, attr, arr)

    def _index(self, t: float) -> int:
        return sum(1 for tk in self.times_s[1:] if t >= tk)  # NaN: 0, as the compiled count

    def __call__(self, t):
        tt = np.asarray(t, float)
        idx = np.zeros(tt.shape, np.intp)
        for tk in self.times_s[1:]:
            idx += tt >= tk
        out = self._values[idx]
        if self.rise_s > 0:
            start, prev = self._times[idx], self._values[np.maximum(idx - 1, 0)]
            moving = (idx > 0) & (tt < start + self.rise_s)
            s = np.where(moving, (tt - start) / self.rise_s, 0.0)
            out = np.where(moving, prev + (out - prev) * min_jerk(s), out)
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        i = self._index(t)
        b, rise = self.values_m[i], self.rise_s
        if rise > 0 and i > 0 and t < self.times_s[i] + rise:
            a, s = self.values_m[i - 1], (t - self.times_s[i]) / rise
            dp, ddp = _min_jerk_rates(s)
            return a + (b - a) * min_jerk(s), (b - a) * dp / rise, (b - a) * ddp / (rise * rise)
        return b, 0.0, 0.0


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
#   RAMP, MOVE: from_m, to_m, t0_s, duration_s | SETPOINTS: rise_s, n, times..., values...
# --------------------------------------------------------------------------------------------
CONSTANT, SINE, CHIRP, STEPS, RAMP, MOVE, SETPOINTS = 0, 1, 2, 3, 4, 5, 6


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
    elif kind is Ramp or kind is Move:
        k, par = RAMP if kind is Ramp else MOVE, [ref.from_m, ref.to_m, ref.t0_s, ref.duration_s]
    elif kind is SetPoints:
        k, par = SETPOINTS, [ref.rise_s, len(ref.times_s), *ref.times_s, *ref.values_m]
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
def _min_jerk(s):
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))  # as min_jerk


@njit(cache=True)
def _min_jerk_rates_c(s):
    return 30.0 * s * s * (1.0 - s) * (1.0 - s), 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s)


@njit(cache=True)
def _setpoint(spec, k, t):
    """(index of the set point in force at t, rise_s, the times' and values' offsets)."""
    n = int(spec[k + 1])
    times, values = k + 2, k + 2 + n
    i = 0
    for m in range(1, n):
        if t >= spec[times + m]:  # a count (NaN: 0), as SetPoints
            i += 1
    return i, spec[k], times, values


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
    if kind == RAMP or kind == MOVE:
        a, b, t0, dur = spec[k], spec[k + 1], spec[k + 2], spec[k + 3]
        if t <= t0:
            return a
        if t >= t0 + dur:
            return b
        s = (t - t0) / dur
        return a + (b - a) * (s if kind == RAMP else _min_jerk(s))
    if kind == SETPOINTS:
        i, rise, times, values = _setpoint(spec, k, t)
        b = spec[values + i]
        if rise > 0 and i > 0 and t < spec[times + i] + rise:
            a = spec[values + i - 1]
            return a + (b - a) * _min_jerk((t - spec[times + i]) / rise)
        return b
    # STEPS: levels[clip(int(t // period), 0, n - 1)], numpy's cast of NaN/out of range -> 0
    q = t // spec[k]
    i = 0
    if q >= 0.0 and q < _INT64_END:
        i = min(int(q), int(spec[k - 1]) - 2)
    return spec[k + 1 + i]


@njit(cache=True)
def _transition_derivatives(spec, kind, k, t):
    """(r, rd, rdd) of a RAMP, MOVE or SETPOINTS term, as their ``derivatives``."""
    if kind == SETPOINTS:
        i, rise, times, values = _setpoint(spec, k, t)
        b = spec[values + i]
        if rise > 0 and i > 0 and t < spec[times + i] + rise:
            a, s = spec[values + i - 1], (t - spec[times + i]) / rise
            dp, ddp = _min_jerk_rates_c(s)
            return a + (b - a) * _min_jerk(s), (b - a) * dp / rise, (b - a) * ddp / (rise * rise)
        return b, 0.0, 0.0
    a, b, t0, dur = spec[k], spec[k + 1], spec[k + 2], spec[k + 3]
    if t <= t0:
        return a, 0.0, 0.0
    if t >= t0 + dur:
        return b, 0.0, 0.0
    s = (t - t0) / dur
    p, dp, ddp = s, 1.0, 0.0  # RAMP
    if kind == MOVE:
        p = _min_jerk(s)
        dp, ddp = _min_jerk_rates_c(s)
    return a + (b - a) * p, (b - a) * dp / dur, (b - a) * ddp / (dur * dur)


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
        elif kind == RAMP or kind == MOVE or kind == SETPOINTS:
            a, ad, add = _transition_derivatives(spec, kind, p, t)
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
