"""Scenarios: named run configurations, one TOML file each in ``scenarios/``.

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

from pneuarm.params import read_toml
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


def run_scenario(scn: Scenario, out_dir: Path | None, *, record: bool = True,
                 trace: bool = False) -> dict[str, Any]:
    """Run a scenario; write ``metrics.json`` (and ``recording.rrd``, and with ``trace`` every
    signal at 1 kHz as ``trace.parquet``) to ``out_dir``."""
    if scn.plant == "testbed":
        metrics, run = _run_testbed(scn)
        writer, columns = "pneuarm.sim.record:write_testbed_rerun", run.data
    elif scn.plant == "arm":
        from pneuarm.scenarios.arm import run_arm_scenario

        metrics, run = run_arm_scenario(scn)
        writer, columns = "pneuarm.sim.record_arm:write_arm_rerun", run[0].data
    else:
        raise ValueError(f"plant = {scn.plant!r}: unknown plant (testbed or arm)")
    if out_dir is not None:
        out_dir = Path(out_dir)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        if record:
            import importlib

            module, fn = writer.split(":")
            getattr(importlib.import_module(module), fn)(run, out_dir / "recording.rrd")
        if trace:
            from pneuarm.sim.record import write_parquet

            write_parquet(columns, out_dir / "trace.parquet",
                          {"scenario": scn.name, "seed": scn.seed, "units": "SI (m, rad, Pa, N, V)"})
    return metrics


def _run_testbed(scn: Scenario):
    from pneuarm.control.base import make_controller
    from pneuarm.experiments.metrics import nrmsve, rmse, second_half
    from pneuarm.params import SensorParams, TestbedParams
    from pneuarm.plants.testbed.plant import Testbed
    from pneuarm.sim.cosim import simulate

    plant = Testbed(TestbedParams().with_overrides(scn.plant_params, prefix="plant"),
                    SensorParams().with_overrides(scn.sensors, prefix="sensors"))
    controller = make_controller(scn.controller, scn.controller_params)
    ref_spec = dict(scn.reference)
    x0 = ref_spec.pop("x0_m", None) if ref_spec.get("kind") == "steps" else None
    reference = make_reference(ref_spec)
    trace = simulate(plant, controller, reference, scn.duration_s, seed=scn.seed, x0_m=x0)
    metrics: dict[str, Any] = {
        "scenario": scn.name, "controller": scn.controller, "duration_s": trace.duration_s,
        "wall_s": trace.wall_s, "real_time_factor": trace.real_time_factor, "seed": scn.seed,
    }
    if scn.reference.get("kind") == "sine" and controller.output != "voltage":
        mask = second_half(trace["t"])
        amp = float(scn.reference["amplitude_m"])
        r_dot = np.gradient(trace["r"], trace.dt_s)
        metrics["rmse_mm"] = 1e3 * rmse(trace["x"][mask], trace["r"][mask])
        metrics["nrmsve"] = nrmsve(trace["v"][mask], r_dot[mask], amp)
        metrics["max_abs_error_mm"] = 1e3 * float(np.max(np.abs(trace["x"][mask] - trace["r"][mask])))
    metrics.update(trace.run_metrics)
    return metrics, trace
