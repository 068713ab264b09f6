"""Identification of a robot's cylinder (issue 30), a cylinder at a time with the other joints
clamped: the arm's theta13 cylinder and the tilt robot's (models/tilt.xml) lift cylinder, each
logged with hidden valve and dead-volume values and identified blind from the scenario's own
(default) values. The clamped phases alone (valve steps at two positions): the flow area within
5 %, the dead volumes within 10 % (issue 30's tolerances, ``pneuarm.study.recovery.TOLERANCE``)."""

from dataclasses import replace
from pathlib import Path

from pneuarm.identify.estimate import estimate
from pneuarm.identify.fit import base_values
from pneuarm.identify.program import Program, ProgramParams, Valve, build_program
from pneuarm.identify.rig import run_program
from pneuarm.identify.target import plant_actuator, robot_target
from pneuarm.study.recovery import TOLERANCE

ROOT = Path(__file__).resolve().parents[1]
CHECKED = ("area", "v_dead_a", "v_dead_b")


def clamp_program(plant, axis: int) -> Program:
    """The program's clamped part (3 openings at two positions), without its free phases."""
    act = plant_actuator(plant, axis)
    prog = build_program(ProgramParams(step_levels=3, run_count=2, holdout=False), act.cylinder.stroke_m,
                         Valve(act.valve.u_offset_v, act.valve.u_min_v, act.valve.u_max_v))
    last = max(i for i, ph in enumerate(prog.phases) if ph.kind == "clamp")
    return replace(prog, phases=prog.phases[:last + 1])


def identify_hidden(hidden, axis_name: str, base):
    """Log the clamped program on ``hidden`` (target, plant); identify it on ``base``'s values."""
    target, plant = hidden
    axis = [a.name for a in plant.axes].index(axis_name)
    log = run_program(plant, axis, clamp_program(plant, axis), seed=5)
    est = estimate(log, base, groups=("valve", "volumes"))
    return est, base_values(target), base_values(base)


def check(est, truth, base) -> None:
    for name in CHECKED:
        assert abs(base[name] / truth[name] - 1) > 0.2, name  # the base is far from the hidden value
        assert name in est.fitted, (name, est.undetermined.get(name))
        assert abs(est.values[name] / truth[name] - 1) <= TOLERANCE[name], (name, est.values[name], truth[name])


def test_arm_cylinder_theta13_is_identified_with_the_other_joint_clamped():
    hidden = robot_target("arm-track", "theta13", (
        "plant.actuator.valve.plant_area_max_m2=4.5e-6", "plant.arm.cylinder1.dead_volume_cap_m3=2.8e-6",
        "plant.arm.cylinder1.dead_volume_rod_m3=5.5e-6"))
    base, _ = robot_target("arm-track", "theta13")
    assert base.hold and base.load.gravity_n.any()  # theta35 held; the load carries the arm's gravity
    check(*identify_hidden(hidden, "theta13", base))


def _tilt_scenario(directory: Path, extra_valve: str = "", extra_cylinder: str = "") -> Path:
    """tilt-reach with the model and an actuator table of ``directory`` (hidden values added)."""
    table = (ROOT / "models" / "tilt_actuators.toml").read_text()
    table = table.replace("[cylinders.lift.actuator.cylinder]\n", "[cylinders.lift.actuator.cylinder]\n" + extra_cylinder)
    if extra_valve:
        table += "\n[cylinders.lift.actuator.valve]\n" + extra_valve
    (directory / "tilt_actuators.toml").write_text(table)
    scenario = (ROOT / "scenarios" / "tilt-reach.toml").read_text()
    scenario = scenario.replace('"../models/tilt.xml"', f'"{ROOT / "models" / "tilt.xml"}"')
    scenario = scenario.replace('"../models/tilt_actuators.toml"', f'"{directory / "tilt_actuators.toml"}"')
    assert str(directory) in scenario
    path = directory / "tilt.toml"
    path.write_text(scenario)
    return path


def test_custom_robot_cylinder_is_identified(tmp_path):
    (tmp_path / "hidden").mkdir()
    (tmp_path / "base").mkdir()
    hidden = robot_target(str(_tilt_scenario(tmp_path / "hidden", "plant_area_max_m2 = 3.5e-6\n",
                                             "dead_volume_cap_m3 = 5.5e-6\ndead_volume_rod_m3 = 2.5e-6\n")), "lift")
    base, _ = robot_target(str(_tilt_scenario(tmp_path / "base")), "lift")
    assert base.plant == "custom" and base.prefix["valve"] == "cylinders.lift.actuator.valve"
    check(*identify_hidden(hidden, "lift", base))
