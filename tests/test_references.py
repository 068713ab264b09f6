"""The compiled references (``kernel_spec``, ``spec_samples``, ``spec_derivatives``) against
the Python ones, bit for bit, on random and edge times; the Sum reference; bad input."""

import math

import numpy as np
import pytest
from numba import njit

from pneuarm.bench.mpc import bench_reference
from pneuarm.references import (
    Chirp,
    Constant,
    Sine,
    Steps,
    Sum,
    kernel_spec,
    spec_derivatives,
    spec_samples,
)

REFS = {
    "constant": Constant(0.021),
    "sine": Sine(0.022, 0.008, 1.0),
    "sine-late": Sine(-0.01, 0.003, 2.7, 0.35),
    "sine-zero-bias": Sine(-0.0, 0.003, 2.7),
    "chirp": Chirp(0.02, 0.005, 0.3, 7.0, 2.0, 0.4),
    "chirp-down": Chirp(-0.0, -0.005, 5.0, 0.5, 1.3),
    "steps": Steps((0.0, 0.004, -0.002, 0.004), 0.3),
    "steps-one": Steps([5.0], 0.1),
    "sum-nested": Sum((Sine(0.022, 0.008, 1.0, 0.1),
                       Sum((Steps((0.0, 0.004, 0.001), 0.7), Chirp(0.0, 0.001, 1.0, 3.0, 1.0, 0.2))),
                       Constant(-0.003))),
    "bench": bench_reference(3.0),
}
# numpy warns casting t // period at |t| = 1e20 (beyond int64) to an index: that case is tested
pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered in cast")
HORIZON_S = 0.01 * np.arange(-1, 18)  # the MPC's samples at steps -1..N+2 (N = 15)


def _edges(ref) -> list[float]:
    """Times at the switches of ``ref``: exactly on them and one ulp either side."""
    parts = ref.parts if isinstance(ref, Sum) else (ref,)
    at = [0.0, -0.0, 1e20, -1e20]
    for p in parts:
        if isinstance(p, Sine):
            at += [p.t0_s, p.t0_s - 1.0]
        elif isinstance(p, Chirp):
            at += [p.t0_s, p.t0_s + p.duration_s, p.t0_s + 2 * p.duration_s]
        elif isinstance(p, Steps):
            at += [k * p.period_s for k in range(-2, len(p.levels_v) + 2)]
    return [x for a in at for x in (a, np.nextafter(a, -np.inf), np.nextafter(a, np.inf))]


def _times(ref, rng) -> np.ndarray:
    return np.r_[rng.uniform(-1.0, 4.0, 4000), _edges(ref)]


def _bits(x) -> np.ndarray:
    return np.asarray(x, np.float64).view(np.uint64)  # -0.0 and 0.0 differ here


def _samples(spec, t, offsets):
    out = np.empty_like(offsets)
    spec_samples(spec, t, offsets, out)
    return out


@pytest.mark.parametrize("name", list(REFS))
def test_samples_are_the_python_ones_bit_for_bit(name):
    """spec_samples equals ref(np.add(offsets, t)) exactly: the MPC's horizon at random and
    edge times, and 20 000 random offsets about a few times."""
    ref, rng = REFS[name], np.random.default_rng(14)
    spec = kernel_spec(ref)
    for t in _times(ref, rng)[::4]:
        np.testing.assert_array_equal(_bits(_samples(spec, t, HORIZON_S)),
                                      _bits(ref(np.add(HORIZON_S, t))))
    for t in (0.0, 0.37, 2.5):
        offsets = np.r_[rng.uniform(-1.0, 4.0, 20000), np.asarray(_edges(ref)) - t]
        np.testing.assert_array_equal(_bits(_samples(spec, t, offsets)),
                                      _bits(ref(np.add(offsets, t))))


@pytest.mark.parametrize("name", list(REFS))
def test_derivatives_are_the_python_ones_bit_for_bit(name):
    """spec_derivatives(spec, t) equals ref.derivatives(t) exactly at 4000 random and the edge
    times (the chirp's phase squares tau with libm's pow there, as Python's float ** 2)."""
    ref, rng = REFS[name], np.random.default_rng(15)
    spec = kernel_spec(ref)
    for t in _times(ref, rng):
        t = float(t)
        assert np.array_equal(_bits(spec_derivatives(spec, t)), _bits(ref.derivatives(t))), t


@pytest.mark.parametrize("name", ["sine", "chirp", "steps", "sum-nested"])
def test_non_finite_times_agree(name):
    """inf, -inf and NaN samples give what numpy gives (NaN where it does); derivatives too,
    except where Python's math.sin raises on inf (the compiled one gives NaN there)."""
    ref = REFS[name]
    spec = kernel_spec(ref)
    t = np.array([np.inf, -np.inf, np.nan])
    with np.errstate(all="ignore"):
        assert np.array_equal(_samples(spec, 0.0, t), ref(t), equal_nan=True)
    for x in t:
        got = spec_derivatives(spec, float(x))
        try:
            with np.errstate(all="ignore"):
                expect = ref.derivatives(float(x))
        except ValueError:  # math domain error
            assert np.isnan(got).any()
            continue
        assert np.array_equal(got, expect, equal_nan=True)


