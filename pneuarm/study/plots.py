"""Combination plots (App. A.4.5, Figs. 34-38): one metric against another across a sweep.

Each point is one controller configuration at one operating point: the metrics of its runs in
different experiments (e.g. ``rmse_mm`` from the sine test, ``stiffness_n_per_m`` from the
impedance test) are joined on the configuration, so the plot is parametric in the tuning
parameter. Configurations whose nRMSvE exceeds the validity bound are dropped (§4.3.2), each
controller gets one colour, and its convex hull is shaded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pneuarm.experiments.metrics import NRMSVE_BOUND
from pneuarm.figure import column_label, save_figure
from pneuarm.params import nearest


def combination_points(rows: list[dict], x: str, y: str, nrmsve_bound: float | None = NRMSVE_BOUND,
                       group_by: tuple[str, ...] = ()) -> dict[str, dict[str, np.ndarray]]:
    """Per controller: x, y and the dominant-parameter value of every valid configuration.

    Parameters
    ----------
    rows : the sweep table as a list of row dicts (``pyarrow.Table.to_pylist()``).
    x, y : metric column names.
    nrmsve_bound : drop configurations whose ``nrmsve`` (from any of its runs) exceeds it;
        None keeps them all.
    group_by : controller parameters that split a controller into groups (e.g.
        ``("friction", "dual_mode")``): the group is named ``controller name=value ...`` over
        the parameters the configuration has.
    """
    configs: dict[str, dict] = {}
    for r in rows:
        if r.get("status") != "ok":
            continue
        c = configs.setdefault(r["config_id"], {"controller": r["controller"],
                                               "dominant": r.get("dominant_value")})
        for k, v in r.items():
            if v is not None and k not in c:
                c[k] = v
        if r.get("nrmsve") is not None:
            c["nrmsve"] = max(c.get("nrmsve", -np.inf), r["nrmsve"])
    if not configs:
        failed = sum(r.get("status") == "failed" for r in rows)
        raise ValueError(f"no successful run to plot metric {x!r} or {y!r} from: the rows "
                         f"selected ({len(rows)}, {failed} failed) have no status 'ok'")
    known = set().union(*(c.keys() for c in configs.values()))
    for name in (x, y):
        if name not in known:
            raise ValueError(f"metric {name!r} is not in the results; known: "
                             f"{sorted(k for k in known if not k.startswith('param.'))}")
    for name in (x, y):
        bad = next((c[name] for c in configs.values() if c.get(name) is not None
                    and (isinstance(c[name], bool) or not isinstance(c[name], int | float))), None)
        if bad is not None:
            raise ValueError(f"metric {name!r} is not numeric (e.g. {bad!r})")
    out: dict[str, dict[str, list]] = {}
    for c in configs.values():
        if nrmsve_bound is not None and c.get("nrmsve", -np.inf) > nrmsve_bound:
            continue
        xv, yv = c.get(x), c.get(y)
        if xv is None or yv is None or not (np.isfinite(xv) and np.isfinite(yv)):
            continue
        name = ", ".join([c["controller"]] + [group_name(k, c[f"param.{k}"]) for k in group_by
                                              if c.get(f"param.{k}") is not None])
        d = out.setdefault(name, {"x": [], "y": [], "dominant": []})
        d["x"].append(float(xv))
        d["y"].append(float(yv))
        d["dominant"].append(np.nan if c["dominant"] is None else float(c["dominant"]))
    return {k: {kk: np.asarray(vv) for kk, vv in v.items()} for k, v in sorted(out.items())}


def group_name(param: str, value) -> str:
    """A group's name in a legend: ``dual_mode=True`` -> "dual mode on", ``friction=none`` ->
    "friction none"."""
    words = param.replace("_", " ")
    if isinstance(value, bool):
        return f"{words} {'on' if value else 'off'}"
    return f"{words} {value}"


REQUIRED_COLUMNS = ("config_id", "controller", "status")


def read_rows(path: str | Path) -> list[dict]:
    """The rows of a sweep results file, checked to be one (errors name the file)."""
    import pyarrow as pa

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"results file {str(path)!r}: no such file")
    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError) as exc:
        raise ValueError(f"results file {str(path)!r} is not a Parquet table "
                         f"({type(exc).__name__})") from None
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        raise ValueError(f"results file {str(path)!r}: no column {missing[0]!r}; not a pneuarm "
                         "sweep results file (pneuarm sweep writes them)")
    return table.to_pylist()


def select_rows(rows: list[dict], controllers: tuple[str, ...] = (),
                operating_points: tuple[int, ...] = ()) -> list[dict]:
    """The rows of the given controllers and operating points (all if empty).

    A controller or operating point that no row has is a ``ValueError`` naming it and listing
    those the rows have (a typo would otherwise plot nothing, or less than asked).
    """
    for key, wanted, flag in (("controller", controllers, "controller"),
                              ("operating_point", operating_points, "operating point")):
        present = {r.get(key) for r in rows} - {None}
        missing = [w for w in wanted if w not in present]
        if missing:
            raise ValueError(f"no rows match {flag} {missing[0]!r}; the results have "
                             f"{flag}s: {', '.join(map(str, sorted(present))) or 'none'}"
                             f"{nearest(str(missing[0]), map(str, present))}")
    return [r for r in rows if (not controllers or r["controller"] in controllers)
            and (not operating_points or r.get("operating_point") in operating_points)]


def hull_polygon(xs: np.ndarray, ys: np.ndarray, log_y: bool = False) -> np.ndarray | None:
    """Vertices of the convex hull of the points (None if fewer than 3 non-collinear points)."""
    from scipy.spatial import ConvexHull, QhullError

    pts = np.column_stack([xs, np.log10(ys) if log_y else ys])
    if len(np.unique(pts, axis=0)) < 3:
        return None
    try:
        hull = ConvexHull(pts)
    except QhullError:
        return None
    poly = pts[hull.vertices]
    if log_y:
        poly[:, 1] = 10 ** poly[:, 1]
    return poly


def plot(results_path: str | Path | list[str | Path], x: str, y: str, out_png: str | Path,
         nrmsve_bound: float | None = NRMSVE_BOUND, log_y: bool = False,
         title: str | None = None, group_by: tuple[str, ...] = (), log_x: bool = False,
         controllers: tuple[str, ...] = (), operating_points: tuple[int, ...] = ()) -> Path:
    """Write a combination plot of metric ``y`` against metric ``x`` (App. A.4.5) as a PNG.

    ``results_path`` may list several results files (e.g. a benchmark sweep and an MPC sweep);
    their rows are pooled. ``group_by`` splits controllers by parameters (see
    :func:`combination_points`); ``controllers`` and ``operating_points``, if given, keep only
    those controllers and operating-point indices.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = results_path if isinstance(results_path, list | tuple) else [results_path]
    rows = select_rows([row for path in paths for row in read_rows(path)], controllers,
                       operating_points)
    groups = combination_points(rows, x, y, nrmsve_bound, tuple(group_by))
    if not groups:
        raise ValueError(f"no valid configurations with both {x!r} and {y!r} in {str(results_path)!r}")
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=120)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, d) in enumerate(groups.items()):
        colour = colours[i % len(colours)]
        poly = hull_polygon(d["x"], d["y"], log_y)
        if poly is not None:
            ax.fill(poly[:, 0], poly[:, 1], color=colour, alpha=0.18, lw=0)
            ax.plot(np.append(poly[:, 0], poly[0, 0]), np.append(poly[:, 1], poly[0, 1]),
                    color=colour, lw=0.8, alpha=0.6)
        ax.scatter(d["x"], d["y"], s=18, color=colour, label=f"{name} ({len(d['x'])})",
                   edgecolors="none")
    if log_y:
        ax.set_yscale("log")
    if log_x:
        ax.set_xscale("log")
    xlabel, ylabel = column_label(x, rows), column_label(y, rows)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    bound = "all runs" if nrmsve_bound is None else f"runs with nRMSvE <= {nrmsve_bound:g}"
    ax.set_title(title or f"{ylabel.rsplit(' (', 1)[0]} vs {xlabel.rsplit(' (', 1)[0]}", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(title=f"controller (configurations; {bound})", fontsize="small" if len(groups) > 6 else None,
              title_fontsize="small")
    fig.tight_layout()
    return save_figure(fig, out_png)
