"""The compiled-step protocol (pneuarm.control.base): a controller defined here, outside the
package, with a numba step registered for its record type, runs inside the compiled ticks and
equals its own Python step bit for bit, with no edit to the loop or the runner."""

from typing import ClassVar, NamedTuple

import numpy as np
import pytest
from numba import njit

import pneuarm.sim.loop as loop_module
from pneuarm.control.base import D_FF, D_STEP, D_T, CompiledStep, Controller, compiled_step
from pneuarm.control.pid import PositionPIDParams
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.references import Sine
from pneuarm.signals import Y_CMD, Y_F, Y_PA, Y_R, Y_RD, Y_X, Measurement, PlantInfo, Reference
from pneuarm.sim.adapters import JointAdapter
from pneuarm.sim.loop import AxisLoop, run_loop


class PDData(NamedTuple):
    gains: np.ndarray  # kp (N/m or N m/rad), kd (N s/m or N m s/rad), a pressure weight
    last: np.ndarray  # the last error and the last measured effort


@compiled_step.register(PDData)
@njit(cache=True)
def pd_step(data, y, row) -> int:
    """A PD on the reference's rate, plus a small term of the measured effort (so that the
    adapter's effort and the pressures reach the step), in the compiled ticks."""
    e = y[Y_R] - y[Y_X]
    f_meas = y[Y_F] if y[Y_F] == y[Y_F] else 1e-5 * y[Y_PA]  # NaN: no effort measured
    y[Y_CMD] = data.gains[0] * e + data.gains[1] * y[Y_RD] - data.gains[2] * f_meas
    data.last[0], data.last[1] = e, f_meas
    row[0], row[1] = e, f_meas
    return 0


class PD(Controller):
    """The same PD in Python (the arithmetic in the same order: the same numbers)."""

    name = "test-pd"
    output = "force"
    Params: ClassVar = PositionPIDParams

    def __init__(self, kp: float, kd: float, w: float) -> None:
        super().__init__()
        self.gains = np.array([kp, kd, w])

    def reset(self, plant: PlantInfo) -> None:
        super().reset(plant)
        self.last = np.zeros(2)
        self.booked = 0

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        r, r_dot, _ = ref.derivatives(t)
        e = r - y.x_m
        f_meas = y.f_n if y.f_n == y.f_n else 1e-5 * y.p_a_pa
        self.last[0], self.last[1] = e, f_meas
        return self.gains[0] * e + self.gains[1] * r_dot - self.gains[2] * f_meas

    def diagnostics(self) -> dict:
        return {"e": float(self.last[0]), "f_meas": float(self.last[1])}

    def compiled_step(self) -> CompiledStep:
        return CompiledStep(PDData(self.gains, self.last), diagnostics_width=2)

    def book_compiled(self, rows: np.ndarray, keep_diagnostics: bool) -> list[dict]:
        self.booked += len(rows)
        return [{"e": r[D_STEP], "f_meas": r[D_STEP + 1]} for r in rows.tolist()] if keep_diagnostics else []


def _runs(monkeypatch, make_plant, make_axes, duration_s=1.0):
    calls = {"cached": 0, "fresh": 0}
    for name, key in (("run_ticks", "cached"), ("run_ticks_fresh", "fresh")):
        runner = getattr(loop_module, name)

        def counted(*args, _runner=runner, _key=key):
            calls[_key] += 1
            return _runner(*args)

        monkeypatch.setattr(loop_module, name, counted)
    out = []
    for compiled in (True, False):
        axes = make_axes()
        out.append((run_loop(make_plant(), axes, duration_s, compiled=compiled), axes))
    return out, calls


def _assert_equal(fast, slow) -> None:
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert fast.diagnostics == slow.diagnostics


def test_a_controller_from_outside_the_package_steps_in_the_compiled_ticks(monkeypatch):
    """The testbed under the PD above: 1 s in 4 runner calls (a call per COMPILED_SPAN_S),
    the uncached runner (its step lives outside pneuarm), every tick compiled; trace,
    diagnostics and the controller's state equal the all-Python loop's bit for bit."""
    ref = Sine(0.0254, 0.01, 1.0)
    ((fast, fast_axes), (slow, slow_axes)), calls = _runs(
        monkeypatch, Testbed, lambda: [AxisLoop(PD(3000.0, 40.0, 1.0), ref)])
    assert calls == {"cached": 0, "fresh": 4}
    assert fast.compiled_ticks == len(fast["t"])
    _assert_equal(fast, slow)
    # 100 steps: each span's first in Python (the loop's head), the other 96 compiled
    assert len(fast.diagnostics[0]) == 100 and fast_axes[0].controller.booked == 96
    assert np.array_equal(fast_axes[0].controller.last, slow_axes[0].controller.last)
    assert np.sqrt(np.mean((fast["x"] - fast["x_ref"]) ** 2)) < 3e-3  # it does control


@pytest.mark.parametrize("feedforward", ["gravity", "none"])
def test_an_outside_controller_steps_compiled_on_the_arm_joints(monkeypatch, feedforward):
    """On the arm, through the joint adapter: the step sees the effort the adapter measures
    (eq. 9 through the moment arm, less g) and the command gets the feedforward back: equal
    to the Python loop bit for bit, with and without gravity feedforward."""
    refs = [Sine(0.7, 0.05, 0.5), Sine(-2.0, 0.05, 0.5)]

    def axes():
        out = []
        for r in refs:
            c = PD(40.0, 1.0, 0.01)
            out.append(AxisLoop(c, r, JointAdapter(c, feedforward)))
        return out

    ((fast, _), (slow, _)), calls = _runs(monkeypatch, ArmPlant, axes)
    assert calls["fresh"] == 4 and fast.compiled_ticks == len(fast["t"])
    _assert_equal(fast, slow)
    assert fast.diagnostics[0][5]["tau_ff"] != 0.0 if feedforward == "gravity" else True


def test_a_record_without_a_registered_step_is_refused_by_numba():
    """A controller handing the loop a record no step is registered for fails to compile,
    naming the generic function (not a silent Python fallback)."""

    class Unregistered(NamedTuple):
        k: float

    class Bad(PD):
        def compiled_step(self):
            return CompiledStep(Unregistered(1.0))

    with pytest.raises(Exception, match="compiled_step"):
        run_loop(Testbed(), [AxisLoop(Bad(1.0, 0.0, 0.0), Sine(0.0254, 0.01, 1.0))], 0.05)


def test_diagnostics_rows_carry_time_and_feedforward():
    """Rows handed to ``book_compiled`` carry the step's time (``D_T``) and feedforward
    (``D_FF``) before the step's own floats."""
    seen = []

    class Spy(PD):
        def book_compiled(self, rows, keep):
            seen.append(rows.copy())
            return super().book_compiled(rows, keep)

    run_loop(Testbed(), [AxisLoop(Spy(3000.0, 40.0, 1.0), Sine(0.0254, 0.01, 1.0))], 0.3)
    rows = np.vstack(seen)
    assert rows.shape[1] == D_STEP + 2
    steps = rows[:, D_T] / 0.01  # the controller's ticks (a span's first step is Python's)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert np.all(np.diff(steps) > 0.5) and len(rows) == 30 - 2
    assert np.all(rows[:, D_FF] == 0.0)
