"""The thesis-faithful arm configuration (issue 29): ``plant.configuration = "thesis"`` gives
the joint controllers App. D.4.1's design model, the force maps of eqs. 101-102 and no
feedforward; values written beside it win; the design model is what the controllers see."""

import numpy as np
import pytest

from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.dynamics import SimplifiedArmDynamics, joint_linearisation
from pneuarm.plants.arm.params import ArmDesignParams
from pneuarm.plants.arm.plant import ArmPlant
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import load_scenario

Q0 = np.array([0.72, -2.06])


def _design(sets):
    scn = load_scenario("arm-track", sets)
    return scn.plant_params.design, {j: a.options.feedforward for j, a in scn.axes.items()}


def test_the_thesis_configuration_fills_the_design_and_drops_the_feedforward():
    design, ff = _design([])
    assert (design.dynamics, design.moment_arms, design.stiffness) == ("full", "exact", "tangent")
    assert ff == {"theta13": "gravity", "theta35": "gravity"}
    design, ff = _design(['plant.configuration="thesis"'])
    assert (design.dynamics, design.moment_arms) == ("simplified", "simplified")
    assert ff == {"theta13": "none", "theta35": "none"}


def test_values_written_beside_the_configuration_win():
    design, ff = _design(['plant.configuration="thesis"', 'plant.design.moment_arms="exact"',
                          'joints.theta13.feedforward="gravity"'])
    assert (design.dynamics, design.moment_arms) == ("simplified", "exact")
    assert ff == {"theta13": "gravity", "theta35": "none"}


def test_an_unknown_configuration_names_the_key_and_the_value():
    with pytest.raises(ValueError, match="plant.configuration = 'thesys'.*'thesis'"):
        load_scenario("arm-track", ['plant.configuration="thesys"'])
    with pytest.raises(ValueError, match="design.dynamics"):
        load_scenario("arm-track", ['plant.design.dynamics="exact"'])


@pytest.mark.parametrize("axis", [0, 1])
def test_the_simplified_design_is_app_d41s_linearisation(axis):
    """``info`` under the simplified design: I = M_jj and K = -∂g_j/∂θ_j of the double pendulum
    of App. D.4.1 (checked by a central difference of its gravity), the moment arm of eqs.
    101-102; 'secant' makes K θ0 = -g(θ0)."""
    plant = ArmPlant(design=ArmDesignParams(dynamics="simplified", moment_arms="simplified"))
    simple = SimplifiedArmDynamics(plant.arm)
    info = plant.info(axis, 0.01, at=Q0)
    assert info.moving_mass_kg == pytest.approx(simple.mass_matrix(Q0)[axis, axis], rel=1e-12)
    h = np.zeros(2)
    h[axis] = 1e-5
    k = -(simple.gravity(Q0 + h)[axis] - simple.gravity(Q0 - h)[axis]) / 2e-5
    assert info.stiffness_n_per_m == pytest.approx(k, rel=1e-6)
    arm = (geo.moment_arm_1_simplified if axis == 0 else geo.moment_arm_2_simplified)(Q0[axis], plant.arm)
    assert info.stroke_per_unit == pytest.approx(abs(float(arm)), rel=1e-7)
    full = ArmPlant().info(axis, 0.01, at=Q0)
    assert abs(info.moving_mass_kg / full.moving_mass_kg - 1.0) > 0.01  # the models differ
    secant = ArmPlant(design=ArmDesignParams(dynamics="simplified", stiffness="secant")).info(axis, 0.01, at=Q0)
    assert secant.stiffness_n_per_m * Q0[axis] == pytest.approx(-simple.gravity(Q0)[axis], rel=1e-12)
    assert joint_linearisation(simple, Q0, axis + 1).inertia_kg_m2 == info.moving_mass_kg


def test_the_controllers_see_the_simplified_moment_arms_and_the_plant_stays_exact():
    """The control state's moment arms are eqs. 101-102 (to the table's 1e-8), its gravity the
    simplified model's; the plant's own moment arms (metrics, physics) stay the exact ones."""
    plant = ArmPlant(design=ArmDesignParams(dynamics="simplified", moment_arms="simplified"))
    plant.reset(Q0, np.random.default_rng(0))
    cs = plant.control_state()
    expect = [geo.moment_arm_1_simplified(Q0[0], plant.arm), geo.moment_arm_2_simplified(Q0[1], plant.arm)]
    np.testing.assert_allclose(cs.moment_arms, expect, rtol=1e-7)
    np.testing.assert_allclose(cs.gravity, SimplifiedArmDynamics(plant.arm).gravity(Q0), atol=2e-3)
    exact = [geo.moment_arm_1(Q0[0], plant.arm), geo.moment_arm_2(Q0[1], plant.arm)]
    np.testing.assert_allclose(plant.moment_arms(Q0), exact, rtol=1e-7)
    assert abs(cs.moment_arms[0] / exact[0] - 1.0) > 0.1  # eq. 101 is 1.2-1.7x the exact arm here


def test_in_closed_loop_the_force_reference_is_the_torque_over_eq_101s_arm():
    """Under the thesis configuration every step's piston force reference is its torque command
    over eq. 101/102's arm at the angle it was computed from (the ticks run compiled)."""
    _, tr, _ = simulate_scenario(load_scenario("arm-track", ['plant.configuration="thesis"', "duration_s=1.0"]))
    p = ArmPlant().arm
    for joint, fn in (("theta13", geo.moment_arm_1_simplified), ("theta35", geo.moment_arm_2_simplified)):
        step = np.flatnonzero(np.diff(tr[joint + "_cmd"]) != 0) + 1  # rows where a new command acts
        assert len(step) > 50
        # the command of row i was computed at the start of its tick: the angle of row i - 1
        arm = fn(tr[joint][step - 1], p)
        np.testing.assert_allclose(tr[joint + "_f_ref"][step] * arm, tr[joint + "_cmd"][step], rtol=1e-6)
