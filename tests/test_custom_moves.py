"""A custom robot that starts at a pose and moves onto a target (issue 28): start poses, the
ramp / move / setpoints references in closed loop, the events and keys ``--set`` reaches, the
docs' list of keys, the example robot of docs/your_robot.md."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from pneuarm.cli import main
from pneuarm.params import read_toml
from pneuarm.plants.scenario import plant_part
from pneuarm.references import Move, Ramp, SetPoints
from pneuarm.scenarios.reference_tables import REFERENCE_FIELDS, reference_keys
from pneuarm.scenarios.run import build_run, simulate_scenario
from pneuarm.scenarios.schema import load_scenario, override_keys

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "your_robot.md").read_text()
CUSTOM_SCENARIOS = ("pendulum-hold", "pendulum-lift", "leg-hold", "tilt-reach")
LIFT_MPC = ["duration_s=4"]  # pendulum-lift's MPC (K_max 1000: reaching, not a bound)
PENDULUM_REACH = ["joints.shoulder.start_deg=-20", "joints.shoulder.reference.kind={kind}",
                  "joints.shoulder.reference.from_deg=-20", "joints.shoulder.reference.to_deg=15",
                  "joints.shoulder.reference.t0_s=0.5", "joints.shoulder.reference.duration_s=2"]


def _reach_numbers(trace, axis: str) -> dict[str, float]:
    """Start, final error (mean over the last 0.5 s), overshoot past the target after the
    reference arrives, largest tracking error (deg)."""
    t, q, r = trace["t"], np.degrees(trace[axis]), np.degrees(trace[axis + "_ref"])
    target = r[-1]
    arrived = t >= t[np.flatnonzero(r != target)[-1] + 1]
    sign = math.copysign(1.0, target - q[0])
    return {"start": float(q[0]), "final_error": float(np.mean(q[t >= t[-1] - 0.5]) - target),
            "overshoot": float(max(0.0, np.max(sign * (q[arrived] - target)))),
            "max_error": float(np.max(np.abs(q - r))), "rest_before": float(np.ptp(q[t < 0.5]))}


def test_the_pendulum_starts_at_its_pose_and_ramps_onto_the_target():
    """pendulum-lift's MPC, the joint started at rest at -20 deg and the reference a 2 s ramp
    (then a minimum-jerk move) onto +15 deg: it stays at the start until the ramp begins, ends
    on the target (measured 0.0001 deg off, 0.0008 deg overshoot) and tracks the ramp to 0.63
    deg (the error peaks at its velocity corners; the C2 move tracks to 0.034 deg); before the
    ramp it settles by 0.017 deg at most. The MPC stays in the compiled ticks (the references'
    compiled forms)."""
    out = {}
    for kind in ("ramp", "move"):
        sets = LIFT_MPC + [s.format(kind=kind) for s in PENDULUM_REACH]
        metrics, trace, plant = simulate_scenario(load_scenario("pendulum-lift", sets))
        out[kind] = _reach_numbers(trace, "shoulder")
        assert metrics["compiled_tick_fraction"] >= 1.0 - 10 / len(trace["t"])  # but its first period
        assert metrics["mpc"] == {"infeasible_steps": 0, "fallback_steps": 0}
    for kind, n in out.items():
        assert n["start"] == pytest.approx(-20.0, abs=1e-3) and n["rest_before"] < 0.05, (kind, n)
        assert abs(n["final_error"]) < 0.01 and n["overshoot"] < 0.05, (kind, n)
    assert 0.2 < out["ramp"]["max_error"] < 1.0 and out["move"]["max_error"] < 0.1, out
    assert out["ramp"]["max_error"] > 5 * out["move"]["max_error"]  # the ramp's corners cost


def _leg_reach(tmp_path: Path) -> Path:
    """leg-hold without its events, its MPCs unbounded (K_max 1000, no disturbance estimate:
    reaching, as pendulum-lift), hip 0 -> 25 deg (move), knee 10 -> 40 deg (ramp)."""
    text = (ROOT / "scenarios" / "leg-hold.toml").read_text()
    text = text[:text.index("[[pushes]]")].replace('"../models/', f'"{ROOT / "models"}/')
    text = re.sub(r"k_max_nm_per_rad = [0-9.]+", "k_max_nm_per_rad = 1000.0", text)
    text = text.replace('disturbance_model = "estimate"', 'disturbance_model = "none"')
    text = text.replace("duration_s = 9.0", "duration_s = 4.0")
    text = text.replace('[joints.hip]\nfeedforward = "gravity"', '[joints.hip]\nfeedforward = "gravity"\nstart_deg = 0.0')
    text = text.replace('[joints.knee]\nfeedforward = "gravity"', '[joints.knee]\nfeedforward = "gravity"\nstart_deg = 10.0')
    text = text.replace('kind = "constant"\nvalue_deg = 15.0',
                        'kind = "move"\nfrom_deg = 0.0\nto_deg = 25.0\nt0_s = 0.5\nduration_s = 1.5')
    text = text.replace('kind = "constant"\nvalue_deg = 30.0',
                        'kind = "ramp"\nfrom_deg = 10.0\nto_deg = 40.0\nt0_s = 0.5\nduration_s = 1.5')
    (tmp_path / "leg-reach.toml").write_text(text)
    return tmp_path / "leg-reach.toml"


def test_the_leg_starts_at_its_pose_and_moves_both_joints_onto_their_targets(tmp_path):
    """Both joints started at rest at (0, 10) deg, the hip moved onto 25 deg (minimum jerk),
    the knee ramped onto 40 deg, both over 1.5 s: each ends on its target (measured 0.0004 and
    0.0000 deg after 2 s of hold), overshoots it by under a degree and tracks the moves to
    2.1 and 1.3 deg (the joints load each other through the off-diagonal inertia)."""
    metrics, trace, plant = simulate_scenario(load_scenario(_leg_reach(tmp_path)))
    assert metrics["compiled_tick_fraction"] >= 1.0 - 10 / len(trace["t"])  # but the MPCs' first period
    for axis, start in (("hip", 0.0), ("knee", 10.0)):
        n = _reach_numbers(trace, axis)
        assert n["start"] == pytest.approx(start, abs=1e-3) and n["rest_before"] < 0.05, (axis, n)
        assert abs(n["final_error"]) < 0.01 and n["overshoot"] < 1.0 and n["max_error"] < 3.0, (axis, n)


def test_a_start_away_from_the_reference_is_a_step_there():
    """start_deg puts the joint there at rest (the chambers holding it); a reference elsewhere
    at t = 0 is a step the controller takes from there. Without start_deg: the reference."""
    _, _, _, x0 = build_run(load_scenario("pendulum-hold", ["duration_s=1"]))
    assert x0 is None
    scn = load_scenario("pendulum-hold", ["duration_s=1", "joints.shoulder.start_deg=-10"])
    _, _, _, x0 = build_run(scn)
    assert x0 == [pytest.approx(math.radians(-10.0))]
    _, trace, plant = simulate_scenario(scn)
    assert math.degrees(trace["shoulder"][0]) == pytest.approx(-10.0, abs=1e-3)
    assert trace["shoulder_ref"][0] == pytest.approx(math.radians(10.0))
    assert abs(math.degrees(trace["shoulder"][-1]) - 10.0) < 5.0  # the 20 deg step taken (overshooting)


def test_start_keys_by_unit_and_range():
    """A hinge takes start_deg, a slide start_m; outside the stroke's range is named."""
    with pytest.raises(ValueError, match=r"joints.shoulder.start_deg = 40.0: outside the shoulder range "
                                         r"\[-25.94 deg, 27.90 deg\]"):
        load_scenario("pendulum-hold", ["joints.shoulder.start_deg=40"])
    with pytest.raises(ValueError, match=r"'joints.shoulder.start_m' is not a key .*start_deg"):
        load_scenario("pendulum-hold", ["joints.shoulder.start_m=0.01"])
    with pytest.raises(ValueError, match=r"joints.shoulder.start_deg = 'low': must be a number"):
        load_scenario("pendulum-hold", ["joints.shoulder.start_deg='low'"])