def test_callable_from_a_compiled_kernel():
    """The MPC calls both from its own numba kernel."""

    @njit
    def kernel(spec, t, offsets, out):
        spec_samples(spec, t, offsets, out)
        return spec_derivatives(spec, t)

    ref = REFS["sum-nested"]
    out = np.empty_like(HORIZON_S)
    d = kernel(kernel_spec(ref), 0.55, HORIZON_S, out)
    np.testing.assert_array_equal(out, ref(np.add(HORIZON_S, 0.55)))
    assert d == ref.derivatives(0.55)


def test_spec_layout():
    """[n_terms, kind, n_par, par..., ...]; a nested Sum is one flat list of terms."""
    ref = Sum((Constant(1.5), Sum((Steps((1, 2), 0.5), Sine(0.1, 0.2, 3.0, 0.4)))))
    assert ref.parts == (Constant(1.5), Steps((1, 2), 0.5), Sine(0.1, 0.2, 3.0, 0.4))
    np.testing.assert_array_equal(kernel_spec(ref),
                                  [3, 0, 1, 1.5, 3, 3, 0.5, 1, 2, 1, 4, 0.1, 0.2, 3.0, 0.4])
    np.testing.assert_array_equal(kernel_spec(Chirp(1, 2, 3, 4, 5, 6)), [1, 2, 6, 1, 2, 3, 4, 5, 6])


class _User:
    def __call__(self, t):
        return np.zeros_like(np.asarray(t, float))

    def derivatives(self, t):
        return 0.0, 0.0, 0.0


class _SineSubclass(Sine):
    def __call__(self, t):
        return 2 * super().__call__(t)


@pytest.mark.parametrize("ref", [_User(), _SineSubclass(0.0, 1.0, 1.0), lambda t: t,
                                 Sum((Constant(0.0), _User()))])
def test_no_compiled_form(ref):
    assert kernel_spec(ref) is None


def test_sum_adds_its_parts_in_order():
    """Values and derivatives of a sum: its parts' added left to right."""
    a, b, c = Sine(0.02, 0.01, 1.3, 0.2), Steps((0.0, 0.003), 0.4), Chirp(0.0, 0.002, 1.0, 4.0, 1.0)
    ref = Sum((a, Sum((b, c))))
    t = np.linspace(-0.5, 2.0, 501)
    np.testing.assert_array_equal(ref(t), (a(t) + b(t)) + c(t))
    assert ref(0.7) == (a(0.7) + b(0.7)) + c(0.7)
    for x in t:
        got, parts = ref.derivatives(x), [p.derivatives(x) for p in (a, b, c)]
        assert got == tuple((parts[0][i] + parts[1][i]) + parts[2][i] for i in range(3))


def test_bench_reference_is_the_old_formula():
    """The bench's Sum(Sine, Steps) equals its former closed form 0.022 + 0.008 sin(2 pi t) +
    0.004 (floor(t / 1.5) mod 2) on the bench's grid and its horizon samples at t >= 0, and
    holds the last level after the levels run out (not before the run plus 1 s)."""
    ref = bench_reference(30.0)
    t = np.arange(3000) * 0.01
    t_h = np.add.outer(t, HORIZON_S).ravel()
    t_h = t_h[t_h >= 0]
    for tt in (t, t_h):
        old = 0.022 + 0.008 * np.sin(2 * np.pi * tt) + 0.004 * (np.floor(tt / 1.5) % 2)
        np.testing.assert_array_equal(ref(tt), old)
    w = 2 * math.pi
    for x in t[::7]:
        assert ref.derivatives(x)[1:] == (0.008 * w * math.cos(w * x), -0.008 * w * w * math.sin(w * x))
    assert len(ref.parts[1].levels_v) * 1.5 > 31.0


@pytest.mark.parametrize("make,match", [
    (lambda: Steps((), 0.5), r"Steps.levels_v = \(\): must hold at least one level"),
    (lambda: Steps([1.0, math.nan], 0.5), r"Steps.levels_v\[1\] = nan: must be finite"),
    (lambda: Steps((1.0,), 0.0), r"Steps.period_s = 0.0: must be finite and > 0 s"),
    (lambda: Steps((1.0,), math.inf), r"Steps.period_s = inf"),
    (lambda: Chirp(0.0, 1.0, 1.0, 2.0, 0.0), r"Chirp.duration_s = 0.0: must be > 0 s"),
    (lambda: Chirp(0.0, 1.0, 1.0, 2.0, -1.0), r"Chirp.duration_s = -1.0"),
    (lambda: Chirp(0.0, 1.0, math.nan, 2.0, 1.0), r"Chirp.f0_hz = nan: must be finite"),
    (lambda: Sine(0.0, math.inf, 1.0), r"Sine.amplitude_m = inf: must be finite"),
    (lambda: Sine(0.0, 1.0, 1.0, -math.inf), r"Sine.t0_s = -inf: must be finite"),
    (lambda: Constant(math.nan), r"Constant.value_m = nan: must be finite"),
    (lambda: Sum(()), r"Sum.parts = \(\): must hold at least one reference"),
    (lambda: Sum((Constant(0.0), 3.0)), r"Sum.parts\[1\] = 3.0: must be a reference"),
    (lambda: Sum((lambda t: t,)), r"Sum.parts\[0\] = .*must be a reference"),
])
def test_bad_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()
