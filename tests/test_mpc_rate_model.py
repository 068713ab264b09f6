"""The model-based per-step rate bounds of App. B.1 (eqs. 123-128) as an MPC option."""

import numpy as np
import pytest

from pneuarm.control import make_controller
from pneuarm.control.base import Measurement
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.pneumatics.cylinder import equilibrium_state, force_rate_terms
from pneuarm.references import Sine
from pneuarm.sim.loop import simulate
from pneuarm.tracking import rmse, second_half


def test_bounds_at_rest_are_the_valves_full_reach():
    """At rest, with the valve centred, one 10 ms step reaches +-A_max (eqs. 127-128: the
    full span takes 1/125 s < 10 ms), so dt * (dF/dt at +-A_max) bounds Δu."""
    tb = Testbed()
    ctrl = make_controller("mpc-v1", {"rate_limit": "model"})
    ctrl.reset(tb.info(0, 0.01))
    c = tb.const
    s = equilibrium_state(c, 0.0254)
    y = Measurement(0.0, 0.0254, s[3], s[4])
    lo, hi = ctrl._model_rate_bounds(y, 0.0, 0.0)
    g_ext, _ = force_rate_terms(0.0254, 0.0, s[3], s[4], c, True)
    g_ret, _ = force_rate_terms(0.0254, 0.0, s[3], s[4], c, False)
    assert hi == pytest.approx(0.01 * g_ext * c.a_max)
    assert lo == pytest.approx(-0.01 * g_ret * c.a_max)
    # the physical reach is far beyond the thesis's heuristic 10 N per step
    assert hi > 100.0 and -lo > 100.0


def test_model_rate_limit_tracks_like_the_fixed_one():
    ref = Sine(0.0254, 0.01, 1.0)
    results = {}
    for mode in ("fixed", "model"):
        ctrl = make_controller("mpc-v1", {"rate_limit": mode})
        tr = simulate(Testbed(), ctrl, ref, 4.0)
        m = second_half(tr["t"])
        results[mode] = rmse(tr["x"][m], tr["x_ref"][m])
        assert ctrl.run_metrics()["mpc_fallback_steps"] == 0
    # with the valve's reach as the only rate bound the force reference may move faster
    assert results["model"] < 2.5e-3 and results["fixed"] < 2.5e-3
    assert np.isfinite(results["model"])
