"""Tracking-error measures of a recorded signal (§4.1.2): RMSE, nRMSvE (eq. 22), the second half.

Plain numpy on arrays (a :class:`pneuarm.signals.Trace`'s columns): the plants' scenario
metrics (``pneuarm.plants.<plant>.scenario``) and the benchmark experiments both use them.
"""

from __future__ import annotations

import numpy as np


def paired(a: np.ndarray, b: np.ndarray, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """Two signals as 1-D float arrays of one length (a ``ValueError`` naming them otherwise)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"{names[0]} and {names[1]} must be 1-D of equal length, got "
                         f"{a.shape} and {b.shape}")
    if a.size == 0:
        raise ValueError(f"{names[0]} is empty")
    return a, b


def rmse(x: np.ndarray, r: np.ndarray) -> float:
    """Root-mean-square of x - r."""
    x, r = paired(x, r, ("x", "r"))
    return float(np.sqrt(np.mean((x - r) ** 2)))


def second_half(t: np.ndarray) -> np.ndarray:
    """Boolean mask of the second half of a record in time (§4.1.2: ignore start-up)."""
    t = np.asarray(t, dtype=float)
    return t >= t[0] + 0.5 * (t[-1] - t[0])


def nrmsve(v: np.ndarray, r_dot: np.ndarray, f_norm: float) -> float:
    """Normalised RMS velocity error, §4.1.2 eq. 22: sqrt(mean((v - r_dot)^2)) / F_norm.

    For the 1 Hz sine the thesis takes F_norm = A_ref (eqs. 23-24), so the value has units of
    1/s and does not depend on the length unit. Compare with ``pneuarm.experiments.metrics.NRMSVE_BOUND``.
    """
    if not f_norm > 0:
        raise ValueError(f"f_norm = {f_norm!r}: must be > 0 (the reference amplitude)")
    v, r_dot = paired(v, r_dot, ("v", "r_dot"))
    return float(np.sqrt(np.mean((v - r_dot) ** 2)) / f_norm)
