"""Randomised runs over the whole documented option space (issue 26).

``pneuarm.study.properties`` samples controllers, references and disturbances near the
defaults; this sampler takes every key that ``pneuarm params`` lists for the testbed and the
arm (plant, gas mode, valve, cylinder, timing, preset, sensors) and every parameter of the
scenarios' controllers (``pneuarm controllers``: solvers and other choices included), on every
plant including the custom robots, with the scenarios' own events moved into the short run.

Each option has value slots: every choice of a choices field (so every bool), and three bins
over a numeric range (log-spaced where the range spans more than a factor 100; around the
default where the range is open above). Slots are dealt out round-robin over the cases
(``SETS_PER_CASE`` per case), so the first ``len(slots) / SETS_PER_CASE`` cases exercise every
slot; the value inside a bin is drawn from the case's own seed. On the arm, some cases give the
two joints' MPCs different horizons (per-joint parameters that differ).

Outcomes per run: ``ok``; ``rejected`` (the combination is refused by name at load: a clear
error, not a failure); ``invariant`` (a genuine break, the value clear of its bound);
``false-alarm`` (an invariant "broken" by a value within round-off, 1e-9 relative, of its bound:
the class of issue 26's isothermal alarm); ``diverged``; ``late-rejected`` (a ValueError once the
run starts, for a combination the scenario schema accepted: an input check in the wrong place,
e.g. a ``plant.timestep_s`` that does not divide the 1 kHz tick); ``crash`` (any other
exception); ``nan`` (a NaN among the metrics). ``known`` marks crashes of a known defect
(``KNOWN``). A combination refused at load is run again without the key the error names (so one
refused key does not hide the case's others); that key counts as ``rejected``.

    pneuarm bench properties [--runs N] [--workers W] [--out DIR]
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
import traceback
from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pneuarm.hinge_units import from_axis
from pneuarm.invariants import InvariantViolation, SimulationDiverged
from pneuarm.params import ParamSet, SensorParams

SCENARIOS = {
    "testbed": ("testbed-sine", "testbed-steps", "testbed-sine-noisy"),
    "arm": ("arm-track", "arm-push-link3", "arm-impacts", "arm-stiffness-steps", "arm-mpc-pid"),
    "custom": ("pendulum-hold", "pendulum-lift", "leg-hold"),
}
DURATION_S = 0.25
EVENT_START_S = 0.05  # the scenarios' events are moved to start here (and shortened to fit)
SETS_PER_CASE = 12
FALSE_ALARM_REL = 1e-9
KNOWN = {"per-joint-horizon": "per-joint MPC horizons that differ crash in the lead's compiled "
                              "bookkeeping ('cannot reshape array ... into shape (24,16,newaxis)')"}


@dataclass(frozen=True)
class Option:
    """One settable key: its default and the value slots the sampler must exercise."""

    key: str
    default: Any
    slots: tuple  # ("choice", value) or ("bin", lo, hi, log, integer)


def _bins(default: Any, lo: float | None, hi: float | None, lo_open: bool, integer: bool) -> tuple:
    """Three bins over a numeric range (see the module docstring); () if it has no spread."""
    if lo is None:
        lo = -abs(default) * 2 if default else -1.0
    if hi is None:
        hi = max(2.0 * abs(default), lo + 1.0) if default else lo + 1.0
    if lo_open and lo == 0.0:
        lo = min(1e-3 * hi, default) if default else 1e-3 * hi
    if not hi > lo:
        return ()
    log = lo > 0 and hi / lo > 100.0
    edges = (np.geomspace(lo, hi, 4) if log else np.linspace(lo, hi, 4)).tolist()
    return tuple(("bin", a, b, log, integer) for a, b in zip(edges[:-1], edges[1:]))


def _leaves(ps: ParamSet, prefix: str) -> Iterable[tuple[str, Any, dict]]:
    for f in dataclasses.fields(ps):
        value = getattr(ps, f.name)
        if isinstance(value, ParamSet):
            yield from _leaves(value, f"{prefix}.{f.name}")
        elif "unit" in f.metadata:
            yield f"{prefix}.{f.name}", value, dict(f.metadata)


def options_of(ps: ParamSet, prefix: str, accepted: Iterable[str] | None = None) -> list[Option]:
    """The options of a parameter set (keys ``prefix.<path>``; only ``accepted`` if given)."""
    out = []
    keep = None if accepted is None else set(accepted)
    for key, default, md in _leaves(ps, prefix):
        if keep is not None and key not in keep:
            continue
        if md["choices"]:
            slots = tuple(("choice", c) for c in md["choices"])
        elif isinstance(default, bool) or not isinstance(default, int | float):
            continue
        else:
            slots = _bins(default, md["lo"], md["hi"], md["lo_open"],
                          isinstance(default, int) and not isinstance(default, bool))
        if slots:
            out.append(Option(key, default, slots))
    return out


def plant_options(family: str, scenario: str) -> list[Option]:
    """The ``pneuarm params`` keys of a plant (sensors only on a custom robot)."""
    from pneuarm.scenarios import overrides as ov

    if family == "custom":
        return options_of(SensorParams(), "sensors")
    return options_of(ov.plant_params(family), "plant", ov.plant_keys(family)) + \
        options_of(SensorParams(), "sensors", ov.plant_keys(family))


def controller_options(spec) -> list[Option]:
    """Every parameter of each axis's controller in the scenario (``pneuarm controllers``)."""
    from pneuarm.control.base import registry

    out = []
    for axis, ax in spec.axes.items():
        prefix = "controller" if spec.plant == "testbed" else f"joints.{axis}.controller"
        params = from_axis(registry()[ax.controller](ax.controller_params).params, ax.axis.rotary)
        for o in options_of(params, prefix):
            if not o.key.endswith(".rate_hz"):  # drawn from the divisors of the fast tick below
                out.append(o)
    return out


