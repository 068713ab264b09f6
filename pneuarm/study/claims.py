"""The claims table of docs/fidelity.md: every quantitative claim of §2.2.4 and Chapters 4-6
with the thesis's value, the ideal plant, the hardware preset, the thesis-faithful
configuration and the interventions tried, and a verdict that follows from the numbers.

    nice -n 10 python -m pneuarm.study.claims                    # measure, write both files
    python -m pneuarm.study.claims --from-results docs/claims.json   # the table from the numbers

writes the measurements to ``docs/claims.json`` (``--results``) and the table between the
``claims:begin`` / ``claims:end`` markers of ``docs/fidelity.md`` (``--docs``). A claim is
**reproduced** where its rule holds in the ideal plant (pneuarm's configuration) or, on the
arm, under the thesis-faithful configuration; **explained** where it holds only with an
intervention (the hardware preset, one of its effects, a configuration or push variant; the
first such column is named with its number); **open** otherwise, with every column tried; **not
measured** where ``--results`` holds no numbers for it yet (a run that stopped: ``--resume``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pneuarm.study.arm_figures import STARTS
from pneuarm.study.claims_rows import (  # noqa: F401 (the claims' names, as this module's)
    CLAIMS,
    HARDWARE,
    IDEAL,
    MAIN_COLUMNS,
    THESIS,
    Cells,
    Claim,
)

DOCS = Path(__file__).resolve().parents[2] / "docs"
BEGIN, END = "<!-- claims:begin -->", "<!-- claims:end -->"


def holds(claim: Claim, numbers: dict[str, float]) -> bool:
    """Whether the claim's rule holds in one column's numbers (a number a run could not give,
    stored as None, fails the rule)."""
    try:
        return bool(claim.holds(numbers))
    except (TypeError, KeyError, ZeroDivisionError):
        return False


NOT_MEASURED = "not measured"


def verdict(claim: Claim, numbers: dict[str, dict[str, float]]) -> tuple[str, str]:
    """(verdict, column): "reproduced" with the first of ideal / thesis where the rule holds;
    else "explained" with the first other column where it holds; else ("open", ""); a claim
    without numbers in any column: (``NOT_MEASURED``, "")."""
    if not any(numbers.get(c) for c in claim.columns()):
        return NOT_MEASURED, ""
    holding = [c for c in claim.columns() if numbers.get(c) and holds(claim, numbers[c])]
    for col in (IDEAL, THESIS):
        if col in holding:
            return "reproduced", col
    return ("explained", holding[0]) if holding else ("open", "")


def verdict_text(claim: Claim, numbers: dict[str, dict[str, float]]) -> str:
    """The verdict cell: the verdict, where it holds and with what number; for an open claim
    every column tried with its number."""
    kind, col = verdict(claim, numbers)
    if kind == "reproduced":
        where = "the ideal plant" if col == IDEAL else "the thesis-faithful configuration"
        return f"**reproduced** in {where}"
    if kind == "explained":
        return f"**explained** by {col}: {claim.show(numbers[col])}"
    if kind == NOT_MEASURED:
        return f"**{NOT_MEASURED}** (`python -m pneuarm.study.claims --resume --only {claim.key}`)"
    tried = "; ".join(f"{c}: {claim.show(numbers[c])}" for c in claim.columns() if numbers.get(c))
    return f"**open** (tried: {tried})"


def _cell(claim: Claim, numbers: dict[str, dict[str, float]], col: str) -> str:
    if col == THESIS and claim.plant != "arm":
        return "as ideal (App. B.2's controllers)" if claim.plant == "testbed" else "–"
    if not numbers.get(col):
        return "–"
    mark = " ✓" if holds(claim, numbers[col]) else ""
    return claim.show(numbers[col]) + mark


def markdown(claims: list[Claim], results: dict[str, dict[str, dict[str, float]]]) -> str:
    """The table: one row per claim (section, claim, thesis, rule, the three main columns, the
    interventions tried, the verdict); ✓ marks a column where the rule holds."""
    lines = ["| # | section | claim | thesis | reproduced when | ideal plant | hardware preset | "
             "thesis-faithful | interventions | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k, claim in enumerate(claims, 1):
        numbers = results.get(claim.key, {})
        extra = "; ".join(f"{c}: {_cell(claim, numbers, c)}" for c in claim.interventions) or "–"
        statement = claim.statement + (f" *({claim.note})*" if claim.note else "")
        lines.append(f"| {k} | {claim.section} | {statement} | {claim.thesis} | {claim.rule} | "
                     + " | ".join(_cell(claim, numbers, c) for c in MAIN_COLUMNS)
                     + f" | {extra} | {verdict_text(claim, numbers)} |")
    return "\n".join(lines)


def summary(claims: list[Claim], results: dict[str, dict[str, dict[str, float]]]) -> str:
    """One line: how many claims are reproduced, explained, open and not measured yet."""
    counts = {"reproduced": 0, "explained": 0, "open": 0, NOT_MEASURED: 0}
    for claim in claims:
        counts[verdict(claim, results.get(claim.key, {}))[0]] += 1
    missing = f", {counts[NOT_MEASURED]} not measured yet" if counts[NOT_MEASURED] else ""
    return (f"{len(claims)} claims: {counts['reproduced']} reproduced, {counts['explained']} "
            f"explained by a measured cause, {counts['open']} open{missing}.")


def write_docs(text: str, path: Path) -> None:
    """Put ``text`` between the claims markers of ``path`` (the rest of the file unchanged)."""
    doc = path.read_text()
    if BEGIN not in doc or END not in doc:
        raise ValueError(f"{path}: no {BEGIN} ... {END} markers to write the table between")
    head, rest = doc.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    path.write_text(f"{head}{BEGIN}\n{text}\n{END}{tail}")


@dataclass
class Measurements:
    """What the claims measured: per claim and column its numbers, and the runs behind them
    (``cells``: shared between claims, so one run serves several)."""

    numbers: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    cells: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"claims": self.numbers, "cells": self.cells}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Measurements:
        return cls(data.get("claims", {}), data.get("cells", {}))


def measure_all(claims: list[Claim], cells, only: list[str] | None = None,
                results: Measurements | None = None, path: Path | None = None,
                log=sys.stderr) -> Measurements:
    """Every claim's numbers in each of its columns (``only``: those claims; the others kept
    from ``results``), written to ``path`` after each claim."""
    results = results or Measurements()
    for claim in claims:
        if only and claim.key not in only:
            continue
        t0 = time.perf_counter()
        results.numbers[claim.key] = {col: _finite(claim.measure(cells, col)) for col in claim.columns()}
        results.cells = {**results.cells, **cells.store}
        print(f"{claim.key:>22} | {verdict(claim, results.numbers[claim.key])[0]:<10} | "
              f"{time.perf_counter() - t0:6.1f} s", file=log, flush=True)
        if path is not None:
            path.write_text(json.dumps(results.to_json(), indent=1) + "\n")
    return results


def _finite(numbers: dict[str, float]) -> dict[str, float]:
    """Numbers as JSON keeps them (an infinity or NaN as None)."""
    return {k: (float(v) if v is not None and math.isfinite(float(v)) else None) for k, v in numbers.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pneuarm.study.claims", description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, default=DOCS / "claims.json", help="the measurements (JSON)")
    ap.add_argument("--docs", type=Path, default=DOCS / "fidelity.md", help="the page the table goes into")
    ap.add_argument("--from-results", action="store_true", help="tabulate --results without running")
    ap.add_argument("--only", nargs="*", default=None, metavar="CLAIM", help="re-measure only these claims (the others kept)")
    ap.add_argument("--resume", action="store_true", help="reuse the runs --results holds (a run that stopped)")
    ap.add_argument("--starts", type=int, default=STARTS, help="perturbed starts of each arm figure")
    args = ap.parse_args(argv)
    keys = [c.key for c in CLAIMS]
    bad = [k for k in args.only or [] if k not in keys]
    if bad:
        print(f"error: --only {', '.join(bad)}: not claims (claims: {', '.join(keys)})", file=sys.stderr)
        return 2
    if args.starts < 1:
        print(f"error: --starts = {args.starts}: must be >= 1", file=sys.stderr)
        return 2
    old = Measurements.from_json(json.loads(args.results.read_text())) if args.results.exists() else Measurements()
    if args.from_results:
        results = old
    else:
        cells = Cells(dict(old.cells) if args.resume else {}, starts=args.starts)
        keep = old if (args.only or args.resume) else Measurements()
        results = measure_all(CLAIMS, cells, args.only, keep, args.results)
        if not args.only:  # every arm figure under every configuration (the figures' table)
            cells.all_figures()
            results.cells = {**results.cells, **cells.store}
            args.results.write_text(json.dumps(results.to_json(), indent=1) + "\n")
    text = markdown(CLAIMS, results.numbers) + "\n\n" + summary(CLAIMS, results.numbers)
    write_docs(text, args.docs)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
