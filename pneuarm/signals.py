"""The signals that cross the plant/controller boundary, and the closed loop's output.

``PlantInfo`` is what a controller may know of the axis it drives, ``Measurement`` what it
reads each tick, ``Reference`` what it tracks; ``Trace`` is what ``pneuarm.sim.loop.run_loop``
returns for every plant (one column set per axis, named ``<axis>``, ``<axis>_ref``, ...).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from pneuarm.params import ActuatorParams


@dataclass(frozen=True)
class PlantInfo:
    """What a controller may know about the plant it is connected to (its design model)."""

    actuator: ActuatorParams
    moving_mass_kg: float
    x_min_m: float  # usable position range (piston/cart coordinate)
    x_max_m: float
    dt_s: float  # controller period
    gravity_n: float = 0.0  # constant load on the axis (0 on the horizontal testbed)
    # Position-dependent load stiffness K of x_ddot = (K x + F)/m (eq. 105's gravity stiffness
    # K(g, x) for an arm joint; > 0 destabilises). 0 on the testbed.
    stiffness_n_per_m: float = 0.0
    # |d stroke / d x| at the design point: 1 on a linear axis, the moment arm (m/rad) on a
    # joint. Converts the actuator's piston-unit figures (seal friction in N, N s/m; force and
    # position noise) to the axis's units: torque = F * this, joint viscosity = c_v * this^2.
    stroke_per_unit: float = 1.0


class Measurement(NamedTuple):
    """Sensor readings at a tick (possibly noisy/quantised); a NamedTuple: cheap at 1 kHz."""

    t: float
    x_m: float  # position (m; rad for an arm joint)
    p_a_pa: float  # cap-side chamber pressure (absolute)
    p_b_pa: float  # rod-side chamber pressure (absolute)
    f_interaction_n: float = 0.0  # force sensor (testbed stinger), 0 where there is none
    v_m_per_s: float = float("nan")  # only set where a velocity sensor exists (not on the testbed)
    # Actuator effort in the controller's own units where it is not the piston force of the
    # two pressures (an arm joint: torque from the pressures through the moment arm, less the
    # gravity torque the joint adapter feeds forward); NaN = use eq. 9 on p_a, p_b.
    f_n: float = float("nan")


# A compiled step's view of its axis (pneuarm.control.base.compiled_step): the Measurement's
# fields, the reference (r, r_dot, r_ddot) at the step's time, and the command it returns
# (the effort: N on a piston axis, N m on a joint), one float64 array per axis.
Y_T, Y_X, Y_PA, Y_PB, Y_FI, Y_V, Y_F, Y_R, Y_RD, Y_RDD, Y_CMD = range(11)
Y_SIZE = 11


class Reference(Protocol):
    """A position reference known in advance (the MPC sees it over its horizon)."""

    def __call__(self, t: np.ndarray | float) -> np.ndarray | float:
        """Position (m) at time(s) t."""
        ...

    def derivatives(self, t: float) -> tuple[float, float, float]:
        """(r, r_dot, r_ddot) at t."""
        ...


# Columns every axis gets in a Trace, as suffixes of the axis name ("" = the position itself):
# position (m or rad), reference, velocity, chamber pressures (Pa), valve command and spool
# (V), pressure force and its reference (N at the piston), the controller's command (plus
# feedforward; N or N m, or m^2 / V for area / voltage controllers), mass flows into the
# chambers (kg/s), piston stroke (m), the controller's stiffness bound (NaN if it has none).
AXIS_COLUMNS = ("", "_ref", "_dot", "_p_a", "_p_b", "_u", "_spool", "_f", "_f_ref", "_cmd",
                "_mdot_a", "_mdot_b", "_stroke", "_k_max")


def axis_columns(axis: str) -> tuple[str, ...]:
    """The Trace columns of one axis (see ``AXIS_COLUMNS``)."""
    return tuple(axis + suffix for suffix in AXIS_COLUMNS)


@dataclass
class Trace:
    """One closed-loop run: signals at the fast tick and per-axis controller diagnostics.

    ``data`` holds ``t`` (the end of each fast tick, s), the columns ``axis_columns(a)`` of
    every axis ``a`` and the plant's own columns (``Plant.extra_columns``); every row is one
    instant.
    """

    data: dict[str, np.ndarray]
    dt_s: float
    axes: tuple[str, ...]
    controllers: tuple[str, ...]
    wall_s: float
    diagnostics: list[list[dict[str, Any]]] = field(default_factory=list)
    run_metrics: list[dict[str, Any]] = field(default_factory=list)
    events: tuple = ()
    frame_sites: tuple[str, ...] = ()
    frame_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    """World positions of ``frame_sites`` at ``frame_t`` (for a 3-D view; empty if none)."""
    compiled_ticks: int = 0  # fast ticks the loop ran in compiled code (pneuarm.sim.compiled)
    frame_qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """The plant model's ``qpos`` at the times ``frame_qpos_t`` (the frame rate; empty
    without a MuJoCo model): its bodies' poses for the recording."""
    frame_qpos_t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __getitem__(self, key: str) -> np.ndarray:
        return self.data[key]

    @property
    def duration_s(self) -> float:
        """Simulated time: number of fast ticks times their period."""
        return float(len(self.data["t"]) * self.dt_s)

    @property
    def real_time_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def disturbance_windows(self) -> list[tuple[float, float]]:
        """(start, end) of every event that disturbs the plant (pushes, strikes, shaker)."""
        return [w for ev in self.events if (w := getattr(ev, "window", lambda: None)()) is not None]

    def window(self, t0: float, t1: float = math.inf) -> dict[str, np.ndarray]:
        """The columns restricted to t0 <= t < t1."""
        t = self.data["t"]
        mask = (t >= t0) & (t < t1)
        return {k: v[mask] for k, v in self.data.items()}


TIMING_KEYS = ("wall_s", "real_time_factor", "render_s")
"""Result keys that are wall-clock measurements (with any key holding ``_us``: solve and kernel
times in microseconds): they differ between identical runs, so results keep them apart."""


def is_timing(key: str) -> bool:
    """Whether a result key is a wall-clock measurement (``TIMING_KEYS``, ``*_us*``)."""
    return key in TIMING_KEYS or "_us_" in key or key.endswith("_us")


def split_timings(results: Mapping[str, Any], prefix: str = "") -> tuple[dict[str, Any], dict[str, Any]]:
    """(results without their timings, the timings by dotted key): two identical runs give the
    same first part byte for byte."""
    kept: dict[str, Any] = {}
    timings: dict[str, Any] = {}
    for key, value in results.items():
        if is_timing(key):
            timings[prefix + key] = value
        elif isinstance(value, Mapping):
            kept[key], inner = split_timings(value, f"{prefix}{key}.")
            timings.update(inner)
        else:
            kept[key] = value
    return kept, timings

