"""Arm scenarios (§6.4): build plant, joint controllers and events from a Scenario; metrics."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pneuarm.params import ActuatorParams, SensorParams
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

_JOINT_KEYS = {"controller", "feedforward", "model_update_s", "params", "reference"}
SETTLE_S = 1.0  # metrics ignore the first second (start-up from rest)
RECOVERY_S = 1.0  # deflection is measured over a disturbance and the second after it


def _fields(kind: str, spec: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(spec) - allowed
    if unknown:
        raise ValueError(f"{kind}: unknown keys {sorted(unknown)}; known: {sorted(allowed)}")


def build_arm_run(scn) -> tuple[ArmPlant, list[JointAdapter], list, dict[str, Any]]:
    """(plant, adapters, references, events) for an arm scenario."""
    from pneuarm.control.base import make_controller
    from pneuarm.plants.arm.params import ArmParams
    from pneuarm.sim.references import make_reference

    missing = [j for j in JOINTS if j not in scn.joints]
    if missing or set(scn.joints) - set(JOINTS):
        raise ValueError(f"arm scenario {scn.name!r}: needs [joints.theta13] and [joints.theta35], "
                         f"got {sorted(scn.joints)}")
    plant_params = dict(scn.plant_params)
    arm = ArmParams().with_overrides(plant_params.pop("arm", {}), prefix="plant.arm")
    actuator = ActuatorParams().with_overrides(plant_params.pop("actuator", {}), prefix="plant.actuator")
    if plant_params:
        raise ValueError(f"plant: unknown keys {sorted(plant_params)}; known: ['actuator', 'arm']")
    plant = ArmPlant(arm, actuator, SensorParams().with_overrides(scn.sensors, prefix="sensors"))
    adapters, refs = [], []
    for j, name in enumerate(JOINTS):
        spec = scn.joints[name]
        _fields(f"joints.{name}", spec, _JOINT_KEYS)
        ctrl = make_controller(spec.get("controller", "mpc-v1"), spec.get("params", {}))
        adapters.append(JointAdapter(j, ctrl, spec.get("feedforward", "gravity"),
                                     float(spec.get("model_update_s", 0.0))))
        refs.append(make_reference(spec.get("reference", {"kind": "constant", "value_deg": 40.0})))
    events = dict(
        pushes=[Push(**_checked("pushes", p, Push)) for p in scn.pushes],
        impacts=[Impact(**_checked("impacts", p, Impact)) for p in scn.impacts],
        bound_changes=[BoundChange(**_checked("bound_changes", p, BoundChange)) for p in scn.bound_changes],
    )
    return plant, adapters, refs, events


def _checked(kind: str, spec: dict[str, Any], cls) -> dict[str, Any]:
    import dataclasses

    _fields(kind, spec, {f.name for f in dataclasses.fields(cls)})
    out = dict(spec)
    for key in ("force_n", "direction"):
        if key in out:
            out[key] = tuple(float(v) for v in out[key])
    return out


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
