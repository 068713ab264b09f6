"""The testbed's scenario part: ``[plant] name = "testbed"`` (``pneuarm.plants.scenario``).

One axis, ``x`` (the cart, m), whose ``controller``, ``reference`` and ``x0_m`` keys sit at
the top level of the file; ``plant.<path>`` is :class:`pneuarm.params.TestbedParams` (with the
``plant.preset``); pushes act on the cart (link ``cart``), and the shaker is its own event.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pneuarm.params import ParamSet, SensorParams, TestbedParams, apply_preset, param
from pneuarm.plants.scenario import (
    PlantRun,
    PlantScenario,
    ScenarioAxis,
    check_timestep,
    register_plant,
)
from pneuarm.plants.testbed.plant import PUSH_SITES, RANGE_MARGIN_M, Testbed
from pneuarm.tracking import nrmsve, rmse, second_half


@dataclass(frozen=True)
class CartOptions(ParamSet):
    """The cart axis's own key (top level of a testbed scenario)."""

    _name: ClassVar[str] = "testbed"
    x0_m: float = param(math.nan, "m", "the cart's start position in the stroke (not given: the reference at t = 0; required with a valve-voltage reference)", 0.0)


class TestbedScenario(PlantScenario):
    """The 1-DoF testbed (§3.3, Fig. 12) in a scenario."""

    __test__ = False  # not a pytest class
    name = "testbed"
    summary = "1-DoF testbed (§3.3): an air-bearing cart, its cylinder, a shaker on a stinger"
    example = "testbed-sine"
    capabilities = frozenset({"links", "shaker"})

    def default_params(self) -> TestbedParams:
        return TestbedParams()

    def load(self, table: Mapping[str, Any], sensors: Mapping[str, Any]) -> tuple[TestbedParams, SensorParams]:
        plant_table, sensors_table = apply_preset("testbed", dict(table), dict(sensors))
        params = TestbedParams().with_overrides(plant_table, prefix="plant")
        check_timestep(params.timestep_s, "plant.timestep_s")
        return params, SensorParams().with_overrides(sensors_table, prefix="sensors")

    def axes(self, params: TestbedParams) -> tuple[ScenarioAxis, ...]:
        stroke = params.actuator.cylinder.stroke_m
        return (ScenarioAxis("x", "", "m", RANGE_MARGIN_M, stroke - RANGE_MARGIN_M, params.actuator,
                             CartOptions(), range_name="stroke"),)

    def links(self, params: TestbedParams) -> tuple[str, ...]:
        return tuple(PUSH_SITES)

    def check_axis(self, params: TestbedParams, axis: ScenarioAxis, options: CartOptions,
                   voltage: bool) -> None:
        """The start inside the stroke; given where the controller takes voltages."""
        stroke = params.actuator.cylinder.stroke_m
        if math.isnan(options.x0_m):
            if voltage:
                raise ValueError("x0_m: missing (the reference is a voltage, so the start position "
                                 "must be given)")
        elif not 0.0 <= options.x0_m <= stroke:
            raise ValueError(f"x0_m = {options.x0_m!r}: outside the stroke [0, {stroke:.4g}] m")

    def build(self, scn: Any) -> PlantRun:
        x0 = scn.axes["x"].options.x0_m
        return PlantRun(Testbed(scn.plant_params, scn.sensors), (None,),
                        None if math.isnan(x0) else [x0])

    def metrics(self, trace: Any, plant: Testbed, axes: Mapping[str, Any]) -> dict[str, Any]:
        """Tracking over the second half of a sine (RMSE, NRMSVE of eq. 64), the largest push,
        the controller's counters."""
        axis = axes["x"]
        out: dict[str, Any] = {"controller": trace.controllers[0]}
        if axis.reference_spec.get("kind") == "sine":
            mask = second_half(trace["t"])
            err = trace["x"][mask] - trace["x_ref"][mask]
            r_dot = np.gradient(trace["x_ref"], trace.dt_s)
            out["rmse_mm"] = 1e3 * rmse(trace["x"][mask], trace["x_ref"][mask])
            out["nrmsve"] = nrmsve(trace["x_dot"][mask], r_dot[mask], float(axis.reference.amplitude_m))
            out["max_abs_error_mm"] = 1e3 * float(np.max(np.abs(err)))
        out["max_push_n"] = float(np.max(trace["push_n"]))
        out.update(trace.run_metrics[0])
        return out


register_plant(TestbedScenario())
