"""Which maximum valve area reproduces the thesis's force loop (SPEC: thesis vs datasheet).

App. B.2 models the force-controlled actuator as 45 Hz, zeta = 0.5. With the thesis's
A_max = 1.05e-5 m^2 our force PID (designed for 45 Hz from the flow gain at mid-stroke) gives
that at every step size; with the datasheet-derived 1.8e-6 m^2 it does so only for small
steps, and a 100 N step is slew-limited by the valve (measured rise 58 ms vs 5 ms).
"""

import math

import numpy as np
import pytest

from pneuarm.control.base import Measurement, PlantInfo
from pneuarm.control.force_loop import ForcePID
from pneuarm.params import AREA_MAX_DATASHEET_M2, AREA_MAX_THESIS_M2, ActuatorParams, ValveParams
from pneuarm.pneumatics.cylinder import actuator_const, actuator_substep, equilibrium_state


def force_step(area_m2: float, step_n: float) -> tuple[float, float, float]:
    """(natural frequency Hz, damping ratio, 10-90 % rise s) of a held-piston force step."""
    p = ActuatorParams(valve=ValveParams(area_max_m2=area_m2))
    c, x = actuator_const(p), 0.0254
    s = equilibrium_state(c, x)
    loop = ForcePID()
    loop.reset(PlantInfo(p, 3.0, 0.0, 0.05, 0.01), 1e-3)
    force = []
    for i in range(1500):  # 1 kHz force loop, 5 kHz chambers, piston held at mid-stroke
        u = loop.step(0.0 if i < 500 else step_n, Measurement(i * 1e-3, x, s[3], s[4]))
        for _ in range(5):
            actuator_substep(s, x, u, c, 2e-4)
        force.append(s[7])
    y = (np.array(force[500:]) - force[499]) / step_n
    t = np.arange(len(y)) * 1e-3
    rise = t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]
    overshoot = y.max() - 1.0
    if overshoot <= 1e-3:
        return math.nan, 1.0, rise
    zeta = -math.log(overshoot) / math.hypot(math.pi, math.log(overshoot))
    wn = math.pi / t[np.argmax(y)] / math.sqrt(1 - zeta**2)
    return wn / (2 * math.pi), zeta, rise


@pytest.mark.parametrize("step_n", [5.0, 20.0, 100.0])
def test_thesis_area_gives_the_45hz_force_loop_at_every_amplitude(step_n):
    f_n, zeta, rise = force_step(AREA_MAX_THESIS_M2, step_n)
    assert 40.0 < f_n < 52.0  # App. B.2: 45 Hz (measured 45.2-46.3)
    assert 0.3 < zeta < 0.6  # App. B.2: 0.5 (measured 0.39-0.44)
    assert rise < 0.008


def test_datasheet_area_is_slew_limited_on_large_steps():
    f_small, zeta_small, _ = force_step(AREA_MAX_DATASHEET_M2, 5.0)
    assert 40.0 < f_small < 60.0 and 0.3 < zeta_small < 0.6  # small signal: the same design
    _, _, rise_thesis = force_step(AREA_MAX_THESIS_M2, 100.0)
    _, _, rise_datasheet = force_step(AREA_MAX_DATASHEET_M2, 100.0)
    assert rise_datasheet > 5 * rise_thesis  # measured 58 ms vs 5 ms
