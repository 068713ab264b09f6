"""Randomised feasibility of the MPC QPs (issue 12): mpc-v1/v2 x parameters within their
documented ranges x references x soft constraints on/off, on the model plant (the MPC's own
design model with friction, fast) and on the MuJoCo testbed (with shaker pushes).

The QP is feasible by construction (docs/mpc.md, "Feasibility"): the assertions are zero
solver failures and zero fallbacks in every run, soft or hard band; slack steps are what
remains and are reported (``pytest -s`` prints the table). Seeded: same numbers every run.
"""

import math

import numpy as np
import pytest

import pneuarm.control.mpc  # noqa: F401  (registers mpc-v1, mpc-v2)
from pneuarm.bench.mpc import run_model_loop
from pneuarm.control.base import make_controller
from pneuarm.plants.model import ModelPlant
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.references import Chirp, Constant, Sine
from pneuarm.sim.events import Shaker
from pneuarm.sim.loop import simulate

COUNTERS = ("mpc_steps", "mpc_infeasible_steps", "mpc_fallback_steps", "mpc_solver_failures",
            "mpc_band_unreachable_steps", "mpc_band_violation_steps")


class _SquareSine:
    """A sine plus square steps: the error, and so the band, jumps (v2's admittance signs flip)."""

    def __init__(self, bias_m: float, amp_m: float, freq_hz: float, step_m: float,
                 period_s: float) -> None:
        self.b, self.a, self.f, self.s, self.p = bias_m, amp_m, freq_hz, step_m, period_s

    def __call__(self, t):
        tt = np.asarray(t, float)
        out = self.b + self.a * np.sin(2 * np.pi * self.f * tt) + self.s * (np.floor(tt / self.p) % 2)
        return out if np.ndim(t) else float(out)

    def derivatives(self, t: float) -> tuple[float, float, float]:
        w = 2 * math.pi * self.f
        return (float(self(t)), self.a * w * math.cos(w * t), -self.a * w * w * math.sin(w * t))


def _random_params(rng: np.random.Generator, soft: bool, testbed: bool) -> dict:
    """MPC parameters drawn within their documented ranges (MPCParams)."""
    k_max = 0.0 if rng.random() < 0.1 else float(10 ** rng.uniform(2.5, 4.5))
    p = dict(
        k_max_n_per_m=k_max,
        b_max_ns_per_m=float(rng.choice([0.0, rng.uniform(0, 300)])),
        m_max_kg=float(rng.choice([0.0, 0.0, rng.uniform(0, 2)])),
        du_max_n=float(rng.uniform(2.0, 30.0)),
        horizon=int(rng.integers(5, 26)),
        q_pos=float(10 ** rng.uniform(1, 3)),
        r_du=float(rng.choice([0.0, 1e-4, 1e-2])),
        f_max_n=float(rng.uniform(20.0, 200.0)),
        force_limit=str(rng.choice(["fixed", "supply"])),
        friction=str(rng.choice(["none", "additive", "cascaded"])),
        dual_mode=bool(rng.random() < 0.25),
        disturbance_model=str(rng.choice(["none", "estimate"])),
        soft_constraints=soft,
    )
    if testbed:
        p["rate_limit"] = str(rng.choice(["fixed", "model"]))
    return p


def _random_reference(rng: np.random.Generator, centre_m: float, span_m: float):
    kind = rng.integers(4)
    amp = float(rng.uniform(0.1, 1.0) * span_m)
    if kind == 0:
        return Sine(centre_m, amp, float(rng.uniform(0.2, 3.0)))
    if kind == 1:
        return Chirp(centre_m, amp, 0.2, float(rng.uniform(2.0, 8.0)), 2.0)
    if kind == 2:
        return Constant(centre_m + float(rng.uniform(-1, 1)) * span_m)
    return _SquareSine(centre_m, 0.5 * amp, float(rng.uniform(0.3, 2.0)), 0.5 * amp,
                       float(rng.uniform(0.3, 1.0)))


