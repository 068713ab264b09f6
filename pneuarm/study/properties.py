"""Randomised property suite (issue 12): many short closed-loop runs that must never break a
physical invariant or crash, whatever controller, parameters, reference and disturbance.

One master seed gives every run its own seed (``numpy`` ``default_rng([master, index])``), so a
run is reproduced from (master seed, index) alone. The run's plant and controller come round-robin
from ``CONTROLLERS`` and its event kind round-robin from ``EVENT_KINDS`` (every combination is
covered once the count reaches the number of combinations); everything else is drawn:

- controller parameters: log-uniform in the sub-ranges of ``SPACES`` (each inside its field's
  documented ``lo``/``hi``, checked by ``check_spaces``), every choice field of the parameter set
  uniformly among its documented choices (minus ``EXCLUDED_CHOICES``);
- a reference (constant, sine, chirp, steps) inside the axis range with a margin;
- a disturbance: testbed shaker push and release (force source, or position servo pushing the
  cart off its reference) or a change of the controller's bound; arm pushes on link3/link5,
  strikes of the hand, bound changes mid-run.

The whole documented option space (every ``pneuarm params`` key, every plant) is sampled by
``pneuarm.study.option_space`` (``pneuarm bench properties``).

Each run records: an invariant failure (``InvariantViolation``: invariant, time, value), any
other exception (a crash), the MPC counters of every axis controller (``run_metrics``), and
whether it ran away: the tracking error over the last ``TAIL_S`` of the run (after every
disturbance) beyond ``RUNAWAY_FRACTION`` of the axis range. Open-loop runs track nothing: their
runaway is not counted.

    python -m pneuarm.study.properties --runs 2000 --workers 2 --out runs/properties
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import traceback
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm import references
from pneuarm.control.base import make_controller, registry
from pneuarm.hinge_units import params_class, piston_names, user_name
from pneuarm.invariants import SimulationDiverged
from pneuarm.scenarios.schema import PISTON_UNIT_OPTIONS
from pneuarm.sim.events import BoundChange, Impact, Push, Shaker
from pneuarm.sim.loop import AxisLoop, run_loop
from pneuarm.study.executors.local import exit_with_parent

DURATION_S = 1.5
TAIL_S = 0.3  # runaway is judged over the last TAIL_S; every event ends before it
SETTLE_S = 0.2  # a step reference's last level starts this long before the tail
RUNAWAY_FRACTION = 0.25  # of the axis range
REFERENCE_MARGIN = 0.1  # references stay this fraction of the range inside each end

# Controllers per plant: every registered controller on the testbed; on the arm those with a
# force (torque) output, which its joints need, except SMC, testbed-only: its eq. 57 computes
# chamber volumes from the controlled coordinate, a stroke on the testbed but an angle on an arm
# joint. (Open-loop drives the valve with a voltage schedule: on the arm it would only slam a
# joint into its stop under gravity; the testbed's Fig. 13 test is the meaningful one.)
TESTBED_ONLY = ("smc",)


def _controllers() -> dict[str, tuple[str, ...]]:
    reg = registry()
    return {"testbed": tuple(sorted(reg)),
            "arm": tuple(n for n in sorted(reg) if reg[n].output == "force" and n not in TESTBED_ONLY)}


CONTROLLERS = _controllers()
EVENT_KINDS = {
    "testbed": ("none", "shaker-force", "shaker-position", "bound-change"),
    "arm": ("none", "push", "impact", "bound-change"),
}
REFERENCE_KINDS = ("constant", "sine", "chirp", "steps")

# Sampled sub-ranges (log-uniform) of the numeric parameters; the rest keep their defaults or
# the values in BASE. Testbed values in piston units (m, N); arm values in joint units (rad,
# N m: the keys of pneuarm.hinge_units), around the tuning of the arm scenarios (scenarios/arm-*.toml). The testbed ranges
# follow Fig. 32's tuning spans where the thesis gives one.
_MPC_TESTBED = {"k_max_n_per_m": (300.0, 2e4), "b_max_ns_per_m": (10.0, 300.0),
                "du_max_n": (3.0, 30.0), "f_max_n": (50.0, 200.0), "horizon": (8, 25)}
_MPC_ARM = {"k_max_nm_per_rad": (5.0, 1000.0), "b_max_nms_per_rad": (0.5, 5.0),
            "du_max_nm": (0.2, 0.6), "f_max_nm": (3.0, 10.0), "horizon": (8, 25)}
SPACES: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "testbed": {
        "pid": {"kp_n_per_m": (1e3, 2e4), "ki_n_per_m_s": (3e3, 1e5), "kd_ns_per_m": (20.0, 300.0),
                "derivative_cutoff_hz": (5.0, 50.0)},
        "lqt": {"q_position": (1e6, 1e9), "q_integral": (1e7, 1e10), "force_loop_hz": (20.0, 60.0),
                "force_loop_zeta": (0.3, 1.0)},
        "impedance": {"stiffness_n_per_m": (500.0, 1e4), "damping_ratio": (0.3, 2.0),
                      "target_mass_kg": (1.0, 6.0)},
        "smc": {"lambda_per_s": (10.0, 150.0), "k_sat_m2": (3e-8, 1e-6), "boundary_layer": (2.0, 50.0)},
        "mpc-v1": _MPC_TESTBED, "mpc-v2": _MPC_TESTBED, "open-loop": {},
    },
    "arm": {
        "pid": {"kp_nm_per_rad": (20.0, 120.0), "ki_nm_per_rad_s": (50.0, 500.0), "kd_nms_per_rad": (0.3, 4.0),
                "force_limit_nm": (3.0, 10.0), "derivative_cutoff_hz": (10.0, 30.0)},
        "lqt": {"q_position": (3e3, 1e5), "q_integral": (1e4, 1e6), "force_loop_hz": (20.0, 60.0),
                "force_loop_zeta": (0.3, 1.0)},
        "impedance": {"stiffness_nm_per_rad": (5.0, 100.0), "damping_ratio": (0.5, 2.0),
                      "target_mass_kgm2": (0.005, 0.05)},
        "mpc-v1": _MPC_ARM, "mpc-v2": _MPC_ARM,
    },
}
# Fixed values besides the defaults: the arm's joint units (from scenarios/arm-*.toml).
_ARM_MPC_BASE = {"kf_sigma_x_rad": 1e-4, "kf_sigma_f_nm": 0.05, "kf_sigma_u_nm": 0.05,
                 "kf_sigma_d_nm_per_s": 50.0, "integral_clamp_rad_s": 0.05}
BASE: dict[str, dict[str, dict[str, Any]]] = {
    "testbed": {},
    "arm": {"mpc-v1": _ARM_MPC_BASE, "mpc-v2": _ARM_MPC_BASE,
            "lqt": {"r_force": 1.0, "viscous_kgm2_per_s": 0.05, "force_limit_nm": 10.0},
            "impedance": {"mass_estimate_kgm2": 0.02, "damping_estimate_nms_per_rad": 0.05,
                          "friction_estimate_nm": 0.1, "force_limit_nm": 10.0}},
}
RATES_HZ = (100.0, 200.0, 250.0)  # controller rates drawn (divisors of the 1 kHz fast tick)
# Documented choices not drawn on the arm: the options the scenario schema refuses on an arm
# joint (``PISTON_UNIT_OPTIONS``: they compute in piston units whatever the axis).
EXCLUDED_CHOICES = {"arm": PISTON_UNIT_OPTIONS}
# What a bound change changes: the MPCs' bounds (Fig. 61), else the dominant gain (the
# controllers' own field names; on the arm their joint-unit keys, ``_params_class``).
BOUND_KEYS = {"mpc-v1": ("k_max_n_per_m", "b_max_ns_per_m"), "mpc-v2": ("k_max_n_per_m", "b_max_ns_per_m"),
              "pid": ("kp_n_per_m",), "impedance": ("stiffness_n_per_m",), "smc": ("lambda_per_s",)}


def _params_class(plant: str, name: str) -> type:
    """The parameter set the plant's scenario keys of controller ``name`` follow."""
    return params_class(registry()[name].Params, plant == "arm")


