"""MPC v1/v2 closed loop on the MuJoCo testbed: tracking, stiffness bound, infeasibility."""

import numpy as np
import pytest

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
import pneuarm.experiments.release  # noqa: F401  (registers the release test)
from pneuarm.control.base import make_controller
from pneuarm.experiments.registry import run_experiment
from pneuarm.params import FrictionParams
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.references import Sine
from pneuarm.sim.loop import simulate

# Stated tolerance of the stiffness bound: the perturbation stiffness is F_interaction / e in the
# hold; the interaction force adds what the force loop over-delivers and what static friction
# carries, so we allow 10 % above K_max.
STIFFNESS_TOL = 0.10


def _sine_rmse_mm(name, overrides, duration_s=4.0):
    ctrl = make_controller(name, overrides)
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), duration_s)
    w = trace.window(duration_s / 2)
    return 1e3 * float(np.sqrt(np.mean((w["x"] - w["x_ref"]) ** 2))), trace


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_sine_tracking_1hz(name):
    """1 Hz, 10 mm sine: mm-level error; additive friction compensation improves it (§5.5)."""
    rmse_none, trace = _sine_rmse_mm(name, {})
    rmse_add, _ = _sine_rmse_mm(name, {"friction": "additive"})
    assert rmse_none < 2.5
    assert rmse_add < 0.8 * rmse_none
    m = trace.run_metrics[0]
    assert m["mpc_fallback_steps"] == 0 and m["mpc_solver_failures"] == 0
    d = trace.diagnostics[0][-1]
    assert d["plan_x_m"].shape == (16,) and d["plan_u_n"].shape == (15,)
    assert "active_band" in d and d["solve_us"] > 0.0


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_force_band_respected(name):
    """The applied force reference never leaves the eq. 65 band (soft slacks stay tiny)."""
    ctrl = make_controller(name, {"k_max_n_per_m": 1500.0})
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 3.0)
    band = np.array([d["f_band_n"] for d in trace.diagnostics[0]])
    u = np.array([d["u_mpc_n"] for d in trace.diagnostics[0]])
    assert np.all(np.abs(u) <= band + 0.05)
    assert trace.run_metrics[0]["mpc_band_violation_steps"] == 0


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_perturbation_stiffness_below_bound_ten_operating_points(name):
    """Release test (§4.1.4): F/e in the hold <= K_max (1 + 10 %) at all ten operating points."""
    k_max = 2000.0
    ks = []
    for op in range(10):
        res = run_experiment("release", name, {"controller.k_max_n_per_m": k_max},
                             operating_point=op)
        k = res.metrics["perturbation_stiffness_n_per_m"]
        assert np.isfinite(k)
        ks.append(k)
    assert max(ks) <= k_max * (1 + STIFFNESS_TOL), ks
    assert min(ks) >= 0.5 * k_max  # the bound is used, not just respected


def test_stiffness_levels_off_above_need():
    """§5.5: a high bound is not a target; the observed stiffness stays below it."""
    res = run_experiment("release", "mpc-v1", {"controller.k_max_n_per_m": 50000.0},
                         operating_point=1)
    assert res.metrics["perturbation_stiffness_n_per_m"] < 0.5 * 50000.0


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
@pytest.mark.parametrize("soft", [True, False])
def test_zero_stiffness_bound_completes(name, soft):
    """K_max = B_max = 0: no force allowed; the run completes with the events counted."""
    ov = {"k_max_n_per_m": 0.0, "b_max_ns_per_m": 0.0, "soft_constraints": soft}
    ctrl = make_controller(name, ov)
    # start away from rest force: the rate limit cannot reach F = 0 in one step
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 1.0)
    m = trace.run_metrics[0]
    assert m["mpc_steps"] == 100
    u = np.array([d["u_mpc_n"] for d in trace.diagnostics[0]])
    assert np.max(np.abs(u)) <= 10.0  # never more than one rate step away from zero


def test_hard_band_stays_feasible():
    """Hard band (soft_constraints = false): the band is intersected with the rate limit's
    reach, so every QP has a solution; no fallback, the applied force stays in the band
    except on the steps counted as out of reach."""
    ctrl = make_controller("mpc-v2", {"soft_constraints": False})
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 2.0)
    m = trace.run_metrics[0]
    assert m["mpc_steps"] == 200
    assert m["mpc_fallback_steps"] == 0 and m["mpc_solver_failures"] == 0
    assert m["mpc_slack_steps_admittance"] > 0  # the state rows (soft either way) conflict
    assert m["mpc_band_violation_steps"] <= m["mpc_band_unreachable_steps"]


def test_a_failed_daqp_step_is_rescued_by_piqp():
    """DAQP capped at one iteration fails; PIQP solves the same QP (mpc_solver_rescues) and the
    loop tracks as with DAQP uncapped: no failure, no fallback."""
    ctrl = make_controller("mpc-v1", {"daqp_iter_limit": 1})
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 1.0)
    m = trace.run_metrics[0]
    assert m["mpc_solver_rescues"] > 50 and m["mpc_solver_failures"] == 0
    assert m["mpc_fallback_steps"] == 0
    free = simulate(Testbed(), make_controller("mpc-v1", {}), Sine(0.025, 0.01, 1.0), 1.0)
    err = lambda tr: float(np.sqrt(np.mean((tr["x"] - tr["x_ref"]) ** 2)))  # noqa: E731
    assert err(trace) < 1.2 * err(free) + 1e-4


