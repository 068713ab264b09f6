"""Recordings read back: every entity in a view, each view in one place and showing something,
the front camera first, MPC plans as time series, flags as state changes, geometry from the
model, the same readable names on every plant."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from pneuarm.scenarios.run import _simulate, run_scenario
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.record import (
    PUSH_ARROW_M_PER_N,
    STRIKE_ARROW_M_PER_N,
    blueprint_problems,
    blueprint_tree,
    blueprint_views,
    rrd_entity_rows,
    rrd_horizons,
    rrd_states,
    view_shows,
    view_title,
    write_rerun,
)

INTERNAL = {"/__properties"}  # rerun's recording properties, not an entity of ours


def _record(tmp_path, scenario: str, duration_s: float):
    run_scenario(load_scenario(scenario, [f"duration_s={duration_s}"]), tmp_path)
    path = tmp_path / "recording.rrd"
    return rrd_entity_rows(path), blueprint_views(path), path


def _series(path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(times s, values) of a scalar entity read back from the file."""
    t, v = [], []
    for chunk in RrdReader(str(path)).stream():
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" in batch.schema.names:
            t += [x.total_seconds() for x in batch.column("sim_time").to_pylist()]
            v += [x[0] for x in batch.column("Scalars:scalars").to_pylist()]
    return np.array(t), np.array(v)


def test_arm_recording_every_entity_in_a_view_and_plans_as_time_series(tmp_path):
    rows, views, path = _record(tmp_path, "arm-track", 2.0)
    unseen = [e for e in rows if e not in INTERNAL and not any(view_shows(v, e) for v in views)]
    assert unseen == []
    for joint in ("theta13", "theta35"):
        assert rows[f"/mpc/{joint}/band_nm"] == 201  # every 100 Hz MPC step (+ style)
        assert rows[f"/mpc/{joint}/solve_us"] == 200  # less the first solve (compilation)
        lanes = sorted(e for e in rows if e.startswith(f"/mpc/{joint}/plan/"))
        assert 1 < len(lanes) <= 3  # 150 ms horizons every 100 ms: two lanes, not 20 entities
        for e in lanes:  # every horizon is shown in a time-series view (prediction vs time)
            assert any(v["class"] == "TimeSeries" and view_shows(v, e) for v in views), e
        horizons = rrd_horizons(path, f"/mpc/{joint}/plan")
        assert len(horizons) == 20  # 10 Hz over 2 s, each its own line (a break between two)
        assert [round(h[0][0], 6) for h in horizons] == pytest.approx(np.arange(20) * 0.1)
        t_plan, plan = horizons[10]
        t_meas, meas = _series(path, f"/joints/{joint}_deg")
        assert len(plan) == 16 and np.all(np.diff(t_plan) == pytest.approx(0.01))  # N_p + 1 instants
        assert t_plan[0] == pytest.approx(1.0)
        # the plan starts at the measured angle and predicts the next 150 ms within a degree
        measured = np.interp(t_plan, t_meas, meas)
        assert np.max(np.abs(plan - measured)) < 1.0, np.max(np.abs(plan - measured))
    assert blueprint_problems(path) == []
    # the arm from its MJCF: every link and cylinder part, moving at 50 Hz; no hand (no strikes)
    for body, geom in (("link3", "link3"), ("link5", "link5"), ("barrel2a", "barrel2a"),
                       ("piston4b", "rod4b")):
        assert rows[f"/arm/bodies/{body}"] == 100 and f"/arm/bodies/{body}/{geom}" in rows
    assert not any("/hand" in e for e in rows) and "/arm/pushes" not in rows
    assert "/arm" in rows  # its view coordinates
    for v in views:  # titles read well: a quantity and its unit, not the raw path
        if v["class"] == "TimeSeries":
            assert v["name"].endswith(")") and v["name"] not in (v["origin"], v["origin"].split("/")[-1]), v


def test_hand_drawn_only_in_runs_with_strikes(tmp_path):
    rows, views, _ = _record(tmp_path, "arm-impacts", 0.5)
    assert rows["/arm/bodies/hand"] == 25 and "/arm/bodies/hand/hand" in rows
    assert all(e in INTERNAL or any(view_shows(v, e) for v in views) for e in rows)


def test_testbed_recording_uses_the_arms_names(tmp_path):
    rows, views, _ = _record(tmp_path, "testbed-sine", 0.5)
    assert {"/pressures/chambers_bar", "/forces/piston_n", "/valves/voltage_v",
            "/pistons/position_mm"} <= set(rows)
    assert not any(e.startswith(("/pressure/", "/force/", "/position/")) for e in rows)
    assert rows["/world/bodies/cart"] == 25 and "/world/bodies/shaker/shaker" in rows
    assert all(e in INTERNAL or any(view_shows(v, e) for v in views) for e in rows)


