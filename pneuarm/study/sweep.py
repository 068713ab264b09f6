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
cluster when ``scheduler`` is the address of its scheduler (see docs/experiments.md). A run
whose worker process dies is run again (a bounded number of times) on a fresh worker; workers
exit when the sweep process dies; the output directory is locked against a second sweep.
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import importlib
import itertools
import json
import logging
import math
import os
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from contextlib import closing, suppress
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pneuarm.experiments.base import package_version
from pneuarm.experiments.operating_points import OPERATING_POINTS, operating_point
from pneuarm.params import nearest, read_toml

RESULTS_FILE = "results.parquet"
PARTS_DIR = "parts"
# fixed columns of every row; metric names may not collide with them
COLUMNS = ("run_id", "config_id", "sweep", "controller", "dominant", "dominant_value", "params",
           "experiment", "experiment_params", "operating_point", "operating_point_name",
           "repeat", "seed", "status", "error", "wall_time_s", "version")
_TOP_KEYS = {"name", "seed", "repeats", "experiments", "operating_points", "experiment",
             "controllers"}
_CONTROLLER_KEYS = {"name", "grid", "fixed", "dominant"}
_log = logging.getLogger(__name__)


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
        """Flat overrides for ``run_experiment`` (a bare key is a controller parameter)."""
        out = {_param_key(k): v for k, v in self.params}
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


def _as_table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} = {value!r}: must be a table")
    return dict(value)


def _registered_dominant(controller: str, grid: Mapping[str, Any]) -> str:
    """The controller class's dominant tuning parameter if the grid varies it, else the first."""
    from pneuarm.control.base import registry

    cls = registry().get(controller)
    if cls is not None and cls.dominant in grid:
        return cls.dominant
    return next(iter(grid), "")


def _param_key(key: str) -> str:
    """A grid/fixed key in the one grammar: a bare name is a controller parameter."""
    return key if "." in key else f"controller.{key}"


def _check_experiments(names: list[Any], settings: Mapping[str, Any]) -> dict[str, Any]:
    """Experiment name -> its Params class (None for a ``module:function``), all resolvable."""
    from pneuarm.experiments.registry import experiments

    reg = experiments()
    out: dict[str, Any] = {}
    for i, name in enumerate(names):
        if not isinstance(name, str):
            raise ValueError(f"experiments[{i}] = {name!r}: must be a string")
        if ":" in name:
            fn = resolve_experiment(name)
            if not callable(fn):
                raise ValueError(f"experiments[{i}] = {name!r}: is not a function")
            out[name] = None
        elif name in reg:
            out[name] = reg[name].Params
        else:
            raise ValueError(f"experiments[{i}] = {name!r}: unknown experiment{nearest(name, reg)}; "
                             f"known: {', '.join(sorted(reg))} (or package.module:function)")
    for name, table in settings.items():
        if name not in out:
            raise ValueError(f"[experiment.{name}] is not among experiments = {list(out)}"
                             f"{nearest(name, out)}")
        _as_table(table, f"experiment.{name}")
        if out[name] is not None:
            out[name]().with_overrides(dict(table), prefix=f"experiment.{name}")
    return out


