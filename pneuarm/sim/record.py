"""Recordings: a Trace to Rerun (.rrd, headless) and to Parquet, for every plant.

Each plant describes what to show in an :class:`~pneuarm.entity_table.EntityTable`
(``plant.recording``): time series of Trace columns (each in a titled view: quantity and unit;
an axis tracked against its reference gets its tracking error beside it), 3-D boxes that follow
columns, line strips through the plant's frame sites, points. A plant with a MuJoCo model is
drawn from the model's own geoms (capsules, cylinders, boxes, spheres), each body moving with
the recorded body poses (:class:`BodyPoses`), seen first through the model's front camera
(:func:`pneuarm.sim.render.view_pose`) above a 10 cm floor grid. The recorder adds each axis
controller's predicted horizons (MPC plans at 10 Hz as time series over the predicted instants,
beside the measured axis), its active constraints (state lanes, logged at their changes, so
zooming out never averages a 0/1 flag), band and solve times (without the run's first solve,
which includes compilation), and pushes and strikes as labelled arrows. The blueprint gives
every logged entity a view, each view one place and something to show
(:func:`blueprint_problems` checks a file). Everything is logged column-wise with
``send_columns`` (one call per entity for the whole run), so recording costs a small fraction
of the simulation. Tested with rerun-sdk 0.47.0.
"""

from __future__ import annotations

import uuid
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import rerun as rr
import rerun.blueprint as rrb

from pneuarm.entity_table import EntityTable
from pneuarm.labels import split_unit

TIMELINE = "sim_time"

PLAN_HZ = 10.0


def view_title(entity: str) -> str:
    """A readable title from an entity path: ``forces/piston1_n`` -> "piston1 (N)"."""
    stem, unit = split_unit(entity.rstrip("/").split("/")[-1])
    return f"{stem.replace('_', ' ')} ({unit})" if unit else stem.replace("_", " ")


