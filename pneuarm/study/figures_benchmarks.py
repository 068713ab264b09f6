"""Figures 32 and 34-38 (§4.3.1, §4.3.3) from the benchmark sweeps, as PNGs.

Fig. 32 draws each benchmark's dominant tuning parameter against its 1 Hz sine RMSE, one line
per operating point, with runs over the nRMSvE bound (§4.3.2) marked as crosses. Figs. 34-38
are combination plots with per-controller convex hulls (:func:`pneuarm.study.plots.plot`).

Run ``python -m pneuarm.study.figures_benchmarks`` after
``pneuarm sweep sweeps/benchmarks_tuning.toml --out runs/benchmarks_tuning`` and
``pneuarm sweep sweeps/benchmarks_compliance.toml --out runs/benchmarks_compliance``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pyarrow.parquet as pq

from pneuarm.experiments.metrics import NRMSVE_BOUND
from pneuarm.experiments.operating_points import OPERATING_POINTS
from pneuarm.figure import parameter_label, save_figure
from pneuarm.labels import label
from pneuarm.study.plots import plot

FIG32_CONTROLLERS = ("pid", "lqt", "impedance", "smc")
# (figure, x, y, log_y, title) of the combination plots, axes as in the thesis
COMBINATIONS = (
    ("fig34", "rmse_mm", "stiffness_n_per_m", True, "Fig. 34: fitted stiffness vs 1 Hz RMSE"),
    ("fig35", "rmse_mm", "perturbation_stiffness_n_per_m", True,
     "Fig. 35: perturbation stiffness (release) vs 1 Hz RMSE"),
    ("fig36", "rmse_mm", "interaction_force_n", False,
     "Fig. 36: interaction force (release hold) vs 1 Hz RMSE"),
    ("fig37", "overshoot_mm", "steady_state_error_mm", True,
     "Fig. 37: steady-state error vs overshoot after release"),
    ("fig38", "bandwidth_hz", "stiffness_n_per_m", True,
     "Fig. 38: fitted stiffness vs bandwidth (15 Hz: inside ±3 dB up to 15 Hz)"),
)


def fig32(results: str | Path, out_png: str | Path) -> Path:
    """Dominant parameter vs 1 Hz RMSE per controller (2 x 2 panels), one line per operating point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in pq.read_table(results).to_pylist()
            if r["experiment"] == "sine" and r["status"] == "ok"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), dpi=80)
    colours = plt.get_cmap("tab10").colors
    for ax, controller in zip(axes.flat, FIG32_CONTROLLERS):
        dominant = next((r["dominant"] for r in rows if r["controller"] == controller), "")
        xlabel = parameter_label(controller, dominant)
        for op in OPERATING_POINTS:
            pts = sorted((r["dominant_value"], r["rmse_mm"], r["nrmsve"]) for r in rows
                         if r["controller"] == controller and r["operating_point"] == op.index)
            if not pts:
                continue
            x, y, n = zip(*pts)
            c = colours[op.index % len(colours)]
            ax.plot(x, y, "-o", color=c, ms=3.5, lw=1, label=f"{op.index} {op.name}")
            bad = [(xi, yi) for xi, yi, ni in pts if ni > NRMSVE_BOUND]
            if bad:
                ax.plot(*zip(*bad), "x", color="k", ms=8, mew=1.5)
        ax.set(xscale="log", yscale="log", xlabel=xlabel, ylabel=label("rmse_mm"),
               title=f"{controller}: {xlabel.rsplit(' (', 1)[0]}")
        ax.grid(True, which="both", alpha=0.3)
    axes.flat[0].legend(fontsize="x-small", ncol=2, title=f"operating point (x: nRMSvE > "
                        f"{NRMSVE_BOUND:g})", title_fontsize="x-small")
    fig.suptitle("Fig. 32: dominant tuning parameter vs 1 Hz sine RMSE, ten operating points")
    fig.tight_layout()
    return save_figure(fig, out_png)


def main(argv: list[str] | None = None) -> None:
    """Write docs/figures/benchmarks_fig32*.png and benchmarks_fig34-38*.png."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tuning", default="runs/benchmarks_tuning/results.parquet")
    ap.add_argument("--compliance", default="runs/benchmarks_compliance/results.parquet")
    ap.add_argument("--out-dir", default="docs/figures")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    print(fig32(a.tuning, out / "benchmarks_fig32_tuning_vs_rmse.png"))
    for name, x, y, log_y, title in COMBINATIONS:
        print(plot(a.compliance, x, y, out / f"benchmarks_{name}_{y}_vs_{x}.png", log_y=log_y,
                   title=title, group_by=("form",)))


if __name__ == "__main__":
    main()
