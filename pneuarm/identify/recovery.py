"""Validation by recovery: logs of testbeds with hidden parameters, identified blind.

Each hidden set draws the testbed's valve flow area, dead volumes, tubing (transport delay),
spool cut-off, supply droop, seal friction and moving mass from the ranges below, on top of the
hardware preset (its sensors' noise, quantisation, offsets and bandwidth, the valve's hysteresis
and slew, heat transfer, the output delay). The identification program runs on that plant
(``pneuarm.identify.rig``); the identifier gets the log, the hardware preset as its base (the values it
does not fit) and the pressure sensors' bandwidth, and none of the hidden values.

    python -m pneuarm.identify.recovery --sets 20 --out runs/recovery
    python -m pneuarm.identify.recovery --sets 5 --closed-loop --out runs/recovery-cl

prints the table of docs/identification.md and writes ``recovery.json``. ``--closed-loop``
also runs the 1 Hz sine (PID, MPC v1) and the impedance experiment on each hidden plant and on
the plant built from its identified ``params.toml``, and compares them.

The ranges (``HIDDEN``): the params.py ranges are bounds of validity (most are only > 0), so the
draws span the documented values instead: the valve area from the datasheet-derived 1.8e-6 to the
thesis's 1.05e-5 m^2 (log-uniform), dead volumes 0.5-2x the assumed 4e-6 m^3, tubing 0.05-0.8 m
(1-12 substeps of delay), the spool cut-off 30-100 Hz (the thesis's 45 Hz fit; the datasheet's
free-spool 115-125 Hz above), droop 0-3e7 Pa s/kg (0 to twice the preset's), F_S 3-25 N (the
current fit 5.3 N, the older 20 N, widened), F_C = F_S times 0.5-1 (the fits' ratios 1 and 0.67),
C_v 2-10 kg/s (4.4 and 5.3 documented), v_S 0.03-0.2 m/s (0.1), moving mass 2-5 kg (3 kg).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.identify.estimate import Estimate, estimate
from pneuarm.identify.program import ProgramParams, Valve, build_program
from pneuarm.identify.rig import run_program
from pneuarm.identify.target import testbed_target
from pneuarm.params import SensorParams, TestbedParams, apply_preset

# name -> (low, high, log-uniform?); F_C is drawn as a fraction of F_S
HIDDEN = {
    "plant_area_max_m2": (1.8e-6, 1.05e-5, True),
    "dead_volume_cap_m3": (2e-6, 8e-6, True),
    "dead_volume_rod_m3": (2e-6, 8e-6, True),
    "tube_length_m": (0.05, 0.8, False),
    "spool_cutoff_hz": (30.0, 100.0, True),
    "supply_droop_pa_s_per_kg": (0.0, 3e7, False),
    "f_static_n": (3.0, 25.0, True),
    "f_coulomb_fraction": (0.5, 1.0, False),
    "c_viscous_kg_per_s": (2.0, 10.0, True),
    "v_stribeck_m_per_s": (0.03, 0.2, True),
    "moving_mass_kg": (2.0, 5.0, True),
}
# done-when tolerances (issue 30): relative, the delay in substeps
TOLERANCE = {"area": 0.05, "v_dead_a": 0.10, "v_dead_b": 0.10, "f_static": 0.15, "f_coulomb": 0.15,
             "c_viscous": 0.15, "spool_hz": 0.10, "delay": 1.0}
PRESSURE_CUTOFF_HZ = 160.0  # the hardware preset's pressure sensors (the identifier is told)


def draw(rng: np.random.Generator) -> dict[str, float]:
    """One hidden set (the ``HIDDEN`` names)."""
    out = {}
    for name, (lo, hi, log) in HIDDEN.items():
        out[name] = float(math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi))
    return out


def plant_table(h: dict[str, float]) -> dict[str, Any]:
    """The hidden set as a ``plant`` table over the hardware preset."""
    return {"preset": "hardware", "moving_mass_kg": h["moving_mass_kg"], "actuator": {
        "valve": {"plant_area_max_m2": h["plant_area_max_m2"], "spool_cutoff_hz": h["spool_cutoff_hz"]},
        "cylinder": {"dead_volume_cap_m3": h["dead_volume_cap_m3"], "dead_volume_rod_m3": h["dead_volume_rod_m3"],
                     "tube_length_m": h["tube_length_m"], "supply_droop_pa_s_per_kg": h["supply_droop_pa_s_per_kg"]},
        "friction": {"f_static_n": h["f_static_n"], "f_coulomb_n": h["f_static_n"] * h["f_coulomb_fraction"],
                     "c_viscous_kg_per_s": h["c_viscous_kg_per_s"], "v_stribeck_m_per_s": h["v_stribeck_m_per_s"]}}}


def truth_of(tp: TestbedParams) -> dict[str, float]:
    """The hidden plant in the identifier's terms (total dead volumes, the delay in substeps)."""
    from pneuarm.pneumatics.cylinder import actuator_const

    c = actuator_const(tp.actuator)
    return {"area": c.a_flow, "spool_hz": c.spool_hz, "p_supply": c.p_s, "droop": c.droop,
            "v_dead_a": c.v_dead_a, "v_dead_b": c.v_dead_b, "f_static": c.f_s, "f_coulomb": c.f_c,
            "c_viscous": c.c_v, "v_stribeck": c.v_s, "mass": tp.moving_mass_kg,
            "delay": float(int(c.tube_delay_s / tp.timestep_s + 0.5))}


