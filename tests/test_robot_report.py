"""``pneuarm robot``'s report (issue 28): each joint's inertia and its spread, the seal friction
it applies, the MPC rate its inertia needs, and the warnings where the defaults do not suit:
a hinge too light for the MPC's rate (the boundary measured by scripts/robot_rate_study.py,
checked here on both sides), the 27 mm test cylinder's friction on another bore."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from pneuarm.cli import main
from pneuarm.plants.custom.report import (
    RobotWarning,
    describe,
    mpc_min_inertia,
    scaled_friction,
    suggested_rate_hz,
)
from pneuarm.plants.custom.robot import load_robot
from pneuarm.scenarios.run import build_run, simulate_scenario
from pneuarm.scenarios.schema import load_scenario

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
PENDULUM = (MODELS / "pendulum.xml", MODELS / "pendulum_actuators.toml")
TILT = (MODELS / "tilt.xml", MODELS / "tilt_actuators.toml")
LIFT_MPC = """[joints.shoulder.controller]
name = "mpc-v1"
k_max_nm_per_rad = 1000.0
b_max_nms_per_rad = 3.0
f_max_nm = 10.0
du_max_nm = 0.5
kf_sigma_x_rad = 1e-4
kf_sigma_f_nm = 0.05
kf_sigma_u_nm = 0.05
kf_sigma_d_nm_per_s = 50.0
integral_clamp_rad_s = 0.05
rate_hz = {rate}
"""


def light_pendulum(folder: Path, inertia_kg_m2: float) -> Path:
    """The pendulum without gravity, its arm's inertia set (scripts/robot_rate_study.py)."""
    text = PENDULUM[0].read_text().replace('gravity="0 0 -9.81"', 'gravity="0 0 0"').replace(
        '<joint name="shoulder"', f'<inertial pos="0 0 0" mass="1" diaginertia="{inertia_kg_m2:g} '
        f'{inertia_kg_m2:g} {inertia_kg_m2:g}"/>\n        <joint name="shoulder"')
    (folder / "light.xml").write_text(text)
    return folder / "light.xml"


def _scenario(folder: Path, rate_hz: float) -> Path:
    (folder / "s.toml").write_text(
        f'duration_s = 3.0\nseed = 0\n[plant]\nname = "custom"\nmodel = "light.xml"\n'
        f'actuators = "{PENDULUM[1]}"\n' + LIFT_MPC.format(rate=float(rate_hz))
        + '[joints.shoulder.reference]\nkind = "move"\nfrom_deg = -10.0\nto_deg = 10.0\n'
          't0_s = 0.2\nduration_s = 1.0\n')
    return folder / "s.toml"


def test_describe_reports_inertia_friction_and_rate():
    """The pendulum: its inertia m l^2 + the bar's (1.0 x 0.40^2 + 0.3 x 0.40^2 / 3 + the
    box's and the capsule's own) the same over the range (a hinge of one body); the default
    seal friction 5.3 N at the piston is 5.3 N x the moment arm at the joint (0.227 to 0.318
    N m over 42.8-60 mm); 100 Hz suits it. On the leg the hip's inertia spreads with the knee
    angle; the knee's does not (the joints beyond a joint change its inertia)."""
    (row,) = describe(load_robot(*PENDULUM))
    assert row["inertia_mid"] == pytest.approx(1.0 * 0.4**2 + 0.3 * 0.4**2 / 3, rel=0.01)
    assert row["inertia_min"] == pytest.approx(row["inertia_max"], rel=1e-9)
    assert row["friction_n"] == 5.3
    assert row["friction_joint_min"] == pytest.approx(5.3 * row["arm_min_mm"] / 1e3, rel=1e-12)
    assert row["friction_joint_max"] == pytest.approx(5.3 * 0.060, rel=1e-3)
    assert row["mpc_rate_hz"] == 100.0
    hip, knee = describe(load_robot(MODELS / "leg.xml", MODELS / "leg_actuators.toml"))
    assert hip["inertia_max"] > 1.05 * hip["inertia_min"]
    assert hip["inertia_min"] <= hip["inertia_mid"] <= hip["inertia_max"]
    assert knee["inertia_max"] == pytest.approx(knee["inertia_min"], rel=1e-9)