def test_solver_failure_falls_back():
    """Solvers that cannot finish (DAQP and its PIQP rescue capped at one iteration): the
    shifted plan, then the saturated LQR law, drive the loop; failures and fallbacks are
    counted, nothing raises."""
    ctrl = make_controller("mpc-v1", {"daqp_iter_limit": 1, "max_iter": 1})
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 1.0)
    m = trace.run_metrics[0]
    assert m["mpc_steps"] == 100
    assert m["mpc_solver_failures"] > 0
    assert m["mpc_fallback_steps"] == m["mpc_solver_failures"]
    fb = {d["fallback"] for d in trace.diagnostics[0]}
    assert fb & {"shifted_plan", "lqr"}
    assert np.all(np.isfinite(trace["x"]))


def test_soft_infeasible_counted():
    """The same conflict with soft constraints: every QP solves, slack steps counted."""
    ctrl = make_controller("mpc-v2", {})
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 2.0)
    m = trace.run_metrics[0]
    assert m["mpc_fallback_steps"] == 0 and m["mpc_infeasible_steps"] > 0


def test_cascaded_and_dual_mode_run():
    """Cascaded compensation and dual mode complete and track on the testbed."""
    for ov in ({"friction": "cascaded"}, {"dual_mode": True}, {"friction": "additive",
                                                               "friction_velocity": "reference"}):
        rmse, trace = _sine_rmse_mm("mpc-v2", ov, 3.0)
        assert rmse < 2.5, (ov, rmse)
        assert trace.run_metrics[0]["mpc_solver_failures"] == 0


def test_friction_params_used():
    """The additive term is the shared eq. 12 model: at 0.1 m/s it equals F_C + ... (eq. 12)."""
    ctrl = make_controller("mpc-v1", {"friction": "additive", "friction_velocity": "reference"})
    trace = simulate(Testbed(), ctrl, Sine(0.025, 0.01, 1.0), 1.0)
    comp = np.array([d["f_friction_comp_n"] for d in trace.diagnostics[0]])
    f = FrictionParams()
    assert np.max(np.abs(comp)) <= f.f_static_n + f.c_viscous_kg_per_s * 0.07 + 1e-9
    assert np.max(np.abs(comp)) > 0.9 * f.f_coulomb_n


@pytest.mark.parametrize("k_max", [1000.0, 3000.0])
def test_cascaded_v2_holds_the_bound_under_the_release_push(k_max):
    """With the cart held still, the cascade's predicted velocities are estimator noise; its
    friction model must not turn them into +-F_C flipping each step (which made v2 push along
    the shaker: -2850 N/m at 1 kN/m before ``cascade_smoothing_m_per_s``)."""
    from pneuarm.experiments import run_experiment

    m = run_experiment("release", "mpc-v2", {"controller.k_max_n_per_m": k_max,
                                             "controller.friction": "cascaded"}).metrics
    assert m["perturbation_stiffness_n_per_m"] == pytest.approx(k_max, rel=0.05)


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_testbed_scenario_under_mpc_writes_its_metrics(name, tmp_path):
    """`pneuarm run --scenario testbed-sine --set controller=mpc-v1` wrote no metrics: a counter
    was a numpy integer (a sum of numpy booleans), which JSON refuses."""
    import json

    from pneuarm.scenarios.run import run_scenario
    from pneuarm.scenarios.schema import load_scenario

    scn = load_scenario("testbed-sine", ["duration_s=0.5", f'controller="{name}"'])
    run_scenario(scn, tmp_path, record=False)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["mpc_steps"] == 50 and metrics["mpc_fallback_steps"] == 0
    assert metrics["rmse_mm"] < 5.0


def test_fig44_friction_compensation_on_the_unconstrained_pneumatic_mpc():
    """§5.4.1.3, Fig. 44: on the pneumatic testbed with the impedance band out of the way
    (K_max 1e6 N/m, B_max 1e4 N s/m), friction compensation pays and the cascade is best.
    Measured (1 Hz, 15 mm, 4 s): RMSE none 0.38, additive 0.13, cascaded 0.11 mm."""
    from pneuarm.scenarios.run import simulate_scenario
    from pneuarm.scenarios.schema import load_scenario

    rmse = {}
    for fr in ("none", "additive", "cascaded"):
        scn = load_scenario("testbed-sine", ["duration_s=4", 'controller="mpc-v1"',
                                             "controller.k_max_n_per_m=1e6",
                                             "controller.b_max_ns_per_m=1e4",
                                             f'controller.friction="{fr}"'])
        m, _, _ = simulate_scenario(scn)
        assert m["mpc_fallback_steps"] == 0
        rmse[fr] = m["rmse_mm"]
    assert rmse["cascaded"] < rmse["additive"] < 0.5 * rmse["none"]
