"""The rows of a sweep's table: their fixed columns, and the row one run yields.

Every run becomes one row (controller, parameters, operating point, experiment, every metric,
status, error text, wall time, seed, package version). :func:`execute` runs one
:class:`~pneuarm.study.sweep_spec.RunSpec` in whatever process an executor gives it and never
raises: a run that raises or returns a non-finite metric is a row with status "failed" and
its reason.
"""

from __future__ import annotations

import json
import math
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pneuarm.experiments.base import package_version
from pneuarm.experiments.operating_points import OPERATING_POINTS
from pneuarm.study.sweep_spec import RunSpec, resolve_experiment

# fixed columns of every row; metric names may not collide with them
COLUMNS = ("run_id", "config_id", "sweep", "controller", "dominant", "dominant_value", "params",
           "experiment", "experiment_params", "operating_point", "operating_point_name",
           "repeat", "seed", "status", "error", "wall_time_s", "version")


def _check_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    bad = []
    for k, v in metrics.items():
        if k in COLUMNS:
            raise ValueError(f"metric {k!r} collides with a sweep column")
        if isinstance(v, bool):
            out[k] = v
        elif isinstance(v, int | float):
            out[k] = float(v)
            if not math.isfinite(v):
                bad.append(k)
        else:
            raise ValueError(f"metric {k!r} = {v!r}: must be a number or a bool")
    if bad:
        raise FloatingPointError(f"non-finite metrics (diverged?): {sorted(bad)}")
    return out


def _base_row(spec: RunSpec) -> dict[str, Any]:
    params = dict(spec.params)
    dom = params.get(spec.dominant)
    row: dict[str, Any] = dict(
        run_id=spec.run_id, config_id=spec.config_id, sweep=spec.sweep,
        controller=spec.controller, dominant=spec.dominant,
        dominant_value=float(dom) if isinstance(dom, int | float) and not isinstance(dom, bool) else None,
        params=json.dumps(params, sort_keys=True), experiment=spec.experiment,
        experiment_params=json.dumps(dict(spec.experiment_params), sort_keys=True),
        operating_point=spec.operating_point,
        operating_point_name=OPERATING_POINTS[spec.operating_point].name, repeat=spec.repeat,
        seed=spec.seed, status="ok", error=None, wall_time_s=None, version=package_version())
    for k, v in spec.params:
        row[f"param.{k}"] = float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v
    return row


def execute(spec: RunSpec) -> dict[str, Any]:
    """Run one spec; never raises: failures become a row with status "failed" and the reason."""
    row = _base_row(spec)
    t0 = time.perf_counter()
    try:
        fn = resolve_experiment(spec.experiment)
        out = fn(spec.controller, spec.overrides(), spec.operating_point, spec.seed)
        metrics = getattr(out, "metrics", out)
        if not isinstance(metrics, Mapping):
            raise TypeError(f"experiment returned {type(out).__name__}, not metrics")
        row.update(_check_metrics(metrics))
    except Exception as exc:  # noqa: BLE001  (any failure is data: record it, keep sweeping)
        row["status"] = "failed"
        where = traceback.extract_tb(exc.__traceback__)[-1]
        row["error"] = f"{type(exc).__name__}: {exc} ({Path(where.filename).name}:{where.lineno})"
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def failed_row(spec: RunSpec, error: str) -> dict[str, Any]:
    """The row of a run that could not run (its worker died, the cluster failed it)."""
    row = _base_row(spec)
    row.update(status="failed", error=error)
    return row
