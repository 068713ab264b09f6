"""A pure-Python experiment for exercising and benchmarking the sweep machinery.

A point mass under PD position control tracks a 1 Hz sine at an operating point, integrated by
semi-implicit Euler in plain Python (CPU-bound, no NumPy, deterministic). It needs no simulator,
so tests of resume, failure recording and schedulers run in milliseconds per run, and the
throughput benchmark measures the sweep's parallelism rather than the plant. Use it in a sweep
file as ``experiments = ["pneuarm.study.synthetic:run"]`` with controller parameters ``kp``
(N/m) and ``kd`` (N s/m): ``kp < 0`` raises (a deliberately failing configuration) and
``kd < 0`` makes the loop unstable, so the metrics overflow to NaN (a diverging one).
"""

from __future__ import annotations

import math
from typing import Any

from pneuarm.experiments.metrics import NRMSVE_BOUND
from pneuarm.experiments.operating_points import operating_point

MASS_KG = 1.0  # the point mass
RANGE_M = (0.0, 0.044)  # App. B.2 position range, for the operating point


def run(controller: str, overrides: dict[str, Any], op: int, seed: int) -> dict[str, float]:
    """Track bias + A sin(2 pi t) for ``experiment.n_steps`` steps of ``experiment.dt_s``."""
    kp = float(overrides.get("controller.kp", 1000.0))
    kd = float(overrides.get("controller.kd", 20.0))
    n_steps = int(overrides.get("experiment.n_steps", 20_000))
    dt = float(overrides.get("experiment.dt_s", 1e-3))
    if kp < 0:
        raise ValueError(f"controller.kp = {kp}: must be >= 0")
    if n_steps < 2:
        raise ValueError(f"experiment.n_steps = {n_steps}: must be >= 2")
    p = operating_point(op)
    bias, amp = p.bias(*RANGE_M), p.amplitude(*RANGE_M)
    w = 2.0 * math.pi
    x, v = bias, 0.0
    se = sve = 0.0
    n_half = 0
    for i in range(n_steps):
        t = i * dt
        r = bias + amp * math.sin(w * t)
        r_dot = amp * w * math.cos(w * t)
        f = kp * (r - x) + kd * (r_dot - v)
        v += f / MASS_KG * dt
        x += v * dt
        if i >= n_steps // 2:  # second half (§4.1.2)
            se += (x - r) ** 2
            sve += (v - r_dot) ** 2
            n_half += 1
    rmse = math.sqrt(se / n_half) if math.isfinite(se) else math.nan
    nrmsve = math.sqrt(sve / n_half) / amp if math.isfinite(sve) else math.nan
    return dict(rmse_mm=1e3 * rmse, nrmsve=nrmsve, valid=bool(nrmsve <= NRMSVE_BOUND),
                stiffness_n_per_m=kp, damping_ns_per_m=kd, seed_echo=float(seed % 1000))