def test_the_rate_boundary_and_its_suggestions():
    """J_min = 16 kg m^2 s^-1.5 x T^1.5 (docs/your_robot.md): 0.016 kg m^2 at 100 Hz, 5.1e-4
    at 1000 Hz; the suggested rate is the lowest of the loop's divisors that suits."""
    assert mpc_min_inertia(100.0) == pytest.approx(0.016)
    assert mpc_min_inertia(1000.0) == pytest.approx(16 * 1e-3**1.5)
    assert suggested_rate_hz(0.177) == 100.0 and suggested_rate_hz(3e-3) == 500.0
    assert suggested_rate_hz(6e-3) == 200.0 and math.isnan(suggested_rate_hz(1.7e-4))


def test_a_light_joint_is_warned_of_and_the_warning_is_right(tmp_path):
    """A 3e-3 kg m^2 joint under the docs' MPC at 100 Hz (below J_min = 0.016): pneuarm robot
    warns and suggests 500 Hz; loading the scenario warns too. Run both ways: at 100 Hz the
    force reference flips sign on every step of the hold with ~5 N RMS (the rate limit's
    du_max bang-bang; measured 1.00 / 4.9 N); at the suggested 500 Hz it holds (measured
    0.44 flips, 0.18 N, 0.002 deg)."""
    model = light_pendulum(tmp_path, 3e-3)
    (row,) = describe(load_robot(model, PENDULUM[1]))
    assert row["inertia_min"] == pytest.approx(3e-3, rel=1e-6) and row["mpc_rate_hz"] == 500.0
    numbers = {}
    for rate in (100.0, 500.0):
        scn = load_scenario(_scenario(tmp_path, rate))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _, trace, _ = simulate_scenario(scn)
        told = [str(w.message) for w in caught if issubclass(w.category, RobotWarning)]
        assert len(told) == (1 if rate == 100.0 else 0), told
        if told:
            assert "below the 0.016 kg m^2 under which the per-joint MPC at 100 Hz" in told[0]
            assert "rate_hz = 500" in told[0]
        t = trace["t"]
        steps = np.flatnonzero((np.arange(len(t)) % round(1000 / rate) == 0) & (t >= 1.5))
        f = trace["shoulder_f_ref"][steps]
        numbers[rate] = (float(np.mean(np.sign(f[1:]) != np.sign(f[:-1]))), float(np.sqrt(np.mean(f**2))))
    assert numbers[100.0][0] > 0.9 and numbers[100.0][1] > 3.0, numbers
    assert numbers[500.0][0] < 0.6 and numbers[500.0][1] < 1.0, numbers


def test_pneuarm_robot_warns_of_a_joint_too_light_for_any_rate(tmp_path, capsys):
    """The issue's 1.7e-4 kg m^2 joint: no rate of the 1 kHz loop suits it."""
    assert main(["robot", str(light_pendulum(tmp_path, 1.7e-4)), str(PENDULUM[1])]) == 0
    out = capsys.readouterr().out
    assert "warning: shoulder: its inertia 0.00017 kg m^2" in out and "no rate of the 1 kHz loop suits it" in out
    assert "mpc_rate_hz" in out and "nan" in out


def test_the_test_cylinders_friction_on_another_bore_is_warned_of(tmp_path, capsys):
    """The tilt tray's 20 mm bore without its friction table: the 27 mm cylinder's 5.3 N are
    named with what they scale to by the seal perimeter (x 20/26.99 = 3.93 N); with the table
    (models/tilt_actuators.toml) or the 27 mm bore: no warning."""
    text = TILT[1].read_text()
    bare = text[:text.index("[cylinders.lift.actuator.friction]")] + text[text.index("[links]"):]
    (tmp_path / "bare.toml").write_text(bare)
    robot = load_robot(TILT[0], tmp_path / "bare.toml")
    assert not robot.cylinders[0].friction_given
    assert scaled_friction(robot.cylinders[0]).f_coulomb_n == pytest.approx(5.3 * 0.020 / 0.0269875)
    assert main(["robot", str(TILT[0]), str(tmp_path / "bare.toml")]) == 0
    out = capsys.readouterr().out
    assert "warning: lift: no seal friction given" in out and "to a 20 mm bore" in out
    assert "F_S 3.93 N" in out and "[cylinders.lift.actuator.friction]" in out
    for table in (TILT[1], PENDULUM[1]):
        model = TILT[0] if table == TILT[1] else PENDULUM[0]
        assert main(["robot", str(model), str(table)]) == 0
        assert "warning" not in capsys.readouterr().out
    given = bare.replace("[links]", "[defaults.actuator.friction]\nf_coulomb_n = 4.0\n[links]")
    (tmp_path / "given.toml").write_text(given)
    assert load_robot(TILT[0], tmp_path / "given.toml").cylinders[0].friction_given


