"""The arm's figures of §6.4 (Figs. 55-62) read as their captions read them, under the pneuarm
and the thesis-faithful configuration, each over perturbed starts (docs/fidelity.md).

    nice -n 10 python -m pneuarm.study.arm_figures --starts 5 --out runs/arm_figures

Each (figure, configuration) runs from ``starts`` starts: the scenario's own and ``starts`` - 1
moved on both joints by offsets drawn uniformly in ±1e-12 rad from seed ``START_SEED``
(``pneuarm.study.spread.start_offsets``; the arm's loop amplifies round-off, docs/arm_control.md);
the tables give the mean and the range over them.

The configurations: ``pneuarm`` (the scenario files as they are: the full model's inertia,
exact moment arms, gravity fed forward), ``thesis`` (``plant.configuration = "thesis"``: App.
D.4.1's design model, eqs. 101-102, no feedforward; on arm-stiffness-steps also no disturbance
model, as the thesis's MPC had none), ``no feedforward`` (pneuarm's, the gravity feedforward
off: the one difference of the thesis's that matters most, docs/fidelity.md) and ``hardware
preset`` (pneuarm's on the realism layer). A push's deflection is read three
ways: its peak tracking error over the push and the second after it (what a tracking plot
annotated with "peak disturbances" shows), the push-induced deflection (the largest
difference to a twin run without the push, from the same start) and the twin's own error
over the same window (the tracking error the push's peak includes).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.plants.scenario import RECOVERY_S, SETTLE_S, tracking_windows
from pneuarm.study.spread import run_from_start, spread

JOINTS = ("theta13", "theta35")
STARTS, START_DELTA_RAD, START_SEED = 5, 1e-12, 0  # the perturbed starts of every figure
THESIS = 'plant.configuration="thesis"'
NO_FEEDFORWARD = ('joints.theta13.feedforward="none"', 'joints.theta35.feedforward="none"')
CONFIGURATIONS: dict[str, tuple[str, ...]] = {
    "pneuarm": (),  # the scenario files as they are
    "thesis": (THESIS,),  # plant.configuration = "thesis"
    "no feedforward": NO_FEEDFORWARD,  # pneuarm's design model and force maps, gravity not fed forward
    "hardware preset": ('plant.preset="hardware"',),  # pneuarm's controllers on the realism layer
}
# what the thesis configuration changes beyond the plant key, per scenario (a scenario's own
# deviation from the thesis: arm-stiffness-steps gives θ35's MPC the disturbance model)
THESIS_SCENARIO_SETS: dict[str, tuple[str, ...]] = {
    "arm-stiffness-steps": ('joints.theta35.controller.disturbance_model="none"',),
}


def _deg(x: np.ndarray) -> np.ndarray:
    return np.degrees(x)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2))) if x.size else float("nan")


def _range(x: np.ndarray) -> float:
    return float(np.ptp(x)) if x.size else float("nan")


def _error_deg(trace, joint: str) -> np.ndarray:
    return _deg(trace[joint] - trace[joint + "_ref"])


def tracking(trace, plant) -> dict[str, float]:
    """Fig. 55: RMSE per joint in degrees and at the piston (mm), and the largest error, over
    the undisturbed ticks after the first second (``tracking_windows``)."""
    from pneuarm.plants.arm.scenario import stroke_error_m

    free, _ = tracking_windows(trace)
    e_piston = stroke_error_m(trace, plant)
    out = {}
    for j, joint in enumerate(JOINTS):
        e = _error_deg(trace, joint)
        out[f"{joint}.rmse_deg"] = _rms(e[free])
        out[f"{joint}.rmse_piston_mm"] = 1e3 * _rms(e_piston[j][free])
        out[f"{joint}.max_error_deg"] = float(np.max(np.abs(e[free])))
        out[f"{joint}.max_torque_nm"] = float(np.max(np.abs(trace[joint + "_cmd"][free])))
    return out


def push_deflections(trace, twin, windows: list[tuple[float, float]] | None = None) -> dict[str, float]:
    """Per joint over the pushes' windows (each push and the ``RECOVERY_S`` after it; all of
    the run's disturbances by default): the peak tracking error, the push-induced deflection
    (largest |θ - θ_twin|) and the twin's own peak error over the same ticks."""
    t = trace["t"]
    out = {}
    for joint in JOINTS:
        e, e_twin = np.abs(_error_deg(trace, joint)), np.abs(_error_deg(twin, joint))
        d = np.abs(_deg(trace[joint] - twin[joint]))
        peak = induced = free = 0.0
        for t0, t1 in windows if windows is not None else trace.disturbance_windows:
            w = (t >= t0) & (t < t1 + RECOVERY_S)
            peak, induced = max(peak, float(e[w].max())), max(induced, float(d[w].max()))
            free = max(free, float(e_twin[w].max()))
        out[f"{joint}.peak_deg"], out[f"{joint}.induced_deg"] = peak, induced
        out[f"{joint}.twin_peak_deg"] = free
    return out


