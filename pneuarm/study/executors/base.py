"""What an executor is: it runs a sweep's runs and yields their rows as they finish.

An executor is a context manager: ``open`` (on entry) happens before the sweep's folder is
touched, so a bad or unreachable executor leaves nothing behind; ``rows`` yields one row per
run (:func:`pneuarm.study.sweep_rows.execute`) in the order the runs finish; ``close`` (on
exit) releases what ``open`` took.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from pneuarm.study.sweep_spec import RunSpec

Row = dict[str, Any]
OnRetry = Callable[[RunSpec], None]  # told of each run resubmitted after its worker died


class ExecutorLost(ConnectionError):
    """The executor went away mid-sweep: a Dask scheduler vanished, or no worker was left."""


def arg_text(name: str, value: Any, cli: bool) -> str:
    """``--name value`` (the command line) or ``name = value`` (the Python API)."""
    return f"--{name.replace('_', '-')} {value!r}" if cli else f"{name} = {value!r}"


class Executor:
    """Runs specs and yields their rows; a context manager (``open`` on entry, ``close`` on exit)."""

    label = "executor"  # for messages and the folder's log: where the runs ran
    reports_retries = False  # whether on_retry hears of every resubmission (Dask's are its own)

    def __enter__(self) -> Executor:
        self.open()
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def open(self) -> None:
        """Connect or prepare (before any file of the sweep is written)."""

    def close(self) -> None:
        """Release what ``open`` took."""

    def rows(self, specs: list[RunSpec], on_retry: OnRetry | None = None) -> Iterator[Row]:
        """One row per spec, in the order they finish."""
        raise NotImplementedError
