"""The CRR arm (§6.2) as a custom plant: its MJCF without the cylinder bodies, two tendon
cylinders P-R and S-U, beside the slider-crank model of ``pneuarm.plants.arm``.

The two models share links, masses, joints, valve, chambers and controllers; they differ only
where a tendon cylinder is massless: the slider-crank model carries the barrels (2a, 4a) and
pistons with rods (2b, 4b) of App. D.2 as bodies in closed loops, the tendon model has none of
them. ``inertia_difference`` measures that difference over the workspace; the arm's scenarios on
both are run by ``pneuarm.study.crr_tendon`` (a plant does not load scenarios).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import mujoco
import numpy as np

from pneuarm.params import ActuatorParams
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.model import build_arm_mjcf
from pneuarm.plants.arm.params import ArmParams, default_arm_params
from pneuarm.plants.custom.robot import Robot, build_robot

CYLINDER_BODIES = ("barrel2a", "barrel4a")  # with the pistons 2b, 4b below them
MECHANICAL_MARGIN_RAD = math.radians(1.0)
"""The tendon model's joints get their MJCF range this much beyond the stroke's ends (the
geometry check puts the end stops back at the ends; the slider-crank toggles lie further out)."""


def crr_tendon_spec(arm: ArmParams | None = None) -> mujoco.MjSpec:
    """The arm's MJCF (``build_arm_mjcf``) without cylinder bodies, loops, piston motors and
    piston sensors: links 3 and 5 on their hinges, with the sites P, R, S, U."""
    arm = arm or default_arm_params()
    spec = mujoco.MjSpec.from_string(build_arm_mjcf(arm))
    for body in CYLINDER_BODIES:
        spec.delete(spec.body(body))
    for eq in list(spec.equalities):
        spec.delete(eq)
    for act in list(spec.actuators):
        spec.delete(act)
    for sensor in list(spec.sensors):
        if sensor.name.startswith("piston"):
            spec.delete(sensor)
    for key in list(spec.keys):
        spec.delete(key)
    for name, (lo, hi) in (("theta13", geo.theta13_range(arm)), ("theta35", geo.theta35_range(arm))):
        spec.joint(name).range = [lo - MECHANICAL_MARGIN_RAD, hi + MECHANICAL_MARGIN_RAD]
    spec.modelname = "crr_arm_tendons"
    return spec


def crr_table(arm: ArmParams | None = None, actuator: ActuatorParams | None = None) -> dict[str, Any]:
    """The actuator table of the tendon CRR arm: cylinder 1 from P to R, cylinder 2 from S to
    U; pin-to-pin at full retraction d_retracted + rod length (App. D.1)."""
    arm = arm or default_arm_params()
    actuator = actuator or ActuatorParams()
    shared = {k: dataclasses.asdict(getattr(actuator, k)) for k in ("gas", "valve", "friction")}
    return {
        "plant": {"timestep_s": arm.timestep_s},
        "cylinders": {
            "theta13": {"joint": "theta13", "sites": ["P", "R"], "min_moment_arm_m": 5e-3,
                        "length_retracted_m": arm.d1_retracted_m + arm.l_qr_m,
                        "actuator": {**shared, "cylinder": dataclasses.asdict(arm.cylinder1)}},
            "theta35": {"joint": "theta35", "sites": ["S", "U"], "min_moment_arm_m": 5e-3,
                        "length_retracted_m": arm.d2_retracted_m + arm.l_tu_m,
                        "actuator": {**shared, "cylinder": dataclasses.asdict(arm.cylinder2)}},
        },
        "links": {"link3": "push_link3", "link5": "push_link5"},
    }


def crr_robot(arm: ArmParams | None = None, actuator: ActuatorParams | None = None) -> Robot:
    """The tendon CRR arm as a validated robot."""
    return build_robot(crr_tendon_spec(arm), crr_table(arm, actuator), "CRR tendon table")


def massless_cylinders(arm: ArmParams | None = None) -> ArmParams:
    """``arm`` with its barrels and pistons 1e9 times lighter (the parameter set needs them
    positive): the slider-crank model of the massless cylinders the tendon model assumes."""
    arm = arm or default_arm_params()
    light = {k: getattr(arm, k) * 1e-9 for k in ("m2a_kg", "m2b_kg", "m4a_kg", "m4b_kg", "i2a_p_kg_m2",
                                                    "i2b_q_kg_m2", "i4a_g4a_kg_m2", "i4b_t_kg_m2")}
    return dataclasses.replace(arm, **light)


def inertia_difference(n: int = 9, arm: ArmParams | None = None) -> dict[str, float]:
    """What the cylinder bodies add to the joint-space inertia and gravity, over an n x n grid
    of the workspace: max of ΔM_jj / M_jj and of |Δg_j| (N m), from the closed-chain model of
    App. D.3 with and without them (Pinocchio; the tendon model equals the latter)."""
    from pneuarm.plants.arm.dynamics import FullArmDynamics

    arm = arm or default_arm_params()
    full, bare = FullArmDynamics(arm), FullArmDynamics(massless_cylinders(arm))
    rel, dg = np.zeros(2), np.zeros(2)
    for t13 in np.linspace(*geo.theta13_range(arm), n):
        for t35 in np.linspace(*geo.theta35_range(arm), n):
            q = np.array([t13, t35])
            m_full, m_bare = full.mass_matrix(q), bare.mass_matrix(q)
            rel = np.maximum(rel, np.diag(m_full - m_bare) / np.diag(m_bare))
            dg = np.maximum(dg, np.abs(full.gravity(q) - bare.gravity(q)))
    return {"dM11_rel_max": float(rel[0]), "dM22_rel_max": float(rel[1]),
            "dg13_nm_max": float(dg[0]), "dg35_nm_max": float(dg[1])}
