"""The main job (issue: pneumatic arm under per-joint MPC, §6.3-6.4): tracking, compliance,
impacts, stiffness bounds, mixed control, recording; and the arm plant's pneumatic coupling."""

import dataclasses
import math

import numpy as np
import pytest

from pneuarm.params import ActuatorParams, ValveParams
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.params import default_arm_params
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.plants.hand import strike_force_bound_n
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import list_scenarios, load_scenario

ARM_SCENARIOS = [name for name in list_scenarios() if name.startswith("arm-")]


def _run(name, *sets):
    metrics, trace, plant = simulate_scenario(load_scenario(name, list(sets)))
    return metrics, (trace, plant)


def _errors_deg(trace):
    return (np.degrees(trace["theta13"] - trace["theta13_ref"]), np.degrees(trace["theta35"] - trace["theta35_ref"]))


@pytest.fixture(scope="module")
def track():
    return _run("arm-track", "duration_s=12")


def test_arm_track_tracks_both_joints(track):
    """Fig. 55: both joints track; measured 0.15 deg / 0.46 deg, 0.09 / 0.29 mm at the pistons."""
    metrics, _ = track
    j13, j35 = metrics["joints"]["theta13"], metrics["joints"]["theta35"]
    assert j13["rmse_deg"] < 0.4 and j35["rmse_deg"] < 1.0
    # the thesis's arm: under 2 mm RMSE at the piston (§6.4.1)
    assert j13["rmse_piston_mm"] < 2.0 and j35["rmse_piston_mm"] < 2.0
    assert j13["max_abs_error_deg"] < 2.0 and j35["max_abs_error_deg"] < 4.0
    assert metrics["mpc"]["fallback_steps"] == 0


def test_push_on_link3_deflects_and_returns_without_large_overshoot():
    """§6.4.2, Fig. 56: 9 N on link 3 (0.7 N m on θ13). Measured (docs/arm_control.md): the
    unbounded MPC (K_max = 1000 N m/rad) gives way by 0.9 deg; a bound of 2 N m/rad by
    10.5 deg (the band |τ| <= K_max |e| plus seal friction hold the rest). Both settle back
    within 1.5 s of the release without overshooting by more than 40 % of the deflection."""
    deflections = {}
    for k_max in (1000.0, 2.0):
        metrics, (trace, _) = _run("arm-push-link3", "duration_s=11",
                                   f"joints.theta13.controller.k_max_nm_per_rad={k_max}")
        e13, _ = _errors_deg(trace)
        defl = deflections[k_max] = metrics["joints"]["theta13"]["max_deflection_deg"]
        t = trace["t"]
        t_end = 7.5  # the first push: 5.0 s + 2.5 s
        after = t > t_end
        sign = np.sign(e13[(t > 6.0) & (t < t_end)].mean())
        late = (t > t_end + 1.5) & (t < 11.0)
        assert np.abs(e13[late]).max() < 1.0 + 0.05 * defl
        assert (-sign * e13[after]).max() < 0.4 * defl + 0.5
    assert 0.3 < deflections[1000.0] < 3.0
    assert 6.0 < deflections[2.0] < 40.0
    assert deflections[2.0] > 5.0 * deflections[1000.0]


@pytest.fixture(scope="module")
def impacts():
    return _run("arm-impacts"), _run("arm-impacts-pid")


def test_mpc_lowers_impact_forces_compared_with_stiff_pid(impacts):
    (m_mpc, (tr_mpc, _)), (m_pid, (tr_pid, _)) = impacts
    t = tr_mpc["t"]
    peaks = []
    for start in (4.0, 7.0, 10.0, 13.0):
        w = (t >= start) & (t < start + 1.0)
        peaks.append((tr_mpc["contact_n"][w].max(), tr_pid["contact_n"][w].max()))
    for mpc, pid in peaks:
        assert mpc < pid  # the point of compliance: same strike, lower force
    # the default strike (0.6 m/s): below the hand's impact on an immovable link (the hand is a
    # human hand since issue 26: 54.6 N here, where a kinematic hand with MuJoCo's default soft
    # contact gave 29 N, under §2.2.4's 50 N)
    assert peaks[0][0] < strike_force_bound_n(0.6, 0.03)
    assert m_mpc["max_contact_force_n"] < m_pid["max_contact_force_n"]


