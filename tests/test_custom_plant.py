"""Bring your own robot (issue 16): MJCF + actuator table -> a pneumatic plant.

The pendulum of ``models/pendulum.xml`` is an analytic case: its cylinder runs from the pivot
(0, -0.15) m to a pin 0.06 m along the arm, so the pin-to-pin length is
L(q) = sqrt(0.06² + 0.15² + 2 · 0.06 · 0.15 sin q), the moment arm dL/dq = 0.009 cos q / L and
the gravity load g(q) = 9.81 (1.0 · 0.40 + 0.3 · 0.20) cos q.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
from fake_viewer import FakeViewer

from pneuarm.cli import main
from pneuarm.plants.custom.plant import CustomPlant
from pneuarm.plants.custom.robot import load_robot
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import load_scenario

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
PENDULUM = (MODELS / "pendulum.xml", MODELS / "pendulum_actuators.toml")
LEG = (MODELS / "leg.xml", MODELS / "leg_actuators.toml")


def pendulum_length(q):
    return np.sqrt(0.06**2 + 0.15**2 + 2 * 0.06 * 0.15 * np.sin(q))


def test_pendulum_geometry_matches_the_analytic_maps():
    robot = load_robot(*PENDULUM)
    (cyl,) = robot.cylinders
    stroke = cyl.actuator.cylinder.stroke_m
    for q, length in ((cyl.q_retracted, cyl.length0_m), (cyl.q_extended, cyl.length0_m + stroke)):
        exact = math.asin((length**2 - 0.06**2 - 0.15**2) / (2 * 0.06 * 0.15))
        assert q == pytest.approx(exact, abs=1e-12)
    plant = CustomPlant(robot)
    plant.reset([0.0], np.random.default_rng(0))
    qs = np.linspace(*cyl.range, 41)
    arms = np.array([plant.moment_arms([q])[0] for q in qs])
    np.testing.assert_allclose(arms, 0.009 * np.cos(qs) / pendulum_length(qs), rtol=1e-12, atol=1e-15)
    g = np.array([plant.gravity_torque([q])[0] for q in qs])
    np.testing.assert_allclose(g, 9.81 * (1.0 * 0.40 + 0.3 * 0.20) * np.cos(qs), rtol=1e-12)
    info = plant.info(0, 0.01, at=np.array([0.2]))
    assert info.stiffness_n_per_m == pytest.approx(9.81 * 0.46 * math.sin(0.2), rel=1e-6)  # -dg/dq


def test_the_compiled_control_state_is_mujocos_at_any_state():
    """``control_state`` (compiled: the actuator moments and ``mj_rne`` at rest through MuJoCo's
    C API) at states the robot moves through: the pendulum's against the analytic maps, the
    leg's (two joints, cross-coupled) against ``moment_arms`` and ``gravity_torque`` (MuJoCo's
    Python bindings) bit for bit, the rates the true ones; with a differentiated velocity
    the rates are the sensor's."""
    from pneuarm.params import SensorParams

    plant = CustomPlant(load_robot(*PENDULUM))
    plant.reset([0.0], np.random.default_rng(0))
    for q, qd in ((-0.3, 0.7), (0.2, -1.5), (0.5, 0.0)):
        plant.data.qpos[plant._qadr] = q
        plant.data.qvel[plant._dadr] = qd
        plant._advance.forward()
        cs = plant.control_state()
        assert (cs.q[0], cs.q_dot[0]) == (q, qd)
        assert cs.moment_arms[0] == pytest.approx(0.009 * math.cos(q) / pendulum_length(q), rel=1e-12)
        assert cs.gravity[0] == pytest.approx(9.81 * 0.46 * math.cos(q), rel=1e-12)
    leg = CustomPlant(load_robot(*LEG))
    rng = np.random.default_rng(1)
    leg.reset([0.5 * (lo + hi) for lo, hi in leg.ranges], rng)
    for _ in range(4):
        leg.advance(50, rng.uniform(2.0, 8.0, 2))
        cs = leg.control_state()
        assert np.array_equal(cs.q, leg.q) and np.array_equal(cs.q_dot, leg.q_dot)
        assert np.array_equal(cs.moment_arms, leg.moment_arms())
        assert np.array_equal(cs.gravity, leg.gravity_torque(leg.q))
        assert np.all(cs.q_dot != 0.0) and np.all(cs.gravity != 0.0)
    noisy = CustomPlant(load_robot(*PENDULUM), SensorParams(velocity="differentiated"))
    noisy.reset([0.1], np.random.default_rng(0))
    noisy.advance(20, np.array([7.0]))
    noisy.measure()
    assert noisy.control_state().q_dot[0] == noisy._sensing.v[0] != noisy.q_dot[0]


def _assert_bound_held(metrics, tol):
    for push in metrics["pushes"]:
        for axis, row in push["axes"].items():
            assert row["stiffness"] == pytest.approx(row["k_max"], rel=tol), (axis, push["start_s"], row)
            assert row["deflection"] == pytest.approx(row["predicted"], rel=tol)