@dataclass(frozen=True)
class Case:
    """One run: a scenario and its ``--set`` assignments (JSON-serialisable)."""

    index: int
    seed: int
    family: str
    scenario: str
    sets: tuple[str, ...]
    options: tuple[str, ...]  # the option slots this case exercises, "key=slot"
    known: str = ""


_SPECS: dict[str, Any] = {}


def _spec(name: str):
    from pneuarm.scenarios.schema import load_scenario

    if name not in _SPECS:
        _SPECS[name] = load_scenario(name)
    return _SPECS[name]


def slot_table() -> list[tuple[str, str, Option, int]]:
    """Every (family, scenario, option, slot index) the sampler deals out, in a fixed order:
    by family, then slot index, then key (so that consecutive slots have different keys); a
    plant's options belong to its family (any of its scenarios), a controller's to its scenario."""
    rows = []
    for family, names in SCENARIOS.items():
        per_family: dict[str, tuple[str, Option]] = {}
        for name in names:
            for o in plant_options(family, name):
                per_family.setdefault(o.key, ("", o))
            for o in controller_options(_spec(name)):
                per_family.setdefault(f"{name}|{o.key}", (name, o))
        for k, (name, o) in per_family.items():
            for s in range(len(o.slots)):
                rows.append((family, s, k, name, o))
    rows.sort(key=lambda r: (list(SCENARIOS).index(r[0]), r[1], r[2]))
    return [(family, name, o, s) for family, s, _, name, o in rows]


def chunks() -> list[tuple[str, str, list[tuple[Option, int]]]]:
    """The slots cut into cases: (family, scenario or "" for any of the family's, slots), at
    most ``SETS_PER_CASE`` each, never two scenarios' controller options in one."""
    out: list[tuple[str, str, list]] = []
    cur: list = []
    fam = scn = ""
    for family, name, o, s in slot_table():
        if cur and (family != fam or (name and scn and name != scn) or len(cur) == SETS_PER_CASE):
            out.append((fam, scn, cur))
            cur, scn = [], ""
        fam, scn = family, scn or name
        cur.append((o, s))
    out.append((fam, scn, cur))
    return out


def _value(rng: np.random.Generator, slot: tuple) -> Any:
    if slot[0] == "choice":
        return slot[1]
    _, lo, hi, log, integer = slot
    x = math.exp(rng.uniform(math.log(lo), math.log(hi))) if log else rng.uniform(lo, hi)
    return int(round(x)) if integer else float(x)


def _literal(value: Any) -> str:
    from pneuarm.scenarios.overrides import toml_literal

    return toml_literal(value)


