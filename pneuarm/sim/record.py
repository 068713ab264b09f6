"""Recordings: a Trace to Rerun (.rrd, headless) and to Parquet.

Everything is logged column-wise with ``send_columns`` (one call per entity for the whole
run), so recording costs a small fraction of the simulation.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "sim_time"

# entity -> (trace columns, series names, scale to display units)
TESTBED_PLOTS = {
    "position/piston_mm": (("x", "r"), ("x", "reference"), 1e3),
    "pressure/chambers_bar": (("p_a", "p_b"), ("cap (a)", "rod (b)"), 1e-5),
    "valve/voltage_v": (("u_cmd", "u_spool"), ("command", "spool"), 1.0),
    "force/piston_n": (("f_pneu", "f_ref"), ("pressure force", "force reference"), 1.0),
    "force/interaction_n": (("f_interaction",), ("stinger",), 1.0),
    "flow/mass_flow_g_per_s": (("mdot_a", "mdot_b"), ("into a", "into b"), 1e3),
}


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


def write_testbed_rerun(trace, path: Path, *, stride_3d: int = 10) -> Path:
    """Write the testbed trace: time series and a 3-D cart/shaker view (at fast/stride Hz)."""
    rec = open_recording("pneuarm-testbed", path)
    t = trace["t"]
    views = log_series_table(rec, trace, TESTBED_PLOTS)
    # 3-D: the cart moves along x on its rail; the shaker beside it
    rec.log("world/rail", rr.Boxes3D(centers=[[0.15, 0, 0.02]], half_sizes=[[0.25, 0.03, 0.01]],
                                     colors=[[128, 128, 128]]), static=True)
    rec.log("world/cart", rr.Boxes3D(half_sizes=[[0.04, 0.04, 0.03]], colors=[[50, 100, 200]]),
            static=True)
    rec.log("world/shaker", rr.Boxes3D(half_sizes=[[0.03, 0.03, 0.03]], colors=[[70, 70, 70]]),
            static=True)
    idx = slice(None, None, stride_3d)
    ts = t[idx]
    zeros = np.zeros_like(ts)
    cart = np.stack([trace["x"][idx], zeros, zeros + 0.08], axis=1)
    shaker = np.stack([trace["shaker_x"][idx] + 0.2, zeros, zeros + 0.08], axis=1)
    for entity, pos in (("world/cart", cart), ("world/shaker", shaker)):
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=ts)],
                         columns=rr.Transform3D.columns(translation=pos))
    blueprint = rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="world", name="testbed"),
                                             rrb.Grid(*views)), collapse_panels=True)
    rec.send_blueprint(blueprint)
    rec.flush()
    rec.disconnect()
    return Path(path)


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
