"""Ablation of the realism layer (issue 13): each effect alone and the hardware preset against
the ideal plant, on the results where pneuarm and the thesis disagree.

    nice -n 10 python -m pneuarm.study.fidelity --out runs/fidelity

prints the markdown table of ``docs/fidelity.md`` and writes ``results.json`` (every metric of
every run) to ``--out``. The effects are subsets of ``pneuarm.params.HARDWARE_PRESET``: no
number here is new. Durations are shortened against the sweeps of docs/benchmarks.md and
docs/results_mpc.md (one 15 s chirp instead of two 30 s ones, 6 s sines, one push): the ideal
column is re-measured with the same settings, so every column compares like with like.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.labels import label
from pneuarm.params import HARDWARE_PRESET

# effect -> the preset keys it switches on (scope, key prefix); matched against HARDWARE_PRESET
# (The load cell is left out: no controller reads it and the experiments' impedance fits use the
# stinger's true force, so its noise changes nothing here by construction.)
EFFECTS: dict[str, tuple[tuple[str, str], ...]] = {
    "ideal": (),
    "position sensor": (("sensors", "position_"),),
    "pressure sensors": (("sensors", "pressure_"),),
    "output delay 1 period": (("plant", "timing."),),
    "datasheet valve area": (("plant", "actuator.valve.plant_area_max_m2"),),
    "valve hysteresis + slew": (("plant", "actuator.valve.hysteresis_v"),
                                ("plant", "actuator.valve.spool_rate_v_per_s")),
    "supply droop": (("plant", "actuator.cylinder.supply_droop"), ("plant", "arm.cylinder1.supply_droop"),
                     ("plant", "arm.cylinder2.supply_droop")),
    "tubing volume + delay": (("plant", "actuator.cylinder.tube_"), ("plant", "arm.cylinder1.tube_"),
                              ("plant", "arm.cylinder2.tube_")),
    "heat transfer": (("plant", "actuator.gas.heat_time_constant_s"),),
    "differentiated velocity": (("sensors", "velocity"),),
    "hardware preset": (("plant", ""), ("sensors", "")),
}


def _preset_subset(plant: str, effects: tuple[str, ...]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for e in effects:
        for scope, prefix in EFFECTS[e]:
            out.update({f"{scope}.{k}": v for k, v in HARDWARE_PRESET[plant][scope].items() if k.startswith(prefix)})
    return out


# Not in the preset: the output delay as the task execution time instead of a rate transition
# (§6.4.4: mean TeT 1.5 ms with one MPC on the testbed, 4.3 ms with two on the arm, in ticks).
# And the velocity differentiated from the noisy, quantised position (two preset effects
# together: the "added noise and time delays" of §5.4.2).
EXTRA = {"output delay = TeT": {"testbed": {"plant.timing.delay_ticks": 2},
                                "arm": {"plant.timing.delay_ticks": 4}},
         "position sensor + differentiated velocity": {
             p: _preset_subset(p, ("position sensor", "differentiated velocity")) for p in HARDWARE_PRESET}}

OP = 1  # centre-large, the operating point of the thesis's headline figures
CHIRP = {"experiment.chirp_duration_s": 15.0, "experiment.n_trials": 1}  # shortened (see above)
SINE_S = 6.0


def effect_values(plant: str, effect: str) -> dict[str, Any]:
    """The flat ``plant.<k>`` / ``sensors.<k>`` overrides of one effect on one plant."""
    if effect in EXTRA:
        return dict(EXTRA[effect][plant])
    out = {}
    for scope, prefix in EFFECTS[effect]:
        for key, value in HARDWARE_PRESET[plant][scope].items():
            if key.startswith(prefix):
                out[f"{scope}.{key}"] = value
    return out


def experiment_metrics(name: str, controller: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The metrics of one experiment at the operating point ``OP``, seed 0."""
    from pneuarm.experiments.registry import prepare_experiment

    return dict(prepare_experiment(name, controller, overrides, OP, seed=0)(None).metrics)


def _arm(scenario: str, values: dict[str, Any], duration_s: float, trace: bool = False):
    from pneuarm.scenarios.overrides import toml_literal
    from pneuarm.scenarios.run import simulate_scenario
    from pneuarm.scenarios.schema import load_scenario

    sets = [f"{k}={toml_literal(v)}" for k, v in values.items()] + [f"duration_s={duration_s}"]
    metrics, tr, _ = simulate_scenario(load_scenario(scenario, sets))
    return (metrics, tr) if trace else metrics


