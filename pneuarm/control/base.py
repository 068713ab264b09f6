"""The controller interface every pneuarm controller implements, and the registry.

The closed loop reads ``command = controller.step(t, y, ref); plant.apply(command)``. A position
controller returns a *force reference* (N) that the plant's inner force loop turns into a valve
voltage, or an *equivalent orifice area* (m^2) that goes straight through the valve inverse.

A new controller is one file: a frozen ``ParamSet`` of its tunables and a class decorated with
``@register("name")``. Its parameters become settable as ``--set controller.<field>=value``.

**The compiled step.** A controller may also step inside the loop's compiled ticks
(pneuarm.sim.compiled), between the loop's Python ticks, so that Python runs only at events:

1. a record of everything its step reads and writes (a ``typing.NamedTuple`` of arrays and
   scalars, or a numba structref), built once in ``reset``;
2. an ``@njit`` function ``status = step(data, y, row)`` registered for that record's type
   with ``@compiled_step.register(RecordType)``: ``y`` is the axis's compiled measurement
   (``pneuarm.signals.Y_*``: t, position, pressures, ..., the reference's r, r_dot, r_ddot
   at t) and it writes its command (the effort) into ``y[Y_CMD]``; ``row`` is its
   diagnostics row (``CompiledStep.diagnostics_width`` floats); status 0 = done,
   1 = hand the tick back to Python, which calls ``finish_compiled(t)``;
3. ``compiled_step()`` returning ``CompiledStep(record, width)`` whenever the compiled ticks
   may step it (None: it steps in Python), and, if it keeps diagnostics or counters,
   ``book_compiled(rows, keep)`` to book the steps made there.

The compiled step must compute what ``step`` computes, bit for bit (tests/test_loop.py checks
a controller defined in the test file). The loop compiles an axis's controller in only where
the rest of the axis allows it (a force loop, a reference with a compiled form, an adapter
that has one: ``pneuarm.sim.loop.ClosedLoop``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar, NamedTuple

import numpy as np

from pneuarm.dispatch import generic
from pneuarm.hinge_units import params_class, to_axis
from pneuarm.params import ParamSet
from pneuarm.signals import Measurement, PlantInfo, Reference

compiled_step = generic("compiled_step", ("data", "y", "row"))
"""``status = compiled_step(data, y, row)``: a controller's step in the compiled ticks, for
the record ``data`` it registered (see the module docstring)."""

# A compiled step's diagnostics row as ``book_compiled`` receives it: the step's time and the
# adapter's feedforward (N m; 0 on a piston axis), then the ``diagnostics_width`` floats the
# step wrote
D_T, D_FF, D_STEP = 0, 1, 2
DEFAULT_RATE_HZ = 100.0  # §3.3.2: controllers at 100 Hz (100-300 Hz)


class CompiledStep(NamedTuple):
    """A controller's step for the compiled ticks (``Controller.compiled_step``)."""

    data: Any  # the record its ``compiled_step`` implementation takes
    diagnostics_width: int = 0  # floats of its diagnostics row (0: none)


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

    @property
    def rate_hz(self) -> float:
        """How often the loop steps this controller: its ``rate_hz`` parameter, else 100 Hz
        (§3.3.2)."""
        return float(getattr(self.params, "rate_hz", DEFAULT_RATE_HZ))

    @property
    def force_loop(self) -> str:
        """The inner force loop a force-output controller runs over (§4.2.2): its
        ``force_loop`` parameter, else the PID."""
        return str(getattr(self.params, "force_loop", "pid"))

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

    # -- the stiffness bound and parameter changes (events, the viewer, the trace) ---------
    def stiffness_bound(self) -> float:
        """The bound on the closed loop's stiffness this controller enforces now, in the
        axis's units (N/m on a piston axis, N m/rad on a joint); NaN if it has none."""
        return math.nan

    def set_stiffness_bound(self, k_max: float) -> None:
        """Change the stiffness bound during a run (§6.4.3); controllers without one refuse."""
        raise ValueError(f"controller {self.name!r} has no stiffness bound")

    def effort_limit(self) -> float:
        """The largest effort this controller commands, in the axis's units (N on a piston
        axis, N m on a joint); NaN if it has no limit of its own."""
        return math.nan

    def update_params(self, **changes: Any) -> None:
        """New parameter values during a run (``BoundChange``), keeping the controller's state;
        unknown names raise. Controllers whose ``reset`` derives arrays from their
        parameters override this to refresh them."""
        self.params = self.params.replace(**changes)

    # -- the compiled step (see the module docstring) --------------------------------------
    def compiled_step(self) -> CompiledStep | None:
        """The step for the compiled ticks that start now, or None: it steps in Python.
        Asked after ``reset`` at the start of every compiled span."""
        return None

    def compiles(self) -> bool:
        """Whether, as configured, it offers a compiled step once running (``compiled_step``
        may be None for its first steps: the loop waits for those, in Python ticks, and only
        for those). Default: its class has a ``compiled_step``."""
        return type(self).compiled_step is not Controller.compiled_step

    def book_compiled(self, rows: np.ndarray, keep_diagnostics: bool) -> list[dict[str, Any]]:
        """Book the steps the compiled ticks made since the last call, one row each (``D_T``,
        ``D_FF``, then the step's own floats), in order; their ``diagnostics`` dicts if
        ``keep_diagnostics``."""
        return []

    def finish_compiled(self, t: float) -> float:
        """Finish the step at ``t`` that the compiled step handed back (status 1); the
        command."""
        raise NotImplementedError(f"controller {self.name!r}: its compiled step handed a tick "
                                  "back but it cannot finish it")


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


def make_controller(name: str, overrides: dict[str, Any] | None = None, *,
                    hinge: bool = False) -> Controller:
    """Instantiate a registered controller with parameter overrides (unknown keys raise);
    ``hinge``: the overrides are in a hinge's units (``k_max_nm_per_rad``, ``pneuarm.hinge_units``)."""
    reg = registry()
    if name not in reg:
        raise ValueError(f"unknown controller {name!r}; known: {sorted(reg)}")
    cls = reg[name]
    params = params_class(cls.Params, hinge)().with_overrides(overrides or {}, prefix="controller")
    return cls(to_axis(params))


def describe_params(params: ParamSet) -> list[tuple[str, Any, str, str]]:
    """(name, default, unit, doc) rows of a controller's parameter set."""
    return [(f.name, getattr(params, f.name), f.metadata.get("unit", ""),
             f.metadata.get("source", "")) for f in dataclasses.fields(params)
            if "unit" in f.metadata]