@pytest.mark.parametrize("name", ["pendulum-hold", "pendulum-lift", "leg-hold", "tilt-reach"])
def test_the_bundled_robots_load_without_warnings(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RobotWarning)
        build_run(load_scenario(name, ["duration_s=1"]))


def test_an_mpc_left_at_the_piston_unit_defaults_is_warned_of(tmp_path):
    """pendulum-hold's MPC with only its name: its K_max, B_max, f_max and du_max are the
    testbed's piston figures, read in joint units; loading the scenario names them."""
    text = (ROOT / "scenarios" / "pendulum-hold.toml").read_text().replace('"../models/', f'"{MODELS}/')
    head, rest = text.split("[joints.shoulder.controller]")
    (tmp_path / "s.toml").write_text(head + '[joints.shoulder.controller]\nname = "mpc-v1"\n'
                                     + rest[rest.index("[joints.shoulder.reference]"):rest.index("[[pushes]]")])
    with pytest.warns(RobotWarning) as caught:
        build_run(load_scenario(tmp_path / "s.toml"))
    (message,) = [str(w.message) for w in caught]
    for name in ("k_max_nm_per_rad = 5000", "b_max_nms_per_rad = 100", "f_max_nm = 100", "du_max_nm = 10"):
        assert name in message, message


def test_the_tendon_crr_arm_is_below_the_boundary_and_warned_of():
    """The CRR arm as a tendon robot (massless cylinders): theta13 0.014-0.033 kg m^2 and
    theta35 0.0081 kg m^2, below J_min = 0.016 at 100 Hz: the report suggests 125 and 200 Hz,
    and its scenarios (run at 100 Hz) warn as they load."""
    from pneuarm.plants.custom.crr import crr_robot
    from pneuarm.study.crr_tendon import custom_crr_scenario

    rows = describe(crr_robot())
    assert [r["mpc_rate_hz"] for r in rows] == [125.0, 200.0]
    assert rows[1]["inertia_min"] == pytest.approx(0.00813, rel=1e-3)
    with pytest.warns(RobotWarning) as caught:
        build_run(custom_crr_scenario("arm-track", ("duration_s=0.1",)))
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 2, messages
    assert "theta13: its inertia 0.014 kg m^2" in messages[0] and "rate_hz = 125" in messages[0]
    assert "theta35: its inertia 0.00813 kg m^2" in messages[1] and "rate_hz = 200" in messages[1]


def test_the_rate_warning_is_for_the_measured_mpc_only(tmp_path):
    """The boundary is measured on mpc-v1: the 3e-3 kg m^2 joint at 100 Hz under mpc-v2 (same
    settings) is not warned of its rate (docs: not measured); mpc-v2 left at the piston-unit
    defaults is (its bounds are MPCParams' too)."""
    light_pendulum(tmp_path, 3e-3)
    path = _scenario(tmp_path, 100.0)
    text = path.read_text()
    path.write_text(text.replace('name = "mpc-v1"', 'name = "mpc-v2"'))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RobotWarning)
        build_run(load_scenario(path))
    head, tail = text.split("[joints.shoulder.controller]")
    path.write_text(head + '[joints.shoulder.controller]\nname = "mpc-v2"\n'
                    + tail[tail.index("[joints.shoulder.reference]"):])
    with pytest.warns(RobotWarning) as caught:
        build_run(load_scenario(path))
    (message,) = [str(w.message) for w in caught]
    assert "piston-unit defaults" in message and "below the" not in message, message
