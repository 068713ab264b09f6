"""The controller interface every pneuarm controller implements, and the registry.

The closed loop reads ``command = controller.step(t, y, ref); plant.apply(command)``. A position
controller returns a *force reference* (N) that the plant's inner force loop turns into a valve
voltage, or an *equivalent orifice area* (m^2) that goes straight through the valve inverse.

A new controller is one file: a frozen ``ParamSet`` of its tunables and a class decorated with
``@register("name")``. Its parameters become settable as ``--set controller.<field>=value``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from pneuarm.params import ParamSet
from pneuarm.signals import Measurement, PlantInfo, Reference


class Controller:
    """Base class. Subclasses set ``output``, ``Params`` and implement ``reset``/``step``."""

    name: ClassVar[str] = ""
    # "force" (N, via the inner force loop), "area" (A_eq, m^2, via the valve inverse) or
    # "voltage" (V, straight to the valve)
    output: ClassVar[str] = "force"
    Params: ClassVar[type[ParamSet]]
    dominant: ClassVar[str] = ""  # the dominant tuning parameter (§4.3.1)

    def __init__(self, params: ParamSet | None = None) -> None:
        self.params = params if params is not None else self.Params()

    def reset(self, plant: PlantInfo) -> None:
        """Prepare for a run on ``plant`` (design models, gains, filters)."""
        self.plant = plant

    def step(self, t: float, y: Measurement, ref: Reference) -> float:
        """One control period: return the force reference (N) or A_eq (m^2)."""
        raise NotImplementedError

    def diagnostics(self) -> dict[str, Any]:
        """Scalars to log this tick (e.g. solve time, active constraints); may be empty."""
        return {}

    def run_metrics(self) -> dict[str, Any]:
        """Counters over the whole run (e.g. ``mpc_infeasible_steps``)."""
        return {}


_REGISTRY: dict[str, type[Controller]] = {}


def register(name: str):
    """Class decorator adding a controller to the registry under ``name``."""

    def deco(cls: type[Controller]) -> type[Controller]:
        if name in _REGISTRY:
            raise ValueError(f"controller {name!r} registered twice")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def registry() -> dict[str, type[Controller]]:
    """Name -> controller class for every registered controller."""
    import pneuarm.control  # noqa: F401  (imports the controller modules, which register)

    return dict(_REGISTRY)


def make_controller(name: str, overrides: dict[str, Any] | None = None) -> Controller:
    """Instantiate a registered controller with parameter overrides (unknown keys raise)."""
    reg = registry()
    if name not in reg:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(reg)}")
    cls = reg[name]
    params = cls.Params().with_overrides(overrides or {}, prefix="controller")
    return cls(params)


def describe_params(params: ParamSet) -> list[tuple[str, Any, str, str]]:
    """(name, default, unit, doc) rows of a controller's parameter set."""
    return [(f.name, getattr(params, f.name), f.metadata.get("unit", ""),
             f.metadata.get("source", "")) for f in dataclasses.fields(params)
            if "unit" in f.metadata]
