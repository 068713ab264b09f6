"""The realism layer (issue 13): each option changes what it should and nothing else.

Kernel options are checked on one actuator substep against closed-form results (heat
transfer's exponential relaxation, choked flow under a drooping supply, the backlash and the
dead band); the loop's output delay on the traces (the acting force reference is the computed
one N controller periods earlier); the sensors on ``measure()``; the preset through the
scenario grammar.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneuarm.control.base import registry
from pneuarm.params import (
    HARDWARE_PRESET,
    ActuatorParams,
    SensorParams,
    TestbedParams,
    apply_preset,
)
from pneuarm.plants.sensing import make_sensing, read_pressures, reset_sensing
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.pneumatics.cylinder import (
    STATE_M_A,
    STATE_MDOT_A,
    STATE_P_A,
    STATE_P_B,
    STATE_P_S,
    STATE_SPOOL,
    actuator_const,
    actuator_substep,
    chamber_volumes,
    compress,
    equilibrium_state,
)
from pneuarm.references import Sine
from pneuarm.scenarios.overrides import plant_params
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.loop import simulate

DT = 2e-4


def _const(**valve_gas_cyl):
    a = ActuatorParams()
    v = {k: x for k, x in valve_gas_cyl.items() if k in ("dead_band_v", "hysteresis_v", "spool_rate_v_per_s", "model")}
    g = {k: x for k, x in valve_gas_cyl.items() if k in ("heat_time_constant_s",)}
    c = {k: x for k, x in valve_gas_cyl.items() if k in ("supply_droop_pa_s_per_kg",)}
    return actuator_const(a.replace(valve=v, gas=g, cylinder=c))


# -- kernel options ---------------------------------------------------------------------------
def test_heat_transfer_relaxes_a_closed_chamber_to_the_isothermal_pressure_with_tau():
    tau = 0.2
    c = _const(heat_time_constant_s=tau, model="overlapped")  # closed valve: no flow at u_off
    s = equilibrium_state(c, 0.03)
    compress(s, 0.02, c)  # a fast stroke compresses both chambers adiabatically
    va, vb = chamber_volumes(0.02, c)
    m_a = s[STATE_M_A]
    p_iso = m_a * c.r_gas * c.t_supply / va
    excess0 = s[STATE_P_A] - p_iso
    assert excess0 > 1e4  # the cap side was compressed: hotter than the wall
    n = int(round(tau / DT))
    for _ in range(n):
        actuator_substep(s, 0.02, c.u_off, c, DT)
    assert s[STATE_M_A] == m_a  # mass untouched: heat only
    ratio = (s[STATE_P_A] - p_iso) / excess0
    assert ratio == pytest.approx(math.exp(-1.0), rel=1e-9)
    # without heat transfer the compressed chamber stays where compression put it
    c0 = _const(model="overlapped")
    s0 = equilibrium_state(c0, 0.03)
    compress(s0, 0.02, c0)
    p0 = s0[STATE_P_A]
    for _ in range(n):
        actuator_substep(s0, 0.02, c0.u_off, c0, DT)
    assert s0[STATE_P_A] == p0


def test_supply_droop_lowers_the_supply_and_the_choked_inflow_by_the_stated_amount():
    droop = 1.5e7
    c, c0 = _const(supply_droop_pa_s_per_kg=droop, model="overlapped"), _const(model="overlapped")
    s, s0 = (equilibrium_state(k, 0.0254, p_b_pa=1.2e5) for k in (c, c0))  # low cap pressure: choked
    actuator_substep(s, 0.0254, 10.0, c, DT)
    actuator_substep(s0, 0.0254, 10.0, c0, DT)
    assert s[STATE_P_A] == s0[STATE_P_A]  # the first step has drawn nothing yet
    mdot1 = s[STATE_MDOT_A]
    assert s[STATE_P_A] / s[STATE_P_S] < c.r_cr  # still choked
    actuator_substep(s, 0.0254, 10.0, c, DT)
    actuator_substep(s0, 0.0254, 10.0, c0, DT)
    p_s_eff = c.p_s - droop * mdot1
    assert s[STATE_P_S] == pytest.approx(p_s_eff, rel=1e-12)
    assert c.p_s - p_s_eff == pytest.approx(droop * mdot1)  # 1.5e7 Pa s/kg x the drawn flow
    # choked flow is proportional to the upstream pressure
    assert s[STATE_MDOT_A] / s0[STATE_MDOT_A] == pytest.approx(p_s_eff / c.p_s, rel=1e-9)
    assert s[STATE_P_A] < s0[STATE_P_A]


def test_hysteresis_is_a_backlash_of_the_stated_width():
    h = 0.2
    c, c0 = _const(hysteresis_v=h), _const()
    for cmd in (6.5, 6.0):  # up to 6.5 V, then down to 6.0 V
        s, s0 = equilibrium_state(c, 0.0254), equilibrium_state(c0, 0.0254)
        for target in (6.5, cmd):
            for _ in range(2000):  # 0.4 s: the 45 Hz spool settles
                actuator_substep(s, 0.0254, target, c, DT)
                actuator_substep(s0, 0.0254, target, c0, DT)
        assert s0[STATE_SPOOL] == pytest.approx(cmd, abs=1e-9)
        expected = cmd - h / 2 if cmd == 6.5 else cmd + h / 2  # lags the command by h/2
        assert s[STATE_SPOOL] == pytest.approx(expected, abs=1e-9)


def test_dead_band_closes_the_ports_within_its_width_only():
    db = 0.3
    c, c0 = _const(dead_band_v=db, model="overlapped"), _const(model="overlapped")
    for offset, flows in ((0.9 * db, False), (1.5 * db, True)):
        s, s0 = equilibrium_state(c, 0.0254), equilibrium_state(c0, 0.0254)
        s[STATE_SPOOL] = s0[STATE_SPOOL] = c.u_off + offset
        actuator_substep(s, 0.0254, c.u_off + offset, c, DT)
        actuator_substep(s0, 0.0254, c.u_off + offset, c0, DT)
        assert s0[STATE_MDOT_A] != 0.0
        assert (s[STATE_MDOT_A] != 0.0) == flows
        if flows:  # the opening is that of the ideal valve at (offset - db)
            s1 = equilibrium_state(c0, 0.0254)
            s1[STATE_SPOOL] = c.u_off + offset - db
            actuator_substep(s1, 0.0254, c.u_off + offset - db, c0, DT)
            assert s[STATE_MDOT_A] == pytest.approx(s1[STATE_MDOT_A], rel=1e-12)


def test_spool_rate_limit_bounds_each_substep():
    rate = 3730.0
    c = _const(spool_rate_v_per_s=rate)
    s = equilibrium_state(c, 0.0254)
    prev = s[STATE_SPOOL]
    for _ in range(50):
        actuator_substep(s, 0.0254, 10.0, c, DT)
        assert s[STATE_SPOOL] - prev <= rate * DT * (1 + 1e-12)
        prev = s[STATE_SPOOL]
    assert s[STATE_SPOOL] > 9.0  # ... and the spool still gets there


def test_plant_area_changes_the_flow_not_the_controllers_design_area():
    a = ActuatorParams()
    a = a.replace(valve={"model": "overlapped"})
    small = a.replace(valve={"plant_area_max_m2": 1.8e-6})
    c, c0 = actuator_const(small), actuator_const(a)
    assert c.a_max == c0.a_max == a.valve.area_max_m2  # what voltage_for_area and models use
    s, s0 = equilibrium_state(c, 0.0254, p_b_pa=1.2e5), equilibrium_state(c0, 0.0254, p_b_pa=1.2e5)
    s[STATE_SPOOL] = s0[STATE_SPOOL] = 10.0  # fully open, choked inflow
    actuator_substep(s, 0.0254, 10.0, c, DT)
    actuator_substep(s0, 0.0254, 10.0, c0, DT)
    assert s[STATE_MDOT_A] / s0[STATE_MDOT_A] == pytest.approx(1.8e-6 / 1.05e-5, rel=1e-12)


# -- the loop's output timing -------------------------------------------------------------------
def _pid_run(timing=None, seconds=0.6, sensors=None):
    params = TestbedParams() if timing is None else TestbedParams().replace(timing=timing)
    plant = Testbed(params, sensors)
    ctrl = registry()["pid"](registry()["pid"].Params())
    return simulate(plant, ctrl, Sine(0.0254, 0.01, 2.0), seconds), plant


@pytest.mark.parametrize("periods, ticks", [(1, 0), (3, 0), (0, 4), (1, 2)])
def test_output_delay_equals_the_setting(periods, ticks):
    timing = {"control_delay_periods": periods, "delay_ticks": ticks}
    tr, _ = _pid_run(timing)
    div = 10  # the PID at 100 Hz on the 1 kHz loop
    cmd, f_ref = tr["x_cmd"], tr["x_f_ref"]
    d = periods * div + ticks
    # the force reference acting at tick i is the command computed d ticks earlier
    np.testing.assert_array_equal(f_ref[d:], cmd[:-d])
    lags = [k for k in range(0, 60) if np.array_equal(f_ref[60:], cmd[60 - k:len(cmd) - k])]
    assert lags == [d]
    ideal, _ = _pid_run()
    np.testing.assert_array_equal(ideal["x_f_ref"], ideal["x_cmd"])  # no delay in the ideal loop
    assert not np.array_equal(ideal["x"], tr["x"])


def test_jitter_and_overruns():
    timing = {"control_delay_periods": 1, "jitter_ticks": 3, "overrun_probability": 0.2}
    tr, plant = _pid_run(timing, seconds=1.0)
    cmd, f_ref = tr["x_cmd"], tr["x_f_ref"]
    # every acting value was computed 10..13 ticks earlier (or is held from an older step)
    for i in range(20, len(cmd)):
        assert any(f_ref[i] == cmd[i - k] for k in range(10, 40))
    steps = 100
    assert 0.1 * steps < sum(plant_overruns(tr, plant)) < 0.3 * steps


def plant_overruns(tr, plant):
    """Lost outputs, from the trace: steps whose command never acted."""
    cmd, f_ref = tr["x_cmd"], tr["x_f_ref"]
    computed = [cmd[i] for i in range(0, len(cmd), 10)]
    acted = set(f_ref.tolist())
    return [1 for v in computed[1:-2] if v not in acted]


def test_a_queued_zero_delay_equals_the_ideal_loop_bit_for_bit():
    # overrun_probability 1e-300 turns the queue on without ever dropping an output
    timing = {"overrun_probability": 1e-300}
    tr, _ = _pid_run(timing)
    ideal, _ = _pid_run()
    for k in ideal.data:
        np.testing.assert_array_equal(tr[k], ideal[k], err_msg=k)


def test_all_options_at_their_neutral_values_equal_the_ideal_plant_bit_for_bit():
    p = TestbedParams()
    a = p.actuator
    neutral = p.replace(actuator={"valve": {"plant_area_max_m2": a.valve.area_max_m2},
                                  "cylinder": {"tube_length_m": 0.0, "tube_bore_m": 4e-3}})
    sens = SensorParams(pressure_offset_pa=0.0, pressure_cutoff_hz=0.0, velocity="true",
                        velocity_average_ticks=7, velocity_cutoff_hz=30.0)
    tr = simulate(Testbed(neutral, sens), registry()["pid"](registry()["pid"].Params()),
                  Sine(0.0254, 0.01, 2.0), 0.5)
    ideal, _ = _pid_run(seconds=0.5)
    for k in ideal.data:
        np.testing.assert_array_equal(tr[k], ideal[k], err_msg=k)


# -- sensors ----------------------------------------------------------------------------------
def test_quantised_positions_lie_on_the_grid_and_only_positions_change():
    q = 6.2e-6
    sens = SensorParams(position_quantum_m=q)
    plant, ideal = Testbed(sensors=sens), Testbed()
    for p in (plant, ideal):
        p.reset([0.0254], np.random.default_rng(0))
    for k in range(50):
        u = np.array([5.25 + 0.8 * math.sin(k / 7)])
        plant.advance(5, u)
        ideal.advance(5, u)
        y, y0 = plant.measure()[0], ideal.measure()[0]
        assert abs(y.x_m / q - round(y.x_m / q)) < 1e-6
        assert abs(y.x_m - y0.x_m) <= q / 2 + 1e-15
        assert (y.p_a_pa, y.p_b_pa) == (y0.p_a_pa, y0.p_b_pa)


def test_arm_quantised_strokes_lie_on_the_grid():
    from pneuarm.plants.arm import geometry as geo
    from pneuarm.plants.arm.plant import ArmPlant

    q = 6.2e-6
    arm = ArmPlant(sensors=SensorParams(position_quantum_m=q))
    arm.reset(np.radians([41.0, -118.0]), np.random.default_rng(0))
    arm.advance(50, np.array([5.6, 5.0]))
    y = arm.measure()
    for i, fn in enumerate((geo.stroke_from_theta13, geo.stroke_from_theta35)):
        s = float(fn(y[i].x_m, arm.arm))
        assert abs(s / q - round(s / q)) < 1e-4
        assert abs(s - arm.strokes[i]) <= q / 2 + 1e-9


def test_pressure_sensor_bandwidth_and_offset():
    f_c, std = 160.0, 1700.0
    ps = make_sensing(SensorParams(pressure_cutoff_hz=f_c, pressure_offset_pa=std), 1)
    reset_sensing(ps, np.random.default_rng(3), np.array([[3e5, 3e5]]), 0.0)
    off = ps.offset[0].copy()
    assert np.all(off != 0.0) and np.all(np.abs(off) < 5 * std)
    for k in range(1, 11):  # a 1 bar step on chamber a, read at 1 kHz
        pa, pb = read_pressures(ps, 0, k * 1e-3, 4e5, 3e5)
    expected = 4e5 - 1e5 * math.exp(-2 * math.pi * f_c * 10e-3)
    assert pa - off[0] == pytest.approx(expected, rel=1e-12)
    assert pb - off[1] == pytest.approx(3e5, rel=1e-12)


def test_sensor_options_do_not_touch_the_open_loop_physics():
    from pneuarm.references import Steps

    sens = SensorParams(pressure_offset_pa=1700.0, pressure_cutoff_hz=160.0, pressure_noise_pa=500.0,
                        position_quantum_m=6.2e-6, position_noise_m=3e-6, force_noise_n=0.1)
    ol = registry()["open-loop"]
    runs = [simulate(Testbed(sensors=s), ol(ol.Params()), Steps((5.6, 4.9), 0.1), 0.4, x0=[0.0254])
            for s in (sens, None)]
    for k in runs[1].data:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)


# -- the preset -------------------------------------------------------------------------------
def test_every_preset_value_is_a_real_key_sourced_in_its_field():
    for plant, scopes in HARDWARE_PRESET.items():
        ps = plant_params(plant)
        rows = {name: source for name, _, _, source in ps.rows()}
        srows = {name: source for name, _, _, source in SensorParams().rows()}
        for key in scopes["plant"]:
            assert key in rows, key
            assert "hardware preset" in rows[key] or "preset" in rows[key], key
        for key in scopes["sensors"]:
            assert "hardware preset" in srows[key], key
        pt, st = apply_preset(plant, {"preset": "hardware"}, {})
        ps.with_overrides(pt, prefix="plant")  # every value inside its range
        SensorParams().with_overrides(st, prefix="sensors")


def test_preset_through_the_grammar_and_explicit_values_win():
    scn = load_scenario("testbed-sine", ["plant.preset=hardware", "sensors.position_noise_m=1e-5"])
    assert scn.plant_params.actuator.valve.plant_area_max_m2 == 1.8e-6
    assert scn.plant_params.timing.control_delay_periods == 1
    assert scn.sensors.position_quantum_m == 6.2e-6
    assert scn.sensors.position_noise_m == 1e-5
    arm = load_scenario("arm-track", ["plant.preset=hardware", "duration_s=0.3"])
    assert arm.plant_params.arm.cylinder1.supply_droop_pa_s_per_kg == 1.5e7
    assert arm.plant_params.actuator.gas.heat_time_constant_s == 0.9


def test_unknown_preset_names_key_and_value():
    with pytest.raises(ValueError, match=r"plant.preset.*'lab'"):
        load_scenario("testbed-sine", ["plant.preset=lab"])
    with pytest.raises(ValueError, match=r"heat_time_constant_s = -1"):
        load_scenario("testbed-sine", ["plant.actuator.gas.heat_time_constant_s=-1"])
    with pytest.raises(ValueError, match=r"control_delay_periods = 1.5"):
        load_scenario("arm-track", ["plant.timing.control_delay_periods=1.5"])


# -- eq. 30 as a metric -------------------------------------------------------------------------
def test_pressure_stiffness_of_eq30_equals_the_isothermal_force_slope():
    from pneuarm.experiments.metrics import pressure_stiffness
    from pneuarm.pneumatics.cylinder import STATE_F

    a = ActuatorParams().replace(gas={"thermo": "isothermal"})
    c = actuator_const(a)
    x, h = 0.018, 1e-7
    s = equilibrium_state(c, x, force_n=40.0)
    k30 = float(pressure_stiffness(np.array([x]), s[STATE_P_A], s[STATE_P_B], c)[0])
    f = []
    for dx in (-h, h):  # closed chambers, isothermal (eq. 28): the slope eq. 29-30 describe
        s1 = s.copy()
        compress(s1, x + dx, c)
        f.append(s1[STATE_F])
    assert k30 == pytest.approx(-(f[1] - f[0]) / (2 * h), rel=1e-6)


def test_ablation_effects_are_the_presets_own_values():
    from pneuarm.study.fidelity import EFFECTS, effect_values

    for plant in ("testbed", "arm"):
        preset = effect_values(plant, "hardware preset")
        union: dict = {}
        for e in EFFECTS:
            if e not in ("ideal", "hardware preset"):
                single = effect_values(plant, e)
                assert single and all(preset[k] == v for k, v in single.items()), (plant, e)
                assert not set(single) & set(union), (plant, e)  # effects do not overlap
                union.update(single)
        # every preset value is in exactly one effect, except the load cell nothing reads
        assert set(preset) - set(union) <= {"sensors.force_noise_n"}


def test_pressure_and_stroke_dependent_friction_scale_the_kernels_seal_friction():
    from pneuarm.plants import kernel
    from pneuarm.pneumatics.cylinder import friction_scale, friction_slope

    for gains, x in (({"pressure_gain": 0.5}, 0.0254), ({"stroke_gain": 0.3}, 0.04)):
        p = TestbedParams().replace(actuator={"friction": gains})
        plant, ideal = Testbed(p), Testbed()
        for pl in (plant, ideal):
            pl.reset([x], np.random.default_rng(0))
            pl.states[0, STATE_P_A] += 1e5  # raise the mean chamber pressure
            pl.data.qvel[pl._v_cart] = 0.02
        c = plant.const
        expected = friction_scale(plant.states[0], x, c)
        p_mid = 0.5 * (c.p_s + c.p_e)
        p_mean = 0.5 * (plant.states[0, STATE_P_A] + plant.states[0, STATE_P_B])
        analytic = (1 + 0.5 * (p_mean - p_mid) / p_mid) if "pressure_gain" in gains else (1 + 0.3 * (2 * x / c.stroke - 1))
        assert analytic != 1.0
        assert expected == pytest.approx(analytic, rel=1e-12)
        for pl in (plant, ideal):
            kernel.pneumatics_substep(pl.data.qpos, pl.data.qvel, pl.data.ctrl, pl.model.dof_damping,
                                      pl.states, kernel.actuator_table(pl.consts), np.array([c.u_off]),
                                      np.array([pl._q_cart]), np.array([pl._v_cart]),
                                      np.array([pl.model.actuator("piston_force").id]), DT)
        d, d0 = plant.model.dof_damping[plant._v_cart], ideal.model.dof_damping[ideal._v_cart]
        assert d0 == pytest.approx(friction_slope(0.02, c))
        # the kernel scales with the pressures after the substep's flows (the state it acts from)
        assert d / d0 == pytest.approx(friction_scale(plant.states[0], x, c), rel=1e-12)
        assert d / d0 == pytest.approx(analytic, rel=1e-3)


# -- velocity by differentiating the measured position (§4.2.6, §5.4.2) ------------------------
def _differentiated(t, x, n_avg, cutoff_hz):
    """The rig's velocity from measured positions, computed here independently: n-sample
    backward differences (fewer at the start, 0 at the first sample), then a first-order
    low-pass (scipy's lfilter) if cutoff_hz > 0."""
    from scipy.signal import lfilter

    k = np.arange(len(x))
    k0 = np.maximum(k - n_avg, 0)
    dt = t - t[k0]
    raw = np.where(dt > 0, (x - x[k0]) / np.where(dt > 0, dt, 1.0), 0.0)
    if not cutoff_hz:
        return raw
    alpha = 1.0 - math.exp(-2 * math.pi * cutoff_hz * (t[1] - t[0]))
    return lfilter([alpha], [1.0, alpha - 1.0], raw)


@pytest.mark.parametrize("n_avg, cutoff_hz", [(1, 0.0), (4, 0.0), (4, 40.0)])
def test_differentiated_velocity_is_the_filtered_difference_of_the_measured_positions(n_avg, cutoff_hz):
    sens = SensorParams(position_quantum_m=6.2e-6, position_noise_m=3e-6, velocity="differentiated",
                        velocity_average_ticks=n_avg, velocity_cutoff_hz=cutoff_hz)
    plant = Testbed(sensors=sens)
    plant.reset([0.0254], np.random.default_rng(1))
    t, x, v, q_dot, v_true = [], [], [], [], []
    for k in range(300):
        y = plant.measure()[0]
        ctx = plant.control_state()
        t.append(k * 1e-3)
        x.append(y.x_m)
        v.append(y.v_m_per_s)
        q_dot.append(ctx.q_dot[0])
        v_true.append(plant.v_m_per_s)
        plant.advance(5, np.array([5.25 + 0.6 * math.sin(k / 25)]))
    t, x, v = np.array(t), np.array(x), np.array(v)
    assert np.all(np.abs(x / 6.2e-6 - np.round(x / 6.2e-6)) < 1e-6)  # measured: on the A/D grid
    np.testing.assert_allclose(v, _differentiated(t, x, n_avg, cutoff_hz), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(q_dot, v)  # the ControlState the adapters read carries it too
    assert np.max(np.abs(np.array(v_true))) > 0.01  # the cart moved
    assert not np.allclose(v, v_true, atol=1e-4)  # and what the controllers see is not the truth


def test_the_mpc_sees_the_differentiated_velocity_in_closed_loop():
    # no position noise: the measured position at tick i is the quantised trace position at
    # the end of tick i - 1, so the velocity the MPC saw can be recomputed from the trace
    q = 6.2e-6
    sens = SensorParams(position_quantum_m=q, velocity="differentiated", velocity_average_ticks=4,
                        velocity_cutoff_hz=50.0)
    cls = registry()["mpc-v1"]
    ctrl = cls(cls.Params(friction="additive", friction_velocity="estimate"))
    x0 = 0.0254
    tr = simulate(Testbed(sensors=sens), ctrl, Sine(x0, 0.01, 2.0), 0.6)
    x_meas = q * np.round(np.concatenate([[x0], tr["x"][:-1]]) / q)
    t = np.arange(len(x_meas)) * 1e-3
    v = _differentiated(t, x_meas, 4, 50.0)
    diags = tr.diagnostics[0]
    assert len(diags) == 60
    for d in diags:
        i = int(round(d["t"] * 1e3))
        assert d["v_est_m_per_s"] == pytest.approx(v[i], rel=1e-9, abs=1e-12), d["t"]
        # the additive compensation (eq. 94) is eq. 12 at that velocity
        from pneuarm.pneumatics.cylinder import friction_force
        assert d["f_friction_comp_n"] == pytest.approx(friction_force(v[i], actuator_const(ActuatorParams())), rel=1e-12)


def test_estimators_return_the_rigs_velocity_and_keep_their_own_acceleration():
    from pneuarm.control.estimators import DifferenceEstimator, KalmanDerivatives
    from pneuarm.signals import Measurement, PlantInfo

    info = PlantInfo(actuator=ActuatorParams(), moving_mass_kg=3.0, x_min_m=0.0, x_max_m=0.05, dt_s=0.01)
    for est_cls in (lambda: KalmanDerivatives(info), lambda: DifferenceEstimator(info, 20.0)):
        with_v, without = est_cls(), est_cls()
        for k in range(20):
            y = Measurement(t=k * 0.01, x_m=0.02 + 1e-3 * k, p_a_pa=3.5e5, p_b_pa=3.0e5)
            e0 = without.update(y)
            e1 = with_v.update(y._replace(v_m_per_s=0.123 + k))
            assert e1.v == 0.123 + k
            assert (e1.x, e1.a, e1.j, e1.f_pneu) == (e0.x, e0.a, e0.j, e0.f_pneu)


def test_arm_control_state_carries_the_differentiated_joint_rates():
    from pneuarm.plants.arm.plant import ArmPlant

    arm = ArmPlant(sensors=SensorParams(velocity="differentiated", velocity_average_ticks=2))
    ideal = ArmPlant()
    for p in (arm, ideal):
        p.reset(np.radians([41.0, -118.0]), np.random.default_rng(0))
    th = []
    for _ in range(6):
        ys, y0 = arm.measure(), ideal.measure()
        assert [y.x_m for y in ys] == [y.x_m for y in y0]  # no position noise: the same angles
        assert all(math.isnan(y.v_m_per_s) for y in y0)
        th.append([y.x_m for y in ys])
        np.testing.assert_array_equal(arm.control_state().q_dot, [y.v_m_per_s for y in ys])
        np.testing.assert_array_equal(ideal.control_state().q_dot, ideal.theta_dot)
        for p in (arm, ideal):
            p.advance(5, np.array([5.6, 5.0]))
    th = np.array(th)
    np.testing.assert_allclose(arm.control_state().q_dot, (th[-1] - th[-3]) / 2e-3, rtol=1e-9)


# -- tubing between valve and cylinder: volume and transport delay --------------------------
@pytest.mark.parametrize("length_m, substeps", [(0.1, 1), (0.3, 4), (0.35, 5), (1.0, 15)])
def test_tube_delays_the_valves_effect_on_the_chamber_by_its_substeps(length_m, substeps):
    from pneuarm.pneumatics.cylinder import STATE_TUBE, transport_delay_substeps

    a = ActuatorParams().replace(valve={"model": "overlapped"}, cylinder={"tube_length_m": length_m})
    c = actuator_const(a)
    c_sound = math.sqrt(1.4 * 287.0 * 293.15)
    assert c.tube_delay_s == pytest.approx(length_m / c_sound, rel=1e-12)
    assert transport_delay_substeps(c, DT) == substeps == round(length_m / c_sound / DT)
    c0 = c._replace(tube_delay_s=0.0)  # the same chambers (tube volume included), no delay
    x = 0.02
    s, s0 = equilibrium_state(c, x), equilibrium_state(c0, x)
    p_init = s[STATE_P_A]
    pa, pa0, spool, spool0 = [], [], [], []
    for _ in range(40):  # a step of the valve voltage at substep 0; the piston held
        actuator_substep(s, x, 7.5, c, DT)
        actuator_substep(s0, x, 7.5, c0, DT)
        pa.append(s[STATE_P_A])
        pa0.append(s0[STATE_P_A])
        spool.append(s[STATE_SPOOL])
        spool0.append(s0[STATE_SPOOL])
    assert spool == spool0  # the spool itself moves at once; its effect on the chamber waits
    assert pa0[0] != p_init  # without the delay the first substep's flow changes the pressure
    assert pa[:substeps] == [p_init] * substeps  # with it, nothing for `substeps` substeps
    assert pa[substeps] != p_init
    assert pa[substeps:] == pa0[:len(pa0) - substeps]  # then the undelayed response, shifted
    assert np.all(s[STATE_TUBE:STATE_TUBE + substeps] == np.array(spool[::-1][:substeps]))


def test_tube_volume_adds_to_both_dead_volumes_and_the_testbed_sees_the_step_late():
    from pneuarm.pneumatics.cylinder import STATE_M_B

    p = TestbedParams().replace(actuator={"valve": {"model": "overlapped"},
                                          "cylinder": {"tube_length_m": 0.3, "tube_bore_m": 2.5e-3}})
    c, c_ideal = actuator_const(p.actuator), actuator_const(TestbedParams().actuator)
    v_tube = math.pi / 4 * 2.5e-3**2 * 0.3
    assert c.v_dead_a == pytest.approx(c_ideal.v_dead_a + v_tube, rel=1e-15)
    assert c.v_dead_b == pytest.approx(c_ideal.v_dead_b + v_tube, rel=1e-15)
    plant = Testbed(p)
    plant.reset([0.0254], np.random.default_rng(0))
    s = plant.states[0]
    va, vb = chamber_volumes(0.0254, c)
    assert s[STATE_M_A] == pytest.approx(s[STATE_P_A] * va / (c.r_gas * c.t_supply), rel=1e-12)
    assert s[STATE_M_B] == pytest.approx(s[STATE_P_B] * vb / (c.r_gas * c.t_supply), rel=1e-12)
    p0 = s[STATE_P_A]
    for k in range(6):  # a valve step through the MuJoCo plant, one substep at a time
        plant.advance(1, np.array([7.5]))
        assert (plant.states[0, STATE_P_A] == p0) == (k < 4), k


def test_a_tube_too_long_for_the_state_names_the_key():
    p = TestbedParams().replace(timestep_s=1e-4, actuator={"cylinder": {"tube_length_m": 2.0}})
    with pytest.raises(ValueError, match=r"plant.actuator.cylinder.tube_length_m.*58 substeps"):
        Testbed(p)
    with pytest.raises(ValueError, match=r"tube_length_m = 2.5"):
        load_scenario("testbed-sine", ["plant.actuator.cylinder.tube_length_m=2.5"])


def test_sensor_keys_are_rejected_by_name_where_no_plant_honours_them():
    with pytest.raises(ValueError, match=r"'sensors.force_noise_n' is not a key of this custom scenario"):
        load_scenario("pendulum-hold", ["sensors.force_noise_n=0.1"])  # a robot has no load cell
    assert load_scenario("pendulum-hold", ["sensors.velocity=differentiated"]).sensors.velocity == "differentiated"
    with pytest.raises(ValueError, match=r"sensors.velocity = 'diff'"):
        load_scenario("testbed-sine", ["sensors.velocity=diff"])
    scn = load_scenario("arm-track", ["plant.preset=hardware", "duration_s=0.3"])
    assert (scn.sensors.velocity, scn.sensors.velocity_average_ticks) == ("differentiated", 4)
    assert scn.plant_params.arm.cylinder2.tube_length_m == 0.3


def test_tube_runs_the_same_in_the_compiled_ticks_and_the_python_loop():
    p = TestbedParams().replace(actuator={"cylinder": {"tube_length_m": 0.3}})
    runs = [simulate(Testbed(p), registry()["pid"](registry()["pid"].Params()), Sine(0.0254, 0.01, 2.0),
                     0.5, compiled=c) for c in (True, False)]
    assert runs[0].compiled_ticks > 400 and runs[1].compiled_ticks == 0
    for k in runs[1].data:
        np.testing.assert_array_equal(runs[0][k], runs[1][k], err_msg=k)
    ideal, _ = _pid_run(seconds=0.5)
    assert not np.array_equal(runs[0]["x_p_a"], ideal["x_p_a"])
