"""Generic force-lag plant of eq. 93 and the friction-compensation comparison (§5.4.1.2)."""

import math

import numpy as np
import pytest

from pneuarm.control.linear_models import zoh_discretize
from pneuarm.study.generic_plant import (
    GenericPlantParams,
    compare_compensations,
    friction_const,
    plant_model,
    plant_step,
    simulate_generic,
)


def test_plant_step_matches_analytic_lag_response():
    """Frictionless eq. 93 under a held F_d: F = F_d(1 - e^{-βt}), x and v by integration."""
    p = GenericPlantParams(beta0_per_s=20.0, friction_fit="none")
    c = friction_const(p)
    beta, m, f_d, t, h = p.beta0_per_s, p.mass_kg, 30.0, 0.5, 1e-4
    n = round(t / h)
    x, v, f = plant_step(0.0, 0.0, 0.0, f_d, h, n, math.exp(-beta * h), m, c)
    decay = 1.0 - math.exp(-beta * t)
    assert f == pytest.approx(f_d * decay, rel=1e-12)
    assert v == pytest.approx(f_d / m * (t - decay / beta), rel=1e-6)
    assert x == pytest.approx(f_d / m * (t**2 / 2 - t / beta + decay / beta**2), rel=1e-3)


def test_mpc_model_is_the_zoh_of_the_simulated_plant():
    """One control period of plant_step equals the ZOH model the MPC predicts with."""
    p = GenericPlantParams(beta0_per_s=5.0, friction_fit="none")
    g, hm = zoh_discretize(*plant_model(p)[:2], 0.01)
    z = np.array([0.002, 0.05, 4.0])
    f_d = -12.0
    h = 1e-5
    x, v, f = plant_step(*z, f_d, h, 1000, math.exp(-p.beta0_per_s * h), p.mass_kg,
                         friction_const(p))
    np.testing.assert_allclose([x, v, f], g @ z + hm[:, 0] * f_d, rtol=1e-6, atol=1e-9)


def test_compensations_coincide_without_friction():
    p = GenericPlantParams(friction_fit="none", duration_s=1.0, beta0_per_s=30.0)
    runs = [simulate_generic(comp, p) for comp in ("none", "additive", "cascaded")]
    for r in runs[1:]:
        np.testing.assert_allclose(r.x_m, runs[0].x_m, atol=1e-9)


def test_cascaded_wins_and_its_margin_grows_as_beta0_falls():
    """Measured (docs/results_mpc.md): RMSE mm none / additive / cascaded:
    β0 = 200: 1.21 / 0.18 / 0.076; β0 = 30: 2.38 / 0.77 / 0.21; β0 = 5: 5.57 / 4.59 / 1.00."""
    res = compare_compensations((200.0, 30.0, 5.0))
    rmse = {b: {c: r.rmse_mm for c, r in runs.items()} for b, runs in res.items()}
    for b, e in rmse.items():
        assert e["cascaded"] < e["additive"] < e["none"], (b, e)
    ratio = [rmse[b]["additive"] / rmse[b]["cascaded"] for b in (200.0, 30.0, 5.0)]
    assert ratio[0] < ratio[1] < ratio[2], ratio
    assert ratio[2] > 3.0
    # additive compensation loses most of its value on the slow plant: its lagged term
    # arrives late (§5.4.1.1, eq. 92)
    gain_add = [rmse[b]["none"] / rmse[b]["additive"] for b in (200.0, 30.0, 5.0)]
    assert gain_add[0] > 5.0 > gain_add[1] > gain_add[2] and gain_add[2] < 1.5
    np.testing.assert_allclose([rmse[b]["cascaded"] for b in (200.0, 30.0, 5.0)],
                               [0.076, 0.213, 0.996], rtol=0.1)


def test_bad_inputs():
    with pytest.raises(ValueError, match="compensation"):
        simulate_generic("feedforward")
    with pytest.raises(ValueError, match="generic.beta0_per_s"):
        GenericPlantParams(beta0_per_s=0.0)
    with pytest.raises(ValueError, match="generic.sim_dt_s"):
        GenericPlantParams(rate_hz=2000.0, sim_dt_s=1e-3)
