"""Figures: labels from the metric and parameter definitions, and the check every figure passes
before it is written (no raw column name, numbers named with their unit, nothing cut off)."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
import pytest  # noqa: E402

from pneuarm.figure import column_label, figure_problems, save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _figure(xlabel="stiffness bound (N/m)", ylabel="RMS tracking error (mm)", title="a title"):
    fig, ax = plt.subplots(figsize=(4, 3), dpi=80)
    ax.plot([1, 2, 3], [3, 1, 2], label="mpc-v1")
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.legend()
    fig.tight_layout()
    return fig


def test_the_check_refuses_raw_names_missing_units_and_cut_off_titles(tmp_path):
    assert figure_problems(_figure()) == []
    raw = figure_problems(_figure(ylabel="stiffness_n_per_m"))
    assert any("raw name 'stiffness_n_per_m'" in p for p in raw), raw
    assert any("names no quantity with its unit" in p for p in figure_problems(_figure(xlabel="dominant value")))
    cut = figure_problems(_figure(title="a title far too long for a figure four inches wide, it runs off"))
    assert any("cut off" in p for p in cut), cut
    assert any("no title" in p for p in figure_problems(_figure(title="")))
    with pytest.raises(ValueError, match=r"figure .*bad.png.: .*text .x_ref \(m\). shows the raw name"):
        save_figure(_figure(xlabel="x_ref (m)"), tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()  # nothing flawed is written
    assert save_figure(_figure(), tmp_path / "sub" / "good.png").stat().st_size > 1000


def test_every_figure_is_written_through_the_check():
    """No module writes an image past ``save_figure`` (so none can show a raw column name)."""
    writers = [str(p.relative_to(ROOT)) for p in (ROOT / "pneuarm").rglob("*.py")
               if re.search(r"\.savefig\(", p.read_text()) and p.name != "figure.py"]
    assert writers == []


ROWS = [  # a sweep's rows: two MPCs over K_max and the impedance controller over k
    dict(run_id=f"{c}-{k}-{f}", config_id=f"{c}-{k}-{f}-{d}", controller=c, status="ok", experiment=e,
         operating_point=1, dominant=dom, dominant_value=k, nrmsve=1.0,
         **{"param.friction": f, "param.dual_mode": d},
         rmse_mm=1.0 / k ** 0.3 + 0.01 * i, stiffness_n_per_m=k ** 0.8 + 10 * i)
    for i, (c, dom) in enumerate((("mpc-v1", "k_max_n_per_m"), ("mpc-v2", "k_max_n_per_m"),
                                  ("impedance", "stiffness_n_per_m")))
    for k in (1000.0, 3000.0, 8000.0, 30000.0) for f in ("none", "additive") for d in (False, True)
    for e in ("sine", "impedance")]


def test_axis_labels_come_from_the_parameter_and_metric_definitions():
    assert column_label("dominant_value", ROWS) == (
        "target stiffness k of impedance or stiffness bound K_max of mpc-v1, mpc-v2 (N/m)")
    assert column_label("stiffness_n_per_m") == "fitted stiffness K (N/m)"  # the metric, not the parameter
    assert column_label("rmse_mm") == "RMS tracking error, sine test (mm)"
    assert column_label("dominant_value", [r for r in ROWS if r["controller"] == "mpc-v1"]) == (
        "stiffness bound K_max (N/m)")
    lqt = [dict(controller="lqt", dominant="q_position")]
    assert column_label("dominant_value", lqt) == "position weight Q (1/m²)"  # LQTParams' unit
    assert column_label("hold_time_s") == "hold time (s)"  # any other column: words and unit


def test_the_sweep_figures_pass_the_check(tmp_path):
    from pneuarm.study.figures_benchmarks import fig32
    from pneuarm.study.plots import plot

    path = tmp_path / "results.parquet"
    pq.write_table(pa.Table.from_pylist(ROWS), path)
    plot(path, "dominant_value", "stiffness_n_per_m", tmp_path / "fig50.png", log_x=True, log_y=True,
         group_by=("friction", "dual_mode"), title="Fig. 50: fitted stiffness vs bound")
    plot(path, "rmse_mm", "stiffness_n_per_m", tmp_path / "fig46.png", log_y=True)  # its own title
    tuning = [dict(r, controller=c, dominant=d, dominant_value=r["dominant_value"] * (1e5 if c == "lqt" else 1))
              for r in ROWS if r["controller"] == "impedance" and r["experiment"] == "sine"
              for c, d in (("pid", "kp_n_per_m"), ("lqt", "q_position"), ("impedance", "stiffness_n_per_m"),
                           ("smc", "lambda_per_s"))]
    pq.write_table(pa.Table.from_pylist(tuning), tmp_path / "tuning.parquet")
    fig32(tmp_path / "tuning.parquet", tmp_path / "fig32.png")
    assert all((tmp_path / f).stat().st_size > 10_000 for f in ("fig50.png", "fig46.png", "fig32.png"))


def test_the_study_figures_pass_the_check(tmp_path):
    from pneuarm.experiments.spectral import FrequencyResponse
    from pneuarm.study.arm_models import ArmModelsParams, CaseResult, Record, cases
    from pneuarm.study.arm_models import figure as arm_figure
    from pneuarm.study.fidelity import FIGURE_PANELS
    from pneuarm.study.fidelity import figure as fidelity_figure
    from pneuarm.study.generic_plant import GenericResult, plot_comparison

    effects = ("ideal", "hardware preset", "position sensor + differentiated velocity")
    cell = dict(metrics=dict(bandwidth_hz=5.0, rmse_mm=0.6, theta13_deg=1.0, free_theta13_deg=0.5))
    fidelity_figure({row: {e: cell for e in effects} for row, *_ in FIGURE_PANELS}, tmp_path / "ablation.png")
    t = np.linspace(0.0, 4.0, 400)
    run = GenericResult(t, np.sin(t), np.sin(t) + 0.01, t, t, 1.0, 2.0)
    plot_comparison({200.0: {"none": run, "additive": run}, 5.0: {"none": run}}, tmp_path / "generic.png")
    sp = ArmModelsParams()
    f = np.linspace(0.2, 15.0, 60)
    h = 1e-3 / (1 + 1j * f)
    resp = {(i, k): FrequencyResponse(f, h, np.ones_like(f), np.ones_like(f)) for i in range(2) for k in range(2)}
    rec = Record(t, np.stack([np.sin(t), np.cos(t)], axis=1), np.zeros((len(t), 2)), np.zeros(2))
    for case in ("both", "free35"):
        res = CaseResult(cases(sp)[case], {"full": rec, "simplified": rec}, {"full": resp, "simplified": resp},
                         f, {"full": np.tile(h[:, None, None], (1, 2, 2))},
                         {"lock_in": {m: {"db": -60.0, "phase_deg": 10.0} for m in ("full", "simplified")}})
        arm_figure(res, sp, tmp_path / f"arm_{case}.png")
    assert len(list(tmp_path.glob("*.png"))) == 4
