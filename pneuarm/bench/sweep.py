"""Sweep throughput against the number of local workers (``pneuarm bench sweep``).

Runs the same sweep with 1 and with N workers into fresh directories and reports runs per
second and the speed-up. The default workload is the pure-Python synthetic experiment
(sweeps/synthetic.toml), CPU-bound and free of simulator start-up; pass the sine test on the
testbed (``experiment="sine"``) to measure the real thing.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from pneuarm.study.sweep import run_sweep
from pneuarm.study.sweep_spec import parse_sweep

SYNTHETIC = "pneuarm.study.synthetic:run"


def bench_sweep(workers: int = 2, n_runs: int = 24, experiment: str = SYNTHETIC,
                n_steps: int = 1_500_000, progress: bool = False) -> dict[str, Any]:
    """Throughput of ``n_runs`` runs with 1 worker and with ``workers`` workers.

    Parameters
    ----------
    workers : the parallel worker count to compare with 1.
    n_runs : runs per measurement (kp grid of the synthetic PD loop, or of the PID).
    experiment : ``pneuarm.study.synthetic:run`` (default) or a registered experiment.
    n_steps : steps per synthetic run (about 0.3 us each, ~0.5 s per run): long enough that
        the ~1 s start-up of the worker processes does not dominate.

    Returns
    -------
    dict with runs/s for 1 and ``workers`` workers, the speed-up and wall times.
    """
    if workers < 2:
        raise ValueError(f"workers = {workers}: compare at least 2 workers with 1")
    if n_runs < workers:
        raise ValueError(f"n_runs = {n_runs}: need at least one run per worker")
    if experiment == SYNTHETIC:
        controller = dict(name="pd", grid=dict(kp=[100.0 + 10.0 * i for i in range(n_runs)]))
        settings = {experiment: dict(n_steps=n_steps)}
    else:
        controller = dict(name="pid", grid=dict(kp_n_per_m=[1000.0 + 500.0 * i for i in range(n_runs)]))
        settings = {}
    sweep = parse_sweep(dict(name="bench", experiments=[experiment], operating_points=[0],
                             experiment=settings, controllers=[controller]))
    out: dict[str, Any] = dict(experiment=experiment, n_runs=n_runs, workers=workers)
    with tempfile.TemporaryDirectory() as tmp:
        for n in (1, workers):
            s = run_sweep(sweep, workers=n, out_dir=Path(tmp) / f"w{n}", progress=progress)
            if s.failed:
                raise RuntimeError(f"{s.failed} benchmark runs failed; see {s.results_path}")
            out[f"wall_s_{n}"] = s.wall_s
            out[f"runs_per_s_{n}"] = n_runs / s.wall_s
    out["speedup"] = out[f"runs_per_s_{workers}"] / out["runs_per_s_1"]
    return out
