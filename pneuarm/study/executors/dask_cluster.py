"""A Dask distributed cluster: a sweep's runs on the workers of a scheduler at an address.

The address is checked by form, then by connecting with a bounded wait: a port that refuses,
a host that does not answer, or a server that does not speak Dask's protocol is a
``ConnectionError`` naming the address, before the sweep's folder is touched. Mid-sweep, a
scheduler that goes away, or a cluster left without workers for ``no_workers_timeout_s``,
stops the sweep with ``ExecutorLost`` (the caller keeps the rows finished). ``dask`` and
``distributed`` are imported here only, inside the functions that need them.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections.abc import Iterator
from contextlib import suppress
from typing import Any

from pneuarm.study.executors.base import Executor, ExecutorLost, OnRetry, Row, arg_text
from pneuarm.study.sweep_rows import execute, failed_row
from pneuarm.study.sweep_spec import RunSpec

DASK_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")  # distributed's comm backends
_HANDSHAKE_MAX_BYTES = 1 << 16  # a Dask scheduler's first message is ~60 bytes
_POLL_S = 0.05  # how often the executor looks for finished runs
_WORKERS_POLL_S = 1.0  # how often it asks the scheduler for its workers while none finishes
_log = logging.getLogger(__name__)


def _host_port(rest: str) -> tuple[str, str]:
    """``host:port`` or ``[v6]:port`` split (either may be empty)."""
    if rest.startswith("["):
        host, _, tail = rest[1:].partition("]")
        return f"[{host}]" if host else "", tail[1:] if tail.startswith(":") else ""
    host, sep, port = rest.rpartition(":")
    return (host, port) if sep else (rest, "")


def check_scheduler_address(address: Any, cli: bool = False) -> str:
    """A Dask scheduler address checked by form: ``SCHEME://HOST:PORT`` (``tcp://`` if omitted).

    Raises ``ValueError`` naming the argument (``--scheduler`` with ``cli``) and the value:
    empty, not a string, an unknown protocol (``http://`` is a dashboard, not a scheduler), no
    host, no port or one outside 1-65535. ``inproc://`` addresses (a cluster in this process)
    pass unchanged.
    """
    what = arg_text("scheduler", address, cli)
    if not isinstance(address, str):
        raise ValueError(f"{what}: must be a string (a Dask scheduler address, tcp://HOST:PORT)")
    text = address.strip()
    if not text:
        raise ValueError(f"{what}: empty; give a Dask scheduler's address (tcp://HOST:8786), or "
                         f"leave {'--scheduler' if cli else 'scheduler'} out to run on local workers")
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if scheme not in DASK_SCHEMES:
        hint = (" (the dashboard answers http://HOST:8787; the scheduler listens on tcp://HOST:8786)"
                if scheme in ("http", "https") else "")
        raise ValueError(f"{what}: {scheme!r} is not a Dask protocol{hint}; known: "
                         f"{', '.join(s + '://' for s in DASK_SCHEMES)}")
    if scheme == "inproc":
        return text
    host, port = _host_port(rest)
    example = f"give {scheme}://HOST:PORT, e.g. {scheme}://127.0.0.1:8786"
    if not host or any(c.isspace() or c in "/?#@" for c in host + port):
        raise ValueError(f"{what}: not an address; {example}")
    if not port:
        raise ValueError(f"{what}: no port; {example}")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{what}: port {port!r} is not an integer in 1-65535")
    return f"{scheme}://{host}:{int(port)}"


def _recv_exactly(sock: socket.socket, n: int, deadline: float) -> bytes:
    """``n`` bytes, or fewer if the peer closes or the deadline passes first."""
    data = b""
    while len(data) < n:
        sock.settimeout(max(1e-3, deadline - time.monotonic()))
        try:
            chunk = sock.recv(n - len(data))
        except TimeoutError:
            break
        if not chunk:
            break
        data += chunk
    return data


def _is_dask_handshake(body: bytes) -> bool:
    """Whether a first message decodes as Dask's handshake (True if this Dask cannot tell)."""
    try:
        from distributed.protocol.core import loads
        from distributed.protocol.utils import unpack_frames
    except ImportError:  # moved in another version: the length check must do
        return True
    try:
        msg = loads(unpack_frames(body))
    except Exception:  # noqa: BLE001  (whatever garbage raises: it is not Dask)
        return False
    return isinstance(msg, dict) and "python" in msg


def probe_scheduler(address: str, timeout_s: float) -> None:
    """Check that a Dask scheduler answers at ``address`` within ``timeout_s`` (else ``ConnectionError``).

    A TCP connection is opened (refused, unreachable or silent hosts fail here, without Dask's
    retries); on ``tcp://`` the scheduler's first message (Dask's handshake, which the server
    sends unasked) must arrive and decode, so a server of another protocol is recognised
    without Dask trying to allocate the size its first bytes spell.
    """
    scheme, _, rest = address.partition("://")
    if scheme == "inproc":
        return
    host, port = _host_port(rest)
    where = f"the Dask scheduler at {address}"
    try:
        sock = socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s)
    except TimeoutError:
        raise ConnectionError(f"{where}: no answer within {timeout_s:g} s (is it running, the "
                              "host reachable, the port open?)") from None
    except OSError as exc:
        raise ConnectionError(f"cannot connect to {where}: {exc.strerror or exc}") from None
    with sock:
        if scheme != "tcp":  # tls/ws speak first from the client side: the connection must do
            return
        deadline = time.monotonic() + timeout_s
        header = _recv_exactly(sock, 8, deadline)
        size = struct.unpack("Q", header)[0] if len(header) == 8 else 0
        if len(header) < 8:
            said = f"sent {header!r} and closed" if header else (
                "closed the connection" if time.monotonic() < deadline
                else f"sent nothing within {timeout_s:g} s")
            raise ConnectionError(f"{address} is not a Dask scheduler: it {said} (a Dask "
                                  "scheduler greets first)")
        body = _recv_exactly(sock, size, deadline) if 0 < size <= _HANDSHAKE_MAX_BYTES else b""
        if len(body) != size or not _is_dask_handshake(body):
            raise ConnectionError(f"{address} is not a Dask scheduler: it answered {header!r}..., "
                                  "not Dask's protocol (is this the scheduler's port, 8786 by default?)")