def check_spaces() -> None:
    """Every sampled sub-range lies inside its field's documented range (ValueError if not)."""
    for plant, spaces in SPACES.items():
        for name, space in spaces.items():
            fields = {f.name: f for f in dataclasses.fields(_params_class(plant, name))}
            for key, (lo, hi) in {**space, **{k: (v, v) for k, v in BASE[plant].get(name, {}).items()}}.items():
                if key not in fields:
                    raise ValueError(f"SPACES[{plant!r}][{name!r}]: {name} has no parameter {key!r}")
                md = fields[key].metadata
                if not lo <= hi or (md["lo"] is not None and lo < md["lo"]) or (md["hi"] is not None and hi > md["hi"]):
                    raise ValueError(f"SPACES[{plant!r}][{name!r}][{key!r}] = ({lo}, {hi}): outside "
                                     f"the documented range [{md['lo']}, {md['hi']}]")


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def draw_params(rng: np.random.Generator, plant: str, name: str) -> dict[str, Any]:
    """Parameter overrides of one controller: SPACES sub-ranges, every choice field, a rate."""
    params: dict[str, Any] = dict(BASE[plant].get(name, {}))
    for key, (lo, hi) in SPACES[plant].get(name, {}).items():  # a new controller: its defaults
        params[key] = int(rng.integers(lo, hi + 1)) if isinstance(lo, int) else _log_uniform(rng, lo, hi)
    excluded = EXCLUDED_CHOICES.get(plant, {})
    for f in dataclasses.fields(_params_class(plant, name)):
        choices = [c for c in f.metadata.get("choices", ()) if c not in excluded.get(f.name, ())]
        if choices:
            params[f.name] = choices[int(rng.integers(len(choices)))]
    if name != "open-loop" and "rate_hz" in {f.name for f in dataclasses.fields(registry()[name].Params)}:
        params["rate_hz"] = float(rng.choice(RATES_HZ))
    return params