def _report(title: str, rows: list[tuple[str, dict]]) -> None:
    tot = {k: sum(m[k] for _, m in rows) for k in COUNTERS}
    with_slack = sum(m["mpc_infeasible_steps"] > 0 for _, m in rows)
    print(f"\n{title}: {len(rows)} runs, {with_slack} with slack steps; totals "
          + ", ".join(f"{k.removeprefix('mpc_')} {v}" for k, v in tot.items()))
    for label in sorted({lab for lab, _ in rows}):
        sub = [m for lab, m in rows if lab == label]
        print(f"  {label:14s} runs {len(sub):3d}  slack steps {sum(m['mpc_infeasible_steps'] for m in sub):5d}"
              f" / {sum(m['mpc_steps'] for m in sub):6d}  unreachable band {sum(m['mpc_band_unreachable_steps'] for m in sub):4d}"
              f"  fallback {sum(m['mpc_fallback_steps'] for m in sub)}  failures {sum(m['mpc_solver_failures'] for m in sub)}")


def test_random_mpc_qps_feasible_model_plant():
    """64 seeded runs (1.5 s, 150 steps each) on the model plant: no solver failure, no
    fallback."""
    rng = np.random.default_rng(20261216)
    rows = []
    for i in range(64):
        name = ("mpc-v1", "mpc-v2")[i % 2]
        soft = bool((i // 2) % 2)
        params = _random_params(rng, soft, testbed=False)
        ctrl = make_controller(name, params)
        ref = _random_reference(rng, 0.022, 0.015)
        run = run_model_loop(ctrl, 1.5, ref=ref, x0_m=float(ref(0.0)) + float(rng.uniform(-3e-3, 3e-3)))
        m = run["metrics"]
        assert np.all(np.isfinite(run["f_ref"])), params
        assert m["mpc_solver_failures"] == 0, (name, params, m)
        assert m["mpc_fallback_steps"] == 0, (name, params, m)
        if name == "mpc-v1" and not params["dual_mode"]:
            # v1's only soft rows are the band, reachable by construction: no slack at all
            assert m["mpc_infeasible_steps"] == 0, (params, m)
        rows.append((f"{name} {'soft' if soft else 'hard'}", m))
    _report("model plant", rows)


def test_random_mpc_qps_feasible_testbed():
    """12 seeded 1.5 s testbed runs with shaker pushes: no solver failure, no fallback."""
    rng = np.random.default_rng(12)
    rows = []
    for i in range(12):
        name = ("mpc-v1", "mpc-v2")[i % 2]
        soft = bool((i // 2) % 2)
        params = _random_params(rng, soft, testbed=True)
        ctrl = make_controller(name, params)
        ref = _random_reference(rng, 0.0254, 0.012)
        push = float(rng.uniform(-30.0, 30.0))
        start = float(rng.uniform(0.3, 1.0))
        shaker = Shaker("force", lambda t, f=push: f, engage_s=start, release_s=start + 0.3)
        trace = simulate(Testbed(), ctrl, ref, 1.5, events=[shaker], seed=i)
        m = trace.run_metrics[0]
        assert m["mpc_solver_failures"] == 0, (name, params, m)
        assert m["mpc_fallback_steps"] == 0, (name, params, m)
        rows.append((f"{name} {'soft' if soft else 'hard'}", m))
    _report("testbed", rows)


@pytest.mark.parametrize("soft", [True, False])
def test_band_out_of_reach_is_approached_at_full_rate(soft):
    """A band that collapses far below the current input (K_max drops to 0 while 40 N are
    held against a load): the QP stays feasible, u moves toward the band by exactly Δu_max
    per step."""
    ctrl = make_controller("mpc-v1", {"soft_constraints": soft, "du_max_n": 10.0})
    plant = ModelPlant(friction=False)
    plant.f_ext = -40.0
    run_model_loop(ctrl, 1.0, plant=plant, ref=Constant(0.03), x0_m=0.02)
    held = ctrl.u_prev
    assert held > 35.0  # the load is held on the band edge K_max e
    ctrl.set_bounds(k_max_n_per_m=0.0, b_max_ns_per_m=0.0)
    u = []
    for k in range(3):
        y = plant.measure()[0]
        ctrl.step(1.0 + 0.01 * k, y, Constant(0.03))
        u.append(ctrl.u_prev)
        plant.advance(50, [ctrl.f_applied])  # 10 ms at the model's 5 kHz
    np.testing.assert_allclose(np.diff([held, *u]), -10.0, atol=1e-6)
    m = ctrl.run_metrics()
    assert m["mpc_band_unreachable_steps"] == 3 and m["mpc_fallback_steps"] == 0
    assert m["mpc_infeasible_steps"] == 0
