"""The MPC's solvers against exact ones on QPs the controllers actually solved in closed loop.

quadprog (Goldfarb-Idnani dual active set, cold, exact to round-off) is the reference; DAQP is
the controller's own hot-started solve of each step, PIQP the same sequence re-solved at the
controller's default settings. (Clarabel at tight tolerance is 0.02-0.3 N off in Δu0 and up to
3e-5 in cost on these QPs: the R = 0 cost is nearly flat along late inputs and the
exact-penalty weights of up to 1e8 set its relative tolerances; it is compared in the bench.)
"""

import numpy as np
import pytest

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
from pneuarm.bench.mpc import (
    _PiqpDense,
    _QuadprogExact,
    _rows,
    compare_solvers,
    run_model_loop,
)
from pneuarm.control.base import make_controller

CASES = [("mpc-v1", {"friction": "additive"}), ("mpc-v2", {"friction": "additive"}),
         ("mpc-v2", {"friction": "cascaded"}), ("mpc-v1", {"dual_mode": True}),
         ("mpc-v2", {"k_max_n_per_m": 800.0, "soft_constraints": False})]


def _n_active(qp, y, tol=1e-7):
    """Rows of G (not the Δu box) at a finite bound in solution y."""
    a, lo, hi = _rows(qp)
    g = (a @ y)[len(y):]
    lo, hi = lo[len(y):], hi[len(y):]
    return int(np.sum(np.isclose(g, hi, atol=tol) | np.isclose(g, lo, atol=tol)))


@pytest.mark.parametrize("name,overrides", CASES)
def test_daqp_equals_exact_solvers_on_closed_loop_qps(name, overrides):
    """Every 3rd step of a 1.5 s closed loop: the controller's DAQP solution equals quadprog's
    (first move within 1e-6 N, whole decision within 1e-5): two independent active-set
    methods agree; PIQP's first move is within 0.05 N."""
    ctrl = make_controller(name, overrides)
    run = run_model_loop(ctrl, 1.5, record_qp=True)
    exact, piqp = _QuadprogExact(), _PiqpDense()
    active = 0
    dev = dict(daqp=0.0, piqp=0.0)
    for qp, y_daqp in list(zip(run["qps"], run["sols"]))[::3]:
        assert y_daqp is not None
        y_ex = exact.solve(exact.prepare(qp))
        y_pi = piqp.solve(piqp.prepare(qp))
        assert y_pi is not None
        scale = max(1.0, float(np.max(np.abs(y_ex))))
        np.testing.assert_allclose(y_daqp, y_ex, atol=1e-5 * scale)
        dev["daqp"] = max(dev["daqp"], abs(y_daqp[0] - y_ex[0]))
        dev["piqp"] = max(dev["piqp"], abs(y_pi[0] - y_ex[0]))
        active += _n_active(qp, y_ex) > 0
    print(f"\n{name} {overrides}: max |du0 - quadprog| N: "
          + ", ".join(f"{k} {v:.1e}" for k, v in dev.items()) + f"; QPs with active rows {active}")
    assert dev["daqp"] < 1e-6
    assert dev["piqp"] < 0.05
    assert active >= 10  # the comparison covered active constraints


def test_bench_solver_table_on_a_short_sequence():
    """The bench's solver comparison: every peer reports, DAQP matches the exact reference."""
    ctrl = make_controller("mpc-v1", {"friction": "additive"})
    run = run_model_loop(ctrl, 0.5, record_qp=True)
    table = compare_solvers(run["qps"])
    assert set(table) == {"quadprog", "daqp", "piqp", "osqp", "clarabel"}
    assert table["quadprog"]["max_du0_dev_n"] == 0.0
    assert table["daqp"]["max_du0_dev_n"] < 1e-6 and table["daqp"]["failures"] == 0
    assert all(r["us_median"] > 0.0 for r in table.values())
    assert "iteration_cap_hits" in table["osqp"]
