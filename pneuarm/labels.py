"""Readable labels from snake-case names with unit suffixes (plots, recordings, tables).

    label("stiffness_n_per_m")  -> "fitted stiffness K (N/m)"     (a metric of ``METRICS``)
    label("hold_time_s")        -> "hold time (s)"                (any other name: unit suffix)
"""

from __future__ import annotations

import math

UNIT_SUFFIXES = {"deg": "deg", "rad": "rad", "mm": "mm", "m": "m", "bar": "bar", "pa": "Pa",
                 "v": "V", "n": "N", "nm": "N m", "g_per_s": "g/s", "us": "µs", "s": "s",
                 "hz": "Hz", "kg": "kg", "db": "dB", "n_per_m": "N/m", "ns_per_m": "N s/m",
                 "nm_per_rad": "N m/rad", "nms_per_rad": "N m s/rad", "m_per_s": "m/s", "rad_per_s": "rad/s",
                 "kg_m2": "kg m²", "kgm2": "kg m²", "pct": "%"}
"""Name suffixes and the units they stand for."""

METRICS: dict[str, tuple[str, str]] = {
    # the sine test (pneuarm.experiments.sine)
    "rmse_mm": ("RMS tracking error, sine test", "mm"),
    "nrmsve": ("normalised RMS velocity error nRMSvE", "-"),
    "max_error_mm": ("largest tracking error, sine test", "mm"),
    "max_abs_error_mm": ("largest tracking error", "mm"),
    "pressure_stiffness_n_per_m": ("pneumatic stiffness from the pressures (eq. 30)", "N/m"),
    # the bandwidth test
    "bandwidth_hz": ("position bandwidth (±3 dB)", "Hz"),
    "chirp_rmse_mm": ("RMS tracking error, bandwidth chirp", "mm"),
    "chirp_mean_coherence": ("mean coherence, bandwidth chirp", "-"),
    # the impedance test (K + Bs + Ms² fit)
    "stiffness_n_per_m": ("fitted stiffness K", "N/m"),
    "damping_ns_per_m": ("fitted damping B", "N s/m"),
    "mass_kg": ("fitted apparent mass M", "kg"),
    "fit_range_hz": ("upper end of the impedance fit range", "Hz"),
    "fit_range_lo_hz": ("lower end of the impedance fit range", "Hz"),
    "fit_rmse_db": ("RMS error of the impedance fit", "dB"),
    "impedance_wn_rad_s": ("natural frequency of the fitted impedance", "rad/s"),
    "impedance_zeta": ("damping ratio of the fitted impedance", "-"),
    # the disturbance and release test
    "interaction_force_n": ("interaction force while held", "N"),
    "max_interaction_force_n": ("peak interaction force", "N"),
    "max_perturbation_mm": ("largest perturbation", "mm"),
    "perturbation_stiffness_n_per_m": ("stiffness under perturbation (release test)", "N/m"),
    "hold_displacement_mm": ("displacement while held", "mm"),
    "overshoot_mm": ("overshoot after release", "mm"),
    "settling_time_s": ("settling time after release", "s"),
    "steady_state_error_mm": ("steady-state error after release", "mm"),
    "post_release_rmse_mm": ("RMS tracking error after release", "mm"),
    # controller counters joined to every run
    "mpc_solve_us_median": ("median MPC solve time", "µs"),
    "mpc_solve_us_p99": ("99th-percentile MPC solve time", "µs"),
}
"""Metric name -> (what it is, unit): the one table figures and tables take their labels from."""

PARAMETER_NAMES = {
    "k_max_n_per_m": "stiffness bound K_max", "stiffness_n_per_m": "target stiffness k",
    "kp_n_per_m": "proportional gain K_p", "ki_n_per_m_s": "integral gain K_i",
    "kd_ns_per_m": "derivative gain K_d", "q_position": "position weight Q", "lambda_per_s": "sliding-surface slope λ",
    "target_mass_kg": "target mass m_d", "damping_ns_per_m": "target damping b",
    # the same on a joint (pneuarm.hinge_units)
    "k_max_nm_per_rad": "stiffness bound K_max", "stiffness_nm_per_rad": "target stiffness k",
    "kp_nm_per_rad": "proportional gain K_p", "ki_nm_per_rad_s": "integral gain K_i",
    "kd_nms_per_rad": "derivative gain K_d", "target_mass_kgm2": "target inertia m_d",
}
"""Controller parameter name -> its name in words (the unit comes from the parameter's own
definition, ``pneuarm.params.param``)."""


def split_unit(name: str) -> tuple[str, str | None]:
    """(stem, unit or None): ``"stiffness_n_per_m"`` -> ``("stiffness", "N/m")``."""
    for suffix in sorted(UNIT_SUFFIXES, key=len, reverse=True):
        if name.endswith("_" + suffix) and len(name) > len(suffix) + 1:
            return name[: -len(suffix) - 1], UNIT_SUFFIXES[suffix]
    return name, None


def label(name: str, dimensionless: str = "-") -> str:
    """"quantity (unit)" for a metric (``METRICS``) or any column name with a unit suffix
    (words without underscores); ``dimensionless`` when it has no unit."""
    if name in METRICS:
        quantity, unit = METRICS[name]
        return f"{quantity} ({dimensionless if unit == '-' else unit})"
    stem, unit = split_unit(name)
    return f"{stem.replace('_', ' ')} ({unit or dimensionless})"


def quantity(name: str) -> str:
    """The label of ``name`` without its unit: ``rmse_mm`` -> "RMS tracking error, sine test"."""
    return label(name).rsplit(" (", 1)[0]


def number(value: float, digits: int = 6) -> str:
    """A float with at most ``digits`` significant digits, still a float literal (``1000.0``)."""
    if not math.isfinite(value):
        return repr(value)
    text = f"{value:.{digits}g}"
    return text if any(c in text for c in ".en") else text + ".0"
