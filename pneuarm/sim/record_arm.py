"""Rerun recording of an arm run: the arm in 3-D, joints, pistons, pressures, valves, forces,
and each joint controller's predicted horizon with its active constraints and bounds.

Time series go in column-wise (one ``send_columns`` per entity); the 3-D arm is logged at the
frame rate of the trace (50 Hz by default) and the MPC plans at 10 Hz, as line strips on their
own plot of angle against time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pneuarm.plants.arm.plant import JOINTS, ArmPlant
from pneuarm.sim.cosim_arm import FRAME_SITES, ArmTrace
from pneuarm.sim.record import TIMELINE, log_series, log_series_table, open_recording

SERIES = {  # entity -> (trace columns, names, scale)
    "joints/theta13_deg": (("theta13", "ref13"), ("θ13", "reference"), 180 / math.pi),
    "joints/theta35_deg": (("theta35", "ref35"), ("θ35", "reference"), 180 / math.pi),
    "pistons/stroke_mm": (("s1", "s2"), ("piston 1", "piston 2"), 1e3),
    "pressures/cylinder1_bar": (("p1a", "p1b"), ("cap (a)", "rod (b)"), 1e-5),
    "pressures/cylinder2_bar": (("p2a", "p2b"), ("cap (a)", "rod (b)"), 1e-5),
    "valves/voltage_v": (("u1", "u2"), ("valve 1", "valve 2"), 1.0),
    "forces/piston1_n": (("f1", "f1_ref"), ("pressure force", "reference"), 1.0),
    "forces/piston2_n": (("f2", "f2_ref"), ("pressure force", "reference"), 1.0),
    "forces/joint_torque_nm": (("tau13", "tau35"), ("τ13", "τ35"), 1.0),
    "forces/interaction_n": (("push_n", "contact_n"), ("push", "hand contact"), 1.0),
    "bounds/k_max": (("k_max13", "k_max35"), ("θ13 K_max", "θ35 K_max"), 1.0),
}
LINKS = {  # 3-D strips through the frame sites
    "arm/link3": ("A", "B"),
    "arm/link5": ("B", "end_effector"),
    "arm/crank3": ("A", "R", "S"),
    "arm/lever5": ("B", "U"),
    "arm/cylinder1/barrel": ("P", "piston1_site"),
    "arm/cylinder1/rod": ("piston1_site", "R"),
    "arm/cylinder2/barrel": ("S", "piston2_site"),
    "arm/cylinder2/rod": ("piston2_site", "U"),
}
COLORS = {"arm/link3": (60, 110, 200), "arm/link5": (60, 110, 200), "arm/crank3": (90, 90, 90),
          "arm/lever5": (90, 90, 90), "arm/cylinder1/barrel": (190, 190, 200),
          "arm/cylinder2/barrel": (190, 190, 200), "arm/cylinder1/rod": (230, 140, 40),
          "arm/cylinder2/rod": (230, 140, 40)}
PLAN_HZ = 10.0


def write_arm_rerun(run: tuple[ArmTrace, ArmPlant], path: Path) -> Path:
    """Write an arm run (trace and plant) to ``path``."""
    trace, _plant = run
    rec = open_recording("pneuarm-arm", path)
    views = log_series_table(rec, trace, SERIES, name_from_path=True)
    _log_arm(rec, trace)
    plan_views = _log_plans(rec, trace)
    blueprint = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="arm", name="CRR arm"), *plan_views),
            rrb.Tabs(rrb.Grid(*views[:2], *views[2:5], name="motion"),
                     rrb.Grid(*views[5:], name="valves & forces")),
            column_shares=[2, 3]),
        collapse_panels=True)
    rec.send_blueprint(blueprint)
    rec.flush()
    rec.disconnect()
    return Path(path)


def _log_arm(rec: rr.RecordingStream, trace: ArmTrace) -> None:
    idx = {name: k for k, name in enumerate(FRAME_SITES)}
    tf = trace.frame_t
    times = [rr.TimeColumn(TIMELINE, duration=tf)]
    ones = [1] * len(tf)
    for entity, sites in LINKS.items():
        rec.log(entity, rr.LineStrips3D([], colors=[COLORS[entity]], radii=[0.006]), static=True)
        strips = list(trace.frames[:, [idx[s] for s in sites]])
        rec.send_columns(entity, indexes=times,
                         columns=rr.LineStrips3D.columns(strips=strips).partition(ones))
    # pushes as arrows at their sites (1 cm per N), the hand as a sphere
    origins, vectors, counts = [], [], []
    for k, tk in enumerate(tf):
        n = 0
        for push in trace.pushes:
            s = push.magnitude(float(tk))
            if s > 0:
                origins.append(trace.frames[k, idx[f"push_{push.link}"]])
                vectors.append(0.01 * s * np.asarray(push.force_n))
                n += 1
        counts.append(n)
    rec.log("arm/pushes", rr.Arrows3D(vectors=np.zeros((0, 3)), colors=[(220, 40, 40)]), static=True)
    if origins:
        rec.send_columns("arm/pushes", indexes=times,
                         columns=rr.Arrows3D.columns(origins=np.array(origins),
                                                     vectors=np.array(vectors)).partition(counts))
    i = np.clip(np.round(tf / trace.dt_s).astype(int) - 1, 0, len(trace["t"]) - 1)
    hand = np.stack([trace["hand_x"][i], trace["hand_y"][i], trace["hand_z"][i]], axis=1)
    rec.log("arm/hand", rr.Points3D(np.zeros((0, 3)), radii=[0.02], colors=[(230, 160, 110)]),
            static=True)
    rec.send_columns("arm/hand", indexes=times, columns=rr.Points3D.columns(positions=hand).partition(ones))


def _log_plans(rec: rr.RecordingStream, trace: ArmTrace) -> list:
    """Each MPC's predicted angle over its horizon (10 Hz) and its active constraints."""
    views = []
    for j, joint in enumerate(JOINTS):
        diags = trace.diagnostics[j]
        if not diags or "plan_x_m" not in diags[0]:
            continue
        base = f"mpc/{joint}"
        ts = np.array([d["t"] for d in diags])
        active = {k for d in diags for k in d if k.startswith("active_")}
        cols = sorted(active) + ["slack"]
        block = np.array([[float(d.get(k, 0.0)) for k in sorted(active)]
                          + [float(d.get("infeasible", False))] for d in diags])
        log_series(rec, f"{base}/active", ts, block, tuple(c.removeprefix("active_") for c in cols))
        log_series(rec, f"{base}/band_nm", ts,
                   np.stack([[d["f_band_n"], d["u_mpc_n"]] for d in diags]), ("|Z_max e|", "τ_d"))
        log_series(rec, f"{base}/solve_us", ts, np.array([d["solve_us"] for d in diags]), ("solve",))
        stride = max(int(round(1.0 / (PLAN_HZ * (ts[1] - ts[0])))) if len(ts) > 1 else 1, 1)
        for d in diags[::stride]:
            rec.set_time(TIMELINE, duration=float(d["t"]))
            plan = np.stack([d["plan_t_s"], np.degrees(d["plan_x_m"])], axis=1)
            rec.log(f"{base}/plan", rr.LineStrips2D([plan], radii=[0.05]))
        rec.reset_time()
        views.append(rrb.Spatial2DView(origin=f"{base}/plan", name=f"{joint} MPC horizon (deg vs s)"))
    return views