def open_recording(app_id: str, path: Path) -> rr.RecordingStream:
    """A recording stream writing to ``path`` (headless; nothing is spawned)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(app_id)
    rec.save(str(path))
    return rec


def log_series(rec: rr.RecordingStream, entity: str, t: np.ndarray, values: np.ndarray,
               names: tuple[str, ...], colors: list | None = None) -> None:
    """A (n,) or (n, k) block of scalars on the simulation timeline."""
    values = np.asarray(values, float)
    style = rr.SeriesLines(names=list(names)) if colors is None else \
        rr.SeriesLines(names=list(names), colors=colors)
    rec.log(entity, style, static=True)
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                     columns=rr.Scalars.columns(scalars=values))


def series_title(entity: str, spec: tuple) -> str:
    """The view title of a ``series`` entry: its own, else one made from the entity."""
    return spec[3] if len(spec) > 3 else view_title(entity)


def error_entity(entity: str) -> str:
    """The tracking-error entity beside a tracked one: ``joints/theta13_deg`` ->
    ``joints/theta13_error_deg``."""
    head, _, leaf = entity.rpartition("/")
    stem, unit = split_unit(leaf)
    suffix = leaf[len(stem) + 1:] if unit else ""
    name = f"{stem}_error" + (f"_{suffix}" if suffix else "")
    return f"{head}/{name}" if head else name


def log_series_table(rec: rr.RecordingStream, trace, table: dict,
                     axes: tuple[str, ...] = ()) -> dict[str, list[rrb.TimeSeriesView]]:
    """Log every entity of ``table`` (entity -> (columns, series names, scale[, title])) from
    ``trace``. Returns per entity its titled views: the plot and, for one of ``axes`` tracked
    against its reference (columns ``<axis>``, ``<axis>_ref``), its tracking error."""
    views = {}
    for entity, spec in table.items():
        cols, names, scale = spec[:3]
        block = np.stack([trace[c] for c in cols], axis=1) * scale
        log_series(rec, entity, trace["t"], block, names)
        title = series_title(entity, spec)
        views[entity] = [rrb.TimeSeriesView(origin=entity, name=title)]
        if len(cols) >= 2 and cols[0] in axes and cols[1] == f"{cols[0]}_ref":
            err = error_entity(entity)
            log_series(rec, err, trace["t"], block[:, 0] - block[:, 1], (f"{names[0]} - reference",))
            unit = title.rpartition(" (")[2] if " (" in title else ""
            name = f"{names[0]} error" + (f" ({unit}" if unit else "")  # short: the panel is narrow
            views[entity].append(rrb.TimeSeriesView(origin=err, name=name))
    return views


def _cell(views: list) -> rrb.TimeSeriesView | rrb.Horizontal:
    """One grid cell: a view, or a plot with its tracking error beside it."""
    return views[0] if len(views) == 1 else rrb.Horizontal(*views)


class BodyPoses:
    """World poses of every body of a plant's MuJoCo model during a run (for the recording):
    ``mj_kinematics`` of the ``qpos`` the run kept at each 3-D frame (``Trace.frame_qpos``,
    gathered in the compiled ticks too; the mocap bodies where they are now), at its times
    ``t`` (``Trace.frame_qpos_t``)."""

    def __init__(self, plant, trace) -> None:
        model = plant.model
        data = mujoco.MjData(model)
        data.mocap_pos[:], data.mocap_quat[:] = plant.data.mocap_pos, plant.data.mocap_quat
        qpos = trace.frame_qpos
        self.t = trace.frame_qpos_t.tolist()
        self.xpos = np.empty((len(qpos), model.nbody, 3))
        self.xquat = np.empty((len(qpos), model.nbody, 4))
        for k, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            self.xpos[k], self.xquat[k] = data.xpos, data.xquat


FLOOR_GRID_M = 0.1  # spacing of the 3-D view's floor grid (z = 0, MuJoCo's floor height)


def eye_controls(plant) -> rrb.archetypes.EyeControls3D | None:
    """The 3-D view's first camera: the plant model's front camera (as ``pneuarm view`` and
    the videos show it); None for a plant without a MuJoCo model."""
    model = getattr(plant, "model", None)
    if model is None:
        return None
    from pneuarm.sim.render import view_pose

    data = mujoco.MjData(model)  # a copy of the final state: the plant's data stays untouched
    data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = plant.data.qpos, plant.data.mocap_pos, plant.data.mocap_quat
    eye, target, up = view_pose(model, data)
    return rrb.archetypes.EyeControls3D(position=eye, look_target=target, eye_up=up)


def write_rerun(trace, plant, path: Path, poses: BodyPoses | None = None) -> Path:
    """Write a run of ``plant`` (its ``recording`` table; its MuJoCo geoms moving with
    ``poses`` if given) to ``path``."""
    table: EntityTable = plant.recording
    rec = open_recording(table.app_id, path)
    rec.log(table.view, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # z up, as MuJoCo
    series_views = log_series_table(rec, trace, table.series, tuple(trace.axes))
    drawn = _log_3d(rec, trace, table)
    if poses is not None and poses.t:
        drawn = _log_geometry(rec, plant.model, poses, table, trace.events) or drawn
    mpc_tabs = _log_plans(rec, trace, plant, table)
    cells = [_cell(v) for v in series_views.values()]
    if table.tabs:
        grids, k = [], 0
        for name, count in table.tabs.items():
            grids.append(rrb.Grid(*cells[k:k + count], name=name))
            k += count
        if k < len(cells):
            grids.append(rrb.Grid(*cells[k:], name="more"))
    else:
        grids = [rrb.Grid(*cells, name="signals")]
    plots = rrb.Tabs(*grids, *mpc_tabs)
    if drawn:
        view3d = rrb.Spatial3DView(origin=table.view, name=table.view_name, eye_controls=eye_controls(plant),
                                   line_grid=rrb.archetypes.LineGrid3D(visible=True, spacing=FLOOR_GRID_M))
        shares = [2, 3] if not table.side_by_side or mpc_tabs else [1, 1]
        root = rrb.Horizontal(view3d, plots, column_shares=shares)
    else:  # nothing in 3-D (a plant without geometry): no empty 3-D panel
        root = plots
    rec.send_blueprint(rrb.Blueprint(root, collapse_panels=True))
    rec.flush()
    rec.disconnect()
    return Path(path)


PUSH_ARROW_M_PER_N = 0.02  # a 9 N push is an 18 cm arrow (the arm's links are 0.2-0.3 m)
STRIKE_ARROW_M_PER_N = 0.002  # strikes reach a few hundred N: 100 N is a 20 cm arrow
ARROW_RADIUS_M = 0.008
PUSH_COLOR, STRIKE_COLOR = (220, 40, 40), (240, 150, 20)


def _log_3d(rec: rr.RecordingStream, trace, table: EntityTable) -> bool:
    """The table's boxes, strips, points and arrows; whether anything was drawn."""
    drawn = bool(table.static_boxes or table.boxes)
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
        return drawn
    site = {name: k for k, name in enumerate(trace.frame_sites)}
    tf = trace.frame_t
    times = [rr.TimeColumn(TIMELINE, duration=tf)]
    ones = [1] * len(tf)
    for entity, (sites, color) in table.strips.items():
        rec.log(entity, rr.LineStrips3D([], colors=[color], radii=[0.006]), static=True)
        strips = list(trace.frames[:, [site[s] for s in sites]])
        rec.send_columns(entity, indexes=times,
                         columns=rr.LineStrips3D.columns(strips=strips).partition(ones))
        drawn = True
    i = np.clip(np.round(tf / trace.dt_s).astype(int) - 1, 0, len(trace["t"]) - 1)  # trace row per frame
    pushes = [ev for ev in trace.events if hasattr(ev, "force_n")]
    if table.pushes and pushes:  # each push ends at its site ``push_<link>``, along its force
        arrows = [[(trace.frames[k, site[f"push_{p.link}"]], s * np.asarray(p.force_n, float))
                   for p in pushes if (s := p.magnitude(float(tk))) > 0] for k, tk in enumerate(tf)]
        _log_arrows(rec, table.pushes, times, arrows, PUSH_COLOR, PUSH_ARROW_M_PER_N)
    strikes = [ev for ev in trace.events if hasattr(ev, "direction") and hasattr(ev, "window")]
    if table.strikes and strikes:  # at the hand while it touches, along the strike
        entity, hand_cols, force_col = table.strikes
        hand = np.stack([trace[c][i] for c in hand_cols], axis=1)
        force = trace[force_col][i]
        arrows = []
        for k, tk in enumerate(tf):
            hit = next((ev for ev in strikes if ev.window()[0] <= tk <= ev.window()[1]), None)
            d = np.zeros(3) if hit is None else np.asarray(hit.direction, float) / np.linalg.norm(hit.direction)
            arrows.append([(hand[k], force[k] * d)] if hit is not None and force[k] > 0 else [])
        _log_arrows(rec, entity, times, arrows, STRIKE_COLOR, STRIKE_ARROW_M_PER_N)
    for entity, (cols, radius, color) in table.points.items():
        pos = np.stack([trace[c][i] for c in cols], axis=1)
        rec.log(entity, rr.Points3D(np.zeros((0, 3)), radii=[radius], colors=[color]), static=True)
        rec.send_columns(entity, indexes=times, columns=rr.Points3D.columns(positions=pos).partition(ones))
        drawn = True
    return drawn