def test_view_titles_and_contents_rules():
    assert view_title("forces/piston1_n") == "piston1 (N)"
    assert view_title("flows/mass_flow_g_per_s") == "mass flow (g/s)"
    assert view_title("bounds/k_max_nm_per_rad") == "k max (N m/rad)"
    view = {"origin": "/mpc/x/plan", "contents": ["$origin/**", "+ /joints/x_deg", "- /mpc/x/plan/0003"]}
    assert view_shows(view, "/mpc/x/plan/0002") and view_shows(view, "/joints/x_deg")
    assert not view_shows(view, "/mpc/x/plan/0003") and not view_shows(view, "/joints/y_deg")


def _arrow_rows(path, entity):
    """(times s, origins, vectors, labels) of the arrows logged under ``entity``."""
    out = []
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        if str(chunk.entity_path) == entity and {"Arrows3D:vectors", "sim_time"} <= set(batch.schema.names):
            for t, o, v, lab in zip(batch.column("sim_time").to_pylist(), batch.column("Arrows3D:origins").to_pylist(),
                                    batch.column("Arrows3D:vectors").to_pylist(), batch.column("Arrows3D:labels").to_pylist()):
                out += [(t.total_seconds(), np.array(oo), np.array(vv), ll) for oo, vv, ll in zip(o, v, lab)]
    return out


def test_arm_recording_reads_as_the_run(tmp_path):
    """The recording of 1 s of arm-track against the run's own trace: the tracking error beside
    each angle, the active constraints as state changes equal to the MPC's flags at every step,
    the solve times without the first (compilation), the 3-D view opening through the MJCF's
    front camera above a floor grid; each view in one container and none empty."""
    metrics, trace, plant, poses = _simulate(load_scenario("arm-track", ["duration_s=1"]), None, None, True)
    path = write_rerun(trace, plant, tmp_path / "rec.rrd", poses)
    assert blueprint_problems(path) == []
    views, containers, root = blueprint_tree(path)
    changed = 0
    for joint in ("theta13", "theta35"):
        t, err = _series(path, f"/joints/{joint}_error_deg")
        np.testing.assert_allclose(err, np.degrees(trace[joint] - trace[f"{joint}_ref"]), rtol=1e-6, atol=1e-9)
        assert np.abs(err).max() > 0.05  # a real error, not a copy of the angle
        angle = next(k for k, v in views.items() if v["origin"] == f"/joints/{joint}_deg" and v["class"] == "TimeSeries")
        error = next(k for k, v in views.items() if v["origin"] == f"/joints/{joint}_error_deg")
        pair = [c for c in containers.values() if angle in c["contents"]]
        assert len(pair) == 1 and error in pair[0]["contents"] and pair[0]["kind"] == 2  # side by side
        diags = trace.diagnostics[list(trace.axes).index(joint)]
        steps = np.array([d["t"] for d in diags])
        lanes = [k.removeprefix("active_") for k in diags[0] if k.startswith("active_")] + ["slack"]
        for lane in lanes:
            times, states = rrd_states(path, f"/mpc/{joint}/active/{lane}")
            key = "infeasible" if lane == "slack" else f"active_{lane}"
            flags = np.array([bool(d[key]) for d in diags])
            at = np.searchsorted(times, steps + 1e-9) - 1  # the state in force at each step
            assert times[0] == pytest.approx(steps[0]) and len(states) == 1 + np.count_nonzero(np.diff(flags))
            np.testing.assert_array_equal(np.array(states)[at] == "active", flags)
            changed += len(states) - 1
        t_solve, solve = _series(path, f"/mpc/{joint}/solve_us")
        np.testing.assert_allclose(solve, [d["solve_us"] for d in diags[1:]])
        assert t_solve[0] == pytest.approx(steps[1])
    assert changed > 0  # θ13's band switches on and off (16 of 100 steps): the lanes are not constant
    (view3d,) = [v for v in views.values() if v["class"] == "3D"]
    cam = plant.model.camera("front")
    np.testing.assert_allclose(view3d["eye_position"], cam.pos, atol=1e-9)  # the world-fixed front camera
    direction = view3d["eye_target"] - view3d["eye_position"]
    np.testing.assert_allclose(direction / np.linalg.norm(direction), [0.0, 1.0, 0.0], atol=1e-9)  # along +y