@dataclass
class Case:
    """One hidden set, its log and what identification made of it."""

    index: int
    hidden: dict[str, float]
    truth: dict[str, float]
    estimate: Estimate
    log_s: float
    errors: dict[str, float]  # relative (the delay: substeps); NaN where undetermined


def run_case(index: int, seed: int = 0, program: ProgramParams | None = None) -> Case:
    """Draw hidden set ``index`` (from ``seed``), log the program on it, identify it blind."""
    from pneuarm.plants.testbed.plant import Testbed

    rng = np.random.default_rng([seed, index])
    hidden = draw(rng)
    table, sensors = apply_preset("testbed", plant_table(hidden), {})
    tp = TestbedParams().with_overrides(table, prefix="plant")
    plant = Testbed(tp, SensorParams().with_overrides(sensors, prefix="sensors"))
    v = tp.actuator.valve
    prog = build_program(program or ProgramParams(), tp.actuator.cylinder.stroke_m,
                         Valve(v.u_offset_v, v.u_min_v, v.u_max_v))
    t0 = time.perf_counter()
    log = run_program(plant, 0, prog, seed=int(rng.integers(2**31)))
    log_s = time.perf_counter() - t0
    est = estimate(log, testbed_target({"preset": "hardware"}), pressure_cutoff_hz=PRESSURE_CUTOFF_HZ)
    truth = truth_of(tp)
    errors = {}
    for name in TOLERANCE:
        if name in est.undetermined:
            errors[name] = math.nan
        elif name == "delay":
            errors[name] = est.values[name] - truth[name]
        else:
            errors[name] = est.values[name] / truth[name] - 1.0
    return Case(index, hidden, truth, est, log_s, errors)


# the closed-loop comparisons: (experiment, controller, settings, metric); the impedance test
# shortened as in tests/test_experiments.py (one 15 s chirp instead of two of 30 s)
CLOSED_LOOP = (("sine", "pid", {}, "rmse_mm"), ("sine", "mpc-v1", {}, "rmse_mm"),
               ("impedance", "pid", {"experiment.chirp_duration_s": 15.0, "experiment.n_trials": 1},
                "stiffness_n_per_m"),
               ("impedance", "mpc-v1", {"experiment.chirp_duration_s": 15.0, "experiment.n_trials": 1},
                "stiffness_n_per_m"))
CLOSED_LOOP_TOLERANCE = 0.10  # issue 30: the identified plant's results within 10 %