@pytest.mark.parametrize("sets, match", [
    (["joints.shoulder.reference.kind=setpoints", "joints.shoulder.reference.times_s=[0, 1]",
      "joints.shoulder.reference.values_deg=[0]"], r"values_deg = \[0\]: 1 values for 2 times"),
    (["joints.shoulder.reference.kind=setpoints", "joints.shoulder.reference.times_s=[0, 2, 1]",
      "joints.shoulder.reference.values_deg=[0, 5, 10]"], r"times_s = \[0, 2, 1\]: must increase"),
    (["joints.shoulder.reference.kind=setpoints", "joints.shoulder.reference.times_s=[0, 1, 1.5]",
      "joints.shoulder.reference.values_deg=[0, 5, 10]", "joints.shoulder.reference.rise_s=1"],
     r"rise_s = 1.0: the move from 1 s lasts past the next set point at 1.5 s"),
    (["joints.shoulder.reference.kind=setpoints", "joints.shoulder.reference.times_s=[0, 12]",
      "joints.shoulder.reference.values_deg=[0, 5]"], r"times_s\[1\] = 12: must lie in the run, \[0, 9\) s"),
    (["joints.shoulder.reference.kind=setpoints", "joints.shoulder.reference.times_s=[0, 1]",
      "joints.shoulder.reference.values_deg=[0, 50]"], r"reaches 50.00 deg at t = 1.000 s, outside the shoulder range"),
    (["joints.shoulder.reference.kind=setpoints", "joints.shoulder.reference.times_s=[0, 1]",
      "joints.shoulder.reference.values_deg=[0, 5]", "joints.shoulder.reference.rise_s=-1"], r"reference.rise_s = -1: must be >= 0 s"),
    (["joints.shoulder.reference.kind=ramp", "joints.shoulder.reference.from_deg=0",
      "joints.shoulder.reference.to_deg=10"], r"reference.duration_s: missing \(a 'ramp' reference needs"),
    (["joints.shoulder.reference.kind=move", "joints.shoulder.reference.from_deg=0",
      "joints.shoulder.reference.to_deg=10", "joints.shoulder.reference.duration_s=0"], r"reference.duration_s = 0: must be > 0 s"),
    (["joints.shoulder.reference.kind=move", "joints.shoulder.reference.from_deg=0",
      "joints.shoulder.reference.to_deg=40", "joints.shoulder.reference.duration_s=1"], r"reaches 40.00 deg"),
    (["joints.shoulder.reference.kind=ramp", "joints.shoulder.reference.from=0"], r"'joints.shoulder.reference.from' is not a key .*did you mean 'joints.shoulder.reference.from_deg'"),
])
def test_bad_moves_are_named(sets, match):
    with pytest.raises(ValueError, match=match):
        load_scenario("pendulum-hold", sets)


