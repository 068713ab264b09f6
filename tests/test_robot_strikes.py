"""Strikes on a user's robot (issue 27): the compliant hand (pneuarm.plants.hand) added to a
custom robot's model when its run has ``[[impacts]]``, striking through a link's push site.

The pendulum (models/pendulum.xml) holds its 1 kg load raised 10 deg under an MPC with a
stiffness bound; the hand strikes the load from above. What must hold: the strike's ticks run
compiled and equal the Python ticks bit for bit; the contact obeys momentum (the hand's
momentum change is the contact's and the drive's impulse); the hand touches only the link's
geoms; and a softer bound gives way more and presses less (§6.4.2's claim for the arm).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pneuarm.plants import hand as H
from pneuarm.plants.custom.plant import CustomPlant
from pneuarm.plants.custom.robot import load_robot
from pneuarm.scenarios.run import build_run
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.events import Impact
from pneuarm.sim.loop import run_loop

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = (ROOT / "models" / "pendulum.xml", ROOT / "models" / "pendulum_actuators.toml")
STRIKE = ("impacts.0.link=load", "impacts.0.start_s=0.5", "impacts.0.speed_m_per_s=0.5",
          "impacts.0.direction=[0.0, 0.0, -1.0]")


def _run(sets, compiled=True):
    scn = load_scenario("pendulum-hold", ["duration_s=1.2", *STRIKE, *sets])
    plant, axes, events, x0 = build_run(scn)
    return run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                    compiled=compiled), plant


@pytest.mark.parametrize("sets", [(), ("plant.preset=hardware",)])
def test_a_robots_strike_runs_compiled_and_equals_the_python_ticks(sets):
    """Every column (contact force and hand position included) and frame equal compiled and in
    Python; Python ran only the MPC's first period and a tick at the strike's start and end;
    the hand pressed the load during the strike (0 N parked, before it)."""
    (fast, plant), (slow, _) = _run(sets), _run(sets, compiled=False)
    assert isinstance(plant, CustomPlant) and plant.hand is not None
    n = len(fast["t"])
    assert slow.compiled_ticks == 0 and fast.compiled_ticks >= n - 10 - 4
    assert set(fast.data) == set(slow.data) >= {"contact_n", "hand_x", "hand_y", "hand_z"}
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert np.array_equal(fast.frames, slow.frames)
    t, force = fast["t"], fast["contact_n"]
    assert np.all(force[t < 0.5] == 0.0)
    assert force[(t > 0.5) & (t < 0.82)].max() > 20.0
    assert np.all(fast["hand_z"][t < 0.49] == fast["hand_z"][0])  # parked above the robot


def test_without_strikes_the_robot_has_no_hand():
    """The hand is added only to runs with strikes: the model and the trace stay the robot's."""
    scn = load_scenario("pendulum-hold", ["duration_s=0.1"])
    plant, *_ = build_run(scn)
    assert plant.hand is None and "contact_n" not in plant.state_columns
    assert plant.model.nbody == load_robot(*PENDULUM).compile().nbody


def test_a_strike_on_a_robot_built_without_the_hand_is_refused_by_name():
    """From Python, an ``Impact`` on a robot made without ``strikes=True`` (and on the testbed)
    is a ValueError naming the missing hand before the run starts, not an error mid-run."""
    from pneuarm.control import make_controller
    from pneuarm.plants.testbed.plant import Testbed
    from pneuarm.references import Constant
    from pneuarm.sim.loop import AxisLoop

    imp = Impact("load", 0.1, 0.5, (0.0, 0.0, -1.0))
    for plant in (CustomPlant(load_robot(*PENDULUM)), Testbed()):
        axes = [AxisLoop(make_controller("pid"), Constant(0.0 if plant.name == "testbed" else 0.17))]
        with pytest.raises(ValueError, match=f"impacts: the {plant.name} plant has no striking hand"):
            run_loop(plant, axes, 0.2, events=[imp])


def test_the_strike_conserves_momentum_and_touches_only_the_link():
    """Substep by substep, valves centred: m_h (v1 - v0) = the constraint impulse on the hand's
    three world-axis slides (MuJoCo's ``qfrc_constraint``: only contacts act on them) plus its
    drive's, to 3 %; the reported force (the contact sensor's magnitudes, as the trace shows
    it) is at least that constraint force's magnitude at every substep and 0 out of contact;
    every contact of the hand is with a geom of the struck link's body. (The robot's kernel
    ends each substep with ``mj_step1``: ``mj_contactForce`` would read the new contacts'
    rows of a constraint solve not made yet.)"""
    plant = CustomPlant(load_robot(*PENDULUM), strikes=True)
    plant.reset([math.radians(10.0)], np.random.default_rng(0))
    m, d = plant.model, plant.data
    imp = Impact("load", 0.0, 0.8, (0.0, 0.0, -1.0))
    origin = plant.site_position("push_load")
    hand, arm = plant.hand.geom, m.body("arm").id
    drives = [m.actuator(f"{H.ROBOT_HAND_PREFIX}{j}_drive").id for j in H.HAND_JOINTS]
    u = np.array([c.u_off for c in plant.consts])
    contact, drive, touching, v0 = np.zeros(3), np.zeros(3), 0, None
    dt, t = m.opt.timestep, 0.0
    while (pos := imp.position(t, origin)) is not None:
        plant.set_hand(pos, imp.velocity(t))
        if v0 is None:
            v0 = plant.hand_state()[1]
        plant.advance(1, u)
        t += dt
        f = d.qfrc_constraint[plant.hand.dadr].copy()
        reported = plant.contact_force_n()
        assert reported >= np.linalg.norm(f) * (1 - 1e-9), (t, reported, f)
        assert (reported > 0.0) == bool(np.any(f != 0.0)), (t, reported, f)
        touching += reported > 0.0
        contact += f * dt
        drive += d.actuator_force[drives] * dt
        for i in range(d.ncon):
            con = d.contact[i]
            if hand in (con.geom1, con.geom2):
                other = con.geom1 if con.geom2 == hand else con.geom2
                assert m.geom_bodyid[other] == arm, m.geom(other).name
    v1 = plant.hand_state()[1]
    assert np.linalg.norm(contact) > 0.1 and touching > 20  # a real strike (0.48 N s of momentum)
    err = np.linalg.norm(H.HAND_MASS_KG * (v1 - v0) - (contact + drive))
    assert err < 0.03 * np.linalg.norm(contact), (H.HAND_MASS_KG * (v1 - v0), contact, drive)


