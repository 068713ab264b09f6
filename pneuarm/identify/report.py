"""What ``pneuarm identify`` writes: params.toml, report.json and plots of log against replay.

``params.toml`` holds the determined values under the keys of the plant the cylinder belongs to
(``pneuarm.identify.target``), as TOML tables a scenario file can take as they are (after its
``[plant]`` table) and one ``--set KEY=VALUE`` per value (listed in its header and in the
report). The fit's dead volumes are the chambers' totals (tubing included) and its delay whole
substeps; they are written as the tube of that delay (``tube_length_m`` = delay x substep x the
speed of sound, which the kernel rounds back to the same substeps) and the dead volumes less
that tube's volume (its bore narrowed if the tube would hold more than half a chamber's total).
Undetermined parameters are not written: they keep their base values.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.figure import save_figure
from pneuarm.identify.estimate import Estimate
from pneuarm.identify.fit import SPECS
from pneuarm.identify.target import FIELDS

TUBE_SHARE_MAX = 0.5  # assumed: a tube holds at most half of the smaller chamber's total dead volume


def tube_split(est: Estimate) -> dict[str, float]:
    """The tube and chamber dead volumes that give the fitted totals and delay (plant fields)."""
    cyl, gas, target = est.target.actuator.cylinder, est.target.actuator.gas, est.target
    out: dict[str, float] = {}
    length, bore = cyl.tube_length_m, cyl.tube_bore_m
    if "delay" not in est.undetermined:
        length = est.values["delay"] * target.substep_s * math.sqrt(gas.k * gas.r_j_per_kg_k * gas.t_supply_k)
        out["tube_length_m"] = length
    v_a, v_b = est.values["v_dead_a"], est.values["v_dead_b"]
    tube = math.pi / 4.0 * bore**2 * length
    if tube > TUBE_SHARE_MAX * min(v_a, v_b):
        bore = math.sqrt(TUBE_SHARE_MAX * min(v_a, v_b) / (math.pi / 4.0 * length))
        tube = math.pi / 4.0 * bore**2 * length
        out["tube_bore_m"] = bore
    if out or "v_dead_a" in est.fitted or "v_dead_b" in est.fitted:  # totals kept with the new tube
        out["dead_volume_cap_m3"] = v_a - tube
        out["dead_volume_rod_m3"] = v_b - tube
    return out


def written(est: Estimate) -> dict[str, float]:
    """Settable key -> value of everything the identification determined."""
    t = est.target
    out: dict[str, float] = {}
    for name in est.fitted:
        if name in ("v_dead_a", "v_dead_b"):
            continue
        value = est.values[name]
        out[t.key(name)] = max(value, 0.0) if name == "droop" else value
    prefix = t.prefix["cylinder"]
    for field_, value in tube_split(est).items():
        out[f"{prefix}.{field_}"] = value
    return out


def params_toml(est: Estimate, source: str) -> str:
    """The text of params.toml (tables by key prefix, a --set line per value in the header)."""
    values = written(est)
    lines = [f"# pneuarm identify: {est.target.plant} cylinder {est.target.axis!r} from {source}",
             "# determined values only (the rest keep their base values); as --set arguments:"]
    lines += [f"#   --set {k}={v:.6g}" for k, v in values.items()]
    note = est.target.sharing_note()
    if note:
        lines.append(f"# note: {note}")
    tables: dict[str, list[str]] = {}
    for key, value in values.items():
        table, field_ = key.rsplit(".", 1)
        tables.setdefault(table, []).append(f"{field_} = {value:.6g}")
    for table, rows in tables.items():
        lines += ["", f"[{table}]", *rows]
    return "\n".join(lines) + "\n"


def report_doc(est: Estimate, source: str) -> dict[str, Any]:
    """report.json: values with uncertainties, correlation, residuals, validation, flow map."""
    t = est.target
    params = {}
    for name in list(SPECS) + ["delay"]:
        if name == "mass" and not t.mass_key:
            continue
        entry: dict[str, Any] = {"value": est.values[name], "base": est.base[name],
                                 "unit": "substeps" if name == "delay" else SPECS[name].unit,
                                 "determined": name not in est.undetermined}
        if name in est.fitted:
            entry.update(sd=est.sd[name], relative_sd=est.rel_sd[name])
        if name in est.undetermined:
            entry["why"] = est.undetermined[name]
        if name == "delay":
            entry["seconds"] = est.values[name] * t.substep_s
            entry["cost_profile"] = {str(k): v for k, v in est.delay_profile.items()}
        entry["key"] = t.key(name) if name in FIELDS or name == "mass" else ""
        params[name] = entry
    names, corr = est.correlation
    return {
        "log": source, "plant": t.plant, "axis": t.axis, "groups": list(est.groups),
        "holdout_from_s": est.holdout_from_s, "parameters": params,
        "note": "dead volumes are the chambers' totals (tubing included); the delay is the valve-to-chamber "
                "transport delay in physics substeps",
        "written": written(est), "set_args": [f"{k}={v:.6g}" for k, v in written(est).items()],
        "undetermined": est.undetermined,
        "correlation": {"names": names, "matrix": np.round(corr, 4).tolist()},
        "sensor_offsets_pa": est.offsets_pa,
        "residual_rms": est.rms, "channel_weights": est.sigma, "noise_estimate": est.noise,
        "validation_error": {ch: est.rms["holdout"][ch] for ch in est.rms["holdout"]},
        "flow_area_map": est.flow_map, "evaluations": est.evaluations, "wall_s": est.wall_s,
        "sharing": t.sharing_note(), "notes": est.notes,
    }


def write_report(est: Estimate, log, out_dir: str | Path) -> list[Path]:
    """params.toml, report.json and the plots in ``out_dir`` (created); the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    p1 = out / "params.toml"
    p1.write_text(params_toml(est, log.source))
    p2 = out / "report.json"
    p2.write_text(json.dumps(_jsonable(report_doc(est, log.source)), indent=2) + "\n")
    return [p1, p2, *plot_fit(est, log, out)]


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def plot_fit(est: Estimate, log, out: Path) -> list[Path]:
    """fit_signals.png (the whole log), fit_steps.png (the first clamped steps), and
    flow_area_map.png (if the valve was fitted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, sim = log["t_s"], est.simulated
    paths = []
    fig, ax = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    for a, (col, j, scale, label) in zip(ax, (("x_m", 0, 1e3, "position (mm)"),
                                              ("p_a_pa", 1, 1e-5, "chamber A pressure (bar, absolute)"),
                                              ("p_b_pa", 2, 1e-5, "chamber B pressure (bar, absolute)"))):
        a.plot(t, log[col] * scale, lw=0.6, label="log")
        a.plot(t, sim[:, j] * scale, lw=0.6, label="replay (identified)")
        a.set_ylabel(label)
        if math.isfinite(est.holdout_from_s):
            a.axvspan(est.holdout_from_s, t[-1], color="0.9", zorder=0)
    ax[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"{est.target.plant} cylinder {est.target.axis}: log vs replay (grey: held out)".replace("_", " "))
    ax[-1].set_xlabel("time (s)")
    fig.tight_layout()
    paths.append(save_figure(fig, out / "fit_signals.png", dpi=90))
    steps = [(a, b) for a, b, lab in log.segments() if lab.startswith("clamp/step")][:4]
    if steps:
        fig, ax = plt.subplots(1, len(steps), figsize=(3.2 * len(steps), 3.4), squeeze=False,
                               sharey=True)
        for a_, (a, b) in zip(ax[0], steps):
            for col, j in (("p_a_pa", 1), ("p_b_pa", 2)):
                a_.plot(t[a:b], log[col][a:b] * 1e-5, ".", ms=1.5)
                a_.plot(t[a:b], sim[a:b, j] * 1e-5, lw=1)
            a_.set_title(str(log["phase"][a]).replace("_", " "), fontsize=8)
            a_.set_xlabel("time (s)")
        ax[0][0].set_ylabel("pressure (bar, absolute)")
        fig.suptitle("clamped valve steps: log (dots) vs replay (lines)", fontsize=9)
        fig.tight_layout()
        paths.append(save_figure(fig, out / "fit_steps.png", dpi=90))
    if est.flow_map:
        fig, a = plt.subplots(figsize=(5, 3.5))
        op = [e["opening"] for e in est.flow_map]
        a.errorbar(op, [e["factor"] for e in est.flow_map], yerr=[e["factor_sd"] for e in est.flow_map], fmt="o")
        a.axhline(1.0, color="0.5", lw=0.8)
        a.set_xlabel("spool opening (signed fraction of the half range)")
        a.set_ylabel("area over eq. 11's area (-)")
        a.set_title("flow-area map, one fit per clamped step", fontsize=9)
        fig.tight_layout()
        paths.append(save_figure(fig, out / "flow_area_map.png", dpi=90))
    return paths
