"""The 9 N push of §6.4.2 as the thesis could have applied it: point along the link x direction
x timing (start in the reference's cycle, held or ramped until the scale reads 9 N) on link 3
and link 5, under the pneuarm and the thesis-faithful configuration (docs/fidelity.md).

    nice -n 10 python -m pneuarm.study.push_sweep --out runs/push_sweep

Each push runs once (the scenario's own start; the arm's round-off spread is
docs/arm_control.md's), against one twin without the push per configuration: its peak
tracking error over the push and the second after it, the push-induced deflection (the
largest difference to the twin) and the twin's own peak error there, per joint.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from pneuarm.study.arm_figures import CONFIGURATIONS, push_deflections
from pneuarm.study.spread import run_from_start

FORCE_N = 9.0  # §6.4.2: the spring scale's 9 N
SCENARIO = "arm-track"  # the tracking of Figs. 55-57 (both joints' sines), pushes added here
DURATION_S = 10.5
# where along the link (fraction from its proximal joint; NaN: the push site, its centre of mass)
POINTS = (math.nan, 0.25, 1.0)
# direction: (frame, unit vector): world down (a hanging scale), world +x (away from the base),
# and normal to the link in the arm plane, both ways (the lever's largest torque)
DIRECTIONS = {
    "down": ("world", (0.0, 0.0, -1.0)),
    "+x": ("world", (1.0, 0.0, 0.0)),
    "link normal +": ("link", (0.0, 1.0, 0.0)),
    "link normal -": ("link", (0.0, -1.0, 0.0)),
}
# θ13's reference is a 0.25 Hz sine: starts at 4, 5, 6, 7 s are its phases 0, 90, 180, 270°
STARTS_S = (4.0, 5.0, 6.0, 7.0)
# (profile, duration, ramp): held 9 N for 2.1 s between 0.2 s ramps (the scenarios' push), or
# a steady pull that reads 9 N after 1.3 s and is then let go over 0.2 s
PROFILES = {"hold": ("hold", 2.5, 0.2), "ramp": ("ramp", 1.5, 0.2)}
LINKS = ("link3", "link5")
SWEPT = ("pneuarm", "thesis", "no feedforward")  # the hardware preset's arm does not track (docs)


def push_table(link: str, point: float, direction: str, start_s: float, profile: str) -> dict[str, Any]:
    """The ``[[pushes]]`` table of one sweep point."""
    frame, unit = DIRECTIONS[direction]
    kind, duration, ramp = PROFILES[profile]
    table = {"link": link, "start_s": start_s, "duration_s": duration, "ramp_s": ramp, "profile": kind,
             "frame": frame, "force_n": tuple(FORCE_N * u for u in unit)}
    if not math.isnan(point):
        table["at"] = point
    return table


def _scenario(configuration: str, push: dict[str, Any] | None):
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.events import Push

    scn = load_scenario(SCENARIO, [*CONFIGURATIONS[configuration], f"duration_s={DURATION_S}"])
    return scn if push is None else dataclasses.replace(scn, events=(Push(**push),))


def sweep(configurations=SWEPT, links=LINKS, out: Path | None = None,
          log=sys.stderr) -> list[dict[str, Any]]:
    """Every sweep point under each configuration: its push and its deflections per joint
    (``push_deflections``), one twin per configuration."""
    rows: list[dict[str, Any]] = []
    for cfg in configurations:
        twin, _, _ = run_from_start(_scenario(cfg, None))
        for link, point, direction, start, profile in itertools.product(
                links, POINTS, DIRECTIONS, STARTS_S, PROFILES):
            t0 = time.perf_counter()
            push = push_table(link, point, direction, start, profile)
            scn = _scenario(cfg, push)
            trace, _, _ = run_from_start(scn)
            rows.append({"configuration": cfg, "link": link, "at": None if math.isnan(point) else point,
                         "direction": direction, "start_s": start, "profile": profile,
                         **push_deflections(trace, twin)})
            print(f"{cfg:>8} {link} at={point:<4} {direction:<14} {start:3.0f} s {profile:<4} "
                  f"θ13 {rows[-1]['theta13.peak_deg']:5.1f} / {rows[-1]['theta13.induced_deg']:5.1f}  "
                  f"θ35 {rows[-1]['theta35.peak_deg']:5.1f} / {rows[-1]['theta35.induced_deg']:5.1f}"
                  f"  ({time.perf_counter() - t0:.1f} s)", file=log, flush=True)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            (out / "push_sweep.json").write_text(json.dumps(rows, indent=1) + "\n")
    return rows


def largest(rows: list[dict[str, Any]], configuration: str, link: str, key: str) -> dict[str, Any]:
    """The sweep point of ``configuration`` on ``link`` with the largest ``key``."""
    mine = [r for r in rows if r["configuration"] == configuration and r["link"] == link]
    return max(mine, key=lambda r: r[key])


def table(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown: per configuration, link and direction, the largest peak / induced deflection
    of each joint over the points and timings, and where it was."""
    lines = ["| configuration | link | direction | θ13 peak / induced deg | θ35 peak / induced deg | largest θ13 peak at (at, start s, profile) |",
             "|---|---|---|---|---|---|"]
    for cfg, link, direction in itertools.product(CONFIGURATIONS, LINKS, DIRECTIONS):
        mine = [r for r in rows if (r["configuration"], r["link"], r["direction"]) == (cfg, link, direction)]
        if not mine:
            continue
        top = max(mine, key=lambda r: r["theta13.peak_deg"])
        cells = [f"{max(r[f'{j}.peak_deg'] for r in mine):.1f} / {max(r[f'{j}.induced_deg'] for r in mine):.1f}"
                 for j in ("theta13", "theta35")]
        at = "site" if top["at"] is None else f"{top['at']:g}"
        lines.append(f"| {cfg} | {link} | {direction} | {cells[0]} | {cells[1]} | {at}, {top['start_s']:g}, {top['profile']} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.push_sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--configurations", nargs="*", default=list(SWEPT), choices=list(CONFIGURATIONS))
    ap.add_argument("--links", nargs="*", default=list(LINKS), choices=list(LINKS))
    ap.add_argument("--out", type=Path, default=None, help="folder for push_sweep.json")
    ap.add_argument("--from-results", type=Path, default=None, metavar="JSON", help="tabulate an earlier push_sweep.json")
    args = ap.parse_args(argv)
    if args.from_results is not None:
        rows = json.loads(args.from_results.read_text())
    else:
        rows = sweep(tuple(args.configurations), tuple(args.links), args.out)
    print("\n".join(table(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
