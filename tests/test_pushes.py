"""Pushes as the thesis could have applied them (issue 29): anywhere along a link, in the world
or the link's frame, held or ramped until the scale reads F; the compiled and the Python ticks
apply the same wrench bit for bit."""

import math

import mujoco
import numpy as np
import pytest

from pneuarm.control import make_controller
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.plants.testbed.plant import Testbed
from pneuarm.references import Constant
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.adapters import JointAdapter
from pneuarm.sim.events import Push, PushProgram, push_tick_compiled
from pneuarm.sim.loop import AxisLoop, run_loop

THETA0 = (0.7, -2.0)


def _plant():
    plant = ArmPlant()
    plant.reset(THETA0, np.random.default_rng(0))
    return plant


def _wrench(plant, push, t=0.5):
    """The push's summed force and torque about its site at t, from its program's record."""
    rec = PushProgram([push], [push.link], [False], plant).record
    assert push_tick_compiled(t, rec)
    return rec.totals[0, :3].copy(), rec.totals[0, 3:].copy()


@pytest.mark.parametrize("link", ["link3", "link5"])
@pytest.mark.parametrize(("at", "frame", "force"), [
    (1.0, "world", (0.0, 0.0, -9.0)), (0.5, "link", (0.0, 9.0, 0.0)), (0.3, "link", (3.0, 9.0, 1.0)),
    (0.0, "world", (4.0, 0.0, 2.0))])
def test_a_force_along_the_link_equals_mujoco_applying_it_at_that_point(link, at, frame, force):
    """Two computations: the push's force and torque about the link's push site, applied
    there (``set_push``, ``apply_pushes``), give the generalised forces of MuJoCo applying the
    force itself at the point ``at`` of the way from the link's proximal to its distal end."""
    plant = _plant()
    d = plant.data
    f, torque = _wrench(plant, Push(link, 0.0, 1.0, force, ramp_s=0.0, at=at, frame=frame))
    a, b = plant.link_ends(link)
    point = d.site_xpos[a] + at * (d.site_xpos[b] - d.site_xpos[a])
    direct = np.zeros(plant.model.nv)
    mujoco.mj_applyFT(plant.model, d, f, np.zeros(3), point, plant._push_body[link], direct)
    plant.set_push(link, f, torque)
    plant.apply_pushes()
    np.testing.assert_allclose(d.qfrc_applied, direct, rtol=0, atol=1e-12)
    assert np.linalg.norm(f) == pytest.approx(math.hypot(*force), rel=1e-12)
    if at in (0.0, 1.0):  # at a joint axis: no torque about that joint from this link's push
        joint = "theta13" if (link, at) == ("link3", 0.0) else "theta35" if (link, at) == ("link5", 0.0) else None
        if joint is not None:
            assert abs(direct[plant.model.joint(joint).dofadr[0]]) < 1e-12


@pytest.mark.parametrize("link", ["link3", "link5"])
def test_the_link_frame_turns_with_the_link(link):
    """frame = "link": (1, 0, 0) is along the link from its proximal to its distal end,
    (0, 1, 0) normal to it in the arm plane (world x-z), (0, 0, 1) the plane normal; in two
    poses of the arm."""
    for theta in (THETA0, (1.1, -1.5)):
        plant = ArmPlant()
        plant.reset(theta, np.random.default_rng(0))
        a, b = (plant.data.site_xpos[i] for i in plant.link_ends(link))
        axis = (b - a) / np.linalg.norm(b - a)
        along, _ = _wrench(plant, Push(link, 0.0, 1.0, (2.0, 0.0, 0.0), ramp_s=0.0, frame="link"))
        normal, _ = _wrench(plant, Push(link, 0.0, 1.0, (0.0, 2.0, 0.0), ramp_s=0.0, frame="link"))
        out, _ = _wrench(plant, Push(link, 0.0, 1.0, (0.0, 0.0, 2.0), ramp_s=0.0, frame="link"))
        np.testing.assert_allclose(along, 2.0 * axis, atol=1e-12)
        assert abs(normal @ axis) < 1e-12 and abs(normal[1]) < 1e-12
        assert np.linalg.norm(normal) == pytest.approx(2.0, rel=1e-12)
        np.testing.assert_allclose(np.abs(out), [0.0, 2.0, 0.0], atol=1e-12)
        # +90° about the plane normal: (along x normal) is the plane normal's direction
        np.testing.assert_allclose(np.cross(axis, normal / 2.0), out / 2.0, atol=1e-12)


