"""The plants at and past their end stops (issue 12): chambers, stops, convergence.

Numbers in the docstrings were measured on f949f03 (before) and on this code (after).
"""


import math

import numpy as np
import pytest

from pneuarm.invariants import InvariantViolation
from pneuarm.params import (
    END_STOP_DAMPRATIO,
    ActuatorParams,
    GasParams,
    TestbedParams,
    ValveParams,
)
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm import params as arm_params
from pneuarm.plants.arm.model import arm_model, loop_residual_m, set_configuration
from pneuarm.plants.arm.params import default_arm_params
from pneuarm.plants.arm.plant import BRANCHES, JOINTS, LOOP_RESIDUAL_LIMIT_M, ArmPlant
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.pneumatics.cylinder import (
    STATE_M_A,
    STATE_M_B,
    STATE_P_A,
    STATE_P_B,
    actuator_const,
    actuator_substep,
    chamber_volumes,
    equilibrium_state,
)

C_OVER = actuator_const(ActuatorParams(valve=ValveParams(model="overlapped")))
C_ISO = actuator_const(ActuatorParams(gas=GasParams(thermo="isothermal"),
                                      valve=ValveParams(model="overlapped")))
DT = 2e-4


def test_closed_valve_piston_held_past_the_stroke_stays_isentropic():
    """Piston 10 um past the extended stop for 1 s, valve closed.

    f949f03: the cap went 3.52 -> 11.8 bar and the rod to the 100 Pa floor (masses unchanged):
    the start-of-step volume was the true one, the end-of-step one clamped to the stroke. Now
    P V^k holds to round-off with V = V_dead + A x, the real volume past the stroke.
    """
    c = C_OVER
    s = equilibrium_state(c, c.stroke)
    p0, m0 = s[[STATE_P_A, STATE_P_B]].copy(), s[[STATE_M_A, STATE_M_B]].copy()
    v0 = np.array(chamber_volumes(c.stroke, c))
    x = c.stroke + 1e-5
    v1 = np.array(chamber_volumes(x, c))
    for _ in range(5000):
        actuator_substep(s, x, c.u_off, c, DT)
    assert np.array_equal(s[[STATE_M_A, STATE_M_B]], m0)
    assert s[[STATE_P_A, STATE_P_B]] * v1**c.k == pytest.approx(p0 * v0**c.k, rel=1e-13)
    assert s[STATE_P_A] == pytest.approx(3.5184e5, rel=1e-4)  # was 11.8e5


@pytest.mark.parametrize("c", [C_OVER, C_ISO], ids=["adiabatic", "isothermal"])
def test_closed_valve_isentropic_along_any_piston_path(c):
    """A random piston path in and out of both stops (up to 0.5 mm past them): after every
    substep P V^k (isothermal: P V) equals its initial value to round-off."""
    rng = np.random.default_rng(3)
    s = equilibrium_state(c, 0.02)
    expo = 1.0 if c.isothermal else c.k
    inv0 = s[[STATE_P_A, STATE_P_B]] * np.array(chamber_volumes(0.02, c)) ** expo
    path = np.concatenate([np.linspace(0.02, c.stroke + 5e-4, 400),
                           c.stroke + 5e-4 * rng.random(300),
                           np.linspace(c.stroke, -5e-4, 800), -5e-4 * rng.random(300),
                           rng.uniform(-5e-4, c.stroke + 5e-4, 500)])
    worst = 0.0
    for x in path:
        actuator_substep(s, x, c.u_off, c, DT)
        inv = s[[STATE_P_A, STATE_P_B]] * np.array(chamber_volumes(x, c)) ** expo
        worst = max(worst, float(np.max(np.abs(inv / inv0 - 1.0))))
    assert worst < 1e-12


def _testbed_pressures(hz: float, ticks: int = 1500):
    """Open loop on the testbed at 1 kHz ticks: 7 V for 0.2 s, then the centre 5.25 V."""
    tb = Testbed(TestbedParams(timestep_s=1.0 / hz))
    tb.reset([0.0254], np.random.default_rng(0))
    n = int(round(hz / 1000))
    out = np.empty((ticks, 5))
    for i in range(ticks):
        tb.advance(n, 7.0 if i < 200 else 5.25)
        s, x = tb.states[0], tb.x_m
        va, vb = chamber_volumes(x, tb.const)
        r = tb.const.r_gas
        out[i] = (x, s[STATE_P_A], s[STATE_P_B], s[STATE_P_A] * va / (s[STATE_M_A] * r),
                  s[STATE_P_B] * vb / (s[STATE_M_B] * r))
    return tb, out


