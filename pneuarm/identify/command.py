"""``pneuarm identify LOG --out DIR``: the command's work, short of argument parsing (pneuarm/cli.py)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from pneuarm.identify.estimate import Estimate, estimate
from pneuarm.identify.fit import GROUPS
from pneuarm.identify.logfile import Log, read_log
from pneuarm.identify.target import Target, robot_target, testbed_target


def parse_groups(text: str | None) -> tuple[str, ...] | None:
    """``--params valve,volumes`` -> the groups (None: all of the cylinder's)."""
    if text is None:
        return None
    groups = tuple(g.strip() for g in text.split(",") if g.strip())
    for g in groups:
        if g not in GROUPS:
            raise ValueError(f"--params {text!r}: {g!r} is not a parameter group (groups: {','.join(GROUPS)})")
    if not groups:
        raise ValueError(f"--params {text!r}: no group named")
    return groups


def target_for(log: Log, plant_table: dict[str, Any], scenario: str | None, axis: str | None) -> Target:
    """The cylinder a log is identified as: the testbed's (with the known ``plant.*`` values) or
    a robot's from a scenario and axis (default: those the log's metadata names)."""
    scenario = scenario if scenario is not None else log.metadata.get("scenario", "") or None
    axis = axis if axis is not None else log.metadata.get("axis") if scenario else axis
    if scenario is None:
        if log.metadata.get("plant", "testbed") != "testbed":
            raise ValueError(f"{log.source}: a log of the {log.metadata['plant']}'s axis {log.metadata.get('axis')!r}; "
                             "name the robot with --scenario and --axis")
        if axis not in (None, "x"):
            raise ValueError(f"--axis {axis!r}: only with --scenario (the testbed's one axis is 'x')")
        return testbed_target(plant_table)
    if plant_table:
        raise ValueError("--set: the known plant.* values of a robot come from its scenario "
                         f"({scenario!r}); --set is for the testbed")
    if not axis:
        raise ValueError(f"--scenario {scenario!r}: name the cylinder's axis with --axis")
    return robot_target(scenario, axis)[0]


def pressure_cutoff(log: Log, given: float | None) -> float:
    """The pressure sensors' bandwidth: given, else the log's metadata, else 0 (ideal)."""
    if given is not None:
        if not (math.isfinite(given) and given >= 0.0):
            raise ValueError(f"--pressure-cutoff-hz {given!r}: must be a number >= 0 (0: ideal sensors)")
        return given
    return float(log.metadata.get("sensors.pressure_cutoff_hz", 0.0))


def identify_log(path: str | Path, plant_table: dict[str, Any], *, groups: str | None = None,
                 holdout_from_s: float | None = None, pressure_cutoff_hz: float | None = None,
                 scenario: str | None = None, axis: str | None = None) -> tuple[Estimate, Log]:
    """Read, check and identify a log (every input checked before the fit starts)."""
    log = read_log(path)
    target = target_for(log, plant_table, scenario, axis)
    cutoff = pressure_cutoff(log, pressure_cutoff_hz)
    if holdout_from_s is not None and not (math.isfinite(holdout_from_s) and holdout_from_s > 0):
        raise ValueError(f"--holdout-from {holdout_from_s!r}: must be a time > 0 s")
    est = estimate(log, target, parse_groups(groups), holdout_from_s, cutoff)
    return est, log


def plant_table_of(sets: list[str]) -> dict[str, Any]:
    """``--set plant.KEY=VALUE`` items as a nested ``plant`` table (other scopes rejected)."""
    from pneuarm.scenarios.overrides import nested_set, parse_assignment

    table: dict[str, Any] = {}
    for item in sets:
        key, value = parse_assignment(item)
        scope, *path = key.split(".")
        if scope != "plant" or not path:
            raise ValueError(f"--set {item!r}: pneuarm identify takes the cylinder's known plant.* values "
                             "(pneuarm params --plant testbed)")
        nested_set(table, path, value, key)
    return table


def summary_rows(est: Estimate) -> list[tuple[str, str, str, str]]:
    """(parameter, value, standard deviation, the key it is written to or why not) per parameter."""
    from pneuarm.identify.fit import SPECS
    from pneuarm.identify.report import written

    keys = written(est)
    via = {"v_dead_a": "dead_volume_cap_m3", "v_dead_b": "dead_volume_rod_m3", "delay": "tube_length_m"}
    rows = []
    for name in [n for n in SPECS if n != "mass" or est.target.mass_key] + ["delay"]:
        unit = "substeps" if name == "delay" else SPECS[name].unit
        value = f"{est.values[name]:.5g} {unit}"
        if name in est.undetermined:
            rows.append((name, value, "-", f"undetermined: {est.undetermined[name]}"))
            continue
        key = f"{est.target.prefix['cylinder']}.{via[name]}" if name in via else est.target.key(name)
        rows.append((name, value, f"{est.sd[name]:.2g}" if name in est.sd else "-", key if key in keys else "-"))
    return rows
