"""Parameter-variation sweeps (§4.3.1-4.3.2, App. A.4): every combination, in parallel, to Parquet.

:func:`run_sweep` runs a sweep file's runs on an executor into a result folder. The pieces:

- :mod:`pneuarm.study.sweep_spec`: the sweep file (format, checks, expansion into runs) and
  the sweep's identity (its name and the hash of its runs);
- :mod:`pneuarm.study.sweep_rows`: the row one run yields (``execute``, never raises);
- :mod:`pneuarm.study.sweep_store`: the folder (``sweep.json``, ``parts/``,
  ``results.parquet``, the lock): one sweep per folder, resume, ``retry_failed``;
- :mod:`pneuarm.study.executors`: local worker processes, or a Dask distributed cluster.

Order of a call: the sweep is parsed and checked, the executor's arguments are checked, the
folder is checked read-only, the executor is opened (a Dask scheduler connected to), and only
then is anything written. An interruption (Ctrl-C, an exception, a scheduler that went away)
keeps the rows finished so far; calling again runs the rest.
"""

from __future__ import annotations

import time
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneuarm.study.executors import Executor, ExecutorLost, make_executor
from pneuarm.study.sweep_spec import RunSpec, Sweep, load_sweep
from pneuarm.study.sweep_store import ResultStore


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
              max_worker_deaths: int | None = None, executor: Executor | None = None
              ) -> SweepSummary:
    """Run every combination of a sweep file and tabulate it in ``<out_dir>/results.parquet``.

    Parameters
    ----------
    path : sweep TOML file (or a parsed ``Sweep``).
    workers : local worker processes (default: the CPU count; 0 runs in this process).
    scheduler : address of a Dask scheduler (``tcp://host:8786``) instead of local workers.
    out_dir : output directory (default ``results/<sweep name>``); resuming reads it. It holds
        one sweep (another is refused with ``SweepFolderError`` naming both) and is locked
        while the sweep runs: a second sweep into it raises ``SweepBusyError``.
    progress : show a progress bar (runs done, failed, retried, ETA) on stderr.
    retry_failed : re-run runs recorded as failed (default: keep them).
    flush_s : write a part file at least this often while runs complete.
    max_worker_deaths : a run whose worker process died this many times is recorded as failed
        (local workers, default 3; on Dask the scheduler's ``allowed-failures`` decides).
    executor : an executor built by the caller (e.g. ``DaskCluster(address,
        no_workers_timeout_s=...)``) instead of ``workers``/``scheduler``/``max_worker_deaths``.

    Raises ``ValueError`` for bad arguments, folders and files, ``ConnectionError`` when no
    Dask scheduler answers, ``ExecutorLost`` when the executor goes away mid-sweep (the rows
    finished are kept), each before anything is written where it can be.
    """
    sweep = path if isinstance(path, Sweep) else load_sweep(path)
    out = Path(out_dir) if out_dir is not None else Path("results") / sweep.name
    if executor is None:
        executor = make_executor(workers, scheduler, max_worker_deaths)
    else:
        local = dict(workers=workers, scheduler=scheduler, max_worker_deaths=max_worker_deaths)
        given = next(((k, v) for k, v in local.items() if v is not None), None)
        if given is not None:
            raise ValueError(f"{given[0]} = {given[1]!r}: not used with executor (the executor "
                             "decides where the runs run)")
    if isinstance(flush_s, bool) or not isinstance(flush_s, int | float) or not flush_s >= 0:
        raise ValueError(f"flush_s = {flush_s!r}: must be a number of seconds >= 0")
    store = ResultStore(out, sweep, flush_s=flush_s)
    store.check()  # a folder that cannot take the sweep is refused before connecting
    t0 = time.perf_counter()
    with executor, store:
        todo = [s for s in sweep.runs if s.run_id not in store.recorded
                or (retry_failed and store.recorded[s.run_id] != "ok")]
        failed, retried = _execute(sweep, executor, store, todo, progress)
        results = store.consolidate()
    return SweepSummary(results, len(sweep.runs), len(sweep.runs) - len(todo), len(todo), failed,
                        time.perf_counter() - t0, retried if executor.reports_retries else None)


def _execute(sweep: Sweep, executor: Executor, store: ResultStore, todo: list[RunSpec],
             progress: bool) -> tuple[int, int]:
    """Run ``todo`` on the executor into the store: (failed, retried) among them.

    The rows finished are flushed however it ends, and the call is logged in the folder's
    sweep.json (started, executor, runs done and failed, how it ended).
    """
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(sweep.runs), initial=len(sweep.runs) - len(todo), unit="run",
                   desc=sweep.name, dynamic_ncols=True)
    n: dict[str, Any] = dict(done=0, failed=0, retried=0, outcome="complete",
                             started=time.strftime("%Y-%m-%d %H:%M:%S"))

    def on_retry(spec: RunSpec) -> None:
        n["retried"] += 1

    rows = executor.rows(todo, on_retry)
    try:
        with closing(rows):  # stops the workers before the exception leaves
            for row in rows:
                store.add(row)
                n["done"] += 1
                n["failed"] += row["status"] != "ok"
                if bar is not None:
                    bar.set_postfix(failed=n["failed"], retried=n["retried"], refresh=False)
                    bar.update(1)
    except ExecutorLost as exc:
        n["outcome"] = f"stopped: {exc}"
        raise ExecutorLost(f"{exc}; {n['done']} of the {len(todo)} runs to do finished and are "
                           f"kept in {store.out_dir}, the other {len(todo) - n['done']} are not "
                           "recorded: the same command runs them") from None
    except BaseException as exc:
        n["outcome"] = f"stopped: {type(exc).__name__}"
        raise
    finally:
        store.flush()  # the rows finished before an interruption are kept
        if bar is not None:
            bar.close()
        store.log_session(dict(started=n["started"], ended=time.strftime("%Y-%m-%d %H:%M:%S"),
                               executor=executor.label, to_run=len(todo), ran=n["done"],
                               failed=n["failed"], outcome=n["outcome"]))
    return n["failed"], n["retried"]