def test_testbed_open_loop_into_the_stop_stays_physical():
    """7 V for 0.2 s then 5.25 V: the cart runs into the extended stop at 1.8 m/s and stays.

    f949f03: the cap chamber reached 2.2e4 bar (1e8 K) at 5 kHz, the rod chamber 0.02 bar.
    Now the cap (on supply) never passes supply and the rod (on exhaust) falls at most 0.2 %
    below exhaust, where the piston expands it faster than the orifice refills it. Temperatures
    stay between isentropic expansion from supply to exhaust and k T_s (charging an empty
    chamber).
    """
    tb, out = _testbed_pressures(5000.0)
    c = tb.const
    p_a, p_b, t_a, t_b = out[:, 1], out[:, 2], out[:, 3], out[:, 4]
    assert np.all(np.isfinite(out))
    assert p_a.max() <= c.p_s * (1 + 1e-5)  # measured 6.500002 bar (supply 6.5)
    assert p_b.min() >= 0.995 * c.p_e  # measured 1.0115 bar (exhaust 1.01325)
    t_cold = c.t_supply * (c.p_e / c.p_s) ** ((c.k - 1) / c.k)
    temps = np.concatenate([t_a, t_b])
    assert t_cold < temps.min() and temps.max() < c.k * c.t_supply  # measured 330 K max
    # held at the stop by the cap chamber at supply: the cap settles near supply and the
    # chambers near the centred valve's balance, not at the floor or a runaway value
    assert out[-1, 0] == pytest.approx(c.stroke, abs=2e-5)
    assert 5.0e5 < p_a[-1] < c.p_s


@pytest.mark.parametrize("hz", [5000.0, 10000.0])
def test_cosimulation_closed_valve_conserves_pv_k_and_energy(hz):
    """The testbed (frictionless, valve closed) oscillating on its air springs for 1 s.

    The chamber state follows the position MuJoCo integrates, so P V(x)^k holds to round-off
    (f949f03 compressed to x + v_old dt while MuJoCo moved by v_new dt: drift 4.2e-2 at 5 kHz).
    Energy (kinetic + P V / (k - 1) per chamber + atmosphere on the rod) oscillates by O(dt)
    without drift (semi-implicit Euler on a conservative force): 2.6e-3 J of 26.6 J at 5 kHz,
    1.3e-3 J at 10 kHz (f949f03: 0.93 J, 0.46 J, growing).
    """
    import mujoco

    from pneuarm.params import FrictionParams

    p = TestbedParams(timestep_s=1.0 / hz, actuator=ActuatorParams(
        valve=ValveParams(model="overlapped"),
        friction=FrictionParams(f_static_n=0.0, f_coulomb_n=0.0, c_viscous_kg_per_s=0.0)))
    tb = Testbed(p)
    c = tb.const
    tb.reset([0.0254], np.random.default_rng(0), p_b_pa=3e5)
    tb.data.qvel[tb._v_cart] = 0.5
    mujoco.mj_forward(tb.model, tb.data)

    def invariants():
        s, x = tb.states[0], tb.x_m
        va, vb = chamber_volumes(x, c)
        energy = (0.5 * p.moving_mass_kg * tb.v_m_per_s**2
                  + (s[STATE_P_A] * va + s[STATE_P_B] * vb) / (c.k - 1)
                  + c.p_atm * (c.area_a - c.area_b) * x)
        return np.array([s[STATE_P_A] * va**c.k, s[STATE_P_B] * vb**c.k]), energy

    pv0, e0 = invariants()
    n = int(round(hz / 1000))
    err = np.empty(1000)
    xs = np.empty(1000)
    for i in range(1000):
        tb.advance(n, c.u_off)
        pv, e = invariants()
        assert pv == pytest.approx(pv0, rel=1e-13)
        err[i], xs[i] = e - e0, tb.x_m
    assert np.ptp(xs) > 0.01  # it really oscillated (14.6 mm peak to peak)
    assert np.abs(err).max() < 2.7e-3 * 5000.0 / hz
    # no drift: the last quarter's error is no larger than the first quarter's
    assert np.abs(err[750:]).max() < 1.05 * np.abs(err[:250]).max()


def _rms_differences(rates):
    runs = [_testbed_pressures(hz)[1] for hz in rates]
    return np.array([np.sqrt(np.mean((a - b)[:, :3] ** 2, axis=0)) for a, b in zip(runs, runs[1:])])