def _without_pushes(events) -> list:
    from pneuarm.sim.events import Push

    return [e for e in events if not isinstance(e, Push)]


def _pushed_and_twin(scn, offset: float):
    trace, plant, axes = run_from_start(scn, offset)
    twin, _, _ = run_from_start(scn, offset, events=_without_pushes(scn.events))
    return trace, twin, plant


def read_push(scn, offset: float) -> dict[str, float]:
    """Figs. 56, 57, 59, 60: tracking outside the pushes and the pushes' deflections."""
    trace, twin, plant = _pushed_and_twin(scn, offset)
    out = {**tracking(trace, plant), **push_deflections(trace, twin)}
    th13 = _deg(trace["theta13"][trace["t"] >= SETTLE_S])
    out["theta13.min_deg"], out["theta13.max_deg"] = float(th13.min()), float(th13.max())
    out["min_moment_arm_mm"] = 1e3 * float(np.min(np.abs(plant.moment_arms(
        np.array([np.radians(th13.min()), float(np.mean(trace["theta35"]))])))))
    return out


def read_track(scn, offset: float) -> dict[str, float]:
    """Fig. 55: simultaneous tracking."""
    trace, plant, _ = run_from_start(scn, offset)
    return tracking(trace, plant)


STRIKES_S = (4.0, 7.0, 10.0, 13.0)  # arm-impacts' strike starts


def read_impacts(scn, offset: float) -> dict[str, float]:
    """Fig. 58: the peak contact force of each strike, the largest deflections, θ13's
    overshoot on the return (the largest error of the opposite sign to its deflection in the
    1.5 s after each strike) and the tracking over the last second."""
    trace, plant, _ = run_from_start(scn, offset)
    t = trace["t"]
    out = {}
    for k, start in enumerate(STRIKES_S):
        w = (t >= start) & (t < start + 1.0)
        out[f"strike{k + 1}.contact_n"] = float(trace["contact_n"][w].max())
    for joint in JOINTS:
        e = _error_deg(trace, joint)
        out[f"{joint}.max_deflection_deg"] = float(np.max(np.abs(e[t >= STRIKES_S[0]])))
        out[f"{joint}.last_second_rmse_deg"] = _rms(e[t > t[-1] - 1.0])
    e13, over = _error_deg(trace, "theta13"), 0.0
    for start in STRIKES_S:
        w = (t >= start) & (t < start + 1.5)
        sign = np.sign(e13[w][np.argmax(np.abs(e13[w]))])
        over = max(over, float(np.max(-sign * e13[w])))
    out["theta13.overshoot_deg"] = over
    out["theta13.min_deg"] = float(_deg(trace["theta13"][t >= STRIKES_S[0]]).min())
    return out


BOUND_PERIODS_S = ((1.0, 10.0), (10.0, 20.0), (20.0, 30.0))  # arm-stiffness-steps: 15, 10, 5 N m/rad


