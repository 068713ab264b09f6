"""The one ``key=value`` grammar of ``pneuarm run``, ``experiment`` and ``sweep``.

A key is the dotted path of a value in a scenario file, so a file and ``--set`` say the same
thing the same way:

=====================================  ===================================================
``plant.<path>``                       physical parameters (``pneuarm params --plant P``):
                                       testbed ``plant.actuator.valve.area_max_m2``,
                                       arm ``plant.arm.cylinder1.bore_m``
``sensors.<p>``                        sensor noise and quantisation the plant has
``controller=NAME``                    one-axis plant (testbed, experiments): the controller;
``controller.<p>``                     its parameters (``pneuarm controllers NAME``)
``reference.<p>``                      one-axis plant: the reference (``kind`` and fields)
``joints.<j>.controller=NAME``         the arm, per joint (``theta13``, ``theta35``)
``joints.<j>.controller.<p>``
``joints.<j>.reference.<p>``
``joints.<j>.feedforward``             ``none`` | ``gravity`` | ``full``
``joints.<j>.model_update_s``          LTV model refresh period (0 = off)
``<events>.<i>.<field>``               field of entry ``i`` of ``[[<events>]]`` (``pushes``,
                                       ``impacts``, ``bound_changes``, ``shakers``: the
                                       events the plant has); ``i`` = their number adds one
``<events>.<i>.params.<p>``            a bound change's controller parameter
``experiment.<p>``                     ``pneuarm experiment`` / sweeps: the test's settings
``duration_s``, ``seed``
=====================================  ===================================================

Which ``plant.<path>``, ``sensors.<p>``, axis and event keys a scenario has is what its plant's
scenario part (``pneuarm.plants.<plant>.scenario``) and the event types
(``pneuarm.sim.events``) declare. Values are TOML literals (``3``, ``1.5e-6``, ``true``,
``"full"``, ``[0, 0, -9]``, ``{k_max_n_per_m = 5}``; a bare word is a string). Types are kept:
an integer parameter refuses ``1.5``, a number refuses ``true``. A key the plant or controller
does not have is an error naming the nearest valid key; a key given twice is refused.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from pneuarm.control.base import describe_params, registry
from pneuarm.hinge_units import params_class, user_name
from pneuarm.params import ParamSet, flat_keys, nearest  # noqa: F401 (flat_keys: ov.flat_keys)
from pneuarm.plants.scenario import PlantScenario, plant_part, plant_parts


@dataclass(frozen=True)
class Key:
    """One settable key: its default, unit and where the value comes from."""

    key: str
    default: Any
    unit: str
    doc: str


def parse_value(text: str) -> Any:
    """A ``--set`` value: a TOML literal where it parses (numbers, booleans, arrays, quoted
    strings), else the bare text as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignment(item: str) -> tuple[str, Any]:
    """``"key=value"`` -> (key, typed value)."""
    if not isinstance(item, str) or "=" not in item:
        raise ValueError(f"--set {item!r}: expected key=value")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ValueError(f"--set {item!r}: empty key or key part")
    if not text.strip():
        raise ValueError(f"--set {item!r}: no value after '='")
    return key, parse_value(text.strip())


def param_keys(prefix: str, ps: ParamSet, skip: Mapping[str, str] | None = None) -> dict[str, Key]:
    """Every leaf of a parameter set as ``prefix.<path>`` keys (``<path>`` for an empty
    prefix), minus the unused ones (``skip``: key prefix -> why)."""
    out = {}
    for name, value, unit, source in ps.rows(prefix + "." if prefix else ""):
        if not any(name == s or name.startswith(s + ".") for s in skip or {}):
            out[name] = Key(name, value, unit, source)
    return out


def listed_plants() -> dict[str, PlantScenario]:
    """The plants whose parameter set ``pneuarm params`` lists (a user's robot has its files)."""
    return {n: p for n, p in plant_parts().items() if p.lists_params}


def listed_plant(name: Any, where: str = "--plant") -> PlantScenario:
    """One of ``listed_plants`` (a ``ValueError`` naming ``where`` and the value otherwise)."""
    listed = listed_plants()
    if name not in listed:
        raise ValueError(f"{where} {name!r}: must be one of {list(listed)}{nearest(str(name), listed)}")
    return listed[name]


def plant_params(plant: str) -> ParamSet:
    """The default physical parameter set of a plant (its ``plant.<path>`` keys)."""
    return plant_part(plant, "plant").default_params()


def part_keys(part: PlantScenario) -> dict[str, Key]:
    """The ``plant.<path>`` and ``sensors.<p>`` keys a plant accepts (``pneuarm params``)."""
    return {**param_keys("plant", part.default_params(), part.unused),
            **param_keys("sensors", part.sensor_params(), part.unused)}


def plant_keys(plant: str) -> dict[str, Key]:
    """``part_keys`` of the plant named ``plant``."""
    return part_keys(plant_part(plant, "plant"))


def unused_reason(part: PlantScenario | None, key: str) -> str:
    """Why a key of the plant's parameter sets is not accepted (``""`` if it is)."""
    for prefix, why in (part.unused if part is not None else {}).items():
        if key == prefix or key.startswith(prefix + "."):
            return why
    return ""


def controller_class(name: Any, where: str):
    """The registered controller class ``name`` (an error naming ``where`` otherwise)."""
    reg = registry()
    if not isinstance(name, str) or name not in reg:
        raise ValueError(f"{where} = {name!r}: unknown controller{nearest(str(name), reg)}; "
                         f"known: {', '.join(sorted(reg))}")
    return reg[name]


