"""The compiled MPC step against independent computations of the same QPs (issue 14).

The step forms its QP in one compiled call (estimator, band and limit rows, admittance rows,
QP data, solver bounds) and solves it through DAQP's C API. Here every step of a closed loop
is rebuilt from the thesis's formulas in plain numpy (eq. 65's band and its reach, eq. 67's
admittance rows with their signs, the dense QP data) and compared; the C API's closed loop is
compared bit for bit with the one through ``daqp.Model``; and each step's solution with
quadprog's exact one.
"""

from importlib.metadata import version

import numpy as np
import pytest

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
from pneuarm.bench.mpc import bench_reference, run_model_loop
from pneuarm.control import daqp_c
from pneuarm.control.base import make_controller

CASES = [("mpc-v1", {"friction": "additive"}), ("mpc-v2", {"friction": "additive"}),
         ("mpc-v2", {"friction": "cascaded", "m_max_kg": 0.2}),
         ("mpc-v2", {"disturbance_model": "estimate", "soft_constraints": False}),
         ("mpc-v1", {"dual_mode": True})]


def test_daqp_c_api_checks_out():
    """The C API's structs and workspace check out against daqp.Model on this DAQP (0.11)."""
    if not version("daqp").startswith("0.11."):
        pytest.skip(f"daqp {version('daqp')}: the C API was checked on 0.11")
    assert daqp_c.available()


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_c_api_closed_loop_equals_wrapper(name):
    """2 s of the bench's closed loop with DAQP through its C API and through daqp.Model: the
    force references, plans and iteration counts are identical (the same solver path)."""
    runs = {}
    for api in ("c", "python"):
        ctrl = make_controller(name, {"friction": "additive", "daqp_interface": api})
        plans = []
        step = ctrl.step

        def hooked(t, y, ref, step=step, ctrl=ctrl, plans=plans):
            f = step(t, y, ref)
            d = ctrl.diagnostics()
            plans.append(np.r_[d["plan_x_m"], d["plan_u_n"], d["iterations"]])
            return f

        ctrl.step = hooked
        run = run_model_loop(ctrl, 2.0)
        runs[api] = (run["f_ref"], np.array(plans), run["metrics"])
        assert ctrl.qp.solver_interface == f"daqp-{api}"  # the switch took effect
    np.testing.assert_array_equal(runs["c"][0], runs["python"][0])
    np.testing.assert_array_equal(runs["c"][1], runs["python"][1])
    for key in ("mpc_infeasible_steps", "mpc_fallback_steps", "mpc_solver_retries"):
        assert runs["c"][2][key] == runs["python"][2][key]


def _exact_first_move(qp: dict) -> float:
    """Δu0 of quadprog's exact solution of ``min ½y'Py + c'y, h_l <= Gy <= h_u,
    x_l <= y <= x_u`` (bounds at or beyond 1e20 are none)."""
    import quadprog

    a = np.vstack([np.eye(len(qp["c"])), qp["G"]])
    lo, hi = np.r_[qp["x_l"], qp["h_l"]], np.r_[qp["x_u"], qp["h_u"]]
    up, dn = hi < 1e20, lo > -1e20
    cm, d = np.vstack([a[up], -a[dn]]), np.r_[hi[up], -lo[dn]]
    return float(quadprog.solve_qp(qp["P"], -qp["c"], -cm.T, -d, 0)[0][0])


def _band_rows(f_band, u_prev, du, n, u_min, u_max):
    """Eq. 65's band, intersected with the reach of the rate bound (§5.3.2), and the limits."""
    reach = du * np.arange(n)
    if -f_band > u_prev + du or f_band < u_prev - du:
        lo = np.minimum(u_prev + du + reach, -f_band)
        hi = np.maximum(u_prev - du - reach, f_band)
    else:
        lo, hi = np.full(n, -f_band), np.full(n, f_band)
    return lo, hi, np.full(n, min(u_min, u_prev)), np.full(n, max(u_max, u_prev))


# v2 with the admittance sign held near zero (MPCParams.admittance_sign_hold_n)
HOLD_CASE = ("mpc-v2", {"friction": "additive", "admittance_sign_hold_n": 0.1})


