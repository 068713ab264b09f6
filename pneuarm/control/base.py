"""The controller interface every pneuarm controller implements, and the registry.

The closed loop reads ``command = controller.step(t, y, ref); plant.apply(command)``. A position
controller returns a *force reference* (N) that the plant's inner force loop turns into a valve
voltage, or an *equivalent orifice area* (m^2) that goes straight through the valve inverse.

A new controller is one file: a frozen ``ParamSet`` of its tunables and a class decorated with
``@register("name")``. Its parameters become settable as ``--set controller.<field>=value``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from pneuarm.params import ActuatorParams, ParamSet


@dataclass(frozen=True)
class PlantInfo:
    """What a controller may know about the plant it is connected to (its design model)."""

    actuator: ActuatorParams
    moving_mass_kg: float
    x_min_m: float  # usable position range (piston/cart coordinate)
    x_max_m: float
    dt_s: float  # controller period
    gravity_n: float = 0.0  # constant load on the axis (0 on the horizontal testbed)
    # Position-dependent load stiffness K of x_ddot = (K x + F)/m (eq. 105's gravity stiffness
    # K(g, x) for an arm joint; > 0 destabilises). 0 on the testbed.
    stiffness_n_per_m: float = 0.0


class Measurement(NamedTuple):
    """Sensor readings at a tick (possibly noisy/quantised); a NamedTuple: cheap at 1 kHz."""

    t: float
    x_m: float  # position (m; rad for an arm joint)
    p_a_pa: float  # cap-side chamber pressure (absolute)
    p_b_pa: float  # rod-side chamber pressure (absolute)
    f_interaction_n: float = 0.0  # force sensor (testbed stinger), 0 where there is none
    v_m_per_s: float = float("nan")  # only set where a velocity sensor exists (not on the testbed)
    # Actuator effort in the controller's own units where it is not the piston force of the
    # two pressures (an arm joint: torque from the pressures through the moment arm, less the
    # gravity torque the joint adapter feeds forward); NaN = use eq. 9 on p_a, p_b.
    f_n: float = float("nan")


class Reference(Protocol):
    """A position reference known in advance (the MPC sees it over its horizon)."""

    def __call__(self, t: np.ndarray | float) -> np.ndarray | float:
        """Position (m) at time(s) t."""
        ...

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """(r, r_dot, r_ddot) at t."""
        ...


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
