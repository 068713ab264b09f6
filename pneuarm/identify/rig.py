"""A simulated rig: an identification program run on a plant, logged as a rig would log it.

The plant is any pneuarm plant (the testbed, the arm, a custom robot) stepped by its own kernel
and read by its own sensors (``plant.measure()``: noise, quantisation, pressure-sensor offsets
and bandwidth of ``SensorParams``, e.g. the hardware preset's). One axis is excited; the
robot's other joints are clamped where they start.

**The clamp** is physical: the clamped joint's MuJoCo range is set to the single position it is
at, so both of its limit constraints hold it (at the end stops' stiffest setting,
``params.END_STOP_IMPEDANCE``: the cart yields ~1 um at a 300 N step and takes it back within 10 ms); its constraint force
is the load cell's reading. Releasing the clamp restores the range. Between clamp positions a
proportional loop on the measured position brings the piston to the next one (the rig
operator's job: the ``move`` phases).

Output timing: the program is a table played in the fast (1 kHz) task, so a controller's output
delay of ``plant.timing`` applies to it as control_delay_periods fast ticks plus delay_ticks; the
log records the voltage as applied. Jitter and overruns are rejected (a table in the fast task
has neither).
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np

from pneuarm.identify.logfile import Log
from pneuarm.identify.program import RATE_HZ, Program
from pneuarm.identify.target import axis_joint, stroke_table
from pneuarm.plants.sensing import make_sensing, noisy_pressures, read_pressures, reset_sensing
from pneuarm.pneumatics.cylinder import STATE_P_S


def output_delay_ticks(plant) -> int:
    """The program's output delay in fast ticks (``plant.timing``); jitter and overruns rejected."""
    timing = getattr(plant, "timing", None)
    if timing is None:
        return 0
    if timing.jitter_ticks or timing.overrun_probability:
        raise ValueError(f"plant.timing.jitter_ticks = {timing.jitter_ticks}, overrun_probability = "
                         f"{timing.overrun_probability}: the identification program is a table in the fast "
                         "task, with neither; set both to 0")
    return int(timing.control_delay_periods + timing.delay_ticks)


class _Clamp:
    """Clamp and release one joint of a plant's MuJoCo model (its range collapsed and restored)."""

    def __init__(self, plant, joint: str) -> None:
        m = plant.model
        self.model, self.data = m, plant.data
        self.id = m.joint(joint).id
        self.qadr = m.jnt_qposadr[self.id]
        self.dof = m.jnt_dofadr[self.id]
        self.free_range = m.jnt_range[self.id].copy()
        if not m.jnt_limited[self.id]:
            raise ValueError(f"joint {joint!r}: has no range, so it cannot be clamped by one")

    def engage(self) -> None:
        q = float(self.data.qpos[self.qadr])
        self.model.jnt_range[self.id] = [q, q]

    def release(self) -> None:
        self.model.jnt_range[self.id] = self.free_range

    def force_n(self) -> float:
        """The clamp's reaction, as the force the rod pushes it with (+ outwards)."""
        return -float(self.data.qfrc_constraint[self.dof])


class _SupplySensor:
    """A supply-pressure transducer like the chamber ones (bandwidth, offset, noise, A/D:
    ``pneuarm.plants.sensing``, one axis whose two readings are the same pressure)."""

    def __init__(self, sensors, rng: np.random.Generator, p0: float, t0_s: float) -> None:
        self.rng = rng
        self.sensing = make_sensing(sensors, 1)
        reset_sensing(self.sensing, rng, np.array([[p0, p0]]), t0_s)

    def read(self, t: float, p: float) -> float:
        y, _ = read_pressures(self.sensing, 0, t, p, p)
        return noisy_pressures(self.sensing, self.rng, y, y)[0]


