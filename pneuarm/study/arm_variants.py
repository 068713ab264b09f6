"""Can Figs. 55, 56, 57 and 62 hold together? Variants of the joint controllers' configuration,
each measured on tracking (Fig. 55: RMSE at the pistons, ``arm-track``), on three 9 N pushes
(Fig. 56 at link 3's centre of mass, straight down as the scenario; Fig. 56 at link 3's end B,
normal to the link; Fig. 57 at link 5's centre of mass, +x as the scenario) against one twin
without the push, and on Fig. 62's bound (θ13's RMSE at 40 N m/rad against unbounded, θ35 held:
``arm-theta13-bound``'s first 10 s) (docs/fidelity.md).

    nice -n 10 python -m pneuarm.study.arm_variants --out runs/arm_variants

One start per variant (the arm's round-off spread: docs/arm_control.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from pneuarm.study.arm_figures import NO_FEEDFORWARD, THESIS, push_deflections, tracking
from pneuarm.study.spread import run_from_start

DURATION_S = 12.0  # tracking over 1-12 s; each push 5-7.5 s and the second after it


def _both(key: str, value: str) -> tuple[str, str]:
    return (f"joints.theta13.controller.{key}={value}", f"joints.theta35.controller.{key}={value}")


EXACT_ARMS, SECANT = 'plant.design.moment_arms="exact"', 'plant.design.stiffness="secant"'
STRONG_INTEGRAL = (*_both("q_int", "1e4"), *_both("integral_clamp_m_s", "1.0"))
VARIANTS: dict[str, tuple[str, ...]] = {
    "pneuarm": (),
    "no feedforward": NO_FEEDFORWARD,
    "thesis": (THESIS,),
    "thesis, exact arms": (THESIS, EXACT_ARMS),
    "thesis, secant K": (THESIS, SECANT),
    "thesis, exact arms, secant K": (THESIS, EXACT_ARMS, SECANT),
    "thesis, integral 1e4": (THESIS, *STRONG_INTEGRAL),
    "thesis, exact arms, integral 1e4": (THESIS, EXACT_ARMS, *STRONG_INTEGRAL),
    "thesis, du_max 0.63 N m": (THESIS, "joints.theta13.controller.du_max_nm=0.63"),
}
"""The variants: pneuarm's configuration, without its feedforward, the thesis's, and the
thesis's with one reading changed: exact force maps instead of eqs. 101-102 (which are 1.2-1.7x
the exact arm on this assumed geometry), eq. 105's K as the secant -g(θ0)/θ0, a strong integral
(q_int 1e4, clamp 1 rad s: the thesis gives no arm weights), eq. 110's rate l_AR 10 N unrounded."""
PUSHES: dict[str, dict[str, Any]] = {
    "link 3, centre of mass, down": dict(link="link3", force_n=(0.0, 0.0, -9.0)),
    "link 3, end, normal": dict(link="link3", force_n=(0.0, 9.0, 0.0), at=1.0, frame="link"),
    "link 5, centre of mass, +x": dict(link="link5", force_n=(9.0, 0.0, 0.0)),
}
PUSH_START_S, PUSH_DURATION_S = 5.0, 2.5  # as arm-push-link3/5's first push


BOUND_S = 10.0  # arm-theta13-bound holds θ35 until 10 s: Fig. 62's first phase


def measure_variant(sets: tuple[str, ...]) -> dict[str, float]:
    """Tracking of ``arm-track`` under ``sets``, each push's deflections against it, and Fig.
    62's θ13 RMSE over 1-10 s (θ35 held) at the caption's 40 N m/rad and unbounded."""
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.events import Push
    from pneuarm.study.arm_figures import read_theta13_bound

    scn = load_scenario("arm-track", [*sets, f"duration_s={DURATION_S}"])
    twin, plant, _ = run_from_start(scn)
    out = dict(tracking(twin, plant))
    for name, push in PUSHES.items():
        event = Push(start_s=PUSH_START_S, duration_s=PUSH_DURATION_S, **push)
        trace, _, _ = run_from_start(dataclasses.replace(scn, events=(event,)))
        out.update({f"{name}.{k}": v for k, v in push_deflections(trace, twin).items()})
    for label, k_max in (("40", 40.0), ("unbounded", 1000.0)):
        bound = load_scenario("arm-theta13-bound", [*sets, f"duration_s={BOUND_S}",
                                                    f"joints.theta13.controller.k_max_nm_per_rad={k_max}"])
        out[f"fig62.{label}.theta13.rmse_deg"] = read_theta13_bound(bound, 0.0)["theta13.rmse_before_deg"]
    return out


def run(variants: list[str], out: Path | None = None, log=sys.stderr) -> dict[str, dict[str, float]]:
    """Every variant's numbers (written to ``out/arm_variants.json``)."""
    results = {}
    for name in variants:
        t0 = time.perf_counter()
        results[name] = measure_variant(VARIANTS[name])
        print(f"{name:>34} | {time.perf_counter() - t0:5.1f} s", file=log, flush=True)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "arm_variants.json").write_text(json.dumps(results, indent=1) + "\n")
    return results


def table(results: dict[str, dict[str, float]]) -> list[str]:
    """Markdown: per variant the RMSE at the pistons and each push's θ13 / θ35 peak (induced)."""
    lines = ["| variant | Fig. 55: RMSE at the pistons θ13 / θ35, mm | "
             + " | ".join(f"{p}: peak (induced) θ13 / θ35, deg" for p in PUSHES)
             + " | Fig. 62: θ13 RMSE 1-10 s at 40 N m/rad / unbounded, deg |",
             "|---|---|" + "---|" * (len(PUSHES) + 1)]
    for name, r in results.items():
        cells = [f"{r['theta13.rmse_piston_mm']:.2f} / {r['theta35.rmse_piston_mm']:.2f}"]
        for p in PUSHES:
            cells.append(" / ".join(f"{r[f'{p}.{j}.peak_deg']:.1f} ({r[f'{p}.{j}.induced_deg']:.1f})"
                                    for j in ("theta13", "theta35")))
        cells.append(f"{r['fig62.40.theta13.rmse_deg']:.2f} / {r['fig62.unbounded.theta13.rmse_deg']:.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.arm_variants", description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS), metavar="VARIANT")
    ap.add_argument("--out", type=Path, default=None, help="folder for arm_variants.json")
    ap.add_argument("--from-claims", type=Path, default=None, metavar="JSON",
                    help="tabulate the variants docs/claims.json measured instead of running")
    args = ap.parse_args(argv)
    if args.from_claims is not None:
        cells = json.loads(args.from_claims.read_text())["cells"]
        results = {v: cells[key] for v in args.variants if (key := json.dumps(["variant", v])) in cells}
    else:
        results = run(args.variants, args.out)
    print("\n".join(table(results)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
