"""The runner: ``run_scenario(spec, out_dir)`` runs a validated scenario and writes its metrics.

The spec comes from :func:`pneuarm.scenarios.schema.load_scenario`, which has checked every
value, so nothing here can fail on bad input after an output directory exists.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.scenarios.schema import ScenarioSpec


def run_scenario(scn: ScenarioSpec, out_dir: Path | None, *, record: bool = True,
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


def _run_testbed(scn: ScenarioSpec):
    from pneuarm.control.base import registry
    from pneuarm.experiments.metrics import nrmsve, rmse, second_half
    from pneuarm.plants.testbed.plant import Testbed
    from pneuarm.sim.cosim import simulate

    axis = scn.axes["x"]
    plant = Testbed(scn.plant_params, scn.sensors)
    controller = registry()[axis.controller](axis.controller_params)
    trace = simulate(plant, controller, axis.reference, scn.duration_s, seed=scn.seed,
                     x0_m=scn.x0.get("x"))
    metrics: dict[str, Any] = {
        "scenario": scn.name, "controller": axis.controller, "duration_s": trace.duration_s,
        "wall_s": trace.wall_s, "real_time_factor": trace.real_time_factor, "seed": scn.seed,
    }
    if axis.reference_spec.get("kind") == "sine" and controller.output != "voltage":
        mask = second_half(trace["t"])
        amp = axis.reference.amplitude_m
        r_dot = np.gradient(trace["r"], trace.dt_s)
        metrics["rmse_mm"] = 1e3 * rmse(trace["x"][mask], trace["r"][mask])
        metrics["nrmsve"] = nrmsve(trace["v"][mask], r_dot[mask], amp)
        metrics["max_abs_error_mm"] = 1e3 * float(np.max(np.abs(trace["x"][mask] - trace["r"][mask])))
    metrics.update(trace.run_metrics)
    return metrics, trace
