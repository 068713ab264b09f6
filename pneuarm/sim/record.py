"""Recordings: a Trace to Rerun (.rrd, headless) and to Parquet, for every plant.

Each plant describes what to show in an ``EntityTable`` (``plant.recording``): time series of
Trace columns, 3-D boxes that follow columns, line strips through the plant's frame sites,
points. The recorder adds each axis controller's predicted horizon (MPC plans at 10 Hz, active
constraints, band) and pushes as arrows. Everything is logged column-wise with
``send_columns`` (one call per entity for the whole run), so recording costs a small fraction
of the simulation.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "sim_time"

PLAN_HZ = 10.0


@dataclass(frozen=True)
class EntityTable:
    """What a plant's recording shows (see module docstring); entity paths are Rerun's."""

    app_id: str
    view: str  # origin of the 3-D view
    view_name: str
    series: dict[str, tuple[tuple[str, ...], tuple[str, ...], float]]
    """entity -> (trace columns, series names, scale to display units)"""
    tabs: dict[str, int] = field(default_factory=dict)
    """tab name -> number of consecutive ``series`` entities in it (empty: one grid)"""
    static_boxes: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], tuple[int, int, int]]] = field(default_factory=dict)
    """entity -> (centre, half sizes, colour)"""
    boxes: dict[str, tuple[tuple, tuple[float, float, float], tuple[int, int, int]]] = field(default_factory=dict)
    """entity -> (per axis (trace column or None, offset), half sizes, colour): a moving box"""
    box_stride: int = 10
    strips: dict[str, tuple[tuple[str, ...], tuple[int, int, int]]] = field(default_factory=dict)
    """entity -> (frame sites the strip runs through, colour), at the trace's frame rate"""
    points: dict[str, tuple[tuple[str, str, str], float, tuple[int, int, int]]] = field(default_factory=dict)
    """entity -> (x, y, z trace columns, radius, colour), at the frame rate"""
    pushes: str = ""  # entity of the push arrows at the frame sites ``push_<link>`` ("" = none)
    side_by_side: bool = True  # 3-D view beside the plots (else above the MPC plans)


