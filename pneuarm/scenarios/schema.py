"""The scenario schema: one TOML file per run configuration in ``scenarios/``, validated in full.

A scenario names the plant and its physical parameters, the sensors, the controller and the
reference of each axis, the events, the duration and the seed. Its keys are the keys of the
override grammar (:mod:`pneuarm.scenarios.overrides`), so ``--set`` changes exactly what a file
says. One-axis plant (the testbed)::

    description = "..."
    duration_s = 10.0
    seed = 0
    [plant]
    name = "testbed"
    moving_mass_kg = 3.0              # any plant.<path> (pneuarm params --plant testbed)
    [sensors]
    position_noise_m = 2e-5
    [controller]
    name = "pid"
    kp_n_per_m = 6000.0               # any controller.<p> (pneuarm controllers pid)
    [reference]
    kind = "sine"                     # sine | chirp | constant | steps (voltages, open-loop)
    bias_m = 0.0254
    amplitude_m = 0.015
    freq_hz = 1.0
    [[pushes]]                        # events: [[<key>]] arrays of tables
    link = "cart"
    start_s = 4.0
    duration_s = 1.0
    force_n = [20.0, 0.0, 0.0]

What a plant offers is its own declaration (``pneuarm/plants/<plant>/scenario.py``, a
:class:`pneuarm.plants.scenario.PlantScenario`): its ``plant.<path>`` and ``sensors.<p>`` keys,
its axes (where each axis's ``controller``, ``reference`` and own keys sit: the top level on
the testbed, ``[joints.<j>]`` on the arm and a user's robot), its links and the event
capabilities it has. Each event type declares its fields and the capability it needs on its
class (``pneuarm.sim.events``). This module reads both and knows no plant or event by name.

:func:`load_scenario` checks everything before anything runs or any file is written: types
(integers stay integers, booleans booleans), units and ranges, unknown keys (with the nearest
valid key), names of joints, links, controllers, reference kinds and events, references that
leave the axis range over the run, event times outside the run.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.hinge_units import from_axis, params_class, to_axis
from pneuarm.params import ParamSet, SensorParams, check_type, nearest, read_toml
from pneuarm.plants.scenario import (
    LOOP_HZ,
    JointOptions,
    PlantScenario,
    ScenarioAxis,
    plant_part,
    plant_parts,
)
from pneuarm.scenarios import overrides as ov
from pneuarm.scenarios.reference_tables import (
    check_kind,
    format_position,
    make_reference,
    reference_keys,
)
from pneuarm.sim.events import EventAxis, EventContext, changeable_params, scenario_events

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"
DEFAULT_SCENARIO = "arm-track"  # the main job (§6.4.1, Fig. 55)
TESTBED_SCENARIO = "testbed-sine"
MAX_DURATION_S = 3600.0  # a run is at most an hour of simulated time
TOP_KEYS = {"description": ("-", "one line"), "duration_s": ("s", "simulated time"),
            "seed": ("-", "seeds the sensor noise")}


@dataclass(frozen=True)
class AxisSpec:
    """One controlled axis: its controller, parameters, reference (axis units: m or rad) and
    its own keys (``options``, the plant's declaration: a joint's feedforward, a cart's start)."""

    controller: str
    controller_params: ParamSet  # the controller's own Params (a hinge's keys converted: hinge_units)
    reference: Any  # a pneuarm.references object
    reference_spec: Mapping[str, Any]  # the [reference] table as written
    options: ParamSet
    axis: ScenarioAxis  # as the plant declares it (unit, range, key prefix)


@dataclass(frozen=True)
class ScenarioSpec:
    """A validated scenario (see the module docstring)."""

    name: str
    description: str
    plant: str
    plant_params: Any  # what the plant's scenario part loads (a ParamSet, a custom robot's Robot)
    sensors: SensorParams
    axes: Mapping[str, AxisSpec]
    events: tuple
    duration_s: float
    seed: int
    path: str = ""


# --------------------------------------------------------------------------------------------
# the catalogue of keys a document accepts (depends on its plant, controllers, reference kinds)
# --------------------------------------------------------------------------------------------
def _name_of(doc: Mapping[str, Any], path: Sequence[str], default: Any = None) -> Any:
    node: Any = doc
    for p in path:
        if not isinstance(node, Mapping) or p not in node:
            return default
        node = node[p]
    return node


def _part(doc: Mapping[str, Any]) -> PlantScenario | None:
    """The scenario part of the document's plant, None if it names none."""
    try:
        return plant_part(_name_of(doc, ("plant", "name")))
    except ValueError:
        return None


def _tables(doc: Mapping[str, Any]) -> tuple[dict[str, Any], Mapping[str, Any]]:
    plant = doc.get("plant")
    plant = {k: v for k, v in plant.items() if k != "name"} if isinstance(plant, Mapping) else {}
    sensors = doc.get("sensors", {})
    return plant, sensors if isinstance(sensors, Mapping) else {}


def _doc_axes(part: PlantScenario, doc: Mapping[str, Any]) -> tuple[ScenarioAxis, ...]:
    """The axes of the document's plant (those of its defaults where its own tables do not
    load yet; none if neither does: a robot whose files are missing)."""
    for tables in (_tables(doc), ({}, {})):
        try:
            return part.axes(part.load(*tables)[0])
        except ValueError:
            continue
    return ()


def accepted_keys(doc: Mapping[str, Any]) -> dict[str, ov.Key]:
    """Every dotted key (except the event arrays) that a scenario document may set."""
    out = {k: ov.Key(k, None, u, d) for k, (u, d) in TOP_KEYS.items()}
    out["plant.name"] = ov.Key("plant.name", None, "-", "a plant: a package of pneuarm.plants with a scenario part")
    part = _part(doc)
    if part is None:
        return out
    out.update(ov.part_keys(part))
    for axis in _doc_axes(part, doc):
        pre = axis.prefix
        name = _name_of(doc, (*axis.table, "controller", "name"))
        out[f"{pre}controller.name"] = ov.Key(f"{pre}controller.name", name, "-", "a registered controller")
        if isinstance(name, str) and name in ov.controller_registry():
            out.update(ov.controller_keys(name, f"{pre}controller", axis.rotary))
        kind = _name_of(doc, (*axis.table, "reference", "kind"))
        out.update(reference_keys(axis.unit, kind, f"{pre}reference"))
        out.update(ov.param_keys(axis.prefix.rstrip("."), axis.options))
    return out


def event_keys(doc: Mapping[str, Any]) -> dict[str, ov.Key]:
    """The ``<events>.<i>.<field>`` keys of the document's events, and of one more entry
    (``i`` = their number: ``--set`` appends it) of every event type its plant has."""
    part = _part(doc)
    if part is None:
        return {}
    out = {}
    for key, cls in scenario_events().items():
        if cls.requires and cls.requires not in part.capabilities:
            continue
        entries = doc.get(key, [])
        count = len(entries) if isinstance(entries, list) else 0
        for i in range(count + 1):
            out.update(ov.param_keys(f"{key}.{i}", cls()))
            entry = entries[i] if i < count else {}
            out.update(_bound_keys(doc, part, f"{key}.{i}", entry))
    return out


def _bound_keys(doc: Mapping[str, Any], part: PlantScenario, pre: str, entry: Any) -> dict[str, ov.Key]:
    """An event's table of controller parameters (``params``): the keys of the controller of
    the axis it names (``joint``)."""
    if not isinstance(entry, Mapping) or not isinstance(entry.get("params", None), Mapping):
        return {}
    axis = next((a for a in _doc_axes(part, doc) if a.name == entry.get("joint")), None)
    name = None if axis is None else _name_of(doc, (*axis.table, "controller", "name"))
    if not (isinstance(name, str) and name in ov.controller_registry()):
        return {}
    return ov.controller_keys(name, f"{pre}.params", axis.rotary)


def joint_controllers() -> list[str]:
    """The controllers a joint-space axis can run: those with a force output (a joint torque
    through the moment arm); an area (SMC) or voltage output has no joint-space meaning."""
    return sorted(n for n, c in ov.controller_registry().items() if c.output == "force")


# Options that compute in piston units (m, N, the cylinder's chambers) and so are wrong on an arm
# joint, whose controller runs in joint units (rad, N m): refused rather than run silently wrong.
# Found by the randomised property suite (issue 12): every arm run with one of them ran away.
PISTON_UNIT_OPTIONS = {"force_loop": ("iol",), "friction": ("additive", "cascaded"),
                       "force_limit": ("supply",), "rate_limit": ("model",)}


def _check_joint_units(cls, params: ParamSet, pre: str) -> None:
    """Refuse, on a joint-space axis, controllers and options that only make sense on a piston."""
    if cls.output != "force":
        raise ValueError(f"{pre}controller.name = {cls.name!r}: the joints need a controller "
                         f"with a force (torque) output, one of {', '.join(joint_controllers())}")
    for field_name, bad in PISTON_UNIT_OPTIONS.items():
        value = getattr(params, field_name, None)
        if value in bad:
            raise ValueError(f"{pre}controller.{field_name} = {value!r}: computes in piston units "
                             "(m, N, chamber volumes) and is not available on a joint")


def override_keys(doc: Mapping[str, Any]) -> dict[str, ov.Key]:
    """The keys ``--set`` accepts on this document (the file's keys but ``description`` and
    ``plant.name``, and its events' fields; ``controller=NAME`` is ``controller.name``)."""
    keys = {k: v for k, v in accepted_keys(doc).items() if k not in ("description", "plant.name")}
    return {**keys, **event_keys(doc)}


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------
def scenario_path(name_or_path: str | Path) -> Path:
    """``scenarios/NAME.toml``, or a path to a TOML file."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or Path(text).is_file():
        path = Path(text)
        if not path.is_file():
            raise ValueError(f"scenario file {text!r}: " + ("is a directory" if path.is_dir() else "no such file"))
        return path
    path = SCENARIO_DIR / f"{text}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
        raise ValueError(f"unknown scenario {text!r}{nearest(text, known)}; known: {', '.join(known)}")
    return path


def list_scenarios() -> dict[str, str]:
    """Scenario name -> description, for every file in ``scenarios/``."""
    out = {}
    for path in sorted(SCENARIO_DIR.glob("*.toml")):
        out[path.stem] = str(read_toml(path, "scenario file").get("description", ""))
    return out


def _set_key(item: str) -> str:
    key, _ = ov.parse_assignment(item)
    return key + (".name" if key == "controller" or key.endswith(".controller") else "")


def apply_sets(doc: dict[str, Any], sets: Sequence[str]) -> dict[str, Any]:
    """A copy of a scenario document with ``key=value`` overrides applied (keys checked; a key
    set twice is refused: the first value would be dropped unchecked)."""
    doc = copy.deepcopy(doc)
    seen: dict[str, str] = {}
    for item in sets:
        key, value = ov.parse_assignment(item)
        if _set_key(item) in seen:
            raise ValueError(f"--set {item}: {key} is set twice (also --set {seen[_set_key(item)]})")
        seen[_set_key(item)] = item
        try:
            _apply(doc, key, value)
        except ValueError as exc:
            raise ValueError(f"--set {item}: {exc}") from None
    return doc


def _apply(doc: dict[str, Any], key: str, value: Any) -> None:
    if key == "controller" or key.endswith(".controller"):  # controller=NAME
        key += ".name"
    valid = override_keys(doc)
    if key not in valid:
        part = _part(doc)
        if part is not None and not _doc_axes(part, doc):
            part.load(*_tables(doc))  # a plant that does not load: its own error, not an unknown key
        plant = _name_of(doc, ("plant", "name"))
        why = ov.unused_reason(part, key) if part is not None else ""
        hint = f" ({why})" if why else nearest(key, valid)
        raise ValueError(f"{key!r} is not a key of this {plant} scenario{hint}")
    path = key.split(".")
    if path[0] in scenario_events():
        _set_event(doc, path, value, key)
    elif path[-2:] == ["controller", "name"]:
        cls = ov.controller_class(value, key)
        table = _name_of(doc, path[:-1], {})
        prefix = ".".join(path[:-1]) + "."
        axis = next((a for a in _doc_axes(_part(doc), doc) if f"{a.prefix}controller." == prefix), None)
        rotary = axis is not None and axis.rotary  # drop what it does not have:
        keep = {f.name for f in dataclasses.fields(params_class(cls.Params, rotary))}
        table = {k: v for k, v in table.items() if k in keep} if isinstance(table, dict) else {}
        ov.nested_set(doc, path[:-1], {**table, "name": value}, key)
    elif path[-2:] == ["reference", "kind"]:
        ov.nested_set(doc, path[:-1], {"kind": value}, key)  # the fields of the old kind go
    else:
        ov.nested_set(doc, path, value, key)


def _set_event(doc: dict[str, Any], path: list[str], value: Any, key: str) -> None:
    """``<events>.<i>.<field>[.<p>]``: a field of event ``i`` (``i`` = their number appends one)."""
    entries = doc.setdefault(path[0], [])
    if not isinstance(entries, list):
        raise ValueError(f"{key}: {path[0]} = {entries!r} is not an array of tables")
    i = int(path[1])
    if i == len(entries):
        entries.append({})
    if not isinstance(entries[i], dict):
        raise ValueError(f"{key}: {path[0]}.{i} = {entries[i]!r} is not a table")
    ov.nested_set(entries[i], path[2:], value, key)


def load_scenario(name_or_path: str | Path, sets: Sequence[str] = ()) -> ScenarioSpec:
    """Read, override and validate a scenario (``ValueError`` naming file, key and value)."""
    path = scenario_path(name_or_path)
    doc = read_toml(path, "scenario file")
    part = _part(doc)
    if part is not None and isinstance(doc.get("plant"), dict):
        part.resolve_paths(doc["plant"], path.parent)
    set_keys = {_set_key(item): item for item in sets}
    written_s = doc.get("duration_s")
    doc = apply_sets(doc, sets)
    try:
        return validate(doc, path.stem, str(path), written_s)
    except ValueError as exc:
        msg = str(exc)
        key = msg.split(" ", 1)[0].rstrip(":")
        related = [item for k, item in set_keys.items()
                   if k == key or k.startswith(key + ".") or key.startswith(k + ".")]
        if related:
            raise ValueError(f"--set {related[-1]}: {msg}") from None
        given = f" with --set {' --set '.join(sets)}" if sets else ""
        raise ValueError(f"{_shown(path)}{given}: {msg}") from None


def _shown(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _check_names(part: PlantScenario, doc: Mapping[str, Any], axes: Sequence[ScenarioAxis]) -> None:
    """The plant's event arrays and the names that decide the other keys (controllers,
    reference kinds), before the keys are checked."""
    for key, cls in scenario_events().items():
        if key in doc and cls.requires and cls.requires not in part.capabilities:
            raise ValueError(f"{key}: the {part.name} plant has no such events (they need a plant "
                             f"with {cls.requires!r})")
    for axis in axes:
        table = _name_of(doc, axis.table, None)
        for part_, field_, check in (("controller", "name", ov.controller_class),
                                     ("reference", "kind", check_kind)):
            sub = table.get(part_) if isinstance(table, Mapping) else None
            if isinstance(sub, Mapping) and field_ in sub:
                check(sub[field_], f"{axis.prefix}{part_}.{field_}")


def validate(doc: Mapping[str, Any], name: str = "scenario", path: str = "",
             written_duration_s: Any = None) -> ScenarioSpec:
    """A scenario document (TOML as a mapping, overrides applied) -> :class:`ScenarioSpec`.

    Event times (and a reference's start ``t0_s``) must lie inside the run as the file writes
    it (``written_duration_s``, before overrides): a shorter ``duration_s`` override runs the
    first part of the scenario, and the events after its end do not happen.
    """
    if not isinstance(doc.get("plant"), Mapping) or "name" not in doc["plant"]:
        raise ValueError(f"plant.name: missing (a [plant] table with name = one of {list(plant_parts())})"
                         + (" (write [plant] name = ... instead of plant = ...)" if isinstance(doc.get("plant"), str) else ""))
    part = plant_part(doc["plant"]["name"])
    if not isinstance(doc.get("sensors", {}), Mapping):
        raise ValueError(f"sensors = {doc['sensors']!r}: must be a table of sensor parameters")
    try:
        loaded, load_error = part.load(*_tables(doc)), None
    except ValueError as exc:
        loaded, load_error = None, exc
    declared = _doc_axes(part, doc)
    if not declared and load_error is not None:  # no axes to check keys against: its own error
        raise load_error
    valid = accepted_keys(doc)
    for key in ("duration_s", "seed"):
        if key not in doc:
            raise ValueError(f"{key}: missing")
    events = scenario_events()
    _check_names(part, doc, declared)
    for key in ov.flat_keys({k: v for k, v in doc.items() if k not in events}):
        if key not in valid:
            why = ov.unused_reason(part, key)
            raise ValueError(f"{key}: unknown key for the {part.name} plant"
                             + (f" ({why})" if why else nearest(key, [*valid, *events])))
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"description = {description!r}: must be a string")
    duration_s = check_type(doc["duration_s"], 0.0, "duration_s", "s")
    if not 0.0 < duration_s <= MAX_DURATION_S:
        raise ValueError(f"duration_s = {doc['duration_s']!r}: must be > 0 and <= {MAX_DURATION_S} s")
    horizon_s = duration_s
    if isinstance(written_duration_s, int | float) and not isinstance(written_duration_s, bool) \
            and 0.0 < written_duration_s <= MAX_DURATION_S:
        horizon_s = max(duration_s, float(written_duration_s))
    seed = check_type(doc["seed"], 0, "seed")
    if not 0 <= seed < 2**63:
        raise ValueError(f"seed = {seed!r}: must be an integer >= 0")
    if load_error is not None:
        raise load_error
    plant_params, sensors = loaded
    declared = part.axes(plant_params)
    axes = {}
    for axis in declared:
        table = _name_of(doc, axis.table) if axis.table else doc
        if not isinstance(table, Mapping):
            raise ValueError(f"{axis.prefix.rstrip('.')}: missing (the {part.name} plant needs "
                             f"{' and '.join(f'[{a.prefix.rstrip(chr(46))}]' for a in declared)})")
        axes[axis.name] = _axis(part, plant_params, axis, table, duration_s, horizon_s)
    full = [a for a in axes.values() if isinstance(a.options, JointOptions) and a.options.feedforward == "full"]
    if full and len(axes) != 2:
        raise ValueError(f"{full[0].axis.prefix}feedforward = 'full': needs two axes, the plant has {len(axes)}")
    return ScenarioSpec(name=name, description=description, plant=part.name, plant_params=plant_params,
                        sensors=sensors, axes=axes, events=_events(part, doc, plant_params, axes, horizon_s),
                        duration_s=duration_s, seed=seed, path=path)


def _options(axis: ScenarioAxis, table: Mapping[str, Any]) -> ParamSet:
    """The axis's own keys from its table (errors name ``<prefix><field>``)."""
    names = {f.name for f in dataclasses.fields(axis.options)}
    given = {k: v for k, v in table.items() if k in names}
    try:
        return axis.options.with_overrides(given, prefix=axis.prefix.rstrip(".") or axis.options._name)
    except ValueError as exc:
        msg = str(exc)
        top = axis.options._name + "."
        raise ValueError(msg[len(top):] if not axis.prefix and msg.startswith(top) else msg) from None


def _axis(part: PlantScenario, plant_params: Any, axis: ScenarioAxis, table: Mapping[str, Any],
          duration_s: float, horizon_s: float) -> AxisSpec:
    pre = axis.prefix
    ctrl = table.get("controller")
    if not isinstance(ctrl, Mapping) or "name" not in ctrl:
        raise ValueError(f"{pre}controller.name: missing (a [{pre}controller] table with a name)")
    cls = ov.controller_class(ctrl["name"], f"{pre}controller.name")
    params = ov.check_param_values(params_class(cls.Params, axis.rotary)(),
                                   {k: v for k, v in ctrl.items() if k != "name"}, f"{pre}controller")
    if axis.joint_space:
        _check_joint_units(cls, params, pre)
    rate_hz = getattr(params, "rate_hz", 100.0)
    div = LOOP_HZ / rate_hz
    if abs(div - round(div)) > 1e-9 or round(div) < 1:
        raise ValueError(f"{pre}controller.rate_hz = {rate_hz!r}: must divide the {LOOP_HZ:g} Hz loop rate")
    spec = table.get("reference")
    if not isinstance(spec, Mapping):
        raise ValueError(f"{pre}reference: missing (a [{pre}reference] table with a kind)")
    voltage = cls.output == "voltage"
    reference = make_reference(axis.unit, spec, f"{pre}reference", horizon_s)
    if voltage != (spec["kind"] == "steps"):
        raise ValueError(f"{pre}reference.kind = {spec['kind']!r}: " + (
            f"controller {cls.name!r} takes valve voltages: use kind = 'steps'" if voltage else
            "'steps' gives valve voltages, only for a voltage-output controller (open-loop)"))
    _check_reach(axis, spec, reference, voltage, duration_s)
    options = _options(axis, table)
    if isinstance(options, JointOptions) and options.model_update_s and not hasattr(cls, "update_plant"):
        raise ValueError(f"{pre}model_update_s = {options.model_update_s!r}: controller {cls.name!r} "
                         "has no model to update (only the MPCs do)")
    part.check_axis(plant_params, axis, options, voltage)
    return AxisSpec(controller=cls.name, controller_params=to_axis(params), reference=reference,
                    reference_spec=dict(spec), options=options, axis=axis)


def _check_reach(axis: ScenarioAxis, spec: Mapping[str, Any], reference: Any, voltage: bool,
                 duration_s: float) -> None:
    """A reference inside the axis's range (a voltage inside the valve's range) over the run."""
    pre = axis.prefix
    t = np.linspace(0.0, duration_s, int(duration_s * LOOP_HZ) + 1)
    r = np.asarray(reference(t), float)
    if voltage:
        valve = axis.actuator.valve
        lo, hi = valve.u_min_v, valve.u_max_v
        bad = np.flatnonzero((r < lo) | (r > hi))
        if bad.size:
            raise ValueError(f"{pre}reference.levels_v = {list(spec['levels_v'])!r}: {r[bad[0]]:g} V is "
                             f"outside the valve's command range [{lo:g}, {hi:g}] V")
        return
    lo, hi = axis.lo, axis.hi
    worst = int(np.argmax(np.maximum(lo - r, r - hi)))
    if r[worst] < lo or r[worst] > hi:
        fields = ", ".join(f"{k} = {v!r}" for k, v in spec.items() if k != "kind")
        raise ValueError(f"{pre}reference ({fields}): reaches {format_position(axis.unit, r[worst])} at t = "
                         f"{t[worst]:.3f} s, outside the {axis.range_name or axis.name} range "
                         f"[{format_position(axis.unit, lo)}, {format_position(axis.unit, hi)}]")


# --------------------------------------------------------------------------------------------
# events
# --------------------------------------------------------------------------------------------
def _events(part: PlantScenario, doc: Mapping[str, Any], plant_params: Any,
            axes: Mapping[str, AxisSpec], duration_s: float) -> tuple:
    """The event objects of every registered type the document names (in registration
    order); ``duration_s`` is the run as written (events must lie inside it)."""
    ctx = EventContext(duration_s, part.links(plant_params), {
        name: EventAxis(ax.axis.prefix.rstrip(".") or f"axis {name}", ax.controller,
                        from_axis(ax.controller_params, ax.axis.rotary), ax.axis.lo, ax.axis.hi,
                        changeable_params(ov.controller_class(ax.controller, name), ax.axis.rotary))
        for name, ax in axes.items()})
    out = []
    for key, cls in scenario_events().items():
        entries = doc.get(key, [])
        if not isinstance(entries, list) or not all(isinstance(e, Mapping) for e in entries):
            raise ValueError(f"{key} = {entries!r}: must be an array of tables ([[{key}]])")
        if cls.max_count and len(entries) > cls.max_count:
            raise ValueError(f"{key}: {len(entries)} entries, the {part.name} plant takes at most {cls.max_count}")
        for i, entry in enumerate(entries):
            where = f"{key}.{i}"
            out.append(cls.from_table(entry, where).for_run(ctx, where))
    return tuple(out)
