"""How many digits of a scenario's metrics mean something: the scenario from starts moved by
k * delta (k = 0 .. starts - 1) on every axis, or (``--seed``) by offsets drawn uniformly in
[-delta, delta] from that seed (start 0 the scenario's own), and per numeric metric its mean,
standard deviation, minimum and maximum over the starts.

    python -m pneuarm.study.spread --scenario arm-track --starts 8 --delta 1e-12 [--seed 0] [--set key=value]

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
from collections.abc import Callable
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


def run_from_start(scn, offset: float = 0.0, events=None):
    """(trace, plant, axes) of ``scn`` from its start moved by ``offset`` (m or rad) on every
    axis, with its own events or ``events``."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.sim.loop import run_loop

    plant, axes, own, x0 = build_run(scn)
    q0 = np.array([float(ax.reference(0.0)) for ax in axes] if x0 is None else x0, float)
    trace = run_loop(plant, axes, scn.duration_s, events=own if events is None else list(events),
                     seed=scn.seed, x0=q0 + offset)
    return trace, plant, axes


def scenario_measure(scn, offset: float) -> dict[str, float]:
    """The scenario's numeric metrics (``flat_metrics``, timings out) from a moved start."""
    from pneuarm.scenarios.run import scenario_metrics

    trace, plant, axes = run_from_start(scn, offset)
    return flat_metrics({k: v for k, v in scenario_metrics(scn, trace, plant, axes).items()
                         if k != "timings"})


def start_offsets(starts: int, delta: float, seed: int | None = None) -> list[float]:
    """The start offsets (m or rad, the same on every axis): k * ``delta``, or with ``seed``
    0 then ``starts`` - 1 draws uniform in [-``delta``, ``delta``] from ``default_rng(seed)``."""
    if seed is None:
        return [k * delta for k in range(starts)]
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed = {seed!r}: must be an integer or None")
    draws = np.random.default_rng(seed).uniform(-delta, delta, starts - 1)
    return [0.0, *(float(d) for d in draws)]


def spread(scn, starts: int = 8, delta: float = 1e-12,
           measure: Callable[[Any, float], dict[str, float]] | None = None,
           seed: int | None = None) -> dict[str, dict[str, float]]:
    """Per number of ``measure(scn, offset)`` (default: the scenario's metrics): mean, std,
    min, max and the values over ``starts`` runs from the scenario's start moved by
    ``start_offsets(starts, delta, seed)`` (axis units: m or rad) on every axis."""
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 2:
        raise ValueError(f"starts = {starts!r}: must be an integer >= 2")
    if not (isinstance(delta, (int, float)) and math.isfinite(delta) and delta >= 0):
        raise ValueError(f"delta = {delta!r}: must be a finite number >= 0")
    measure = measure or scenario_measure
    rows = [measure(scn, offset) for offset in start_offsets(starts, delta, seed)]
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
    ap.add_argument("--seed", type=int, default=None, help="draw the offsets in [-delta, delta] from this seed")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", type=Path, default=None, help="folder for spread.json")
    args = ap.parse_args(argv)
    try:
        result = spread(load_scenario(args.scenario, args.set), args.starts, args.delta, seed=args.seed)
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
