"""A user's robot's scenario part: ``[plant] name = "custom"`` (``pneuarm.plants.scenario``).

``plant.model`` and ``plant.actuators`` name the MJCF and the actuator table
(``docs/your_robot.md``), relative to the scenario file; one ``[joints.<axis>]`` table per
cylinder of the table, as on the arm (degrees on a hinge, metres on a slide joint), with the
joint's start pose (``start_deg`` / ``start_m``; default: its reference at t = 0); pushes
act at the table's ``[links]``, and so do strikes (``[[impacts]]``: the model gets the
compliant hand, ``pneuarm.plants.hand``). ``plant.preset`` ("hardware": ``HARDWARE_PRESET["custom"]``
in ``pneuarm.params``), ``plant.actuator.<path>`` (over every cylinder) and
``plant.timing.<p>`` put the realism layer on the robot (``pneuarm.plants.custom.robot.on_rig``
gives the precedence). Its metrics: tracking per axis outside the pushes, and each push's
deflection against the stiffness bound (:func:`push_deflections`).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pneuarm.hinge_units import from_axis
from pneuarm.params import (
    PRESETS,
    ActuatorParams,
    ParamSet,
    SensorParams,
    TimingParams,
    apply_preset,
    flat_keys,
    param,
)
from pneuarm.plants.custom.plant import CustomPlant
from pneuarm.plants.custom.report import RobotWarning, scenario_advice
from pneuarm.plants.custom.robot import Robot, load_robot, on_rig, show_position
from pneuarm.plants.scenario import (
    JointOptions,
    PlantRun,
    PlantScenario,
    ScenarioAxis,
    joint_adapter,
    register_plant,
    tracking_windows,
)

BASELINE_S = 1.0  # a push's deflection is measured against the mean error over the second before it


_SOURCES = {"model": "a MuJoCo MJCF file", "actuators": "its actuator table, TOML (docs/your_robot.md)"}
# the cylinder's geometry stays the actuator table's: the geometry check (the stroke's joint
# range) and the seal friction's bore scaling read it there
GEOMETRY_KEYS = ("bore_m", "rod_m", "stroke_m")


@dataclass(frozen=True)
class RobotFiles(ParamSet):
    """A custom scenario's ``[plant]`` table: the robot's two files, the preset, the actuator
    values over every cylinder and the output timing."""

    _name: ClassVar[str] = "plant"
    model: str = param("", "-", "a MuJoCo MJCF file (relative to the scenario file)", required=True)
    actuators: str = param("", "-", "its actuator table, TOML (docs/your_robot.md)", required=True)
    preset: str = param("ideal", "-", "named configuration: 'ideal' (the thesis's simulation) or 'hardware' (HARDWARE_PRESET['custom'] in pneuarm/params.py on every cylinder and the sensors); the actuator table's own values and the keys set beside it win", choices=PRESETS)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)  # plant.actuator.<path>: every cylinder
    timing: TimingParams = field(default_factory=TimingParams)


@dataclass(frozen=True)
class HingeOptions(JointOptions):
    """A hinge joint's own keys (``joints.<axis>.<key>``): the joint adapter's and its start."""

    start_deg: float = param(math.nan, "deg", "where the joint starts, at rest with the chambers holding it, inside its stroke's range (not given: its reference at t = 0; a reference elsewhere at t = 0 is a step there)")

    @property
    def start(self) -> float:
        """The start in the axis's unit (rad; NaN: not given)."""
        return math.radians(self.start_deg)


@dataclass(frozen=True)
class SlideOptions(JointOptions):
    """A slide joint's own keys (``joints.<axis>.<key>``): the joint adapter's and its start."""

    start_m: float = param(math.nan, "m", "where the joint starts, at rest with the chambers holding it, inside its stroke's range (not given: its reference at t = 0; a reference elsewhere at t = 0 is a step there)")

    @property
    def start(self) -> float:
        """The start in the axis's unit (m; NaN: not given)."""
        return self.start_m


_ROBOTS: dict[tuple, Robot] = {}


def cached_robot(model: str, actuators: str) -> Robot:
    """``load_robot``, once per pair of files as they are now (a scenario asks several times)."""
    key = (model, actuators, *(Path(f).stat().st_mtime_ns if Path(f).is_file() else 0
                               for f in (model, actuators)))
    if key not in _ROBOTS:
        _ROBOTS[key] = load_robot(model, actuators)
    return _ROBOTS[key]


