"""Scenarios: named run configurations, one TOML file each in ``scenarios/``, and the runner.

A scenario names the plant, the controller and its parameters, the reference, the sensors,
the duration and the seed. ``pneuarm run --scenario NAME --set key=value`` overrides any of
them: ``controller.<param>``, ``reference.<field>``, ``plant.<param path>``,
``sensors.<param>``, ``duration_s``, ``seed``, ``controller`` (the name).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.params import ActuatorParams, SensorParams, TestbedParams, read_toml
from pneuarm.signals import Trace
from pneuarm.sim.events import BoundChange, Impact, Push
from pneuarm.sim.loop import AxisLoop, run_loop
from pneuarm.sim.references import make_reference

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"
DEFAULT_SCENARIO = "arm-track"  # the main job (§6.4.1, Fig. 55)
TESTBED_SCENARIO = "testbed-sine"
_TOP_KEYS = {"description", "plant", "duration_s", "seed", "controller", "reference",
             "controller_params", "plant_params", "sensors", "joints", "pushes", "impacts",
             "bound_changes"}


@dataclass(frozen=True)
class Scenario:
    """One run configuration (see module docstring)."""

    name: str
    description: str
    plant: str
    duration_s: float
    seed: int
    controller: str = ""
    reference: dict[str, Any] = field(default_factory=dict)
    controller_params: dict[str, Any] = field(default_factory=dict)
    plant_params: dict[str, Any] = field(default_factory=dict)
    sensors: dict[str, Any] = field(default_factory=dict)
    # arm scenarios (plant = "arm"): per-joint controller/params/reference, and events
    joints: dict[str, Any] = field(default_factory=dict)
    pushes: list[dict[str, Any]] = field(default_factory=list)
    impacts: list[dict[str, Any]] = field(default_factory=list)
    bound_changes: list[dict[str, Any]] = field(default_factory=list)


def list_scenarios() -> dict[str, str]:
    """Scenario name -> description, for every file in ``scenarios/``."""
    out = {}
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        out[path.stem] = load_scenario(path.stem).description
    return out


def load_scenario(name: str) -> Scenario:
    """Load ``scenarios/NAME.toml`` (unknown names and keys raise ``ValueError``)."""
    path = SCENARIO_DIR / f"{name}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
        raise ValueError(f"unknown scenario {name!r}; known: {known}")
    data = read_toml(path, "scenario file")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ValueError(f"scenario {name!r}: unknown keys {sorted(unknown)}")
    try:
        return Scenario(name=name, **data)
    except TypeError as exc:
        raise ValueError(f"scenario {name!r}: {exc}") from None


def _parse_value(text: str) -> Any:
    """A --set value: TOML syntax where it parses (numbers, booleans, arrays), else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_sets(scn: Scenario, sets: list[str]) -> Scenario:
    """Apply ``key=value`` overrides (see module docstring)."""
    for item in sets:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        key, value = key.strip(), _parse_value(text.strip())
        head, _, rest = key.partition(".")
        if not rest:
            if key == "duration_s":
                scn = replace(scn, duration_s=float(value))
            elif key == "seed":
                scn = replace(scn, seed=int(value))
            elif key == "controller":
                scn = replace(scn, controller=str(value), controller_params={})
            else:
                raise ValueError(f"--set {key!r}: unknown key (use controller.<p>, reference.<p>, "
                                 "plant.<p>, sensors.<p>, duration_s, seed, controller)")
        elif head == "controller":
            scn = replace(scn, controller_params={**scn.controller_params, rest: value})
        elif head == "reference":
            scn = replace(scn, reference={**scn.reference, rest: value})
        elif head == "sensors":
            scn = replace(scn, sensors={**scn.sensors, rest: value})
        elif head == "plant":
            scn = replace(scn, plant_params=_nested_set(scn.plant_params, rest.split("."), value))
        elif head == "joints":
            path = rest.split(".")
            if path[0] not in scn.joints:
                raise ValueError(f"--set {key!r}: unknown joint {path[0]!r}; known: {sorted(scn.joints)}")
            scn = replace(scn, joints=_nested_set(scn.joints, path, value))
            if path[1:] == ["controller"]:  # keep only the parameters the new controller has
                scn = replace(scn, joints=_keep_known_params(scn.joints, path[0], str(value)))
        else:
            raise ValueError(f"--set {key!r}: unknown prefix {head!r}")
    if not (scn.duration_s > 0 and math.isfinite(scn.duration_s)):
        raise ValueError(f"duration_s = {scn.duration_s}: must be a positive number of seconds")
    return scn


def _keep_known_params(joints: dict, joint: str, controller: str) -> dict:
    import dataclasses

    from pneuarm.control.base import registry

    reg = registry()
    if controller not in reg:
        raise ValueError(f"joints.{joint}.controller = {controller!r}: unknown; known: {sorted(reg)}")
    known = {f.name for f in dataclasses.fields(reg[controller].Params)}
    spec = dict(joints[joint])
    spec["params"] = {k: v for k, v in spec.get("params", {}).items() if k in known}
    return {**joints, joint: spec}