def test_impacts_and_min_moment_arm_excursion_recover(impacts):
    (m_mpc, (tr, plant)), _ = impacts
    assert np.all(np.isfinite(tr["theta13"])) and np.all(np.isfinite(tr["theta13_p_a"]))
    # the last strike drives θ13 towards its minimum-moment-arm end (11 deg, 7 mm)
    late = tr["t"] > 13.0
    assert np.degrees(tr["theta13"][late].min()) < 30.0
    # and the arm is back to tracking at the end
    e13, e35 = _errors_deg(tr)
    end = tr["t"] > 15.0
    assert np.sqrt(np.mean(e13[end] ** 2)) < 1.5 and np.sqrt(np.mean(e35[end] ** 2)) < 1.5


def test_lower_theta35_bound_raises_its_deflection_and_spares_theta13():
    """Fig. 61: the same push in each period of 15, 10, 5 N m/rad on θ35."""
    metrics, (trace, _) = _run("arm-stiffness-steps")
    e13, e35 = _errors_deg(trace)
    t = trace["t"]
    defl35, defl13 = [], []
    for t0, t1 in trace.disturbance_windows:
        w = (t >= t0) & (t < t1 + 0.5)
        defl35.append(np.abs(e35[w]).max())
        defl13.append(np.abs(e13[w]).max())
    assert defl35[0] < defl35[1] < defl35[2]  # measured 7.2, 9.8, 16.2 deg
    assert defl35[2] > 1.8 * defl35[0]
    rmse13 = [np.sqrt(np.mean(e13[(t > a) & (t < b)] ** 2)) for a, b in ((2, 5), (12, 15), (22, 25))]
    assert max(rmse13) < 1.5 * min(rmse13) + 0.05  # θ13 hardly notices
    assert trace["theta35_k_max"][0] == 15.0 and trace["theta35_k_max"][-1] == 5.0


def test_mpc_joint_takes_the_compliance_beside_a_stiff_pid():
    """Fig. 60: MPC on θ13, stiff PID on θ35: the push deflects the MPC joint more."""
    metrics, _ = _run("arm-mpc-pid", "duration_s=9")
    j13, j35 = metrics["joints"]["theta13"], metrics["joints"]["theta35"]
    assert j13["controller"] == "mpc-v1" and j35["controller"] == "pid"
    assert j13["max_deflection_deg"] > 2.0 * j35["max_deflection_deg"]


def test_theta13_bound_raises_its_error_and_theta35_motion_hardly_disturbs_it():
    """Fig. 62 (§6.4.3): θ13 at 40 N m/rad tracks measurably worse than unbounded; θ35 is held
    until 10 s and then follows its sine; its motion hardly changes θ13's error. Measured
    (13 s runs): θ13 RMSE over 2-10 s 0.23 deg bounded vs 0.05 deg unbounded; over 10.5-13 s
    the bounded θ13 error is the same with θ35 moving or held throughout."""
    t_switch = 10.0

    def run(*sets):
        _, (tr, _) = _run("arm-theta13-bound", "duration_s=13", *sets)
        t, (e13, _) = tr["t"], _errors_deg(tr)
        return t, e13, np.degrees(tr["theta35"]), np.degrees(tr["theta35_ref"])

    rms = lambda e, w: float(np.sqrt(np.mean(e[w] ** 2)))  # noqa: E731
    t, e13, th35, r35 = run()
    _, e13_free, _, _ = run("joints.theta13.controller.k_max_nm_per_rad=1000")
    _, e13_held, th35_held, _ = run("joints.theta35.reference.amplitude_deg=0")
    before, after = (t > 2.0) & (t < t_switch), t > t_switch + 0.5
    # the bound binds: θ13 tracks measurably worse than under the unbounded MPC
    assert rms(e13, before) > 2.5 * rms(e13_free, before)
    # θ35 is held (constant reference, joint nearly still), then moves over most of its sine
    assert np.ptp(r35[t < t_switch]) == 0.0
    assert np.ptp(th35[before]) < 1.0 and np.ptp(th35[after]) > 40.0
    assert np.ptp(th35_held[after]) < 1.0
    # and its motion hardly disturbs θ13: same window, θ35 moving vs held throughout
    assert rms(e13, after) < 1.5 * rms(e13_held, after) + 0.05