def test_the_tables_build_the_references_in_axis_units():
    """A hinge's degrees become radians; times and rise stay seconds."""
    scn = load_scenario("tilt-reach")
    assert scn.axes["lift"].reference == SetPoints(
        (0.0, 0.5, 6.5), tuple(math.radians(v) for v in (-5.0, 18.0, 5.0)), 1.5)
    sets = [s.format(kind="ramp") for s in PENDULUM_REACH]
    assert load_scenario("pendulum-lift", sets).axes["shoulder"].reference == Ramp(
        math.radians(-20.0), math.radians(15.0), 0.5, 2.0)
    sets = [s.format(kind="move") for s in PENDULUM_REACH]
    assert load_scenario("pendulum-lift", sets).axes["shoulder"].reference == Move(
        math.radians(-20.0), math.radians(15.0), 0.5, 2.0)


# -- events and keys with --set ------------------------------------------------------------------
def _pushes(scn):
    return [e for e in scn.events if hasattr(e, "force_n")]


def _bound_changes(scn):
    return [e for e in scn.events if hasattr(e, "params")]


def test_set_reaches_a_custom_robots_events():
    """--set changes a push's field, appends a push (index = their number), changes a bound
    change's parameter and appends one (its params as an inline table); what an event cannot
    take is named."""
    scn = load_scenario("pendulum-hold", ["pushes.0.force_n=[0,0,-12]"])
    assert [p.force_n for p in _pushes(scn)] == [(0.0, 0.0, -12.0), (0.0, 0.0, -10.0)]
    scn = load_scenario("pendulum-hold", ["pushes.2.link=load", "pushes.2.start_s=8.2",
                                          "pushes.2.duration_s=0.5", "pushes.2.force_n=[0,0,-5]"])
    assert [(p.start_s, p.force_n) for p in _pushes(scn)][2] == (8.2, (0.0, 0.0, -5.0))
    scn = load_scenario("pendulum-hold", ["bound_changes.0.params.k_max_nm_per_rad=25"])
    assert _bound_changes(scn)[0].params == {"k_max_n_per_m": 25.0}
    scn = load_scenario("pendulum-hold", ["bound_changes.1.t_s=7", "bound_changes.1.joint=shoulder",
                                          "bound_changes.1.params={k_max_nm_per_rad=30.0}"])
    assert [(b.t_s, b.params) for b in _bound_changes(scn)] == [(4.5, {"k_max_n_per_m": 20.0}),
                                                                  (7.0, {"k_max_n_per_m": 30.0})]
    for sets, match in ((["bound_changes.0.params.horizon=10"], r"cannot change it during a run"),
                        (["pushes.0.link=arm"], r"pushes.0.link = 'arm': must be one of \['load'\]"),
                        (["pushes.3.link=load"], r"'pushes.3.link' is not a key"),
                        (["pushes.0.start_s=20"], r"pushes.0"),
                        (["impacts.0.t_s=1"], r"'impacts.0.t_s' is not a key of this custom scenario")):
        with pytest.raises(ValueError, match=match):
            load_scenario("pendulum-hold", sets)