def _log_arrows(rec: rr.RecordingStream, entity: str, times: list, arrows: list, color,
                m_per_n: float) -> None:
    """Force arrows per frame (a list of (tip m, force N) each), ``m_per_n`` long, ending at
    their tips and labelled with their force; nothing is logged if no frame has one."""
    counts = [len(a) for a in arrows]
    if not sum(counts):
        return
    tips = np.array([tip for a in arrows for tip, _ in a])
    forces = np.array([f for a in arrows for _, f in a])
    vectors = m_per_n * forces
    labels = [f"{n:.0f} N" for n in np.linalg.norm(forces, axis=1)]
    rec.log(entity, rr.Arrows3D(vectors=np.zeros((0, 3)), colors=[color], radii=[ARROW_RADIUS_M],
                                show_labels=True), static=True)
    rec.send_columns(entity, indexes=times,
                     columns=rr.Arrows3D.columns(origins=tips - vectors, vectors=vectors,
                                                 labels=labels).partition(counts))


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's (w, x, y, z) quaternions as Rerun's (x, y, z, w)."""
    q = np.asarray(q_wxyz, float)
    return q[..., [1, 2, 3, 0]]


def _geom_archetype(model, g: int, color):
    """The Rerun shape of MuJoCo geom ``g`` in its own frame (None: not drawn)."""
    kind, size = model.geom_type[g], model.geom_size[g]
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_CAPSULE:  # Rerun's capsule runs from its origin along +z
        return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[(0, 0, -size[1])],
                             colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_CYLINDER:
        return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size[:3]], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[(size[0],) * 3], colors=[color], fill_mode="solid")
    if kind == G.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size[:3]], colors=[color], fill_mode="solid")
    return None  # planes, meshes, height fields: not drawn


def _log_geometry(rec: rr.RecordingStream, model, poses: BodyPoses, table: EntityTable,
                  events) -> bool:
    """Every drawable geom of ``model`` under ``<view>/bodies/<body>/<geom>``; each body's
    transform at the pose times. Whether any was drawn."""
    present = {type(ev).__name__ for ev in events}
    hidden = {b for b, ev in table.show_if_event.items() if ev not in present}
    times = [rr.TimeColumn(TIMELINE, duration=np.asarray(poses.t))]
    xpos, xquat = np.asarray(poses.xpos), np.asarray(poses.xquat)
    any_drawn = False
    for b in range(1, model.nbody):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"
        if body in hidden:
            continue
        drawn = False
        for g in range(model.body_geomadr[b], model.body_geomadr[b] + model.body_geomnum[b]):
            mat = model.geom_matid[g]
            rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
            if rgba[3] <= 0:
                continue
            shape = _geom_archetype(model, g, tuple(int(round(255 * c)) for c in rgba))
            if shape is None:
                continue
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            entity = f"{table.view}/bodies/{body}/{name}"
            rec.log(entity, rr.Transform3D(translation=model.geom_pos[g],
                                           quaternion=_xyzw(model.geom_quat[g])), static=True)
            rec.log(entity, shape, static=True)
            drawn = True
        if drawn:
            any_drawn = True
            rec.send_columns(f"{table.view}/bodies/{body}", indexes=times,
                             columns=rr.Transform3D.columns(translation=xpos[:, b],
                                                            quaternion=_xyzw(xquat[:, b])))
    return any_drawn


PLAN_COLOR = (250, 170, 30)


def log_horizons(rec: rr.RecordingStream, entity: str, horizons: list, style: rr.SeriesLines) -> int:
    """Predicted horizons (times, values), each drawn as its own line, in a few series
    ``<entity>/lane<j>``: a horizon goes to the first lane whose last horizon ended before it
    starts, and a lane breaks between two horizons with a row that holds no value (Rerun's time
    series view ends a line there). One send per lane instead of one entity per horizon (400
    entities in a 20 s arm run were 75 % of the recording's cost). Returns the lane count."""
    lanes: list[list] = []
    for t, x in horizons:
        lane = next((lane for lane in lanes if lane[-1][0][-1] < t[0]), None)
        if lane is None:
            lanes.append([(t, x)])
        else:
            lane.append((t, x))
    for j, lane in enumerate(lanes):
        times, values, lengths = [], [], []
        for k, (t, x) in enumerate(lane):
            if k:  # the break: no value, between the previous horizon's end and this start
                times.append(0.5 * (lane[k - 1][0][-1] + t[0]))
                lengths.append(0)
            times.extend(t)
            values.extend(x)
            lengths.extend([1] * len(t))
        path = f"{entity}/lane{j}"
        rec.log(path, style, static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.array(times))],
                         columns=rr.Scalars.columns(scalars=np.array(values, float)).partition(lengths))
    return len(lanes)