@pytest.mark.parametrize("sets", [["joints.theta13.feedforward=\"full\"", "joints.theta35.feedforward=\"full\""],
                                  ["joints.theta13.model_update_s=0.1", "joints.theta35.model_update_s=0.1"],
                                  ["joints.theta13.controller=\"mpc-v2\"", "joints.theta35.controller=\"mpc-v2\""]],
                         ids=["cross-joint-feedforward", "ltv-model", "mpc-v2"])
def test_arm_control_options_track(sets):
    metrics, _ = _run("arm-track", "duration_s=5", *sets)
    assert metrics["joints"]["theta13"]["rmse_deg"] < 1.0
    assert metrics["joints"]["theta35"]["rmse_deg"] < 2.0


@pytest.mark.parametrize("name", ARM_SCENARIOS)
def test_every_arm_scenario_loads_and_builds(name):
    from pneuarm.scenarios.run import build_run

    plant, axes, events, _ = build_run(load_scenario(name))
    for j, ref in enumerate(ax.reference for ax in axes):
        lo, hi = plant.ranges[j]
        th = ref(np.linspace(0, load_scenario(name).duration_s, 200))
        assert lo <= th.min() and th.max() <= hi, name


def test_same_seed_same_arm_run():
    a, (ta, _) = _run("arm-push-link5", "duration_s=2", "sensors.position_noise_m=1e-5")
    b, (tb, _) = _run("arm-push-link5", "duration_s=2", "sensors.position_noise_m=1e-5")
    assert np.array_equal(ta["theta13"], tb["theta13"]) and np.array_equal(ta["theta35_p_b"], tb["theta35_p_b"])


def test_tabulated_moment_arms_and_gravity_match_the_exact_models():
    plant = ArmPlant()
    rng = np.random.default_rng(0)
    for _ in range(200):
        th = np.array([rng.uniform(*plant.ranges[0]), rng.uniform(*plant.ranges[1])])
        exact = [geo.moment_arm_1(th[0], plant.arm), geo.moment_arm_2(th[1], plant.arm)]
        assert plant.moment_arms(th) == pytest.approx(np.ravel(exact), abs=1e-8)
        assert plant.gravity_torque(th) == pytest.approx(plant.dynamics.gravity(th), abs=1e-3)


def test_arm_hangs_with_closed_valves_and_falls_without_pressure():
    """The holding pressures balance gravity exactly; vented chambers let it fall to a stop."""
    closed = ArmPlant(actuator=ActuatorParams(valve=ValveParams(model="overlapped")))
    th0 = (math.radians(40.0), math.radians(-118.0))
    closed.reset(th0, np.random.default_rng(0))
    u = np.array([c.u_off for c in closed.consts])
    for _ in range(1000):
        closed.advance(5, u)
    assert np.degrees(np.abs(closed.theta - np.array(th0))).max() < 0.05
    arm = default_arm_params()
    no_supply = {f"cylinder{k}": dataclasses.replace(getattr(arm, f"cylinder{k}"), p_supply_pa=101500.0)
                 for k in (1, 2)}  # supply off: the regulator at atmosphere
    vented = ArmPlant(arm=dataclasses.replace(arm, **no_supply))
    vented.reset(th0, np.random.default_rng(0), pressurised=False)
    open_valves = np.array([c.u_max for c in vented.consts])  # both chambers to atmosphere
    for _ in range(3000):
        vented.advance(5, open_valves)
    assert np.all(np.isfinite(vented.states)) and np.all(np.isfinite(vented.theta))
    lo13, hi13 = vented.ranges[0]
    assert np.degrees(vented.theta[0]) == pytest.approx(np.degrees(hi13), abs=1.0)  # on its stop
    assert np.abs(vented.theta_dot).max() < 0.05