class CustomScenario(PlantScenario):
    """Any MJCF robot with an actuator table (``pneuarm.plants.custom``) in a scenario."""

    name = "custom"
    summary = "a user's robot: any MJCF with an actuator table (docs/your_robot.md)"
    example = "pendulum-lift"
    capabilities = frozenset({"links", "hand"})  # the hand: added to the model with strikes
    lists_params = False  # its parameters are its files' (pneuarm robot MODEL TABLE)
    # every sensor option acts on a robot (pneuarm.plants.custom.readout) but the force
    # sensor's: a robot has no load cell; each cylinder's geometry is its table's
    unused = {"sensors.force_noise_n": "a custom robot has no force sensor (the testbed's load cell)",
              **{f"plant.actuator.cylinder.{k}": f"a cylinder's geometry is its actuator table's "
                 f"(cylinders.<name>.actuator.cylinder.{k}), where the geometry check reads it"
                 for k in GEOMETRY_KEYS}}

    def default_params(self) -> RobotFiles:
        return RobotFiles()

    def resolve_paths(self, table: dict[str, Any], base: Path) -> None:
        for key in ("model", "actuators"):
            if isinstance(table.get(key), str) and not Path(table[key]).is_absolute():
                table[key] = os.path.normpath(base / table[key])

    def load(self, table: Mapping[str, Any], sensors: Mapping[str, Any]) -> tuple[Robot, SensorParams]:
        """The robot on its rig (``on_rig``: the preset's actuator values under its table's,
        ``plant.actuator`` over both, ``plant.timing``) and its sensors (the preset's under
        ``[sensors]``), every key checked by name."""
        table = dict(table)
        for name in ("model", "actuators"):
            if name not in table:
                raise ValueError(f"plant.{name}: missing ({_SOURCES[name]})")
        own = table.get("actuator", {})
        for key in flat_keys(own) if isinstance(own, Mapping) else ():
            why = self.unused.get(f"plant.actuator.{key}")
            if why:
                raise ValueError(f"plant.actuator.{key}: not a key of a custom scenario ({why})")
        plant_table, sensors_table = apply_preset("custom", table, dict(sensors))
        opts = RobotFiles().with_overrides(plant_table, prefix="plant")
        preset, _ = apply_preset("custom", {"preset": opts.preset}, {})
        robot = on_rig(cached_robot(opts.model, opts.actuators), opts.timing,
                       flat_keys(preset.get("actuator", {})), own)
        return robot, SensorParams().with_overrides(sensors_table, prefix="sensors")

    def axes(self, robot: Robot) -> tuple[ScenarioAxis, ...]:
        return tuple(ScenarioAxis(c.name, f"joints.{c.name}.", unit, *c.range, c.actuator,
                                  HingeOptions() if unit == "rad" else SlideOptions(), joint_space=True)
                     for c, unit in zip(robot.cylinders, robot.units))

    def links(self, robot: Robot) -> tuple[str, ...]:
        return tuple(robot.links)

    def check_axis(self, robot: Robot, axis: ScenarioAxis, options: HingeOptions | SlideOptions,
                   voltage: bool) -> None:
        """The start pose, if given, inside the stroke's range."""
        start = options.start
        if not math.isnan(start) and not axis.lo <= start <= axis.hi:
            key, value = (("start_deg", options.start_deg) if axis.unit == "rad" else ("start_m", options.start_m))
            raise ValueError(f"{axis.prefix}{key} = {value!r}: outside the {axis.name} range "
                             f"[{show_position(axis.unit, axis.lo)}, {show_position(axis.unit, axis.hi)}]")

    def build(self, scn: Any) -> PlantRun:
        strikes = any(type(ev).requires == "hand" for ev in scn.events)  # pneuarm.sim.events.Impact
        plant = CustomPlant(scn.plant_params, scn.sensors, strikes=strikes)
        axes = [scn.axes[a] for a in plant.robot.axes]
        starts = [ax.options.start for ax in axes]
        x0 = None if all(math.isnan(s) for s in starts) else [
            float(ax.reference(0.0)) if math.isnan(s) else s for ax, s in zip(axes, starts)]
        for line in scenario_advice(plant, {a: (ax.controller, from_axis(ax.controller_params, ax.axis.rotary))
                                            for a, ax in zip(plant.robot.axes, axes)}):
            warnings.warn(f"{scn.name}: {line}", RobotWarning, stacklevel=2)
        return PlantRun(plant, tuple(joint_adapter(ax.options) for ax in axes), x0)

    def metrics(self, trace: Any, plant: CustomPlant, axes: Mapping[str, Any]) -> dict[str, Any]:
        """Tracking per axis (deg or mm) outside the pushes, and each push's deflection against
        the stiffness bound (``push_deflections``; rad or m, N m or N)."""
        free, disturbed = tracking_windows(trace)
        joints = {}
        for j, (a, unit) in enumerate(zip(trace.axes, plant.robot.units)):
            scale, shown = (180 / math.pi, "deg") if unit == "rad" else (1e3, "mm")
            err = scale * (trace[a] - trace[a + "_ref"])
            joints[a] = {f"rmse_{shown}": float(np.sqrt(np.mean(err[free] ** 2))),
                         f"max_abs_error_{shown}": float(np.max(np.abs(err[free]))),
                         f"max_deflection_{shown}": float(np.max(np.abs(err[disturbed]))) if disturbed.any() else 0.0,
                         "controller": trace.controllers[j]}
        if not all(math.isfinite(next(iter(v.values()))) for v in joints.values()):
            raise ValueError("non-finite tracking error")
        mpc = [m for m in trace.run_metrics if "mpc_steps" in m]
        return {"robot": plant.robot.name, "joints": joints, "pushes": push_deflections(trace, plant),
                "max_push_n": float(np.max(trace["push_n"])),
                **({"max_contact_force_n": float(np.max(trace["contact_n"]))} if "contact_n" in trace.data else {}),
                "mpc": dict(infeasible_steps=int(sum(m["mpc_infeasible_steps"] for m in mpc)),
                            fallback_steps=int(sum(m["mpc_fallback_steps"] for m in mpc)))}


