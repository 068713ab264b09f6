"""§2.2.4's tracking targets as tests: a sine over most of the stroke (centre-large, 15.4 mm
amplitude) at 2 Hz with 2-5 mm RMSE at minimum (under 1 mm ideally), and at 5 Hz within 10 %.

Measured (ideal plant, 3 s runs, RMSE over the second half): 2 Hz PID 2.37 mm, impedance
k = 10 kN/m 0.58 mm; 5 Hz impedance 1.52 mm (9.9 %), LQT Q = 1e9 1.60 mm (10.4 %), PID
(default gains) 10.9 mm (71 %), MPC v1 K_max 30 kN/m additive 6.9 mm (45 %): only the
model-based benchmarks reach the 5 Hz target, and only just (docs/fidelity.md).
"""

from __future__ import annotations

import pytest

from pneuarm.experiments.registry import prepare_experiment

AMPLITUDE_MM = 15.4  # centre-large: 35 % of the 44 mm usable range


def _rmse_mm(controller: str, freq_hz: float, **params) -> float:
    overrides = {f"controller.{k}": v for k, v in params.items()}
    overrides.update({"experiment.freq_hz": freq_hz, "experiment.duration_s": 3.0})
    m = prepare_experiment("sine", controller, overrides, "centre-large")(None).metrics
    assert m["valid"]  # not an oscillating run (nRMSvE bound, §4.3.2)
    return m["rmse_mm"]


def test_2hz_sine_meets_the_minimum_target_with_pid_and_the_ideal_one_with_impedance():
    assert _rmse_mm("pid", 2.0) < 5.0
    assert _rmse_mm("impedance", 2.0, stiffness_n_per_m=10000.0) < 1.0


def test_5hz_sine_within_ten_percent_with_the_compensated_impedance_law():
    assert _rmse_mm("impedance", 5.0, stiffness_n_per_m=10000.0) <= 0.10 * AMPLITUDE_MM


def test_amplitude_is_the_operating_points():
    from pneuarm.experiments.operating_points import operating_point
    from pneuarm.params import TestbedParams
    from pneuarm.plants.testbed.plant import RANGE_MARGIN_M

    span_mm = 1e3 * (TestbedParams().actuator.cylinder.stroke_m - 2 * RANGE_MARGIN_M)
    assert operating_point("centre-large").amplitude_frac * span_mm == pytest.approx(AMPLITUDE_MM, abs=0.05)
