"""Benchmarks that print ratios against a baseline measured in the same process."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np


def bare_stepping_rtf(model: mujoco.MjModel, data: mujoco.MjData, sim_seconds: float,
                      ctrl_index: int, force_n: float) -> float:
    """Simulated seconds per wall second of a plain Python loop of ``mj_step``.

    This is what a user without the compiled kernel would write: one ``mj_step`` call per
    5 kHz substep with a constant piston force.
    """
    n = int(round(sim_seconds / model.opt.timestep))
    data.ctrl[ctrl_index] = force_n
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(n):
        step(model, data)
    return n * model.opt.timestep / (time.perf_counter() - t0)


def bare_at_rest_rtf(plant, x0, motor: str, sim_seconds: float) -> float:
    """``bare_stepping_rtf`` of ``plant``'s model reset at rest at ``x0`` (zero force on the
    actuator ``motor``): the benches' baseline, timed just before and after each run."""
    plant.reset(x0, np.random.default_rng(0))
    return bare_stepping_rtf(plant.model, plant.data, sim_seconds, plant.model.actuator(motor).id, 0.0)


# PD on each piston's stroke of the tracked stepping (N/m, N s/m): stiff enough to hold the
# run's motion to a fraction of a mm on the testbed and on the arm's pistons
TRACK_KP_N_PER_M, TRACK_KD_NS_PER_M = 2.0e4, 300.0


def tracked_stepping_rtf(plant, trace, x0, still: bool = False) -> tuple[float, float, float]:
    """A plain Python loop of ``mj_step`` along the run's own motion: the plant reset at
    ``x0``, every fast tick each piston motor set to the run's pressure force at that tick
    (``<axis>_f``) plus a PD correction towards the run's piston stroke (``<axis>_stroke``,
    the motor's joint), then the tick's substeps. ``still``: the same loop holding the
    strokes at their start with no force (the model at rest, the same Python per tick).

    It answers whether MuJoCo steps the moving model dearer than the one at rest (the
    ``bare_stepping_rtf`` baseline): the two loops differ only in the motion. (A replay of the
    forces alone is not the run's motion: it leaves out the friction the plant applies and
    drifts; on the testbed it ran end stop to end stop, its limit constraint active in half
    of the substeps, measured 2026-12-16.)

    Returns (simulated seconds per wall second, the largest deviation from the strokes
    followed in m, the mean number of active constraints after each tick).
    """
    model, data = plant.model, plant.data
    motors = [model.actuator(name).id for name in plant.piston_motors]
    joints = [int(model.actuator_trnid[a, 0]) for a in motors]
    qadr = [int(model.jnt_qposadr[j]) for j in joints]
    dadr = [int(model.jnt_dofadr[j]) for j in joints]
    forces = np.stack([trace[ax.name + "_f"] for ax in plant.axes], axis=1)
    strokes = np.stack([trace[ax.name + "_stroke"] for ax in plant.axes], axis=1)
    if still:
        forces, strokes = np.zeros_like(forces), np.broadcast_to(strokes[0], strokes.shape)
    rates = np.gradient(strokes, trace.dt_s, axis=0)
    substeps = int(round(trace.dt_s / model.opt.timestep))
    plant.reset(x0, np.random.default_rng(0))
    if still:  # at the start's strokes, at rest
        data.qpos[qadr] = strokes[0]
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
    step, kp, kd = mujoco.mj_step, TRACK_KP_N_PER_M, TRACK_KD_NS_PER_M
    qpos, qvel, ctrl = data.qpos, data.qvel, data.ctrl
    axes = list(zip(motors, qadr, dadr))
    rows = list(zip(forces.tolist(), strokes.tolist(), rates.tolist()))
    got = np.empty_like(strokes)
    nefc = 0
    t0 = time.perf_counter()
    for k, (f, s_run, v_run) in enumerate(rows):  # scalars only: the PD's Python stays small
        for j, (a, qa, da) in enumerate(axes):
            ctrl[a] = f[j] + kp * (s_run[j] - qpos[qa]) + kd * (v_run[j] - qvel[da])
        for _ in range(substeps):
            step(model, data)
        nefc += data.nefc
        got[k] = qpos[qadr]
    rtf = len(forces) * trace.dt_s / (time.perf_counter() - t0)
    return rtf, float(np.max(np.abs(got - strokes))), nefc / len(forces)


