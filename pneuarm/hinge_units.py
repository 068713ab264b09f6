"""A controller's parameters in a hinge's units.

A controller computes in its axis's coordinate: metres and newtons on a piston or a slide,
radians and newton metres on a hinge (the joint model of eq. 105 has the piston model's form,
§6.2). The same numbers are different quantities, so on a hinge every key says the hinge's
unit: the testbed's ``k_max_n_per_m`` (N/m) is ``k_max_nm_per_rad`` (N m/rad) on the arm's
joints, ``m_max_kg`` (kg) is ``m_max_kgm2`` (kg m^2), ``f_max_n`` (N) is ``f_max_nm`` (N m).

``hinge_params(cls)`` is the parameter set ``cls`` with each field renamed and re-united that
way (same defaults, ranges and sources; its own cross-field checks run on the converted set);
``to_axis`` and ``from_axis`` convert between the two, value for value. The controller itself
always holds its own ``Params`` (the computation does not depend on the unit's name): the
conversion happens where a user's keys are read (scenarios, ``--set``, sweeps, events) and
where they are shown. ``rotary`` below: the axis is a hinge (its unit is rad).
"""

from __future__ import annotations

import dataclasses
import functools
import re
from typing import Any

from pneuarm.params import ParamSet

# unit on a piston -> (unit on a hinge, the name's suffix on a piston, on a hinge); a suffix of
# None: the name carries no unit (``q_pos``), only the unit changes
_HINGE_UNITS: dict[str, tuple[str, str | None, str | None]] = {
    "N/m": ("N m/rad", "_n_per_m", "_nm_per_rad"),
    "N/(m s)": ("N m/(rad s)", "_n_per_m_s", "_nm_per_rad_s"),
    "N s/m": ("N m s/rad", "_ns_per_m", "_nms_per_rad"),
    "N": ("N m", "_n", "_nm"),
    "N/step": ("N m/step", "_n", "_nm"),
    "N/s^0.5": ("N m/s^0.5", "_n_per_s", "_nm_per_s"),
    "kg": ("kg m^2", "_kg", "_kgm2"),
    "kg/s": ("kg m^2/s", "_kg_per_s", "_kgm2_per_s"),
    "m": ("rad", "_m", "_rad"),
    "m/s": ("rad/s", "_m_per_s", "_rad_per_s"),
    "m s": ("rad s", "_m_s", "_rad_s"),
    "1/m^2": ("1/rad^2", None, None),
    "1/(m s)^2": ("1/(rad s)^2", None, None),
    "1/N^2": ("1/(N m)^2", None, None),
    "s^2/m^2": ("s^2/rad^2", None, None),
    "1/(m^2 s^2)": ("1/(rad^2 s^2)", None, None),
}


def hinge_field(name: str, unit: str) -> tuple[str, str]:
    """A piston-unit field's (name, unit) on a hinge; fields in units no axis changes (Hz,
    steps, rad/s, ...) keep both. A name that ends without its unit's suffix keeps its name."""
    if unit not in _HINGE_UNITS:
        return name, unit
    hinge_unit, suffix, hinge_suffix = _HINGE_UNITS[unit]
    if suffix is not None and name.endswith(suffix):
        name = name[: -len(suffix)] + hinge_suffix
    return name, hinge_unit


@functools.cache
def hinge_params(cls: type[ParamSet]) -> type[ParamSet]:
    """``cls`` with every field in a hinge's units (see the module docstring)."""
    specs, names = [], {}
    for f in dataclasses.fields(cls):
        md = dict(f.metadata)
        name = f.name
        if "unit" in md:
            name, md["unit"] = hinge_field(f.name, md["unit"])
        names[name] = f.name
        default = (dict(default=f.default) if f.default is not dataclasses.MISSING
                   else dict(default_factory=f.default_factory))
        specs.append((name, f.type, dataclasses.field(metadata=md, **default)))
    if len(names) != len(specs):
        raise TypeError(f"{cls.__name__}: two fields share a name in a hinge's units")

    def _check(self) -> None:  # the set's own cross-field checks, named in a hinge's units
        try:
            to_axis(self)
        except ValueError as exc:
            raise ValueError(_rename(str(exc), {v: k for k, v in names.items()})) from None

    return dataclasses.make_dataclass(
        cls.__name__ + "OnHinge", specs, bases=(ParamSet,), frozen=True,
        namespace=dict(_name=cls._name, _check=_check, piston_class=cls, piston_names=names,
                       __doc__=f"{cls.__name__} in a hinge's units (pneuarm.hinge_units)."))


def params_class(cls: type[ParamSet], rotary: bool) -> type[ParamSet]:
    """The parameter set a user writes for a controller with ``Params`` ``cls`` on an axis."""
    return hinge_params(cls) if rotary else cls


def to_axis(params: ParamSet) -> ParamSet:
    """The controller's own ``Params`` from a set in a hinge's units (any other set as it is)."""
    names = getattr(type(params), "piston_names", None)
    if names is None:
        return params
    return type(params).piston_class(**{p: getattr(params, j) for j, p in names.items()})


def from_axis(params: ParamSet, rotary: bool) -> ParamSet:
    """A controller's ``Params`` as its user writes them on the axis (a hinge's units on a hinge)."""
    if not rotary:
        return params
    cls = hinge_params(type(params))
    return cls(**{j: getattr(params, p) for j, p in cls.piston_names.items()})


def user_name(params_cls: type[ParamSet], name: str, rotary: bool) -> str:
    """The key a user writes for field ``name`` of ``params_cls`` on the axis."""
    if not rotary:
        return name
    back = {p: j for j, p in hinge_params(params_cls).piston_names.items()}
    return back[name]


def _rename(message: str, names: dict[str, str]) -> str:
    """``message`` with each whole-word field name in ``names`` replaced by its value."""
    if not names:
        return message
    pattern = re.compile(r"\b(" + "|".join(map(re.escape, sorted(names, key=len, reverse=True))) + r")\b")
    return pattern.sub(lambda m: names[m.group(1)], message)


def piston_names(params_cls: type[ParamSet], changes: dict[str, Any]) -> dict[str, Any]:
    """``changes`` keyed by the set's field names in piston units (a hinge's keys renamed)."""
    names = getattr(params_cls, "piston_names", None)
    return dict(changes) if names is None else {names[k]: v for k, v in changes.items()}