def _nested_set(tree: dict, path: list[str], value: Any) -> dict:
    out = dict(tree)
    if len(path) == 1:
        out[path[0]] = value
    else:
        out[path[0]] = _nested_set(out.get(path[0], {}), path[1:], value)
    return out


def run_scenario(scn: Scenario, out_dir: Path | None = None, *, record: bool = True,
                 trace: bool = False) -> dict[str, Any]:
    """Run a scenario; write ``metrics.json`` (and ``recording.rrd``, and with ``trace`` every
    signal at 1 kHz as ``trace.parquet``) to ``out_dir``."""
    metrics, run, plant = simulate_scenario(scn)
    if out_dir is not None:
        from pneuarm.sim.record import write_parquet, write_rerun

        out_dir = Path(out_dir)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        if record:
            write_rerun(run, plant, out_dir / "recording.rrd")
        if trace:
            write_parquet(run.data, out_dir / "trace.parquet",
                          {"scenario": scn.name, "seed": scn.seed, "units": "SI (m, rad, Pa, N, V)"})
    return metrics


def simulate_scenario(scn: Scenario) -> tuple[dict[str, Any], Trace, Any]:
    """(metrics, trace, plant) of one run of the scenario through the one loop."""
    if scn.plant not in PLANTS:
        raise ValueError(f"plant = {scn.plant!r}: unknown plant ({' or '.join(PLANTS)})")
    build, metrics_of = PLANTS[scn.plant]
    plant, axes, events, x0 = build(scn)
    run = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0)
    return metrics_of(scn, run, plant, axes), run, plant


# -- the testbed ----------------------------------------------------------------------------
def build_testbed_run(scn: Scenario):
    """(plant, axis loops, events, x0) of a testbed scenario."""
    from pneuarm.control.base import make_controller, registry
    from pneuarm.plants.testbed.plant import Testbed

    if hasattr(scn, "axes"):  # a validated ScenarioSpec (pneuarm.scenarios.schema)
        axis = scn.axes["x"]
        controller = registry()[axis.controller](axis.controller_params)
        x0 = scn.x0.get("x")
        return (Testbed(scn.plant_params, scn.sensors), [AxisLoop(controller, axis.reference)],
                tuple(scn.events), None if x0 is None else [x0])

    plant = Testbed(TestbedParams().with_overrides(scn.plant_params, prefix="plant"),
                    SensorParams().with_overrides(scn.sensors, prefix="sensors"))
    controller = make_controller(scn.controller, scn.controller_params)
    ref_spec = dict(scn.reference)
    x0 = ref_spec.pop("x0_m", None) if ref_spec.get("kind") == "steps" else None
    reference = make_reference(ref_spec)
    return plant, [AxisLoop(controller, reference)], (), None if x0 is None else [x0]


def testbed_metrics(scn: Scenario, trace: Trace, plant, axes: list[AxisLoop]) -> dict[str, Any]:
    """Tracking over the second half of a sine (RMSE, NRMSVE of eq. 64), the controller's counters."""
    from pneuarm.experiments.metrics import nrmsve, rmse, second_half

    metrics: dict[str, Any] = {
        "scenario": scn.name, "controller": trace.controllers[0], "duration_s": trace.duration_s,
        "wall_s": trace.wall_s, "real_time_factor": trace.real_time_factor, "seed": scn.seed,
    }
    ref_spec = scn.axes["x"].reference_spec if hasattr(scn, "axes") else scn.reference
    if ref_spec.get("kind") == "sine" and axes[0].controller.output != "voltage":
        mask = second_half(trace["t"])
        amp = float(axes[0].reference.amplitude_m)
        r_dot = np.gradient(trace["x_ref"], trace.dt_s)
        metrics["rmse_mm"] = 1e3 * rmse(trace["x"][mask], trace["x_ref"][mask])
        metrics["nrmsve"] = nrmsve(trace["x_dot"][mask], r_dot[mask], amp)
        metrics["max_abs_error_mm"] = 1e3 * float(np.max(np.abs(trace["x"][mask] - trace["x_ref"][mask])))
    metrics.update(trace.run_metrics[0])
    return metrics


# -- the arm --------------------------------------------------------------------------------
_JOINT_KEYS = {"controller", "feedforward", "model_update_s", "params", "reference"}
SETTLE_S = 1.0  # arm metrics ignore the first second (start-up from rest)
RECOVERY_S = 1.0  # deflection is measured over a disturbance and the second after it


def _fields(kind: str, spec: dict[str, Any], allowed: set[str]) -> None:
    unknown = set(spec) - allowed
    if unknown:
        raise ValueError(f"{kind}: unknown keys {sorted(unknown)}; known: {sorted(allowed)}")


