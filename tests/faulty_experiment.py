"""A sweep experiment that misbehaves on purpose, for tests/test_sweep_faults.py.

``run`` records each attempt as an empty file ``<experiment.log_dir>/<seed>.<attempt>.<pid>.start``
(and ``.done`` when it returns; the seed identifies the run), sleeps ``experiment.sleep_s`` and
returns the metrics of the synthetic PD experiment (``pneuarm.study.synthetic``), unless
``controller.fault`` says otherwise:

- ``"raise"``: raises ValueError on every attempt (an ordinary failing run);
- ``"raise_once"``: raises on the first attempt only;
- ``"die_once"``: SIGKILLs its own worker process on the first attempt;
- ``"die_always"``: SIGKILLs its worker process on every attempt.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

from pneuarm.study import synthetic

FAULTS = ("none", "raise", "raise_once", "die_once", "die_always")


def attempts(log_dir: str | Path, suffix: str = "start") -> dict[int, list[int]]:
    """seed -> the pids of its attempts (in order) that reached ``suffix``."""
    out: dict[int, list[tuple[int, int]]] = {}
    for p in Path(log_dir).glob(f"*.{suffix}"):
        seed, attempt, pid = (int(x) for x in p.name.split(".")[:3])
        out.setdefault(seed, []).append((attempt, pid))
    return {seed: [pid for _, pid in sorted(v)] for seed, v in out.items()}


def run(controller: str, overrides: dict[str, Any], op: int, seed: int) -> dict[str, float]:
    log = Path(overrides["experiment.log_dir"])
    fault = overrides.get("controller.fault", "none")
    if fault not in FAULTS:
        raise ValueError(f"controller.fault = {fault!r}: must be one of {FAULTS}")
    attempt = len(list(log.glob(f"{seed}.*.start")))
    stem = f"{seed}.{attempt}.{os.getpid()}"
    (log / f"{stem}.start").touch()
    time.sleep(float(overrides.get("experiment.sleep_s", 0.0)))
    if fault == "die_always" or (fault == "die_once" and attempt == 0):
        os.kill(os.getpid(), signal.SIGKILL)
    if fault == "raise" or (fault == "raise_once" and attempt == 0):
        raise ValueError(f"controller.fault = {fault!r} (attempt {attempt})")
    metrics = synthetic.run(controller, overrides, op, seed)
    (log / f"{stem}.done").touch()
    return metrics
