"""What every experiment shares: its setup (controller, plant, operating point), its result.

An experiment is one file: a frozen ``ParamSet`` of its settings and a function
``run(setup, params) -> Result`` registered with ``@register_experiment`` (below); the
registry (registry.py) finds every module of the package.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.control.base import Controller, make_controller
from pneuarm.experiments.operating_points import OperatingPoint
from pneuarm.params import ParamSet, SensorParams, TestbedParams
from pneuarm.signals import split_timings


def package_version() -> str:
    """Installed version of pneuarm (``"unknown"`` when run from a bare checkout)."""
    try:
        return version("pneuarm")
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class Setup:
    """The configuration an experiment runs: which controller, which plant, where, which seed."""

    controller_name: str
    controller_overrides: dict[str, Any]
    testbed: TestbedParams
    sensors: SensorParams
    operating_point: OperatingPoint
    seed: int

    def controller(self) -> Controller:
        """A fresh controller instance (one per simulated trial)."""
        return make_controller(self.controller_name, self.controller_overrides)

    def plant(self):
        """A fresh 1-DoF testbed with this setup's parameters."""
        from pneuarm.plants.testbed.plant import Testbed

        return Testbed(self.testbed, self.sensors)

    def range_m(self) -> tuple[float, float]:
        """Usable position range of the plant (x_min, x_max)."""
        from pneuarm.plants.testbed.plant import RANGE_MARGIN_M

        stroke = self.testbed.actuator.cylinder.stroke_m
        return RANGE_MARGIN_M, stroke - RANGE_MARGIN_M

    def bias_amplitude_m(self, amplitude_scale: float = 1.0) -> tuple[float, float]:
        """The operating point's bias and (scaled) amplitude, m."""
        lo, hi = self.range_m()
        op = self.operating_point
        return op.bias(lo, hi), amplitude_scale * op.amplitude(lo, hi)


@dataclass
class Result:
    """What an experiment returns; ``metrics`` are the scalars a sweep tabulates."""

    experiment: str
    controller: str
    operating_point: int
    seed: int
    metrics: dict[str, float | int | bool]
    params: dict[str, Any]  # the experiment's settings
    controller_params: dict[str, Any]
    traces: list[Any] = field(default_factory=list, repr=False)  # pneuarm.sim Trace per trial
    response: Any = field(default=None, repr=False)  # FrequencyResponse where there is one

    def write(self, out_dir: str | Path) -> Path:
        """Write ``metrics.json`` (and ``response.npz`` for frequency-domain tests); the
        metrics' wall-clock measurements (``pneuarm.signals.is_timing``) go to ``timings.json``,
        so that two identical runs write ``metrics.json`` byte for byte the same."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        metrics, timings = split_timings(_jsonable(self.metrics))
        doc = dict(experiment=self.experiment, controller=self.controller,
                   operating_point=self.operating_point, seed=self.seed,
                   version=package_version(), metrics=metrics,
                   params=_jsonable(self.params), controller_params=_jsonable(self.controller_params))
        path = out / "metrics.json"
        path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
        (out / "timings.json").write_text(json.dumps(timings, indent=2, sort_keys=True) + "\n")
        if self.response is not None:
            r = self.response
            np.savez(out / "response.npz", f_hz=r.f_hz, h=r.h, coherence=r.coherence,
                     weight=r.weight)
        return path


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def params_dict(p: ParamSet) -> dict[str, Any]:
    """Flat name -> value of a parameter set (nested sets dotted)."""
    return {name: value for name, value, _, _ in p.rows()}


def make_result(name: str, setup: Setup, params: ParamSet, metrics: dict[str, Any],
                traces: list[Any] | None = None, response: Any = None) -> Result:
    """Assemble a ``Result``; controller run counters of the last trial join the metrics."""
    traces = traces or []
    metrics = dict(metrics)
    if traces:
        for k, v in traces[-1].run_metrics[0].items():
            if isinstance(v, int | float) and k not in metrics:
                metrics[k] = v
    return Result(experiment=name, controller=setup.controller_name,
                  operating_point=setup.operating_point.index, seed=setup.seed, metrics=metrics,
                  params=params_dict(params), controller_params=params_dict(setup.controller().params),
                  traces=traces, response=response)


@dataclass(frozen=True)
class Experiment:
    """A registered benchmark test."""

    name: str
    Params: type[ParamSet]
    run: Callable[[Setup, ParamSet], Result]
    metric_keys: tuple[str, ...]
    summary: str
    controller_output: str = "position"  # "voltage": the experiment drives the valve (open-loop)


REGISTERED: dict[str, Experiment] = {}  # name -> experiment, filled as modules import


def register_experiment(name: str, Params: type[ParamSet], metric_keys: tuple[str, ...],
                        controller_output: str = "position"):
    """Decorator registering ``run(setup, params) -> Result`` as experiment ``name``;
    ``controller_output = "voltage"`` for a test that drives the valve itself."""

    def deco(fn: Callable[[Setup, ParamSet], Result]) -> Callable[[Setup, ParamSet], Result]:
        if name in REGISTERED:
            raise ValueError(f"experiment {name!r} registered twice")
        summary = (fn.__doc__ or "").strip().splitlines()[0] if fn.__doc__ else ""
        REGISTERED[name] = Experiment(name, Params, fn, tuple(metric_keys), summary, controller_output)
        return fn

    return deco
