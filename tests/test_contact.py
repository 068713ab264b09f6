"""The hand's contact force against independent physical estimates (issue 26: a 0.8 m/s strike
on link 3 reported 9.6 kN, 38 N on link 5, randomised strikes 317 kN).

What made kilonewtons, measured by switching one thing at a time (a strike at 0.8 m/s on link3
under arm-track's MPCs, docs/arm_control.md): the time step made no difference (0.2 -> 0.1 ms:
9.64 -> 9.66 kN), nor the speed (0.2 m/s: 9.64 kN); the contact's time constant and the hand's
size did (0.005 s: 24.7 kN, 0.05 s: 3.1 kN; radius 1 / 4 cm: 6.6 / 15.7 kN) with the
penetration (31 mm) the same: the kinematic hand of infinite mass ran its path 3 cm past a link
that could not give way (θ13 on its end stop, piston 1 bottomed) and the number was the soft
contact's restoring force at that depth. The hand is now a human hand (pneuarm.plants.hand).
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from pneuarm.plants import hand as H
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.events import Impact
from pneuarm.study import properties as prop

ROOT = Path(__file__).resolve().parents[1]
REACH_M = 0.45  # the arm's reach from A (link 3 0.2 m, link 5 0.3 m)
K, B, M = H.HAND_STIFFNESS_N_PER_M, H.HAND_DAMPING_NS_PER_M, H.HAND_MASS_KG


def _strike(plant: ArmPlant, imp: Impact):
    """Step a strike substep by substep with the valves centred; per substep: the reported
    force, the normal force on the hand (world), the penetration and the drive force."""
    plant.reset((math.radians(40.0), math.radians(-120.0)), np.random.default_rng(0))
    m, d = plant.model, plant.data
    u = np.array([c.u_off for c in plant.consts])
    origin = plant.site_position(f"push_{imp.link}")
    dt = m.opt.timestep
    rows = []
    _, v0 = plant.hand_state()
    t0 = d.time
    out = np.zeros(6)
    hand = m.geom("hand").id
    while True:
        t = imp.start_s + d.time - t0
        pos = imp.position(t, origin)
        if pos is None:
            break
        plant.set_hand(pos, imp.velocity(t))
        if not rows:
            _, v0 = plant.hand_state()
        plant.advance(1, u)
        f_world, pen = np.zeros(3), 0.0
        for i in range(d.ncon):
            con = d.contact[i]
            if hand in (con.geom1, con.geom2):
                mujoco.mj_contactForce(m, d, i, out)
                f = con.frame.reshape(3, 3).T @ out[:3]  # on geom2, world frame
                f_world += f if con.geom2 == hand else -f
                pen = max(pen, -con.dist)
        drive = np.array([d.actuator_force[m.actuator(f"{j}_drive").id] for j in H.HAND_JOINTS])
        rows.append((plant.contact_force_n(), *f_world, pen, *drive))
    _, v1 = plant.hand_state()
    return np.array(rows), v0, v1, dt


@pytest.mark.parametrize("link, direction", [("link3", (1.0, 0.0, -0.3)), ("link5", (1.0, 0.0, -0.3)),
                                             ("link3", (-0.6, 0.0, 0.8)), ("link5", (-1.0, 0.0, 0.0))])
def test_contact_impulse_equals_the_hands_momentum_change(link, direction):
    """Momentum: over the strike, m_h (v1 - v0) = the contact impulse on the hand plus its drive's
    impulse (the contact force integrated from mj_contactForce each substep), to 3 %; and the
    reported magnitude integrates to at least that impulse's size."""
    imp = Impact(link, 0.0, 0.8, direction)
    rows, v0, v1, dt = _strike(ArmPlant(), imp)
    contact = rows[:, 1:4].sum(axis=0) * dt
    drive = rows[:, 5:8].sum(axis=0) * dt
    assert np.linalg.norm(contact) > 0.05  # a real strike (the hand's momentum is 0.48 N s)
    err = np.linalg.norm(M * (v1 - v0) - (contact + drive))
    assert err < 0.03 * np.linalg.norm(contact), (M * (v1 - v0), contact, drive)
    assert rows[:, 0].sum() * dt >= 0.99 * np.linalg.norm(contact)