def _drop(record: logging.LogRecord) -> bool:
    """A logging filter that drops every record."""
    return False


class DaskCluster(Executor):
    """The workers of a Dask distributed cluster, given its scheduler's address.

    Lost workers are handled by Dask's scheduler: it reschedules the tasks of a worker that
    dies and, after ``distributed.scheduler.allowed-failures`` deaths (default 3, a setting of
    the scheduler process), fails the task with ``KilledWorker``, recorded here as a failed row.
    Dask's ``retries=`` is not used: it repeats tasks that raise, and ``execute`` never raises
    (a run's exception is data, not a reason to run it again).

    Parameters
    ----------
    address : the scheduler, ``tcp://HOST:PORT`` (checked by :func:`check_scheduler_address`).
    connect_timeout_s : the bound on connecting (and on recognising the scheduler), s.
    no_workers_timeout_s : stop with ``ExecutorLost`` when the cluster has had no worker for
        this long while runs wait, s.
    cli : name the argument as the command line does (``--scheduler``) in errors.
    """

    def __init__(self, address: str, connect_timeout_s: float = 10.0,
                 no_workers_timeout_s: float = 120.0, cli: bool = False) -> None:
        self.address = check_scheduler_address(address, cli)
        for name, value in (("connect_timeout_s", connect_timeout_s),
                            ("no_workers_timeout_s", no_workers_timeout_s)):
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ValueError(f"{name} = {value!r}: must be a number of seconds > 0")
        self.connect_timeout_s, self.no_workers_timeout_s = connect_timeout_s, no_workers_timeout_s
        self.label = f"Dask at {self.address}"
        self._client: Any = None
        self._warned = False  # that the cluster has no worker
        self._lost_seen = False  # the scheduler went away

    def open(self) -> None:
        """Connect (``ConnectionError`` naming the address if no Dask scheduler answers in time)."""
        probe_scheduler(self.address, self.connect_timeout_s)
        from distributed import Client

        try:
            self._client = Client(self.address, timeout=self.connect_timeout_s,
                                  set_as_default=False)
        except Exception as exc:  # noqa: BLE001  (a dependency's error: one line naming the address)
            raise ConnectionError(f"cannot connect to the Dask scheduler at {self.address}: "
                                  f"{type(exc).__name__}: {' '.join(str(exc).split())}") from None

    def close(self) -> None:
        if self._client is None:
            return
        client_log = logging.getLogger("distributed.client")
        if self._lost_seen:  # closing cancels its reconnection, which it logs with a traceback;
            client_log.addFilter(_drop)  # the loss was told once, in ExecutorLost
        try:
            with suppress(Exception):  # a scheduler that went away: nothing left to release
                self._client.close(timeout=self.connect_timeout_s)
        finally:
            client_log.removeFilter(_drop)
            self._client = None

    def rows(self, specs: list[RunSpec], on_retry: OnRetry | None = None) -> Iterator[Row]:
        """The rows of ``specs`` as the cluster finishes them (``on_retry``: Dask retries itself)."""
        from distributed import as_completed

        if self._client is None:
            raise RuntimeError("DaskCluster.rows before open() (use it as a context manager)")
        futures = self._client.map(execute, specs, pure=False)
        spec_of = {f.key: s for f, s in zip(futures, specs)}
        # results gathered as they finish: a result lost with its worker then waits in the
        # background (and the checks below run) instead of blocking here
        done = as_completed(futures, loop=self._client.loop, with_results=True, raise_errors=False)
        waiting_since = time.monotonic()  # since the last run finished, or workers were seen
        next_look = waiting_since + _WORKERS_POLL_S
        while not done.is_empty():
            if done.has_ready():
                for fut, result in done.next_batch(block=False):
                    yield self._row(fut, result, spec_of[fut.key])
                waiting_since = time.monotonic()
                continue
            now = time.monotonic()
            if now >= next_look:
                next_look = now + _WORKERS_POLL_S
                waiting_since = self._check_workers(waiting_since, now)
            time.sleep(_POLL_S)

    def _check_workers(self, waiting_since: float, now: float) -> float:
        """``now`` if the cluster has workers, else ``waiting_since``; ``ExecutorLost`` if none for too long."""
        if self._client.status != "running":  # its futures are cancelled too: said either way
            raise self._lost(f"the client is {self._client.status}")
        try:
            n_workers = len(self._client.nthreads())
        except Exception as exc:  # noqa: BLE001  (the scheduler is gone: said below)
            raise self._lost(f"{type(exc).__name__}: {exc}") from None
        if n_workers:
            self._warned = False
            return now
        if not self._warned:
            self._warned = True
            _log.warning("the Dask cluster at %s has no worker; waiting up to %g s for one",
                         self.address, self.no_workers_timeout_s)
        if now - waiting_since >= self.no_workers_timeout_s:
            raise ExecutorLost(f"the Dask cluster at {self.address} has had no worker for "
                               f"{self.no_workers_timeout_s:g} s (were they killed?)")
        return waiting_since

    def _lost(self, reason: str) -> ExecutorLost:
        self._lost_seen = True
        return ExecutorLost(f"the Dask scheduler at {self.address} went away mid-sweep "
                            f"({' '.join(reason.split())})")

    def _row(self, fut: Any, result: Any, spec: RunSpec) -> Row:
        """The row of a finished future (its result gathered by ``as_completed``)."""
        from distributed import KilledWorker

        # judged by what was gathered: the future's status may have moved on since
        if isinstance(result, dict):  # execute's row
            row = result
        elif isinstance(result, BaseException):  # cancelled: we cancel nothing, so the client
            reason = getattr(result, "reason", None) or type(result).__name__  # lost its scheduler
            raise self._lost(f"Dask: {reason}")
        else:  # an error, as (type, value, traceback): the task could not run; record, keep going
            exc = result[1] if isinstance(result, tuple) else result
            if isinstance(exc, KilledWorker):
                row = failed_row(spec, f"worker died {exc.allowed_failures + 1} times running "
                                       f"it (Dask KilledWorker)")
            else:
                row = failed_row(spec, f"worker failed: {type(exc).__name__}: {exc}")
        fut.release()  # the cluster can drop the result
        return row