def controller_keys(name: str, prefix: str = "controller", rotary: bool = False) -> dict[str, Key]:
    """The ``<prefix>.<p>`` keys of controller ``name`` (``pneuarm controllers NAME``), in a
    hinge's units on a hinge (``rotary``: ``pneuarm.hinge_units``)."""
    cls = controller_class(name, prefix)
    return {f"{prefix}.{p}": Key(f"{prefix}.{p}", d, u, doc)
            for p, d, u, doc in describe_params(params_class(cls.Params, rotary)())}


def check_param_values(ps: ParamSet, values: Mapping[str, Any], prefix: str) -> ParamSet:
    """``ps`` with a nested table of values applied (types strict, ranges checked)."""
    return ps.with_overrides(dict(values), prefix=prefix)


def unknown(key: str, valid: Iterable[str], what: str) -> ValueError:
    """The error for a key that is not in ``valid``."""
    return ValueError(f"{key}: unknown key {what}{nearest(key, valid)}")


def nested_set(tree: dict[str, Any], path: list[str], value: Any, key: str) -> None:
    """Set ``tree[path[0]][path[1]]... = value`` in place (tables created as needed)."""
    node = tree
    for i, part in enumerate(path[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ValueError(f"{key}: {'.'.join(path[:i + 1])} is a value ({child!r}), not a table")
        node = child
    node[path[-1]] = value


def split_experiment_overrides(overrides: Mapping[str, Any] | None, controller: str,
                               experiment_params: ParamSet) -> dict[str, dict[str, Any]]:
    """Flat overrides of ``pneuarm experiment`` / a sweep row -> nested tables per scope.

    The keys: ``controller.<p>``, ``experiment.<p>``, ``plant.<path>`` (the testbed),
    ``sensors.<p>``. Every key is checked against what exists, with the nearest valid one
    suggested.
    """
    valid = {**plant_keys("testbed"), **controller_keys(controller),  # the experiments' testbed
             **param_keys("experiment", experiment_params)}
    out: dict[str, dict[str, Any]] = {s: {} for s in ("controller", "experiment", "plant", "sensors")}
    for key, value in (overrides or {}).items():
        if not isinstance(key, str) or key not in valid:
            hint = "" if "." in str(key) else " (controller parameters are controller.<p>)"
            raise ValueError(f"{key}: unknown key for experiments on the testbed"
                             f"{nearest(str(key), valid) or hint}")
        scope, *path = key.split(".")
        nested_set(out[scope], path, value, key)
    return out


def params_of(name: str) -> set[str]:
    """Field names of a registered controller's parameter set."""
    return {f.name for f in dataclasses.fields(controller_class(name, "controller").Params)}


# --------------------------------------------------------------------------------------------
# listings: what `pneuarm params` and `pneuarm controllers` print is what the grammar accepts
# --------------------------------------------------------------------------------------------
def toml_literal(value: Any) -> str:
    """A value as it is written in a scenario file or after ``--set key=``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {toml_literal(v)}" for k, v in value.items()) + "}"
    return str(value)


def controller_registry() -> dict[str, Any]:
    """Name -> class of every registered controller."""
    return registry()


def axis_prefixes(plant: str) -> list[tuple[str, bool]]:
    """The controller key prefixes of a plant (``controller`` or ``joints.<j>.controller``),
    each with whether its axis is a hinge."""
    part = listed_plant(plant)
    return [(f"{axis.prefix}controller", axis.rotary) for axis in part.axes(part.default_params())]


def describe_controller(name: str, plant: str = "testbed", full: bool = False) -> str:
    """The ``pneuarm controllers`` entry of one controller: summary and every key."""
    cls = controller_class(name, "controller")
    doc = (cls.__doc__ or "").strip()
    summary = doc.split("\n\n")[0] if full else doc.splitlines()[0] if doc else ""
    part = listed_plant(plant)
    hinges = all(a.rotary for a in part.axes(part.default_params()))
    dom = f"; dominant parameter: {user_name(cls.Params, cls.dominant, hinges)}" if cls.dominant else ""
    lines = [f"{name}: {' '.join(summary.split())}  [output: {cls.output}{dom}]"]
    if cls.output != "force" and any(a.joint_space for a in part.axes(part.default_params())):
        lines.append(f"    (not for the {plant}: its joints need a controller with a force (torque) output)")
        return "\n".join(lines)
    for pre, rotary in axis_prefixes(plant):
        lines.append(f"    {pre} = {toml_literal(name)}")
        for key in controller_keys(name, pre, rotary).values():
            unit = f" [{key.unit}]" if key.unit and key.unit != "-" else ""
            lines.append(f"    {key.key} = {toml_literal(key.default)}{unit}  {key.doc}")
    return "\n".join(lines)


def parameters_markdown() -> str:
    """The table of every physical parameter key (``docs/parameters.md``; a test keeps it current)."""
    lines = ["# Parameters", "",
             "Generated by `pneuarm params --markdown > docs/parameters.md` from `pneuarm/params.py`",
             "and `pneuarm/plants/arm/params.py`, the only places they are defined. Every key is accepted",
             "by `--set` and in scenario files as written. \"assumed\" marks every value the thesis",
             "does not give, with its reasoning.", ""]
    for plant, part in listed_plants().items():
        lines += [f"## {plant} (`pneuarm run --scenario {part.example} --set KEY=VALUE`)", "",
                  "| key | value | unit | source |", "|---|---|---|---|"]
        for key in part_keys(part).values():
            v = key.default
            shown = f"{v:.6g}" if isinstance(v, float) else toml_literal(v)
            lines.append(f"| `{key.key}` | {shown} | {key.unit} | {key.doc.replace('|', '/')} |")
        lines.append("")
    return "\n".join(lines)