def _pushes(events) -> list:
    """The pushes among a run's events: forces at a link (``link``, ``force_n``)."""
    return [e for e in events if hasattr(e, "link") and hasattr(e, "force_n")]


def _overlaps(push: Any, windows: list[tuple[str, float, float]]) -> str:
    """Which other disturbances overlap ``push``'s baseline second or its hold (``""``: none)."""
    t1 = push.start_s + push.duration_s - push.ramp_s
    spans = {"baseline": (push.start_s - BASELINE_S, push.start_s),
             "hold": (0.5 * (push.start_s + push.ramp_s + t1), t1)}
    found = [f"its {what} [{a:g}, {b:g}) s overlaps {name} [{c:g}, {d:g}) s"
             for what, (a, b) in spans.items() for name, c, d in windows if c < b and a < d]
    return "; ".join(found)


def push_deflections(trace: Any, plant: CustomPlant) -> list[dict[str, Any]]:
    """Per push (``trace.events``): the axis loads J^T F it applies, the deflection it causes
    and the stiffness bound's prediction (load / K_max), per axis.

    The deflection is the mean tracking error over the second half of the push's plateau less
    the mean error over the second before the push; J^T F is taken at the mean configuration
    of that half (``plant.push_torques``). An axis the push does not load (|J^T F| <= 1e-9
    |F| in N m or N: the site moves with no controlled joint, or the force is across its
    motion) is ``applicable: false``, with no prediction and no stiffness. A push whose
    baseline second or hold overlaps another disturbance (``flag``, naming it) is not
    measured: its deflections and stiffnesses are None.
    """
    t, out = trace["t"], []
    pushes = _pushes(trace.events)
    names = {id(p): f"pushes.{k}" for k, p in enumerate(pushes)}
    for push in pushes:
        t1 = push.start_s + push.duration_s - push.ramp_s
        hold = (t >= 0.5 * (push.start_s + push.ramp_s + t1)) & (t < t1)
        before = (t >= push.start_s - BASELINE_S) & (t < push.start_s)
        if not hold.any() or not before.any():
            continue
        others = [(names.get(id(e), type(e).__name__), *e.window()) for e in trace.events
                  if e is not push and hasattr(e, "window")]
        flag = _overlaps(push, others)
        q = np.array([np.mean(trace[a][hold]) for a in trace.axes])
        force = np.asarray(push.force_n, float)
        loads = plant.push_torques(push.link, force, q)
        row: dict[str, Any] = {"link": push.link, "start_s": push.start_s, "force_n": list(push.force_n),
                               "axes": {}}
        if flag:
            row["flag"] = flag + ": deflection and stiffness not measured"
        for j, a in enumerate(trace.axes):
            err = trace[a] - trace[a + "_ref"]
            deflection = None if flag else float(np.mean(err[hold]) - np.mean(err[before]))
            k_max = float(np.mean(trace[a + "_k_max"][hold]))
            k_max = k_max if math.isfinite(k_max) else None  # a controller without a bound
            applicable = abs(float(loads[j])) > 1e-9 * float(np.linalg.norm(force))
            row["axes"][a] = dict(load=float(loads[j]), deflection=deflection, k_max=k_max,
                                  predicted=float(loads[j] / k_max) if k_max and applicable else None,
                                  stiffness=float(loads[j] / deflection) if deflection and applicable else None,
                                  applicable=applicable)
        out.append(row)
    return out


register_plant(CustomScenario())
