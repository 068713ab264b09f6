"""Benchmark of the MPC step and of QP solvers on the same recorded closed-loop QPs.

The controller runs closed loop for thousands of 100 Hz steps on the *model plant*: the
force-loop-closed cylinder of eqs. 60-61 with Stribeck-tanh friction (eq. 12) integrated at
5 kHz, and a 1 Hz sine reference plus steps (so the band and admittance constraints switch on
and off). The whole ``controller.step`` is timed (what a Python loop pays), with the default
solver (DAQP through its C API), with DAQP through ``daqp.Model`` and with PIQP; every step's
first move is checked against quadprog's exact solution of its QP and the closed-loop metrics
of the other runs are compared with the default run's.
The first ``qp_steps`` QPs of the default run are solved again, in the same process, interleaved
QP by QP, by DAQP (hot-started), PIQP, quadprog (the exact reference), OSQP (warm-started) and
Clarabel. Then each variant runs on the testbed in MuJoCo (``testbed-sine``'s plant, the same
reference), stepped inside the compiled ticks as the simulation loop steps it; the step's own
clock gives what that loop pays (``in_loop_step``). ``pneuarm bench mpc --out DIR`` writes ``DIR/bench.json``.
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
from pneuarm.control.base import make_controller
from pneuarm.control.mpc import MPCParams
from pneuarm.plants.model import ModelPlant
from pneuarm.references import Sine, Steps, Sum, kernel_spec, spec_derivatives, spec_samples

BENCH_STEP_PERIOD_S = 1.5


def bench_reference(duration_s: float) -> Sum:
    """1 Hz sine of 8 mm about 22 mm plus a 4 mm square step every 1.5 s (excites the
    constraints), with levels for ``duration_s`` and 1 s of horizon beyond (then held)."""
    n = math.ceil((duration_s + 1.0) / BENCH_STEP_PERIOD_S) + 1
    return Sum((Sine(0.022, 0.008, 1.0), Steps(tuple(0.004 * (i % 2) for i in range(n)),
                                                 BENCH_STEP_PERIOD_S)))


def run_model_loop(controller, duration_s: float, dt_s: float = 0.01,
                   plant: ModelPlant | None = None, ref=None, record_qp: bool = False,
                   x0_m: float = 0.022) -> dict[str, Any]:
    """Closed loop of ``controller`` on the model plant; returns traces, the wall and the
    thread CPU time of every ``controller.step`` (µs, ``step_us``, ``step_cpu_us``: the CPU
    time leaves out the time the thread waits for a core on a loaded machine), the time of the
    reference evaluations a step makes (``ref_us``: the horizon's samples and the
    derivatives, evaluated again after the step as the step evaluates them: a built-in
    reference by its compiled form, called here from Python, so the figure includes two
    dispatches the step does not pay; part of ``step_us``) and, with
    ``record_qp``, the QP of every step and
    the controller's solution of it (``sols``; None where it failed)."""
    plant = plant or ModelPlant()
    ref = ref or bench_reference(duration_s)
    plant.reset([x0_m])
    controller.reset(plant.info(0, dt_s))
    substeps = int(round(dt_s * plant.substeps_per_s))
    n = int(round(duration_s / dt_s))
    t = np.arange(n) * dt_s
    x = np.zeros(n)
    f = np.zeros(n)
    step_us = np.zeros(n)
    step_cpu_us = np.zeros(n)
    ref_us = np.zeros(n)
    horizon_s = dt_s * np.arange(-1, controller.params.horizon + 3)  # the MPC's samples
    spec, r_buf = kernel_spec(ref), np.zeros(len(horizon_s))
    qps, sols = [], []
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    for i in range(n):
        y = plant.measure()[0]
        c0 = cpu()
        t0 = clock()
        f[i] = controller.step(t[i], y, ref)
        step_us[i] = (clock() - t0) * 1e-3
        step_cpu_us[i] = (cpu() - c0) * 1e-3
        t0 = clock()
        if spec is not None:
            spec_samples(spec, t[i], horizon_s, r_buf)
            spec_derivatives(spec, t[i])
        else:
            ref(t[i] + horizon_s)
            ref.derivatives(t[i])
        ref_us[i] = (clock() - t0) * 1e-3  # the reference's share of the step, evaluated again
        x[i] = y.x_m
        if record_qp:
            qps.append(controller.qp.qp())
            sols.append(controller.qp.y.copy() if controller.qp.ok else None)
        plant.advance(substeps, f[i : i + 1])
    return dict(t=t, x=x, f_ref=f, r=np.asarray(ref(t)), qps=qps, sols=sols, step_us=step_us,
                step_cpu_us=step_cpu_us, ref_us=ref_us, metrics=controller.run_metrics())


