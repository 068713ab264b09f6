"""The sweep specification (§4.3.1-4.3.2, App. A.4): a sweep file parsed, checked and expanded.

A sweep file (TOML) names the controllers with the parameter grids to vary, the experiments and
the operating points::

    name = "pid-kp"
    seed = 0
    experiments = ["sine", "impedance"]      # registry names, or "package.module:function"
    operating_points = [0, 1]                # indices / names, or "all"

    [experiment.sine]                        # settings of one experiment (optional)
    duration_s = 10.0

    [[controllers]]
    name = "pid"
    [controllers.grid]                       # the cartesian product of these lists
    kp_n_per_m = [2000.0, 4000.0, 8000.0]
    [controllers.fixed]                      # the same for every run of this controller
    kd_ns_per_m = 80.0

Everything is checked before the first run; the file expands to one :class:`RunSpec` per run.

**The identity of a sweep** is its name and ``Sweep.spec_sha256``, a hash of the runs it
expands to (each run's controller, parameters, dominant parameter, experiment and settings,
operating point, repeat and seed). Two files are the same sweep when they expand to the same
runs under the same name, however they are written: key order, comments, the order of grid
values or of ``[[controllers]]`` entries, ``operating_points = "all"`` or the list of all ten,
names or indices of operating points. What does not change a run's row is not part of it: the
executor (``--workers``, ``--scheduler``), ``--retry-failed``, the flush interval, the file's
path, the package version (each row records its own). Anything else (a grid value added or
removed, another seed, an experiment setting) makes another sweep. The result store
(:mod:`pneuarm.study.sweep_store`) keeps one sweep per folder by this identity.
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from pneuarm.experiments.operating_points import OPERATING_POINTS, operating_point
from pneuarm.params import nearest, read_toml

_TOP_KEYS = {"name", "seed", "repeats", "experiments", "operating_points", "experiment",
             "controllers"}
_CONTROLLER_KEYS = {"name", "grid", "fixed", "dominant"}


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: a controller configuration, an experiment, an operating point."""

    run_id: str
    config_id: str  # same for the runs of one configuration across experiments (joins metrics)
    sweep: str
    controller: str
    params: tuple[tuple[str, Any], ...]  # controller overrides, sorted
    dominant: str
    experiment: str
    experiment_params: tuple[tuple[str, Any], ...]
    operating_point: int
    repeat: int
    seed: int

    def overrides(self) -> dict[str, Any]:
        """Flat overrides for ``run_experiment`` (a bare key is a controller parameter)."""
        out = {_param_key(k): v for k, v in self.params}
        out.update({f"experiment.{k}": v for k, v in self.experiment_params})
        return out


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: its name, the list of runs and where it was read from."""

    name: str
    seed: int
    runs: tuple[RunSpec, ...]
    source: str | None = None  # the sweep file (None: parsed from a mapping)

    @cached_property
    def spec_sha256(self) -> str:
        """The hash of the runs this sweep expands to, in run_id order (see the module docstring)."""
        return _digest(sorted((asdict(r) for r in self.runs), key=lambda r: r["run_id"]))

    def describe(self) -> str:
        """``'name' (spec 1a2b3c4d, from FILE)``: the sweep as error messages name it."""
        where = f", from {self.source}" if self.source else ""
        return f"{self.name!r} (spec {self.spec_sha256[:8]}{where})"


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _as_list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} = {value!r}: must be a non-empty list")
    return value


def _as_table(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where} = {value!r}: must be a table")
    return dict(value)


def _registered_dominant(controller: str, grid: Mapping[str, Any]) -> str:
    """The controller class's dominant tuning parameter if the grid varies it, else the first."""
    from pneuarm.control.base import registry

    cls = registry().get(controller)
    if cls is not None and cls.dominant in grid:
        return cls.dominant
    return next(iter(grid), "")