def _check_controller(i: int, c: Any, exp_classes: Mapping[str, Any]) -> None:
    """One [[controllers]] entry: its name, keys, grid and fixed values, every combination."""
    from pneuarm.params import SensorParams, TestbedParams
    from pneuarm.scenarios.overrides import controller_class, split_experiment_overrides

    where = f"controllers[{i}]"
    c = _as_table(c, where)
    if "name" not in c or not isinstance(c["name"], str):
        raise ValueError(f"{where}.name: missing or not a string (each [[controllers]] needs a name)")
    for key in c:
        if key not in _CONTROLLER_KEYS:
            raise ValueError(f"{where}.{key}: unknown key{nearest(key, _CONTROLLER_KEYS)}; "
                             f"known: {', '.join(sorted(_CONTROLLER_KEYS))}")
    grid = _as_table(c.get("grid", {}), f"{where}.grid")
    fixed = _as_table(c.get("fixed", {}), f"{where}.fixed")
    for key, values in grid.items():
        _as_list(values, f"{where}.grid.{key}")
    overlap = set(grid) & set(fixed)
    if overlap:
        raise ValueError(f"{where}: {sorted(overlap)} both in grid and fixed")
    if "dominant" in c and (not isinstance(c["dominant"], str) or c["dominant"] not in {*grid, *fixed}):
        raise ValueError(f"{where}.dominant = {c['dominant']!r}: must name a grid or fixed parameter"
                         f"{nearest(str(c['dominant']), [*grid, *fixed])}")
    registered = [e for e, cls in exp_classes.items() if cls is not None]
    if not registered:  # module:function experiments own their controller names and parameters
        return
    controller_class(c["name"], f"{where}.name")
    keys = sorted(grid)
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = {**fixed, **dict(zip(keys, combo))}
        overrides = {_param_key(k): v for k, v in values.items()}
        for exp in registered:
            try:
                scopes = split_experiment_overrides(overrides, c["name"], exp_classes[exp]())
                controller_class(c["name"], "controller").Params().with_overrides(
                    scopes["controller"], prefix="controller")
                TestbedParams().with_overrides(scopes["plant"], prefix="plant")
                SensorParams().with_overrides(scopes["sensors"], prefix="sensors")
            except ValueError as exc:
                raise ValueError(f"{where} ({c['name']}): {exc}") from None


def parse_sweep(doc: Mapping[str, Any], default_name: str = "sweep") -> Sweep:
    """Expand a sweep description (the TOML document as a mapping) into runs.

    Everything is checked first: keys, experiment and controller names, every parameter
    of every combination (names, types, ranges), operating points, so that a bad file fails
    before the first run (``ValueError`` naming the key and the value).
    """
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        first = sorted(unknown)[0]
        raise ValueError(f"unknown sweep keys {sorted(unknown)}{nearest(first, _TOP_KEYS)}; "
                         f"known: {', '.join(sorted(_TOP_KEYS))}")
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ValueError(f"name = {name!r}: must be a non-empty string")
    seed = doc.get("seed", 0)
    repeats = doc.get("repeats", 1)
    for key, value in (("seed", seed), ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (key == "repeats"):
            raise ValueError(f"{key} = {value!r}: must be an integer >= {int(key == 'repeats')}")
    experiments_ = _as_list(doc.get("experiments"), "experiments")
    exp_settings = _as_table(doc.get("experiment", {}), "experiment")
    exp_classes = _check_experiments(experiments_, exp_settings)
    ops = doc.get("operating_points", "all")
    if ops == "all":
        ops = [op.index for op in OPERATING_POINTS]
    ops = _as_list(ops, "operating_points")
    for i, k in enumerate(ops):
        if isinstance(k, bool) or not isinstance(k, int | str):
            raise ValueError(f"operating_points[{i}] = {k!r}: must be an index or a name")
    ops = [operating_point(k).index for k in ops]
    controllers = _as_list(doc.get("controllers"), "controllers")
    for i, c in enumerate(controllers):
        _check_controller(i, c, exp_classes)
    runs: list[RunSpec] = []
    for c in controllers:
        grid = c.get("grid", {})
        fixed = c.get("fixed", {})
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
    """Read, check and expand a sweep TOML file (errors name the file and the key)."""
    path = Path(path)
    doc = read_toml(path, "sweep file")
    try:
        return parse_sweep(doc, default_name=path.stem)
    except ValueError as exc:
        raise ValueError(f"sweep file {str(path)!r}: {exc}") from None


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


LOCK_FILE = ".sweep.lock"


class SweepBusyError(OSError):
    """The results directory is in use: another running sweep holds its lock."""


class ResultStore:
    """Incremental, atomic Parquet output of a sweep (one part file per flush).

    As a context manager it holds an exclusive lock on the directory (``.sweep.lock``,
    ``fcntl.flock``), so a second sweep into the same directory is refused with
    ``SweepBusyError`` instead of running every row again. The kernel releases the lock when
    its process ends, however it ends: the lock file of a killed sweep never blocks the next.
    """

    def __init__(self, out_dir: str | Path, flush_s: float = 1.0, flush_rows: int = 64) -> None:
        self.out_dir = Path(out_dir)
        (self.out_dir / PARTS_DIR).mkdir(parents=True, exist_ok=True)
        self.flush_s, self.flush_rows = flush_s, flush_rows
        self.buffer: list[dict[str, Any]] = []
        self.last_flush = time.monotonic()
        self._lock_file: Any = None

    def __enter__(self) -> ResultStore:
        self.lock()
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.unlock()

    def lock(self) -> None:
        """Take the directory's lock, or raise ``SweepBusyError`` naming the holder."""
        f = open(self.out_dir / LOCK_FILE, "a+")  # held open until unlock: the lock lives on it
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "a process that has not written its pid yet"
            f.close()
            raise SweepBusyError(f"{self.out_dir}: another sweep is writing to this directory "
                                 f"({holder}); wait for it or stop it") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()} on {socket.gethostname()}, "
                f"since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        f.flush()
        self._lock_file = f

    def unlock(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()  # closing the descriptor releases the flock
            self._lock_file = None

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
        if self._lock_file is not None:  # nobody else writes here: temporaries are from a kill
            for p in (*self.out_dir.glob(".*.tmp"), *(self.out_dir / PARTS_DIR).glob(".*.tmp")):
                p.unlink()
        return path


# --------------------------------------------------------------------------------------------
# worker processes on this machine
# --------------------------------------------------------------------------------------------
WORKER_DEATHS = 3  # a run whose worker process died this many times is recorded as failed
_PARENT_POLL_S = 0.5  # how often a worker checks that the sweep process is still there
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_STARTUP_FAILURES = 3  # workers that die before they are ready, in a row: give up


def exit_with_parent(parent_pid: int) -> None:
    """End this worker process when the process that started it ends (kill -9 included)."""
    if sys.platform.startswith("linux"):
        # the kernel kills us with the parent, even while C code holds the GIL; it fires when
        # the parent *thread* that spawned us exits: the one iterating the sweep, which outlives us
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:  # the portable fallback (macOS): reparenting changes our ppid
        while os.getppid() == parent_pid:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="sweep-parent-watchdog", daemon=True).start()