def test_testbed_run_through_end_stop_contact_converges_first_order():
    """The 1.5 s open-loop run above (impact at 1.8 m/s, 1.4 s held on the stop) at 5, 10 and
    20 kHz: RMS differences of x, p_cap, p_rod between successive rates halve (first order).

    Measured (x m, p_a Pa, p_b Pa): 5-10 kHz 2.64e-5, 230, 376; 10-20 kHz 1.29e-5, 124, 216;
    20-40 kHz (slow test) 6.4e-6, 61, 104. f949f03: the peak pressure did not converge
    (6.55 / 6.73 / 7.47 / 246 bar).
    """
    d = _rms_differences([5000.0, 10000.0, 20000.0])
    ratio = d[0] / d[1]
    assert np.all(ratio > 1.6), ratio  # measured 2.05, 1.85, 1.74
    assert d[1, 0] < 2e-5 and d[1, 1] < 200 and d[1, 2] < 300


@pytest.mark.slow
def test_testbed_convergence_to_40_khz():
    """As above, on to 40 kHz: ``pytest -m slow tests/test_end_stops.py -k 40_khz``."""
    d = _rms_differences([5000.0, 10000.0, 20000.0, 40000.0])
    ratio = d[:-1] / d[1:]
    assert np.all(ratio > 1.6), ratio  # measured 2.05/2.0, 1.85/2.0, 1.74/2.1


@pytest.mark.parametrize("hz", [5000.0, 10000.0])
def test_testbed_end_stops_hold_within_one_step_of_travel(hz):
    """Impacts at both ends (7 V, then 3 V), then held by full supply pressure.

    Penetration stays below the impact speed times one substep (5 kHz: 200 um at 1.81 m/s into
    the extended stop, 374 um at 1.97 m/s into the retracted one; 10 kHz: 34 / 33 um; f949f03:
    739 / 810 um), the rebound below 1/16 of the impact speed (measured 3.4 % / 5.9 % at 5 kHz)
    and the held cart sits within 10 nm of the stop (6.7 / 6.1 nm; f949f03: 9.8 / 16 um).
    """
    tb = Testbed(TestbedParams(timestep_s=1.0 / hz))
    tb.reset([0.0254], np.random.default_rng(0))
    c, dt = tb.const, 1.0 / hz
    n = int(round(hz / 1000))
    x = np.empty(600 * n)
    v = np.empty(600 * n)
    for i in range(600 * n):
        tb.advance(1, 7.0 if i < 300 * n else 3.0)
        x[i], v[i] = tb.x_m, tb.v_m_per_s
    for sl, beyond, held in ((slice(0, 300 * n), x - c.stroke, -1), (slice(300 * n, None), -x, 1)):
        b, vv = beyond[sl], v[sl]
        hit = int(np.argmax(b > 0.0))
        v_impact = abs(vv[hit - 1])
        assert v_impact > 1.0  # a real impact
        assert b.max() < v_impact * dt
        after = vv[hit:hit + 20 * n]
        rebound = after.max() if held == 1 else -after.min()  # motion away from the stop
        print(f"{hz:g} Hz: impact {v_impact:.3f} m/s, penetration {b.max() * 1e6:.1f} um, "
              f"rebound {rebound:.4f} m/s, held {b[-1] * 1e9:.2f} nm")
        # one step of the correction spring k = 1/(2 dt zeta)^2 on r <= v dt: <= v / (4 zeta^2)
        assert rebound <= v_impact / (4 * END_STOP_DAMPRATIO**2)
        assert abs(b[-1]) < 1e-8


# -- the arm ---------------------------------------------------------------------------------
ARM = default_arm_params()


def _triangle_sine(d, sites) -> float:
    """sin of the signed angle at the first site of a triangle, about the arm plane's normal."""
    a, b, c = (d.site(s).xpos for s in sites)
    n = d.body("base").xmat.reshape(3, 3)[:, 2]
    u, w = b - a, c - a
    return float(np.dot(np.cross(u, w), n) / (np.linalg.norm(u) * np.linalg.norm(w)))