def closed_loop(case: Case, seed: int = 0) -> list[dict[str, Any]]:
    """Each ``CLOSED_LOOP`` run on the hidden plant and on the plant of the identified
    params.toml (the hardware preset under both, the same seed); their results and difference."""
    from pneuarm.experiments import run_experiment
    from pneuarm.identify.report import written
    from pneuarm.scenarios.overrides import flat_keys

    hidden = flat_keys(plant_table(case.hidden), "plant.")
    identified = {"plant.preset": "hardware", **written(case.estimate)}
    out = []
    for name, controller, settings, metric in CLOSED_LOOP:
        a = run_experiment(name, controller, {**settings, **hidden}, seed=seed).metrics[metric]
        b = run_experiment(name, controller, {**settings, **identified}, seed=seed).metrics[metric]
        out.append({"experiment": name, "controller": controller, "metric": metric, "hidden": a,
                    "identified": b, "relative_difference": b / a - 1.0})
    return out


def summary(cases: list[Case]) -> dict[str, Any]:
    """Per parameter: worst and median error, how many within the tolerance, how many undetermined."""
    out = {}
    for name, tol in TOLERANCE.items():
        errs = np.array([c.errors[name] for c in cases])
        det = errs[np.isfinite(errs)]
        out[name] = {"tolerance": tol, "within": int(np.sum(np.abs(det) <= tol + 1e-12)), "determined": len(det),
                     "undetermined": int(np.sum(~np.isfinite(errs))), "cases": len(cases),
                     "median_abs": float(np.median(np.abs(det))) if len(det) else math.nan,
                     "max_abs": float(np.max(np.abs(det))) if len(det) else math.nan}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.identify.recovery", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", type=int, default=20, help="hidden parameter sets")
    ap.add_argument("--first", type=int, default=0, help="the first set's index (to split a study across processes)")
    ap.add_argument("--seed", type=int, default=0, help="seeds the draws and the sensor noise")
    ap.add_argument("--out", default="runs/recovery", help="folder for recovery.json")
    ap.add_argument("--closed-loop", action="store_true",
                    help="also compare the closed-loop results of the hidden and the identified plants")
    args = ap.parse_args(argv)
    if args.sets < 1 or args.first < 0:
        ap.error(f"--sets {args.sets} --first {args.first}: need --sets >= 1 and --first >= 0")
    cases, loops = [], {}
    for i in range(args.first, args.first + args.sets):
        c = run_case(i, args.seed)
        cases.append(c)
        print(f"set {i}: " + ", ".join(f"{k} {100 * v:+.2f} %" if k != "delay" else f"delay {v:+.0f}"
                                       for k, v in c.errors.items())
              + f"  ({c.estimate.wall_s:.0f} s; undetermined: {', '.join(c.estimate.undetermined) or 'none'})",
              flush=True)
        if args.closed_loop:
            loops[i] = closed_loop(c, args.seed)
            print("    closed loop: " + ", ".join(f"{r['experiment']} {r['controller']} {r['metric']} "
                                                 f"{r['hidden']:.4g} -> {r['identified']:.4g} "
                                                 f"({100 * r['relative_difference']:+.1f} %)" for r in loops[i]),
                  flush=True)
    s = summary(cases)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"summary": s, "cases": [{"index": c.index, "hidden": c.hidden, "truth": c.truth,
                                    "identified": c.estimate.values, "relative_sd": c.estimate.rel_sd,
                                    "errors": c.errors,
                                    "undetermined": c.estimate.undetermined, "wall_s": c.estimate.wall_s,
                                    "closed_loop": loops.get(c.index, [])}
                                   for c in cases]}
    (out / "recovery.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    for name, r in s.items():
        print(f"{name:10s} within {r['within']}/{r['determined']} (tolerance {r['tolerance']:g}), median "
              f"{r['median_abs']:.4g}, worst {r['max_abs']:.4g}, undetermined {r['undetermined']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