def test_a_softer_bound_gives_way_more_and_presses_less():
    """The same strike under K_max = 10 and 80 N m/rad: the first impact's peak is the hand's
    momentum against the load's inertia, the same under both bounds (to 5 %; the controller has
    no time to act); once the pendulum moves with the hand, the soft one deflects more and the
    hand presses it with half the force or less (after the first 30 ms of contact; the
    compliance claim of §6.4.2, here on a user's robot), and with a smaller impulse."""
    runs = {k: _run((f"joints.shoulder.controller.k_max_nm_per_rad={k}",))[0] for k in (10.0, 80.0)}
    force = {k: tr["contact_n"] for k, tr in runs.items()}
    first = {k: int(np.flatnonzero(f > 0.0)[0]) for k, f in force.items()}
    pressing = {k: f[first[k] + 30:].max() for k, f in force.items()}
    give = {k: np.abs(tr["shoulder"] - tr["shoulder_ref"]).max() for k, tr in runs.items()}
    assert force[10.0].max() == pytest.approx(force[80.0].max(), rel=0.05)
    assert pressing[10.0] < 0.6 * pressing[80.0], pressing
    assert force[10.0].sum() < 0.8 * force[80.0].sum()
    assert give[10.0] > give[80.0] + math.radians(0.5), give


def test_between_strikes_the_robot_steps_alone_and_nothing_reads_a_difference(monkeypatch):
    """Between strikes the compiled ticks step the robot's model without the hand
    (``RobotAlone``): two strikes, a push at the load and the hardware preset's noise over
    2.5 s give every column, the 3-D frames and the recording's qpos of the Python ticks
    (which step the model with the hand throughout) bit for bit, and the plant's data at the
    end holds what theirs holds (every ``ALONE_FIELDS`` array; the world's row of the
    whole-model sums aside). The robot alone stepped most of the run."""
    sets = ("duration_s=2.5", "plant.preset=hardware", *STRIKE,
            "impacts.1.link=load", "impacts.1.start_s=1.6", "impacts.1.speed_m_per_s=0.4",
            "impacts.1.direction=[0.3, 0.0, -1.0]",
            "pushes.0.start_s=1.0", "pushes.0.duration_s=1.2")
    entered = []
    enter = H.RobotAlone.enter
    monkeypatch.setattr(H.RobotAlone, "enter", lambda self: (entered.append(self.data.time), enter(self)))
    runs = {}
    for compiled in (True, False):
        scn = load_scenario("pendulum-hold", list(sets))
        plant, axes, events, x0 = build_run(scn)
        runs[compiled] = (run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                                   compiled=compiled), plant)
    (fast, plant), (slow, python) = runs[True], runs[False]
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert np.array_equal(fast.frames, slow.frames)
    assert np.array_equal(fast.frame_qpos, slow.frame_qpos)
    assert fast["contact_n"].max() > 20.0 and fast["push_n"].max() > 5.0
    for name in H.ALONE_FIELDS:
        a, b = getattr(plant.data, name), getattr(python.data, name)
        skip = 1 if name in H.WHOLE_MODEL_ROW else 0
        assert np.array_equal(a[skip:], b[skip:], equal_nan=True), name
    assert len(entered) >= 4 and plant.alone.data.time == plant.data.time
    assert fast.compiled_ticks >= len(fast["t"]) - 10 - 8


def test_a_strike_sets_off_at_its_paths_speed():
    """The hand leaves its park for the strike's start at the path's velocity: its first
    substep (out of contact) ends at that velocity, its drive pulling with a few newtons at
    most (the drive acting on the parked hand's length instead would pull with 2.5 kN)."""
    plant = CustomPlant(load_robot(*PENDULUM), strikes=True)
    plant.reset([math.radians(10.0)], np.random.default_rng(0))
    imp = Impact("load", 0.0, 0.5, (0.0, 0.0, -1.0))
    start = plant.site_position("push_load") + np.array([0.0, 0.0, 0.05])
    plant.set_hand(start, imp.velocity(0.0))
    plant.advance(1, np.array([c.u_off for c in plant.consts]))
    _, v = plant.hand_state()
    assert np.allclose(v, [0.0, 0.0, -0.5], atol=1e-6), v
    drives = [plant.model.actuator(f"{H.ROBOT_HAND_PREFIX}{j}_drive").id for j in H.HAND_JOINTS]
    assert np.abs(plant.data.actuator_force[drives]).max() < 5.0


def test_the_robot_alone_must_be_the_leading_part_of_the_model_with_the_hand():
    """``RobotAlone`` of two models whose elements differ is refused, naming the elements."""
    import mujoco

    robot = load_robot(*PENDULUM).compile()
    other = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body name='x'><joint type='hinge'/><geom size='0.1'/></body>"
        "</worldbody></mujoco>")
    with pytest.raises(ValueError, match="nbody = .* elements are not the first ones"):
        H.RobotAlone(robot, other, mujoco.MjData(other))
