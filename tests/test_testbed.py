"""The 1-DoF testbed in MuJoCo and the co-simulation loop."""

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from pneuarm.control import make_controller
from pneuarm.params import FrictionParams, SensorParams, TestbedParams
from pneuarm.plants.testbed.plant import TESTBED_XML, Testbed
from pneuarm.pneumatics.cylinder import actuator_substep, compress, friction_force, friction_slope
from pneuarm.references import Sine, Steps
from pneuarm.sim.events import Shaker
from pneuarm.sim.loop import simulate
from pneuarm.tracking import nrmsve, rmse, second_half


@pytest.fixture(scope="module")
def testbed():
    return Testbed()


def test_mjcf_file_agrees_with_parameter_set_and_steps_without_warnings():
    p = TestbedParams()
    root = ET.parse(TESTBED_XML).getroot()
    assert float(root.find(".//body[@name='cart']/inertial").get("mass")) == p.moving_mass_kg
    assert float(root.find(".//body[@name='shaker']/inertial").get("mass")) == p.shaker_mass_kg
    lo, hi = map(float, root.find(".//joint[@name='cart_x']").get("range").split())
    assert (lo, hi) == (0.0, pytest.approx(p.actuator.cylinder.stroke_m))
    assert float(root.find(".//fixed[@name='stinger']").get("stiffness")) == p.stinger_stiffness_n_per_m
    assert float(root.find("option").get("timestep")) == p.timestep_s
    tb = Testbed()
    tb.reset([0.0254], np.random.default_rng(0))
    tb.advance(5000, 6.0)  # one second at full-ish opening, into the end stop
    assert all(w.number == 0 for w in tb.data.warning)
    assert tb.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_compiled_kernel_equals_python_reference_loop():
    """The numba kernel is the same physics as a plain Python loop of mj_step."""
    tb = Testbed()
    rng = np.random.default_rng(0)
    tb.reset([0.02], rng)
    volts = 5.25 + 1.2 * np.sin(np.linspace(0, 6, 200))
    for u in volts:
        tb.advance(5, u)
    x_kernel, s_kernel = tb.x_m, tb.states[0].copy()

    ref = Testbed()
    ref.reset([0.02], rng)
    m, d, c = ref.model, ref.data, ref.const
    q, dof, act = ref._q_cart, ref._v_cart, ref.model.actuator("piston_force").id
    for u in volts:
        for _ in range(5):
            x, v = d.qpos[q], d.qvel[dof]
            f = actuator_substep(ref.states[0], x, u, c, m.opt.timestep)
            slope = max(friction_slope(v, c), 0.0)
            m.dof_damping[dof] = slope
            d.ctrl[act] = f - (friction_force(v, c) - slope * v)
            mujoco.mj_step(m, d)
        compress(ref.states[0], d.qpos[q], c)  # advance ends on MuJoCo's final position
    assert x_kernel == pytest.approx(d.qpos[q], abs=1e-12)
    assert s_kernel == pytest.approx(ref.states[0], rel=1e-12)


def _balance_voltage(c) -> float:
    """Voltage whose steady port pressures (eq. 10, piston held) give zero net force."""
    from pneuarm.pneumatics.cylinder import pneumatic_force
    from pneuarm.pneumatics.valve import port_pressures

    lo, hi = c.u_off - c.half_width, c.u_off + c.half_width
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        p_a, p_b = port_pressures(mid, c.u_off, c.half_width, c.p_s, c.p_e, True)
        lo, hi = (mid, hi) if pneumatic_force(p_a, p_b, c) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("friction", [FrictionParams(), FrictionParams.older_fit()],
                         ids=["current", "older"])
def test_cart_breaks_away_at_stiction_under_a_slow_voltage_ramp(friction):
    """Fig. 13 behaviour: no motion until the pressure force exceeds stiction (§3.3.1)."""
    from pneuarm.params import ActuatorParams

    tb = Testbed(TestbedParams(actuator=ActuatorParams(friction=friction)))
    u0 = _balance_voltage(tb.const)
    # a slow ramp from the force balance: the pressure force grows at ~50 N/s
    trace = simulate(tb, make_controller("open-loop"), _Ramp(u0, u0 + 0.15, 3.0), 3.0,
                     x0=[0.0254])
    moving = np.flatnonzero(np.abs(trace["x_dot"]) > 2e-3)
    assert moving.size, "the cart never moved"
    onset = moving[0]
    f_onset = trace["x_f"][onset]
    # the force at break-away is the static friction (plus a little inertia and viscosity)
    assert 0.95 * friction.f_static_n < f_onset < 1.3 * friction.f_static_n + 1.0
    # before break-away the cart stood: the Stribeck-tanh model creeps at
    # v = atanh(F / F_S) / k_tanh below break-away, here by less than 0.3 mm in all
    assert np.ptp(trace["x"][:onset]) < 3e-4
    assert trace["x"][-1] > 0.04  # and then it ran


class _Ramp:
    def __init__(self, u0, u1, duration):
        self.u0, self.u1, self.duration = u0, u1, duration

    def __call__(self, t):
        return self.u0 + (self.u1 - self.u0) * np.clip(np.asarray(t) / self.duration, 0, 1)

    def derivatives(self, t):
        return float(self(t)), 0.0, 0.0