def _no_warnings(plant):
    assert all(w.number == 0 for w in plant.data.warning), [w.number for w in plant.data.warning]


def test_pendulum_holds_its_load_and_its_stiffness_bound():
    """pendulum-hold: the raised load held to 0.1 deg, and under a 10 N push (3.9 N m) the joint
    is as stiff as its bound, 40 then 20 N m/rad, within 5 % (measured 40.0 and 20.4)."""
    metrics, trace, plant = simulate_scenario(load_scenario("pendulum-hold"))
    _no_warnings(plant)
    before = (trace["t"] >= 0.5) & (trace["t"] < 1.5)  # held before the first push
    assert np.max(np.abs(trace["shoulder"] - trace["shoulder_ref"])[before]) < math.radians(0.05)
    assert metrics["joints"]["shoulder"]["rmse_deg"] < 0.1
    assert [p["axes"]["shoulder"]["k_max"] for p in metrics["pushes"]] == [40.0, 20.0]
    _assert_bound_held(metrics, 0.05)
    assert metrics["mpc"]["fallback_steps"] == 0


def test_leg_holds_its_pose_and_both_bounds():
    """leg-hold: an 8 N push on the foot loads hip and knee; each joint's stiffness is its
    bound within 12 % (measured 27.6/15.7, then 30.4/7.8 against 30/15 and 30/7.5)."""
    metrics, trace, plant = simulate_scenario(load_scenario("leg-hold"))
    _no_warnings(plant)
    before = (trace["t"] >= 0.5) & (trace["t"] < 1.5)  # held before the first push
    for joint in ("hip", "knee"):
        assert np.max(np.abs(trace[joint] - trace[joint + "_ref"])[before]) < math.radians(0.05)
    assert metrics["joints"]["hip"]["rmse_deg"] < 0.2
    assert metrics["joints"]["knee"]["rmse_deg"] < 1.5  # the knee recovers from a push in ~1.5 s
    assert [p["axes"]["knee"]["k_max"] for p in metrics["pushes"]] == [15.0, 7.5]
    _assert_bound_held(metrics, 0.12)


# -- the corpus of bad actuator tables ---------------------------------------------------------
PENDULUM_TABLE = PENDULUM[1].read_text()
LEG_TABLE = LEG[1].read_text()
SCENARIO = """duration_s = 1.0
seed = 0
[plant]
name = "custom"
model = "{model}"
actuators = "table.toml"
{joints}
"""
JOINT = """[joints.{a}.controller]
name = "pid"
[joints.{a}.reference]
kind = "constant"
value_deg = {deg}
"""


def _pendulum(old: str, new: str) -> str:
    assert old in PENDULUM_TABLE, old
    return PENDULUM_TABLE.replace(old, new, 1)


def _leg(old: str, new: str) -> str:
    assert old in LEG_TABLE, old
    return LEG_TABLE.replace(old, new, 1)


