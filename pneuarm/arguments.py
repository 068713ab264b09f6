"""Checks of the arguments of pneuarm's Python entry points (issue 26).

Each raises ``TypeError`` (wrong kind of value) or ``ValueError`` (right kind, outside what is
allowed) naming the argument and the value, before anything is built: an argument of the wrong
type must not end in an ``AttributeError`` from deep inside a dependency.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np


def _kinds(types: type | tuple[type, ...]) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return " or ".join(t.__name__ for t in types)


def instance(name: str, value: Any, types: type | tuple[type, ...], optional: bool = False) -> Any:
    """``value`` if it is an instance of ``types`` (or None when ``optional``), else TypeError
    (a bool is no number here, though Python's bool is an int)."""
    kinds = types if isinstance(types, tuple) else (types,)
    if value is None and optional:
        return value
    if isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds):
        return value
    allowed = _kinds(kinds) + (" or None" if optional else "")
    raise TypeError(f"{name} = {value!r}: must be a {allowed} (got {type(value).__name__})")


def text(name: str, value: Any, choices: Iterable[str] | None = None) -> str:
    """A string, optionally one of ``choices``."""
    instance(name, value, str)
    if choices is not None:
        choices = list(choices)
        if value not in choices:
            raise ValueError(f"{name} = {value!r}: must be one of {', '.join(choices)}")
    return value


def flag(name: str, value: Any) -> bool:
    """A bool (not 0/1, not a string)."""
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} = {value!r}: must be True or False (got {type(value).__name__})")
    return bool(value)


def number(name: str, value: Any, lo: float | None = None, hi: float | None = None, *,
           lo_open: bool = False, unit: str = "") -> float:
    """A finite real number (not a bool) within [lo, hi] (lo excluded with ``lo_open``)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} = {value!r}: must be a number{' (' + unit + ')' if unit else ''} "
                        f"(got {type(value).__name__})")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} = {value!r}: must be finite")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ValueError(f"{name} = {value!r}: must be {'>' if lo_open else '>='} {lo:g} {unit}".rstrip())
    if hi is not None and x > hi:
        raise ValueError(f"{name} = {value!r}: must be <= {hi:g} {unit}".rstrip())
    return x


def integer(name: str, value: Any, lo: int | None = None) -> int:
    """An integer (not a bool, not a float) >= ``lo``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} = {value!r}: must be an integer (got {type(value).__name__})")
    if lo is not None and value < lo:
        raise ValueError(f"{name} = {value!r}: must be >= {lo}")
    return int(value)


def seed(name: str, value: Any, random_state: bool = False) -> Any:
    """A seed: None or an integer >= 0 (with ``random_state``, also a numpy RandomState)."""
    if value is None or (random_state and isinstance(value, np.random.RandomState)):
        return value
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        kinds = "None, an integer >= 0" + (" or a numpy.random.RandomState" if random_state else "")
        raise TypeError(f"{name} = {value!r}: must be {kinds} (got {type(value).__name__})")
    if not 0 <= value < 2**32:
        raise ValueError(f"{name} = {value!r}: must be an integer in [0, 2**32)")
    return int(value)


def sequence(name: str, value: Any, item: Callable[[str, Any], Any], length: int | None = None) -> list:
    """A list or tuple (not a string, not a mapping) whose items pass ``item(name[k], v)``."""
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence | np.ndarray):
        raise TypeError(f"{name} = {value!r}: must be a list or tuple (got {type(value).__name__})")
    if length is not None and len(value) != length:
        raise ValueError(f"{name} = {value!r}: needs {length} values, got {len(value)}")
    return [item(f"{name}[{k}]", v) for k, v in enumerate(value)]


def of_type(types: type | tuple[type, ...]) -> Callable[[str, Any], Any]:
    """An item check for :func:`sequence`: each item an instance of ``types``."""
    return lambda name, value: instance(name, value, types)


def known_keywords(where: str, kwargs: Mapping[str, Any], known: Iterable[str]) -> None:
    """TypeError naming the first keyword of ``kwargs`` not in ``known`` (and the known ones)."""
    known = sorted(known)
    for key in kwargs:
        if key not in known:
            raise TypeError(f"{where}: unknown keyword argument {key!r} = {kwargs[key]!r}; "
                            f"known: {', '.join(known)}")


def vector(name: str, value: Any, length: int) -> np.ndarray:
    """``length`` finite numbers (a list, tuple or array; a single number when ``length`` is 1)."""
    if isinstance(value, np.ndarray) and value.shape == (length,) and value.dtype.kind in "fiu":
        items = value.tolist()  # the common case (an env's step): a few numbers, checked as floats
        if all(map(math.isfinite, items)):
            return np.array(items, np.float64)
    if isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool) and length == 1:
        value = [value]
    items = sequence(name, list(value) if isinstance(value, np.ndarray) else value,
                     lambda n, v: number(n, v), length=length)
    return np.asarray(items, np.float64)