def test_the_ramp_profile_rises_until_the_scale_reads_f_then_lets_go():
    """profile = "ramp": |F| grows linearly from 0 at the start to F at duration - ramp_s,
    then falls to 0 over ramp_s; "hold" keeps F between its ramps."""
    push = Push("link3", 1.0, 1.5, (0.0, 0.0, -9.0), ramp_s=0.2, profile="ramp")
    for t, expect in ((1.0, 0.0), (1.65, 0.5), (2.3, 1.0), (2.4, 0.5), (2.5, 0.0), (2.6, 0.0)):
        assert push.magnitude(t) == pytest.approx(expect, abs=1e-12), t
    hold = Push("link3", 1.0, 1.5, (0.0, 0.0, -9.0), ramp_s=0.2)
    assert [hold.magnitude(t) for t in (1.1, 1.6, 2.4)] == pytest.approx([0.5, 1.0, 0.5])
    plant = ArmPlant()
    axes = []
    for q in THETA0:
        ctrl = make_controller("pid", {"kp_n_per_m": 60.0, "ki_n_per_m_s": 0.0, "kd_ns_per_m": 2.0})
        axes.append(AxisLoop(ctrl, Constant(q), JointAdapter(ctrl, "gravity")))
    tr = run_loop(plant, axes, 2.8, events=[push])
    t = tr["t"]
    np.testing.assert_allclose(tr["push_n"], [9.0 * push.magnitude(ti) for ti in t - 1e-3], atol=1e-9)


@pytest.mark.parametrize("name", ["arm-push-link3", "arm-push-link5"])
def test_pushes_along_the_link_run_compiled_and_equal_the_python_ticks(name):
    """Pushes at points along the link, in its frame and ramped, beside one at the push site:
    every tick compiled (but the MPCs' first periods, before their compiled step is ready), the
    trace the all-Python loop's bit for bit; the pushes start after those periods."""
    link = name.rsplit("-", 1)[1]
    scn = load_scenario(name, ["duration_s=3.0"])
    events = (Push(link, 0.4, 1.2, (0.0, 7.0, 0.0), ramp_s=0.1, at=0.9, frame="link", profile="ramp"),
              Push(link, 0.8, 1.0, (3.0, 0.0, -2.0), ramp_s=0.1, at=0.2),
              Push(link, 1.5, 1.0, (0.0, 0.0, -5.0), ramp_s=0.1))
    traces = []
    for compiled in (True, False):
        from pneuarm.scenarios.run import build_run

        plant, axes, _, x0 = build_run(scn)
        traces.append(run_loop(plant, axes, 3.0, events=events, x0=x0, compiled=compiled))
    fast, slow = traces
    assert fast.compiled_ticks >= len(fast["t"]) - 20
    assert (fast["push_n"] > 0).sum() > 2000
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col


def test_a_push_at_the_link_end_turns_the_joint_more_than_at_its_centre_of_mass():
    """The lever: 9 N straight down at B (link 3's end, 200 mm from A) holds more torque on
    θ13 than at the link's centre of mass (78 mm), by the ratio of the horizontal levers."""
    plant = _plant()
    dof = plant.model.joint("theta13").dofadr[0]
    q = []
    for at in (math.nan, 1.0):
        f, torque = _wrench(plant, Push("link3", 0.0, 1.0, (0.0, 0.0, -9.0), ramp_s=0.0, at=at))
        plant.pushes, plant._pushed = {}, False
        plant.set_push("link3", f, torque if torque.any() else None)
        plant.apply_pushes()
        q.append(plant.data.qfrc_applied[dof])
    d = plant.data.site_xpos
    a, b = (plant.model.site(n).id for n in ("A", "B"))
    site = plant.model.site("push_link3").id
    assert q[1] / q[0] == pytest.approx((d[b, 0] - d[a, 0]) / (d[site, 0] - d[a, 0]), rel=1e-9)


@pytest.mark.parametrize(("table", "message"), [
    ({"at": 1.5}, "at = 1.5"),
    ({"profile": "spring"}, "profile = 'spring'"),
    ({"frame": "body"}, "frame = 'body'"),
    ({"profile": "ramp", "ramp_s": 2.5}, "ramp_s = 2.5"),
])
def test_bad_push_fields_name_the_field(table, message):
    sets = [f"pushes.0.{k}={v!r}".replace("'", '"') for k, v in table.items()]
    with pytest.raises(ValueError, match=message.replace("'", "[\"']")):
        load_scenario("arm-push-link3", sets)


def test_a_push_along_a_link_needs_a_plant_with_link_axes():
    """The testbed's cart has no axis: ``at`` and the link frame name it."""
    plant = Testbed()
    with pytest.raises(ValueError, match="has no axis"):
        PushProgram([Push("cart", 0.0, 1.0, (1.0, 0.0, 0.0), at=0.5)], ["cart"], [False], plant)
    PushProgram([Push("cart", 0.0, 1.0, (1.0, 0.0, 0.0))], ["cart"], [False], plant)  # the site: fine
