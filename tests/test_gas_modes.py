"""Both gas modes run on every MuJoCo plant (issue 26: isothermal stopped at 1.8 ms on a false
"chamber temperature" alarm, its lower bound equal to the value it held)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuarm import invariants as inv
from pneuarm.params import ActuatorParams, GasParams
from pneuarm.pneumatics.cylinder import (
    ISOTHERMAL_T_REL_TOL,
    STATE_M_A,
    STATE_P_A,
    STATE_SIZE,
    STATE_X,
    actuator_const,
    actuator_substep,
    chamber_volumes,
    check_actuator,
    describe_violation,
    equilibrium_state,
)
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import load_scenario

T_S = GasParams().t_supply_k


@pytest.mark.parametrize("scenario", ["testbed-sine", "arm-track"])
@pytest.mark.parametrize("thermo", ["adiabatic", "isothermal"])
def test_both_gas_modes_run_on_the_testbed_and_the_arm(scenario, thermo):
    """1 s of the testbed's sine and the arm's main job in each mode: no invariant breaks, and
    the isothermal chambers hold the wall temperature (P V / m R = T_s to round-off) where the
    adiabatic ones heat and cool by kelvins."""
    scn = load_scenario(scenario, ["duration_s=1.0", f"plant.actuator.gas.thermo={thermo}"])
    metrics, trace, plant = simulate_scenario(scn)
    assert trace.duration_s == pytest.approx(1.0)
    axis = "x" if scenario.startswith("testbed") else "theta13"
    spread = []
    for state, c in zip(plant.states, plant.consts):
        assert check_actuator(state, c)[0] == inv.OK
        v_a, _ = chamber_volumes(float(state[STATE_X]), c)
        t_a = state[STATE_P_A] * v_a / (state[STATE_M_A] * c.r_gas)
        spread.append(abs(t_a - T_S))
    if thermo == "isothermal":
        assert max(spread) < 1e-9 * T_S
    else:  # the adiabatic cap chamber is not at the wall temperature after a second of motion
        assert max(spread) > 0.1
    assert np.all(np.isfinite(trace[axis]))


def test_isothermal_band_is_round_off_wide_and_catches_an_inconsistent_state():
    """The isothermal temperature bounds sit ISOTHERMAL_T_REL_TOL about T_s, not on it: round-off
    (1e-13 K) passes, a state whose P, m and V disagree by 1 mK does not, and the message shows
    the value and the bound with digits enough to tell them apart."""
    c = actuator_const(ActuatorParams(gas=GasParams(thermo="isothermal")))
    assert c.t_min == pytest.approx(T_S * (1 - ISOTHERMAL_T_REL_TOL), rel=1e-15)
    assert c.t_min < T_S < c.t_max
    s = equilibrium_state(c, 0.02)
    s[STATE_P_A] *= 1.0 - 4e-16  # the round-off that tripped the old bound (t_min == T_s)
    assert check_actuator(s, c)[0] == inv.OK
    for _ in range(5000):  # a second of a closed valve, the piston moving: stays in the band
        actuator_substep(s, 0.02 + 0.01 * math.sin(_ * 1e-3), c.u_off, c, 2e-4)
    assert check_actuator(s, c)[0] == inv.OK
    s[STATE_P_A] *= 1.0 + 3.4e-6  # 1 mK above the wall: P no longer m R T_s / V
    code, value, chamber = check_actuator(s, c)
    assert (code, chamber) == (inv.TEMPERATURE, 0)
    err = str(inv.violation(code, 0.1, value, describe_violation(code, chamber, c)))
    assert "isothermal" in err
    shown = [float(x) for x in err.split("broken at t = 0.1000 s: ")[1].split(" K")[0:1]]
    bounds = err.split("allowed [")[1].split("]")[0].split(", ")
    assert shown[0] == value and float(bounds[1]) == c.t_max and shown[0] > float(bounds[1])


def test_adiabatic_bounds_unchanged():
    """The adiabatic bounds stay the physical extremes of actuator_const's docstring."""
    g = GasParams()
    c = actuator_const(ActuatorParams())
    assert c.t_min < 0.2 * T_S and c.t_max > g.k * T_S
    assert STATE_SIZE > STATE_P_A


@pytest.mark.parametrize("value, shown", [(293.15, "293.15"), (math.nextafter(293.15, 0.0), repr(math.nextafter(293.15, 0.0))),
                                           (1e-12, "1e-12"), (301234.56789, "301234.56789")])
def test_messages_show_enough_digits(value, shown):
    assert inv.exact(value) == shown
    assert float(inv.exact(value)) == value
