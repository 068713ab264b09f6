"""System identification (issue 30): the excitation program a rig would run, logged in simulation.

``pneuarm experiment identification`` runs the program of ``pneuarm.identify.program`` (clamped
valve steps, free ramps, runs and a chirp; the held-out block) on the testbed, or on one
cylinder of a robot (``experiment.scenario``, ``experiment.axis``; the robot's other joints
clamped), with the plant's own sensors (``sensors.*``, ``plant.preset = "hardware"``), and
writes ``log.parquet`` (``pneuarm.identify.logfile``), ``schedule.csv`` / ``schedule.json``
(the program for a rig's own software) and ``metrics.json``. ``pneuarm identify`` fits it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.experiments.base import Result, Setup, make_result, register_experiment
from pneuarm.identify.program import RATE_HZ, Program, ProgramParams, Valve, build_program
from pneuarm.params import SensorParams, TestbedParams

IDENTIFICATION_KEYS = ("log_duration_s", "log_samples", "clamp_s", "free_s", "move_s",
                       "holdout_from_s")


@dataclass
class IdentificationResult(Result):
    """A ``Result`` that also writes the log and the schedule."""

    log: Any = field(default=None, repr=False)  # pneuarm.identify.logfile.Log
    program: Program | None = field(default=None, repr=False)

    def write(self, out_dir: str | Path) -> Path:
        """``metrics.json``, ``log.parquet``, ``schedule.csv`` and ``schedule.json``."""
        from pneuarm.identify.logfile import write_log

        path = super().write(out_dir)
        write_log(self.log, Path(out_dir) / "log.parquet")
        self.program.write_schedule(out_dir)
        return path


def _plant(setup: Setup, p: ProgramParams):
    """(plant, axis index, scenario) the program runs on."""
    if setup.controller_name != "open-loop" or setup.controller_overrides:
        raise ValueError(f"controller = {setup.controller_name!r}: the identification program drives the valve "
                         "itself; use --controller open-loop (the default) without controller.* keys")
    if not p.scenario:
        return setup.plant(), 0
    if setup.testbed != TestbedParams() or setup.sensors != SensorParams():
        raise ValueError(f"experiment.scenario = {p.scenario!r}: plant.* and sensors.* keys set the testbed; "
                         "a robot's plant and sensors are its scenario's (edit the scenario file)")
    from pneuarm.identify.target import robot_target

    _, plant = robot_target(p.scenario, p.axis)
    return plant, [a.name for a in plant.axes].index(p.axis)


@register_experiment("identification", ProgramParams, IDENTIFICATION_KEYS, controller_output="voltage")
def run(setup: Setup, p: ProgramParams) -> Result:
    """Run the identification program on a cylinder (clamped steps, free runs, chirp) and log it."""
    from pneuarm.identify.rig import run_program
    from pneuarm.identify.target import plant_actuator

    plant, axis = _plant(setup, p)
    act = plant_actuator(plant, axis)
    program = build_program(p, act.cylinder.stroke_m, Valve(act.valve.u_offset_v, act.valve.u_min_v, act.valve.u_max_v))
    log = run_program(plant, axis, program, setup.seed, supply_sensor=p.supply_sensor)
    log.metadata["scenario"] = p.scenario
    kinds = np.array([label.split("/", 1)[0] for label in log["phase"]])
    metrics = dict(log_duration_s=len(log) / RATE_HZ, log_samples=len(log),
                   clamp_s=float(np.sum(kinds == "clamp")) / RATE_HZ, free_s=float(np.sum(kinds == "free")) / RATE_HZ,
                   move_s=float(np.sum(kinds == "move")) / RATE_HZ, holdout_from_s=program.holdout_from_s,
                   travel_mm=1e3 * float(np.sum(np.abs(np.diff(log["x_m"])))),
                   p_min_pa=float(min(log["p_a_pa"].min(), log["p_b_pa"].min())),
                   p_max_pa=float(max(log["p_a_pa"].max(), log["p_b_pa"].max())))
    base = make_result("identification", setup, p, metrics)
    return IdentificationResult(**vars(base), log=log, program=program)
