"""Which cylinder is identified: its known parameters, the load it moves, where its keys go.

The testbed's cylinder moves the cart (a constant mass, no gravity: the mass is identified).
A robot's cylinder (the arm's, or a custom robot's) is identified a cylinder at a time with the
robot's other joints clamped: it moves its joint against the robot's inertia and gravity,
which the robot model gives (``LoadTable``: along the stroke s, the effective mass
m(s) = M_jj / (ds/dq)^2, the gravity load g_j / (ds/dq) and the joint's own damping
d_j / (ds/dq)^2 of the joint equation M_jj q'' + M_jj'/2 q'^2 + d_j q' + g_j = (ds/dq) F,
written in s). Its dry friction (MJCF ``frictionloss``) is not in it: it would be found as part
of the seal friction.

Fitted parameters are written to the keys of the plant they came from: ``plant.actuator.*``
and ``plant.moving_mass_kg`` on the testbed; on the arm ``plant.arm.cylinder1/2.*`` for the
cylinder's own values and ``plant.actuator.valve/friction.*`` for what its two actuators share;
on a custom robot the actuator-table keys ``cylinders.<axis>.actuator.*``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from pneuarm.params import ActuatorParams, TestbedParams, apply_preset

LOAD_POINTS = 81  # samples of a robot joint's range in its load table


@dataclass(frozen=True)
class LoadTable:
    """What the piston moves, along the stroke: effective mass, its slope, gravity load."""

    s_m: np.ndarray  # increasing stroke grid, m (two points for a constant load)
    mass_kg: np.ndarray
    dmass_kg_per_m: np.ndarray
    gravity_n: np.ndarray  # force the piston must exert to hold the load still, N
    damping_ns_per_m: np.ndarray  # the joint's own viscous damping (MJCF damping / (ds/dq)^2)

    @classmethod
    def constant(cls, stroke_m: float, mass_kg: float) -> LoadTable:
        s = np.array([0.0, stroke_m])
        return cls(s, np.full(2, mass_kg), np.zeros(2), np.zeros(2), np.zeros(2))

    @property
    def rows(self) -> np.ndarray:
        """(5, n): stroke grid, mass, its slope, gravity load, damping (the replay's view)."""
        return np.ascontiguousarray(np.vstack([self.s_m, self.mass_kg, self.dmass_kg_per_m, self.gravity_n,
                                               self.damping_ns_per_m]))

    def scaled(self, factor: float) -> LoadTable:
        """The same load with the mass scaled (the testbed's fitted mass)."""
        return dataclasses.replace(self, mass_kg=self.mass_kg * factor, dmass_kg_per_m=self.dmass_kg_per_m * factor)


# internal parameter name -> (the field of ActuatorParams it lands in, or "" for the load)
FIELDS = {
    "area": "valve.plant_area_max_m2", "spool_hz": "valve.spool_cutoff_hz",
    "v_dead_a": "cylinder.dead_volume_cap_m3", "v_dead_b": "cylinder.dead_volume_rod_m3",
    "delay": "cylinder.tube_length_m", "droop": "cylinder.supply_droop_pa_s_per_kg",
    "p_supply": "cylinder.p_supply_pa",
    "f_static": "friction.f_static_n", "f_coulomb": "friction.f_coulomb_n",
    "c_viscous": "friction.c_viscous_kg_per_s", "v_stribeck": "friction.v_stribeck_m_per_s",
}


@dataclass(frozen=True)
class Target:
    """The cylinder under identification.

    Attributes
    ----------
    plant, axis : ``testbed``/``arm``/``custom`` and the axis name (``x`` on the testbed).
    actuator : the known (base) parameters of its actuator, its own cylinder included.
    substep_s : the physics substep the plant runs at (the transport delay is whole substeps).
    load : the load table (on the testbed the base moving mass, fitted as a factor).
    mass_key : the key of the testbed's moving mass ('' on a robot: its mass is the model's).
    prefix : per ActuatorParams table (valve, cylinder, friction) the key prefix it is written to.
    hold : the other axes' clamped positions (robot units), '' on the testbed.
    """

    plant: str
    axis: str
    actuator: ActuatorParams
    substep_s: float
    load: LoadTable
    mass_key: str
    prefix: dict[str, str]
    hold: tuple[float, ...] = ()
    scenario: str = ""

    def key(self, name: str) -> str:
        """The settable key of internal parameter ``name`` (``mass`` too)."""
        if name == "mass":
            return self.mass_key
        table, field_ = FIELDS[name].split(".")
        return f"{self.prefix[table]}.{field_}"

    def sharing_note(self) -> str:
        """Which written keys other cylinders share ('' if none)."""
        if self.plant == "arm":
            return ("plant.actuator.valve.* and plant.actuator.friction.* are shared by both arm cylinders "
                    "(the arm has one valve and one friction set); identify the other cylinder and choose")
        return ""


def testbed_target(plant_table: dict[str, Any] | None = None) -> Target:
    """The testbed's cylinder with the known parameters of ``plant_table`` (``plant.*`` keys as
    a nested table, the preset applied)."""
    table, _ = apply_preset("testbed", dict(plant_table or {}), {})
    tp = TestbedParams().with_overrides(table, prefix="plant")
    pre = {t: f"plant.actuator.{t}" for t in ("valve", "cylinder", "friction")}
    return Target("testbed", "x", tp.actuator, tp.timestep_s,
                  LoadTable.constant(tp.actuator.cylinder.stroke_m, tp.moving_mass_kg), "plant.moving_mass_kg", pre)


def axis_joint(plant, j: int) -> str:
    """The MuJoCo joint that axis ``j`` of a plant moves (the one a clamp blocks)."""
    if plant.name == "testbed":
        return plant.piston_joint
    if plant.name == "arm":
        from pneuarm.plants.arm.plant import JOINTS

        return JOINTS[j]
    return plant.robot.cylinders[j].joint


def plant_actuator(plant, j: int) -> ActuatorParams:
    """Axis ``j``'s actuator parameters (its own cylinder in them)."""
    return plant.params.actuator if plant.name == "testbed" else plant.actuators[j]


def stroke_table(plant, j: int, hold: np.ndarray, points: int = LOAD_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """(q grid over axis j's range, stroke at each q) with the other axes at ``hold``: the
    stroke integrated from MuJoCo's moment arms ds/dq, from the retracted end (trapezoids, then
    scaled so the two ends of the range are the two ends of the stroke)."""
    lo, hi = plant.ranges[j]
    q = np.linspace(lo, hi, points)
    arms = np.empty(points)
    for k, qk in enumerate(q):
        at = np.array(hold, float)
        at[j] = qk
        arms[k] = plant.moment_arms(at)[j]
    s = np.r_[0.0, np.cumsum(0.5 * (arms[1:] + arms[:-1]) * np.diff(q))]
    stroke = plant_actuator(plant, j).cylinder.stroke_m
    s = s * (stroke / s[-1]) if s[-1] > 0 else stroke + s * (stroke / -s[-1])
    return q, s


def robot_load(plant, j: int, hold: np.ndarray) -> LoadTable:
    """The load table of axis ``j`` of a robot plant with the other axes held at ``hold``."""
    q, s = stroke_table(plant, j, hold)
    m = np.empty(len(q))
    g = np.empty(len(q))
    arm = np.empty(len(q))
    for k, qk in enumerate(q):
        at = np.array(hold, float)
        at[j] = qk
        arm[k] = plant.moment_arms(at)[j]
        m[k] = plant.info(j, 0.01, at=at).moving_mass_kg / arm[k] ** 2
        g[k] = plant.gravity_torque(at)[j] / arm[k]
    model = plant.model
    damping = float(model.dof_damping[model.jnt_dofadr[model.joint(axis_joint(plant, j)).id]]) / arm**2
    order = np.argsort(s)
    s, m, g, damping = s[order], m[order], g[order], damping[order]
    return LoadTable(s, m, np.gradient(m, s), g, damping)


def robot_target(scenario: str, axis: str, overrides: tuple[str, ...] = ()) -> tuple[Target, Any]:
    """A robot's cylinder from a scenario (name or file, with ``KEY=VALUE`` overrides as
    ``--set`` takes them) and the plant built for it."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    spec = load_scenario(scenario, list(overrides))
    if spec.plant == "testbed":
        raise ValueError(f"experiment.scenario = {scenario!r}: a testbed scenario; the testbed is the "
                         "default (leave experiment.scenario and experiment.axis empty)")
    plant = build_run(spec)[0]
    names = [a.name for a in plant.axes]
    if axis not in names:
        raise ValueError(f"experiment.axis = {axis!r}: the {spec.plant} plant's axes are {names}")
    j = names.index(axis)
    hold = np.array([0.5 * (lo + hi) for lo, hi in plant.ranges])
    if spec.plant == "arm":
        cyl = f"plant.arm.cylinder{j + 1}"
        pre = {"valve": "plant.actuator.valve", "cylinder": cyl, "friction": "plant.actuator.friction"}
    else:
        pre = {t: f"cylinders.{axis}.actuator.{t}" for t in ("valve", "cylinder", "friction")}
    target = Target(spec.plant, axis, plant_actuator(plant, j), float(plant.model.opt.timestep),
                    robot_load(plant, j, hold), "", pre, tuple(float(v) for v in hold), scenario)
    return target, plant

