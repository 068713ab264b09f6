"""The experiment registry and ``run_experiment``, the one entry point the CLI and sweeps use."""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pneuarm.experiments
from pneuarm import arguments as arg
from pneuarm.experiments.base import REGISTERED, Experiment, Result, Setup
from pneuarm.experiments.operating_points import (
    DEFAULT_OPERATING_POINT,
    OperatingPoint,
)
from pneuarm.experiments.operating_points import operating_point as lookup_operating_point
from pneuarm.params import SensorParams, TestbedParams, apply_preset
from pneuarm.scenarios.overrides import controller_class, split_experiment_overrides


def experiments() -> dict[str, Experiment]:
    """Name -> experiment for every registered experiment: every module of this package is
    imported once, and those that define one register it (``@register_experiment``), so a new
    experiment is one new file."""
    for mod in pkgutil.iter_modules(pneuarm.experiments.__path__):
        if mod.name != "registry":
            importlib.import_module(f"pneuarm.experiments.{mod.name}")
    return dict(REGISTERED)


def prepare_experiment(name: str, controller_name: str, overrides: dict[str, Any] | None = None,
                       operating_point: int | str | OperatingPoint | None = DEFAULT_OPERATING_POINT,
                       seed: int = 0) -> Callable[[str | Path | None], Result]:
    """Check everything an experiment run needs; return ``run(out_dir) -> Result``.
    Nothing is simulated or written until ``run`` is called, so a caller can validate first
    and only then create its output folder.
    """

    reg = experiments()
    arg.instance("name", name, str)
    if name not in reg:
        raise ValueError(f"unknown experiment {name!r}; known: {sorted(reg)}")
    arg.instance("controller_name", controller_name, str)
    arg.instance("overrides", overrides, dict, optional=True)
    for key in overrides or {}:
        arg.instance(f"overrides key {key!r}", key, str)
    arg.instance("operating_point", operating_point, (int, str, OperatingPoint), optional=True)
    exp = reg[name]
    cls = controller_class(controller_name, "controller")
    if cls.output == "voltage" and exp.controller_output != "voltage":  # a position reference
        raise ValueError(f"--controller {controller_name!r}: takes valve voltages, not a position "
                         f"reference: the {name} experiment needs a position controller (pneuarm "
                         "controllers lists each one's output)")
    scopes = split_experiment_overrides(overrides, controller_name, exp.Params())
    params = exp.Params().with_overrides(scopes["experiment"], prefix="experiment")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed = {seed!r}: must be an integer >= 0")
    plant_table, sensors_table = apply_preset("testbed", scopes["plant"], scopes["sensors"])
    setup = Setup(
        controller_name=controller_name,
        controller_overrides=scopes["controller"],
        testbed=TestbedParams().with_overrides(plant_table, prefix="plant"),
        sensors=SensorParams().with_overrides(sensors_table, prefix="sensors"),
        operating_point=lookup_operating_point(DEFAULT_OPERATING_POINT if operating_point is None
                                               else operating_point),
        seed=seed,
    )
    setup.controller()  # validate the controller overrides before simulating

    def run(out_dir: str | Path | None = None) -> Result:
        result = exp.run(setup, params)
        missing = [k for k in exp.metric_keys if k not in result.metrics]
        if missing:
            raise RuntimeError(f"experiment {name!r} did not produce metrics {missing}")
        if out_dir is not None:
            result.write(out_dir)
        return result

    return run


def run_experiment(name: str, controller_name: str, overrides: dict[str, Any] | None = None,
                   operating_point: int | str | OperatingPoint = DEFAULT_OPERATING_POINT,
                   out_dir: str | Path | None = None, seed: int = 0) -> Result:
    """Run one benchmark test of one controller at one operating point.

    Parameters
    ----------
    name : ``bandwidth``, ``sine``, ``impedance`` or ``release``.
    controller_name : a registered controller (``pneuarm controllers``).
    overrides : flat keys of the one grammar (:mod:`pneuarm.scenarios.overrides`):
        ``controller.<p>``, ``experiment.<p>``, ``plant.<path>`` (the testbed), ``sensors.<p>``.
    operating_point : index 0-9 or name of one of the ten operating points.
    out_dir : if given, ``metrics.json`` (and ``response.npz``) are written there.
    seed : seeds the sensor noise.
    """
    return prepare_experiment(name, controller_name, overrides, operating_point, seed)(out_dir)