def test_a_set_push_acts_in_the_run():
    """The changed push (12 N instead of 10 N) loads the joint 1.2 times as much (to 0.2 %: it
    deflects the raised arm further towards the horizontal, which lengthens the lever)."""
    loads = [simulate_scenario(load_scenario("pendulum-hold", ["duration_s=4.5"] + sets))[0]["pushes"][0]
             ["axes"]["shoulder"]["load"] for sets in ([], ["pushes.0.force_n=[0,0,-12]"])]
    assert loads[1] / loads[0] == pytest.approx(1.2, rel=3e-3)


def _generic(key: str, doc: dict) -> str:
    """A key as docs/your_robot.md lists it: the axis as <axis>, an event index as <i>, a
    controller's parameters as controller.<p> / params.<p>."""
    parts = key.split(".")
    if parts[0] == "joints":
        parts[1] = "<axis>"
        if parts[2] == "controller" and parts[3] != "name":
            parts[3:] = ["<p>"]
    elif parts[:2] == ["plant", "actuator"]:  # ActuatorParams over every cylinder
        parts[2:] = ["<path>"]
    elif parts[0] in ("pushes", "impacts", "bound_changes"):
        parts[1] = "<i>"
        if len(parts) > 3 and parts[2] == "params":
            parts[3:] = ["<p>"]
    return ".".join(parts)


@pytest.mark.parametrize("name", CUSTOM_SCENARIOS)
def test_the_docs_list_every_key_a_custom_scenario_takes(name):
    """Every key --set accepts on the bundled robots' scenarios (and every reference kind's
    keys, on a hinge and on a slide) is in docs/your_robot.md's list, as `key`."""
    path = ROOT / "scenarios" / f"{name}.toml"
    doc = read_toml(path, "scenario")
    plant_part("custom").resolve_paths(doc["plant"], path.parent)
    keys = {_generic(k, doc) for k in override_keys(doc)}
    for unit in ("rad", "m"):
        for kind in set(REFERENCE_FIELDS) - {"steps"}:  # valve voltages: not on a joint
            keys |= set(reference_keys(unit, kind, "joints.<axis>.reference"))
    keys |= {"joints.<axis>.start_m"}
    missing = sorted(k for k in keys if f"`{k}`" not in DOC)
    assert not missing, missing


def test_every_set_example_of_the_docs_loads(monkeypatch):
    """The example column of the docs' key list: each --set example loads on pendulum-hold
    (from the repository's root: --set paths are relative to the working directory)."""
    monkeypatch.chdir(ROOT)
    section = DOC[DOC.index("## Every key of a custom scenario"):]
    section = section[:section.index("\n## ", 3)]
    examples = re.findall(r"^\|[^|]+\|[^|]+\|[^|]+\| (`--set .*`) \|$", section, flags=re.M)
    assert len(examples) > 20, len(examples)
    for cell in examples:
        sets = [s.strip(" `") for s in cell.split("--set ")[1:]]
        load_scenario("pendulum-hold", sets)


# -- the docs' example robot ---------------------------------------------------------------------
def test_the_tilt_tray_starts_at_rest_and_moves_its_box_onto_each_set_point(recwarn):
    """scenarios/tilt-reach.toml, written from docs/your_robot.md: the tray starts at rest at
    -5 deg, the box is moved onto 18 deg (1.5 s minimum-jerk) and later onto 5 deg; it tracks
    the moves to 0.15 deg (measured 0.147), and under the 10 N push it is as stiff as its
    200 N m/rad bound (measured 200.6). No warning: its 20 mm bore has its friction given, its
    inertia (0.099 kg m^2) suits the MPC at 100 Hz."""
    metrics, trace, plant = simulate_scenario(load_scenario("tilt-reach"))
    t, q = trace["t"], np.degrees(trace["lift"])
    assert q[0] == pytest.approx(-5.0, abs=1e-3) and np.ptp(q[t < 0.5]) < 0.01
    for until, target in ((4.0, 18.0), (9.0, 5.0)):
        assert np.mean(q[(t >= until - 0.5) & (t < until)]) == pytest.approx(target, abs=0.02)
    assert metrics["joints"]["lift"]["max_abs_error_deg"] < 0.2
    (push,) = metrics["pushes"]
    assert push["axes"]["lift"]["stiffness"] == pytest.approx(200.0, rel=0.05)
    assert metrics["compiled_tick_fraction"] >= 1.0 - 10 / len(trace["t"])  # but the MPC's first period
    assert not [w for w in recwarn if "tilt" in str(w.message)]
    assert main(["robot", str(ROOT / "models" / "tilt.xml"), str(ROOT / "models" / "tilt_actuators.toml")]) == 0