def read_stiffness_steps(scn, offset: float) -> dict[str, float]:
    """Fig. 61 as its caption reads: tracking of both joints in each period of θ35's bound
    (15, 10, 5 N m/rad), outside the push; and the push's deflections in each period."""
    trace, twin, _ = _pushed_and_twin(scn, offset)
    t, out = trace["t"], {}
    _, disturbed = tracking_windows(trace)
    pushes = sorted(trace.disturbance_windows)
    for k, (lo, hi) in enumerate(BOUND_PERIODS_S):
        period = (t >= lo + (1.0 if k else 0.0)) & (t < hi)  # a second to settle after a change
        free = period & ~disturbed
        for joint in JOINTS:
            out[f"period{k + 1}.{joint}.rmse_deg"] = _rms(_error_deg(trace, joint)[free])
        inside = [w for w in pushes if lo <= w[0] < hi]
        for key, value in push_deflections(trace, twin, inside).items():
            out[f"period{k + 1}.{key}"] = value
    return out


def read_theta13_bound(scn, offset: float) -> dict[str, float]:
    """Fig. 62 as its caption reads: θ13's RMSE while θ35 is held (1-10 s) and after θ35
    starts to move (10.5-20 s)."""
    trace, _, _ = run_from_start(scn, offset)
    t, e13 = trace["t"], _error_deg(trace, "theta13")
    th35 = _deg(trace["theta35"])
    before, after = (t > 1.0) & (t < 10.0), t > 10.5  # a run of 10 s: "after" empty, NaN
    return {"theta13.rmse_before_deg": _rms(e13[before]), "theta13.rmse_after_deg": _rms(e13[after]),
            "theta35.range_before_deg": _range(th35[before]), "theta35.range_after_deg": _range(th35[after])}


# figure -> (scenario, extra sets, reading)
FIGURES: dict[str, tuple[str, tuple[str, ...], Callable[[Any, float], dict[str, float]]]] = {
    "fig55": ("arm-track", (), read_track),
    "fig56": ("arm-push-link3", (), read_push),
    "fig57": ("arm-push-link5", (), read_push),
    "fig58": ("arm-impacts", (), read_impacts),
    "fig58_pid": ("arm-impacts-pid", (), read_impacts),
    "fig59": ("arm-range-pushes", (), read_push),
    "fig60": ("arm-mpc-pid", (), read_push),
    "fig61": ("arm-stiffness-steps", (), read_stiffness_steps),
    "fig62": ("arm-theta13-bound", (), read_theta13_bound),
    "fig62_text50": ("arm-theta13-bound", ("joints.theta13.controller.k_max_nm_per_rad=50",), read_theta13_bound),
    "fig62_unbounded": ("arm-theta13-bound", ("joints.theta13.controller.k_max_nm_per_rad=1000",), read_theta13_bound),
    "fig62_held": ("arm-theta13-bound", ("joints.theta35.reference.amplitude_deg=0",), read_theta13_bound),
}


def figure_sets(figure: str, configuration: str) -> list[str]:
    """The ``--set`` overrides of one figure's run under one configuration."""
    if configuration not in CONFIGURATIONS:
        raise ValueError(f"configuration = {configuration!r}: must be one of {list(CONFIGURATIONS)}")
    scenario, sets, _ = FIGURES[figure]
    extra = THESIS_SCENARIO_SETS.get(scenario, ()) if configuration == "thesis" else ()
    return [*CONFIGURATIONS[configuration], *extra, *sets]