ACTIVE_STATES = ("active", "inactive")
ACTIVE_COLORS = ((235, 110, 30), (90, 90, 100))


def log_flags(rec: rr.RecordingStream, entity: str, t: np.ndarray, flags: dict[str, np.ndarray]) -> None:
    """On/off signals as state lanes ``<entity>/<name>`` (a ``StateTimelineView`` shows them):
    one state change where a flag changes, so the viewer never averages them when zoomed out."""
    for name, on in flags.items():
        on = np.asarray(on, bool)
        change = np.flatnonzero(np.r_[True, on[1:] != on[:-1]])
        path = f"{entity}/{name}"
        rec.log(path, rr.StateConfiguration(values=list(ACTIVE_STATES), colors=list(ACTIVE_COLORS)), static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t)[change])],
                         columns=rr.StateChange.columns(state=[ACTIVE_STATES[0] if on[k] else ACTIVE_STATES[1]
                                                               for k in change]))


def _log_plans(rec: rr.RecordingStream, trace, plant, table: EntityTable) -> list:
    """Per axis with an MPC: its predicted horizons (10 Hz, each a time series over the instants
    it predicts, beside the measured axis), active constraints, band and solve times; one tab
    per axis with these views and the axis's force."""
    tabs = []
    units = [ax.unit for ax in plant.axes]
    for j, axis in enumerate(trace.axes):
        diags = trace.diagnostics[j]
        if not diags or "plan_x_m" not in diags[0]:
            continue
        base = f"mpc/{axis}"
        rad = units[j] == "rad"
        scale, unit = (180.0 / np.pi, "deg") if rad else (1e3, "mm")
        ts = np.array([d["t"] for d in diags])
        active = sorted(k for k in diags[0] if k.startswith("active_"))  # every step has them
        flags = {k.removeprefix("active_"): [bool(d.get(k, False)) for d in diags] for k in active}
        flags["slack"] = [bool(d.get("infeasible", False)) for d in diags]
        log_flags(rec, f"{base}/active", ts, flags)
        band = f"{base}/band_nm" if rad else f"{base}/band_n"
        log_series(rec, band, ts, np.stack([[d["f_band_n"], d["u_mpc_n"]] for d in diags]),
                   ("|Z_max e|", "τ_d" if rad else "F_d"))
        # the run's first solve includes compilation (1e5-1e6 us): left out, as the diagnostics
        # flag it ("first_solve"), or else the first step
        timed = [k for k, d in enumerate(diags) if not d.get("first_solve", k == 0)]
        log_series(rec, f"{base}/solve_us", ts[timed], np.array([diags[k]["solve_us"] for k in timed]), ("solve",))
        stride = max(int(round(1.0 / (PLAN_HZ * (ts[1] - ts[0])))) if len(ts) > 1 else 1, 1)
        horizons = [(np.asarray(d["plan_t_s"], float), scale * np.asarray(d["plan_x_m"], float))
                    for d in diags[::stride]]
        log_horizons(rec, f"{base}/plan", [(t, x) for t, x in horizons if np.all(np.isfinite(x))],
                     rr.SeriesLines(names=["plan"], colors=[PLAN_COLOR]))
        measured = next((e for e, spec in table.series.items() if spec[0][0] == axis), None)
        plan_view = rrb.TimeSeriesView(
            origin=f"{base}/plan", name=f"{axis}: predicted horizons at 10 Hz and measured ({unit})",
            contents=["$origin/**"] + ([f"+ /{measured}"] if measured else []),
            plot_legend=rrb.PlotLegend(visible=False))
        force = next((e for e, spec in table.series.items()
                      if any(c in (f"{axis}_f", f"{axis}_cmd") for c in spec[0])), None)
        views = [plan_view,
                 rrb.TimeSeriesView(origin=band, name=f"{axis}: band |Z_max e| and MPC effort ({'N m' if rad else 'N'})"),
                 rrb.StateTimelineView(origin=f"{base}/active", name=f"{axis}: active constraints (orange = active)"),
                 rrb.TimeSeriesView(origin=f"{base}/solve_us",
                                    name=f"{axis}: QP solve time (µs, without the first)")]
        if force is not None:  # a view of its own: one view is never in two containers
            views.insert(1, rrb.TimeSeriesView(origin=force, name=series_title(force, table.series[force])))
        tabs.append(rrb.Grid(*views, name=f"MPC {axis}"))
    return tabs


