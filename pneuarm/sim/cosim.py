"""The co-simulation loop: plant, force loop and position controller at their own rates.

    for every fast tick (1 kHz):          shaker program, force loop -> valve voltage
        every controller tick (100 Hz):   command = controller.step(t, y, ref)
        plant.advance(5 substeps)         pneumatics + MuJoCo at 5 kHz (sim/kernel.py)
        record the tick

Signals are recorded in memory at the fast tick as a ``Trace``; ``sim/record.py`` writes it to
Rerun (.rrd) and Parquet.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pneuarm.control.base import Controller, Reference
from pneuarm.control.force_loop import make_force_loop
from pneuarm.invariants import SimulationDiverged
from pneuarm.plants.testbed.plant import Shaker, Testbed
from pneuarm.pneumatics.cylinder import STATE_MDOT_A, STATE_MDOT_B, STATE_SPOOL
from pneuarm.pneumatics.valve import voltage_for_area

COLUMNS = ("t", "x", "v", "r", "p_a", "p_b", "u_cmd", "u_spool", "f_pneu", "f_ref",
           "f_interaction", "shaker_x", "mdot_a", "mdot_b")


@dataclass
class Trace:
    """Signals at the fast tick (columns ``COLUMNS``) plus per-control-tick diagnostics."""

    data: dict[str, np.ndarray]
    dt_s: float
    controller: str
    wall_s: float
    diagnostics: list[dict[str, Any]] = field(default_factory=list)
    run_metrics: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.data[key]

    @property
    def duration_s(self) -> float:
        return float(self.data["t"][-1] - self.data["t"][0] + self.dt_s) if len(self.data["t"]) else 0.0

    @property
    def real_time_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf

    def window(self, t0: float, t1: float = math.inf) -> dict[str, np.ndarray]:
        """The columns restricted to t0 <= t < t1."""
        t = self.data["t"]
        mask = (t >= t0) & (t < t1)
        return {k: v[mask] for k, v in self.data.items()}


def simulate(plant: Testbed, controller: Controller, reference: Reference, duration_s: float,
             *, shaker: Shaker | None = None, seed: int = 0, x0_m: float | None = None,
             fast_hz: float = 1000.0) -> Trace:
    """Run ``controller`` on ``plant`` tracking ``reference`` for ``duration_s`` seconds.

    Parameters
    ----------
    plant : the testbed (reset here to rest at ``x0_m``, default the reference at t = 0).
    controller : any registered controller; its ``rate_hz`` parameter sets its period.
    shaker : what the shaker does (default: disengaged).
    seed : seeds the sensor noise; same seed and config give identical traces.
    fast_hz : rate of the force loop, shaker servo updates and recording.
    """
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s = {duration_s}: must be a positive finite number")
    sub = plant.substeps_per_s / fast_hz
    if abs(sub - round(sub)) > 1e-9 or round(sub) < 1:
        raise ValueError(f"fast_hz = {fast_hz}: must divide the physics rate {plant.substeps_per_s} Hz")
    sub = int(round(sub))
    rate_hz = getattr(controller.params, "rate_hz", 100.0)
    div = fast_hz / rate_hz
    if abs(div - round(div)) > 1e-9 or round(div) < 1:
        raise ValueError(f"controller.rate_hz = {rate_hz}: must divide fast_hz = {fast_hz}")
    div = int(round(div))
    shaker = shaker or Shaker()
    rng = np.random.default_rng(seed)
    x0 = float(reference(0.0)) if x0_m is None else x0_m
    plant.reset(x0, rng)
    info = plant.info(1.0 / rate_hz)
    controller.reset(info)
    force_loop = None
    if controller.output == "force":
        force_loop = make_force_loop(getattr(controller.params, "force_loop", "pid"))
        force_loop.reset(info, 1.0 / fast_hz)
    c = plant.const
    n = int(round(duration_s * fast_hz))
    buf = np.empty((n, len(COLUMNS)))
    diagnostics: list[dict[str, Any]] = []
    command = 0.0
    engaged = False
    wall0 = time.perf_counter()
    for i in range(n):
        t = i / fast_hz  # exact tick times (MuJoCo's clock accumulates rounding)
        y = plant.measure()
        # shaker program
        if shaker.mode != "off":
            active = shaker.engage_s <= t < shaker.release_s
            if active != engaged:
                if active and shaker.mode == "force":
                    plant.set_shaker_servo(False)
                plant.set_stinger(active)
                engaged = active
            if shaker.mode == "position":
                plant.shaker_command(position_m=shaker.signal(t) if engaged else plant.x_m)
            else:
                plant.shaker_command(position_m=plant.x_m, force_n=shaker.signal(t) if engaged else 0.0)
        if i % div == 0:
            if not (math.isfinite(y.x_m) and math.isfinite(y.p_a_pa) and math.isfinite(y.p_b_pa)):
                raise SimulationDiverged(f"non-finite state at t = {t:.4f} s "
                                         f"(x = {y.x_m}, p_a = {y.p_a_pa}, p_b = {y.p_b_pa})")
            command = float(controller.step(t, y, reference))
            if not math.isfinite(command):
                raise SimulationDiverged(f"controller {controller.name!r} returned {command} at t = {t:.4f} s")
            diag = controller.diagnostics()
            if diag:
                diag["t"] = t
                diagnostics.append(diag)
        if force_loop is not None:
            u = force_loop.step(command, y)
            f_ref = command
        elif controller.output == "area":
            u = voltage_for_area(command, c.u_off, c.u_min, c.u_max, c.a_max)
            f_ref = math.nan
        else:  # "voltage"
            u = min(max(command, c.u_min), c.u_max)
            f_ref = math.nan
        plant.advance(sub, u)
        s = plant.states[0]
        buf[i] = (t, plant.x_m, plant.v_m_per_s, 0.0, s[3], s[4], u, s[STATE_SPOOL],
                  s[7], f_ref, plant.interaction_force_n(), plant.shaker_x_m, s[STATE_MDOT_A],
                  s[STATE_MDOT_B])
    wall = time.perf_counter() - wall0
    # the row at tick i holds the time at its start and the state at its end: shift the state
    # columns so that every row is one instant (t, state at t + dt) -> (t + dt, ...)
    buf[:, 0] = np.arange(1, n + 1) / fast_hz
    ref_t = np.asarray(reference(buf[:, 0]), float)
    buf[:, 3] = ref_t
    data = {name: buf[:, j].copy() for j, name in enumerate(COLUMNS)}
    if not np.all(np.isfinite(data["x"])):
        raise SimulationDiverged("non-finite position in the trace")
    return Trace(data=data, dt_s=1.0 / fast_hz, controller=controller.name, wall_s=wall,
                 diagnostics=diagnostics, run_metrics=controller.run_metrics())