def _param_key(key: str) -> str:
    """A grid/fixed key in the one grammar: a bare name is a controller parameter."""
    return key if "." in key else f"controller.{key}"


def _check_experiments(names: list[Any], settings: Mapping[str, Any]) -> dict[str, Any]:
    """Experiment name -> its Params class (None for a ``module:function``), all resolvable."""
    from pneuarm.experiments.registry import experiments

    reg = experiments()
    out: dict[str, Any] = {}
    for i, name in enumerate(names):
        if not isinstance(name, str):
            raise ValueError(f"experiments[{i}] = {name!r}: must be a string")
        if ":" in name:
            fn = resolve_experiment(name)
            if not callable(fn):
                raise ValueError(f"experiments[{i}] = {name!r}: is not a function")
            out[name] = None
        elif name in reg:
            out[name] = reg[name].Params
        else:
            raise ValueError(f"experiments[{i}] = {name!r}: unknown experiment{nearest(name, reg)}; "
                             f"known: {', '.join(sorted(reg))} (or package.module:function)")
    for name, table in settings.items():
        if name not in out:
            raise ValueError(f"[experiment.{name}] is not among experiments = {list(out)}"
                             f"{nearest(name, out)}")
        _as_table(table, f"experiment.{name}")
        if out[name] is not None:
            out[name]().with_overrides(dict(table), prefix=f"experiment.{name}")
    return out


def _check_controller(i: int, c: Any, exp_classes: Mapping[str, Any]) -> None:
    """One [[controllers]] entry: its name, keys, grid and fixed values, every combination."""
    from pneuarm.params import SensorParams, TestbedParams
    from pneuarm.scenarios.overrides import controller_class, split_experiment_overrides

    where = f"controllers[{i}]"
    c = _as_table(c, where)
    if "name" not in c or not isinstance(c["name"], str):
        raise ValueError(f"{where}.name: missing or not a string (each [[controllers]] needs a name)")
    for key in c:
        if key not in _CONTROLLER_KEYS:
            raise ValueError(f"{where}.{key}: unknown key{nearest(key, _CONTROLLER_KEYS)}; "
                             f"known: {', '.join(sorted(_CONTROLLER_KEYS))}")
    grid = _as_table(c.get("grid", {}), f"{where}.grid")
    fixed = _as_table(c.get("fixed", {}), f"{where}.fixed")
    for key, values in grid.items():
        _as_list(values, f"{where}.grid.{key}")
    overlap = set(grid) & set(fixed)
    if overlap:
        raise ValueError(f"{where}: {sorted(overlap)} both in grid and fixed")
    if "dominant" in c and (not isinstance(c["dominant"], str) or c["dominant"] not in {*grid, *fixed}):
        raise ValueError(f"{where}.dominant = {c['dominant']!r}: must name a grid or fixed parameter"
                         f"{nearest(str(c['dominant']), [*grid, *fixed])}")
    registered = [e for e, cls in exp_classes.items() if cls is not None]
    if not registered:  # module:function experiments own their controller names and parameters
        return
    controller_class(c["name"], f"{where}.name")
    keys = sorted(grid)
    for combo in itertools.product(*(grid[k] for k in keys)):
        values = {**fixed, **dict(zip(keys, combo))}
        overrides = {_param_key(k): v for k, v in values.items()}
        for exp in registered:
            try:
                scopes = split_experiment_overrides(overrides, c["name"], exp_classes[exp]())
                controller_class(c["name"], "controller").Params().with_overrides(
                    scopes["controller"], prefix="controller")
                TestbedParams().with_overrides(scopes["plant"], prefix="plant")
                SensorParams().with_overrides(scopes["sensors"], prefix="sensors")
            except ValueError as exc:
                raise ValueError(f"{where} ({c['name']}): {exc}") from None


