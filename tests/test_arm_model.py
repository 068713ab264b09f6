"""The CRR arm MJCF: generation, loop closure, maps in MuJoCo, hanging and falling."""

import mujoco
import numpy as np
import pytest

from pneuarm.params import END_STOP_DAMPRATIO, END_STOP_IMPEDANCE
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import FullArmDynamics
from pneuarm.plants.arm.model import (
    ARM_XML,
    SCENE_XML,
    TREE_JOINTS,
    arm_model,
    arm_state,
    build_arm_mjcf,
    build_scene_mjcf,
    loop_residual_m,
    set_configuration,
)
from pneuarm.plants.arm.params import default_arm_params

P = default_arm_params()
R13, R35 = geo.theta13_range(P), geo.theta35_range(P)


@pytest.fixture(scope="module")
def model():
    return arm_model(P)


def test_committed_files_are_the_generator_output():
    assert ARM_XML.read_text() == build_arm_mjcf(P)
    assert SCENE_XML.read_text() == build_scene_mjcf()


def test_scene_compiles_and_steps_without_warnings():
    m = mujoco.MjModel.from_xml_path(str(SCENE_XML))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_forward(m, d)
    assert loop_residual_m(m, d) < 1e-8  # the home keyframe is consistent with the loops
    for _ in range(500):
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    assert all(w.number == 0 for w in d.warning)


def test_names_actuators_ranges_and_one_tree(model):
    for name in TREE_JOINTS:
        model.joint(name)
    for name in ("push_link3", "push_link5", "end_effector", "piston1_site", "piston2_site"):
        model.site(name)
    base = model.body("base").id
    assert all(model.body_rootid[b] == base for b in range(1, model.nbody))
    for i, joint in enumerate(("piston1", "piston2")):
        act = model.actuator(f"piston{i + 1}_force")
        assert model.actuator_trnid[act.id, 0] == model.joint(joint).id
        assert act.gear[0] == 1.0 and model.actuator_ctrllimited[act.id]
        assert tuple(act.ctrlrange) == (-P.piston_force_limit_n, P.piston_force_limit_n)
        assert not model.jnt_limited[model.joint(joint).id]  # the stops act at the joints
    # end stops in joint space: θ ranges are the strokes' ends, at MuJoCo's stiffest setting
    for joint, rng in (("theta13", R13), ("theta35", R35)):
        j = model.joint(joint).id
        assert model.jnt_limited[j] and tuple(model.jnt_range[j]) == pytest.approx(rng, abs=1e-9)
        assert tuple(model.jnt_solref[j]) == (2 * P.timestep_s, END_STOP_DAMPRATIO)
        assert tuple(model.jnt_solimp[j, :2]) == (END_STOP_IMPEDANCE, END_STOP_IMPEDANCE)
    assert model.opt.timestep == P.timestep_s
    assert tuple(model.eq_solref[0]) == (P.loop_timeconst_s, 1.0)


def test_configuration_from_maps_satisfies_the_loops(model):
    d = mujoco.MjData(model)
    for t13 in np.linspace(*R13, 7):
        for t35 in np.linspace(*R35, 7):
            set_configuration(model, d, t13, t35, P, 1.0, -2.0)
            assert loop_residual_m(model, d) < 1e-8
            # constraint velocities vanish too (the velocity maps are consistent)
            jv = d.efc_J[: d.ne] @ d.qvel
            assert np.max(np.abs(jv)) < 1e-8
    with pytest.raises(ValueError, match="theta13"):
        set_configuration(model, d, 1.5, -2.0, P)


def _run(model, seconds, force_fn, theta0):
    d = mujoco.MjData(model)
    set_configuration(model, d, *theta0, P)
    worst_loop, worst_map, n_in = 0.0, 0.0, 0
    steps = int(round(seconds / model.opt.timestep))
    for k in range(steps):
        d.ctrl[:] = force_fn(k * model.opt.timestep, d)
        mujoco.mj_step(model, d)
        worst_loop = max(worst_loop, loop_residual_m(model, d))
        s = arm_state(model, d)
        inside = R13[0] <= s["theta13"] <= R13[1] and R35[0] <= s["theta35"] <= R35[1]
        if inside:
            n_in += 1
            # in stroke units (m): θ errors are these divided by the moment arm (7-50 mm)
            worst_map = max(worst_map,
                            abs(geo.stroke_from_theta13(s["theta13"], P) - s["piston1"]),
                            abs(geo.stroke_from_theta35(s["theta35"], P) - s["piston2"]))
    return d, worst_loop, worst_map, n_in


def test_dynamic_run_with_piston_forces_follows_the_maps(model):
    dyn = FullArmDynamics(P)
    th0 = (0.7, -2.0)
    f0 = dyn.holding_forces(th0)

    def forces(t, d):
        return f0 + np.array([25.0 * np.sin(2 * np.pi * 1.5 * t), 6.0 * np.sin(2 * np.pi * 2.5 * t)])

    d, worst_loop, worst_map, n_in = _run(model, 1.0, forces, th0)
    s = arm_state(model, d)
    assert n_in > 4000  # most of the run away from the end stops
    assert abs(s["theta13_dot"]) + abs(s["theta35_dot"]) > 0.1  # it really moved
    assert worst_loop < 1e-5
    assert worst_map < 1e-5


def test_no_force_falls_to_the_retracted_stop_without_nan(model):
    d, worst_loop, _, _ = _run(model, 1.5, lambda t, d: (0.0, 0.0), (0.5, -2.0))
    s = arm_state(model, d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    # gravity drives θ13 to its upper end: cylinder 1 fully retracted, on its end cap
    assert abs(s["piston1"]) < 2e-4
    assert s["theta13"] == pytest.approx(R13[1], abs=0.01)
    assert abs(s["theta13_dot"]) < 0.05
    assert worst_loop < 1e-4


def test_static_piston_forces_from_pinocchio_gravity_hold_the_arm(model):
    dyn = FullArmDynamics(P)
    for th0 in ((0.4, -1.8), (1.0, -2.4)):
        f_hold = dyn.holding_forces(th0)
        d = mujoco.MjData(model)
        set_configuration(model, d, *th0, P)
        dofs = [model.joint(n).dofadr[0] for n in ("theta13", "theta35")]
        mujoco.mj_forward(model, d)
        qacc_free = d.qacc[dofs].copy()  # no force: tens of rad/s^2
        d.ctrl[:] = f_hold
        mujoco.mj_forward(model, d)
        # held to MuJoCo's soft-constraint accuracy (impedance 0.9999: ~1e-4 relative)
        assert np.max(np.abs(d.qacc[dofs])) < 3e-4 * np.max(np.abs(qacc_free))
        assert np.max(np.abs(qacc_free)) > 10.0
        for _ in range(1000):  # 0.2 s
            mujoco.mj_step(model, d)
        s = arm_state(model, d)
        assert abs(s["theta13"] - th0[0]) < 1e-3 and abs(s["theta35"] - th0[1]) < 1e-3
