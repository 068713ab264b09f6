"""Release-test stiffness of the impedance-bounded MPC against its bound (§5.5, Fig. 51).

Slow (MuJoCo testbed runs): ``pytest -m slow tests/test_mpc_studies.py``. Numbers measured in
docs/results_mpc.md.
"""

import pytest

from pneuarm.experiments import run_experiment

pytestmark = pytest.mark.slow


def _release(controller: str, overrides: dict, **experiment) -> dict:
    ov = dict(overrides)
    ov.update({f"experiment.{k}": v for k, v in experiment.items()})
    return run_experiment("release", controller, ov, operating_point=1, out_dir=None).metrics


@pytest.mark.parametrize("variant", ["mpc-v1", "mpc-v2"])
def test_perturbation_stiffness_follows_the_bound_then_levels_off(variant):
    """0.01 in push: the held force sits on the band K_max e up to 10 kN/m; at 30 kN/m the
    optimiser needs less than the bound (v1 8.7 kN/m, v2 12.6 kN/m measured)."""
    for k in (1000.0, 3000.0, 10000.0):
        m = _release(variant, {"controller.k_max_n_per_m": k})
        assert m["perturbation_stiffness_n_per_m"] == pytest.approx(k, rel=0.02)
    m = _release(variant, {"controller.k_max_n_per_m": 30000.0})
    assert 5000.0 < m["perturbation_stiffness_n_per_m"] < 0.5 * 30000.0


def test_mpc_release_stiffness_does_not_wind_up():
    """The MPC's integral (clamped, small weight) barely moves the held force: the same
    stiffness without integral action and within 5 % for a 1 s and a 4 s hold."""
    base = {"controller.k_max_n_per_m": 30000.0}
    k2 = _release("mpc-v1", base)["perturbation_stiffness_n_per_m"]
    k0 = _release("mpc-v1", {**base, "controller.q_int": 0.0,
                             "controller.integral_clamp_m_s": 0.0})["perturbation_stiffness_n_per_m"]
    k1 = _release("mpc-v1", base, hold_s=1.0)["perturbation_stiffness_n_per_m"]
    k4 = _release("mpc-v1", base, hold_s=4.0)["perturbation_stiffness_n_per_m"]
    assert k0 == pytest.approx(k2, rel=0.01)
    assert k1 == pytest.approx(k4, rel=0.05)


def test_pid_integral_winds_up_the_release_stiffness():
    """With K_i the held force grows with the hold (the 'stiffness' is K_i times the hold,
    not K_p); with K_i = 0 it is K_p."""
    kp = {"controller.kp_n_per_m": 1000.0}
    k_ki0 = _release("pid", {**kp, "controller.ki_n_per_m_s": 0.0})["perturbation_stiffness_n_per_m"]
    assert k_ki0 == pytest.approx(1000.0, rel=0.02)
    k2 = _release("pid", kp)["perturbation_stiffness_n_per_m"]
    k4 = _release("pid", kp, hold_s=4.0)["perturbation_stiffness_n_per_m"]
    assert k2 > 20 * 1000.0
    assert k4 > 1.8 * k2