# -- the rows: name -> (thesis, function(effect) -> (cell text, raw metrics)) -------------------
def row_push(link: str):
    def run(effect: str):
        # the first push, 5-7.5 s; the peak error outside the push (1-5 s) tells a push's
        # deflection from a loss of tracking
        m, tr = _arm(f"arm-push-{link}", effect_values("arm", effect), 8.0, trace=True)
        a, b = (m["joints"][j]["max_deflection_deg"] for j in ("theta13", "theta35"))
        t = tr["t"]
        w = (t >= 1.0) & (t < 5.0)
        fa, fb = (float(np.max(np.abs(np.degrees(tr[j] - tr[j + "_ref"])[w]))) for j in ("theta13", "theta35"))
        return (f"{a:.1f} / {b:.1f} (free {fa:.1f} / {fb:.1f})",
                {"theta13_deg": a, "theta35_deg": b, "free_theta13_deg": fa, "free_theta35_deg": fb})
    return run


def row_level_off(effect: str):
    v = effect_values("testbed", effect)
    k = {}
    for k_max in (8000.0, 30000.0):
        m = experiment_metrics("impedance", "mpc-v1", {**v, **CHIRP, "controller.k_max_n_per_m": k_max,
                                                "controller.friction": "additive"})
        k[k_max] = m["stiffness_n_per_m"]
    return f"{k[8000.0]:.0f} / {k[30000.0]:.0f}", {"k_fit_8k": k[8000.0], "k_fit_30k": k[30000.0]}


def row_impedance_bandwidth(effect: str):
    m = experiment_metrics("bandwidth", "impedance", {**effect_values("testbed", effect), **CHIRP,
                                                "controller.stiffness_n_per_m": 2000.0})
    bw = m["bandwidth_hz"]
    return (f"{bw:.1f}" if m.get("bandwidth_crossed", True) else f"≥ {bw:.0f}"), m


def row_impedance_3000(effect: str):
    v = {**effect_values("testbed", effect), "controller.stiffness_n_per_m": 3000.0}
    s = experiment_metrics("sine", "impedance", {**v, "experiment.duration_s": SINE_S})
    z = experiment_metrics("impedance", "impedance", {**v, **CHIRP})
    return (f"{s['rmse_mm']:.2f} mm at {z['stiffness_n_per_m']:.0f} N/m",
            {"rmse_mm": s["rmse_mm"], "k_fit": z["stiffness_n_per_m"]})


def row_lqr(effect: str):
    v = {**effect_values("testbed", effect), **CHIRP, "controller.q_position": 1e8}
    z = experiment_metrics("impedance", "lqt", v)
    b = experiment_metrics("bandwidth", "lqt", v)
    bw = f"{b['bandwidth_hz']:.1f}" if b.get("bandwidth_crossed", True) else f"≥ {b['bandwidth_hz']:.0f}"
    return f"{z['stiffness_n_per_m']:.0f} N/m, {bw} Hz", {"k_fit": z["stiffness_n_per_m"], **b}


def row_sine5(effect: str):
    m = experiment_metrics("sine", "pid", {**effect_values("testbed", effect), "experiment.freq_hz": 5.0,
                                    "experiment.duration_s": 4.0})
    from pneuarm.experiments.operating_points import operating_point
    from pneuarm.params import TestbedParams
    from pneuarm.plants.testbed.plant import RANGE_MARGIN_M

    span = TestbedParams().actuator.cylinder.stroke_m - 2 * RANGE_MARGIN_M
    amp_mm = 1e3 * operating_point(OP).amplitude_frac * span
    return f"{m['rmse_mm']:.2f} mm ({100 * m['rmse_mm'] / amp_mm:.0f} %)", {**m, "amplitude_mm": amp_mm}


def row_v1_v2(effect: str):
    out = {}
    for ctrl in ("mpc-v1", "mpc-v2"):
        m = experiment_metrics("sine", ctrl, {**effect_values("testbed", effect), "experiment.duration_s": SINE_S,
                                       "controller.k_max_n_per_m": 5000.0, "controller.friction": "additive"})
        out[ctrl] = m["rmse_mm"]
    return f"{out['mpc-v1']:.2f} / {out['mpc-v2']:.2f}", out


