"""Executors: where a sweep's runs execute (worker processes on this machine, or a Dask cluster).

An executor is opened before the sweep's folder is touched (a Dask address is checked and
connected to first, so a bad or unreachable scheduler leaves nothing behind), then yields one
row per run (:func:`pneuarm.study.sweep_rows.execute`) in the order the runs finish.

- :class:`LocalPool`: ``workers`` spawned processes, one run at a time each over its own
  pipe, so a worker that dies costs exactly its run, which is run again on a fresh worker (a
  bounded number of times, then recorded as failed). Workers exit when the sweep process dies.
- :class:`DaskCluster`: the workers of a Dask distributed cluster, given its scheduler's
  address. The address is checked by form, then by connecting with a bounded wait: a port that
  refuses, a host that does not answer, or a server that does not speak Dask's protocol is an
  error naming the address. Mid-sweep, a scheduler that goes away, or a cluster left without
  workers for ``no_workers_timeout_s``, stops the sweep with :class:`ExecutorLost` (the rows
  finished are kept by the caller).

``base`` defines the interface, ``local`` and ``dask_cluster`` the two executors; ``dask``
and ``distributed`` are imported only inside :mod:`~pneuarm.study.executors.dask_cluster`'s
functions.
"""

from __future__ import annotations

import os

from pneuarm.study.executors.base import Executor, ExecutorLost, arg_text
from pneuarm.study.executors.dask_cluster import DaskCluster
from pneuarm.study.executors.local import WORKER_DEATHS, LocalPool

__all__ = ["DaskCluster", "Executor", "ExecutorLost", "LocalPool", "make_executor"]


def make_executor(workers: int | None = None, scheduler: str | None = None,
                  max_worker_deaths: int | None = None, cli: bool = False) -> Executor:
    """The executor a sweep's arguments ask for: a Dask cluster or local worker processes.

    ``workers`` (default: the CPU count) and ``max_worker_deaths`` (default
    ``WORKER_DEATHS``) belong to local workers: given with ``scheduler`` they are refused by
    name, not ignored. ``cli`` names the arguments as the command line does.
    """
    if scheduler is not None:
        for name, value in (("workers", workers), ("max_worker_deaths", max_worker_deaths)):
            if value is not None:
                raise ValueError(f"{arg_text(name, value, cli)}: not used with "
                                 f"{'--scheduler' if cli else 'scheduler'} (the Dask cluster's "
                                 "workers run the sweep; its allowed-failures bounds deaths)")
        return DaskCluster(scheduler, cli=cli)
    return LocalPool((os.cpu_count() or 1) if workers is None else workers,
                     WORKER_DEATHS if max_worker_deaths is None else max_worker_deaths, cli)