BAD_TABLES = {  # id: (robot, table text, MJCF edit or None, texts the error line must contain)
    "unknown-joint": ("pendulum", _pendulum('joint = "shoulder"', 'joint = "shouldr"'), None,
                      ("cylinders.shoulder.joint = 'shouldr'", "unknown joint", "did you mean 'shoulder'")),
    "unknown-site": ("pendulum", _pendulum('sites = ["pivot", "pin"]', 'sites = ["pivot", "pinn"]'), None,
                     ("cylinders.shoulder.sites", "unknown site 'pinn'")),
    "unknown-tendon": ("pendulum", _pendulum('sites = ["pivot", "pin"]', 'tendon = "rope"'), None,
                       ("cylinders.shoulder.tendon = 'rope'", "unknown tendon")),
    "sites-not-a-pair": ("pendulum", _pendulum('sites = ["pivot", "pin"]', 'sites = ["pivot"]'), None,
                         ("cylinders.shoulder.sites", "two site names")),
    "same-site-twice": ("pendulum", _pendulum('sites = ["pivot", "pin"]', 'sites = ["pin", "pin"]'), None,
                        ("cylinders.shoulder.sites", "two different sites")),
    "hinge-without-sites": ("pendulum", _pendulum('sites = ["pivot", "pin"]', ''), None,
                            ("cylinders.shoulder", "is a hinge", "needs sites")),
    "cannot-reach-retraction": ("pendulum", _pendulum("length_retracted_m = 0.135", "length_retracted_m = 0.05"), None,
                                ("cylinders.shoulder", "cannot reach full retraction", "length spans")),
    "cannot-reach-extension": ("pendulum", _pendulum("length_retracted_m = 0.135", "length_retracted_m = 0.17"), None,
                               ("cylinders.shoulder", "cannot reach full extension")),
    "stroke-too-long": ("pendulum", _pendulum("stroke_m = 0.0508", "stroke_m = 0.2"), None,
                        ("cylinders.shoulder", "cannot reach full extension")),
    "moment-arm-below-bound": ("pendulum", _pendulum("min_moment_arm_m = 0.02", "min_moment_arm_m = 0.05"), None,
                               ("cylinders.shoulder", "falls to 42.8 mm/rad at 27.90 deg, below min_moment_arm_m = 0.05")),
    "toggle-in-joint-range": ("pendulum", _pendulum("length_retracted_m = 0.135", "length_retracted_m = 0.15"),
                              ('range="-60 60"', 'range="-60 170"'),
                              ("cylinders.shoulder", "at 2 joint positions", "passes a toggle")),
    "unlimited-joint": ("pendulum", PENDULUM_TABLE, ('range="-60 60" ', ''),
                        ("cylinders.shoulder.joint = 'shoulder'", "has no range")),
    "negative-bore": ("pendulum", _pendulum("bore_m = 0.027", "bore_m = -0.027"), None,
                      ("cylinders.shoulder.actuator.cylinder.bore_m = -0.027", "must be > 0")),
    "rod-wider-than-bore": ("pendulum", _pendulum("rod_m = 0.0079", "rod_m = 0.03"), None,
                            ("cylinders.shoulder.actuator.cylinder.rod_m = 0.03", "smaller than bore_m")),
    "bore-as-text": ("pendulum", _pendulum("bore_m = 0.027", 'bore_m = "1 inch"'), None,
                     ("cylinders.shoulder.actuator.cylinder.bore_m", "must be a number")),
    "unknown-actuator-field": ("pendulum", _pendulum("bore_m = 0.027", "bore = 0.027"), None,
                               ("cylinders.shoulder.actuator.cylinder.bore", "did you mean")),
    "unknown-cylinder-field": ("pendulum", _pendulum('joint = "shoulder"', 'joint = "shoulder"\nstrok = 1'), None,
                               ("cylinders.shoulder.strok", "unknown field")),
    "missing-length": ("pendulum", _pendulum("length_retracted_m = 0.135", ""), None,
                       ("cylinders.shoulder.length_retracted_m", "missing")),
    "negative-length": ("pendulum", _pendulum("length_retracted_m = 0.135", "length_retracted_m = -0.1"), None,
                        ("cylinders.shoulder.length_retracted_m = -0.1",)),
    "bad-timestep": ("pendulum", _pendulum("timestep_s = 2e-4", "timestep_s = 3e-4"), None,
                     ("plant.timestep_s = 0.0003", "must divide")),
    "unknown-link-site": ("pendulum", _pendulum('load = "tip"', 'load = "tipp"'), None,
                          ("links.load = 'tipp'", "unknown site")),
    "bad-valve": ("pendulum", _pendulum("[links]", "[cylinders.shoulder.actuator.valve]\nu_offset_v = 11.0\n[links]"), None,
                  ("cylinders.shoulder.actuator.valve.u_offset_v = 11.0",)),
    "bad-default": ("leg", _leg("bore_m = 0.027", "bore_m = 0.0"), None,
                    ("defaults.actuator.cylinder.bore_m = 0.0",)),
    "two-cylinders-one-joint": ("leg", _leg('joint = "knee"', 'joint = "hip"'), None,
                                ("cylinders.knee.joint = 'hip'", "already driven by cylinders.hip")),
    "length-on-two-joints": ("leg", _leg('sites = ["knee_pivot", "shank_pin"]', 'sites = ["hip_pivot", "shank_pin"]'), None,
                             ("cylinders.knee", "also changes with joint(s) hip")),
    "no-cylinders": ("pendulum", "[plant]\ntimestep_s = 2e-4\n", None, ("cylinders: missing",)),
    "unknown-table": ("pendulum", PENDULUM_TABLE + "\n[cylinder.extra]\njoint = 'x'\n", None,
                      ("cylinder: unknown table", "did you mean 'cylinders'")),
}