def _worker_main(conn: Any, parent_pid: int) -> None:
    """A sweep worker: announce the pid, then run each spec received and send back its row."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; it stops us itself
    exit_with_parent(parent_pid)
    conn.send(os.getpid())
    while True:
        try:
            spec = conn.recv()
        except EOFError:  # the parent closed its end
            return
        if spec is None:
            return
        conn.send(execute(spec))


class _Worker:
    """One spawned worker process, its pipe, and the run it is executing."""

    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child, os.getpid()),
                                   name="pneuarm-sweep-worker")
        self.process.start()
        child.close()
        self.ready = False  # sent its pid: it reached the loop, so a death is its run's doing
        self.spec: RunSpec | None = None

    def exit_reason(self) -> str:
        code = self.process.exitcode
        if code is not None and code < 0:
            return f"killed by {signal.Signals(-code).name}"
        return f"exit code {code}"


def _stop(pool: list[_Worker], timeout_s: float = 5.0) -> None:
    """End every worker: idle ones are asked to exit; starting and busy ones are terminated."""
    for w in pool:
        if w.ready and w.spec is None and w.process.is_alive():
            with suppress(OSError):
                w.conn.send(None)
        else:
            w.process.terminate()
    deadline = time.monotonic() + timeout_s
    for w in pool:
        w.process.join(max(0.0, deadline - time.monotonic()))
        if w.process.is_alive():
            w.process.kill()
            w.process.join()
        w.conn.close()


def _local(specs: list[RunSpec], workers: int, max_worker_deaths: int = WORKER_DEATHS,
           on_retry: Callable[[RunSpec, int, str], None] | None = None
           ) -> Iterator[dict[str, Any]]:
    """The rows of ``specs``, run by ``workers`` spawned processes (0: in this process).

    Each worker runs one spec at a time over its own pipe, so when a worker dies (a signal, the
    OOM killer, a crash in C code) exactly its run is known: the worker is replaced and the run
    resubmitted, while the other workers carry on. Runs go only to workers that have started
    (imports take seconds), so a replacement being started delays nobody. A run whose worker died ``max_worker_deaths``
    times becomes a failed row. ``on_retry(spec, deaths, reason)`` is told of each resubmission.
    """
    if workers == 0:  # in this process (debugging)
        for s in specs:
            yield execute(s)
        return
    ctx = get_context("spawn")  # fresh interpreters, no forked MuJoCo/numba/thread state
    queue = deque(specs)
    deaths: dict[str, int] = {}
    startup_failures = 0
    pool: list[_Worker] = []
    try:
        while queue or any(w.spec is not None for w in pool):
            while len(pool) < min(workers, len(queue) + sum(w.spec is not None for w in pool)):
                pool.append(_Worker(ctx))
            for w in pool:
                if w.ready and w.spec is None and queue:
                    w.spec = queue.popleft()
                    with suppress(OSError):  # a worker that just died: handled below
                        w.conn.send(w.spec)
            wait([w.conn for w in pool] + [w.process.sentinel for w in pool])
            for w in list(pool):
                dead = not w.process.is_alive()  # before reading: what it sent is in the pipe
                while w.conn.poll():
                    try:
                        msg = w.conn.recv()
                    except (EOFError, OSError):
                        dead = True
                        break
                    if isinstance(msg, int):
                        w.ready, startup_failures = True, 0
                    else:
                        w.spec = None
                        yield msg
                if not dead:
                    continue
                w.process.join()
                w.conn.close()
                pool.remove(w)
                if not w.ready:  # died while starting (it had no run yet)
                    startup_failures += 1
                    if startup_failures >= _STARTUP_FAILURES:
                        raise RuntimeError(f"sweep worker processes die while starting "
                                           f"({w.exit_reason()}); see their output above")
                    continue
                spec, w.spec = w.spec, None
                if spec is None:  # died idle
                    continue
                n = deaths[spec.run_id] = deaths.get(spec.run_id, 0) + 1
                if n >= max_worker_deaths:
                    yield _failed_row(spec, f"worker died {n} times running it "
                                            f"(last: {w.exit_reason()})")
                else:
                    queue.appendleft(spec)
                    if on_retry is not None:
                        on_retry(spec, n, w.exit_reason())
    finally:
        _stop(pool)


# --------------------------------------------------------------------------------------------
# a Dask cluster
# --------------------------------------------------------------------------------------------
def _dask(specs: list[RunSpec], scheduler: str) -> Iterator[dict[str, Any]]:
    """The rows of ``specs``, run on the Dask cluster whose scheduler is at ``scheduler``.

    Lost workers are handled by Dask's scheduler: it reschedules the tasks of a worker that
    dies and, after ``distributed.scheduler.allowed-failures`` deaths (default 3, a setting of
    the scheduler process), fails the task with ``KilledWorker``, recorded here as a failed row.
    Dask's ``retries=`` is not used: it repeats tasks that raise, and ``execute`` never raises
    (a run's exception is data, not a reason to run it again).
    """
    from distributed import Client, KilledWorker
    from distributed import as_completed as dask_completed

    with Client(scheduler) as client:
        futures = client.map(execute, specs, pure=False)
        spec_of = {f.key: s for f, s in zip(futures, specs)}
        for fut in dask_completed(futures):
            spec = spec_of[fut.key]
            try:
                row = fut.result()
            except KilledWorker as exc:
                row = _failed_row(spec, f"worker died {exc.allowed_failures + 1} times running "
                                        f"it (Dask KilledWorker)")
            except Exception as exc:  # noqa: BLE001  (the task could not run: record, keep going)
                row = _failed_row(spec, f"worker failed: {type(exc).__name__}: {exc}")
            fut.release()  # the cluster can drop the result
            yield row


def _failed_row(spec: RunSpec, error: str) -> dict[str, Any]:
    row = _base_row(spec)
    row.update(status="failed", error=error)
    return row


# --------------------------------------------------------------------------------------------
# running a sweep
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SweepSummary:
    """What ``run_sweep`` did."""

    results_path: Path
    total: int
    skipped: int  # already recorded before this call
    ran: int
    failed: int  # among the runs of this call
    wall_s: float
    retried: int | None = None  # resubmitted after their worker died (None: Dask did it)


def run_sweep(path: str | Path | Sweep, workers: int | None = None, scheduler: str | None = None,
              out_dir: str | Path | None = None, progress: bool = True,
              retry_failed: bool = False, flush_s: float = 1.0,
              max_worker_deaths: int = WORKER_DEATHS) -> SweepSummary:
    """Run every combination of a sweep file and tabulate it in ``<out_dir>/results.parquet``.

    Parameters
    ----------
    path : sweep TOML file (or a parsed ``Sweep``).
    workers : local worker processes (default: the CPU count; 0 runs in this process).
    scheduler : address of a Dask scheduler (``tcp://host:8786``); overrides ``workers``.
    out_dir : output directory (default ``results/<sweep name>``); resuming reads it. It is
        locked while the sweep runs: a second sweep into it raises ``SweepBusyError``.
    progress : show a progress bar (runs done, failed, retried, ETA) on stderr.
    retry_failed : re-run runs recorded as failed (default: keep them).
    flush_s : write a part file at least this often while runs complete.
    max_worker_deaths : a run whose worker process died this many times is recorded as failed
        (local workers; on Dask the scheduler's ``allowed-failures`` decides).

    An interruption (Ctrl-C, an exception) writes the rows finished so far; calling again
    runs the rest.
    """
    sweep = path if isinstance(path, Sweep) else load_sweep(path)
    out = Path(out_dir) if out_dir is not None else Path("results") / sweep.name
    if workers is None:
        workers = os.cpu_count() or 1
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise ValueError(f"workers = {workers!r}: must be an integer >= 0")
    if (isinstance(max_worker_deaths, bool) or not isinstance(max_worker_deaths, int)
            or max_worker_deaths < 1):
        raise ValueError(f"max_worker_deaths = {max_worker_deaths!r}: must be an integer >= 1")
    t0 = time.perf_counter()
    with ResultStore(out, flush_s=flush_s) as store:
        recorded = store.recorded()
        todo = [s for s in sweep.runs
                if s.run_id not in recorded or (retry_failed and recorded[s.run_id] != "ok")]
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(sweep.runs), initial=len(sweep.runs) - len(todo), unit="run",
                       desc=sweep.name, dynamic_ncols=True)
        failed = retried = 0

        def on_retry(spec: RunSpec, deaths: int, reason: str) -> None:
            nonlocal retried
            retried += 1
            _log.warning("sweep %s: worker %s running %s (%s, %s, operating point %d); "
                         "running it again (%d/%d)", sweep.name, reason, spec.run_id,
                         spec.controller, dict(spec.params), spec.operating_point, deaths + 1,
                         max_worker_deaths)

        rows = (_dask(todo, scheduler) if scheduler
                else _local(todo, workers, max_worker_deaths, on_retry))
        try:
            with closing(rows):  # stops the workers before the exception leaves
                for row in rows:
                    store.add(row)
                    failed += row["status"] != "ok"
                    if bar is not None:
                        bar.set_postfix(failed=failed, retried=retried, refresh=False)
                        bar.update(1)
        finally:
            store.flush()  # the rows finished before an interruption are kept
            if bar is not None:
                bar.close()
        results = store.consolidate()
    return SweepSummary(results, len(sweep.runs), len(sweep.runs) - len(todo), len(todo), failed,
                        time.perf_counter() - t0, None if scheduler else retried)