def row_friction_velocity(effect: str):
    """§5.4.2: additive friction compensation (eq. 94) on the MPC's velocity (measured: its
    estimate, or the rig's differentiated position with that option) vs on the reference."""
    out = {}
    for fv in ("estimate", "reference", "none"):
        extra = {"controller.friction": "none"} if fv == "none" else \
            {"controller.friction": "additive", "controller.friction_velocity": fv}
        m = experiment_metrics("sine", "mpc-v1", {**effect_values("testbed", effect), "experiment.duration_s": SINE_S,
                                           "controller.k_max_n_per_m": 5000.0, **extra})
        out[fv] = m["rmse_mm"]
    return f"{out['estimate']:.2f} / {out['reference']:.2f} / {out['none']:.2f}", out


def row_fig32(effect: str):
    out = {}
    for q in (1e6, 1e7, 1e8, 1e9):
        m = experiment_metrics("sine", "lqt", {**effect_values("testbed", effect), "experiment.duration_s": SINE_S,
                                        "controller.q_position": q})
        out[f"{q:.0e}"] = m["rmse_mm"]
    return " / ".join(f"{v:.2f}" for v in out.values()), out


ROWS: dict[str, tuple[str, str, Callable[[str], tuple[str, dict[str, Any]]]]] = {
    # key: (claim with the metric shown, thesis value, runner)
    "push3": ("9 N on link 3 (§6.4.2): max deflection θ13 / θ35, deg", "20–30 / –", row_push("link3")),
    "push5": ("9 N on link 5 (§6.4.2): max deflection θ13 / θ35, deg", "most in θ13", row_push("link5")),
    "level_off": ("MPC v1 additive, fitted K at K_max 8 / 30 kN/m (Fig. 50), N/m", "levels at 3000–5000",
                  row_level_off),
    "imp_bw": ("impedance k = 2000: bandwidth, Hz (§5.5, §4.3.3)", "< 1", row_impedance_bandwidth),
    "imp3000": ("impedance k = 3000: 1 Hz RMSE at fitted K (§4.3.4)", "< 5 kN/m with < 4 mm 'difficult to impossible'",
                row_impedance_3000),
    "lqr": ("LQT Q = 1e8: fitted K, bandwidth (§4.3.3)", "≥ 3 kN/m, 3–5 Hz", row_lqr),
    "sine5": ("PID (default) 5 Hz sine RMSE, % of amplitude (§2.2.4)", "≤ 10 %", row_sine5),
    "v1v2": ("MPC v1 / v2 additive, K_max 5000: 1 Hz RMSE, mm (§5.5)", "v2 best", row_v1_v2),
    "fric_v": ("MPC v1 K_max 5000, 1 Hz RMSE: friction compensation on the measured velocity / on the reference / none, mm (§5.4.2)",
               "measured fails on hardware (works in simulation); reference used", row_friction_velocity),
    "fig32": ("LQT 1 Hz RMSE at Q = 1e6 / 1e7 / 1e8 / 1e9, mm (Fig. 32)", "plateau after a certain Q", row_fig32),
}


def run(effects: list[str], rows: list[str], out_dir: Path | None = None,
        log=sys.stderr) -> dict[str, dict[str, Any]]:
    """Every (row, effect) cell: {"cell": text, "metrics": ..., "wall_s": ...}."""
    from pneuarm.invariants import InvariantViolation, SimulationDiverged

    results: dict[str, dict[str, Any]] = {r: {} for r in rows}
    order = [e for e in ("ideal", "hardware preset") if e in effects] + \
        [e for e in effects if e not in ("ideal", "hardware preset")]
    for effect in order:
        for r in rows:
            plant = "arm" if r.startswith("push") else "testbed"
            if effect != "ideal" and not effect_values(plant, effect):
                results[r][effect] = {"cell": "–", "metrics": {}, "wall_s": 0.0}
                continue
            t0 = time.perf_counter()
            try:
                cell, metrics = ROWS[r][2](effect)
            except (SimulationDiverged, InvariantViolation) as exc:
                cell, metrics = "diverged", {"error": str(exc)}
            wall = time.perf_counter() - t0
            results[r][effect] = {"cell": cell, "metrics": _jsonable(metrics), "wall_s": wall}
            print(f"{effect:>24} | {r:<10} | {cell}  ({wall:.1f} s)", file=log, flush=True)
            if out_dir is not None:
                out_dir.mkdir(parents=True, exist_ok=True)
                (out_dir / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    return results


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, bool | int | str) or v is None:
            out[k] = v
        elif isinstance(v, float):
            out[k] = v if math.isfinite(v) else str(v)
        elif isinstance(v, dict):
            out[k] = _jsonable(v)
        else:
            try:
                out[k] = float(v)
            except (TypeError, ValueError):
                out[k] = str(v)
    return out