@pytest.mark.parametrize("name,overrides", CASES + [HOLD_CASE])
def test_compiled_step_builds_the_qp_of_the_formulas(name, overrides):
    """Each step of 1.5 s closed loop, recomputed in numpy from the step's state: the band
    (eq. 65 from the estimate and the reference's derivatives) and its reach, the limit rows,
    v2's admittance rows (eq. 67, psi by central differences, signs from the previous plan;
    with the hold, a stage whose predicted impedance force is within the hold of zero keeps
    the sign its successor had in the last step, the last stage its own),
    the dense QP data (linear term, offsets, affine plan) and the plan from the solution;
    the first move equals quadprog's on the QP the solver was given."""
    ctrl = make_controller(name, overrides)
    p = ctrl.params
    ref = bench_reference(1.5)
    state = {"prev_plan": None, "steps": 0, "adm_rows": 0, "unreachable": 0, "held": 0,
             "prev_sig": np.zeros(p.horizon - 1)}
    step = ctrl.step

    def checked(t, y, r_fn):
        f = step(t, y, r_fn)
        qp, n, dt = ctrl.qp, ctrl.n, ctrl.dt
        d = ctrl.diagnostics()
        z0 = qp.z0
        r0, rd0, rdd0 = r_fn.derivatives(t)
        x, v_hat, f_hat, u_prev = z0[0], z0[1], z0[2], z0[5]
        assert x == y.x_m
        acc = (f_hat + d["d_est_n"]) / ctrl.mass
        f_band = abs(p.k_max_n_per_m * (r0 - x) + p.b_max_ns_per_m * (rd0 - v_hat)
                     + p.m_max_kg * (rdd0 - acc))
        assert d["f_band_n"] == pytest.approx(f_band, rel=1e-12, abs=1e-12)
        lo, hi, l_lo, l_hi = _band_rows(f_band, u_prev, p.du_max_n, n, ctrl.u_min, ctrl.u_max)
        state["unreachable"] += not np.all(lo == -f_band)
        np.testing.assert_allclose(ctrl.cons["band"].lo, lo, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ctrl.cons["band"].hi, hi, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(ctrl.cons["limit"].lo, l_lo)
        np.testing.assert_array_equal(ctrl.cons["limit"].hi, l_hi)
        r = np.asarray(r_fn(t + dt * np.arange(-1, n + 3)))  # steps -1..N+2
        np.testing.assert_array_equal(qp.offsets[:, 0], r[1:n + 1])
        np.testing.assert_array_equal(qp.y_ref[:, 0], r[2:n + 2])
        fused, w, out = qp.kernel_data()[:3]
        np.testing.assert_allclose(out, fused @ w, rtol=1e-12, atol=1e-9)
        if ctrl.admittance:
            kk, bb, mm = p.k_max_n_per_m, p.b_max_ns_per_m, p.m_max_kg
            k = np.arange(1, n)
            rk, rp, rm = r[k + 1], r[k + 2], r[k]
            psi = kk * rk + bb * (rp - rm) / (2 * dt) + mm * (rp - 2 * rk + rm) / dt**2
            plan = state["prev_plan"]
            if plan is None and p.friction == "cascaded":  # rows set before the 2nd build
                state["steps"] += 1
                state["prev_plan"] = qp.z.copy() if qp.ok else None
                return f
            zs = plan[2:n + 1] if plan is not None else out[qp.nvar + 2 * qp.m_d:].reshape(
                n + 1, -1)[1:n]
            z_imp = zs[:, 0] * kk + zs[:, 1] * bb + zs[:, 2] * mm / ctrl.mass
            ze = psi - z_imp
            con = ctrl.cons["admittance"]
            tol = 1e-9 * (1 + np.abs(psi))
            clear = np.abs(ze) > tol  # a sign at round-off is either
            neg = ze < 0
            hold, prev = p.admittance_sign_hold_n, state["prev_sig"]
            if hold > 0.0:
                held_sig = np.r_[prev[1:], prev[-1]]  # the successor's last sign (shifted plan)
                held = (np.abs(ze) < hold) & (held_sig != 0.0)
                neg = np.where(held, held_sig < 0, neg)
                clear = np.abs(np.abs(ze) - hold) > tol  # at the hold's edge either
                clear &= (np.abs(ze) > tol) | held
                state["held"] += int(np.sum(held & clear & ((held_sig < 0) != (ze < 0))))
            np.testing.assert_array_equal(ctrl._sig, np.where(  # the signs it keeps are
                ctrl.cons["admittance"].lo[0::2] > -qp.inf, -1.0, 1.0))  # those it used
            state["prev_sig"] = ctrl._sig.copy()
            inf = qp.inf
            exp_lo1 = np.where(neg, psi, -inf)
            exp_hi1 = np.where(neg, inf, psi)
            exp_lo2 = np.where(neg, -inf, -psi)
            exp_hi2 = np.where(neg, -psi, inf)
            for got, exp in ((con.lo[0::2], exp_lo1), (con.hi[0::2], exp_hi1),
                             (con.lo[1::2], exp_lo2), (con.hi[1::2], exp_hi2)):
                np.testing.assert_allclose(got[clear], exp[clear], rtol=1e-9, atol=1e-9)
            state["adm_rows"] += int(np.sum(clear & neg))
        if qp.ok:
            z = (qp.su @ qp.y[:qp.nvn] + out[qp.nvar + 2 * qp.m_d:]).reshape(n + 1, -1)
            np.testing.assert_allclose(qp.z, z, rtol=1e-12, atol=1e-12)
            if state["steps"] % 5 == 0:
                assert qp.y[0] == pytest.approx(_exact_first_move(qp.qp()), abs=1e-6)
            state["prev_plan"] = qp.z.copy()
        else:
            state["prev_plan"] = None
        state["steps"] += 1
        return f

    ctrl.step = checked
    run = run_model_loop(ctrl, 1.5, ref=ref)
    assert state["steps"] == 150
    assert run["metrics"]["mpc_fallback_steps"] == 0
    if ctrl.admittance:
        assert state["adm_rows"] > 0  # rows with sigma = -1 were checked too
    if ctrl.params.admittance_sign_hold_n > 0.0:  # the hold decided some signs against Z e
        assert state["held"] > 0


class _PythonOnly:
    """The same reference without a compiled form: the MPC evaluates it in Python."""

    def __init__(self, ref):
        self.ref = ref

    def __call__(self, t):
        return self.ref(t)

    def derivatives(self, t):
        return self.ref.derivatives(t)


@pytest.mark.parametrize("name,overrides", CASES[:2] + [("mpc-v1", {"rate_limit": "model"})])
def test_compiled_reference_equals_python_reference(name, overrides):
    """A built-in reference is evaluated inside the step's kernel from its compiled form; the
    closed loop equals the one with the same reference evaluated in Python, bit for bit."""
    from pneuarm.references import kernel_spec

    ref = bench_reference(2.0)
    assert kernel_spec(ref) is not None and kernel_spec(_PythonOnly(ref)) is None
    runs = []
    for r in (ref, _PythonOnly(ref)):
        ctrl = make_controller(name, overrides)
        run = run_model_loop(ctrl, 2.0, ref=r)
        runs.append((run["f_ref"], ctrl.diagnostics()["plan_x_m"], ctrl._ref_py))
    assert [r[2] for r in runs] == [False, True]  # the two paths were taken
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_step_data_factory_sets_every_field_from_its_namesake():
    """The kernels' struct is built from a ``StepArrays`` by name: the record's fields are the
    struct's, and the factory sets each field once, from the array of the same name."""
    import ast
    import inspect
    import textwrap

    from pneuarm.control import mpc_kernel

    assert mpc_kernel.StepArrays._fields == tuple(mpc_kernel.STEP_FIELDS)
    body = ast.parse(textwrap.dedent(inspect.getsource(mpc_kernel.new_step_data.py_func)))
    pairs = [(node.targets[0].attr, node.value.attr) for node in ast.walk(body)
             if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Attribute)]
    assert [dst for dst, _ in pairs] == list(mpc_kernel.STEP_FIELDS)
    assert all(dst == src for dst, src in pairs), [p for p in pairs if p[0] != p[1]]


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_warm_start_study_shifts_each_group_by_one_stage(name):
    """bench mpc's shifted working set: every bound maps to the same group's bound one stage
    later (the last stage to none), and DAQP solves the recorded QPs to the same first move
    either way."""
    from pneuarm.bench.mpc import shifted_rows, warm_starts

    ctrl = make_controller(name, {"friction": "additive"})
    run = run_model_loop(ctrl, 0.6, record_qp=True)
    qp = ctrl.qp
    src = shifted_rows(qp)
    assert len(src) == qp.nvar + qp.n_ineq
    # one "none" per stage-0 successor: the last Δu and each group block's last stage
    blocks = sum((2 if c.soft else 1) * c.f_z.shape[0] for c in qp.constraints)
    assert np.sum(src < 0) == qp.nv + blocks
    rows = np.r_[np.eye(qp.nvar), qp.g]
    mapped = src >= 0
    # a row and its successor constrain the same kind of quantity: the same slack column
    np.testing.assert_array_equal(rows[mapped][:, qp.nvn:], rows[src[mapped]][:, qp.nvn:])
    out = warm_starts(run["qps"], qp)
    assert out["keep"]["failures"] == 0
    assert out["shift"]["max_du0_dev_from_keep_n"] < 1e-8


