"""Local worker processes: a sweep's runs in ``workers`` spawned processes on this machine.

Each worker runs one run at a time over its own pipe, so a worker that dies (a signal, the OOM
killer, a crash in C code) costs exactly its run, which is run again on a fresh worker (a
bounded number of times, then recorded as failed). Workers exit when the sweep process dies
(``PR_SET_PDEATHSIG`` on Linux, a watchdog thread everywhere).
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from contextlib import suppress
from multiprocessing import get_context
from multiprocessing.connection import wait
from typing import Any

from pneuarm.study.executors.base import Executor, OnRetry, Row, arg_text
from pneuarm.study.sweep_rows import execute, failed_row
from pneuarm.study.sweep_spec import RunSpec

WORKER_DEATHS = 3  # a run whose worker process died this many times is recorded as failed
_PARENT_POLL_S = 0.5  # how often a worker checks that the sweep process is still there
_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
_STARTUP_FAILURES = 3  # workers that die before they are ready, in a row: give up
_log = logging.getLogger(__name__)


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


class LocalPool(Executor):
    """``workers`` spawned processes on this machine (0: every run in this process).

    Each worker runs one spec at a time over its own pipe, so when a worker dies (a signal, the
    OOM killer, a crash in C code) exactly its run is known: the worker is replaced and the run
    resubmitted, while the other workers carry on. Runs go only to workers that have started
    (imports take seconds), so a replacement being started delays nobody. A run whose worker
    died ``max_worker_deaths`` times becomes a failed row.
    """

    def __init__(self, workers: int, max_worker_deaths: int = WORKER_DEATHS, cli: bool = False) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
            raise ValueError(f"{arg_text('workers', workers, cli)}: must be an integer >= 0 "
                             "(0 runs in this process)")
        if (isinstance(max_worker_deaths, bool) or not isinstance(max_worker_deaths, int)
                or max_worker_deaths < 1):
            raise ValueError(f"{arg_text('max_worker_deaths', max_worker_deaths, cli)}: "
                             "must be an integer >= 1")
        self.workers, self.max_worker_deaths = workers, max_worker_deaths
        self.label = "in this process" if workers == 0 else f"{workers} local worker processes"
        self.reports_retries = True

    def rows(self, specs: list[RunSpec], on_retry: OnRetry | None = None) -> Iterator[Row]:
        """The rows of ``specs``; ``on_retry(spec)`` hears of each resubmission (also logged)."""
        if self.workers == 0:  # in this process (debugging)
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
                while len(pool) < min(self.workers, len(queue) + sum(w.spec is not None for w in pool)):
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
                    pool.remove(w)
                    startup_failures = startup_failures + 1 if not w.ready else startup_failures
                    row = self._buried(w, startup_failures, deaths, queue, on_retry)
                    if row is not None:
                        yield row
        finally:
            _stop(pool)

    def _buried(self, w: _Worker, startup_failures: int, deaths: dict[str, int],
                queue: deque[RunSpec], on_retry: OnRetry | None) -> Row | None:
        """After a worker died: its run resubmitted (None), or its failed row after too many deaths."""
        w.process.join()
        w.conn.close()
        if not w.ready:  # died while starting (it had no run yet)
            if startup_failures >= _STARTUP_FAILURES:
                raise RuntimeError(f"sweep worker processes die while starting "
                                   f"({w.exit_reason()}); see their output above")
            return None
        spec, w.spec = w.spec, None
        if spec is None:  # died idle
            return None
        n = deaths[spec.run_id] = deaths.get(spec.run_id, 0) + 1
        if n >= self.max_worker_deaths:
            return failed_row(spec, f"worker died {n} times running it (last: {w.exit_reason()})")
        queue.appendleft(spec)
        _log.warning("sweep %s: worker %s running %s (%s, %s, operating point %d); running it "
                     "again (%d/%d)", spec.sweep, w.exit_reason(), spec.run_id, spec.controller,
                     dict(spec.params), spec.operating_point, n + 1, self.max_worker_deaths)
        if on_retry is not None:
            on_retry(spec)
        return None
