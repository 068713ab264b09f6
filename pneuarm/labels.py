"""Readable labels from snake-case names with unit suffixes (plots, recordings, tables).

    label("stiffness_n_per_m")  -> "stiffness (N/m)"
    label("rmse_mm")            -> "RMS tracking error (mm)"
"""

from __future__ import annotations

import math

UNIT_SUFFIXES = {"deg": "deg", "rad": "rad", "mm": "mm", "m": "m", "bar": "bar", "pa": "Pa",
                 "v": "V", "n": "N", "nm": "N m", "g_per_s": "g/s", "us": "µs", "s": "s",
                 "hz": "Hz", "kg": "kg", "db": "dB", "n_per_m": "N/m", "ns_per_m": "N s/m",
                 "nm_per_rad": "N m/rad", "m_per_s": "m/s", "rad_per_s": "rad/s",
                 "kg_m2": "kg m²", "pct": "%"}
"""Name suffixes and the units they stand for."""

QUANTITIES = {
    "rmse": "RMS tracking error", "nrmsve": "normalised RMS velocity error nRMSvE",
    "max_abs_error": "largest tracking error", "stiffness": "stiffness", "damping": "damping",
    "mass": "apparent mass", "bandwidth": "position bandwidth",
    "max_interaction_force": "peak interaction force", "interaction_force": "interaction force",
    "overshoot": "overshoot", "settling_time": "settling time",
    "steady_state_error": "steady-state error", "post_release_rmse": "RMS error after release",
    "max_perturbation": "largest perturbation", "perturbation_stiffness": "stiffness under perturbation",
    "fit_rmse": "fit RMS error", "fit_range": "fit frequency range",
    "mpc_solve_us_median": "median MPC solve time", "mpc_solve_us_p99": "99th-percentile MPC solve time",
    "k_max": "stiffness bound K_max",
}
"""Metric stems (the name less its unit suffix) with a plainer name."""


def split_unit(name: str) -> tuple[str, str | None]:
    """(stem, unit or None): ``"stiffness_n_per_m"`` -> ``("stiffness", "N/m")``."""
    for suffix in sorted(UNIT_SUFFIXES, key=len, reverse=True):
        if name.endswith("_" + suffix) and len(name) > len(suffix) + 1:
            return name[: -len(suffix) - 1], UNIT_SUFFIXES[suffix]
    return name, None


def label(name: str, dimensionless: str = "-") -> str:
    """"quantity (unit)" for a metric or column name; ``dimensionless`` when it has no unit."""
    if name in QUANTITIES:
        return f"{QUANTITIES[name]} ({dimensionless})"
    stem, unit = split_unit(name)
    quantity = QUANTITIES.get(stem, stem.replace("_", " "))
    return f"{quantity} ({unit or dimensionless})"


def number(value: float, digits: int = 6) -> str:
    """A float with at most ``digits`` significant digits, still a float literal (``1000.0``)."""
    if not math.isfinite(value):
        return repr(value)
    text = f"{value:.{digits}g}"
    return text if any(c in text for c in ".en") else text + ".0"
