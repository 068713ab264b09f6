"""Benchmark of one MPC step (QP update + solve) against a general-purpose cvxpy + OSQP path.

The controller runs closed loop for thousands of 100 Hz steps on the *model plant*: the
force-loop-closed cylinder of eqs. 60-61 with Stribeck-tanh friction (eq. 12) integrated at
1 kHz, and a 1 Hz sine reference plus steps (so the band and admittance constraints switch on
and off). Every QP the controller solves is recorded and solved again, in the same process, by
the path a user would otherwise write: a cvxpy problem built once with parameters, solved by
OSQP. ``pneuarm bench mpc --out DIR`` writes ``DIR/bench.json``.
"""

from __future__ import annotations

import json
import math
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import piqp

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
from pneuarm.control.base import make_controller
from pneuarm.plants.model import ModelPlant
from pneuarm.sim.loop import AxisLoop, run_loop


class BenchReference:
    """1 Hz sine of 8 mm about 22 mm with a 4 mm square step every 1.5 s (excites constraints)."""

    def __call__(self, t):
        tt = np.asarray(t, float)
        out = 0.022 + 0.008 * np.sin(2 * np.pi * tt) + 0.004 * (np.floor(tt / 1.5) % 2)
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        w = 2 * math.pi
        return (float(self(t)), 0.008 * w * math.cos(w * t), -0.008 * w * w * math.sin(w * t))


def run_model_loop(controller, duration_s: float, dt_s: float = 0.01,
                   plant: ModelPlant | None = None, ref=None, record_qp: bool = False,
                   x0_m: float = 0.022) -> dict[str, Any]:
    """Closed loop of ``controller`` on the model plant (``run_loop`` ticking at the controller
    period ``dt_s``); returns the measured positions at the controller ticks (and the QPs)."""
    plant = plant or ModelPlant()
    ref = ref or BenchReference()
    qps = []
    on_control = (lambda j, t: qps.append(controller.qp.qp())) if record_qp else None
    fast_hz = 1.0 / dt_s
    trace = run_loop(plant, [AxisLoop(controller, ref)], duration_s, x0=[x0_m], fast_hz=fast_hz,
                     on_control=on_control)
    t = np.arange(len(trace["t"])) / fast_hz  # the controller's tick times
    x = np.concatenate([[x0_m], trace["x"][:-1]])  # the position each step measured
    return dict(t=t, x=x, f_ref=trace["x_f_ref"], r=np.asarray(ref(t)), qps=qps,
                metrics=trace.run_metrics[0])


def _cvxpy_peer(qp0: dict[str, np.ndarray]):
    """The QP as a cvxpy problem built once with parameters (the general-purpose path)."""
    import cvxpy as cp

    n = qp0["P"].shape[0]
    y = cp.Variable(n)
    c = cp.Parameter(n)
    h_l = cp.Parameter(qp0["G"].shape[0])
    h_u = cp.Parameter(qp0["G"].shape[0])
    p_sqrt = np.linalg.cholesky(qp0["P"] + 1e-12 * np.eye(n)).T
    x_l = np.maximum(qp0["x_l"], -OSQP_INF)
    x_u = np.minimum(qp0["x_u"], OSQP_INF)
    cons = [y >= x_l, y <= x_u, qp0["G"] @ y >= h_l, qp0["G"] @ y <= h_u]
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(p_sqrt @ y) + c @ y), cons)
    return prob, y, c, h_l, h_u


OSQP_INF = 1e30  # OSQP treats bounds beyond 1e30 as infinite


