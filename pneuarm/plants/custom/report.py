"""What ``pneuarm robot`` reports of a robot, and where pneuarm's defaults do not suit a joint.

Per cylinder (:func:`describe`): the geometry the check found (range, moment arms, gravity
loads, the forces holding takes against what the supply gives), the joint's inertia over its
range, the seal friction it will apply (at the piston and through the moment arm at the joint)
and the MPC rate its inertia needs. :func:`advice` turns them into warnings: a supply too weak
to hold the robot, a hinge too light for the MPC's rate (the measured boundary
``mpc_min_inertia``, docs/your_robot.md), the test cylinder's seal friction on another bore.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pneuarm.params import CylinderParams, FrictionParams
from pneuarm.plants.custom.plant import CustomPlant
from pneuarm.plants.custom.robot import Cylinder, Robot

MPC_MIN_INERTIA_COEFF = 16.0
"""kg m^2 s^-1.5: a hinge under the docs' per-joint MPC (scenarios/pendulum-lift.toml's
settings) chatters or oscillates when its inertia J < this x T^1.5, T the MPC's period
(measured: ``python scripts/robot_rate_study.py``, docs/your_robot.md: the boundary lies
between 12 and 20 at 100-1000 Hz; the bore, du_max_n, K_max below 1000 N m/rad and the Kalman
filter's noise settings do not move it; B_max 1 or 10 instead of 3, a K_max of 1e4 and the
force-loop model's omega_n x 2 raise it, up to 4x)."""
PISTON_UNIT_DEFAULTS = ("k_max_nm_per_rad", "b_max_nms_per_rad", "f_max_nm", "du_max_nm")
"""MPC parameters (their keys on a joint) whose defaults are the testbed's piston figures
(N/m, N s/m, N, N/step), taken as N m/rad, N m s/rad, N m, N m/step on a joint; with all of them (and the rest at
their defaults) the MPC chatters on the measured joints at every inertia and rate
(scripts/robot_rate_study.py, ``mpc-default``)."""
MPC_NAMES = ("mpc-v1", "mpc-v2")  # the MPCs, whose bounds default to the piston figures
RATE_MEASURED_ON = "mpc-v1"  # the MPC of the rate study; mpc-v2's boundary is not measured (no warning)
INERTIA_SAMPLES = 9  # points per axis range at which the inertia's extremes are sampled
GRID_AXES = 3  # up to this many axes every combination of those points (9^3 = 729 configurations)


class RobotWarning(UserWarning):
    """A custom robot's joint that pneuarm's defaults do not suit (``advice``)."""


RATES_HZ = (100.0, 125.0, 200.0, 250.0, 500.0, 1000.0)  # controller rates dividing the 1 kHz loop
DEFAULT_MPC_RATE_HZ = 100.0  # MPCParams.rate_hz (§5.3.5.2)
FRICTION_BORE_M = CylinderParams().bore_m
"""The bore of the cylinder whose seals ``FrictionParams``' defaults were fitted on (the
testbed's 1-1/16" Bimba, §3.2.2)."""
BORE_TOLERANCE_M = 1e-4  # a table's 0.027 m is that cylinder (26.99 mm)


def mpc_min_inertia(rate_hz: float) -> float:
    """The smallest hinge inertia (kg m^2) the docs' MPC suits at ``rate_hz``
    (``MPC_MIN_INERTIA_COEFF``)."""
    return MPC_MIN_INERTIA_COEFF * (1.0 / rate_hz) ** 1.5


def suggested_rate_hz(inertia_kg_m2: float) -> float:
    """The lowest controller rate of ``RATES_HZ`` at which the MPC suits a hinge of this
    inertia (NaN: none does)."""
    return next((r for r in RATES_HZ if inertia_kg_m2 >= mpc_min_inertia(r)), math.nan)


def scaled_friction(c: Cylinder) -> FrictionParams:
    """The default seal friction scaled to the cylinder's bore by the seal's perimeter.

    assumed: a lip seal's friction force (breakaway, Coulomb and viscous) is proportional to
    the sealed circumference at the same pressures and seal profile, so to the bore; the
    thesis fits one cylinder (§3.2.2) and gives no scaling. Only a guide: measure it.
    """
    f, ratio = c.actuator.friction, c.actuator.cylinder.bore_m / FRICTION_BORE_M
    return f.replace(f_static_n=f.f_static_n * ratio, f_coulomb_n=f.f_coulomb_n * ratio,
                     c_viscous_kg_per_s=f.c_viscous_kg_per_s * ratio)


def inertia_extremes(plant: CustomPlant, samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Each axis's least and largest inertia (kg m^2; kg on a slide) over the robot's ranges:
    every combination of ``samples`` points per axis up to ``GRID_AXES`` axes, beyond that
    each axis swept alone about the middle (an axis's inertia changes with the joints beyond
    it, not with its own angle)."""
    grids = [np.linspace(lo, hi, samples) for lo, hi in plant.ranges]
    mid = np.array([0.5 * (lo + hi) for lo, hi in plant.ranges])
    if len(grids) <= GRID_AXES:
        configs = np.array(np.meshgrid(*grids, indexing="ij")).reshape(len(grids), -1).T
    else:
        configs = np.array([np.where(np.arange(len(mid)) == j, q, mid) for j, g in enumerate(grids) for q in g])
    diag = np.array([np.diag(plant.mass_matrix(q)) for q in configs])
    return diag.min(axis=0), diag.max(axis=0)


def describe(robot: Robot, samples: int = 41) -> list[dict[str, float | str]]:
    """Per cylinder, what its geometry gives over its stroke: the joint range (deg or m), the
    moment arm's extremes (mm/rad; 1000 on a slide), the gravity load's extremes and the
    largest force that holding takes, against the pressure force the supply can give
    (extending: (p_s - p_atm) A_cap; retracting: (p_s - p_atm) A_rod); the joint's inertia at
    mid-range and its extremes over the robot's ranges (``inertia_extremes``); the seal's breakaway friction at the piston (N) and at the
    joint (N m or N, through the moment arm's extremes); the lowest MPC rate its inertia
    suits (NaN on a slide: not measured). The other axes stay at the middle of their ranges."""
    plant = CustomPlant(robot)
    mid = np.array([0.5 * (lo + hi) for lo, hi in plant.ranges])
    plant.reset(mid, np.random.default_rng(0))
    least, most = inertia_extremes(plant, INERTIA_SAMPLES)
    rows = []
    for j, (c, unit) in enumerate(zip(robot.cylinders, robot.units)):
        scale = 180 / math.pi if unit == "rad" else 1.0
        arms, loads = [], []
        for q in np.linspace(*c.range, samples):
            at = mid.copy()
            at[j] = q
            arms.append(plant.moment_arms(at)[j])
            loads.append(plant.gravity_torque(at)[j])
        arms, loads = np.array(arms), np.array(loads)
        hold = loads / arms  # the piston force, signed by the arm's sign
        arms = np.abs(arms)
        cyl, p_atm = c.actuator.cylinder, c.actuator.gas.p_atm_pa
        fr = c.actuator.friction
        breakaway = max(fr.f_static_n, fr.f_coulomb_n)
        rows.append({
            "cylinder": c.name, "joint": c.joint, "kind": c.kind,
            "range_lo": c.range[0] * scale, "range_hi": c.range[1] * scale,
            "unit": "deg" if unit == "rad" else "m",
            "arm_min_mm": 1e3 * float(arms.min()), "arm_max_mm": 1e3 * float(arms.max()),
            "load_min": float(loads.min()), "load_max": float(loads.max()),
            "hold_extend_n": float(max(hold.max(), 0.0)), "hold_retract_n": float(max(-hold.min(), 0.0)),
            "extend_max_n": (cyl.p_supply_pa - p_atm) * cyl.area_cap_m2,
            "retract_max_n": (cyl.p_supply_pa - p_atm) * cyl.area_rod_m2,
            "inertia_mid": float(plant.mass_matrix(mid)[j, j]),
            "inertia_min": float(least[j]), "inertia_max": float(most[j]),
            "friction_n": breakaway,
            "friction_joint_min": breakaway * float(arms.min()), "friction_joint_max": breakaway * float(arms.max()),
            "mpc_rate_hz": suggested_rate_hz(float(least[j])) if unit == "rad" else math.nan,
        })
    return rows


GEOMETRY_COLUMNS = ("cylinder", "joint", "kind", "range_lo", "range_hi", "unit", "arm_min_mm", "arm_max_mm",
                    "load_min", "load_max", "hold_extend_n", "hold_retract_n", "extend_max_n", "retract_max_n")
CONTROL_COLUMNS = ("cylinder", "inertia_mid", "inertia_min", "inertia_max", "friction_n", "friction_joint_min",
                   "friction_joint_max", "mpc_rate_hz")


def rate_warning(c: Cylinder, inertia_kg_m2: float, rate_hz: float) -> str:
    """The warning for a hinge too light for an MPC at ``rate_hz`` ("" if it suits)."""
    need = mpc_min_inertia(rate_hz)
    if inertia_kg_m2 >= need:
        return ""
    rate = suggested_rate_hz(inertia_kg_m2)
    fix = (f"run its controller at rate_hz = {rate:g} or faster" if math.isfinite(rate) else
           f"no rate of the 1 kHz loop suits it (at 1000 Hz it needs {mpc_min_inertia(1000.0):.2g} kg m^2)")
    return (f"{c.name}: its inertia {inertia_kg_m2:.3g} kg m^2 (the least over the ranges) is below the "
            f"{need:.3g} kg m^2 under which the per-joint MPC at {rate_hz:g} Hz chatters or oscillates "
            f"holding a pose (measured with pendulum-lift's MPC settings, docs/your_robot.md): {fix}")


def friction_warning(c: Cylinder) -> str:
    """The warning for the test cylinder's seal friction on another bore ("" if given or the same)."""
    bore = c.actuator.cylinder.bore_m
    if c.friction_given or abs(bore - FRICTION_BORE_M) <= BORE_TOLERANCE_M:
        return ""
    f, s = c.actuator.friction, scaled_friction(c)
    return (f"{c.name}: no seal friction given: it applies the {1e3 * FRICTION_BORE_M:.1f} mm test cylinder's "
            f"fit (F_S {f.f_static_n:g} N, F_C {f.f_coulomb_n:g} N, C_v {f.c_viscous_kg_per_s:g} kg/s, §3.2.2) to a "
            f"{1e3 * bore:.3g} mm bore; scaled with the seal's perimeter (assumed, x{bore / FRICTION_BORE_M:.2f}) "
            f"it would be F_S {s.f_static_n:.3g} N, F_C {s.f_coulomb_n:.3g} N, C_v {s.c_viscous_kg_per_s:.3g} kg/s: "
            f"set [cylinders.{c.name}.actuator.friction] (measured, or these)")


def advice(robot: Robot, rows: list[dict], rate_hz: float = DEFAULT_MPC_RATE_HZ) -> list[str]:
    """The warnings of ``describe``'s rows: a supply too weak to hold the robot, a hinge too
    light for an MPC at ``rate_hz``, the test cylinder's friction on another bore."""
    out = []
    for c, r, unit in zip(robot.cylinders, rows, robot.units):
        for what, need, have in (("extending", "hold_extend_n", "extend_max_n"),
                                 ("retracting", "hold_retract_n", "retract_max_n")):
            if r[need] > r[have]:
                out.append(f"{c.name}: holding against gravity takes {r[need]:.4g} N {what}, more than the "
                           f"{r[have]:.4g} N the supply gives")
        out += [w for w in (rate_warning(c, r["inertia_min"], rate_hz) if unit == "rad" else "",
                            friction_warning(c)) if w]
    return out


def defaults_warning(c: Cylinder, params: Any) -> str:
    """The warning for a joint's MPC left at the piston-unit defaults ("" if none is);
    ``params`` in the joint's units (``pneuarm.hinge_units``)."""
    default = type(params)()
    left = [n for n in PISTON_UNIT_DEFAULTS if getattr(params, n) == getattr(default, n)]
    if not left:
        return ""
    return (f"{c.name}: its MPC keeps the testbed's piston-unit defaults {', '.join(f'{n} = {getattr(default, n):g}' for n in left)} "
            "(the testbed's N/m, N s/m, N, N/step, read here as N m/rad, N m s/rad, N m, N m/step); with "
            "them the measured MPC chatters at any inertia (docs/your_robot.md): give them for this joint")


def scenario_advice(plant: CustomPlant, controllers: dict[str, tuple[str, Any]]) -> list[str]:
    """The warnings of a scenario's robot: per hinge under an MPC (``controllers``: axis ->
    (name, its parameters)), the piston-unit defaults left and, under ``RATE_MEASURED_ON``, the
    rate its inertia needs (``MPCParams.rate_hz``); per cylinder, the friction."""
    robot, out = plant.robot, []
    least, _ = inertia_extremes(plant, INERTIA_SAMPLES)
    for j, (c, unit) in enumerate(zip(robot.cylinders, robot.units)):
        name, params = controllers[c.name]
        if unit == "rad" and name in MPC_NAMES:
            if name == RATE_MEASURED_ON:
                out.append(rate_warning(c, float(least[j]), params.rate_hz))
            out.append(defaults_warning(c, params))
        out.append(friction_warning(c))
    return [w for w in out if w]