@pytest.mark.parametrize("case", list(BAD_TABLES), ids=list(BAD_TABLES))
def test_bad_actuator_table_exits_2_naming_the_entry(case, tmp_path, capsys):
    robot, table, mjcf_edit, expect = BAD_TABLES[case]
    src = MODELS / f"{robot}.xml"
    model = tmp_path / f"{robot}.xml"
    text = src.read_text()
    if mjcf_edit:
        assert mjcf_edit[0] in text
        text = text.replace(*mjcf_edit)
    model.write_text(text)
    (tmp_path / "table.toml").write_text(table)
    joints = {"pendulum": [("shoulder", 0.0)], "leg": [("hip", 10.0), ("knee", 30.0)]}[robot]
    (tmp_path / "scn.toml").write_text(SCENARIO.format(
        model=model.name, joints="".join(JOINT.format(a=a, deg=d) for a, d in joints)))
    code = main(["run", "--scenario", str(tmp_path / "scn.toml"), "--out", str(tmp_path / "out")])
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (out, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "table.toml" in lines[0], lines[0]
    for text in expect:
        assert text in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def test_unknown_model_file_and_push_link_are_named(tmp_path, capsys):
    shutil.copy(PENDULUM[1], tmp_path / "table.toml")
    scn = SCENARIO.format(model="nowhere.xml", joints=JOINT.format(a="shoulder", deg=0.0))
    (tmp_path / "scn.toml").write_text(scn)
    assert main(["run", "--scenario", str(tmp_path / "scn.toml")]) == 2
    assert "nowhere.xml" in capsys.readouterr().err
    shutil.copy(PENDULUM[0], tmp_path / "pendulum.xml")
    scn = SCENARIO.format(model="pendulum.xml", joints=JOINT.format(a="shoulder", deg=0.0))
    (tmp_path / "scn.toml").write_text(scn + "\n[[pushes]]\nlink = \"arm\"\nstart_s = 0.1\n"
                                        "duration_s = 0.5\nforce_n = [0.0, 0.0, -1.0]\n")
    assert main(["run", "--scenario", str(tmp_path / "scn.toml")]) == 2
    err = capsys.readouterr().err
    assert "pushes.0.link = 'arm'" in err and "['load']" in err
    (tmp_path / "scn.toml").write_text(scn.replace("value_deg = 0.0", "value_deg = 40.0"))
    assert main(["run", "--scenario", str(tmp_path / "scn.toml")]) == 2
    assert "outside the shoulder range [-25.94 deg, 27.90 deg]" in capsys.readouterr().err


def test_the_kernel_sees_the_tendon_length_mujoco_applies_the_force_along():
    """After every substep the chambers belong to the current tendon length (no lag of one
    substep): the stroke the kernel used equals the length MuJoCo computes from qpos."""
    plant = CustomPlant(load_robot(*PENDULUM))
    plant.reset([0.1], np.random.default_rng(0))
    for _ in range(20):
        plant.advance(5, np.array([7.0]))  # the valve open: the arm swings up
    m, d = plant.model, mujoco.MjData(plant.model)
    d.qpos[:] = plant.data.qpos
    mujoco.mj_fwdPosition(m, d)
    (cyl,) = plant.robot.cylinders
    assert abs(plant.q_dot[0]) > 0.1
    assert plant.strokes[0] == pytest.approx(pendulum_length(plant.q[0]) - cyl.length0_m, abs=1e-12)
    assert d.actuator_length[0] == plant.data.actuator_length[0]


# -- the CRR arm as a custom plant ---------------------------------------------------------------
def test_crr_tendon_moment_arms_equal_the_exact_maps():
    """MuJoCo's tendon Jacobian against the hand-derived maps of geometry.py over the whole
    stroke of each cylinder. They agree to 1e-10 relative: the MJCF that build_arm_mjcf writes
    rounds every coordinate to 10 significant digits."""
    from pneuarm.plants.arm import geometry as geo
    from pneuarm.plants.arm.params import default_arm_params
    from pneuarm.plants.custom.crr import crr_robot

    arm = default_arm_params()
    robot = crr_robot(arm)
    plant = CustomPlant(robot)
    plant.reset([math.radians(40.0), math.radians(-120.0)], np.random.default_rng(0))
    for j, (rng, exact) in enumerate(((geo.theta13_range(arm), geo.moment_arm_1),
                                      (geo.theta35_range(arm), geo.moment_arm_2))):
        np.testing.assert_allclose(robot.cylinders[j].range, rng, rtol=0, atol=1e-9)
        qs = np.linspace(*robot.cylinders[j].range, 201)
        other = plant.q[1 - j]
        got = [plant.moment_arms([q, other] if j == 0 else [other, q])[j] for q in qs]
        np.testing.assert_allclose(got, exact(qs, arm), rtol=1e-9, atol=0)


def test_crr_tendon_accelerations_match_the_slider_crank_within_the_cylinder_inertia():
    """Under the same piston forces at rest, the tendon model's joint accelerations (MuJoCo)
    equal the closed-chain model's (App. D.3, Pinocchio) with massless cylinders, and differ
    from the full model's by exactly what the cylinder bodies add: M_c (θ̈_c - θ̈) = ΔM θ̈ + Δg,
    with ΔM, Δg the barrels' and pistons' share of M and g. That share is large on θ13 (up to
    85 % of M11: the 0.33 kg barrel 2a swings about P), about 10 % of M22 (inertia_difference)."""
    from pneuarm.plants.arm import geometry as geo
    from pneuarm.plants.arm.dynamics import FullArmDynamics
    from pneuarm.plants.arm.params import default_arm_params
    from pneuarm.plants.custom.crr import crr_robot, inertia_difference, massless_cylinders

    arm = default_arm_params()
    plant = CustomPlant(crr_robot(arm))
    m, d = plant.model, plant.data
    qadr = [m.joint(j).qposadr[0] for j in ("theta13", "theta35")]
    dadr = [m.joint(j).dofadr[0] for j in ("theta13", "theta35")]
    motors = [m.actuator(c.motor).id for c in plant.robot.cylinders]
    full, bare = FullArmDynamics(arm), FullArmDynamics(massless_cylinders(arm))
    worst = 0.0
    for t13 in np.linspace(*geo.theta13_range(arm), 4)[1:-1]:
        for t35 in np.linspace(*geo.theta35_range(arm), 4)[1:-1]:
            q = np.array([t13, t35])
            f = np.array([60.0, -25.0])
            mujoco.mj_resetData(m, d)
            d.qpos[qadr] = q
            d.ctrl[motors] = f
            mujoco.mj_forward(m, d)
            qdd_c = d.qacc[dadr]
            np.testing.assert_allclose(qdd_c, bare.forward_dynamics(q, [0, 0], f), rtol=1e-7)
            qdd = full.forward_dynamics(q, [0, 0], f)
            d_m = full.mass_matrix(q) - bare.mass_matrix(q)
            d_g = full.gravity(q) - bare.gravity(q)
            np.testing.assert_allclose(plant.mass_matrix(q) @ (qdd_c - qdd), d_m @ qdd + d_g,
                                       rtol=1e-6, atol=1e-9)
            worst = max(worst, float(np.max(np.abs(qdd_c - qdd) / np.abs(qdd))))
    assert worst > 0.05  # the cylinders' inertia is not negligible on this arm
    diff = inertia_difference(5, arm)
    assert 0.5 < diff["dM11_rel_max"] < 1.0 and 0.05 < diff["dM22_rel_max"] < 0.15


# -- a slide cylinder: the testbed written as a custom robot -------------------------------------
CART_XML = """<mujoco model="cart">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="cart" pos="0 0 0.08">
      <joint name="cart_x" type="slide" axis="1 0 0" range="0 {hi}"/>
      <inertial pos="0 0 0" mass="3.0" diaginertia="0.005 0.005 0.005"/>
    </body>
  </worldbody>
</mujoco>
"""


def test_a_slide_cylinder_reproduces_the_testbed(tmp_path):
    """The testbed's cart (3 kg on a slide joint, App. B.2) as a custom robot with one slide
    cylinder: under the same PID and sine its trace is the testbed plant's to round-off (the
    kernels differ only in how seal friction reaches the implicit integrator: dof_damping on
    the testbed, the motor's velocity bias here)."""
    from pneuarm.control.pid import PositionPID, PositionPIDParams
    from pneuarm.plants.testbed.plant import Testbed
    from pneuarm.references import Sine
    from pneuarm.sim.adapters import JointAdapter
    from pneuarm.sim.loop import AxisLoop, run_loop

    (tmp_path / "cart.xml").write_text(CART_XML.format(hi=0.0508))
    (tmp_path / "cart.toml").write_text('[cylinders.x]\njoint = "cart_x"\n')
    robot = load_robot(tmp_path / "cart.xml", tmp_path / "cart.toml")
    assert robot.units == ("m",) and robot.cylinders[0].range == (0.0, 0.0508)
    ref = Sine(bias_m=0.0254, amplitude_m=0.012, freq_hz=1.0)
    custom, testbed = CustomPlant(robot), Testbed()
    ctrl = PositionPID(PositionPIDParams())
    a = run_loop(custom, [AxisLoop(ctrl, ref, JointAdapter(ctrl, "gravity"))], 1.0)
    ctrl = PositionPID(PositionPIDParams())
    b = run_loop(testbed, [AxisLoop(ctrl, ref)], 1.0)
    assert np.max(np.abs(a["x"] - ref(a["t"]))) < 4e-3  # it tracks (PID: 2.1 mm at most)
    np.testing.assert_allclose(a["x"], b["x"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a["x_p_a"], b["x_p_a"], rtol=1e-8)
    np.testing.assert_allclose(a["x_stroke"], b["x_stroke"], rtol=0, atol=1e-9)


def test_a_slide_stroke_outside_the_joint_range_is_named(tmp_path):
    (tmp_path / "cart.xml").write_text(CART_XML.format(hi=0.04))
    (tmp_path / "cart.toml").write_text('[cylinders.lift]\njoint = "cart_x"\n')
    with pytest.raises(ValueError, match=r"cart.toml: cylinders.lift: the stroke \[0 m, 0.0508 m\].*"
                                         r"outside the joint range \[0 m, 0.04 m\] of 'cart_x'"):
        load_robot(tmp_path / "cart.xml", tmp_path / "cart.toml")


def test_a_custom_robot_records_to_rerun(tmp_path):
    """pneuarm run --scenario pendulum-hold writes its recording through the one recorder: the
    axis series, the cylinder and link strips in 3-D, the push arrows, the MPC plans."""
    from pneuarm.sim.record import rrd_entity_rows

    assert main(["run", "--scenario", "pendulum-hold", "--duration", "2", "--out", str(tmp_path)]) == 0
    rows = rrd_entity_rows(tmp_path / "recording.rrd")
    for entity in ("/shoulder/position_deg", "/shoulder/pressures_bar", "/shoulder/k_max_nm_per_rad",
                   "/robot/cylinders/shoulder", "/robot/arm", "/robot/pushes"):
        assert rows.get(entity, 0) > 0, (entity, sorted(rows))
    assert any("plan" in e for e in rows), sorted(rows)


CONTROLLERS = {  # joint units on the pendulum (inertia 0.177 kg m^2 at mid-range)
    "pid": 'name = "pid"\nkp_nm_per_rad = 60.0\nki_nm_per_rad_s = 150.0\nkd_nms_per_rad = 3.0\nforce_limit_nm = 10.0\n',
    "impedance": ('name = "impedance"\nform = "simple"\nstiffness_nm_per_rad = 30.0\n'
                  'target_mass_kgm2 = 0.177\n'),
}


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_joint_space_pid_and_impedance_run_on_a_custom_geometry(name, tmp_path):
    """PID and impedance in joint units through MuJoCo's moment arms hold the raised load; the
    impedance controller's stiffness under the 10 N push is its target k = 30 N m/rad within 5 %
    (measured 30.8)."""
    text = (ROOT / "scenarios" / "pendulum-hold.toml").read_text()
    head, rest = text.split("[joints.shoulder.controller]")
    ref = rest[rest.index("[joints.shoulder.reference]"):rest.index("[[pushes]]")]
    push = rest[rest.index("[[pushes]]"):rest.index("[[bound_changes]]")]
    head = head.replace("duration_s = 9.0", "duration_s = 4.5").replace('"../models/', f'"{MODELS}/')
    (tmp_path / "scn.toml").write_text(head + "[joints.shoulder.controller]\n" + CONTROLLERS[name] + ref + push)
    metrics, trace, plant = simulate_scenario(load_scenario(tmp_path / "scn.toml"))
    assert metrics["joints"]["shoulder"]["rmse_deg"] < 0.05
    (push,) = metrics["pushes"]
    row = push["axes"]["shoulder"]
    assert row["load"] == pytest.approx(-4.0, rel=0.02) and row["k_max"] is None
    if name == "impedance":
        assert row["stiffness"] == pytest.approx(30.0, rel=0.05)
    else:  # the integral action rejects the push
        assert abs(row["deflection"]) < 0.01


@pytest.mark.parametrize("robot", ["pendulum", "leg", "tilt"])
def test_every_number_of_the_example_robots_has_its_source(robot):
    """As params.py: a number the thesis does not give says "assumed: <why>" where it is set
    (actuator table: on its line; MJCF: a comment above every body with a mass)."""
    import re

    for line in (MODELS / f"{robot}_actuators.toml").read_text().splitlines():
        code, _, comment = line.partition("#")
        if re.search(r"=\s*[-+0-9.]", code):
            assert "assumed:" in comment or "§" in comment, line
    lines = (MODELS / f"{robot}.xml").read_text().splitlines()
    for k, line in enumerate(lines):
        if "mass=" in line:
            assert any("assumed" in lines[i] for i in range(max(0, k - 3), k)), line


def test_pneuarm_robot_prints_the_checked_geometry_and_warns_of_a_weak_supply(tmp_path, capsys):
    assert main(["robot", str(PENDULUM[0]), str(PENDULUM[1])]) == 0
    out = capsys.readouterr().out
    assert "shoulder" in out and "-25.94" in out and "27.9" in out and "warning" not in out
    (tmp_path / "weak.toml").write_text(_pendulum("rod_m = 0.0079", "rod_m = 0.0079\np_supply_pa = 1.5e5"))
    assert main(["robot", str(PENDULUM[0]), str(tmp_path / "weak.toml")]) == 0
    out = capsys.readouterr().out
    assert "warning: shoulder: holding against gravity takes" in out and "extending" in out
    assert main(["robot", str(PENDULUM[0]), str(LEG[1])]) == 2
    assert "cylinders.hip.joint = 'hip': unknown joint" in capsys.readouterr().err


@pytest.mark.slow
def test_crr_tendon_tracks_as_the_slider_crank_with_light_cylinders():
    """docs/your_robot.md's comparison: on arm-track the tendon model's RMSE is the
    slider-crank arm's with 10x lighter cylinders (0.400 vs 0.411 deg, 0.749 vs 0.746 deg), not
    the full slider-crank arm's (0.144, 0.459): the difference is the cylinders' inertia."""
    from pneuarm.study.crr_tendon import LIGHT_CYLINDER_SETS, custom_crr_scenario

    tendon, _, _ = simulate_scenario(custom_crr_scenario("arm-track"))
    light, _, _ = simulate_scenario(load_scenario("arm-track", LIGHT_CYLINDER_SETS))
    full, _, _ = simulate_scenario(load_scenario("arm-track"))
    for j in ("theta13", "theta35"):
        t, li, f = (m["joints"][j]["rmse_deg"] for m in (tendon, light, full))
        assert t == pytest.approx(li, rel=0.1) and f < 0.7 * t, (j, t, li, f)


def test_a_tendon_of_the_mjcf_is_the_same_cylinder_as_its_two_sites(tmp_path):
    text = PENDULUM[0].read_text().replace("</mujoco>", '  <tendon>\n    <spatial name="rope">\n'
                                           '      <site site="pivot"/>\n      <site site="pin"/>\n'
                                           '    </spatial>\n  </tendon>\n</mujoco>')
    (tmp_path / "p.xml").write_text(text)
    (tmp_path / "t.toml").write_text(PENDULUM_TABLE.replace('sites = ["pivot", "pin"]', 'tendon = "rope"'))
    by_tendon = load_robot(tmp_path / "p.xml", tmp_path / "t.toml").cylinders[0]
    by_sites = load_robot(*PENDULUM).cylinders[0]
    assert by_tendon.tendon == "rope" and by_sites.tendon == "cylinder_shoulder"
    assert by_tendon.range == pytest.approx(by_sites.range, abs=1e-12)


def test_same_seed_same_numbers_with_sensor_noise():
    sets = ["duration_s=1.0", "sensors.position_noise_m=2e-5", "sensors.pressure_noise_pa=500.0"]
    runs = [simulate_scenario(load_scenario("pendulum-hold", sets + [f"seed={s}"]))[1] for s in (3, 3, 4)]
    np.testing.assert_array_equal(runs[0]["shoulder"], runs[1]["shoulder"])
    assert not np.array_equal(runs[0]["shoulder"], runs[2]["shoulder"])


def test_crr_tendon_cross_coupling_and_design_model_equal_the_closed_chain_model():
    """Eq. 105's terms of the tendon CRR arm from MuJoCo (Coriolis, M_jk, the joints' inertia
    and gravity stiffness) against App. D.3's closed-chain model with massless cylinders."""
    from pneuarm.plants.arm.dynamics import FullArmDynamics, joint_linearisation
    from pneuarm.plants.arm.params import default_arm_params
    from pneuarm.plants.custom.crr import crr_robot, massless_cylinders

    arm = default_arm_params()
    plant = CustomPlant(crr_robot(arm))
    bare = FullArmDynamics(massless_cylinders(arm))
    q, qd = np.radians([35.0, -110.0]), np.array([1.2, -2.0])
    plant.reset(q, np.random.default_rng(0))
    for j in range(2):
        coriolis, m_jk = plant.cross_coupling(j, q, qd)
        assert coriolis == pytest.approx(bare.coriolis(q, qd)[j], rel=1e-6)
        assert m_jk == pytest.approx(bare.mass_matrix(q)[j, 1 - j], rel=1e-6)
        info, lin = plant.info(j, 0.01, at=q), joint_linearisation(bare, q, j + 1)
        assert info.moving_mass_kg == pytest.approx(lin.inertia_kg_m2, rel=1e-6)
        assert info.stiffness_n_per_m == pytest.approx(lin.k_gravity_nm_per_rad, rel=1e-4)


def test_set_paths_are_relative_to_the_working_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    assert main(["run", "--scenario", "pendulum-hold", "--duration", "0.2", "--no-record", "--out",
                 str(tmp_path / "a"), "--set", "plant.actuators=models/pendulum_actuators.toml"]) == 0
    monkeypatch.chdir(tmp_path)  # the same --set from elsewhere: the table is not there
    assert main(["run", "--scenario", str(ROOT / "scenarios" / "pendulum-hold.toml"), "--duration", "0.2",
                 "--out", str(tmp_path / "b"), "--set", "plant.actuators=models/pendulum_actuators.toml"]) == 2
    err = capsys.readouterr().err
    assert "cannot read actuator table 'models/pendulum_actuators.toml'" in err
    assert not err.startswith("pneuarm: error: --set duration_s")  # not blamed on another --set


TELESCOPE_XML = PENDULUM[0].read_text().replace(
    '''        <geom name="load" type="box" pos="0.4 0 0" size="0.025 0.025 0.025" mass="1.0" rgba="0.6 0.4 0.2 1" contype="0" conaffinity="0"/>''',
    '''        <body name="carriage" pos="0.3 0 0">
          <joint name="reach" type="slide" axis="1 0 0" range="0 0.0508"/>
          <geom name="load" type="box" pos="0.05 0 0" size="0.025 0.025 0.025" mass="1.0" contype="0" conaffinity="0"/>
          <site name="load_site" pos="0.05 0 0"/>
        </body>''')


def test_a_slide_and_a_tendon_cylinder_in_one_robot(tmp_path):
    """The pendulum with its load on a slide joint along the arm (a second, slide cylinder
    that pushes the load out): both kinds in one kernel. Held at the raised pose with the
    load half out; the load's gravity along the slide (m g sin q) is fed forward."""
    assert "carriage" in TELESCOPE_XML
    (tmp_path / "t.xml").write_text(TELESCOPE_XML)
    (tmp_path / "t.toml").write_text(PENDULUM_TABLE.replace('load = "tip"', 'load = "load_site"')
                                     + '\n[cylinders.reach]\njoint = "reach"\n')
    robot = load_robot(tmp_path / "t.xml", tmp_path / "t.toml")
    assert robot.units == ("rad", "m") and [c.kind for c in robot.cylinders] == ["tendon", "slide"]
    plant = CustomPlant(robot)
    q = np.array([math.radians(10.0), 0.025])
    plant.reset(q, np.random.default_rng(0))
    assert plant.moment_arms()[1] == 1.0
    assert plant.gravity_torque(q)[1] == pytest.approx(1.0 * 9.81 * math.sin(q[0]), rel=1e-9)
    (tmp_path / "s.toml").write_text(SCENARIO.format(model="t.xml", joints="").replace(
        "table.toml", "t.toml").replace("duration_s = 1.0", "duration_s = 1.5") + """
[joints.shoulder.controller]
name = "pid"
kp_nm_per_rad = 60.0
ki_nm_per_rad_s = 150.0
kd_nms_per_rad = 3.0
force_limit_nm = 10.0
[joints.shoulder.reference]
kind = "constant"
value_deg = 10.0
[joints.reach.controller]
name = "pid"
kp_n_per_m = 3000.0
ki_n_per_m_s = 15000.0
kd_ns_per_m = 40.0
[joints.reach.reference]
kind = "constant"
value_m = 0.025
""")
    metrics, trace, plant = simulate_scenario(load_scenario(tmp_path / "s.toml"))
    _no_warnings(plant)
    assert metrics["joints"]["shoulder"]["rmse_deg"] < 0.1 and metrics["joints"]["reach"]["rmse_mm"] < 0.1


def test_pendulum_lifts_its_load():
    """pendulum-lift (6 s of it): the load lifted through 40 deg at 0.25 Hz, tracked to 0.1 deg
    (measured 0.023 deg RMSE over the full 12 s), its moment arm 47-60 mm over the swing."""
    metrics, trace, plant = simulate_scenario(load_scenario("pendulum-lift", ["duration_s=6"]))
    _no_warnings(plant)
    assert metrics["joints"]["shoulder"]["rmse_deg"] < 0.1
    assert np.ptp(np.degrees(trace["shoulder"])) == pytest.approx(40.0, abs=0.5)
    arms = [plant.moment_arms([q])[0] for q in np.radians([-20.0, 20.0])]
    np.testing.assert_allclose(arms, [0.0599, 0.0471], atol=5e-4)


def test_a_custom_scenario_without_its_files_is_named(tmp_path, capsys):
    (tmp_path / "scn.toml").write_text('duration_s = 1.0\nseed = 0\n[plant]\nname = "custom"\n'
                                       'actuators = "table.toml"\n')
    assert main(["run", "--scenario", str(tmp_path / "scn.toml")]) == 2
    assert "plant.model: missing (a MuJoCo MJCF file" in capsys.readouterr().err
    (tmp_path / "scn.toml").write_text('duration_s = 1.0\nseed = 0\n[plant]\nname = "custom"\n'
                                       'model = 3\nactuators = "table.toml"\n')
    assert main(["run", "--scenario", str(tmp_path / "scn.toml")]) == 2
    assert "plant.model = 3: must be a string" in capsys.readouterr().err


def test_the_valve_and_chamber_realism_options_reach_a_custom_robot(tmp_path):
    """The realism fields of ActuatorParams (issue 13: valve hysteresis, supply droop, wall heat
    transfer) set in the table run in the transmission kernel: the pendulum still holds, and
    the run differs from the ideal one."""
    real = PENDULUM_TABLE.replace("[links]", "[defaults.actuator]\nvalve.hysteresis_v = 0.04\n"
                                  "cylinder.supply_droop_pa_s_per_kg = 1.5e7\ngas.heat_time_constant_s = 0.9\n"
                                  "[links]")
    from pneuarm.scenarios.run import build_run
    from pneuarm.sim.loop import run_loop

    (tmp_path / "real.toml").write_text(real)
    traces = []
    for table in (PENDULUM[1], tmp_path / "real.toml"):
        _, axes, events, _ = build_run(load_scenario("pendulum-hold", ["duration_s=1.0"]))
        traces.append(run_loop(CustomPlant(load_robot(PENDULUM[0], table)), axes, 1.0, events=events))
    ideal, realistic = traces
    assert np.max(np.abs(realistic["shoulder"] - realistic["shoulder_ref"])) < math.radians(0.5)
    assert not np.allclose(ideal["shoulder_p_a"], realistic["shoulder_p_a"], rtol=1e-6)


@pytest.mark.parametrize("scenario, body, pull", [("pendulum-hold", "arm", (0.0, 0.0, -6.0)),
                                                  ("leg-hold", "shank", (-6.0, 0.0, 0.0))])
def test_pneuarm_view_runs_a_custom_robot_and_a_mouse_pull_deflects_it(scenario, body, pull):
    """``pneuarm view`` over a custom robot: the loop runs in the (windowless) viewer, and a
    pull held on a link deflects the held joint(s) against their stiffness bound."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.sim.viewer import view_loop

    pull = np.array(pull)
    plant, axes, events, x0 = build_run(load_scenario(scenario, ["duration_s=2"]))
    window = FakeViewer(plant.model, plant.data, plant.model.body(body).id, {}, pull_n=pull)
    stats = view_loop(plant, axes, events=(), x0=x0, duration_s=0.6, launch=window, realtime=5.0)
    assert stats.sim_s == pytest.approx(0.6) and stats.max_perturb_n == pytest.approx(6.0)
    ref = np.array([ax.reference(0.6) for ax in axes])
    assert np.max(np.abs(plant.q - ref)) > math.radians(1.0)  # the pull moved it