@pytest.mark.parametrize("name", ["mpc-v1", "mpc-v2"])
def test_kernel_clock_nests_inside_the_step_and_around_the_solve(name):
    """The lean kernel's own clock (``O_KERNEL_US``, what the compiled ticks pay for a step):
    one entry per step it made whole (all but the first, DAQP's set-up), each longer than its
    DAQP update + solve and shorter than the whole ``controller.step`` timed around it from
    Python; ``bench mpc``'s in-loop figure is the same clock in the compiled ticks."""
    from pneuarm.bench.mpc import in_loop_step

    ctrl = make_controller(name, {"friction": "additive"})
    run = run_model_loop(ctrl, 0.5)
    kernel, solve = np.array(ctrl.kernel_us), np.array(ctrl.solve_us)
    assert len(kernel) == len(solve) - 1 == len(run["step_us"]) - 1
    assert np.all(kernel > solve[1:])
    assert np.all(kernel < run["step_us"][1:])
    loop = in_loop_step(name, 0.3)
    assert loop["compiled_tick_fraction"] > 0.8
    assert loop["kernel_us_median"] > loop["solve_us_median"] > 0.0


def _signs_and_rmse(overrides: dict, duration_s: float) -> tuple[float, float, int]:
    """v2 on the model plant: sign flips per step (a stage's sign against its successor's in
    the step before), the second half's RMSE (mm) and the soft steps."""
    ctrl = make_controller("mpc-v2", {"friction": "additive", **overrides})
    signs, step = [], ctrl.step

    def recorded(t, y, ref):
        f = step(t, y, ref)
        signs.append(ctrl._sig.copy())
        return f

    ctrl.step = recorded
    run = run_model_loop(ctrl, duration_s)
    sig = np.array(signs)
    half = len(run["t"]) // 2
    rmse = 1e3 * float(np.sqrt(np.mean((run["x"] - run["r"])[half:] ** 2)))
    return float(np.mean(sig[1:, :-1] != sig[:-1, 1:])) * sig.shape[1], rmse, \
        run["metrics"]["mpc_infeasible_steps"]