def measure_figure(figure: str, configuration: str, starts: int = STARTS, delta: float = START_DELTA_RAD,
                   sets: tuple[str, ...] = ()) -> dict[str, dict[str, float]]:
    """One figure's numbers under one configuration: mean, std, min, max over ``starts``
    starts drawn from ``START_SEED`` (``pneuarm.study.spread``; ``starts`` = 1: the
    scenario's own start only)."""
    from pneuarm.scenarios.schema import load_scenario

    scenario, _, reading = FIGURES[figure]
    scn = load_scenario(scenario, figure_sets(figure, configuration) + list(sets))
    if starts == 1:
        return {k: dict(mean=v, std=0.0, min=v, max=v, values=[v]) for k, v in reading(scn, 0.0).items()}
    return spread(scn, starts, delta, measure=reading, seed=START_SEED)


def run(figures: list[str], configurations: list[str], starts: int, out: Path | None = None,
        sets: tuple[str, ...] = (), log=sys.stderr) -> dict[str, dict[str, Any]]:
    """Every (figure, configuration): its numbers over the starts; written to
    ``out/arm_figures.json`` after each (a long run keeps what it measured)."""
    results: dict[str, dict[str, Any]] = {}
    path = None if out is None else out / "arm_figures.json"
    if path is not None and path.exists():
        results = json.loads(path.read_text())
    for fig in figures:
        for cfg in configurations:
            t0 = time.perf_counter()
            numbers = measure_figure(fig, cfg, starts, sets=sets)
            results.setdefault(fig, {})[cfg] = {"starts": starts, "numbers": numbers,
                                                "wall_s": time.perf_counter() - t0}
            print(f"{fig:>16} | {cfg:<8} | {time.perf_counter() - t0:6.1f} s", file=log, flush=True)
            if path is not None:
                out.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(results, indent=1) + "\n")
    return results


FIGURE_ROWS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    # (figure, what the row shows, its numbers: "mean ± std" of each, joined by " / ")
    ("fig55", "Fig. 55: RMSE θ13 / θ35, deg (at the pistons, mm)", ("theta13.rmse_deg", "theta35.rmse_deg", "theta13.rmse_piston_mm", "theta35.rmse_piston_mm")),
    ("fig56", "Fig. 56, 9 N on link 3: θ13 peak / induced / twin's error, deg", ("theta13.peak_deg", "theta13.induced_deg", "theta13.twin_peak_deg")),
    ("fig57", "Fig. 57, 9 N on link 5: θ13 peak / θ35 peak, deg (induced θ13 / θ35)", ("theta13.peak_deg", "theta35.peak_deg", "theta13.induced_deg", "theta35.induced_deg")),
    ("fig58", "Fig. 58, strikes: peak contact of the first strike, N; last-second RMSE θ13 / θ35, deg; θ13's overshoot, deg", ("strike1.contact_n", "theta13.last_second_rmse_deg", "theta35.last_second_rmse_deg", "theta13.overshoot_deg")),
    ("fig58_pid", "Fig. 58 with stiff PIDs (arm-impacts-pid): the same numbers", ("strike1.contact_n", "theta13.last_second_rmse_deg", "theta35.last_second_rmse_deg", "theta13.overshoot_deg")),
    ("fig59", "Fig. 59: θ13 min / max, deg; smallest moment arm, mm; largest θ13 peak, deg", ("theta13.min_deg", "theta13.max_deg", "min_moment_arm_mm", "theta13.peak_deg")),
    ("fig60", "Fig. 60, MPC θ13 + stiff PID θ35: induced θ13 / θ35, deg", ("theta13.induced_deg", "theta35.induced_deg")),
    ("fig61", "Fig. 61, θ35 bound 15 / 10 / 5 N m/rad: θ35 RMSE, deg", ("period1.theta35.rmse_deg", "period2.theta35.rmse_deg", "period3.theta35.rmse_deg")),
    ("fig61", "Fig. 61: θ13 RMSE in the same periods, deg", ("period1.theta13.rmse_deg", "period2.theta13.rmse_deg", "period3.theta13.rmse_deg")),
    ("fig61", "Fig. 61: θ35 push peak per period, deg", ("period1.theta35.peak_deg", "period2.theta35.peak_deg", "period3.theta35.peak_deg")),
    ("fig62", "Fig. 62, θ13 at 40 N m/rad: RMSE before / after θ35 moves, deg", ("theta13.rmse_before_deg", "theta13.rmse_after_deg")),
    ("fig62_text50", "Fig. 62 at the text's 50 N m/rad: before / after, deg", ("theta13.rmse_before_deg", "theta13.rmse_after_deg")),
    ("fig62_unbounded", "Fig. 62 unbounded (1000 N m/rad): before / after, deg", ("theta13.rmse_before_deg", "theta13.rmse_after_deg")),
    ("fig62_held", "Fig. 62 at 40 N m/rad, θ35 held throughout: before / after, deg", ("theta13.rmse_before_deg", "theta13.rmse_after_deg")),
)


