"""Inner force loops: input-output linearisation (§4.2.2.1, eqs. 31-36)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

import pneuarm.control.force_loop as force_loop_module
from pneuarm.control.base import Controller, Measurement, PlantInfo
from pneuarm.control.iol import ForceIOL, ForceIOLParams
from pneuarm.params import ParamSet, TestbedParams, param
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.pneumatics.cylinder import (
    STATE_F,
    STATE_SPOOL,
    actuator_const,
    actuator_substep,
    equilibrium_state,
    pneumatic_force,
)
from pneuarm.references import Constant
from pneuarm.sim.events import Shaker
from pneuarm.sim.loop import simulate

X0_M = 0.0254
T_STEP_S = 0.5


@dataclass(frozen=True)
class ForceStepParams(ParamSet):
    _name: ClassVar[str] = "controller"
    rate_hz: float = param(1000.0, "Hz", "test: force reference at the fast tick", 1.0)
    force_loop: str = param("iol", "-", "test", choices=("pid", "iol"))
    step_n: float = param(30.0, "N", "test: force step at T_STEP_S")


class ForceStep(Controller):
    """Force reference 0 before T_STEP_S and step_n after (the cart is held by the shaker)."""

    output = "force"
    Params = ForceStepParams

    def step(self, t, y, ref):
        return self.params.step_n if t >= T_STEP_S else 0.0


def _decay_rate(valve_model: str, beta0: float, step_n: float,
                monkeypatch: pytest.MonkeyPatch) -> tuple[float, float]:
    """Fitted exp(-rate t) of the force error after a step, and the final error (N)."""
    params = ForceIOLParams(beta0_per_s=beta0, feedforward=False)
    monkeypatch.setitem(force_loop_module._LOOPS, "iol", (ForceIOL, lambda: params))
    tp = TestbedParams().with_overrides({"actuator": {"valve": {"model": valve_model}}})
    shaker = Shaker("position", lambda t: X0_M, engage_s=0.2)  # holds the cart
    tr = simulate(Testbed(tp), ForceStep(ForceStepParams(step_n=step_n)), Constant(X0_M), 0.8,
                  events=[shaker])
    t, e = tr["t"], tr["x_f"] - step_n
    i0 = int(np.searchsorted(t, T_STEP_S))
    e0 = abs(e[i0 - 1])
    seg = np.arange(i0, i0 + 300)
    a = seg[np.argmax(np.abs(e[seg]) < 0.9 * e0)]
    b = seg[np.argmax(np.abs(e[seg]) < 0.2 * e0)]
    slope = np.polyfit(t[a:b], np.log(np.abs(e[a:b])), 1)[0]
    return -slope, float(np.mean(e[-100:]))


@pytest.mark.parametrize("valve_model", ["overlapped", "underlapped"])
def test_iol_force_error_decays_at_beta0(valve_model, monkeypatch):
    """eq. 31: e' = -beta0 e. Fit on force steps of either sign, for two beta0.

    Tolerance 25 %: the 45 Hz spool and the 1 ms hold sit between the law and the chambers;
    measured ratios are 0.8-1.2. With the underlapped valve the overlapped-valve assumption is
    wrong near the centre, which shows as a small steady error (< 4 N) rather than in the rate.
    """
    rates = {}
    for beta0 in (75.0, 150.0):
        for step_n in (30.0, -60.0):
            rate, final = _decay_rate(valve_model, beta0, step_n, monkeypatch)
            assert rate == pytest.approx(beta0, rel=0.25), (beta0, step_n, rate)
            assert abs(final) < (0.5 if valve_model == "overlapped" else 4.0)
            rates[beta0, step_n] = rate
    # doubling beta0 speeds the decay by about two (measured 2.5-2.6: 75/s runs ~12 % slow, 150/s
    # ~14 % fast): the design parameter, not the plant, sets the rate
    for step_n in (30.0, -60.0):
        assert 1.5 < rates[150.0, step_n] / rates[75.0, step_n] < 3.0


def test_iol_area_realises_w_on_the_chamber_model():
    """eq. 36 inverted the chamber model: one short substep of eq. 8 gives dF/dt = w."""
    tp = TestbedParams().with_overrides({"actuator": {"valve": {"model": "overlapped"}}})
    c = actuator_const(tp.actuator)
    info = PlantInfo(actuator=tp.actuator, moving_mass_kg=3.0, x_min_m=0.0, x_max_m=c.stroke,
                     dt_s=0.01)
    for f0, f_ref, v in ((0.0, 40.0, 0.0), (20.0, -30.0, 0.05), (-10.0, 10.0, -0.08)):
        loop = ForceIOL(ForceIOLParams(feedforward=False))
        loop.reset(info, 1e-3)
        s = equilibrium_state(c, X0_M, force_n=f0)
        y = Measurement(t=0.0, x_m=X0_M, p_a_pa=s[3], p_b_pa=s[4])
        loop.prev_x = X0_M - v * 1e-3  # the loop sees this velocity (filter primed on it)
        u = loop.step(f_ref, y)
        assert abs(loop.area) < c.a_max  # unsaturated case
        s[STATE_SPOOL] = u  # spool already at the command: the area is exactly loop.area
        dt = 1e-7
        f_before = pneumatic_force(s[3], s[4], c)
        actuator_substep(s, X0_M + v * dt, u, c, dt)  # the piston moved by v dt
        rate = (s[STATE_F] - f_before) / dt
        assert rate == pytest.approx(loop.w, rel=0.02, abs=5.0)
        if v == 0.0:  # at rest the drift vanishes: the sign of A_eq is that of the force error
            assert np.sign(loop.area) == np.sign(f_ref - f0)


def test_iol_saturates_without_nan():
    """Huge references and extreme pressures give a finite voltage at the valve's limits."""
    tp = TestbedParams()
    c = actuator_const(tp.actuator)
    info = PlantInfo(actuator=tp.actuator, moving_mass_kg=3.0, x_min_m=0.0, x_max_m=c.stroke,
                     dt_s=0.01)
    loop = ForceIOL()
    loop.reset(info, 1e-3)
    cases = [(1e6, c.p_s, c.p_e), (-1e6, c.p_e, c.p_s), (1e6, c.p_s, c.p_s), (0.0, 1.0, 1.0),
             (-50.0, 0.0, c.p_s)]
    for f_ref, p_a, p_b in cases:
        u = loop.step(f_ref, Measurement(t=0.0, x_m=X0_M, p_a_pa=p_a, p_b_pa=p_b))
        assert math.isfinite(u) and c.u_min <= u <= c.u_max
    assert loop.step(1e6, Measurement(0.0, X0_M, c.p_e, c.p_e)) == c.u_max
    assert loop.step(-1e6, Measurement(0.0, X0_M, c.p_e, c.p_e)) == c.u_min


def test_iol_params_validated():
    with pytest.raises(ValueError, match="beta0_per_s"):
        ForceIOLParams(beta0_per_s=-1.0)
    with pytest.raises(ValueError, match="force_loop"):
        force_loop_module.make_force_loop("iol").params.with_overrides({"nonsense": 1})