def bracketing(bare: list[tuple[float, float]], runs: list[float]) -> dict[str, Any]:
    """The cost ratios of runs each bracketed by bare stepping just before and just after it:
    per repeat, the mean of its two bare real-time factors over the run's. This machine's speed
    drifts by up to +-25 % within seconds (the same loop, measured 2026-12-16), so a run is
    compared with the baseline of its own moment; ``cost_ratio`` is their median."""
    per = [0.5 * (b0 + b1) / r for (b0, b1), r in zip(bare, runs)]
    return {"cost_ratio": float(np.median(per)), "cost_ratio_per_repeat": per}


BENCHMARK_CONTROLLERS = ("lqt", "impedance", "smc")  # §4.2's, besides the PID


def bench_sim(out_dir: Path | None = None, sim_seconds: float = 20.0, repeats: int = 5) -> dict[str, Any]:
    """Default testbed scenario (pneumatics + PID loops + in-memory trace) vs bare stepping,
    vs the same loop with every tick in Python, with ``plant.preset = "hardware"`` vs the ideal
    plant, the PID at 1 kHz stepping in Python vs compiled, and each of the other benchmark
    controllers (``BENCHMARK_CONTROLLERS``) with its compiled step vs stepping in Python."""
    from pneuarm.control.base import registry
    from pneuarm.plants.testbed.plant import Testbed
    from pneuarm.scenarios.schema import TESTBED_SCENARIO, load_scenario
    from pneuarm.sim.loop import simulate

    scn = load_scenario(TESTBED_SCENARIO)
    plant = Testbed(scn.plant_params, scn.sensors)
    axis = scn.axes["x"]
    reference = axis.reference

    def make_controller():
        return registry()[axis.controller](axis.controller_params)

    def pid_1khz():
        return registry()[axis.controller](axis.controller_params.replace(rate_hz=1000.0))

    def withheld(c):
        """``c`` stepping in Python: its compiled step withheld, and said so (``compiles``:
        the loop does not wait for it)."""
        c.compiled_step, c.compiles = (lambda: None), (lambda: False)
        return c

    def python_controller():
        """The PID at 1 kHz stepping in Python at every tick (its compiled step withheld):
        what a user's controller without a compiled step costs, the loop's Python around it
        included (every tick a Python tick: MIN_COMPILED_TICKS)."""
        return withheld(pid_1khz())

    def benchmark_controller(name: str, compiled: bool):
        """A benchmark controller of §4.2 at its defaults (100 Hz), with its compiled step or
        with it withheld (stepping in Python, the ticks between its steps compiled)."""
        c = registry()[name]()
        return c if compiled else withheld(c)

    hw = load_scenario(TESTBED_SCENARIO, ["plant.preset=hardware"])
    hw_plant = Testbed(hw.plant_params, hw.sensors)  # every realism option on (issue 13)
    simulate(plant, make_controller(), reference, 0.1)  # compile the kernel
    simulate(hw_plant, make_controller(), reference, 0.1)
    rtf = []
    bare = []
    rtf_hw = []
    rtf_py = []
    rtf_pyctl, rtf_ctl1k = [], []
    tracked, still = [], []
    benchmarks = {name: {True: [], False: []} for name in BENCHMARK_CONTROLLERS}

    def bare_now() -> float:  # a quarter of the run's simulated time, at rest
        return bare_at_rest_rtf(plant, [0.0254], "piston_force", 0.25 * sim_seconds)

    for _ in range(repeats):  # interleaved, each run bracketed by bare stepping
        before = bare_now()
        trace = simulate(plant, make_controller(), reference, sim_seconds)
        rtf.append(trace.real_time_factor)
        bare.append((before, bare_now()))
        # the same loop with every 1 kHz tick in Python (pneuarm.sim.compiled off)
        rtf_py.append(simulate(plant, make_controller(), reference, sim_seconds,
                               compiled=False).real_time_factor)
        rtf_hw.append(simulate(hw_plant, make_controller(), reference, sim_seconds).real_time_factor)
        rtf_pyctl.append(simulate(plant, python_controller(), reference, sim_seconds).real_time_factor)
        rtf_ctl1k.append(simulate(plant, pid_1khz(), reference, sim_seconds).real_time_factor)
        for name, runs in benchmarks.items():
            for compiled in (True, False):
                runs[compiled].append(simulate(plant, benchmark_controller(name, compiled), reference,
                                               0.25 * sim_seconds).real_time_factor)
        tracked.append(tracked_stepping_rtf(plant, trace, [float(reference(0.0))]))
        still.append(tracked_stepping_rtf(plant, trace, [float(reference(0.0))], still=True))
    best_bare = max(max(b) for b in bare)
    result = {
        "scenario": scn.name,
        "sim_seconds": sim_seconds,
        "real_time_factor": max(rtf),
        "bare_real_time_factor": best_bare,
        **bracketing(bare, rtf),  # cost_ratio: the median of the bracketed repeats
        "cost_ratio_best_of_each": best_bare / max(rtf),
        **motion_cost(tracked, still),
        "substep_us": 1e6 / (max(rtf) * plant.substeps_per_s),
        "bare_substep_us": 1e6 / (best_bare * plant.substeps_per_s),
        "python_loop_real_time_factor": max(rtf_py),
        "compiled_speedup": max(rtf) / max(rtf_py),  # compiled ticks vs all-Python ticks
        "compiled_tick_fraction": trace.compiled_ticks / len(trace["t"]),
        "hardware_preset_real_time_factor": max(rtf_hw),
        "hardware_preset_cost_ratio": max(rtf) / max(rtf_hw),  # vs the ideal plant
        # the PID at 1 kHz compiled vs stepping in Python (a user's controller without a
        # compiled step): the Python per controller tick, the controller's own step included
        "pid_1khz_real_time_factor": max(rtf_ctl1k),
        "python_pid_1khz_real_time_factor": max(rtf_pyctl),
        "python_controller_us_per_tick": 1e3 * (1.0 / max(rtf_pyctl) - 1.0 / max(rtf_ctl1k)),
        # the benchmark controllers at 100 Hz with their compiled steps and stepping in Python
        "benchmark_controllers": {name: {"real_time_factor": max(runs[True]),
                                         "python_real_time_factor": max(runs[False]),
                                         "compiled_speedup": max(runs[True]) / max(runs[False])}
                                  for name, runs in benchmarks.items()},
    }
    write_bench_json(out_dir, result)
    return result


def motion_cost(tracked: list[tuple], still: list[tuple]) -> dict[str, float]:
    """The bench's entries of ``tracked_stepping_rtf`` along the run's motion and held still:
    the cost of the moving model over the one at rest (1: motion costs MuJoCo nothing)."""
    return {"tracked_real_time_factor": max(r[0] for r in tracked),
            "still_real_time_factor": max(r[0] for r in still),
            "bare_moving_over_still": max(r[0] for r in still) / max(r[0] for r in tracked),
            "tracked_max_stroke_dev_mm": 1e3 * max(r[1] for r in tracked),
            "tracked_mean_active_constraints": max(r[2] for r in tracked),
            "still_mean_active_constraints": max(r[2] for r in still)}


def write_bench_json(out_dir: Path | None, result: dict[str, Any]) -> None:
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