def draw_reference(rng: np.random.Generator, kind: str, lo: float, hi: float,
                   duration_s: float) -> dict[str, Any]:
    """A reference spec (``make_reference``) staying inside [lo, hi] shrunk by the margin."""
    span = hi - lo
    lo, hi = lo + REFERENCE_MARGIN * span, hi - REFERENCE_MARGIN * span
    half = 0.5 * (hi - lo)
    if kind == "constant":
        return {"kind": "constant", "value_m": float(rng.uniform(lo, hi))}
    if kind == "steps":
        # the last level starts SETTLE_S before the tail, so the tail judges a settled response
        levels = [float(v) for v in rng.uniform(lo, hi, size=int(rng.integers(2, 5)))]
        period = (duration_s - TAIL_S - SETTLE_S) / (len(levels) - 1)
        return {"kind": "steps", "levels_v": levels, "period_s": period}
    amp = float(rng.uniform(0.1, 1.0)) * half
    bias = float(rng.uniform(lo + amp, hi - amp))
    if kind == "sine":
        return {"kind": "sine", "bias_m": bias, "amplitude_m": amp, "freq_hz": _log_uniform(rng, 0.2, 3.0)}
    f0 = _log_uniform(rng, 0.1, 1.0)
    return {"kind": "chirp", "bias_m": bias, "amplitude_m": amp, "f0_hz": f0,
            "f1_hz": f0 * _log_uniform(rng, 2.0, 8.0), "duration_s": duration_s}


def _unit(rng: np.random.Generator) -> list[float]:
    """A random direction in the arm's x-z plane."""
    a = rng.uniform(0.0, 2 * math.pi)
    return [math.cos(a), 0.0, math.sin(a)]


def draw_events(rng: np.random.Generator, kind: str, plant: str, name: str,
                duration_s: float) -> list[dict[str, Any]]:
    """Event specs of one run, all inside [0.2 s, duration - TAIL_S)."""
    t_end = duration_s - TAIL_S
    if kind == "none" or (kind == "bound-change" and name not in BOUND_KEYS):
        return []
    if kind == "bound-change":
        t = float(rng.uniform(0.2, t_end))
        space = SPACES[plant].get(name, {})
        keys = [user_name(registry()[name].Params, k, plant == "arm") for k in BOUND_KEYS[name]]
        if not all(k in space for k in keys):
            return []
        axes = ("x",) if plant == "testbed" else ("theta13", "theta35")
        return [{"kind": "bound-change", "t_s": t, "joint": str(rng.choice(axes)),
                 "params": {k: _log_uniform(rng, *space[k]) for k in keys}}]
    start = float(rng.uniform(0.2, 0.5 * t_end))
    length = float(rng.uniform(0.2, t_end - start))
    if kind == "shaker-force":
        return [{"kind": kind, "engage_s": start, "release_s": start + length,
                 "force_n": float(rng.uniform(-60.0, 60.0)), "ramp_s": float(rng.uniform(0.0, 0.1))}]
    if kind == "shaker-position":
        return [{"kind": kind, "engage_s": start, "release_s": start + length,
                 "offset_m": float(rng.uniform(-0.008, 0.008)), "rise_s": float(rng.uniform(0.02, 0.2))}]
    link = str(rng.choice(("link3", "link5")))
    if kind == "push":
        force = float(rng.uniform(2.0, 15.0))
        return [{"kind": kind, "link": link, "start_s": start, "duration_s": length,
                 "force_n": [force * c for c in _unit(rng)], "ramp_s": float(rng.uniform(0.0, 0.1))}]
    # impact: out and back before the tail
    speed = float(rng.uniform(0.3, 1.0))
    approach = float(rng.uniform(0.02, 0.05))
    over = float(rng.uniform(0.005, 0.05))
    speed = max(speed, 2 * (approach + over) / (t_end - start))
    return [{"kind": kind, "link": link, "start_s": start, "speed_m_per_s": speed,
             "direction": _unit(rng), "approach_m": approach, "overtravel_m": over}]


