"""``pneuarm bench arm``: the main job's speed with and without recording, against bare MuJoCo."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def bench_arm(out_dir: Path | None = None, sim_seconds: float = 20.0, repeats: int = 5) -> dict[str, Any]:
    """arm-track with both MPCs, with and without the Rerun recording, and bare ``mj_step``.

    Recording costs the time to write the .rrd after the run (the trace is in memory either
    way); the ratio ``recording_cost`` is that time over the simulation's.
    """
    from pneuarm.bench.sim import (
        bare_at_rest_rtf,
        bracketing,
        motion_cost,
        tracked_stepping_rtf,
        write_bench_json,
    )
    from pneuarm.scenarios.run import build_run, simulate_scenario
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.loop import run_loop
    from pneuarm.sim.record import write_rerun

    scn = load_scenario("arm-track", [f"duration_s={sim_seconds!r}"])
    simulate_scenario(load_scenario("arm-track", ["duration_s=0.2"]))  # compile the kernel
    no_rec, with_rec, bare, write_s, python_loop, tracked, still = [], [], [], [], [], [], []

    def bare_now(plant) -> float:  # a quarter of the run's simulated time, at rest
        return bare_at_rest_rtf(plant, (0.7, -2.0), "piston1_force", 0.25 * sim_seconds)

    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            plant, axes, events, x0 = build_run(scn)  # every 1 kHz tick in Python
            python_loop.append(run_loop(plant, axes, sim_seconds, events=events, seed=scn.seed,
                                        x0=x0, compiled=False).real_time_factor)
            before = bare_now(plant)
            metrics, trace, plant = simulate_scenario(scn)
            wall = metrics["timings"]["wall_s"]
            t0 = time.perf_counter()
            write_rerun(trace, plant, Path(tmp) / "recording.rrd")
            w = time.perf_counter() - t0
            bare.append((before, bare_now(plant)))
            no_rec.append(sim_seconds / wall)
            with_rec.append(sim_seconds / (wall + w))
            write_s.append(w)
            start = x0 if x0 is not None else [float(ax.reference(0.0)) for ax in axes]
            tracked.append(tracked_stepping_rtf(plant, trace, start))
            still.append(tracked_stepping_rtf(plant, trace, start, still=True))
    best = int(np.argmax(no_rec))
    best_bare = max(max(b) for b in bare)
    result = {
        "scenario": scn.name, "sim_seconds": sim_seconds,
        "real_time_factor": max(with_rec), "real_time_factor_no_record": max(no_rec),
        "bare_real_time_factor": best_bare, "recording_cost": write_s[best] * no_rec[best] / sim_seconds,
        # the main job with recording / bare mj_step: the median of the bracketed repeats
        **bracketing(bare, with_rec),
        "cost_ratio_no_record": bracketing(bare, no_rec)["cost_ratio"],
        "cost_ratio_best_of_each": best_bare / max(with_rec),
        **motion_cost(tracked, still),
        "python_loop_real_time_factor": max(python_loop),
        "compiled_speedup": max(no_rec) / max(python_loop),
        "compiled_tick_fraction": trace.compiled_ticks / len(trace["t"]),
        "mpc_solve_us_median": metrics["timings"]["mpc_solve_us_median"],
        "mpc_solve_us_p99": metrics["timings"]["mpc_solve_us_p99"],
        # both MPCs' whole step as the compiled ticks pay it (mpc_compiled_step, no Python around it)
        "mpc_step_in_loop_us_median": metrics["timings"]["mpc_kernel_us_median"],
        "mpc_step_in_loop_us_p99": metrics["timings"]["mpc_kernel_us_p99"],
    }
    write_bench_json(out_dir, result)
    return result