def mean_and_range(s: dict[str, float]) -> str:
    """"mean (min-max)" of one number's spread, two decimals below 10, one above; the mean
    alone where the range rounds to one value."""
    fmt = ".2f" if abs(s["mean"]) < 10 else ".1f"
    lo, hi = format(s["min"], fmt), format(s["max"], fmt)
    return format(s["mean"], fmt) if lo == hi else f"{s['mean']:{fmt}} ({lo}-{hi})"


def stored_spread(cells: dict[str, Any], figure: str, configuration: str) -> tuple[int, dict[str, Any] | None]:
    """(starts, spread) of the stored cell ``["arm", figure, configuration, starts]`` with the
    most starts (0, None: none stored)."""
    stored = [(n, cells[key]) for n in range(64, 0, -1)
              if (key := json.dumps(["arm", figure, configuration, n])) in cells]
    return stored[0] if stored else (0, None)


def table_from_cells(cells: dict[str, Any]) -> list[str]:
    """Markdown of the figures (``FIGURE_ROWS``) per configuration from stored spreads
    (``docs/claims.json``'s cells: ``["arm", figure, configuration, starts]``, the most starts
    stored): per number its mean and, where the starts differ, its range (min-max)."""
    cfgs = list(CONFIGURATIONS)
    head = [f"{cfg} ({stored_spread(cells, 'fig55', cfg)[0]} starts)" for cfg in cfgs]
    lines = ["| figure: numbers | " + " | ".join(head) + " |", "|---|" + "---|" * len(cfgs)]
    for fig, label, keys in FIGURE_ROWS:
        cells_row = []
        for cfg in cfgs:
            spread_ = stored_spread(cells, fig, cfg)[1]
            cells_row.append("–" if spread_ is None else " / ".join(mean_and_range(spread_[k]) for k in keys))
        lines.append(f"| {label} | " + " | ".join(cells_row) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.arm_figures", description=__doc__.split("\n\n")[0])
    ap.add_argument("--figures", nargs="*", default=list(FIGURES), choices=list(FIGURES), metavar="FIG")
    ap.add_argument("--configurations", nargs="*", default=list(CONFIGURATIONS), choices=list(CONFIGURATIONS))
    ap.add_argument("--starts", type=int, default=STARTS, help="perturbed starts per run (1: the scenario's own)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="applied to every run")
    ap.add_argument("--out", type=Path, default=None, help="folder for arm_figures.json (resumes it)")
    ap.add_argument("--from-claims", type=Path, default=None, metavar="JSON",
                    help="tabulate the figures docs/claims.json measured instead of running")
    args = ap.parse_args(argv)
    if args.from_claims is not None:
        print("\n".join(table_from_cells(json.loads(args.from_claims.read_text())["cells"])))
        return 0
    if args.starts < 1:
        print(f"error: starts = {args.starts}: must be >= 1", file=sys.stderr)
        return 2
    try:
        results = run(args.figures, args.configurations, args.starts, args.out, tuple(args.set))
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for fig, cells in results.items():
        for cfg, cell in cells.items():
            nums = ", ".join(f"{k} {v['mean']:.3g}±{v['std']:.2g}" for k, v in cell["numbers"].items())
            print(f"{fig} [{cfg}]: {nums}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