def generate(count: int, master_seed: int = 0) -> list[Case]:
    """The first ``count`` cases: the slot chunks (``chunks``) in turn, so that the first
    ``len(chunks())`` cases exercise every slot; values inside bins from the case's seed."""
    parts = chunks()
    cases = []
    for i in range(count):
        rng = np.random.default_rng([master_seed, i])
        family, name, picked = parts[i % len(parts)]
        names = SCENARIOS[family]
        name = name or names[(i // len(parts) + i) % len(names)]
        sets = [f"{o.key}={_literal(_value(rng, o.slots[s]))}" for o, s in picked]
        known = ""
        spec = _spec(name)
        mpcs = [a for a, ax in spec.axes.items() if ax.controller.startswith("mpc")]
        if family == "arm" and len(mpcs) == 2 and rng.uniform() < 0.2:  # per-joint values that differ
            h = rng.choice(np.arange(8, 26), 2, replace=False)
            sets = [x for x in sets if not x.split("=")[0].endswith(".horizon")]
            sets += [f"joints.{a}.controller.horizon={int(v)}" for a, v in zip(mpcs, h)]
            known = "per-joint-horizon"
        sets.append(f"duration_s={DURATION_S}")
        cases.append(Case(i, int(rng.integers(2**31)), family, name, tuple(sets),
                          tuple(f"{o.key}#{s}" for o, s in picked), known))
    return cases


def _shift_events(events: tuple, duration_s: float) -> tuple:
    """The scenario's events moved into the short run: each starts at EVENT_START_S."""
    out = []
    for ev in events:
        if hasattr(ev, "t_s"):
            out.append(dataclasses.replace(ev, t_s=EVENT_START_S))
        elif hasattr(ev, "duration_s"):  # a push: within the run, its ramps fitting
            length = 0.5 * (duration_s - EVENT_START_S)
            out.append(dataclasses.replace(ev, start_s=EVENT_START_S, duration_s=length,
                                           ramp_s=min(ev.ramp_s, 0.25 * length)))
        else:  # a strike
            out.append(dataclasses.replace(ev, start_s=EVENT_START_S))
    return tuple(out)


def _bound_hit(exc: InvariantViolation) -> bool:
    """Whether the value lies within FALSE_ALARM_REL of a number in the bound of the message."""
    text = exc.detail.split("allowed", 1)[-1]
    numbers = [float(x) for x in re.findall(r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?", text)]
    v = float(exc.value)
    return any(abs(v - b) <= FALSE_ALARM_REL * max(abs(b), 1e-300) for b in numbers)


def run_case(case: Case) -> dict[str, Any]:
    """Run one case; the outcome and what it measured (NaN metrics named)."""
    from pneuarm.scenarios.run import build_run, scenario_metrics
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.loop import run_loop

    out: dict[str, Any] = {"index": case.index, "scenario": case.scenario, "family": case.family,
                           "options": list(case.options), "known": case.known, "outcome": "ok"}
    wall0 = time.perf_counter()
    sets, refused = list(case.sets), []
    while True:  # a combination refused by name: drop the key it names, run the others
        try:
            spec = load_scenario(case.scenario, sets)
            spec = dataclasses.replace(spec, events=_shift_events(spec.events, spec.duration_s))
            plant, axes, events, x0 = build_run(spec)
            break
        except ValueError as exc:
            # the key named in full, or a joint's controller key named without its joint
            named = [s for s in sets if not s.startswith("duration_s")
                     and (s.split("=")[0] in str(exc)
                          or re.sub(r"^joints\.[^.]+\.", "", s.split("=")[0]) in str(exc).split(" = ")[0])]
            if not named:
                out.update(outcome="rejected", error=str(exc), refused=refused)
                return out
            key = max(named, key=lambda s: len(s.split("=")[0])).split("=")[0]
            refused.append(key)
            sets = [s for s in sets if s.split("=")[0] != key]
    out["refused"] = refused
    try:
        trace = run_loop(plant, axes, spec.duration_s, events=events, seed=case.seed, x0=x0,
                         keep_diagnostics=False)
        metrics = scenario_metrics(spec, trace, plant, axes)
    except InvariantViolation as exc:
        out.update(outcome="false-alarm" if _bound_hit(exc) else "invariant", error=str(exc))
    except SimulationDiverged as exc:
        out.update(outcome="diverged", error=str(exc))
    except ValueError as exc:  # accepted at load, refused when the run starts: the schema's gap
        out.update(outcome="late-rejected", error=str(exc))
    except Exception as exc:  # noqa: BLE001  (a crash: counted by option, reported)
        out.update(outcome="crash", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=-3))
    else:
        nan = sorted(k for k, v in _flat(metrics).items() if isinstance(v, float) and math.isnan(v))
        if nan:
            out.update(outcome="nan", nan_metrics=nan)
    out["wall_s"] = time.perf_counter() - wall0
    return out


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    if isinstance(d, list | tuple):
        out = {}
        for k, v in enumerate(d):
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix.rstrip("."): d}


FAILURES = ("crash", "false-alarm", "nan")
OUTCOMES = ("ok", "rejected", "late-rejected", "invariant", "diverged", "false-alarm", "crash", "nan")


def option_group(key: str) -> str:
    """The row of a key in the table: a joint's controller keys of every joint together."""
    return re.sub(r"^joints\.[^.]+\.", "joints.*.", key)


def counts_by_option(results: list[dict[str, Any]]) -> dict[str, Counter]:
    """Per option (``option_group``): runs and outcomes (a known crash counted as ``known``; a
    key refused at load counted as ``rejected`` for that key, the run's outcome for the others)."""
    table: dict[str, Counter] = defaultdict(Counter)
    for r in results:
        outcome = "known" if r["outcome"] == "crash" and r["known"] else r["outcome"]
        refused = set(r.get("refused", ()))
        for slot in r["options"] or ["(none)"]:
            key = slot.split("#")[0]
            c = table[option_group(key)]
            c["runs"] += 1
            c["rejected" if key in refused else outcome] += 1
    return table


def summary_markdown(results: list[dict[str, Any]]) -> str:
    """Totals, then the counts by option (crashes, false alarms, NaN metrics and the rest)."""
    total = Counter("known" if r["outcome"] == "crash" and r["known"] else r["outcome"] for r in results)
    cols = ("runs", *OUTCOMES, "known")
    lines = [f"{len(results)} runs: " + ", ".join(f"{k} {total[k]}" for k in cols[1:]), "",
             "| option | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for key, c in sorted(counts_by_option(results).items()):
        lines.append(f"| `{key}` | " + " | ".join(str(c[k]) for k in cols) + " |")
    return "\n".join(lines)


def failures(results: list[dict[str, Any]]) -> list[str]:
    """One line per crash, false alarm or NaN metric (known crashes left out)."""
    return [f"- case {r['index']} ({r['scenario']}): {r['outcome']}: "
            f"{r.get('error') or r.get('nan_metrics')}"
            for r in results if r["outcome"] in FAILURES and not (r["outcome"] == "crash" and r["known"])]


def run_cases(cases: list[Case], workers: int = 1, progress: bool = False) -> list[dict[str, Any]]:
    """Run the cases (in ``workers`` spawned processes when > 1), results in case order."""
    import os
    import sys
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from pneuarm.study.executors.local import exit_with_parent

    if workers <= 1:
        it, pool = map(run_case, cases), None
    else:
        pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                   initializer=exit_with_parent, initargs=(os.getpid(),))
        it = pool.map(run_case, cases, chunksize=2)
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    try:
        for k, res in enumerate(it, 1):
            results.append(res)
            if progress and (k % 25 == 0 or k == len(cases)):
                print(f"  {k}/{len(cases)} runs, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return results


def bench_properties(out_dir, runs: int, workers: int, master_seed: int = 0) -> dict[str, Any]:
    """``pneuarm bench properties``: ``runs`` cases; writes results.jsonl and summary.md to
    ``out_dir``; returns the totals (crashes, false alarms, NaN metrics, by outcome)."""
    import json
    from pathlib import Path

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    results = run_cases(generate(runs, master_seed), workers, progress=True)
    with open(out_dir / "results.jsonl", "w") as f:
        f.writelines(json.dumps(r, default=str) + "\n" for r in results)
    bad = failures(results)
    text = (f"pneuarm bench properties: {runs} runs of {DURATION_S:g} s, master seed {master_seed}, "
            f"{workers} workers, {time.perf_counter() - t0:.0f} s wall\n\n{summary_markdown(results)}\n"
            + ("\n" + "\n".join(bad) + "\n" if bad else ""))
    (out_dir / "summary.md").write_text(text)
    totals = Counter("known" if r["outcome"] == "crash" and r["known"] else r["outcome"] for r in results)
    return {"runs": runs, "seed": master_seed, **{k: totals[k] for k in (*OUTCOMES, "known")}}
