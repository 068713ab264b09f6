"""The arm's scenario part: ``[plant] name = "arm"`` (``pneuarm.plants.scenario``).

Two axes, ``theta13`` and ``theta35`` (rad; reference keys in degrees), each with a
``[joints.<j>]`` table (controller, reference, the joint adapter's ``feedforward`` and
``model_update_s``); ``plant.<path>`` is :class:`pneuarm.plants.arm.params.ArmPlantParams`
(with the ``plant.preset``); pushes act at ``link3``/``link5`` and the hand strikes them.
Its metrics are those of §6.4: tracking per joint in degrees and at the pistons, deflections,
interaction forces, the MPCs' counters and the smallest moment arm reached.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from pneuarm.params import SensorParams, apply_preset
from pneuarm.plants.arm import geometry as geo
from pneuarm.plants.arm.params import ArmPlantParams
from pneuarm.plants.arm.plant import JOINTS, PUSH_SITES, ArmPlant, arm_actuators
from pneuarm.plants.scenario import (
    JointOptions,
    PlantRun,
    PlantScenario,
    ScenarioAxis,
    check_timestep,
    joint_adapter,
    register_plant,
    tracking_windows,
)


class ArmScenario(PlantScenario):
    """The pneumatic CRR arm (§6.2) in a scenario."""

    name = "arm"
    summary = "CRR arm (§6.2): two joints, each driven by a cylinder through its slider-crank"
    example = "arm-track"
    capabilities = frozenset({"links", "hand"})
    unused = {"plant.actuator.cylinder": "the arm's cylinders are plant.arm.cylinder1 and plant.arm.cylinder2",
              "sensors.force_noise_n": "the arm has no force sensor"}

    def default_params(self) -> ArmPlantParams:
        return ArmPlantParams()

    def load(self, table: Mapping[str, Any], sensors: Mapping[str, Any]) -> tuple[ArmPlantParams, SensorParams]:
        plant_table, sensors_table = apply_preset("arm", dict(table), dict(sensors))
        params = ArmPlantParams().with_overrides(plant_table, prefix="plant")
        check_timestep(params.arm.timestep_s, "plant.arm.timestep_s")
        return params, SensorParams().with_overrides(sensors_table, prefix="sensors")

    def axes(self, params: ArmPlantParams) -> tuple[ScenarioAxis, ...]:
        ranges = (geo.theta13_range(params.arm), geo.theta35_range(params.arm))
        return tuple(ScenarioAxis(j, f"joints.{j}.", "rad", lo, hi, act, JointOptions(), joint_space=True)
                     for j, (lo, hi), act in zip(JOINTS, ranges, arm_actuators(params.arm, params.actuator)))

    def links(self, params: ArmPlantParams) -> tuple[str, ...]:
        return tuple(PUSH_SITES)

    def build(self, scn: Any) -> PlantRun:
        p = scn.plant_params
        plant = ArmPlant(p.arm, p.actuator, scn.sensors, timing=p.timing)
        return PlantRun(plant, tuple(joint_adapter(scn.axes[j].options) for j in JOINTS))

    def metrics(self, trace: Any, plant: ArmPlant, axes: Mapping[str, Any]) -> dict[str, Any]:
        """The §6.4 metrics: tracking per joint (deg and at the piston), deflections, forces,
        the MPCs' counters."""
        free, disturbed = tracking_windows(trace)
        e_piston = stroke_error_m(trace, plant)
        joints = {}
        for j, joint in enumerate(trace.axes):
            err_deg = np.degrees(trace[joint] - trace[joint + "_ref"])
            joints[joint] = dict(
                rmse_deg=float(np.sqrt(np.mean(err_deg[free] ** 2))),
                rmse_piston_mm=1e3 * float(np.sqrt(np.mean(e_piston[j][free] ** 2))),
                max_abs_error_deg=float(np.max(np.abs(err_deg[free]))),
                max_deflection_deg=float(np.max(np.abs(err_deg[disturbed]))) if disturbed.any() else 0.0,
                controller=trace.controllers[j],
            )
        if not all(math.isfinite(v["rmse_deg"]) for v in joints.values()):
            raise ValueError("non-finite tracking error")
        mpc = [m for m in trace.run_metrics if "mpc_steps" in m]
        return {
            "joints": joints,
            "max_interaction_force_n": float(max(np.max(trace["push_n"]), np.max(trace["contact_n"]))),
            "max_contact_force_n": float(np.max(trace["contact_n"])),
            "mpc": dict(infeasible_steps=int(sum(m["mpc_infeasible_steps"] for m in mpc)),
                        fallback_steps=int(sum(m["mpc_fallback_steps"] for m in mpc)),
                        band_violation_steps=int(sum(m.get("mpc_band_violation_steps", 0) for m in mpc))),
            "min_moment_arm_mm": 1e3 * float(np.min(np.abs(plant.moment_arms(
                np.array([np.min(trace["theta13"]), np.mean(trace["theta35"])]))))),
        }


def stroke_error_m(trace: Any, plant: ArmPlant) -> tuple[np.ndarray, np.ndarray]:
    """Tracking error at the pistons: stroke(θ) - stroke(θ_ref), m, per joint."""
    p = plant.arm
    (lo13, hi13), (lo35, hi35) = plant.ranges
    e1 = (geo.stroke_from_theta13(np.clip(trace["theta13"], lo13, hi13), p)
          - geo.stroke_from_theta13(np.clip(trace["theta13_ref"], lo13, hi13), p))
    e2 = (geo.stroke_from_theta35(np.clip(trace["theta35"], lo35, hi35), p)
          - geo.stroke_from_theta35(np.clip(trace["theta35_ref"], lo35, hi35), p))
    return np.asarray(e1, float), np.asarray(e2, float)


register_plant(ArmScenario())
