"""What a plant declares for scenario files: its keys, its axes, how its run is built, its metrics.

Each plant package ``pneuarm/plants/<name>/`` has a ``scenario.py`` that registers one
:class:`PlantScenario` (``@register_plant``) for ``[plant] name = "<name>"``. The scenario
schema (``pneuarm.scenarios.schema``) and runner (``pneuarm.scenarios.run``) read plants only
through it, so a new plant is a new package and no edit elsewhere. A plant declares

- its ``plant.<path>`` keys: a :class:`pneuarm.params.ParamSet` (``default_params``; unit,
  range and source per field, unknown keys rejected by name), and ``load`` turns a scenario's
  ``[plant]`` and ``[sensors]`` tables into what its run is built from;
- its axes (:class:`ScenarioAxis`): where each axis's ``controller``, ``reference`` and own
  keys sit in the file, its unit and range, and whether its controller runs in joint units;
- the event capabilities it offers (``capabilities``, matched against each event type's
  ``requires``, ``pneuarm.sim.events``) and its ``links``;
- ``build``: the plant object and a declarative description per axis (:class:`AdapterSpec`,
  the start); the runner makes the controllers and loops;
- ``metrics``: its own metrics, from the run's :class:`pneuarm.signals.Trace` with numpy.

Nothing here imports the controllers, the loop or the scenarios (imports run downward).
"""

from __future__ import annotations

import importlib
import math
import pkgutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pneuarm.params import ActuatorParams, ParamSet, SensorParams, nearest, param

LOOP_HZ = 1000.0  # a scenario's loop: force loops, events, recording (pneuarm.sim.loop.run_loop's fast_hz)
FEEDFORWARD = ("none", "gravity", "full")


@dataclass(frozen=True)
class JointOptions(ParamSet):
    """The keys of an axis whose controller runs in joint units (``joints.<j>.<key>``), the
    options of its joint adapter (``pneuarm.sim.adapters.JointAdapter``)."""

    _name: ClassVar[str] = "joint"
    feedforward: str = param("gravity", "-", "eq. 106: what the joint adapter adds to the controller's torque: 'none', 'gravity' (g(q)) or 'full' (g(q) and the cross-joint terms of eq. 105 as a known disturbance; two axes)", choices=FEEDFORWARD)
    model_update_s: float = param(0.0, "s", "LTV: the controller's design model re-linearised at the current configuration every this many seconds (0 = off; the MPCs only)", 0.0)


@dataclass(frozen=True)
class ScenarioAxis:
    """One controlled axis as a scenario file sees it."""

    name: str  # the Trace's column prefix (x, theta13, shoulder)
    prefix: str  # where its tables sit: "" (the top level of a one-axis plant) or "joints.<name>."
    unit: str  # "m" (reference keys in m) or "rad" (reference keys in degrees)
    lo: float  # usable range, in ``unit``
    hi: float
    actuator: ActuatorParams  # its valve's command range bounds a voltage reference
    options: ParamSet  # the axis's own keys (``prefix + field``), at their defaults
    joint_space: bool = False  # its controller runs through the joint adapter (joint units)
    range_name: str = ""  # how messages name its range ("stroke"; default: the axis name)

    @property
    def rotary(self) -> bool:
        """A hinge: its controller's keys are in N m and rad (``pneuarm.hinge_units``)."""
        return self.unit == "rad"

    @property
    def table(self) -> tuple[str, ...]:
        """The path of its table in the document (``()``: the top level)."""
        return tuple(self.prefix.split(".")[:-1])


@dataclass(frozen=True)
class AdapterSpec:
    """The adapter between an axis's controller and its actuator, declared: ``kind`` names
    one of the runner's adapters ("joint": ``JointAdapter``), ``options`` its keyword
    arguments."""

    kind: str
    options: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PlantRun:
    """A plant built for one scenario run: the plant object, per axis (in the order of
    ``PlantScenario.axes``) its adapter (None: the identity), and the start (None: at the
    references at t = 0)."""

    plant: Any
    adapters: tuple[AdapterSpec | None, ...]
    x0: list[float] | None = None