def _uuid(value) -> str:
    """A blueprint id as the ``contents`` lists write it (bytes or a string)."""
    return str(uuid.UUID(bytes=bytes(value))) if isinstance(value, list) else str(value)


def blueprint_tree(path: Path) -> tuple[dict[str, dict], dict[str, dict], str | None]:
    """The blueprint embedded in an .rrd: (views, containers, root container id). A view:
    class ("TimeSeries", "3D", ...), origin, contents queries, name and, for a 3-D view, its
    eye (``eye_position``, ``eye_target``); a container: kind, name and ``contents`` (the ids
    ``view/<id>`` and ``container/<id>`` it holds). For tests and inspection."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    items: dict[str, dict] = defaultdict(dict)
    root = None
    for bp in reader.blueprints():
        for chunk in reader.stream(store=bp):
            entity = str(chunk.entity_path)
            batch = chunk.to_record_batch()
            for col in batch.schema.names:
                if ":" not in col:  # row ids and times
                    continue
                value = batch.column(col).to_pylist()[-1]
                if col == "ViewportBlueprint:root_container":
                    root = "container/" + _uuid(value[0])
                if not entity.startswith(("/view/", "/container/")) or value is None:
                    continue
                item = items["/".join(entity.split("/")[1:3])]
                field = col.split(":")[-1]
                if field == "class_identifier":
                    item["class"] = value[0]
                elif field == "space_origin":
                    item["origin"] = "/" + value[0].lstrip("/")
                elif field == "display_name":
                    item["name"] = value[0]
                elif field == "query":
                    item["contents_query"] = list(value)
                elif field == "contents":
                    item["children"] = [str(c) for c in value]
                elif field == "container_kind":
                    item["kind"] = value[0]
                elif col.startswith("EyeControls3D:") and field in ("position", "look_target"):
                    item["eye_" + ("target" if field == "look_target" else field)] = np.asarray(value[0], float)
    views = {k: dict(v, contents=v.pop("contents_query", ["$origin/**"])) for k, v in items.items()
             if k.startswith("view/")}
    containers = {k: dict(v, contents=v.get("children", [])) for k, v in items.items() if k.startswith("container/")}
    return views, containers, root


def blueprint_views(path: Path) -> list[dict]:
    """The views of the blueprint embedded in an .rrd (see :func:`blueprint_tree`)."""
    return list(blueprint_tree(path)[0].values())


SHOWS = {"TimeSeries": "Scalars", "StateTimeline": "StateChange"}
"""View class -> the archetype an entity needs to appear in it (other views: any)."""


def blueprint_problems(path: Path) -> list[str]:
    """What the Rerun viewer would show broken in an .rrd's blueprint: a view or container
    listed in more than one container or in none, a listed one that is not defined, and a view
    that shows no logged entity (an empty panel). Empty list: none."""
    views, containers, root = blueprint_tree(path)
    logged = rrd_entity_archetypes(path)
    parents: dict[str, list[str]] = defaultdict(list)
    for cid, c in containers.items():
        for child in c["contents"]:
            parents[child].append(cid)
    problems = []
    for item in [*views, *containers]:
        if item == root:
            continue
        where = [containers[c].get("name", c) for c in parents.get(item, [])]
        label = views.get(item, containers.get(item, {})).get("name", item)
        if len(where) != 1:
            problems.append(f"{label!r} is in {len(where)} containers {where}, not 1")
    for child in parents:
        if child not in views and child not in containers:
            problems.append(f"{child} is listed in {parents[child]} but not defined")
    for v in views.values():
        need = SHOWS.get(v.get("class", ""))
        if not any(view_shows(v, e) and (need is None or need in kinds) for e, kinds in logged.items()):
            problems.append(f"view {v.get('name', v.get('origin'))!r} ({v.get('class')}) shows nothing")
    return problems


def view_shows(view: dict, entity: str) -> bool:
    """Whether ``entity`` is in ``view``'s contents (``$origin``, ``+``/``-`` rules, ``/**``)."""
    entity = "/" + entity.strip("/")
    shown = False
    for rule in view.get("contents", ["$origin/**"]):
        rule = rule.strip()
        sign, rule = ("-", rule[1:].strip()) if rule.startswith("-") else ("+", rule.lstrip("+").strip())
        rule = "/" + rule.replace("$origin", view.get("origin", "/")).strip("/")
        if rule.endswith("/**"):
            prefix = rule[:-3].rstrip("/")
            hit = entity == prefix or entity.startswith(prefix + "/") or prefix == ""
        else:
            hit = entity == rule
        if hit:
            shown = sign == "+"
    return shown