def parse_sweep(doc: Mapping[str, Any], default_name: str = "sweep") -> Sweep:
    """Expand a sweep description (the TOML document as a mapping) into runs.

    Everything is checked first: keys, experiment and controller names, every parameter
    of every combination (names, types, ranges), operating points, so that a bad file fails
    before the first run (``ValueError`` naming the key and the value).
    """
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        first = sorted(unknown)[0]
        raise ValueError(f"unknown sweep keys {sorted(unknown)}{nearest(first, _TOP_KEYS)}; "
                         f"known: {', '.join(sorted(_TOP_KEYS))}")
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ValueError(f"name = {name!r}: must be a non-empty string")
    seed = doc.get("seed", 0)
    repeats = doc.get("repeats", 1)
    for key, value in (("seed", seed), ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (key == "repeats"):
            raise ValueError(f"{key} = {value!r}: must be an integer >= {int(key == 'repeats')}")
    experiments_ = _as_list(doc.get("experiments"), "experiments")
    exp_settings = _as_table(doc.get("experiment", {}), "experiment")
    exp_classes = _check_experiments(experiments_, exp_settings)
    ops = doc.get("operating_points", "all")
    if ops == "all":
        ops = [op.index for op in OPERATING_POINTS]
    ops = _as_list(ops, "operating_points")
    for i, k in enumerate(ops):
        if isinstance(k, bool) or not isinstance(k, int | str):
            raise ValueError(f"operating_points[{i}] = {k!r}: must be an index or a name")
    ops = [operating_point(k).index for k in ops]
    controllers = _as_list(doc.get("controllers"), "controllers")
    for i, c in enumerate(controllers):
        _check_controller(i, c, exp_classes)
    runs: list[RunSpec] = []
    for c in controllers:
        grid = c.get("grid", {})
        fixed = c.get("fixed", {})
        dominant = str(c.get("dominant") or _registered_dominant(c["name"], grid))
        keys = sorted(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            params = tuple(sorted({**fixed, **dict(zip(keys, combo))}.items()))
            for op, repeat in itertools.product(ops, range(repeats)):
                config = dict(controller=c["name"], params=params, op=op, repeat=repeat)
                config_id = _digest(config)[:16]
                for exp in experiments_:
                    exp_params = tuple(sorted(exp_settings.get(exp, {}).items()))
                    key = dict(config, experiment=exp, experiment_params=exp_params, seed=seed)
                    run_id = _digest(key)[:16]
                    run_seed = int(_digest([seed, config_id, exp])[:8], 16)
                    runs.append(RunSpec(run_id, config_id, name, c["name"], params, dominant,
                                        exp, exp_params, op, repeat, run_seed))
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise ValueError("the sweep lists the same run twice (duplicate grid values?)")
    return Sweep(name, seed, tuple(runs))


def load_sweep(path: str | Path) -> Sweep:
    """Read, check and expand a sweep TOML file (errors name the file and the key)."""
    path = Path(path)
    doc = read_toml(path, "sweep file")
    try:
        sweep = parse_sweep(doc, default_name=path.stem)
    except ValueError as exc:
        raise ValueError(f"sweep file {str(path)!r}: {exc}") from None
    return Sweep(sweep.name, sweep.seed, sweep.runs, str(path))




def resolve_experiment(name: str) -> Callable[..., Any]:
    """``fn(controller, overrides, operating_point, seed) -> metrics`` for an experiment name.

    A registry name (``sine``) runs ``run_experiment``; ``package.module:function`` imports a
    function with that signature returning a mapping of metrics (or a ``Result``).
    """
    if ":" in name:
        module, _, attr = name.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"cannot import experiment function {name!r}: {exc}") from exc
    from pneuarm.experiments.registry import experiments, run_experiment

    if name not in experiments():
        raise ValueError(f"unknown experiment {name!r}; known: {sorted(experiments())}")

    def fn(controller: str, overrides: dict[str, Any], op: int, seed: int):
        return run_experiment(name, controller, overrides, op, None, seed)

    return fn
