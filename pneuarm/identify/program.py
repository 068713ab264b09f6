"""The excitation program of an identification run, and its replayable schedule.

A program is a sequence of phases sampled at the log's rate (1 kHz, the loop's fast tick). Each
phase makes some parameters observable (thesis §3.1-3.3):

- ``clamp``: the piston blocked at a known position; valve steps from the opposite limit to
  openings across the spool range, in both directions (the thesis's own test, §3.2.1: "step
  tests ... always starting from the opposite voltage limit", with a fixed piston). The
  pressure transients give the flow area of eqs. 1-7 and 11 over the spool range, the dead
  volumes of eqs. 6 and 8 (two positions separate them from the area), the spool's time constant
  and the tubing's transport delay; the full-open steps draw the largest flow (supply droop).
- ``move``: the piston brought to the next clamp position by any position controller (the rig
  operator's job); simulated, not fitted.
- ``free``: the piston free. Slow voltage ramps from an end cap through the underlapped centre
  (breakaway: static friction F_S), runs at constant openings, each from one end of the stroke
  towards the other, at several speeds (the Stribeck curve of eq. 12: F_S, F_C, C_v, v_S), a
  voltage chirp (moving mass and damping of eq. 9's force balance).

The last block repeats each kind at other levels and positions: the part of the log held out
for validation (``Program.holdout_from_s``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from pneuarm.params import ParamSet, param

RATE_HZ = 1000.0  # the log's sample rate: the loop's fast tick (pneuarm.sim.loop)
KINDS = ("clamp", "free", "move")  # the phase kinds of a program and of a log's labels


@dataclass(frozen=True)
class ProgramParams(ParamSet):
    """Settings of the identification program (``experiment.<p>``); every value assumed."""

    _name: ClassVar[str] = "experiment"
    clamp_low_fraction: float = param(0.15, "-", "assumed: first clamp position as a fraction of the stroke (a small cap chamber, a large rod chamber: the two dead volumes separate from the flow area)", 0.02, 0.98)
    clamp_high_fraction: float = param(0.85, "-", "assumed: second clamp position, fraction of the stroke", 0.02, 0.98)
    clamp_holdout_fraction: float = param(0.5, "-", "assumed: clamp position of the held-out block, fraction of the stroke", 0.02, 0.98)
    step_levels: int = param(5, "-", "assumed: valve openings stepped to at each clamp position (geometric from step_level_min to a full opening; both directions)", 1, 12)
    step_level_min: float = param(0.05, "-", "assumed: smallest step opening as a fraction of the half range (0.24 V: inside the +-0.75 V underlapped region of §3.2.1; slow transients on the fastest valve)", 0.01, 1.0)
    pre_hold_s: float = param(0.15, "s", "assumed: hold at the opposite voltage limit before each step (§3.2.1's step tests): the chambers settle at supply and exhaust", 0.02, 5.0)
    step_hold_s: float = param(0.25, "s", "assumed: hold after each step (the transient of the smallest opening lasts longer; its start carries the delay and spool lag)", 0.02, 5.0)
    centre_hold_s: float = param(0.3, "s", "assumed: the valve centred at the end of each clamp block (the underlapped valve's steady state, eq. 10; the piston is released from it gently)", 0.02, 5.0)
    run_count: int = param(6, "-", "assumed: constant-opening runs, each out and back (geometric openings from run_delta_min_v to run_delta_max_v)", 1, 12)
    run_delta_min_v: float = param(0.15, "V", "assumed: slowest run's voltage offset from the valve centre (a few mm/s to cm/s: below the Stribeck velocity v_S = 0.1 m/s of §3.2.2)", 0.01, 5.0)
    run_delta_max_v: float = param(2.0, "V", "assumed: fastest run's offset (tenths of m/s to over 1 m/s: the viscous term of eq. 12)", 0.01, 5.0)
    run_time_max_s: float = param(2.5, "s", "assumed: duration of the slowest run each way (the others shorter, geometric down to run_time_min_s)", 0.05, 30.0)
    run_time_min_s: float = param(0.3, "s", "assumed: duration of the fastest run each way", 0.05, 30.0)
    ramp_s: float = param(3.0, "s", "assumed: duration of each slow voltage ramp (breakaway from an end cap, both directions)", 0.1, 60.0)
    ramp_from_v: float = param(-0.3, "V", "assumed: ramp start, offset from the centre towards the end cap it starts from", -5.0, 5.0)
    ramp_to_v: float = param(0.9, "V", "assumed: ramp end, offset from the centre away from that end cap", -5.0, 5.0)
    home_v: float = param(0.6, "V", "assumed: offset that drives the piston to an end cap before the free phases (moderate: a hard impact is the one event the replay models less well)", 0.05, 5.0)
    home_s: float = param(0.6, "s", "assumed: duration of that drive", 0.05, 10.0)
    chirp_s: float = param(3.0, "s", "assumed: duration of the voltage chirp", 0.1, 60.0)
    chirp_amplitude_v: float = param(0.4, "V", "assumed: chirp amplitude about the valve centre", 0.0, 5.0)
    chirp_f0_hz: float = param(4.0, "Hz", "assumed: chirp start frequency (lower ones swing the piston into the end caps)", 0.0, lo_open=True)
    chirp_f1_hz: float = param(20.0, "Hz", "assumed: chirp end frequency (below the 45 Hz spool of §3.3.2)", 0.0, lo_open=True)
    move_s: float = param(1.5, "s", "assumed: time to bring the piston to a clamp position (simulated rig: a PD position loop)", 0.1, 30.0)
    move_gain_v_per_m: float = param(60.0, "V/m", "assumed: gain of the simulated rig's positioning loop (a PD on the measured position)", 0.0, lo_open=True)
    move_damping_v_s_per_m: float = param(4.0, "V s/m", "assumed: its damping (on the measured position's 1 ms difference): the piston comes to rest before the clamp closes", 0.0)
    move_limit_v: float = param(0.6, "V", "assumed: largest offset the positioning loop commands (a slow approach on the fastest valve)", 0.01, 5.0)
    holdout: bool = param(True, "-", "assumed: append the held-out validation block (a clamp position and free runs at other levels)", choices=(True, False))
    supply_sensor: bool = param(True, "-", "assumed: log the supply pressure (a sensor after the regulator, as on the thesis's first rig, §3.3)", choices=(True, False))
    scenario: str = param("", "-", "a scenario (name or file) whose robot to excite, a cylinder at a time ('' = the testbed of the plant.* keys)")
    axis: str = param("", "-", "the robot's axis (cylinder) to excite; the other joints are clamped ('' with the testbed)")

    def _check(self) -> None:
        if self.run_time_min_s > self.run_time_max_s:
            raise ValueError(f"experiment.run_time_min_s = {self.run_time_min_s}: longer than "
                             f"run_time_max_s = {self.run_time_max_s} s")
        if self.run_delta_min_v > self.run_delta_max_v:
            raise ValueError(f"experiment.run_delta_min_v = {self.run_delta_min_v}: larger than "
                             f"run_delta_max_v = {self.run_delta_max_v} V")
        if self.ramp_from_v >= self.ramp_to_v:
            raise ValueError(f"experiment.ramp_from_v = {self.ramp_from_v}: must be below ramp_to_v = {self.ramp_to_v} V")
        if self.chirp_f1_hz <= self.chirp_f0_hz:
            raise ValueError(f"experiment.chirp_f1_hz = {self.chirp_f1_hz}: must exceed chirp_f0_hz = {self.chirp_f0_hz} Hz")
        if abs(self.clamp_high_fraction - self.clamp_low_fraction) < 0.2:
            raise ValueError(f"experiment.clamp_high_fraction = {self.clamp_high_fraction}: must be at least 0.2 "
                             f"of the stroke from clamp_low_fraction = {self.clamp_low_fraction} (the two dead "
                             "volumes separate from the flow area only across positions)")
        if (self.scenario == "") != (self.axis == ""):
            raise ValueError(f"experiment.axis = {self.axis!r}: a robot's axis goes with experiment.scenario "
                             f"(= {self.scenario!r}); leave both empty for the testbed")


@dataclass(frozen=True)
class Phase:
    """One phase: its label (``kind/name``), the voltages (None for ``move``), the target."""

    label: str
    u_v: np.ndarray | None  # at RATE_HZ; a move phase has its duration in n_samples
    n_samples: int
    x_target_m: float = math.nan  # clamp and move phases: where the piston is to be
    holdout: bool = False

    @property
    def kind(self) -> str:
        return self.label.split("/", 1)[0]


@dataclass(frozen=True)
class Valve:
    """The voltage range the program spans: centre, limits (``ValveParams``)."""

    u_off_v: float
    u_min_v: float
    u_max_v: float

    def opening_v(self, fraction: float, sign: int) -> float:
        """The voltage of a signed spool opening (a fraction of the half range, eq. 11)."""
        return (self.u_off_v + fraction * (self.u_max_v - self.u_off_v) if sign > 0
                else self.u_off_v - fraction * (self.u_off_v - self.u_min_v))

    def offset_v(self, delta_v: float) -> float:
        """u_off + delta, inside the range."""
        return min(max(self.u_off_v + delta_v, self.u_min_v), self.u_max_v)


def _n(duration_s: float) -> int:
    return max(int(round(duration_s * RATE_HZ)), 1)


def _hold(u: float, duration_s: float) -> np.ndarray:
    return np.full(_n(duration_s), float(u))


def _geometric(lo: float, hi: float, n: int) -> np.ndarray:
    return np.geomspace(lo, hi, n) if n > 1 else np.array([hi])


def clamp_block(x_m: float, levels: np.ndarray, valve: Valve, p: ProgramParams,
                holdout: bool = False) -> list[Phase]:
    """Valve steps at a clamped position: for each opening, from the opposite limit, both ways."""
    out = []
    for level in levels:
        for sign in (1, -1):
            limit = valve.u_min_v if sign > 0 else valve.u_max_v
            u = np.r_[_hold(limit, p.pre_hold_s), _hold(valve.opening_v(level, sign), p.step_hold_s)]
            label = f"clamp/step{'+' if sign > 0 else '-'}{level:.3g}@{1e3 * x_m:.2f}mm"
            out.append(Phase(label, u, len(u), x_m, holdout))
    n = _n(p.centre_hold_s)  # the valve centred before the clamp opens: a gentle release
    out.append(Phase(f"clamp/centre@{1e3 * x_m:.2f}mm", _hold(valve.u_off_v, p.centre_hold_s), n, x_m, holdout))
    return out


def free_block(valve: Valve, p: ProgramParams, deltas: np.ndarray, times: np.ndarray, stroke_m: float,
               tag: str = "", holdout: bool = False) -> list[Phase]:
    """From the retracted end cap: ramps both ways, then runs out and back, then (moved to
    mid-stroke) a chirp."""
    out = [Phase(f"free/home{tag}", _hold(valve.offset_v(-p.home_v), p.home_s), _n(p.home_s), holdout=holdout)]
    if not tag:  # the ramps: breakaway from each end cap (after the extending ramp the piston is out)
        n = _n(p.ramp_s)
        for sign, name in ((1, "ramp+"), (-1, "ramp-")):
            u = np.linspace(valve.offset_v(sign * p.ramp_from_v), valve.offset_v(sign * p.ramp_to_v), n)
            out.append(Phase(f"free/{name}", u, n, holdout=holdout))
    for delta, t in zip(deltas, times):
        for sign in (1, -1):
            name = f"free/run{'+' if sign > 0 else '-'}{delta:.3g}V{tag}"
            out.append(Phase(name, _hold(valve.offset_v(sign * delta), t), _n(t), holdout=holdout))
    x_mid = 0.5 * stroke_m  # the chirp from mid-stroke: clear of the end caps
    out.append(Phase(f"move/to{1e3 * x_mid:.2f}mm{tag}", None, _n(p.move_s), x_mid, holdout))
    n = _n(p.chirp_s if not tag else 0.5 * p.chirp_s)
    t = np.arange(n) / RATE_HZ
    duration = n / RATE_HZ
    f0, f1 = p.chirp_f0_hz, p.chirp_f1_hz
    phase = 2.0 * math.pi * (f0 * t + 0.5 * (f1 - f0) / duration * t * t)
    amp = p.chirp_amplitude_v * (1.0 if not tag else 0.8)
    u = np.clip(valve.u_off_v + amp * np.sin(phase), valve.u_min_v, valve.u_max_v)
    out.append(Phase(f"free/chirp{tag}", u, n, holdout=holdout))
    return out


@dataclass(frozen=True)
class Program:
    """The phases of one identification run on a cylinder of stroke ``stroke_m``."""

    phases: tuple[Phase, ...]
    stroke_m: float
    valve: Valve
    move_gain_v_per_m: float = 60.0  # the simulated rig's positioning loop (move phases): a PD
    move_limit_v: float = 0.6
    move_damping_v_s_per_m: float = 4.0

    @property
    def n_samples(self) -> int:
        return sum(ph.n_samples for ph in self.phases)

    @property
    def duration_s(self) -> float:
        return self.n_samples / RATE_HZ

    @property
    def holdout_from_s(self) -> float:
        """Start of the held-out block (the duration if there is none)."""
        t = 0
        for ph in self.phases:
            if ph.holdout:
                return t / RATE_HZ
            t += ph.n_samples
        return t / RATE_HZ

    def schedule_rows(self) -> dict[str, np.ndarray]:
        """Sample by sample: t_s, u_v (NaN in move phases: closed loop), phase, kind, x_target_m."""
        cols: dict[str, list] = {"t_s": [], "u_v": [], "phase": [], "kind": [], "x_target_m": []}
        i = 0
        for ph in self.phases:
            cols["t_s"].append(np.arange(i, i + ph.n_samples) / RATE_HZ)
            cols["u_v"].append(ph.u_v if ph.u_v is not None else np.full(ph.n_samples, math.nan))
            cols["phase"] += [ph.label] * ph.n_samples
            cols["kind"] += [ph.kind] * ph.n_samples
            cols["x_target_m"].append(np.full(ph.n_samples, ph.x_target_m))
            i += ph.n_samples
        return {k: (np.concatenate(v) if k in ("t_s", "u_v", "x_target_m") else np.array(v))
                for k, v in cols.items()}

    def write_schedule(self, out_dir: str | Path) -> tuple[Path, Path]:
        """``schedule.csv`` (one row per sample) and ``schedule.json`` (the phases) in out_dir."""
        out = Path(out_dir)
        rows = self.schedule_rows()
        csv = out / "schedule.csv"
        with csv.open("w") as fh:
            fh.write("t_s,u_v,phase,kind,x_target_m\n")
            for t, u, label, kind, x in zip(*(rows[k] for k in ("t_s", "u_v", "phase", "kind", "x_target_m"))):
                fh.write(f"{t:.3f},{'' if math.isnan(u) else f'{u:.6g}'},{label},{kind},"
                         f"{'' if math.isnan(x) else f'{x:.6g}'}\n")
        doc = dict(rate_hz=RATE_HZ, duration_s=self.duration_s, holdout_from_s=self.holdout_from_s,
                   stroke_m=self.stroke_m, valve=dict(u_off_v=self.valve.u_off_v, u_min_v=self.valve.u_min_v,
                                                      u_max_v=self.valve.u_max_v),
                   kinds=KIND_HELP, phases=[])
        t = 0
        for ph in self.phases:
            doc["phases"].append(dict(label=ph.label, kind=ph.kind, start_s=t / RATE_HZ,
                                      duration_s=ph.n_samples / RATE_HZ, holdout=ph.holdout,
                                      x_target_m=None if math.isnan(ph.x_target_m) else ph.x_target_m))
            t += ph.n_samples
        js = out / "schedule.json"
        js.write_text(json.dumps(doc, indent=2) + "\n")
        return csv, js


KIND_HELP = {
    "clamp": "clamp the piston rod at x_target_m (any rigid clamp; log the position you clamped at), then play u_v",
    "move": "bring the piston to x_target_m with any position controller (u_v is empty: not replayed), then clamp",
    "free": "release the clamp and play u_v (the piston moves; it may reach an end cap)",
}


def build_program(p: ProgramParams, stroke_m: float, valve: Valve) -> Program:
    """The program of ``p`` for a cylinder of ``stroke_m`` and a valve's voltage range."""
    levels = _geometric(p.step_level_min, 1.0, p.step_levels)
    phases: list[Phase] = []
    x_lo, x_hi = p.clamp_low_fraction * stroke_m, p.clamp_high_fraction * stroke_m
    phases += clamp_block(x_lo, levels, valve, p)
    phases.append(Phase(f"move/to{1e3 * x_hi:.2f}mm", None, _n(p.move_s), x_hi))
    phases += clamp_block(x_hi, levels, valve, p)
    deltas = _geometric(p.run_delta_min_v, p.run_delta_max_v, p.run_count)
    times = _geometric(p.run_time_max_s, p.run_time_min_s, p.run_count)
    phases += free_block(valve, p, deltas, times, stroke_m)
    if p.holdout:
        x_mid = p.clamp_holdout_fraction * stroke_m
        mid = np.sqrt(levels[:-1] * levels[1:]) if len(levels) > 1 else levels
        phases.append(Phase(f"move/to{1e3 * x_mid:.2f}mm", None, _n(p.move_s), x_mid, True))
        phases += clamp_block(x_mid, mid[-2:] if len(mid) > 1 else mid, valve, p, holdout=True)
        d_mid = np.sqrt(deltas[:-1] * deltas[1:])[::2] if len(deltas) > 1 else deltas
        t_mid = np.sqrt(times[:-1] * times[1:])[::2] if len(times) > 1 else times
        phases += free_block(valve, p, d_mid, t_mid, stroke_m, tag="-holdout", holdout=True)
    return Program(tuple(phases), float(stroke_m), valve, p.move_gain_v_per_m, p.move_limit_v,
                   p.move_damping_v_s_per_m)