def peer_solve(qps: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Solve each QP with cvxpy + OSQP; wall time (us) per solve and the solutions."""
    import cvxpy as cp

    prob, y, c, h_l, h_u = _cvxpy_peer(qps[0])
    times = np.zeros(len(qps))
    sols = np.zeros((len(qps), qps[0]["P"].shape[0]))
    for i, qp in enumerate(qps):
        c.value = qp["c"]
        h_l.value = np.maximum(qp["h_l"], -OSQP_INF)
        h_u.value = np.minimum(qp["h_u"], OSQP_INF)
        t0 = time.perf_counter_ns()
        prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)
        times[i] = (time.perf_counter_ns() - t0) * 1e-3
        sols[i] = y.value if y.value is not None else np.nan
    return times, sols


SETTINGS = {  # name -> (solver kind, eps_abs, preconditioner reuse)
    "dense, eps 1e-7, reuse (default)": ("dense", 1e-7, True),
    "dense, eps 1e-7, no reuse": ("dense", 1e-7, False),
    "dense, eps 1e-5, reuse": ("dense", 1e-5, True),
    "dense, eps 1e-9, reuse": ("dense", 1e-9, True),
    "sparse, eps 1e-7, reuse": ("sparse", 1e-7, True),
}


def settings_study(qps: list[dict[str, np.ndarray]]) -> dict[str, dict[str, float]]:
    """Re-solve a recorded closed-loop QP sequence under each PIQP setting of ``SETTINGS``.

    The problem is set up once and ``update()``d for every QP, as in the controller; returns the
    median/p99 time per update + solve and the largest deviation of the first input from the
    default setting's solution (what the tolerance costs in accuracy).
    """
    import scipy.sparse as sp

    out, ref = {}, None
    for name, (kind, eps, reuse) in SETTINGS.items():
        solver = piqp.DenseSolver() if kind == "dense" else piqp.SparseSolver()
        st = solver.settings
        st.eps_abs, st.eps_rel, st.max_iter = eps, min(1e-3, 0.1 * eps), 100
        st.preconditioner_reuse_on_update = reuse
        cvt = (lambda m: m) if kind == "dense" else (lambda m: sp.csc_matrix(m))
        q0 = qps[0]
        solver.setup(cvt(q0["P"]), q0["c"], None, None, cvt(q0["G"]), q0["h_l"], q0["h_u"],
                     q0["x_l"], q0["x_u"])
        times, first = np.zeros(len(qps)), np.zeros(len(qps))
        for i, qp in enumerate(qps):
            t0 = time.perf_counter_ns()
            if i:
                solver.update(c=qp["c"], G=cvt(qp["G"]), h_l=qp["h_l"], h_u=qp["h_u"])
            solver.solve()
            times[i] = (time.perf_counter_ns() - t0) * 1e-3
            first[i] = solver.result.x[0]
        ref = first if ref is None else ref
        out[name] = dict(us_median=float(np.median(times[1:])),
                         us_p99=float(np.percentile(times[1:], 99)),
                         max_du_deviation_n=float(np.max(np.abs(first - ref))))
    return out


def bench_mpc(out_dir: str | Path, steps: int = 3000, peer_steps: int = 600) -> dict[str, Any]:
    """Median/p99 per-step MPC solve time for v1 and v2 (N_p = 15), and the cvxpy+OSQP peer.

    Parameters
    ----------
    out_dir : where ``bench.json`` is written.
    steps : closed-loop 100 Hz steps per variant (timed with PIQP).
    peer_steps : how many of those recorded QPs the (slow) peer solves.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = dict(machine=platform.processor() or platform.machine(),
                                  horizon=15, rate_hz=100, steps=steps)
    variants = {}
    for name in ("mpc-v1", "mpc-v2"):
        ctrl = make_controller(name, {"friction": "additive"})
        run = run_model_loop(ctrl, steps * 0.01, record_qp=True)
        s = np.asarray(ctrl.solve_us)
        sel = np.linspace(0, len(run["qps"]) - 1, min(peer_steps, len(run["qps"]))).astype(int)
        peer, _ = peer_solve([run["qps"][i] for i in sel])
        variants[name] = dict(
            solve_us_median=float(np.median(s)), solve_us_p99=float(np.percentile(s, 99)),
            solve_us_max=float(np.max(s)), peer_solve_us_median=float(np.median(peer)),
            peer_solve_us_p99=float(np.percentile(peer, 99)),
            speedup=float(np.median(peer) / np.median(s)),
            n_var=int(ctrl.qp.nvar), n_ineq=int(ctrl.qp.n_ineq),
            rmse_m=float(np.sqrt(np.mean((run["x"] - run["r"])[len(s) // 2:] ** 2))),
            **{k: v for k, v in run["metrics"].items() if k.startswith("mpc_")},
            piqp_settings=settings_study(run["qps"]))
    result["variants"] = variants
    worst = max(variants.values(), key=lambda v: v["solve_us_median"])
    result.update(solve_us_median=worst["solve_us_median"], solve_us_p99=max(
        v["solve_us_p99"] for v in variants.values()),
        peer_solve_us_median=worst["peer_solve_us_median"],
        speedup=min(v["speedup"] for v in variants.values()))
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    return result
