"""How many digits of a scenario's metrics mean something: the scenario from starts moved by
k * delta (k = 0 .. starts - 1) on every axis, and per numeric metric its mean, standard
deviation, minimum and maximum over the starts.

    python -m pneuarm.study.spread --scenario arm-track --starts 8 --delta 1e-12 [--set key=value]

A closed loop that amplifies round-off (the arm's: two MPCs, stiff seal friction, DAQP's active
sets) gives a different trajectory from a start 1e-12 rad away, with the same statistics; its
single-run figures are one draw (docs/arm_control.md). The same config and seed give the same
numbers bit for bit (k = 0 is the scenario's own run).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np


def flat_metrics(metrics: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """The numeric leaves of a nested metrics dict, keyed by their dotted path (booleans and
    timings out: a wall time is no metric of the run)."""
    out: dict[str, float] = {}
    for key, value in metrics.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flat_metrics(value, path + "."))
        elif (isinstance(value, (int, float)) and not isinstance(value, bool)
              and "_us" not in key and "wall" not in key and "real_time" not in key):
            out[path] = float(value)
    return out


def spread(scn, starts: int = 8, delta: float = 1e-12) -> dict[str, dict[str, float]]:
    """Per metric of ``scn``: mean, std, min, max and the values over ``starts`` runs from the
    scenario's start moved by k * ``delta`` (axis units: m or rad) on every axis."""
    from pneuarm.scenarios.run import build_run, scenario_metrics
    from pneuarm.sim.loop import run_loop

    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 2:
        raise ValueError(f"starts = {starts!r}: must be an integer >= 2")
    if not (isinstance(delta, (int, float)) and math.isfinite(delta) and delta >= 0):
        raise ValueError(f"delta = {delta!r}: must be a finite number >= 0")
    rows = []
    for k in range(starts):
        plant, axes, events, x0 = build_run(scn)
        q0 = np.array([float(ax.reference(0.0)) for ax in axes] if x0 is None else x0, float)
        trace = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed,
                         x0=q0 + k * delta)
        rows.append(flat_metrics({k: v for k, v in scenario_metrics(scn, trace, plant, axes).items()
                                  if k != "timings"}))
    keys = [key for key in rows[0] if all(key in r for r in rows)]
    out = {}
    for key in keys:
        v = np.array([r[key] for r in rows])
        out[key] = dict(mean=float(v.mean()), std=float(v.std()), min=float(v.min()),
                        max=float(v.max()), values=v.tolist())
    return out


def table(result: dict[str, dict[str, float]]) -> list[str]:
    """Markdown rows: metric, mean ± std, relative std, range."""
    lines = ["| metric | mean ± std | std / mean | min - max |", "|---|---|---|---|"]
    for key, s in result.items():
        rel = s["std"] / abs(s["mean"]) if s["mean"] else 0.0
        lines.append(f"| {key} | {s['mean']:.4g} ± {s['std']:.2g} | {rel:.1%} | "
                     f"{s['min']:.4g} - {s['max']:.4g} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    from pneuarm.scenarios.schema import load_scenario

    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.spread", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="arm-track")
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--delta", type=float, default=1e-12, help="start offset per run (m or rad)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", type=Path, default=None, help="folder for spread.json")
    args = ap.parse_args(argv)
    try:
        result = spread(load_scenario(args.scenario, args.set), args.starts, args.delta)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print("\n".join(table(result)))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "spread.json").write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