def test_contact_force_is_penetration_times_the_hands_stiffness_against_a_fixed_link():
    """Penetration x stiffness: the hand driven at 0.8 m/s into a fixed capsule of link 3's size
    (world geometry: it cannot give way, so the contact's effective mass is the hand's). Each
    substep's normal force is K_c d + B_c d' (d the penetration, d' its rate) plus the drive's
    push along the normal (MuJoCo's soft contact carries a steady push through d_imp), to 5 % of
    the peak (measured 3.5 %: the penetration rate is a finite difference at 5 kHz); the peak lies between the spring-mass impact v sqrt(K_c m_h) / 2 and the bound."""
    xml = ('<mujoco><option timestep="0.0002"/><worldbody><geom name="link" type="capsule" '
           'fromto="0 0 0 0.2 0 0" size="0.012" contype="0" conaffinity="2"/></worldbody>'
           "<actuator>\n  </actuator></mujoco>")
    xml = xml.replace("</worldbody>", "\n  </worldbody>")
    m = mujoco.MjModel.from_xml_string(H.with_hand(xml))
    d = mujoco.MjData(m)
    v = np.array([0.0, 0.0, -0.8])
    start = np.array([0.1, 0.0, 0.032 + 0.01])  # 1 cm above the surface, falling at 0.8 m/s
    qadr = [m.joint(j).qposadr[0] for j in H.HAND_JOINTS]
    dadr = [m.joint(j).dofadr[0] for j in H.HAND_JOINTS]
    act = [m.actuator(f"{j}_drive").id for j in H.HAND_JOINTS]
    d.qpos[qadr] = start - H.HAND_PARK
    d.qvel[dadr] = v
    dt = m.opt.timestep
    out = np.zeros(6)
    rows = []
    for k in range(int(0.08 / dt)):  # 64 mm of path: it stops 22 mm past the surface
        d.ctrl[act] = H.drive_command(start + v * (k * dt), v)
        mujoco.mj_step(m, d)
        f_n, pen = 0.0, 0.0
        if d.ncon:
            mujoco.mj_contactForce(m, d, 0, out)
            f_n, pen = out[0], -d.contact[0].dist
        rows.append((f_n, pen, -d.actuator_force[act[2]]))
    f_n, pen, drive_down = np.array(rows).T
    touching = pen > 0
    assert touching.sum() > 50
    rate = np.gradient(pen, dt)
    estimate = K * pen + B * rate + H.HAND_CONTACT_IMPEDANCE * np.maximum(drive_down, 0.0)
    inner = touching & np.roll(touching, 1) & np.roll(touching, -1)
    peak = f_n.max()
    assert np.max(np.abs(f_n[inner] - estimate[inner])) < 0.05 * peak
    assert 0.5 * 0.8 * math.sqrt(K * M) < peak <= H.strike_force_bound_n(0.8, 0.03)
    # pressed steadily at the end, the force is the drive's spring over the path's lead
    assert f_n[-1] == pytest.approx(drive_down[-1], rel=0.03)


def _strike_scenario(link: str, speed: float, direction, tmp_path: Path) -> dict:
    text = (ROOT / "scenarios" / "arm-track.toml").read_text()
    text += (f'\n[[impacts]]\nlink = "{link}"\nstart_s = 0.5\nspeed_m_per_s = {speed}\n'
             f"direction = {list(direction)}\n")
    path = tmp_path / f"strike-{link}.toml"
    path.write_text(text)
    metrics, _, _ = simulate_scenario(load_scenario(str(path), ["duration_s=0.8"]))
    return metrics


def test_reported_strike_forces_on_both_links_are_physical(tmp_path):
    """The issue's strike (0.8 m/s on link 3 and on link 5 under arm-track's MPCs): each
    max_contact_force_n lies between the hand's momentum spread over the strike and the bound
    of an impact on an immovable link (hundreds of newtons at most, not kilonewtons), and the
    two links' forces are of one order (link 3 pinned on its stop no longer multiplies it)."""
    forces = {}
    for link in ("link3", "link5"):
        metrics = _strike_scenario(link, 0.8, (1.0, 0.0, -0.3), tmp_path)
        forces[link] = metrics["max_contact_force_n"]
        t_strike = 2 * (0.05 + 0.03) / 0.8
        assert M * 0.8 / t_strike < forces[link] <= H.strike_force_bound_n(0.8, 0.03), (link, forces)
    assert 0.2 < forces["link3"] / forces["link5"] < 5.0, forces


def test_randomised_strikes_stay_below_the_physical_bound():
    """The property suite's strikes (speeds 0.3-1 m/s, any direction, overtravel up to 5 cm):
    each run's peak contact force stays under the bound of its own speed and overtravel."""
    cases = [c for c in prop.generate(240, duration_s=1.0) if c.event_kind == "impact"][:4]
    assert cases
    for case in cases:
        plant, axes, events = prop.build(case)
        from pneuarm.sim.loop import run_loop

        trace = run_loop(plant, axes, case.duration_s, events=events, seed=case.seed, keep_diagnostics=False)
        ev = case.events[0]
        # the link may swing into the hand: relative speed up to the hand's plus the link's,
        # the link's at most (|dθ13| + |dθ35|) times the arm's reach (0.45 m)
        link = REACH_M * float(np.max(np.abs(trace["theta13_dot"]) + np.abs(trace["theta35_dot"])))
        bound = H.strike_force_bound_n(ev["speed_m_per_s"] + link, ev["overtravel_m"])
        assert trace["contact_n"].max() <= bound, (case.index, link)