def test_open_loop_steps_hit_end_stops_without_nan(testbed):
    steps = Steps([6.0, 4.0, 7.5, 2.0], 0.6)
    trace = simulate(testbed, make_controller("open-loop"), steps, 2.4, x0=[0.0254])
    x = trace["x"]
    stroke = testbed.params.actuator.cylinder.stroke_m
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(trace["x_p_a"]))
    assert x.max() == pytest.approx(stroke, abs=1.5e-3)  # end stop holds (soft limit)
    assert x.min() == pytest.approx(0.0, abs=1.5e-3)
    assert x.max() <= stroke + 1.5e-3 and x.min() >= -1.5e-3
    # held at the retracted stop, the rod side charges to supply and the cap vents to exhaust
    c = testbed.const
    assert trace["x_p_a"][-1] == pytest.approx(c.p_e, rel=0.02)
    assert trace["x_p_b"][-1] == pytest.approx(c.p_s, rel=0.02)


def test_pid_loops_track_1hz_sine(testbed):
    ref = Sine(0.0254, 0.015, 1.0)
    trace = simulate(testbed, make_controller("pid"), ref, 6.0)
    m = second_half(trace["t"])
    err = rmse(trace["x"][m], trace["x_ref"][m])
    r_dot = np.gradient(trace["x_ref"], trace.dt_s)
    nv = nrmsve(trace["x_dot"][m], r_dot[m], 0.015)
    assert err < 1.5e-3  # measured 0.91 mm
    assert nv < 15.5  # valid (§4.3.2); measured 0.86
    assert np.abs(trace["x_f"] - trace["x_f_ref"])[1000:].mean() < 15.0  # force loop tracks


def test_same_seed_same_trace_and_noise_changes_with_seed():
    sensors = SensorParams(position_noise_m=2e-5, pressure_noise_pa=500.0)
    runs = []
    for seed in (3, 3, 4):
        tb = Testbed(sensors=sensors)
        runs.append(simulate(tb, make_controller("pid"), Sine(0.0254, 0.01, 1.0), 1.0, seed=seed))
    assert np.array_equal(runs[0]["x"], runs[1]["x"])
    assert np.array_equal(runs[0]["x_p_a"], runs[1]["x_p_a"])
    assert not np.array_equal(runs[0]["x"], runs[2]["x"])


def test_shaker_pushes_through_stinger_and_release_frees_the_cart(testbed):
    """Position-mode shaker: the force sensor reads the push; after release it reads zero."""
    push = lambda t: 0.0254 + 0.004 * min(max((t - 0.5) / 0.5, 0.0), 1.0)  # noqa: E731
    shaker = Shaker(mode="position", signal=push, engage_s=0.2, release_s=2.0)
    trace = simulate(testbed, make_controller("pid"), Sine(0.0254, 0.0, 1.0), 3.0, events=[shaker])
    held = (trace["t"] > 1.5) & (trace["t"] < 1.95)
    f = trace["f_interaction"][held]
    disp = trace["x"][held] - 0.0254
    assert np.all(disp > 0.0005)  # the shaker displaced the cart
    assert np.mean(f) > 5.0  # and pushes it along +x against the controller
    assert np.all(trace["f_interaction"][trace["t"] > 2.0005] == 0.0)
    # after release the controller brings the cart back
    assert abs(trace["x"][-1] - 0.0254) < 5e-4


def test_force_mode_shaker_applies_the_commanded_force(testbed):
    shaker = Shaker(mode="force", signal=lambda t: 20.0, engage_s=0.1)
    trace = simulate(testbed, make_controller("pid"), Sine(0.0254, 0.0, 1.0), 2.0, events=[shaker])
    late = trace["t"] > 1.5
    assert np.mean(trace["f_interaction"][late]) == pytest.approx(20.0, rel=0.05)


def test_bad_inputs_raise_named_errors(testbed):
    with pytest.raises(ValueError, match="duration_s"):
        simulate(testbed, make_controller("pid"), Sine(0.02, 0.01, 1.0), -1.0)
    with pytest.raises(ValueError, match="x0_m"):
        testbed.reset([1.0], np.random.default_rng(0))
    with pytest.raises(ValueError, match="shaker.mode"):
        Shaker(mode="vibrate")
    with pytest.raises(ValueError, match="rate_hz"):
        simulate(testbed, make_controller("pid", {"rate_hz": 333.0}), Sine(0.02, 0.01, 1.0), 0.1)
    assert math.isfinite(testbed.x_m)


def test_bench_baseline_follows_the_runs_motion():
    """bench sim's check that MuJoCo's cost does not depend on the motion steps the model
    along the run's own strokes (no end stop touched), and the held-still loop stays still; a
    replay of the forces alone would leave the run's range (it ran end stop to end stop)."""
    from pneuarm.bench.sim import tracked_stepping_rtf
    from pneuarm.control.base import registry
    from pneuarm.plants.testbed.plant import Testbed
    from pneuarm.scenarios.schema import TESTBED_SCENARIO, load_scenario
    from pneuarm.sim.loop import simulate

    scn = load_scenario(TESTBED_SCENARIO)
    plant = Testbed(scn.plant_params, scn.sensors)
    ax = scn.axes["x"]
    trace = simulate(plant, registry()[ax.controller](ax.controller_params), ax.reference, 2.0)
    x0 = [float(ax.reference(0.0))]
    _, dev, nefc = tracked_stepping_rtf(plant, trace, x0)
    assert dev < 1e-3 and nefc == 0.0
    assert np.ptp(trace["x_stroke"]) > 0.01  # it did move
    _, dev_still, nefc_still = tracked_stepping_rtf(plant, trace, x0, still=True)
    assert dev_still < 1e-6 and nefc_still == 0.0