def test_admittance_sign_hold_removes_the_flips_at_zero_and_the_solver_dependence():
    """v2's admittance signs flip mostly where the predicted impedance force is near zero,
    and those flips are what makes its closed loop depend on round-off (docs/mpc.md: RMSE
    0.43-0.59 mm between solvers). With the hold of 0.01 N most flips are gone, and two DAQP
    runs whose Hessian regularisation differs 1000x (1e-10 and 1e-7) agree."""
    flips0, _, _ = _signs_and_rmse({}, 4.0)
    held = [_signs_and_rmse({"admittance_sign_hold_n": 0.01, "hessian_reg": reg}, 4.0)
            for reg in (1e-10, 1e-7)]
    assert held[0][0] < 0.5 * flips0  # measured: 0.18 against 0.69 flips per step
    (_, rmse_a, soft_a), (_, rmse_b, soft_b) = held
    assert abs(rmse_a - rmse_b) < 0.1 * rmse_a
    assert abs(soft_a - soft_b) <= 0.15 * soft_a


def test_admittance_sign_hold_is_rejected_without_admittance_rows():
    with pytest.raises(ValueError, match="admittance_sign_hold_n = 0.1: mpc-v1"):
        make_controller("mpc-v1", {"admittance_sign_hold_n": 0.1})
    with pytest.raises(ValueError, match="admittance_sign_hold_n"):
        make_controller("mpc-v2", {"admittance_sign_hold_n": -1.0})