def open_recording(app_id: str, path: Path) -> rr.RecordingStream:
    """A recording stream writing to ``path`` (headless; nothing is spawned)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(app_id)
    rec.save(str(path))
    return rec


def log_series(rec: rr.RecordingStream, entity: str, t: np.ndarray, values: np.ndarray,
               names: tuple[str, ...]) -> None:
    """A (n,) or (n, k) block of scalars on the simulation timeline."""
    values = np.asarray(values, float)
    rec.log(entity, rr.SeriesLines(names=list(names)), static=True)
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.Scalars.columns(scalars=values))


def log_series_table(rec: rr.RecordingStream, trace, table: dict, name_from_path: bool = False) -> list:
    """Log every entity of ``table`` (entity -> (columns, series names, scale)) from ``trace``;
    returns a time-series view per entity for the blueprint."""
    views = []
    for entity, (cols, names, scale) in table.items():
        block = np.stack([trace[c] for c in cols], axis=1) * scale
        log_series(rec, entity, trace["t"], block, names)
        views.append(rrb.TimeSeriesView(origin=entity, name=entity.split("/")[-1] if name_from_path else entity))
    return views


def write_rerun(trace, plant, path: Path) -> Path:
    """Write a run of ``plant`` (its ``recording`` table) to ``path``."""
    table: EntityTable = plant.recording
    rec = open_recording(table.app_id, path)
    views = log_series_table(rec, trace, table.series, name_from_path=bool(table.tabs))
    _log_3d(rec, trace, table)
    plan_views = _log_plans(rec, trace, [ax.unit for ax in plant.axes])
    view3d = rrb.Spatial3DView(origin=table.view, name=table.view_name)
    if table.tabs:
        grids, k = [], 0
        for name, count in table.tabs.items():
            grids.append(rrb.Grid(*views[k:k + count], name=name))
            k += count
        plots = rrb.Tabs(*grids)
    else:
        plots = rrb.Grid(*views)
    if plan_views or not table.side_by_side:
        layout = rrb.Horizontal(rrb.Vertical(view3d, *plan_views), plots, column_shares=[2, 3])
    else:
        layout = rrb.Horizontal(view3d, plots)
    rec.send_blueprint(rrb.Blueprint(layout, collapse_panels=True))
    rec.flush()
    rec.disconnect()
    return Path(path)


def _log_3d(rec: rr.RecordingStream, trace, table: EntityTable) -> None:
    for entity, (centre, half, color) in table.static_boxes.items():
        rec.log(entity, rr.Boxes3D(centers=[centre], half_sizes=[half], colors=[color]), static=True)
    t = trace["t"]
    idx = slice(None, None, table.box_stride)
    ts = t[idx]
    for entity, (axes, half, color) in table.boxes.items():
        rec.log(entity, rr.Boxes3D(half_sizes=[half], colors=[color]), static=True)
        pos = np.stack([(trace[col][idx] if col else np.zeros_like(ts)) + off for col, off in axes], axis=1)
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=ts)],
                         columns=rr.Transform3D.columns(translation=pos))
    if not len(trace.frame_t):
        return
    site = {name: k for k, name in enumerate(trace.frame_sites)}
    tf = trace.frame_t
    times = [rr.TimeColumn(TIMELINE, duration=tf)]
    ones = [1] * len(tf)
    for entity, (sites, color) in table.strips.items():
        rec.log(entity, rr.LineStrips3D([], colors=[color], radii=[0.006]), static=True)
        strips = list(trace.frames[:, [site[s] for s in sites]])
        rec.send_columns(entity, indexes=times,
                         columns=rr.LineStrips3D.columns(strips=strips).partition(ones))
    if table.pushes:  # pushes as arrows at their sites (1 cm per N)
        pushes = [ev for ev in trace.events if hasattr(ev, "force_n")]
        origins, vectors, counts = [], [], []
        for k, tk in enumerate(tf):
            n = 0
            for push in pushes:
                s = push.magnitude(float(tk))
                if s > 0:
                    origins.append(trace.frames[k, site[f"push_{push.link}"]])
                    vectors.append(0.01 * s * np.asarray(push.force_n))
                    n += 1
            counts.append(n)
        rec.log(table.pushes, rr.Arrows3D(vectors=np.zeros((0, 3)), colors=[(220, 40, 40)]), static=True)
        if origins:
            rec.send_columns(table.pushes, indexes=times,
                             columns=rr.Arrows3D.columns(origins=np.array(origins),
                                                         vectors=np.array(vectors)).partition(counts))
    i = np.clip(np.round(tf / trace.dt_s).astype(int) - 1, 0, len(trace["t"]) - 1)
    for entity, (cols, radius, color) in table.points.items():
        pos = np.stack([trace[c][i] for c in cols], axis=1)
        rec.log(entity, rr.Points3D(np.zeros((0, 3)), radii=[radius], colors=[color]), static=True)
        rec.send_columns(entity, indexes=times, columns=rr.Points3D.columns(positions=pos).partition(ones))


def _log_plans(rec: rr.RecordingStream, trace, units: list[str]) -> list:
    """Each axis MPC's predicted position over its horizon (10 Hz) and its active constraints."""
    views = []
    for j, axis in enumerate(trace.axes):
        diags = trace.diagnostics[j]
        if not diags or "plan_x_m" not in diags[0]:
            continue
        base = f"mpc/{axis}"
        ts = np.array([d["t"] for d in diags])
        active = {k for d in diags for k in d if k.startswith("active_")}
        cols = sorted(active) + ["slack"]
        block = np.array([[float(d.get(k, 0.0)) for k in sorted(active)]
                          + [float(d.get("infeasible", False))] for d in diags])
        log_series(rec, f"{base}/active", ts, block, tuple(c.removeprefix("active_") for c in cols))
        rad = units[j] == "rad"
        log_series(rec, f"{base}/band_nm" if rad else f"{base}/band_n", ts,
                   np.stack([[d["f_band_n"], d["u_mpc_n"]] for d in diags]), ("|Z_max e|", "τ_d"))
        log_series(rec, f"{base}/solve_us", ts, np.array([d["solve_us"] for d in diags]), ("solve",))
        stride = max(int(round(1.0 / (PLAN_HZ * (ts[1] - ts[0])))) if len(ts) > 1 else 1, 1)
        for d in diags[::stride]:
            rec.set_time(TIMELINE, duration=float(d["t"]))
            plan = np.stack([d["plan_t_s"], np.degrees(d["plan_x_m"]) if rad else 1e3 * np.asarray(d["plan_x_m"])], axis=1)
            rec.log(f"{base}/plan", rr.LineStrips2D([plan], radii=[0.05]))
        rec.reset_time()
        unit = "deg" if rad else "mm"
        views.append(rrb.Spatial2DView(origin=f"{base}/plan", name=f"{axis} MPC horizon ({unit} vs s)"))
    return views


def rrd_entity_rows(path: Path) -> dict[str, int]:
    """Rows logged per entity in an .rrd file (for tests and inspection)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = defaultdict(int)
    for chunk in RrdReader(str(path)).stream():
        rows[str(chunk.entity_path)] += chunk.num_rows
    return dict(rows)


def write_parquet(columns: dict[str, np.ndarray], path: Path, metadata: dict[str, str] | None = None) -> Path:
    """Write equal-length columns to a Parquet file atomically (temp file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.table({k: np.asarray(v) for k, v in columns.items()})
    if metadata:
        table = table.replace_schema_metadata({k: str(v) for k, v in metadata.items()})
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path