@dataclasses.dataclass(frozen=True)
class Case:
    """One randomised run, JSON-serialisable (``dataclasses.asdict``)."""

    index: int
    seed: int
    plant: str
    controller: str
    params: list[dict[str, Any]]  # per axis
    references: list[dict[str, Any]]  # per axis
    events: list[dict[str, Any]]
    event_kind: str
    feedforward: str  # arm joints
    x0: list[float] | None
    duration_s: float


_AXIS_RANGES: dict[str, list[tuple[float, float]]] = {}


def axis_ranges(plant: str) -> list[tuple[float, float]]:
    """(lo, hi) of each axis of a default plant (m or rad)."""
    if plant not in _AXIS_RANGES:
        _AXIS_RANGES[plant] = [(ax.lo, ax.hi) for ax in make_plant(plant).axes]
    return _AXIS_RANGES[plant]


def generate(count: int, master_seed: int = 0, duration_s: float = DURATION_S) -> list[Case]:
    """The first ``count`` cases of master seed ``master_seed``."""
    combos = [(p, c) for p, names in CONTROLLERS.items() for c in names]
    cases = []
    for i in range(count):
        rng = np.random.default_rng([master_seed, i])
        plant, name = combos[i % len(combos)]
        kinds = EVENT_KINDS[plant]
        event_kind = kinds[(i // len(combos)) % len(kinds)]
        ranges = axis_ranges(plant)
        x0 = None
        if name == "open-loop":  # the reference is the valve voltage (V) about the centre
            levels = [float(v) for v in 5.25 + rng.uniform(-1.5, 1.5, size=int(rng.integers(2, 5)))]
            refs = [{"kind": "steps", "levels_v": levels, "period_s": duration_s / len(levels)}]
            x0 = [float(rng.uniform(*ranges[0]))]
        else:
            refs = [draw_reference(rng, str(rng.choice(REFERENCE_KINDS)), lo, hi, duration_s)
                    for lo, hi in ranges]
        params = [draw_params(rng, plant, name) for _ in ranges]
        events = draw_events(rng, event_kind, plant, name, duration_s)
        feedforward = str(rng.choice(("none", "gravity", "full"))) if plant == "arm" else "none"
        cases.append(Case(i, int(rng.integers(2**31)), plant, name, params, refs, events,
                          event_kind, feedforward, x0, duration_s))
    return cases


_PLANTS: dict[str, Any] = {}


def make_plant(plant: str):
    """The default plant of that name, built once per process and reset by every run."""
    if plant not in _PLANTS:
        if plant == "testbed":
            from pneuarm.plants.testbed.plant import Testbed
            _PLANTS[plant] = Testbed()
        elif plant == "arm":
            from pneuarm.plants.arm.plant import ArmPlant
            _PLANTS[plant] = ArmPlant()
        else:
            raise ValueError(f"plant = {plant!r}: must be testbed or arm")
    return _PLANTS[plant]


def make_reference(spec: dict[str, Any]):
    """The reference object of a drawn spec (fields in axis units, as ``draw_reference`` gives)."""
    cls = {"constant": references.Constant, "sine": references.Sine, "chirp": references.Chirp,
           "steps": references.Steps}[spec["kind"]]
    return cls(**{k: v for k, v in spec.items() if k != "kind"})


def _event(spec: dict[str, Any], refs: list):
    spec = dict(spec)
    kind = spec.pop("kind")
    if kind == "bound-change":
        return BoundChange(**spec)
    if kind == "push":
        return Push(**{**spec, "force_n": tuple(spec["force_n"])})
    if kind == "impact":
        return Impact(**{**spec, "direction": tuple(spec["direction"])})
    if kind == "shaker-force":
        f, t0, ramp = spec["force_n"], spec["engage_s"], spec["ramp_s"]
        signal = (lambda t: f * min(1.0, (t - t0) / ramp)) if ramp > 0 else (lambda t: f)
        return Shaker("force", signal, spec["engage_s"], spec["release_s"])
    if kind == "shaker-position":  # the servo follows the reference, then pushes the cart off it
        ref, d, t0, rise = refs[0], spec["offset_m"], spec["engage_s"], spec["rise_s"]
        return Shaker("position", lambda t: float(ref(t)) + d * references.smooth_step(t, t0, rise),
                      spec["engage_s"], spec["release_s"])
    raise ValueError(f"event kind {kind!r}: unknown")


def build(case: Case):
    """(plant, axis loops, events) of a case through the one loop's API."""
    plant = make_plant(case.plant)
    refs = [make_reference(r) for r in case.references]
    axes = []
    keys = _params_class(case.plant, case.controller)  # the case's keys: joint units on the arm
    for params, ref in zip(case.params, refs):
        ctrl = make_controller(case.controller, params, hinge=case.plant == "arm")
        if case.plant == "arm":
            from pneuarm.sim.adapters import JointAdapter
            axes.append(AxisLoop(ctrl, ref, JointAdapter(ctrl, case.feedforward)))
        else:
            axes.append(AxisLoop(ctrl, ref))
    events = [{**e, "params": piston_names(keys, e["params"])} if e["kind"] == "bound-change" else e
              for e in case.events]
    return plant, axes, [_event(e, refs) for e in events]


MPC_COUNTERS = ("mpc_steps", "mpc_infeasible_steps", "mpc_fallback_steps", "mpc_solver_failures")


def run_case(case: Case) -> dict[str, Any]:
    """Run one case; the outcome ("ok", "invariant", "diverged", "crash") and what it measured."""
    out: dict[str, Any] = {"index": case.index, "seed": case.seed, "plant": case.plant,
                           "controller": case.controller, "event_kind": case.event_kind,
                           "outcome": "ok", "runaway": False}
    wall0 = time.perf_counter()
    axes = []
    try:
        plant, axes, events = build(case)
        trace = run_loop(plant, axes, case.duration_s, events=events, seed=case.seed,
                         x0=case.x0, keep_diagnostics=False)
    except SimulationDiverged as exc:
        invariant = getattr(exc, "invariant", None)
        out.update(outcome="invariant" if invariant else "diverged", error=str(exc))
        if invariant:
            out.update(invariant=invariant, t_s=exc.t_s, value=exc.value, detail=exc.detail)
    except Exception as exc:  # a crash: a bug to fix or report
        out.update(outcome="crash", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=-4))
    else:
        if case.controller != "open-loop":
            tail = trace["t"] > case.duration_s - TAIL_S
            worst = 0.0
            for name, (lo, hi) in zip(trace.axes, axis_ranges(case.plant)):
                err = np.max(np.abs(trace[name][tail] - trace[name + "_ref"][tail])) / (hi - lo)
                worst = max(worst, float(err))
            out.update(tail_error_fraction=worst, runaway=worst > RUNAWAY_FRACTION)
    # counted up to the end of the run or the invariant failure; a crash may come before the
    # controllers were set up (no counters), and must not be masked by reading them
    metrics = [] if out["outcome"] == "crash" else [ax.controller.run_metrics() for ax in axes]
    for key in MPC_COUNTERS:
        out[key] = int(sum(m.get(key, 0) for m in metrics))
    out["wall_s"] = time.perf_counter() - wall0
    return out


def run_cases(cases: Iterable[Case], workers: int = 1, progress: bool = False,
              on_result: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run the cases (in ``workers`` processes when > 1), results in case order.

    ``on_result`` sees each result as it arrives; on Ctrl-C the results so far are returned."""
    cases = list(cases)
    results = []
    t0 = time.perf_counter()
    if workers <= 1:
        it = map(run_case, cases)
        pool = None
    else:
        # spawned by this process (not a forkserver), so they die with it, kill -9 included:
        # a killed forkserver run left its server and both workers running
        pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                   initializer=exit_with_parent, initargs=(os.getpid(),))
        it = pool.map(run_case, cases, chunksize=4)
    try:
        for k, res in enumerate(it, 1):
            results.append(res)
            if on_result is not None:
                on_result(res)
            if progress and (k % 50 == 0 or k == len(cases)):
                bad = sum(r["outcome"] != "ok" for r in results)
                print(f"  {k}/{len(cases)} runs, {bad} failed, {time.perf_counter() - t0:.0f} s",
                      file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        print(f"  interrupted after {len(results)} runs", file=sys.stderr)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return results


def summary_table(results: list[dict[str, Any]]) -> str:
    """The markdown table: per plant and controller, runs, failures, MPC counters, runaways."""
    rows: dict[tuple[str, str], Counter] = defaultdict(Counter)
    for r in results:
        c = rows[(r["plant"], r["controller"])]
        c["runs"] += 1
        c[r["outcome"]] += 1
        c["runaway"] += bool(r["runaway"])
        for key in MPC_COUNTERS:
            c[key] += r.get(key, 0)
            c[key + "_runs"] += r.get(key, 0) > 0
    head = ("| plant | controller | runs | invariant failures | crashes | diverged | runaway runs "
            "| MPC steps | infeasible steps (runs) | fallback steps (runs) | solver failures (runs) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    order = [(p, c) for p, names in CONTROLLERS.items() for c in names]
    for key in sorted(rows, key=lambda k: order.index(k) if k in order else len(order)):
        c = rows[key]
        mpc = key[1].startswith("mpc")
        counters = [f"{c[k]} ({c[k + '_runs']})" if mpc else "-" for k in MPC_COUNTERS[1:]]
        runaway = "n/a" if key[1] == "open-loop" else str(c["runaway"])
        lines.append(f"| {key[0]} | {key[1]} | {c['runs']} | {c['invariant']} | {c['crash']} | "
                     f"{c['diverged']} | {runaway} | {c['mpc_steps'] if mpc else '-'} | " + " | ".join(counters) + " |")
    total = Counter()
    for c in rows.values():
        total.update(c)
    lines.append(f"| all | all | {total['runs']} | {total['invariant']} | {total['crash']} | "
                 f"{total['diverged']} | {total['runaway']} | {total['mpc_steps']} | "
                 + " | ".join(f"{total[k]} ({total[k + '_runs']})" for k in MPC_COUNTERS[1:]) + " |")
    return "\n".join(lines)


def failures(results: list[dict[str, Any]]) -> list[str]:
    """One line per run that did not end ok: index, seed, plant, controller, what broke."""
    out = []
    for r in results:
        if r["outcome"] == "ok":
            continue
        what = (f"{r['invariant']} at t = {r['t_s']:.4f} s, value {r['value']:.6g} ({r['detail']})"
                if r["outcome"] == "invariant" else r["error"])
        out.append(f"- case {r['index']} (seed {r['seed']}, {r['plant']}, {r['controller']}, "
                   f"{r['event_kind']}): {r['outcome']}: {what}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.properties",
                                 description="Randomised property suite (issue 12).")
    ap.add_argument("--runs", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0, help="master seed")
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--duration", type=float, default=DURATION_S, help="seconds per run")
    ap.add_argument("--only", type=int, nargs="*", help="run only these case indices (print them)")
    ap.add_argument("--out", type=Path, help="folder for cases.jsonl, results.jsonl, summary.md")
    args = ap.parse_args(argv)
    if args.runs < 1:
        print(f"--runs = {args.runs}: must be >= 1", file=sys.stderr)
        return 2
    check_spaces()
    cases = generate(args.runs, args.seed, args.duration)
    if args.only:
        cases = [cases[i] for i in args.only]
        for c in cases:
            print(json.dumps(dataclasses.asdict(c)))
    t0 = time.perf_counter()
    sink = None
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "cases.jsonl", "w") as f:
            f.writelines(json.dumps(dataclasses.asdict(c)) + "\n" for c in cases)
        sink = open(args.out / "results.jsonl", "w")

    def record(res: dict[str, Any]) -> None:
        if sink is not None:
            sink.write(json.dumps(res) + "\n")
            sink.flush()

    results = run_cases(cases, args.workers, progress=True, on_result=record)
    table = summary_table(results)
    bad = failures(results)
    text = (f"{len(results)} runs of {args.duration:g} s, master seed {args.seed}, "
            f"{args.workers} workers, {time.perf_counter() - t0:.0f} s wall\n\n{table}\n"
            + ("\n" + "\n".join(bad) + "\n" if bad else ""))
    print(text)
    if sink is not None:
        sink.close()
        (args.out / "summary.md").write_text(text)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
