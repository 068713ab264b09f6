"""Validation by recovery: logs of testbeds with hidden parameters, identified blind.

Each hidden set draws the testbed's valve flow area, dead volumes, tubing (transport delay),
spool cut-off, supply droop, seal friction and moving mass from the ranges below, on top of the
hardware preset (its sensors' noise, quantisation, offsets and bandwidth, the valve's hysteresis
and slew, heat transfer, the output delay). The identification program runs on that plant
(``pneuarm.identify.rig``); the identifier gets the log, the hardware preset as its base (the values it
does not fit) and the pressure sensors' bandwidth, and none of the hidden values.

    python -m pneuarm.study.recovery --sets 21 --out runs/recovery
    python -m pneuarm.study.recovery --from runs/recovery/recovery.json --closed-loop --out runs/recovery-cl

prints the tables of docs/identification.md and writes ``recovery.json``. ``--closed-loop``
also runs the 1 Hz sine (PID, MPC v1) and the impedance experiment on each hidden plant and on
the plant built from its identified ``params.toml``, and compares them; ``--from`` takes the
cases of earlier recovery.json files (merged) instead of identifying them again.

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


def closed_loop(hidden: dict[str, Any], identified: dict[str, Any], seed: int = 0,
                runs: tuple = CLOSED_LOOP) -> list[dict[str, Any]]:
    """Each of ``runs`` (default ``CLOSED_LOOP``) on the hidden plant (``plant.*`` keys of the
    hidden set) and on the identified one (the keys its params.toml holds), the hardware preset
    under both, the same seed; their results and relative difference."""
    from pneuarm.experiments import run_experiment

    out = []
    for name, controller, settings, metric in runs:
        a = run_experiment(name, controller, {**settings, "plant.preset": "hardware", **hidden}, seed=seed).metrics[metric]
        b = run_experiment(name, controller, {**settings, "plant.preset": "hardware", **identified},
                           seed=seed).metrics[metric]
        out.append({"experiment": name, "controller": controller, "metric": metric, "hidden": a,
                    "identified": b, "relative_difference": b / a - 1.0})
    return out


def hidden_keys(hidden: dict[str, float]) -> dict[str, Any]:
    """A hidden set as flat ``plant.*`` keys."""
    from pneuarm.scenarios.overrides import flat_keys

    return flat_keys(plant_table(hidden), "plant.")


def identified_keys(case: dict[str, Any]) -> dict[str, Any]:
    """The keys a case of recovery.json wrote to params.toml (rebuilt from its values in a file
    written before recovery.json stored them)."""
    from types import SimpleNamespace

    from pneuarm.identify.report import written

    if "written" in case:
        return dict(case["written"])
    est = SimpleNamespace(target=testbed_target({"preset": "hardware"}), fitted=list(case["relative_sd"]),
                          values=case["identified"], undetermined=case["undetermined"])
    return written(est)


def closed_loop_summary(loops: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Per comparison of ``CLOSED_LOOP``: sets within the tolerance, median and worst difference."""
    out = []
    for k, (name, controller, _, metric) in enumerate(CLOSED_LOOP):
        d = np.array([abs(rows[k]["relative_difference"]) for rows in loops.values()])
        out.append({"experiment": name, "controller": controller, "metric": metric, "sets": len(d),
                    "within": int(np.sum(d <= CLOSED_LOOP_TOLERANCE)), "median_abs": float(np.median(d)),
                    "max_abs": float(np.max(d)),
                    "worst_set": int(list(loops)[int(np.argmax(d))])})
    return out


COVERAGE_SD = 2.0  # the uncertainty's check: an error within 2 standard deviations (95 % if normal)


def case_doc(c: Case) -> dict[str, Any]:
    """A case as recovery.json holds it."""
    from pneuarm.identify.report import written

    return {"index": c.index, "hidden": c.hidden, "truth": c.truth, "identified": c.estimate.values,
            "relative_sd": c.estimate.rel_sd, "errors": c.errors, "undetermined": c.estimate.undetermined,
            "written": written(c.estimate), "wall_s": c.estimate.wall_s}


def summary(cases: list[dict[str, Any]]) -> dict[str, Any]:
    """Per parameter over recovery.json's cases: worst and median error, how many within the
    tolerance, how many undetermined, and how many errors lie within ``COVERAGE_SD`` of the
    reported standard deviations (the delay has none: its profile decides)."""
    out = {}
    for name, tol in TOLERANCE.items():
        errs = np.array([c["errors"][name] for c in cases], float)
        det = np.isfinite(errs)
        sd = np.array([c["relative_sd"].get(name, math.nan) for c in cases], float)
        out[name] = {"tolerance": tol, "within": int(np.sum(np.abs(errs[det]) <= tol + 1e-12)),
                     "determined": int(det.sum()), "undetermined": int(np.sum(~det)), "cases": len(cases),
                     "median_abs": float(np.median(np.abs(errs[det]))) if det.any() else math.nan,
                     "max_abs": float(np.max(np.abs(errs[det]))) if det.any() else math.nan,
                     "worst_set": int(cases[int(np.nanargmax(np.abs(np.where(det, errs, np.nan))))]["index"])
                     if det.any() else -1,
                     "within_2sd": int(np.sum(np.abs(errs[det]) <= COVERAGE_SD * sd[det])) if name != "delay" else -1}
    return out