def markdown(results: dict[str, dict[str, Any]], effects: list[str]) -> str:
    """The ablation table: rows = claims, columns = thesis, then each effect."""
    lines = ["| claim | thesis | " + " | ".join(effects) + " |",
             "|---|---|" + "---|" * len(effects)]
    for r, cells in results.items():
        claim, thesis, _ = ROWS[r]
        lines.append(f"| {claim} | {thesis} | " + " | ".join(cells[e]["cell"] if e in cells else "" for e in effects) + " |")
    return "\n".join(lines)


BOUNDS_N_M_PER_RAD = (1000.0, 50.0, 10.0, 5.0, 2.0, 1.0)


def bounds_table() -> str:
    """Fig. 56 vs the θ13 bound: peak θ13 deflection under the link-3 push (free-run peak in
    brackets) for the ideal plant, the datasheet valve area and the hardware preset."""
    lines = ["| plant | " + " | ".join(f"{k:g}" for k in BOUNDS_N_M_PER_RAD) + " |",
             "|---|" + "---|" * len(BOUNDS_N_M_PER_RAD)]
    for effect in ("ideal", "datasheet valve area", "hardware preset"):
        cells = []
        for k in BOUNDS_N_M_PER_RAD:
            m, tr = _arm("arm-push-link3", {**effect_values("arm", effect),
                                            "joints.theta13.controller.k_max_nm_per_rad": k}, 8.0, trace=True)
            t = tr["t"]
            w = (t >= 1.0) & (t < 5.0)
            free = float(np.max(np.abs(np.degrees(tr["theta13"] - tr["theta13_ref"])[w])))
            cells.append(f"{m['joints']['theta13']['max_deflection_deg']:.1f} ({free:.1f})")
        lines.append(f"| {effect} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def fig59_table() -> str:
    """Fig. 59: θ13 over most of its range with three link-5 pushes (``arm-range-pushes``),
    on the ideal plant and with the datasheet valve area."""
    lines = ["| plant | RMSE θ13 / θ35 deg | max deflection θ13 / θ35 deg | θ13 range deg | min moment arm mm |",
             "|---|---|---|---|---|"]
    for effect in ("ideal", "datasheet valve area"):
        m, tr = _arm("arm-range-pushes", effect_values("arm", effect), 25.0, trace=True)
        j = m["joints"]
        th = np.degrees(tr["theta13"])
        lines.append(f"| {effect} | {j['theta13']['rmse_deg']:.2f} / {j['theta35']['rmse_deg']:.2f} | "
                     f"{j['theta13']['max_deflection_deg']:.1f} / {j['theta35']['max_deflection_deg']:.1f} | "
                     f"{th.min():.1f}-{th.max():.1f} | {m['min_moment_arm_mm']:.1f} |")
    return "\n".join(lines)


def tet_ms(name: str, sets: tuple[str, ...] = (), duration_s: float = 6.0) -> np.ndarray:
    """Controller time per 100 Hz tick (both joints' whole steps, ms) of scenario ``name``,
    every step in Python (``compiled=False``: each one timed)."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.loop import run_loop

    scn = load_scenario(name, [*sets, f"duration_s={duration_s}"])
    plant, axes, events, x0 = build_run(scn)
    spent: list[float] = []
    for ax in axes:
        def timed(*a, _step=ax.adapter.step, _spent=spent, **k):
            t0 = time.perf_counter()
            out = _step(*a, **k)
            _spent.append(time.perf_counter() - t0)
            return out
        ax.adapter.step = timed
    run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0, compiled=False)
    return 1e3 * np.asarray(spent).reshape(-1, len(axes)).sum(axis=1)  # both joints step together


def tet_means(configuration: str = "pneuarm") -> dict[str, float]:
    """§6.4.4: mean controller time per tick with one MPC (``arm-mpc-pid``) and two
    (``arm-track``) under an arm configuration (``pneuarm.study.arm_figures``), ms."""
    from pneuarm.study.arm_figures import CONFIGURATIONS

    sets = CONFIGURATIONS[configuration]
    return {"one": float(tet_ms("arm-mpc-pid", sets).mean()), "two": float(tet_ms("arm-track", sets).mean())}


def tet_table(duration_s: float = 6.0) -> str:
    """§6.4.4: controller time per 100 Hz tick (both joints' whole steps) with one MPC
    (``arm-mpc-pid``: MPC on θ13, PID on θ35) and with two (``arm-track``)."""
    lines = ["| scenario | MPCs | mean ms | p99 ms | max ms |", "|---|---|---|---|---|"]
    for name, n_mpc in (("arm-mpc-pid", 1), ("arm-track", 2)):
        tick_ms = tet_ms(name, duration_s=duration_s)
        lines.append(f"| {name} | {n_mpc} | {tick_ms.mean():.2f} | {np.percentile(tick_ms, 99):.2f} | {tick_ms.max():.2f} |")
    return "\n".join(lines)


# panels of the figure: (row, metric, title, axis label, thesis band (lo, hi) in the metric's unit)
FIGURE_PANELS = (
    ("imp_bw", "bandwidth_hz", "impedance controller, k = 2000 N/m", label("bandwidth_hz"), (0.0, 1.0)),
    ("imp3000", "rmse_mm", "impedance controller, k = 3000 N/m", label("rmse_mm"), (4.0, None)),
    ("lqr", "bandwidth_hz", "LQT, Q = 1e8 1/m²", label("bandwidth_hz"), (3.0, 5.0)),
    ("push3", "theta13_deg", "9 N push on link 3 (hatched: the free run's error)",
     "largest deflection of θ13 (deg)", (20.0, 30.0)),
)


def figure(results: dict[str, dict[str, Any]], path: Path) -> None:
    """Bars per effect for the rows the effects move, the thesis's value shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneuarm.figure import save_figure

    fig, axes = plt.subplots(2, 2, figsize=(12.5, 9.0), dpi=110)
    for ax, (row, key, title, xlabel, (lo, hi)) in zip(axes.flat, FIGURE_PANELS):
        cells = results.get(row, {})
        names = [e for e in cells if cells[e]["metrics"]]
        vals = [float(cells[e]["metrics"][key]) for e in names]
        y = np.arange(len(names))
        ax.barh(y, vals, color="tab:blue")
        if row == "push3":
            ax.barh(y, [float(cells[e]["metrics"]["free_theta13_deg"]) for e in names], fill=False,
                    hatch="//", edgecolor="tab:red")
        ax.axvspan(lo, hi if hi is not None else max(vals + [lo]) * 1.1, color="tab:green", alpha=0.2,
                   label="thesis")
        ax.set_yticks(y, names, fontsize=8)
        ax.invert_yaxis()
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("Simulation fidelity: one effect at a time against the ideal plant (docs/fidelity.md)")
    fig.tight_layout()
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.fidelity", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="write results.json here")
    ap.add_argument("--effects", nargs="*", default=[*EFFECTS, *EXTRA], choices=[*EFFECTS, *EXTRA], metavar="EFFECT")
    ap.add_argument("--rows", nargs="*", default=list(ROWS), choices=list(ROWS), metavar="ROW")
    ap.add_argument("--figure", type=Path, default=None, help="also draw the figure (PNG) here")
    ap.add_argument("--from-results", type=Path, nargs="*", default=None, metavar="JSON",
                    help="tabulate (and draw) earlier results.json files instead of running")
    ap.add_argument("--bounds", action="store_true", help="only the Fig. 56 table: link-3 push vs the θ13 bound")
    ap.add_argument("--fig59", action="store_true", help="only the Fig. 59 table: θ13 over its range, three pushes")
    ap.add_argument("--tet", action="store_true", help="only §6.4.4's controller time per tick, one vs two MPCs")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.bounds:
        print(bounds_table())
        return 0
    if args.fig59:
        print(fig59_table())
        return 0
    if args.tet:
        print(tet_table())
        return 0
    if args.from_results:
        results: dict[str, dict[str, Any]] = {}
        for f in args.from_results:  # later files override earlier cells
            for r, cells in json.loads(Path(f).read_text()).items():
                results.setdefault(r, {}).update(cells)
        results = {r: results[r] for r in ROWS if r in results}
    else:
        results = run(args.effects, args.rows, args.out)
    if args.figure is not None:
        figure(results, args.figure)
    print(markdown(results, args.effects))
    print(f"\n(total {time.perf_counter() - t0:.0f} s wall)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
