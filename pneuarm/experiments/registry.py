"""The experiment registry and ``run_experiment``, the one entry point the CLI and sweeps use."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneuarm.experiments.base import Result, Setup, split_overrides
from pneuarm.experiments.operating_points import (
    DEFAULT_OPERATING_POINT,
    OperatingPoint,
)
from pneuarm.experiments.operating_points import operating_point as lookup_operating_point
from pneuarm.params import ParamSet, SensorParams, TestbedParams


@dataclass(frozen=True)
class Experiment:
    """A registered benchmark test."""

    name: str
    Params: type[ParamSet]
    run: Callable[[Setup, ParamSet], Result]
    metric_keys: tuple[str, ...]
    summary: str


_EXPERIMENTS: dict[str, Experiment] = {}


def register_experiment(name: str, Params: type[ParamSet], metric_keys: tuple[str, ...]):
    """Decorator registering ``run(setup, params) -> Result`` as experiment ``name``."""

    def deco(fn: Callable[[Setup, ParamSet], Result]) -> Callable[[Setup, ParamSet], Result]:
        if name in _EXPERIMENTS:
            raise ValueError(f"experiment {name!r} registered twice")
        summary = (fn.__doc__ or "").strip().splitlines()[0] if fn.__doc__ else ""
        _EXPERIMENTS[name] = Experiment(name, Params, fn, tuple(metric_keys), summary)
        return fn

    return deco


def experiments() -> dict[str, Experiment]:
    """Name -> experiment for every registered experiment."""
    from pneuarm.experiments import bandwidth, impedance, release, sine  # noqa: F401

    return dict(_EXPERIMENTS)


def run_experiment(name: str, controller_name: str, overrides: dict[str, Any] | None = None,
                   operating_point: int | str | OperatingPoint = DEFAULT_OPERATING_POINT,
                   out_dir: str | Path | None = None, seed: int = 0) -> Result:
    """Run one benchmark test of one controller at one operating point.

    Parameters
    ----------
    name : ``bandwidth``, ``sine``, ``impedance`` or ``release``.
    controller_name : a registered controller (``pneuarm controllers``).
    overrides : flat dotted settings: ``controller.<field>`` (or a bare field name),
        ``experiment.<field>``, ``testbed.<field>[.<field>...]``, ``sensors.<field>``.
    operating_point : index 0-9 or name of one of the ten operating points.
    out_dir : if given, ``metrics.json`` (and ``response.npz``) are written there.
    seed : seeds the sensor noise.
    """
    reg = experiments()
    if name not in reg:
        raise ValueError(f"unknown experiment {name!r}; known: {sorted(reg)}")
    exp = reg[name]
    scopes = split_overrides(overrides)
    params = exp.Params().with_overrides(scopes["experiment"], prefix="experiment")
    setup = Setup(
        controller_name=controller_name,
        controller_overrides=scopes["controller"],
        testbed=TestbedParams().with_overrides(scopes["testbed"]),
        sensors=SensorParams().with_overrides(scopes["sensors"]),
        operating_point=lookup_operating_point(operating_point),
        seed=int(seed),
    )
    setup.controller()  # validate the controller name and overrides before simulating
    result = exp.run(setup, params)
    missing = [k for k in exp.metric_keys if k not in result.metrics]
    if missing:
        raise RuntimeError(f"experiment {name!r} did not produce metrics {missing}")
    if out_dir is not None:
        result.write(out_dir)
    return result
