"""The four benchmark tests on the simulated testbed with the position PID (§4.1)."""

import json

import numpy as np
import pytest

from pneuarm.experiments import OPERATING_POINTS, experiments, run_experiment
from pneuarm.experiments.operating_points import operating_point
from pneuarm.scenarios.overrides import split_experiment_overrides

# short settings keep every test run to a few simulated tens of seconds
SHORT = {
    "sine": {"experiment.duration_s": 4.0},
    "bandwidth": {"experiment.chirp_duration_s": 12.0, "experiment.n_trials": 1,
                  "experiment.segment_s": 4.0},
    "impedance": {"experiment.chirp_duration_s": 15.0, "experiment.n_trials": 1},
    "release": {"experiment.hold_s": 1.0, "experiment.post_s": 2.0},
}
P_ONLY = {"controller.ki_n_per_m_s": 0.0}  # a PD: its stiffness is K_p by construction


def test_ten_operating_points_inside_the_range():
    assert len(OPERATING_POINTS) == 10
    assert len({(op.bias_frac, op.amplitude_frac) for op in OPERATING_POINTS}) == 10
    for op in OPERATING_POINTS:
        assert 0.05 - 1e-12 <= op.bias_frac - op.amplitude_frac
        assert op.bias_frac + op.amplitude_frac <= 0.95 + 1e-12
    assert operating_point("centre-large") is OPERATING_POINTS[1]
    assert operating_point("3") is OPERATING_POINTS[3]
    with pytest.raises(ValueError, match="operating point 10"):
        operating_point(10)


def test_metric_keys_are_unique_across_experiments():
    keys = [k for e in experiments().values() for k in e.metric_keys]
    assert len(keys) == len(set(keys))
    assert sorted(experiments()) == ["bandwidth", "identification", "impedance", "release", "sine"]


@pytest.mark.parametrize("name", sorted(SHORT))
def test_every_experiment_runs_and_writes_metrics(name, tmp_path):
    result = run_experiment(name, "pid", SHORT[name], operating_point=0, out_dir=tmp_path)
    exp = experiments()[name]
    for key in exp.metric_keys:
        assert np.isfinite(float(result.metrics[key])), key
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["experiment"] == name and doc["controller"] == "pid"
    assert doc["operating_point"] == 0 and set(exp.metric_keys) <= set(doc["metrics"])
    assert doc["controller_params"]["kp_n_per_m"] == 6000.0


def test_sine_tracking_is_accurate_and_valid():
    m = run_experiment("sine", "pid", SHORT["sine"]).metrics
    assert 0.0 < m["rmse_mm"] < 3.0  # the SPEC's 2-5 mm "good" target for a 1 Hz sine
    assert m["valid"] and 0.0 < m["nrmsve"] < 15.5


def test_bandwidth_in_the_benchmark_range():
    m = run_experiment("bandwidth", "pid", SHORT["bandwidth"]).metrics
    assert 1.0 < m["bandwidth_hz"] < 15.0 and m["bandwidth_crossed"]
    assert m["chirp_mean_coherence"] > 0.9


def test_impedance_fit_sees_pd_stiffness_and_cart_mass():
    """Z = K + B s + M s^2 of a PD-held 3 kg cart: K near K_p, M near the moving mass."""
    fits = {}
    for kp in (3000.0, 12000.0):
        o = {**SHORT["impedance"], **P_ONLY, "controller.kp_n_per_m": kp}
        fits[kp] = m = run_experiment("impedance", "pid", o).metrics
        assert m["stiffness_n_per_m"] == pytest.approx(kp, rel=0.3)
        assert 2.0 < m["mass_kg"] < 4.5  # 3 kg cart (App. B.2) plus the stinger's share
        assert m["damping_ns_per_m"] > 80.0  # at least K_d
        assert 5.0 <= m["fit_range_hz"] <= 10.0 and m["fit_rmse_db"] < 1.0
    assert fits[12000.0]["stiffness_n_per_m"] > 2.5 * fits[3000.0]["stiffness_n_per_m"]


def test_force_chirp_method_agrees_with_position_method():
    o = {**SHORT["impedance"], **P_ONLY}
    k1 = run_experiment("impedance", "pid", o).metrics["stiffness_n_per_m"]
    k2 = run_experiment("impedance", "pid", {**o, "experiment.method": "force"}).metrics
    assert k2["stiffness_n_per_m"] == pytest.approx(k1, rel=0.3)


def test_release_force_grows_with_gain_and_stiffness_agrees_with_kp():
    out = {}
    for kp in (3000.0, 12000.0):
        o = {**SHORT["release"], **P_ONLY, "controller.kp_n_per_m": kp}
        out[kp] = m = run_experiment("release", "pid", o).metrics
        assert m["perturbation_stiffness_n_per_m"] == pytest.approx(kp, rel=0.15)
        assert m["max_interaction_force_n"] >= m["interaction_force_n"] > 0
        assert m["max_perturbation_mm"] > 0 and m["settling_time_s"] < 2.0
    assert out[12000.0]["interaction_force_n"] > 2.0 * out[3000.0]["interaction_force_n"]
    # the stiffer loop returns faster and ends closer to the set point
    assert out[12000.0]["steady_state_error_mm"] < out[3000.0]["steady_state_error_mm"]


def test_overrides_are_scoped_and_checked():
    from pneuarm.experiments.release import ReleaseParams

    s = split_experiment_overrides({"controller.kp_n_per_m": 1.0, "experiment.hold_s": 2.0,
                                    "plant.actuator.cylinder.p_supply_pa": 6e5}, "pid", ReleaseParams())
    assert s["controller"] == {"kp_n_per_m": 1.0} and s["experiment"] == {"hold_s": 2.0}
    assert s["plant"] == {"actuator": {"cylinder": {"p_supply_pa": 6e5}}}
    with pytest.raises(ValueError, match="did you mean 'controller.kp_n_per_m'"):
        run_experiment("sine", "pid", {"kp_n_per_m": 3.0})  # one grammar: no bare keys
    with pytest.raises(ValueError, match="did you mean 'plant.actuator.cylinder.p_supply_pa'"):
        run_experiment("sine", "pid", {"testbed.actuator.cylinder.p_supply_pa": 6e5})
    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiment("nope", "pid")
    with pytest.raises(ValueError, match="experiment.duration"):
        run_experiment("sine", "pid", {"experiment.duration": 3.0})
    with pytest.raises(ValueError, match="kp_n_per_"):
        run_experiment("sine", "pid", {"controller.kp_n_per_mm": 3.0})
