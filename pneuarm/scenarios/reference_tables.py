"""A scenario's ``[reference]`` tables: their keys on an axis in m or rad, and the reference object.

Position fields are in the axis's unit (``bias_m``) or, on an axis in rad, in degrees
(``bias_deg``); frequencies in Hz up to the loop's Nyquist rate, times inside the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pneuarm import references
from pneuarm.params import check_type, nearest
from pneuarm.plants.scenario import LOOP_HZ
from pneuarm.scenarios.overrides import Key

REFERENCE_FIELDS = {  # kind -> per field: key base, the reference's field, kind of value, default (None: required)
    "sine": (("bias", "bias_m", "position", None), ("amplitude", "amplitude_m", "amplitude", None),
             ("freq_hz", "freq_hz", "frequency", None), ("t0_s", "t0_s", "time", 0.0)),
    "chirp": (("bias", "bias_m", "position", None), ("amplitude", "amplitude_m", "amplitude", None),
              ("f0_hz", "f0_hz", "frequency", None), ("f1_hz", "f1_hz", "frequency", None),
              ("duration_s", "duration_s", "period", None), ("t0_s", "t0_s", "time", 0.0)),
    "constant": (("value", "value_m", "position", None),),
    "steps": (("levels_v", "levels_v", "levels", None), ("period_s", "period_s", "period", None)),
}
MAX_REFERENCE_HZ = 0.5 * LOOP_HZ  # above the loop's Nyquist rate a reference is aliased


def _unit(unit: str) -> tuple[str, float]:
    """Suffix and scale to axis units of a position key on an axis in ``unit``: m as m, rad
    in degrees."""
    return ("_m", 1.0) if unit == "m" else ("_deg", math.pi / 180.0)


def reference_keys(unit: str, kind: str, prefix: str) -> dict[str, Key]:
    """The ``<prefix>.kind`` and field keys of a reference kind on an axis in ``unit``."""
    suffix, _ = _unit(unit)
    out = {f"{prefix}.kind": Key(f"{prefix}.kind", kind, "-", f"one of {sorted(REFERENCE_FIELDS)}")}
    for base, _, what, default in REFERENCE_FIELDS.get(kind, ()):
        key = f"{prefix}.{base}{suffix}" if what in ("position", "amplitude") else f"{prefix}.{base}"
        unit_ = {"position": suffix[1:], "amplitude": suffix[1:], "frequency": "Hz", "time": "s",
                 "period": "s", "levels": "V"}[what]
        out[key] = Key(key, default, unit_, "required" if default is None else "optional")
    return out


def format_position(unit: str, value: float) -> str:
    """A position on an axis in ``unit`` as messages show it (m, or rad in degrees)."""
    return f"{value:.4g} m" if unit == "m" else f"{math.degrees(value):.2f} deg"


def check_kind(kind: Any, where: str) -> None:
    if kind not in REFERENCE_FIELDS:
        raise ValueError(f"{where} = {kind!r}: must be one of {sorted(REFERENCE_FIELDS)}"
                         f"{nearest(str(kind), REFERENCE_FIELDS)}")


def make_reference(unit: str, spec: Mapping[str, Any], where: str = "reference",
                   duration_s: float = math.inf):
    """A reference object (axis units) from a ``[reference]`` table on an axis in ``unit``
    ("m" or "rad"), every field checked."""
    kind = spec.get("kind")
    check_kind(kind, f"{where}.kind")
    suffix, scale = _unit(unit)
    valid = reference_keys(unit, kind, where)
    for k in spec:
        if f"{where}.{k}" not in valid:
            raise ValueError(f"{where}.{k}: not a field of a {kind!r} reference"
                             f"{nearest(f'{where}.{k}', valid)}")
    kwargs: dict[str, Any] = {}
    for base, attr, what, default in REFERENCE_FIELDS[kind]:
        key = base + suffix if what in ("position", "amplitude") else base
        w = f"{where}.{key}"
        if key not in spec:
            if default is None:
                raise ValueError(f"{w}: missing (a {kind!r} reference needs "
                                 f"{', '.join(k.rsplit('.', 1)[1] for k, v in valid.items() if v.doc == 'required')})")
            kwargs[attr] = default
            continue
        value = spec[key]
        if what == "levels":
            if not isinstance(value, list) or not value:
                raise ValueError(f"{w} = {value!r}: must be a non-empty list of voltages")
            kwargs[attr] = tuple(check_type(v, 0.0, f"{w}[{i}]", "V") for i, v in enumerate(value))
            continue
        unit_ = valid[w].unit
        x = check_type(value, 0.0, w, unit_)
        if not math.isfinite(x):
            raise ValueError(f"{w} = {value!r}: must be finite")
        if what == "amplitude" and x < 0:
            raise ValueError(f"{w} = {value!r}: must be >= 0 {unit_}")
        if what == "frequency" and not 0 < x <= MAX_REFERENCE_HZ:
            raise ValueError(f"{w} = {value!r}: must be > 0 and <= {MAX_REFERENCE_HZ:g} Hz")
        if what == "period" and not x > 0:
            raise ValueError(f"{w} = {value!r}: must be > 0 s")
        if what == "time" and not 0 <= x < duration_s:
            raise ValueError(f"{w} = {value!r}: must lie in the run, [0, {duration_s:g}) s")
        kwargs[attr] = x * scale if what in ("position", "amplitude") else x
    cls = {"sine": references.Sine, "chirp": references.Chirp, "constant": references.Constant,
           "steps": references.Steps}[kind]
    return cls(**kwargs)
