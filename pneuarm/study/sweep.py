"""Parameter-variation sweeps (§4.3.1-4.3.2, App. A.4): every combination, in parallel, to Parquet.

A sweep file (TOML) names the controllers with the parameter grids to vary, the experiments and
the operating points::

    name = "pid-kp"
    seed = 0
    experiments = ["sine", "impedance"]      # registry names, or "package.module:function"
    operating_points = [0, 1]                # indices / names, or "all"

    [experiment.sine]                        # settings of one experiment (optional)
    duration_s = 10.0

    [[controllers]]
    name = "pid"
    [controllers.grid]                       # the cartesian product of these lists
    kp_n_per_m = [2000.0, 4000.0, 8000.0]
    [controllers.fixed]                      # the same for every run of this controller
    kd_ns_per_m = 80.0

Every run becomes one row of ``results.parquet`` (controller, parameters, operating point,
experiment, every metric, status, error text, wall time, seed, package version). Rows are
written incrementally and atomically as part files (``parts/*.parquet``, each written to a
temporary name and renamed), so an interrupted sweep resumes without re-running recorded runs.
A run that raises or returns a non-finite metric is recorded as failed with its reason.

Runs execute in worker processes on this machine (``workers``), or on a Dask distributed
cluster when ``scheduler`` is the address of its scheduler (see docs/experiments.md).
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
import math
import os
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pneuarm.experiments.base import package_version
from pneuarm.experiments.operating_points import OPERATING_POINTS, operating_point
from pneuarm.params import read_toml

RESULTS_FILE = "results.parquet"
PARTS_DIR = "parts"
# fixed columns of every row; metric names may not collide with them
COLUMNS = ("run_id", "config_id", "sweep", "controller", "dominant", "dominant_value", "params",
           "experiment", "experiment_params", "operating_point", "operating_point_name",
           "repeat", "seed", "status", "error", "wall_time_s", "version")
_TOP_KEYS = {"name", "seed", "repeats", "experiments", "operating_points", "experiment",
             "controllers"}
_CONTROLLER_KEYS = {"name", "grid", "fixed", "dominant"}


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: a controller configuration, an experiment, an operating point."""

    run_id: str
    config_id: str  # same for the runs of one configuration across experiments (joins metrics)
    sweep: str
    controller: str
    params: tuple[tuple[str, Any], ...]  # controller overrides, sorted
    dominant: str
    experiment: str
    experiment_params: tuple[tuple[str, Any], ...]
    operating_point: int
    repeat: int
    seed: int

    def overrides(self) -> dict[str, Any]:
        """Flat overrides for ``run_experiment``."""
        out = {f"controller.{k}": v for k, v in self.params}
        out.update({f"experiment.{k}": v for k, v in self.experiment_params})
        return out


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: its name and the list of runs."""

    name: str
    seed: int
    runs: tuple[RunSpec, ...]


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _as_list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} = {value!r}: must be a non-empty list")
    return value


def _registered_dominant(controller: str, grid: Mapping[str, Any]) -> str:
    """The controller class's dominant tuning parameter if the grid varies it, else the first."""
    from pneuarm.control.base import registry

    cls = registry().get(controller)
    if cls is not None and cls.dominant in grid:
        return cls.dominant
    return next(iter(grid), "")