class PlantScenario:
    """A plant's scenario part. Subclass it in ``pneuarm/plants/<name>/scenario.py``, set the
    class attributes and override the methods below, and register an instance."""

    name: ClassVar[str] = ""  # the scenario's ``[plant] name``
    summary: ClassVar[str] = ""  # one line for listings
    example: ClassVar[str] = ""  # a bundled scenario of this plant (docs, listings)
    capabilities: ClassVar[frozenset[str]] = frozenset()  # "links", "hand", "shaker", ...
    lists_params: ClassVar[bool] = True  # `pneuarm params` lists its parameter set
    unused: ClassVar[Mapping[str, str]] = {}  # keys of its sets it does not use -> why

    def default_params(self) -> ParamSet:
        """The ``[plant]`` table's keys (``plant.<path>``) with their defaults."""
        raise NotImplementedError

    def sensor_params(self) -> SensorParams:
        """The ``[sensors]`` table's keys (less ``unused``)."""
        return SensorParams()

    def resolve_paths(self, table: dict[str, Any], base: Path) -> None:
        """Make the ``[plant]`` table's file paths relative to the scenario file (in place)."""

    def load(self, table: Mapping[str, Any], sensors: Mapping[str, Any]) -> tuple[Any, SensorParams]:
        """(plant parameters, sensors) from a scenario's ``[plant]`` table (less ``name``) and
        ``[sensors]`` table, every value checked (``ValueError`` naming the key)."""
        raise NotImplementedError

    def axes(self, params: Any) -> tuple[ScenarioAxis, ...]:
        """The controlled axes, in the plant's order."""
        raise NotImplementedError

    def links(self, params: Any) -> tuple[str, ...]:
        """The links pushes and strikes may act at."""
        return ()

    def check_axis(self, params: Any, axis: ScenarioAxis, options: ParamSet, voltage: bool) -> None:
        """Checks of an axis's own keys against the plant (``voltage``: its controller takes
        valve voltages)."""

    def build(self, scn: Any) -> PlantRun:
        """The plant of a validated scenario (``pneuarm.scenarios.schema.ScenarioSpec``)."""
        raise NotImplementedError

    def metrics(self, trace: Any, plant: Any, axes: Mapping[str, Any]) -> dict[str, Any]:
        """The plant's metrics of a run (``axes``: the scenario's axis specs by name)."""
        return {}


SETTLE_S = 1.0  # tracking metrics ignore the first second (start-up from rest)
RECOVERY_S = 1.0  # deflection is measured over a disturbance and the second after it


def tracking_windows(trace: Any) -> tuple[np.ndarray, np.ndarray]:
    """(free, disturbed) masks of a trace's ticks: disturbed over every disturbance window and
    the ``RECOVERY_S`` after it; free after ``SETTLE_S`` and undisturbed (a run too short for
    that: whatever is undisturbed, or every tick)."""
    t = trace["t"]
    disturbed = np.zeros_like(t, bool)
    for t0, t1 in trace.disturbance_windows:
        disturbed |= (t >= t0) & (t < t1 + RECOVERY_S)
    free = (t >= SETTLE_S) & ~disturbed
    if not free.any():
        free = ~disturbed if (~disturbed).any() else np.ones_like(t, bool)
    return free, disturbed


def joint_adapter(options: JointOptions) -> AdapterSpec:
    """The joint adapter of an axis with these options."""
    return AdapterSpec("joint", {"feedforward": options.feedforward, "model_update_s": options.model_update_s})


def check_timestep(timestep_s: float, key: str, loop_hz: float = LOOP_HZ) -> None:
    """A physics substep must divide the loop's tick: a ``ValueError`` naming ``key`` otherwise."""
    substeps = 1.0 / (loop_hz * timestep_s)
    if not (math.isfinite(substeps) and abs(substeps - round(substeps)) < 1e-9 and round(substeps) >= 1):
        raise ValueError(f"{key} = {timestep_s!r}: must divide the {1e3 / loop_hz:g} ms loop tick "
                         f"({loop_hz:g} Hz; e.g. 2e-4 s, 5 kHz)")


_PLANTS: dict[str, PlantScenario] = {}


def register_plant(part: PlantScenario) -> PlantScenario:
    """Register a plant's scenario part under its ``name`` (returns it)."""
    if not part.name or part.name in _PLANTS:
        raise ValueError(f"plant scenario {part.name!r}: " + ("registered twice" if part.name else "has no name"))
    _PLANTS[part.name] = part
    return part


def unregister_plant(name: str) -> None:
    """Remove a registered plant (a test's own)."""
    del _PLANTS[name]


def plant_part(name: Any, where: str = "plant.name") -> PlantScenario:
    """The scenario part of plant ``name``: registered, or found as ``pneuarm.plants.<name>.scenario``."""
    if isinstance(name, str) and name not in _PLANTS and name.isidentifier():
        try:
            importlib.import_module(f"pneuarm.plants.{name}.scenario")
        except ModuleNotFoundError as exc:
            if exc.name not in (f"pneuarm.plants.{name}", f"pneuarm.plants.{name}.scenario"):
                raise
    if not isinstance(name, str) or name not in _PLANTS:
        known = plant_parts()
        raise ValueError(f"{where} = {name!r}: must be one of {list(known)}{nearest(str(name), known)}")
    return _PLANTS[name]


def plant_parts() -> dict[str, PlantScenario]:
    """Name -> scenario part of every plant: each package of ``pneuarm.plants`` with a
    ``scenario`` module, and any registered from elsewhere."""
    import pneuarm.plants as package

    for info in pkgutil.iter_modules(package.__path__):
        if info.ispkg and info.name not in _PLANTS:
            try:
                importlib.import_module(f"pneuarm.plants.{info.name}.scenario")
            except ModuleNotFoundError as exc:
                if exc.name != f"pneuarm.plants.{info.name}.scenario":
                    raise
    return dict(sorted(_PLANTS.items()))
