"""The sensors' shared code (pneuarm.plants.sensing): the differentiated velocity and the
pressure transducers equal a plain reference implementation, and the compiled code equals the
Python execution of the same functions bit for bit (the Python and the compiled ticks share
them)."""

import math
from collections import deque

import numpy as np
import pytest
from numba import njit

from pneuarm.params import SensorParams
from pneuarm.plants.sensing import (
    differentiated,
    gauss,
    is_ideal,
    make_sensing,
    noisy_pressures,
    read_pressures,
    read_velocity,
    reset_sensing,
)


def _reference_velocity(n_avg, cutoff_hz, readings):
    """§4.2.6's differentiated velocity written plainly: a deque of the last n + 1 readings,
    the backward difference over them, a first-order low-pass."""
    hist, v, out = deque(maxlen=n_avg + 1), 0.0, []
    for t, x in readings:
        if hist and t == hist[-1][0]:
            out.append(v)
            continue
        t_prev = hist[-1][0] if hist else t
        hist.append((t, x))
        t0, x0 = hist[0]
        raw = (x - x0) / (t - t0) if t > t0 else 0.0
        if cutoff_hz and len(hist) > 1:
            v += (1.0 - math.exp(-2.0 * math.pi * cutoff_hz * (t - t_prev))) * (raw - v)
        else:
            v = raw
        out.append(v)
    return out


@njit
def _velocities(s, axis, times, xs, out):
    for k in range(times.shape[0]):
        out[k] = read_velocity(s, axis, times[k], xs[k])


@njit
def _pressures(s, rng, times, p, out):
    for k in range(times.shape[0]):
        pa, pb = read_pressures(s, 0, times[k], p[k, 0], p[k, 1])
        out[k] = noisy_pressures(s, rng, pa, pb)


@pytest.mark.parametrize(("n_avg", "cutoff_hz"), [(1, 0.0), (4, 0.0), (7, 30.0), (2, 200.0)])
def test_differentiated_velocity_equals_the_reference_in_python_and_compiled(n_avg, cutoff_hz):
    rng = np.random.default_rng(1)
    times = np.round(np.cumsum(rng.choice([1e-3, 1e-3, 2e-3], 300)), 9)
    times[50] = times[49]  # a second reading at the same time
    xs = 0.02 * np.sin(2 * np.pi * times) + 3e-6 * rng.standard_normal(300)
    expected = _reference_velocity(n_avg, cutoff_hz, zip(times.tolist(), xs.tolist()))
    p = SensorParams(velocity="differentiated", velocity_average_ticks=n_avg,
                     velocity_cutoff_hz=cutoff_hz)
    s_py, s_c = make_sensing(p, 2), make_sensing(p, 2)
    got = [read_velocity(s_py, 1, t, x) for t, x in zip(times.tolist(), xs.tolist())]
    compiled = np.zeros(300)
    _velocities(s_c, 1, times, xs, compiled)
    assert got == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert np.array_equal(np.array(got), compiled)  # Python and compiled: the same code
    assert abs(expected[-1] - 0.02 * 2 * np.pi * np.cos(2 * np.pi * times[-1])) < 0.05


def test_transducers_and_noise_compiled_equal_python_on_one_stream():
    """A 160 Hz transducer with offsets, 500 Pa noise and a 210 Pa A/D step: the readings of
    the compiled functions and of their Python execution agree bit for bit, drawing the same
    random numbers from two copies of one seed (numba's Generator draws as numpy's)."""
    p = SensorParams(pressure_cutoff_hz=160.0, pressure_offset_pa=1700.0, pressure_noise_pa=500.0,
                     pressure_quantum_pa=210.0)
    runs = []
    for compiled in (False, True):
        s, rng = make_sensing(p, 1), np.random.default_rng(7)
        reset_sensing(s, rng, np.array([[3e5, 3e5]]), 0.0)
        times = np.arange(1, 201) * 1e-3
        truth = np.column_stack([3e5 + 1e5 * (times > 0.05), np.full(200, 3e5)])
        out = np.zeros((200, 2))
        if compiled:
            _pressures(s, rng, times, truth, out)
        else:
            for k, t in enumerate(times.tolist()):
                pa, pb = read_pressures(s, 0, t, truth[k, 0], truth[k, 1])
                out[k] = noisy_pressures(s, rng, pa, pb)
        runs.append((out, rng.random()))
    (py, next_py), (c, next_c) = runs
    assert np.array_equal(py, c) and next_py == next_c
    assert np.all(np.abs(py / 210.0 - np.round(py / 210.0)) < 1e-9)  # on the A/D's steps
    assert abs(np.mean(py[150:, 0]) - 4e5) < 1700 * 4 + 500  # the step passed the 1 ms lag


def test_ideal_sensors_and_the_stream_free_draw():
    assert is_ideal(make_sensing(SensorParams(), 2))
    assert not is_ideal(make_sensing(SensorParams(force_noise_n=0.1), 1))
    assert is_ideal(make_sensing(SensorParams(force_noise_n=0.1), 1), force_sensor=False)
    assert differentiated(make_sensing(SensorParams(velocity="differentiated"), 1))
    g = np.random.default_rng(3)
    assert gauss(g) == np.random.default_rng(3).standard_normal()