def test_push_and_strike_arrows_end_at_the_arm_at_a_visible_scale(tmp_path):
    """A 9 N push on link5 and a strike, both moved into the first second: the push arrow ends
    at its site, 18 cm long and labelled "9 N"; the strike arrow sits at the hand while it
    touches, along the strike, its length the contact force's."""
    spec = load_scenario("arm-impacts", ["duration_s=0.8"])
    strike = dataclasses.replace(next(e for e in spec.events if hasattr(e, "direction")), start_s=0.3)
    push = dataclasses.replace(next(e for e in load_scenario("arm-push-link5").events if hasattr(e, "force_n")),
                               start_s=0.1, ramp_s=0.0, duration_s=0.2)
    spec = dataclasses.replace(spec, events=(strike, push))
    metrics, trace, plant, poses = _simulate(spec, None, None, True)
    path = write_rerun(trace, plant, tmp_path / "rec.rrd", poses)
    assert blueprint_problems(path) == []
    pushes = _arrow_rows(path, "/arm/pushes")
    k = list(trace.frame_sites).index("push_link5")
    assert pushes and all(0.1 <= t <= 0.3 + 1e-9 for t, *_ in pushes)
    for t, origin, vector, text in pushes:
        frame = int(np.argmin(np.abs(trace.frame_t - t)))
        np.testing.assert_allclose(origin + vector, trace.frames[frame, k], atol=1e-6)  # ends at the site
        np.testing.assert_allclose(vector, PUSH_ARROW_M_PER_N * np.asarray(push.force_n), atol=1e-6)
        assert text == f"{np.linalg.norm(push.force_n):.0f} N"
    strikes = _arrow_rows(path, "/arm/strikes")
    assert strikes, "the hand touched the arm: a strike arrow"
    d = np.asarray(strike.direction) / np.linalg.norm(strike.direction)
    for t, origin, vector, text in strikes:
        i = min(int(round(t / trace.dt_s)) - 1, len(trace["t"]) - 1)
        hand = np.array([trace[c][i] for c in ("hand_x", "hand_y", "hand_z")])
        np.testing.assert_allclose(origin + vector, hand, atol=1e-6)
        np.testing.assert_allclose(vector, STRIKE_ARROW_M_PER_N * trace["contact_n"][i] * d, rtol=1e-5)
        assert text == f"{trace['contact_n'][i]:.0f} N"


def test_blueprint_problems_names_a_view_in_two_places_and_an_empty_view(tmp_path):
    """The fault the MPC tabs had (one view object in two containers) and an empty panel."""
    rec = rr.RecordingStream("pneuarm-test")
    path = tmp_path / "bad.rrd"
    rec.save(str(path))
    rec.send_columns("a", indexes=[rr.TimeColumn("t", duration=[0.0, 1.0])], columns=rr.Scalars.columns(scalars=[1.0, 2.0]))
    shared = rrb.TimeSeriesView(origin="/a", name="a (m)")
    rec.send_blueprint(rrb.Blueprint(rrb.Tabs(rrb.Grid(shared, name="one"), rrb.Grid(shared, name="two"),
                                              rrb.Grid(rrb.TimeSeriesView(origin="/nothing", name="empty (m)"),
                                                       name="three"))))
    rec.flush()
    rec.disconnect()
    problems = blueprint_problems(path)
    assert any("'a (m)' is in 2 containers" in p for p in problems), problems
    assert any("'empty (m)' (TimeSeries) shows nothing" in p for p in problems), problems


@pytest.mark.parametrize("scenario", ["testbed-sine", "pendulum-hold"])
def test_every_plant_opens_on_its_front_camera_with_a_valid_blueprint(tmp_path, scenario):
    rows, views, path = _record(tmp_path, scenario, 0.5)
    assert blueprint_problems(path) == []
    metrics, trace, plant, _ = _simulate(load_scenario(scenario, ["duration_s=0.1"]), None, None, False)
    cam = plant.model.camera("front")
    data = mujoco.MjData(plant.model)
    mujoco.mj_forward(plant.model, data)
    (view3d,) = [v for v in views if v["class"] == "3D"]
    np.testing.assert_allclose(view3d["eye_position"], data.cam_xpos[cam.id], atol=1e-6)
    direction = view3d["eye_target"] - view3d["eye_position"]
    np.testing.assert_allclose(direction / np.linalg.norm(direction), -data.cam_xmat[cam.id].reshape(3, 3)[:, 2], atol=1e-6)


# the arm's frames are mjData's site positions after mj_step: its position stage, one 0.2 ms
# substep behind qpos (0.13 mm at arm-track's 0.6 m/s); a robot's (mj_step2, then mj_step1) are qpos's
@pytest.mark.parametrize(("name", "atol_m"), [("arm-track", 5e-4), ("leg-hold", 1e-12)])
def test_the_recordings_body_poses_are_the_runs_and_keep_the_controllers_compiled(name, atol_m, runner_calls):
    """The bodies the recording draws (``BodyPoses``: kinematics of the qpos the compiled ticks
    kept at 50 Hz) put every frame site where the run's own frames have it (the site's offset
    in its body turned by the body's pose); recording does not take the controllers out of
    the compiled ticks (the same runner calls as a run without it)."""
    scn = load_scenario(name, ["duration_s=1"])
    counts = []
    for poses in (True, False):
        runner_calls[0] = 0
        _, trace, plant, body_poses = _simulate(scn, None, None, poses)
        counts.append(runner_calls[0])
    assert counts[0] == counts[1] < 10
    _, trace, plant, body_poses = _simulate(scn, None, None, True)
    m = plant.model
    assert np.array_equal(np.asarray(body_poses.t), trace.frame_t) and len(body_poses.t) == 50
    for k, name_ in enumerate(trace.frame_sites):
        site = m.site(name_)
        body = site.bodyid[0]
        for f in range(len(trace.frame_t)):
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, body_poses.xquat[f, body])
            at = body_poses.xpos[f, body] + rot.reshape(3, 3) @ m.site_pos[site.id]
            np.testing.assert_allclose(at, trace.frames[f, k], rtol=0, atol=atol_m)
