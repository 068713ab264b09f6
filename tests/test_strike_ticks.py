"""Strikes of the compliant hand in the compiled ticks (issue 27): the hand's drive commands
along a strike's path (``Impact.schedule``'s ``commands``) and its contact force and position
gathered by the arm's kernel (``pneuarm.plants.hand.SliderHandKernel``) give the Python ticks'
trace bit for bit, with Python left only at each strike's start and end."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.scenarios.run import build_run
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.events import Impact
from pneuarm.sim.loop import run_loop

# arm-impacts' three strikes (0.6, 0.8 and 0.6 m/s, on link 5) within 1.3 s of its MPCs
STRIKES = ("duration_s=1.3", "impacts.0.start_s=0.3", "impacts.1.start_s=0.6", "impacts.2.start_s=0.95")


def _traces(sets):
    traces = []
    for compiled in (True, False):
        scn = load_scenario("arm-impacts", list(sets))
        plant, axes, events, x0 = build_run(scn)
        traces.append(run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                               compiled=compiled))
    return traces


@pytest.mark.parametrize("sets", [STRIKES, STRIKES + ("plant.preset=hardware",)])
def test_strikes_run_compiled_and_equal_the_python_ticks_bit_for_bit(sets):
    """Every column (the contact force and hand position included), frame and MPC diagnostic
    equal with the strikes' ticks compiled and with every tick in Python; the hand hit the link
    in each strike; Python ran only the MPCs' first periods (30 ticks) and a few ticks at each
    strike's start and end."""
    fast, slow = _traces(sets)
    n = len(fast["t"])
    assert slow.compiled_ticks == 0
    assert fast.compiled_ticks >= n - 30 - 3 * 4, (fast.compiled_ticks, n)
    for col in slow.data:
        assert np.array_equal(fast.data[col], slow.data[col], equal_nan=True), col
    assert np.array_equal(fast.frames, slow.frames)
    for a, b in zip(fast.diagnostics, slow.diagnostics):  # the MPC plans, untimed
        assert len(a) == len(b)
        for da, db in zip(a, b):
            for k in db:
                if "_us" not in k:
                    assert np.array_equal(np.asarray(da[k]), np.asarray(db[k])), k
    t, force = fast["t"], fast["contact_n"]
    for start, end in ((0.3, 0.57), (0.6, 0.8), (0.95, 1.22)):  # each strike's window
        inside = (t > start) & (t < end)
        assert force[inside].max() > 5.0, (start, force[inside].max())
    assert np.all(force[t < 0.3] == 0.0)  # parked: no contact, by construction


def test_the_contact_sensor_gives_mujocos_contact_forces():
    """The hand's contact force as the trace shows it (its contact sensor, readable in compiled
    code) equals the sum of |mj_contactForce| over the hand's contacts (the force a strike
    presses the link with), substep by substep through a strike of link 5."""
    plant = ArmPlant()
    plant.reset((math.radians(40.0), math.radians(-120.0)), np.random.default_rng(0))
    m, d = plant.model, plant.data
    hand, out = m.geom("hand").id, np.zeros(6)
    imp = Impact("link5", 0.0, 0.8, (1.0, 0.0, -0.3))
    origin = plant.site_position("push_link5")
    u = np.array([c.u_off for c in plant.consts])
    seen = 0
    for i in range(300):
        pos = imp.position(i * m.opt.timestep, origin)
        if pos is None:
            break
        plant.set_hand(pos, imp.velocity(i * m.opt.timestep))
        plant.advance(1, u)
        direct = 0.0
        for c in range(d.ncon):
            if hand in (d.contact[c].geom1, d.contact[c].geom2):
                mujoco.mj_contactForce(m, d, c, out)
                direct += math.hypot(*out[:3])
        assert plant.contact_force_n() == pytest.approx(direct, rel=1e-12, abs=1e-12)
        seen += direct > 1.0
    assert seen > 10  # the strike pressed the link for many substeps