def parse_sweep(doc: Mapping[str, Any], default_name: str = "sweep") -> Sweep:
    """Expand a sweep description (the TOML document as a mapping) into runs."""
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise ValueError(f"unknown sweep keys {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    name = str(doc.get("name", default_name))
    seed = doc.get("seed", 0)
    repeats = doc.get("repeats", 1)
    for key, value in (("seed", seed), ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (key == "repeats"):
            raise ValueError(f"sweep {key} = {value!r}: must be an integer >= {int(key == 'repeats')}")
    experiments_ = [str(e) for e in _as_list(doc.get("experiments"), "experiments")]
    exp_settings = doc.get("experiment", {})
    if not isinstance(exp_settings, dict) or not all(isinstance(v, dict) for v in exp_settings.values()):
        raise ValueError("[experiment.<name>] must be tables of experiment settings")
    for key in exp_settings:
        if key not in experiments_:
            raise ValueError(f"[experiment.{key}] is not among experiments = {experiments_}")
    ops = doc.get("operating_points", "all")
    if ops == "all":
        ops = [op.index for op in OPERATING_POINTS]
    ops = [operating_point(k).index for k in _as_list(ops, "operating_points")]
    controllers = _as_list(doc.get("controllers"), "controllers")
    runs: list[RunSpec] = []
    for c in controllers:
        if not isinstance(c, dict) or "name" not in c:
            raise ValueError(f"each [[controllers]] entry needs a name, got {c!r}")
        unknown = set(c) - _CONTROLLER_KEYS
        if unknown:
            raise ValueError(f"controller {c['name']!r}: unknown keys {sorted(unknown)}; "
                             f"known: {sorted(_CONTROLLER_KEYS)}")
        grid = c.get("grid", {})
        fixed = c.get("fixed", {})
        for key, values in grid.items():
            _as_list(values, f"controllers.{c['name']}.grid.{key}")
        overlap = set(grid) & set(fixed)
        if overlap:
            raise ValueError(f"controller {c['name']!r}: {sorted(overlap)} both in grid and fixed")
        dominant = str(c.get("dominant") or _registered_dominant(c["name"], grid))
        keys = sorted(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            params = tuple(sorted({**fixed, **dict(zip(keys, combo))}.items()))
            for op, repeat in itertools.product(ops, range(repeats)):
                config = dict(controller=c["name"], params=params, op=op, repeat=repeat)
                config_id = _digest(config)[:16]
                for exp in experiments_:
                    exp_params = tuple(sorted(exp_settings.get(exp, {}).items()))
                    key = dict(config, experiment=exp, experiment_params=exp_params, seed=seed)
                    run_id = _digest(key)[:16]
                    run_seed = int(_digest([seed, config_id, exp])[:8], 16)
                    runs.append(RunSpec(run_id, config_id, name, c["name"], params, dominant,
                                        exp, exp_params, op, repeat, run_seed))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise ValueError("the sweep lists the same run twice (duplicate grid values?)")
    return Sweep(name, seed, tuple(runs))


def load_sweep(path: str | Path) -> Sweep:
    """Read and expand a sweep TOML file."""
    path = Path(path)
    return parse_sweep(read_toml(path, "sweep file"), default_name=path.stem)


# --------------------------------------------------------------------------------------------
# executing one run (in a worker)
# --------------------------------------------------------------------------------------------
def resolve_experiment(name: str) -> Callable[..., Any]:
    """``fn(controller, overrides, operating_point, seed) -> metrics`` for an experiment name.

    A registry name (``sine``) runs ``run_experiment``; ``package.module:function`` imports a
    function with that signature returning a mapping of metrics (or a ``Result``).
    """
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot import experiment function {name!r}: {exc}") from exc
    from pneuarm.experiments.registry import experiments, run_experiment

    if name not in experiments():
        raise ValueError(f"unknown experiment {name!r}; known: {sorted(experiments())}")

    def fn(controller: str, overrides: dict[str, Any], op: int, seed: int):
        return run_experiment(name, controller, overrides, op, None, seed)

    return fn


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


# --------------------------------------------------------------------------------------------
# the result store
# --------------------------------------------------------------------------------------------
def _table(rows: list[dict[str, Any]]) -> pa.Table:
    if not rows:
        return pa.table({c: pa.array([], type=pa.string()) for c in COLUMNS})
    names = list(COLUMNS)
    for r in rows:
        names += [k for k in r if k not in names]
    return pa.Table.from_pylist([{k: r.get(k) for k in names} for r in rows])


def _write_atomic(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_results(out_dir: str | Path) -> pa.Table:
    """Every recorded row of a sweep directory (consolidated file and parts), one per run_id."""
    out = Path(out_dir)
    files = sorted((out / PARTS_DIR).glob("part-*.parquet")) if (out / PARTS_DIR).exists() else []
    if (out / RESULTS_FILE).exists():
        files.insert(0, out / RESULTS_FILE)
    if not files:
        return _table([])
    table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="permissive")
    ids = table.column("run_id").to_pylist()
    last = {rid: i for i, rid in enumerate(ids)}  # later files win
    keep = sorted(last.values())
    return table.take(keep) if len(keep) != len(ids) else table


class ResultStore:
    """Incremental, atomic Parquet output of a sweep (one part file per flush)."""

    def __init__(self, out_dir: str | Path, flush_s: float = 1.0, flush_rows: int = 64) -> None:
        self.out_dir = Path(out_dir)
        (self.out_dir / PARTS_DIR).mkdir(parents=True, exist_ok=True)
        self.flush_s, self.flush_rows = flush_s, flush_rows
        self.buffer: list[dict[str, Any]] = []
        self.last_flush = time.monotonic()

    def recorded(self) -> dict[str, str]:
        """run_id -> status of every recorded run."""
        t = read_results(self.out_dir)
        return dict(zip(t.column("run_id").to_pylist(), t.column("status").to_pylist()))

    def add(self, row: dict[str, Any]) -> None:
        self.buffer.append(row)
        if (len(self.buffer) >= self.flush_rows
                or time.monotonic() - self.last_flush >= self.flush_s):
            self.flush()

    def flush(self) -> None:
        if self.buffer:
            name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
            _write_atomic(_table(self.buffer), self.out_dir / PARTS_DIR / name)
            self.buffer = []
        self.last_flush = time.monotonic()

    def consolidate(self) -> Path:
        """Merge everything into ``results.parquet`` (atomically) and drop the part files."""
        self.flush()
        parts = sorted((self.out_dir / PARTS_DIR).glob("part-*.parquet"))
        table = read_results(self.out_dir)
        order = sorted(range(table.num_rows), key=lambda i: table.column("run_id")[i].as_py())
        path = self.out_dir / RESULTS_FILE
        _write_atomic(table.take(order), path)
        for p in parts:
            p.unlink()
        return path


# --------------------------------------------------------------------------------------------
# running a sweep
# --------------------------------------------------------------------------------------------
def _local(specs: list[RunSpec], workers: int) -> Iterator[dict[str, Any]]:
    if workers == 0:  # in this process (debugging)
        for s in specs:
            yield execute(s)
        return
    # spawn: fresh interpreters, no forked MuJoCo/numba/thread state
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(execute, s): s for s in specs}
        for fut in as_completed(futures):
            yield _collect(fut, futures[fut])


def _dask(specs: list[RunSpec], scheduler: str) -> Iterator[dict[str, Any]]:
    from distributed import Client
    from distributed import as_completed as dask_completed

    with Client(scheduler) as client:
        futures = client.map(execute, specs, pure=False)
        spec_of = {f.key: s for f, s in zip(futures, specs)}
        for fut in dask_completed(futures):
            yield _collect(fut, spec_of[fut.key])


def _collect(fut: Any, spec: RunSpec) -> dict[str, Any]:
    """The row of a finished future; a worker that died becomes a failed row."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001  (worker died: record it, keep sweeping)
        row = _base_row(spec)
        row.update(status="failed", error=f"worker failed: {type(exc).__name__}: {exc}")
        return row


@dataclass(frozen=True)
class SweepSummary:
    """What ``run_sweep`` did."""

    results_path: Path
    total: int
    skipped: int  # already recorded before this call
    ran: int
    failed: int  # among the runs of this call
    wall_s: float


def run_sweep(path: str | Path | Sweep, workers: int | None = None, scheduler: str | None = None,
              out_dir: str | Path | None = None, progress: bool = True,
              retry_failed: bool = False, flush_s: float = 1.0) -> SweepSummary:
    """Run every combination of a sweep file and tabulate it in ``<out_dir>/results.parquet``.

    Parameters
    ----------
    path : sweep TOML file (or a parsed ``Sweep``).
    workers : local worker processes (default: the CPU count; 0 runs in this process).
    scheduler : address of a Dask scheduler (``tcp://host:8786``); overrides ``workers``.
    out_dir : output directory (default ``results/<sweep name>``); resuming reads it.
    progress : show a progress bar (runs done, failed, ETA) on stderr.
    retry_failed : re-run runs recorded as failed (default: keep them).
    flush_s : write a part file at least this often while runs complete.
    """
    sweep = path if isinstance(path, Sweep) else load_sweep(path)
    out = Path(out_dir) if out_dir is not None else Path("results") / sweep.name
    store = ResultStore(out, flush_s=flush_s)
    recorded = store.recorded()
    todo = [s for s in sweep.runs
            if s.run_id not in recorded or (retry_failed and recorded[s.run_id] != "ok")]
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers = {workers!r}: must be an integer >= 0")
    t0 = time.perf_counter()
    rows: Iterable[dict[str, Any]] = _dask(todo, scheduler) if scheduler else _local(todo, workers)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sweep.runs), initial=len(sweep.runs) - len(todo), unit="run",
                   desc=sweep.name, dynamic_ncols=True)
    failed = 0
    try:
        for row in rows:
            store.add(row)
            failed += row["status"] != "ok"
            if bar is not None:
                bar.set_postfix(failed=failed, refresh=False)
                bar.update(1)
    finally:
        store.flush()
        if bar is not None:
            bar.close()
    results = store.consolidate()
    return SweepSummary(results, len(sweep.runs), len(sweep.runs) - len(todo), len(todo), failed,
                        time.perf_counter() - t0)