def _table(s: dict[str, Any]) -> str:
    """docs/identification.md's recovery table."""
    label = {"area": "flow area", "v_dead_a": "dead volume a", "v_dead_b": "dead volume b", "f_static": "F_S",
             "f_coulomb": "F_C", "c_viscous": "C_v", "spool_hz": "spool cut-off", "delay": "transport delay"}
    rows = ["| parameter | tolerance (issue 30) | within | undetermined | median error | worst error (set) "
            "| error within 2 sd |", "|---|---|---|---|---|---|---|"]
    for name, r in s.items():
        delay = name == "delay"
        tol = "1 substep" if delay else f"{100 * r['tolerance']:g} %"
        fmt = (lambda e: f"{e:.0f}") if delay else (lambda e: f"{100 * e:.2g} %")
        cover = "-" if delay else f"{r['within_2sd']}/{r['determined']}"
        rows.append(f"| {label[name]} | {tol} | {r['within']}/{r['determined']} | {r['undetermined']} | "
                    f"{fmt(r['median_abs'])} | {fmt(r['max_abs'])} ({r['worst_set']}) | {cover} |")
    return "\n".join(rows)


def _closed_loop_table(rows: list[dict[str, Any]]) -> str:
    out = ["| comparison | sets within 10 % | median difference | worst difference (set) |", "|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['experiment']} {r['metric']}, {r['controller']} | {r['within']}/{r['sets']} | "
                   f"{100 * r['median_abs']:.2g} % | {100 * r['max_abs']:.2g} % ({r['worst_set']}) |")
    return "\n".join(out)


def _print_loop(i: int, rows: list[dict[str, Any]]) -> None:
    print(f"set {i} closed loop: " + ", ".join(f"{r['experiment']} {r['controller']} {r['metric']} {r['hidden']:.4g} -> "
                                               f"{r['identified']:.4g} ({100 * r['relative_difference']:+.1f} %)"
                                               for r in rows), flush=True)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.recovery", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", type=int, default=20, help="hidden parameter sets")
    ap.add_argument("--first", type=int, default=0, help="the first set's index (to split a study across processes)")
    ap.add_argument("--seed", type=int, default=0, help="seeds the draws and the sensor noise")
    ap.add_argument("--out", default="runs/recovery", help="folder for recovery.json")
    ap.add_argument("--closed-loop", action="store_true",
                    help="also compare the closed-loop results of the hidden and the identified plants")
    ap.add_argument("--from", dest="from_files", nargs="+", metavar="RECOVERY_JSON",
                    help="take the cases from these recovery.json files instead of identifying again (merged, a "
                         "later file's set replacing an earlier's; "
                         "with --closed-loop: run the comparisons on each of them); prints the tables")
    ap.add_argument("--index", type=int, nargs="+", metavar="I",
                    help="with --from: only these sets of its files")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.sets < 1 or args.first < 0:
        ap.error(f"--sets {args.sets} --first {args.first}: need --sets >= 1 and --first >= 0")
    if args.from_files:
        docs = []
        for f in args.from_files:
            try:
                docs += json.loads(Path(f).read_text())["cases"]
            except (OSError, ValueError, KeyError) as exc:
                ap.error(f"--from {f}: not a recovery.json ({exc})")
        docs = sorted({c["index"]: c for c in docs}.values(), key=lambda c: c["index"])  # a later file's set wins
        if args.index:
            missing = sorted(set(args.index) - {c["index"] for c in docs})
            if missing:
                ap.error(f"--index {missing}: not a set of the --from files")
            docs = [c for c in docs if c["index"] in args.index]
    elif args.index:
        ap.error("--index: goes with --from")
    else:
        docs = []
        for i in range(args.first, args.first + args.sets):
            c = run_case(i, args.seed)
            docs.append(case_doc(c))
            print(f"set {i}: " + ", ".join(f"{k} {100 * v:+.2f} %" if k != "delay" else f"delay {v:+.0f}"
                                           for k, v in c.errors.items())
                  + f"  ({c.estimate.wall_s:.0f} s; undetermined: {', '.join(c.estimate.undetermined) or 'none'})",
                  flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.closed_loop:
        for c in docs:
            c["closed_loop"] = closed_loop(hidden_keys(c["hidden"]), identified_keys(c), args.seed)
            _print_loop(c["index"], c["closed_loop"])
            _write(out, docs)  # after every set: a long study's partial results are kept
    s, doc = _write(out, docs)
    print(_table(s))
    if "closed_loop_summary" in doc:
        print(_closed_loop_table(doc["closed_loop_summary"]))
    return 0


def _write(out: Path, docs: list[dict[str, Any]]) -> tuple[dict[str, Any], dict[str, Any]]:
    """recovery.json of ``docs`` in ``out``; returns (summary, the document)."""
    s = summary(docs)
    doc: dict[str, Any] = {"summary": s, "cases": docs}
    loops = {c["index"]: c["closed_loop"] for c in docs if c.get("closed_loop")}
    if loops:
        doc["closed_loop_summary"] = closed_loop_summary(loops)
    (out / "recovery.json").write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return s, doc


if __name__ == "__main__":
    raise SystemExit(main())
