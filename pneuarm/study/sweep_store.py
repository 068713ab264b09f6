"""The result store: a sweep's folder, which holds one sweep and its rows.

A sweep folder holds

- ``sweep.json``: the identity of the sweep it belongs to (its name and specification hash,
  :attr:`~pneuarm.study.sweep_spec.Sweep.spec_sha256`), the file it was read from, when the
  folder was made, and one entry per call that wrote into it (the executor, runs done and
  failed, how it ended);
- ``parts/part-*.parquet``: rows as they complete, each file written to a temporary name and
  renamed, so an interrupted sweep loses at most the rows since the last flush;
- ``results.parquet``: every row, merged from the parts when a call ends;
- ``.sweep.lock``: the lock (``fcntl.flock``) a running sweep holds.

Before anything is written the folder is checked, read-only: a folder of another sweep (by
identity), a folder that is not a sweep folder, a results table of another sweep or one that
cannot be read are refused with :class:`SweepFolderError` naming the folder or file. A folder
written before identities were recorded (no ``sweep.json``) is taken over when its rows all
belong to the sweep.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
import uuid
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pneuarm.experiments.base import package_version
from pneuarm.study.sweep_rows import COLUMNS
from pneuarm.study.sweep_spec import Sweep

RESULTS_FILE = "results.parquet"
PARTS_DIR = "parts"
LOCK_FILE = ".sweep.lock"
IDENTITY_FILE = "sweep.json"
_FORMAT = 1  # of sweep.json
_REQUIRED = ("run_id", "sweep", "status")  # columns a results table must have to be resumed
_ONE_SWEEP = "a folder holds one sweep: give another output folder (--out)"


class SweepBusyError(OSError):
    """The results directory is in use: another running sweep holds its lock."""


class SweepFolderError(ValueError):
    """The folder cannot take this sweep: another sweep's, not a sweep folder, or unreadable."""


def _table(rows: list[dict[str, Any]]) -> pa.Table:
    if not rows:
        return pa.table({c: pa.array([], type=pa.string()) for c in COLUMNS})
    names = list(COLUMNS)
    for r in rows:
        names += [k for k in r if k not in names]
    return pa.Table.from_pylist([{k: r.get(k) for k in names} for r in rows])