def build_arm_run(scn: Scenario):
    """(plant, axis loops, events, x0) of an arm scenario."""
    from pneuarm.control.base import make_controller, registry
    from pneuarm.plants.arm.params import ArmParams
    from pneuarm.plants.arm.plant import JOINTS, ArmPlant
    from pneuarm.sim.adapters import JointAdapter

    if hasattr(scn, "axes"):  # a validated ScenarioSpec (pneuarm.scenarios.schema)
        plant = ArmPlant(scn.plant_params.arm, scn.plant_params.actuator, scn.sensors)
        axes = []
        for name in JOINTS:
            axis = scn.axes[name]
            ctrl = registry()[axis.controller](axis.controller_params)
            axes.append(AxisLoop(ctrl, axis.reference,
                                 JointAdapter(ctrl, axis.feedforward, axis.model_update_s)))
        x0 = [scn.x0[j] for j in JOINTS] if all(j in scn.x0 for j in JOINTS) else None
        return plant, axes, list(scn.events), x0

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
    axes = []
    for name in JOINTS:
        spec = scn.joints[name]
        _fields(f"joints.{name}", spec, _JOINT_KEYS)
        ctrl = make_controller(spec.get("controller", "mpc-v1"), spec.get("params", {}))
        adapter = JointAdapter(ctrl, spec.get("feedforward", "gravity"), float(spec.get("model_update_s", 0.0)))
        ref = make_reference(spec.get("reference", {"kind": "constant", "value_deg": 40.0}))
        axes.append(AxisLoop(ctrl, ref, adapter))
    events = ([Push(**_checked("pushes", p, Push)) for p in scn.pushes]
              + [Impact(**_checked("impacts", p, Impact)) for p in scn.impacts]
              + [BoundChange(**_checked("bound_changes", p, BoundChange)) for p in scn.bound_changes])
    return plant, axes, events, None


def _checked(kind: str, spec: dict[str, Any], cls) -> dict[str, Any]:
    import dataclasses

    _fields(kind, spec, {f.name for f in dataclasses.fields(cls)})
    out = dict(spec)
    for key in ("force_n", "direction"):
        if key in out:
            out[key] = tuple(float(v) for v in out[key])
    return out


def stroke_error_m(trace: Trace, plant) -> tuple[np.ndarray, np.ndarray]:
    """Tracking error at the pistons: stroke(θ) - stroke(θ_ref), m, per joint."""
    from pneuarm.plants.arm import geometry as geo

    p = plant.arm
    (lo13, hi13), (lo35, hi35) = plant.ranges
    e1 = (geo.stroke_from_theta13(np.clip(trace["theta13"], lo13, hi13), p)
          - geo.stroke_from_theta13(np.clip(trace["theta13_ref"], lo13, hi13), p))
    e2 = (geo.stroke_from_theta35(np.clip(trace["theta35"], lo35, hi35), p)
          - geo.stroke_from_theta35(np.clip(trace["theta35_ref"], lo35, hi35), p))
    return np.asarray(e1, float), np.asarray(e2, float)


def arm_metrics(scn: Scenario, trace: Trace, plant, axes: list[AxisLoop]) -> dict[str, Any]:
    """The §6.4 metrics: tracking per joint (deg and at the piston), deflections, forces, MPC."""
    t = trace["t"]
    steady = t >= SETTLE_S
    in_push = np.zeros_like(t, bool)
    for t0, t1 in trace.disturbance_windows:
        in_push |= (t >= t0) & (t < t1 + RECOVERY_S)  # the disturbance and its recovery
    free = steady & ~in_push
    if not free.any():  # a run shorter than the start-up: measure what there is
        free = ~in_push if (~in_push).any() else np.ones_like(t, bool)
    e_piston = stroke_error_m(trace, plant)
    joints = {}
    for j, joint in enumerate(trace.axes):
        err_deg = np.degrees(trace[joint] - trace[joint + "_ref"])
        joints[joint] = dict(
            rmse_deg=float(np.sqrt(np.mean(err_deg[free] ** 2))),
            rmse_piston_mm=1e3 * float(np.sqrt(np.mean(e_piston[j][free] ** 2))),
            max_abs_error_deg=float(np.max(np.abs(err_deg[free]))),
            max_deflection_deg=float(np.max(np.abs(err_deg[in_push]))) if in_push.any() else 0.0,
            controller=trace.controllers[j],
        )
    mpc = [m for m in trace.run_metrics if "mpc_steps" in m]
    solve = np.concatenate([np.asarray(ax.controller.solve_us) for ax in axes
                            if getattr(ax.controller, "solve_us", None)] or [np.zeros(1)])
    metrics: dict[str, Any] = {
        "scenario": scn.name, "duration_s": trace.duration_s, "wall_s": trace.wall_s,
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
        raise ValueError(f"scenario {scn.name!r}: non-finite tracking error")
    return metrics


PLANTS = {"testbed": (build_testbed_run, testbed_metrics), "arm": (build_arm_run, arm_metrics)}
"""Plant name -> (build the run from a scenario, its metrics)."""