def test_arm_recording_has_every_entity(tmp_path):
    from pneuarm.cli import main
    from pneuarm.sim.record import rrd_entity_rows, rrd_horizons

    assert main(["run", "--duration", "3", "--out", str(tmp_path)]) == 0  # default: arm-track
    rows = rrd_entity_rows(tmp_path / "recording.rrd")
    for entity in ("/joints/theta13_deg", "/pistons/stroke_mm", "/pressures/cylinder1_bar",
                   "/valves/voltage_v", "/forces/piston1_n", "/forces/interaction_n",
                   "/bounds/k_max_nm_per_rad"):
        assert rows[entity] == 3001  # 1 kHz for 3 s (+ the static series names)
    for body in ("link3", "link5", "piston2b", "barrel4a"):  # the MJCF's bodies
        assert rows[f"/arm/bodies/{body}"] == 150  # 50 Hz poses
    for joint in ("theta13", "theta35"):
        assert rows[f"/mpc/{joint}/band_nm"] == 301  # every 100 Hz MPC step
        assert len(rrd_horizons(tmp_path / "recording.rrd", f"/mpc/{joint}/plan")) == 30  # 10 Hz
        assert any(e.startswith(f"/mpc/{joint}/active/") for e in rows)  # one lane per constraint


def test_joint_estimators_work_in_joint_units():
    """An LQT on both joints (its Kalman filter and force feedback in N m and rad) tracks
    arm-track's sines: measured 0.16 deg / 0.26 deg over 5 s. Before the estimators read the
    joint torque (Measurement.f_n) and converted their piston-unit noise and friction figures
    by the moment arm, they fed the piston force in N back as a torque: 35 deg / 38 deg, both
    joints parked on a stop."""
    sets = ["duration_s=3"]
    for j, limit in (("theta13", 10.0), ("theta35", 3.0)):
        sets += [f'joints.{j}.controller="lqt"', f"joints.{j}.controller.q_position=1e4",
                 f"joints.{j}.controller.q_integral=0", f"joints.{j}.controller.viscous_kgm2_per_s=0.05",
                 f"joints.{j}.controller.force_limit_nm={limit}"]
    metrics, _ = _run("arm-track", *sets)
    assert metrics["joints"]["theta13"]["rmse_deg"] < 0.5
    assert metrics["joints"]["theta35"]["rmse_deg"] < 0.8


def test_table_interp_is_np_interp_bit_for_bit():
    """The readout's compiled interpolation (in place of numba's np.interp) gives numpy's
    values exactly: in the cells, on the grid points, at both ends, outside, on a flat
    cell and for NaN; compiled and as plain Python alike."""
    from pneuarm.plants.arm.readout import table_interp

    rng = np.random.default_rng(3)
    xp = np.linspace(-1.3, 0.7, 181)
    fp = np.sin(3.0 * xp) + 0.2 * xp
    fp[40:45] = fp[40]  # a flat stretch
    xs = np.concatenate([rng.uniform(-1.5, 0.9, 2000), xp, [xp[0], xp[-1], np.nextafter(xp[-1], 0.0),
                                                          -np.inf, np.inf, np.nan]])
    want = np.interp(xs, xp, fp)
    for fn in (table_interp, table_interp.py_func):
        got = np.array([fn(float(x), xp, fp) for x in xs])
        np.testing.assert_array_equal(got.view(np.int64)[~np.isnan(want)],
                                      want.view(np.int64)[~np.isnan(want)])
        assert np.isnan(got[np.isnan(want)]).all()