# --------------------------------------------------------------------------------------------
# Solvers on a recorded QP sequence: min ½y'Py + c'y, h_l <= Gy <= h_u, x_l <= y <= x_u
# --------------------------------------------------------------------------------------------
NO_BOUND = 1e20  # a bound at or beyond this is "none" (DAQP writes 1e30)
# OSQP at 1e-5 hits a 10 000-iteration cap on most of these QPs; at 1e-3 with polishing it
# converges on about three quarters of them (docs/mpc.md)
OSQP_SETTINGS = dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=20000, polishing=True,
                     warm_starting=True, verbose=False)
CLARABEL_TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10, tol_ktratio=1e-8,
                      max_iter=500)


def _rows(qp: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All constraints as lo <= A y <= hi with A = [I; G] and +-inf for "no bound"."""
    a = np.vstack([np.eye(len(qp["c"])), qp["G"]])
    lo = np.r_[qp["x_l"], qp["h_l"]]
    hi = np.r_[qp["x_u"], qp["h_u"]]
    lo = np.where(lo <= -NO_BOUND, -np.inf, lo)
    hi = np.where(hi >= NO_BOUND, np.inf, hi)
    return a, lo, hi


def _one_sided(qp: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The finite constraints as C y <= d (rows of upper bounds, then negated lower ones)."""
    a, lo, hi = _rows(qp)
    up, dn = np.isfinite(hi), np.isfinite(lo)
    return np.vstack([a[up], -a[dn]]), np.r_[hi[up], -lo[dn]]


class _QuadprogExact:
    """quadprog (Goldfarb-Idnani dual active set, cold every QP): the exact reference."""

    name = "quadprog"

    def prepare(self, qp):
        import quadprog

        cm, d = _one_sided(qp)
        p, c = qp["P"], qp["c"]
        return lambda: quadprog.solve_qp(p, -c, -cm.T, -d, 0)[0]

    def solve(self, job):
        return job()


class _DaqpHot:
    """DAQP set up once, then update(f, bounds) + solve keeping the working set (as in the
    controller: P with the controller's regularisation, eps_prox = 0)."""

    name = "daqp"

    def __init__(self) -> None:
        import daqp

        self.model = daqp.Model()
        self.model.settings = {"eps_prox": 0.0}
        self.ready = False

    def prepare(self, qp):
        bu = np.clip(np.r_[qp["x_u"], qp["h_u"]], -1e30, 1e30)
        bl = np.clip(np.r_[qp["x_l"], qp["h_l"]], -1e30, 1e30)
        m = self.model
        if not self.ready:
            self.ready = True
            p, g = np.array(qp["P"]), np.array(qp["G"])
            return lambda: (m.setup(p, qp["c"], g, bu, bl), m.solve())[1]
        c = qp["c"]
        return lambda: (m.update(f=c, bupper=bu, blower=bl), m.solve())[1]

    def solve(self, job):
        x, _, flag, _ = job()
        return x if flag > 0 else None


class _PiqpDense:
    """PIQP dense, set up once and update()d, at the controller's default settings."""

    name = "piqp"

    def __init__(self) -> None:
        import piqp

        self.piqp = piqp
        self.s = piqp.DenseSolver()
        st = self.s.settings
        st.eps_abs, st.eps_rel, st.max_iter = 1e-7, 1e-8, 60
        st.preconditioner_reuse_on_update = True
        st.verbose = False
        self.ready = False

    def prepare(self, qp):
        s = self.s
        far = 1e6  # PIQP drops rows with both bounds infinite
        h_l = np.where(qp["h_l"] <= -NO_BOUND, -np.inf, qp["h_l"])
        h_u = np.where(qp["h_u"] >= NO_BOUND, np.inf, qp["h_u"])
        h_u = np.where(np.isinf(h_l) & np.isinf(h_u), far, h_u)
        x_u = np.where(qp["x_u"] >= NO_BOUND, np.inf, qp["x_u"])
        if not self.ready:
            self.ready = True
            p, g = np.asfortranarray(qp["P"]), np.asfortranarray(qp["G"])
            return lambda: (s.setup(p, qp["c"], None, None, g, h_l, h_u, qp["x_l"], x_u),
                            s.solve())[1]
        c = qp["c"]
        return lambda: (s.update(c=c, h_l=h_l, h_u=h_u), s.solve())[1]

    def solve(self, job):
        status = job()
        return np.array(self.s.result.x) if status == self.piqp.PIQP_SOLVED else None


class _OsqpWarm:
    """OSQP through its own API (set up once, update(q, l, u), warm-started), OSQP_SETTINGS."""

    name = "osqp"

    def __init__(self) -> None:
        import osqp

        self.osqp = osqp
        self.prob = osqp.OSQP()
        self.ready = False
        self.cap_hits = 0

    def prepare(self, qp):
        import scipy.sparse as sp

        a, lo, hi = _rows(qp)
        lo, hi = np.maximum(lo, -1e30), np.minimum(hi, 1e30)
        pr = self.prob
        if not self.ready:
            self.ready = True
            p = sp.triu(sp.csc_matrix(qp["P"]), format="csc")
            am = sp.csc_matrix(a)
            return lambda: (pr.setup(p, qp["c"], am, lo, hi, **OSQP_SETTINGS),
                            pr.solve(raise_error=False))[1]
        c = qp["c"]
        return lambda: (pr.update(q=c, l=lo, u=hi), pr.solve(raise_error=False))[1]

    def solve(self, job):
        res = job()
        st = res.info.status_val
        self.cap_hits += st == self.osqp.SolverStatus.OSQP_MAX_ITER_REACHED
        return res.x.copy() if st == self.osqp.SolverStatus.OSQP_SOLVED else None


class _ClarabelCold:
    """Clarabel (interior point; no warm start) at CLARABEL_TIGHT: built and solved per QP."""

    name = "clarabel"

    def prepare(self, qp):
        import clarabel
        import scipy.sparse as sp

        cm, d = _one_sided(qp)
        p = sp.triu(sp.csc_matrix(qp["P"]), format="csc")
        am = sp.csc_matrix(cm)
        cones = [clarabel.NonnegativeConeT(len(d))]
        st = clarabel.DefaultSettings()
        st.verbose = False
        for k, v in CLARABEL_TIGHT.items():
            setattr(st, k, v)
        c = qp["c"]
        return lambda: clarabel.DefaultSolver(p, c, am, d, cones, st).solve()

    def solve(self, job):
        sol = job()
        return np.array(sol.x) if str(sol.status) == "Solved" else None


PEERS = (_QuadprogExact, _DaqpHot, _PiqpDense, _OsqpWarm, _ClarabelCold)


def shifted_rows(qp) -> np.ndarray:
    """Per DAQP bound of ``qp`` (a ``CondensedMPC``: simple bounds, then each group's rows,
    a soft group's twice), the bound one stage later in the same group (-1: none)."""
    nv, nvn, nvar = qp.nv, qp.nvn, qp.nvar
    src = list(range(nv, nvn)) + [-1] * nv + list(range(nvn, nvar))
    row = nvar
    for con in qp.constraints:
        r_, ns = con.f_z.shape[0], len(con.steps)
        for _ in range(2 if con.soft else 1):
            src += [row + (i + 1) * r_ + j if i + 1 < ns else -1 for i in range(ns)
                    for j in range(r_)]
            row += ns * r_
    return np.array(src)


def warm_starts(qps: list[dict[str, np.ndarray]], qp) -> dict[str, dict[str, float]]:
    """DAQP on the recorded QP sequence with the working set of the previous step kept as it
    is (the controller's hot start) and shifted by one stage (each row takes the state of the
    same row one step later, as the plan is shifted; given to DAQP as its ``sense``): active
    -set iterations, the update + solve time through ``daqp.Model`` and the largest
    difference of the first move from the kept one's."""
    import daqp

    src = shifted_rows(qp)
    out, first = {}, None
    for mode in ("keep", "shift"):
        m = daqp.Model()
        m.settings = {"eps_prox": 0.0, "iter_limit": 1000}
        its, us, du0, fails, lam = [], [], [], 0, None
        for k, q in enumerate(qps):
            bu, bl = np.r_[q["x_u"], q["h_u"]], np.r_[q["x_l"], q["h_l"]]
            t0 = time.perf_counter_ns()
            if k == 0:
                m.setup(q["P"], q["c"], q["G"], bu, bl)
            elif mode == "keep" or lam is None:
                m.update(f=q["c"], bupper=bu, blower=bl)
            else:  # DAQP's sense: 1 active (upper), 3 active at the lower bound
                shifted = np.where(src >= 0, lam[np.maximum(src, 0)], 0.0)
                sense = np.where(shifted > 0, 1, np.where(shifted < 0, 3, 0)).astype(np.int32)
                m.update(f=q["c"], bupper=bu, blower=bl, sense=sense)
            x, _, flag, info = m.solve()
            us.append((time.perf_counter_ns() - t0) * 1e-3)
            its.append(info["iterations"])
            ok = flag > 0
            fails += not ok
            lam = np.array(info["lam"]) if ok else None
            du0.append(x[0] if ok else math.nan)
        du0 = np.array(du0)
        first = du0 if first is None else first
        out[mode] = dict(iterations_median=float(np.median(its)),
                         iterations_p90=float(np.percentile(its, 90)),
                         iterations_p99=float(np.percentile(its, 99)),
                         us_median=float(np.median(us)), us_p99=float(np.percentile(us, 99)),
                         max_du0_dev_from_keep_n=float(np.nanmax(np.abs(du0 - first))),
                         failures=int(fails))
    return out


def compare_solvers(qps: list[dict[str, np.ndarray]], progress=None) -> dict[str, dict[str, float]]:
    """Every solver of ``PEERS`` on the same QP sequence, interleaved QP by QP (so load
    changes hit all alike); time per QP (µs, the solver calls only: data conversion is done
    before the clock starts), first-move deviation from quadprog's exact solution, failures."""
    solvers = [cls() for cls in PEERS]
    times = {s.name: np.zeros(len(qps)) for s in solvers}
    first = {s.name: np.full(len(qps), np.nan) for s in solvers}
    fails = dict.fromkeys(times, 0)
    clock = time.perf_counter_ns
    for i, qp in enumerate(qps):
        if progress and i and i % 200 == 0:
            progress(f"[bench mpc]   {i} / {len(qps)} QPs")
        for s in solvers:
            job = s.prepare(qp)
            t0 = clock()
            y = s.solve(job)
            times[s.name][i] = (clock() - t0) * 1e-3
            if y is None or not np.all(np.isfinite(y)):
                fails[s.name] += 1
            else:
                first[s.name][i] = y[0]
    ref = first["quadprog"]
    out = {}
    for s in solvers:
        dev = np.abs(first[s.name] - ref)
        t = times[s.name][1:]  # the first QP includes the set-up
        out[s.name] = dict(us_median=float(np.median(t)), us_p99=float(np.percentile(t, 99)),
                           max_du0_dev_n=float(np.nanmax(dev)) if np.isfinite(dev).any()
                           else math.nan, failures=int(fails[s.name]))
        if s.name == "osqp":
            out[s.name]["iteration_cap_hits"] = int(s.cap_hits)
    return out


def _closed_loop_metrics(run: dict[str, Any]) -> dict[str, float]:
    """RMSE (second half), event counts and the largest deviation of the controller's first
    move from quadprog's exact solution of the same QP, over the run."""
    half = len(run["t"]) // 2
    m = run["metrics"]
    exact = _QuadprogExact()
    dev = max((abs(y[0] - exact.solve(exact.prepare(qp))[0])
               for qp, y in zip(run["qps"], run["sols"]) if y is not None), default=math.nan)
    return dict(rmse_mm=1e3 * float(np.sqrt(np.mean((run["x"] - run["r"])[half:] ** 2))),
                slack_steps=int(m["mpc_infeasible_steps"]),
                band_violation_steps=int(m["mpc_band_violation_steps"]),
                fallback_steps=int(m["mpc_fallback_steps"]),
                max_du0_dev_from_exact_n=float(dev))


# the closed-loop runs of each variant: the default (DAQP through its C API), the same solver
# through its Python wrapper daqp.Model (the same solves: what the wrapper costs), PIQP as
# configured, PIQP tight, and DAQP with the 1000x larger Hessian regularisation of the retry
# (what the regularisation moves)
LOOPS = {"default": {}, "daqp_python": {"daqp_interface": "python"}, "piqp": {"solver": "piqp"},
         "piqp_tight": {"solver": "piqp", "eps_abs": 1e-10, "max_iter": 500},
         "reg_1e-7": {"hessian_reg": 1e-7}}
# v2 only: the same runs with the admittance sign held within 0.01 N of zero
# (MPCParams.admittance_sign_hold_n): their spread against the spread of LOOPS (docs/mpc.md)
V2_HOLD_LOOPS = {f"hold_{label}": {**ov, "admittance_sign_hold_n": 0.01}
                 for label, ov in LOOPS.items() if label != "daqp_python"}


def loops_of(name: str) -> dict[str, dict[str, Any]]:
    """The closed-loop runs of variant ``name``."""
    return {**LOOPS, **(V2_HOLD_LOOPS if name == "mpc-v2" else {})}


# When issue 14 set the step goals (40 / 60 us median, 150 us p99; main at f949f03), this
# machine type ran bare mj_step of the testbed at 63.5x real time (3.15 us per 5 kHz substep)
# and the PIQP step of v1 / v2 at 167 / 287 us median. The goals are absolute times; the
# bench measures the same bare stepping now, in the same process, to say how fast this
# machine is against then (the testbed model has gained its end stops and shaker since).
ISSUE_BARE_SUBSTEP_US = 1e6 / (63.5 * 5000.0)
GOAL_STEP_US = {"mpc-v1": 40.0, "mpc-v2": 60.0}
GOAL_STEP_P99_US = 150.0


def machine_speed(seconds: float = 4.0, repeats: int = 3) -> float:
    """The bare ``mj_step`` Python loop of the testbed at rest (``bench.sim.bare_at_rest_rtf``),
    in us per substep: the best of ``repeats``."""
    from pneuarm.bench.sim import bare_at_rest_rtf
    from pneuarm.plants.testbed.plant import Testbed

    plant = Testbed()
    best = max(bare_at_rest_rtf(plant, [0.0254], "piston_force", seconds) for _ in range(repeats))
    return 1e6 / (best * plant.substeps_per_s)


IN_LOOP_SCENARIO, IN_LOOP_S = "testbed-sine", 20.0


def in_loop_step(name: str, duration_s: float) -> dict[str, Any]:
    """The MPC step as the simulation loop pays it: the testbed on MuJoCo (``IN_LOOP_SCENARIO``:
    the valve and chamber model at 5 kHz, the force loop at 1 kHz) under ``name`` with the
    bench's configuration (additive friction compensation) and reference
    (:func:`bench_reference`), for ``duration_s``; the controller is stepped inside the
    compiled ticks (``mpc_compiled_step``: no Python around it). The whole step's median and p99
    by its own clock (``O_KERNEL_US``), DAQP's part, the RMSE."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.loop import run_loop

    scn = load_scenario(IN_LOOP_SCENARIO, [f"controller={name}", "controller.friction=additive",
                                           f"duration_s={duration_s!r}"])
    plant, axes, events, _ = build_run(scn)
    axes[0].reference = ref = bench_reference(duration_s)
    trace = run_loop(plant, axes, duration_s, events=events, seed=scn.seed,
                     x0=[float(ref(0.0))], keep_diagnostics=False)
    m = trace.run_metrics[0]
    return dict(scenario=IN_LOOP_SCENARIO, duration_s=duration_s,
                compiled_tick_fraction=trace.compiled_ticks / len(trace["t"]),
                kernel_us_median=m["mpc_kernel_us_median"], kernel_us_p99=m["mpc_kernel_us_p99"],
                solve_us_median=m["mpc_solve_us_median"], solve_us_p99=m["mpc_solve_us_p99"],
                rmse_mm=1e3 * float(np.sqrt(np.mean((trace["x"] - trace["x_ref"]) ** 2))),
                slack_steps=int(sum(v for k, v in m.items() if k.startswith("mpc_slack_steps"))))


def bench_mpc(out_dir: str | Path, steps: int = 3000, qp_steps: int = 600,
              progress=print) -> dict[str, Any]:
    """MPC step time (whole ``controller.step``) and QP solvers on the recorded QPs.

    For v1 and v2 (N_p = 15, additive friction compensation): closed loop on the model plant
    for ``steps`` 100 Hz steps with the default solver (the time the loop pays), with PIQP and
    with PIQP at tight tolerance and with a smaller Hessian regularisation (closed-loop metrics,
    the force reference against the default run's, and every step's first move against
    quadprog's exact solution of the QP of that step); then the first ``qp_steps`` QPs of the
    default run, in sequence, by every solver of ``PEERS``. The step times include recording
    nothing: the QP copies are taken outside the timed call.

    Parameters
    ----------
    out_dir : where ``bench.json`` is written.
    steps, qp_steps : closed-loop steps per run, recorded QPs re-solved by every solver.
    progress : called with one line of text per phase.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()[0]
    result: dict[str, Any] = dict(machine=platform.processor() or platform.machine(),
                                  cpu_count=os.cpu_count(), load_avg_1min_start=load0,
                                  horizon=15, rate_hz=100, steps=steps, qp_steps=qp_steps,
                                  default_solver=MPCParams().solver, osqp=OSQP_SETTINGS)
    variants = {}
    wall0 = time.perf_counter()
    # warm-up of every configuration first (compiled kernels loaded or compiled, the C API
    # checked, first solves), then the set-up's objects out of the garbage collector's way
    # (gc.freeze), so that the timed runs see neither compilation nor collections of it
    for name in ("mpc-v1", "mpc-v2"):
        for ov in loops_of(name).values():
            run_model_loop(make_controller(name, {"friction": "additive", **ov}), 0.5)
        in_loop_step(name, 0.5)
    gc.collect()
    gc.freeze()
    progress(f"[bench mpc] warm-up done ({time.perf_counter() - wall0:.1f} s)")
    bare_us: dict[str, list[float]] = {}
    for name in ("mpc-v1", "mpc-v2"):
        entry: dict[str, Any] = {}
        loops, ctrls = {}, {}
        for label, ov in loops_of(name).items():
            t0 = time.perf_counter()
            ctrl = ctrls[label] = make_controller(name, {"friction": "additive", **ov})
            if label == "default":  # the machine's speed just before and after the run
                bare_us[name] = [machine_speed()]
            run = run_model_loop(ctrl, steps * 0.01, record_qp=True)
            if label == "default":
                bare_us[name].append(machine_speed())
            loops[label] = run
            s = run["step_us"]
            entry[f"step_us_median{'' if label == 'default' else '_' + label}"] = float(np.median(s))
            entry[f"step_us_p99{'' if label == 'default' else '_' + label}"] = float(np.percentile(s, 99))
            sfx = "" if label == "default" else "_" + label
            entry[f"step_cpu_us_median{sfx}"] = float(np.median(run["step_cpu_us"]))
            entry[f"step_cpu_us_p99{sfx}"] = float(np.percentile(run["step_cpu_us"], 99))
            if label == "default":
                entry.update(step_us_max=float(np.max(s)), n_var=int(ctrl.qp.nvar),
                             n_ineq=int(ctrl.qp.n_ineq),
                             ref_us_median=float(np.median(run["ref_us"])),
                             solve_us_median=run["metrics"]["mpc_solve_us_median"],
                             solve_us_p99=run["metrics"]["mpc_solve_us_p99"],
                             # the step's compiled kernel alone: what the compiled ticks pay
                             kernel_us_median=run["metrics"]["mpc_kernel_us_median"],
                             kernel_us_p99=run["metrics"]["mpc_kernel_us_p99"],
                             solver_interface=ctrl.qp.solver_interface)
            progress(f"[bench mpc] {name} closed loop, {label}: {steps} steps, step median "
                     f"{np.median(s):.1f} us, p99 {np.percentile(s, 99):.1f} us (CPU time "
                     f"{np.median(run['step_cpu_us']):.1f} / {np.percentile(run['step_cpu_us'], 99):.1f}"
                     f" us) ({time.perf_counter() - t0:.1f} s)")
        ref = loops["default"]
        entry["closed_loop"] = {label: dict(_closed_loop_metrics(run), max_f_dev_from_default_n=float(
            np.max(np.abs(run["f_ref"] - ref["f_ref"])))) for label, run in loops.items()}
        entry["step_ratio_default_to_piqp"] = entry["step_us_median"] / entry["step_us_median_piqp"]
        entry["step_ratio_default_to_daqp_python"] = (entry["step_us_median"]
                                                      / entry["step_us_median_daqp_python"])
        t0 = time.perf_counter()
        entry["solvers"] = compare_solvers(loops["default"]["qps"][:qp_steps], progress)
        entry["warm_start"] = warm_starts(loops["default"]["qps"], ctrls["default"].qp)
        progress(f"[bench mpc] {name}: {qp_steps} recorded QPs by {len(PEERS)} solvers "
                 f"({time.perf_counter() - t0:.1f} s)")
        t0 = time.perf_counter()
        entry["in_loop"] = in_loop_step(name, IN_LOOP_S)
        progress(f"[bench mpc] {name} in the compiled ticks ({IN_LOOP_SCENARIO}'s plant, "
                 f"{IN_LOOP_S:.0f} s): step median {entry['in_loop']['kernel_us_median']:.1f} us, "
                 f"p99 {entry['in_loop']['kernel_us_p99']:.1f} us "
                 f"({time.perf_counter() - t0:.1f} s)")
        variants[name] = entry
    gc.unfreeze()
    # > 1: this machine is slower now than when the goals were set (per variant: the bare
    # stepping just before and after its default run)
    slow = {v: float(np.mean(b)) / ISSUE_BARE_SUBSTEP_US for v, b in bare_us.items()}
    result["machine_speed"] = dict(
        bare_testbed_substep_us=bare_us, issue_bare_substep_us=ISSUE_BARE_SUBSTEP_US,
        slowdown_vs_issue=slow,
        # the step times scaled to the machine speed of then (an estimate: one workload's ratio)
        step_us_median_at_issue_speed={v: e["step_us_median"] / slow[v] for v, e in variants.items()},
        step_us_p99_at_issue_speed={v: e["step_us_p99"] / slow[v] for v, e in variants.items()},
        kernel_us_median_at_issue_speed={v: e["kernel_us_median"] / slow[v]
                                         for v, e in variants.items()},
        kernel_us_p99_at_issue_speed={v: e["kernel_us_p99"] / slow[v] for v, e in variants.items()},
        in_loop_us_median_at_issue_speed={v: e["in_loop"]["kernel_us_median"] / slow[v]
                                          for v, e in variants.items()},
        in_loop_us_p99_at_issue_speed={v: e["in_loop"]["kernel_us_p99"] / slow[v]
                                       for v, e in variants.items()},
        goal_step_us_median=GOAL_STEP_US, goal_step_us_p99=GOAL_STEP_P99_US)
    result["variants"] = variants
    result["load_avg_1min_end"] = os.getloadavg()[0]
    result["wall_s"] = time.perf_counter() - wall0
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    for line in summary_table(result):
        progress(line)
    return result


def summary_table(result: dict[str, Any]) -> list[str]:
    """The short table the bench prints at the end."""
    lines = [f"MPC step (whole controller.step, default solver {result['default_solver']}; "
             f"load {result['load_avg_1min_start']:.1f} -> {result['load_avg_1min_end']:.1f} "
             f"on {result['cpu_count']} cores)"]
    for v, e in result["variants"].items():
        lines.append(f"  {v}: median {e['step_us_median']:.1f} us, p99 {e['step_us_p99']:.1f} us "
                     f"(PIQP {e['step_us_median_piqp']:.1f} us, ratio "
                     f"{e['step_ratio_default_to_piqp']:.2f}; DAQP through daqp.Model "
                     f"{e['step_us_median_daqp_python']:.1f} us, ratio "
                     f"{e['step_ratio_default_to_daqp_python']:.2f}); thread CPU time median "
                     f"{e['step_cpu_us_median']:.1f} us, p99 {e['step_cpu_us_p99']:.1f} us; of "
                     f"the step: its compiled kernel "
                     f"{e['kernel_us_median']:.1f} us, p99 {e['kernel_us_p99']:.1f} us; "
                     f"reference {e['ref_us_median']:.1f} us, DAQP update + solve "
                     f"{e['solve_us_median']:.1f} us (p99 {e['solve_us_p99']:.1f}) median")
        il = e["in_loop"]
        lines.append(f"    in the compiled ticks ({il['scenario']}'s plant, the same reference, "
                     f"{il['duration_s']:.0f} s, what "
                     f"the loop pays): step median {il['kernel_us_median']:.1f} us, p99 "
                     f"{il['kernel_us_p99']:.1f} us; DAQP update + solve median "
                     f"{il['solve_us_median']:.1f} us, p99 {il['solve_us_p99']:.1f} us; RMSE "
                     f"{il['rmse_mm']:.4f} mm, slack steps {il['slack_steps']}")
        for label, c in e["closed_loop"].items():
            lines.append(f"    closed loop {label:10s}: RMSE {c['rmse_mm']:.4f} mm, slack steps "
                         f"{c['slack_steps']}, fallback {c['fallback_steps']}, first move vs exact "
                         f"<= {c['max_du0_dev_from_exact_n']:.1e} N, max |F - F_default| "
                         f"{c['max_f_dev_from_default_n']:.2e} N")
    m = result.get("machine_speed")
    if isinstance(m, dict):
        at = m["step_us_median_at_issue_speed"]
        at99 = m["step_us_p99_at_issue_speed"]
        lines.append("  this machine's bare testbed stepping around each default run, against "
                     f"{m['issue_bare_substep_us']:.2f} us per substep when the goals were set: "
                     + ", ".join(f"{v} {np.mean(b):.2f} us ({m['slowdown_vs_issue'][v]:.2f}x)"
                                 for v, b in m["bare_testbed_substep_us"].items())
                     + "; scaled to that speed the step median is "
                     + ", ".join(f"{v} {at[v]:.1f} us (goal {m['goal_step_us_median'][v]:.0f})" for v in at)
                     + ", p99 " + ", ".join(f"{v} {at99[v]:.1f} us" for v in at99)
                     + f" (goal {m['goal_step_us_p99']:.0f}); the compiled kernel's median "
                     + ", ".join(f"{v} {x:.1f} us" for v, x in m["kernel_us_median_at_issue_speed"].items())
                     + ", p99 "
                     + ", ".join(f"{v} {x:.1f} us" for v, x in m["kernel_us_p99_at_issue_speed"].items())
                     + "; in the compiled ticks median "
                     + ", ".join(f"{v} {x:.1f} us" for v, x in m["in_loop_us_median_at_issue_speed"].items())
                     + ", p99 "
                     + ", ".join(f"{v} {x:.1f} us" for v, x in m["in_loop_us_p99_at_issue_speed"].items()))
    for v, e in result["variants"].items():
        for mode, w in e.get("warm_start", {}).items():
            lines.append(f"  {v}: DAQP working set {mode:5s}: iterations median "
                         f"{w['iterations_median']:.0f}, p90 {w['iterations_p90']:.0f}, p99 "
                         f"{w['iterations_p99']:.0f}; {w['us_median']:.1f} us median, p99 "
                         f"{w['us_p99']:.1f}; failures {w['failures']}")
    lines.append(f"  {'variant':7s} {'solver':9s} {'median us':>10s} {'p99 us':>9s} "
                 f"{'max|du0-exact| N':>17s} {'failures':>8s}")
    for v, e in result["variants"].items():
        for s, r in e["solvers"].items():
            extra = f"  (iteration cap {r['iteration_cap_hits']})" if "iteration_cap_hits" in r else ""
            lines.append(f"  {v:7s} {s:9s} {r['us_median']:10.1f} {r['us_p99']:9.1f} "
                         f"{r['max_du0_dev_n']:17.2e} {r['failures']:8d}{extra}")
    return lines