def run_program(plant, axis: int, program: Program, seed: int = 0, *,
                supply_sensor: bool = True) -> Log:
    """Run ``program`` on axis ``axis`` of ``plant``; the log of what its sensors read.

    Columns (``pneuarm.identify.logfile``): t_s, u_v (as applied), x_m (the measured stroke), p_a_pa,
    p_b_pa, p_s_pa (with ``supply_sensor``), f_load_n (the testbed: the clamp's load cell),
    phase. The metadata names the plant, axis, the holdout start and the pressure sensors'
    bandwidth (the identifier's sensor model).
    """
    n_ax = len(plant.axes)
    first = program.phases[0]
    if plant.name == "testbed":  # its axis is the piston
        q_hold, q0, to_stroke = np.zeros(1), [first.x_target_m], float
    else:  # the other joints held mid-range; the axis where the first clamp wants the stroke
        q_hold = np.array([0.5 * (lo + hi) for lo, hi in plant.ranges])
        grid_q, grid_s = stroke_table(plant, axis, q_hold)
        order = np.argsort(grid_s)
        q0 = q_hold.copy()
        q0[axis] = float(np.interp(first.x_target_m, grid_s[order], grid_q[order]))
        to_stroke = functools.partial(np.interp, xp=grid_q, fp=grid_s)
    rng = np.random.default_rng(seed)
    plant.reset(q0, rng)
    delay = output_delay_ticks(plant)
    c = plant.consts[axis]
    clamps = [_Clamp(plant, axis_joint(plant, j)) for j in range(n_ax)]
    for j, cl in enumerate(clamps):
        if j != axis:
            cl.engage()
    substeps = int(round(plant.substeps_per_s / RATE_HZ))
    supply = _SupplySensor(plant.sensors, rng.spawn(1)[0], c.p_s, _time_s(plant)) if supply_sensor else None
    cols = _record(plant, axis, program, clamps[axis], to_stroke, supply, delay, substeps)
    for cl in clamps:
        cl.release()
    meta = {"pneuarm": "identification log", "plant": plant.name, "axis": plant.axes[axis].name,
            "holdout_from_s": repr(program.holdout_from_s), "seed": str(seed),
            "sensors.pressure_cutoff_hz": repr(plant.sensors.pressure_cutoff_hz),
            "substep_s": repr(1.0 / plant.substeps_per_s), "output_delay_ticks": str(delay),
            "hold": json.dumps(q_hold.tolist())}
    return Log(cols, meta, "simulated rig")


def _time_s(plant) -> float:
    """The plant's simulated time (the testbed's clock, a robot's MuJoCo time)."""
    return plant.time_s if plant.name == "testbed" else float(plant.data.time)


def _record(plant, axis, program, clamp, to_stroke, supply, delay, substeps) -> dict[str, np.ndarray]:
    """The sample loop: measure, log, command (through the output delay), advance."""
    n = program.n_samples
    out = {k: np.empty(n) for k in ("t_s", "u_v", "x_m", "p_a_pa", "p_b_pa")}
    if supply is not None:
        out["p_s_pa"] = np.empty(n)
    testbed = plant.name == "testbed"
    if testbed:
        out["f_load_n"] = np.empty(n)
    labels = []
    c = plant.consts[axis]
    u_all = np.array([k.u_off for k in plant.consts])
    queue = [c.u_off] * delay  # commands on their way to the valve
    force_noise = getattr(plant.sensors, "force_noise_n", 0.0) if testbed else 0.0
    i, x_prev = 0, math.nan
    for ph in program.phases:
        if ph.kind == "clamp":
            clamp.engage()
        else:
            clamp.release()
        for k in range(ph.n_samples):
            y = plant.measure()[axis]
            x = float(to_stroke(y.x_m))
            if ph.u_v is not None:
                cmd = float(ph.u_v[k])
            else:  # move: the rig's positioning loop (a PD) on the measured stroke
                lim = program.move_limit_v
                rate = (x - x_prev) * RATE_HZ if math.isfinite(x_prev) else 0.0
                du = program.move_gain_v_per_m * (ph.x_target_m - x) - program.move_damping_v_s_per_m * rate
                cmd = min(max(c.u_off + min(max(du, -lim), lim), c.u_min), c.u_max)
            x_prev = x
            queue.append(cmd)
            u = queue.pop(0)
            out["t_s"][i], out["u_v"][i], out["x_m"][i] = i / RATE_HZ, u, x
            out["p_a_pa"][i], out["p_b_pa"][i] = y.p_a_pa, y.p_b_pa
            if supply is not None:
                p_s = plant.states[axis, STATE_P_S] if c.droop > 0.0 else c.p_s
                out["p_s_pa"][i] = supply.read(_time_s(plant), p_s)
            if testbed:
                f = clamp.force_n() if ph.kind == "clamp" else 0.0
                out["f_load_n"][i] = f + (force_noise * plant.rng.standard_normal() if force_noise else 0.0)
            labels.append(ph.label)
            u_all[axis] = u
            plant.advance(substeps, u_all)
            i += 1
    out["phase"] = np.array(labels)
    return out