@pytest.mark.parametrize("force", [200.0, 300.0])
@pytest.mark.parametrize("joint", [0, 1])
def test_arm_piston_force_step_from_the_retracted_end_keeps_the_assembly(joint, force):
    """A constant piston force from the retracted end drives one joint into its extended stop.

    f949f03 (stops on the 82 g piston slides): cylinder 1 passed the stroke by 546 um (200 N)
    and 547 um (300 N), through the toggle 0.55 mm beyond it: θ13 settled at -5.8° on the
    mirror branch at 200 N; cylinder 2 passed by 1387 / 1673 um. Now (stops at θ13/θ35):
    12 / 8 um and 273 / 295 um, each below the impact speed times one step (0.52-2.2 m/s), the
    triangle keeps its orientation, the joint rests at its extended stop, loops closed.
    """
    import mujoco

    m = arm_model(ARM)
    d = mujoco.MjData(m)
    r13, r35 = geo.theta13_range(ARM), geo.theta35_range(ARM)
    th = [math.radians(40.0), math.radians(-120.0)]
    th[joint] = r13[1] if joint == 0 else r35[0]  # the retracted end of that cylinder
    set_configuration(m, d, th[0], th[1], ARM)
    sites = BRANCHES[joint][1]
    sign0 = math.copysign(1.0, _triangle_sine(d, sites))
    piston = f"piston{joint + 1}"
    stroke = (ARM.cylinder1 if joint == 0 else ARM.cylinder2).stroke_m
    qp, dp = m.joint(piston).qposadr[0], m.joint(piston).dofadr[0]
    d.ctrl[m.actuator(f"{piston}_force").id] = force
    beyond = v_max = residual = 0.0
    for _ in range(5000):
        mujoco.mj_step(m, d)
        beyond = max(beyond, d.qpos[qp] - stroke, -d.qpos[qp])
        v_max = max(v_max, abs(d.qvel[dp]))
        residual = max(residual, loop_residual_m(m, d))
        assert sign0 * _triangle_sine(d, sites) > 0.0
    assert beyond < v_max * m.opt.timestep
    assert beyond < arm_params.PISTON_SPEED_MAX_M_PER_S * m.opt.timestep
    assert v_max < arm_params.PISTON_SPEED_MAX_M_PER_S
    assert residual < LOOP_RESIDUAL_LIMIT_M / 4  # measured 2.8e-6 ... 2.1e-5 m
    extended = r13[0] if joint == 0 else r35[1]
    theta = d.qpos[m.joint(JOINTS[joint]).qposadr[0]]
    assert theta == pytest.approx(extended, abs=1e-6)


def test_arm_plant_stops_a_branch_flip_with_an_invariant_violation():
    """Without its θ13 stop, full supply on cylinder 1 carries the arm through the toggle; the
    plant stops the run there with an error naming the invariant, joint and time."""
    plant = ArmPlant()
    plant.model.jnt_limited[plant.model.joint("theta13").id] = 0
    plant.reset((math.radians(60.0), math.radians(-120.0)), np.random.default_rng(0))
    with pytest.raises(InvariantViolation) as err:
        for _ in range(2000):
            plant.advance(5, np.array([10.0, 5.25]))
    e = err.value
    assert e.invariant == "assembly branch" and "theta13" in e.detail
    assert 0.0 < e.t_s < 2.0 and e.value <= 0.0
    assert f"t = {e.t_s:.4f} s" in str(e)
    # it stopped at the flip: the piston is past the stroke by about the toggle's 0.55 mm
    assert plant.strokes[0] - ARM.cylinder1.stroke_m == pytest.approx(0.55e-3, abs=0.1e-3)


@pytest.mark.parametrize("u", [(10.0, 0.0), (0.0, 10.0)], ids=["extend1-retract2", "retract1-extend2"])
def test_arm_plant_full_valve_into_the_stops_holds(u):
    """Full valve openings drive both cylinders into opposite stops and hold them there for 1 s:
    every invariant holds (the kernel checks each substep) and both pistons stay within one
    step of travel of their strokes."""
    plant = ArmPlant()
    plant.reset((math.radians(40.0), math.radians(-120.0)), np.random.default_rng(0))
    lo = np.zeros(2)
    hi = np.array([ARM.cylinder1.stroke_m, ARM.cylinder2.stroke_m])
    worst = 0.0
    for _ in range(1000):
        plant.advance(5, np.array(u))
        s = plant.strokes
        worst = max(worst, float(np.max(np.maximum(s - hi, lo - s))))
    assert worst < arm_params.PISTON_SPEED_MAX_M_PER_S * plant.model.opt.timestep
    assert np.all(np.abs(plant.strokes - np.where(np.array(u) > 5.25, hi, lo)) < 1e-6)


def test_cli_run_that_breaks_an_invariant_exits_2_with_one_line(tmp_path, capsys):
    """A legal but fragile set (a 1e-9 m^3 rod dead volume: the stop's one step of travel
    empties the chamber) stops with exit 2 and one line naming invariant, time and value."""
    from pneuarm.cli import main

    code = main(["run", "--scenario", "testbed-steps", "--duration", "1", "--no-record",
                 "--out", str(tmp_path / "run"),
                 "--set", "plant.actuator.cylinder.dead_volume_rod_m3=1e-9"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    # (a cold cache adds the warm-up's progress lines before it)
    err = "\n".join(ln for ln in err.splitlines() if "compiling" not in ln and "compiled in" not in ln)
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "invariant 'piston position' broken at t = 0." in err and "cart_x" in err
    assert not (tmp_path / "run" / "metrics.json").exists()
