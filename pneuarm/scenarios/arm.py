"""Arm scenarios (§6.4): build plant, joint controllers and events from a ScenarioSpec; metrics."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pneuarm.plants.arm.plant import JOINTS, ArmPlant
from pneuarm.sim.cosim_arm import (
    ArmTrace,
    BoundChange,
    Impact,
    JointAdapter,
    Push,
    simulate_arm,
    stroke_error_m,
)

SETTLE_S = 1.0  # metrics ignore the first second (start-up from rest)
RECOVERY_S = 1.0  # deflection is measured over a disturbance and the second after it


def build_arm_run(scn) -> tuple[ArmPlant, list[JointAdapter], list, dict[str, Any]]:
    """(plant, adapters, references, events) for a validated arm scenario (ScenarioSpec)."""
    from pneuarm.control.base import registry

    reg = registry()
    plant = ArmPlant(scn.plant_params.arm, scn.plant_params.actuator, scn.sensors)
    adapters, refs = [], []
    for j, name in enumerate(JOINTS):
        axis = scn.axes[name]
        ctrl = reg[axis.controller](axis.controller_params)
        adapters.append(JointAdapter(j, ctrl, axis.feedforward, axis.model_update_s))
        refs.append(axis.reference)
    events = dict(pushes=[e for e in scn.events if isinstance(e, Push)],
                  impacts=[e for e in scn.events if isinstance(e, Impact)],
                  bound_changes=[e for e in scn.events if isinstance(e, BoundChange)])
    return plant, adapters, refs, events


def run_arm_scenario(scn) -> tuple[dict[str, Any], tuple[ArmTrace, ArmPlant]]:
    """Run an arm scenario; returns (metrics, (trace, plant))."""
    plant, adapters, refs, events = build_arm_run(scn)
    trace = simulate_arm(plant, adapters, refs, scn.duration_s, seed=scn.seed, **events)
    return arm_metrics(scn.name, trace, plant, adapters), (trace, plant)


def arm_metrics(name: str, trace: ArmTrace, plant: ArmPlant, adapters: list[JointAdapter]) -> dict[str, Any]:
    """The §6.4 metrics: tracking per joint (deg and at the piston), deflections, forces, MPC."""
    t = trace["t"]
    steady = t >= SETTLE_S
    in_push = np.zeros_like(t, bool)
    for t0, t1 in trace.push_windows:
        in_push |= (t >= t0) & (t < t1 + RECOVERY_S)  # the disturbance and its recovery
    free = steady & ~in_push
    if not free.any():  # a run shorter than the start-up: measure what there is
        free = ~in_push if (~in_push).any() else np.ones_like(t, bool)
    e_piston = stroke_error_m(trace, plant)
    joints = {}
    for j, joint in enumerate(JOINTS):
        key = "13" if j == 0 else "35"
        err_deg = np.degrees(trace[f"theta{key}"] - trace[f"ref{key}"])
        joints[joint] = dict(
            rmse_deg=float(np.sqrt(np.mean(err_deg[free] ** 2))),
            rmse_piston_mm=1e3 * float(np.sqrt(np.mean(e_piston[j][free] ** 2))),
            max_abs_error_deg=float(np.max(np.abs(err_deg[free]))),
            max_deflection_deg=float(np.max(np.abs(err_deg[in_push]))) if in_push.any() else 0.0,
            controller=adapters[j].controller.name,
        )
    mpc = [m for m in trace.run_metrics if "mpc_steps" in m]
    solve = np.concatenate([np.asarray(ad.controller.solve_us) for ad in adapters
                            if hasattr(ad.controller, "solve_us") and ad.controller.solve_us] or [np.zeros(1)])
    metrics: dict[str, Any] = {
        "scenario": name, "duration_s": trace.duration_s, "wall_s": trace.wall_s,
        "real_time_factor": trace.real_time_factor, "joints": joints,
        "max_interaction_force_n": float(max(np.max(trace["push_n"]), np.max(trace["contact_n"]))),
        "max_contact_force_n": float(np.max(trace["contact_n"])),
        "mpc": dict(solve_us_median=float(np.median(solve)), solve_us_p99=float(np.percentile(solve, 99)),
                    infeasible_steps=int(sum(m["mpc_infeasible_steps"] for m in mpc)),
                    fallback_steps=int(sum(m["mpc_fallback_steps"] for m in mpc)),
                    band_violation_steps=int(sum(m.get("mpc_band_violation_steps", 0) for m in mpc))),
        "min_moment_arm_mm": 1e3 * float(np.min(np.abs(plant.moment_arms(
            np.array([np.min(trace["theta13"]), np.mean(trace["theta35"])]))))),
    }
    if not all(math.isfinite(v["rmse_deg"]) for v in joints.values()):
        raise ValueError(f"scenario {name!r}: non-finite tracking error")
    return metrics