def rrd_entity_rows(path: Path) -> dict[str, int]:
    """Rows logged per entity in an .rrd file (for tests and inspection)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = defaultdict(int)
    for chunk in RrdReader(str(path)).stream():
        rows[str(chunk.entity_path)] += chunk.num_rows
    return dict(rows)


def rrd_entity_archetypes(path: Path) -> dict[str, set[str]]:
    """The archetypes logged per entity in an .rrd (``{"/joints/theta13_deg": {"Scalars",
    "SeriesLines"}, ...}``), without Rerun's own recording properties."""
    from rerun.chunk import RrdReader

    kinds: dict[str, set[str]] = defaultdict(set)
    for chunk in RrdReader(str(path)).stream():
        entity = str(chunk.entity_path)
        if not entity.startswith("/__"):
            kinds[entity] |= {c.split(":")[0] for c in chunk.to_record_batch().schema.names if ":" in c}
    return dict(kinds)


def rrd_states(path: Path, entity: str) -> tuple[np.ndarray, list[str]]:
    """(times s, states) of the state changes logged under ``entity`` (``log_flags``)."""
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == entity and "StateChange:state" in batch.schema.names:
            rows += zip((x.total_seconds() for x in batch.column(TIMELINE).to_pylist()),
                        (v[0] for v in batch.column("StateChange:state").to_pylist()))
    rows.sort()
    return np.array([r[0] for r in rows]), [r[1] for r in rows]


def rrd_horizons(path: Path, entity: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """The horizons ``log_horizons`` wrote under ``entity`` (e.g. ``/mpc/theta13/plan``), read
    back from an .rrd file and split at the breaks: (times s, values) each, by start time."""
    from rerun.chunk import RrdReader

    rows: list[tuple[float, list]] = []
    for chunk in RrdReader(str(path)).stream():
        if not str(chunk.entity_path).startswith(entity + "/lane"):
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        times = [x.total_seconds() for x in batch.column(TIMELINE).to_pylist()]
        rows += [(None, [])]  # a new lane (or chunk) starts a new horizon
        rows += list(zip(times, batch.column("Scalars:scalars").to_pylist()))
    out, t, v = [], [], []
    for time_s, values in rows + [(None, [])]:
        if values:
            t.append(time_s)
            v.append(values[0])
        elif t:
            out.append((np.array(t), np.array(v)))
            t, v = [], []
    return sorted(out, key=lambda h: h[0][0])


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