def _write_atomic(data: pa.Table | str, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    if isinstance(data, str):
        tmp.write_text(data)
    else:
        pq.write_table(data, tmp)
    os.replace(tmp, path)


def _result_files(out: Path) -> list[Path]:
    """The consolidated file first, then the parts in the order they were written."""
    files = sorted((out / PARTS_DIR).glob("part-*.parquet")) if (out / PARTS_DIR).is_dir() else []
    return [out / RESULTS_FILE, *files] if (out / RESULTS_FILE).exists() else files


def _read_table(path: Path) -> pa.Table:
    """One results file, checked to be a sweep's table (``SweepFolderError`` naming it)."""
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise SweepFolderError(f"{str(path)!r} cannot be read as a Parquet table "
                               f"({type(exc).__name__}): damaged, or not written by pneuarm sweep; "
                               "move it away or give another output folder (--out)") from None
    missing = [c for c in _REQUIRED if c not in table.column_names]
    if missing and table.num_rows:
        raise SweepFolderError(f"{str(path)!r} is not a sweep results table (no column "
                               f"{missing[0]!r}); give another output folder (--out)")
    return table


def _merge(tables: list[pa.Table]) -> pa.Table:
    """One row per run_id, the later table's row winning."""
    tables = [t for t in tables if t.num_rows]
    if not tables:
        return _table([])
    table = pa.concat_tables(tables, promote_options="permissive")
    ids = table.column("run_id").to_pylist()
    last = {rid: i for i, rid in enumerate(ids)}  # later files win
    keep = sorted(last.values())
    return table.take(keep) if len(keep) != len(ids) else table


def read_results(out_dir: str | Path) -> pa.Table:
    """Every recorded row of a sweep directory (consolidated file and parts), one per run_id.

    A file that cannot be read, or is not a sweep's table, raises ``SweepFolderError`` naming it.
    """
    return _merge([_read_table(p) for p in _result_files(Path(out_dir))])


def _describe(identity: dict[str, Any]) -> str:
    where = f", from {identity['source']}" if identity.get("source") else ""
    return (f"{identity['sweep']!r} (spec {str(identity['spec_sha256'])[:8]}{where}, "
            f"made {identity.get('created', '?')})")


def _foreign_rows(path: Path, table: pa.Table, sweep: Sweep, run_ids: set[str]) -> str | None:
    """Why the rows of ``path`` are not this sweep's (None: they are)."""
    names = sorted({str(n) for n in table.column("sweep").to_pylist()} - {sweep.name})
    if names:
        return f"{str(path)!r} holds results of sweep {names[0]!r}, not {sweep.describe()}"
    extra = [r for r in table.column("run_id").to_pylist() if r not in run_ids]
    if extra:
        return (f"{str(path)!r} holds {len(extra)} runs that sweep {sweep.describe()} does not "
                f"have (e.g. run_id {extra[0]!r}): results of another version of the sweep")
    return None


class ResultStore:
    """The folder of one sweep: checked read-only, then locked, then written incrementally.

    ``check()`` validates the folder without writing anything and returns the recorded runs.
    As a context manager the store takes the folder's exclusive lock (``.sweep.lock``,
    ``fcntl.flock``), so a second sweep into it is refused with ``SweepBusyError`` instead of
    running every row again (the kernel releases the lock when its process ends, however it
    ends), checks the folder again under the lock and records the sweep's identity in a new
    folder. Rows go to part files (``add``, ``flush``), merged by ``consolidate``.
    """

    def __init__(self, out_dir: str | Path, sweep: Sweep, flush_s: float = 1.0,
                 flush_rows: int = 64) -> None:
        self.out_dir = Path(out_dir)
        self.sweep = sweep
        self.flush_s, self.flush_rows = flush_s, flush_rows
        self.buffer: list[dict[str, Any]] = []
        self.last_flush = time.monotonic()
        self._lock_file: Any = None
        self._identity: dict[str, Any] | None = None
        self.recorded: dict[str, str] = {}  # run_id -> status, as the last check() found

    def __enter__(self) -> ResultStore:
        self.check()  # read-only: nothing is created for a folder that is refused
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.lock()
        try:
            self.check()  # again: another sweep may have taken the folder meanwhile
            if self._identity is None:
                self._identity = dict(
                    format=_FORMAT, sweep=self.sweep.name, spec_sha256=self.sweep.spec_sha256,
                    runs=len(self.sweep.runs),
                    source=str(Path(self.sweep.source).resolve()) if self.sweep.source else None,
                    created=time.strftime("%Y-%m-%d %H:%M:%S"), version=package_version(),
                    sessions=[])
                self._write_identity()
            (self.out_dir / PARTS_DIR).mkdir(exist_ok=True)
        except BaseException:
            self.unlock()
            raise
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.unlock()

    # ---- the folder's identity and contents, read-only -------------------------------------
    def _read_identity(self) -> dict[str, Any] | None:
        path = self.out_dir / IDENTITY_FILE
        if not path.exists():
            return None
        try:
            identity = json.loads(path.read_text())
            if not isinstance(identity, dict) or not {"sweep", "spec_sha256"} <= identity.keys():
                raise ValueError("no sweep name and spec_sha256")
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise SweepFolderError(f"{str(path)!r} is not a sweep's identity file ({exc}); "
                                   f"move it away or give another output folder (--out)") from None
        return identity

    def check(self) -> dict[str, str]:
        """Check the folder can take this sweep, writing nothing; run_id -> status recorded.

        Raises ``SweepFolderError`` naming the folder or file: a folder made for another sweep
        (naming both), a non-empty folder that is not a sweep folder, a results file that cannot
        be read or holds rows of another sweep.
        """
        out = self.out_dir
        if not out.exists():
            self._identity, self.recorded = None, {}
            return {}
        if not out.is_dir():
            raise SweepFolderError(f"{str(out)!r} exists and is not a directory")
        identity = self._read_identity()
        files = _result_files(out)
        if identity is None and not files:
            others = sorted(p.name for p in out.iterdir() if p.name != LOCK_FILE)
            if others:
                more = f" and {len(others) - 3} more" if len(others) > 3 else ""
                raise SweepFolderError(
                    f"{str(out)!r} is not a sweep folder (it holds {', '.join(map(repr, others[:3]))}"
                    f"{more}, and no {IDENTITY_FILE}); give an empty or new output folder (--out)")
        elif identity is not None and (identity["sweep"], identity["spec_sha256"]) != (
                self.sweep.name, self.sweep.spec_sha256):
            changed = (" (the same name, another specification: runs added, removed or changed)"
                       if identity["sweep"] == self.sweep.name else "")
            raise SweepFolderError(f"{str(out)!r} holds sweep {_describe(identity)}, not sweep "
                                   f"{self.sweep.describe()}{changed}; {_ONE_SWEEP}")
        run_ids = {r.run_id for r in self.sweep.runs}
        tables = []
        for path in files:
            tables.append(_read_table(path))
            why = _foreign_rows(path, tables[-1], self.sweep, run_ids) if tables[-1].num_rows else None
            if why:
                raise SweepFolderError(f"{why}; {_ONE_SWEEP}")
        self._identity = identity
        t = _merge(tables)
        self.recorded = dict(zip(t.column("run_id").to_pylist(), t.column("status").to_pylist()))
        return self.recorded

    # ---- the lock ------------------------------------------------------------------------------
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

    # ---- writing (under the lock) ------------------------------------------------------------
    def _write_identity(self) -> None:
        _write_atomic(json.dumps(self._identity, indent=1) + "\n", self.out_dir / IDENTITY_FILE)

    def log_session(self, entry: dict[str, Any]) -> None:
        """Append one call's record (executor, runs done, failed, how it ended) to sweep.json."""
        if self._lock_file is None or self._identity is None:
            raise RuntimeError("log_session needs the store's lock (use it as a context manager)")
        self._identity.setdefault("sessions", []).append(entry)
        self._write_identity()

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
