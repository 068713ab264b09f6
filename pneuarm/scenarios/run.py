"""The runner: ``run_scenario(spec, out_dir)`` runs a validated scenario and writes its results.

The spec comes from :func:`pneuarm.scenarios.schema.load_scenario`, which has checked every
value, so nothing here can fail on bad input after an output directory exists.

The plant's scenario part (``pneuarm/plants/<plant>/scenario.py``) builds the plant and says,
per axis, which adapter its controller acts through and where the run starts; this module
makes the controllers (``pneuarm.control.base.registry``), the adapters and the axis loops,
runs the one loop, and gathers the metrics: the run's own (scenario, plant, duration, seed,
the share of compiled ticks), the plant's (``PlantScenario.metrics``) and, in their own
section ``timings``, the wall-clock measurements (wall time, real-time factor, the MPCs'
solve and kernel times, the video's rendering): ``metrics.json`` holds everything else, so
two identical runs write it byte for byte the same; ``timings.json`` holds the timings.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.control.base import registry
from pneuarm.plants.scenario import plant_part
from pneuarm.scenarios.schema import ScenarioSpec
from pneuarm.signals import Trace, split_timings
from pneuarm.sim.adapters import JointAdapter
from pneuarm.sim.loop import AxisLoop, run_loop

ADAPTERS = {"joint": JointAdapter}
"""``AdapterSpec.kind`` -> the adapter class (its options are its keyword arguments)."""
# The warm-up before a timed run: three 100 Hz controller periods, enough for every compiled
# step to run once (an MPC steps compiled from its third step, after DAQP's set-up)
WARM_UP_S = 0.05
PROGRESS_AFTER_S = 1.0  # a warm-up that takes longer is compiling: say so, and every few s
PROGRESS_EVERY_S = 5.0


def run_scenario(scn: ScenarioSpec, out_dir: Path | None = None, *, record: bool = True,
                 trace: bool = False, video: Path | None = None, fps: float | None = None,
                 progress: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Run a scenario; write ``metrics.json`` and ``timings.json`` (and ``recording.rrd``, and
    with ``trace`` every signal at 1 kHz as ``trace.parquet``) to ``out_dir``; with ``video``,
    film the run to that .mp4 file at ``fps`` (``pneuarm.sim.render``; its frame count in
    ``metrics["video"]``). ``progress`` gets a line while the compiled code is compiled
    (``warm_up``). Returns the metrics with their ``timings`` section."""
    metrics, run, plant, poses = _simulate(scn, video, fps, out_dir is not None and record,
                                           progress)
    if out_dir is not None:
        from pneuarm.sim.record import write_parquet, write_rerun

        out_dir = Path(out_dir)
        results = {k: v for k, v in metrics.items() if k != "timings"}
        (out_dir / "metrics.json").write_text(json.dumps(results, indent=2) + "\n")
        (out_dir / "timings.json").write_text(json.dumps(metrics["timings"], indent=2) + "\n")
        if record:
            write_rerun(run, plant, out_dir / "recording.rrd", poses)
        if trace:
            write_parquet(run.data, out_dir / "trace.parquet",
                          {"scenario": scn.name, "seed": scn.seed, "units": "SI (m, rad, Pa, N, V)"})
    return metrics


def simulate_scenario(scn: ScenarioSpec, *, video: Path | None = None,
                      fps: float | None = None) -> tuple[dict[str, Any], Trace, Any]:
    """(metrics, trace, plant) of one run of the scenario through the one loop (filmed to the
    .mp4 ``video`` at ``fps`` if given)."""
    metrics, run, plant, _ = _simulate(scn, video, fps, False)
    return metrics, run, plant


def _simulate(scn: ScenarioSpec, video: Path | None, fps: float | None, poses: bool,
              progress: Callable[[str], Any] | None = None):
    """(metrics, trace, plant, body poses or None): the run after its ``warm_up``, filmed and
    its body poses kept (for the recording's geometry) on request."""
    plant, axes, events, x0 = build_run(scn)
    compile_s = warm_up(scn, plant, axes, events, x0, progress, hooked=video is not None)
    camera = body_poses = None
    if video is not None:  # before the run: a missing OpenGL fails here
        from pneuarm.sim.render import DEFAULT_FPS, VideoRecorder

        camera = VideoRecorder(plant, video, DEFAULT_FPS if fps is None else fps, events=events)
    try:
        run = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                       on_control=camera.on_control if camera is not None else None)
    except BaseException:
        if camera is not None:
            camera.abort()
        raise
    if poses and hasattr(plant, "model"):  # a plant with a MuJoCo model: draw its geoms
        from pneuarm.sim.record import BodyPoses

        body_poses = BodyPoses(plant, run)
    metrics = scenario_metrics(scn, run, plant, axes)
    metrics["timings"]["warm_up_s"] = compile_s
    if camera is not None:
        metrics["video"] = {"file": str(camera.close()), "frames": camera.frames, "fps": camera.fps}
        metrics["timings"]["video.render_s"] = camera.render_s
    return metrics, run, plant, body_poses


def warm_up(scn: ScenarioSpec, plant, axes: list[AxisLoop], events: list, x0,
            progress: Callable[[str], Any] | None = None, hooked: bool = False) -> float:
    """Run the scenario's first ``WARM_UP_S`` on its own plant and controllers, so that numba
    compiles (or loads from its cache) what the run calls before the run's clock starts: the
    run's ``wall_s``, real-time factor and solve times then hold no compilation. ``run_loop``
    resets the plant and every controller, so the run after it is the same bit for bit as
    one without it (tests/test_scenarios.py). ``progress`` gets a line once the warm-up has
    taken ``PROGRESS_AFTER_S`` (it is compiling), one every ``PROGRESS_EVERY_S``, and how
    long it took. ``hooked``: the run has an ``on_control`` callback (a video), whose controllers step in Python: so does the warm-up's (a no-op callback),
    compiling the same runner. Returns its wall time, s."""
    done = threading.Event()
    t0 = time.perf_counter()

    def tell() -> None:
        if done.wait(PROGRESS_AFTER_S):
            return
        progress("compiling the compiled ticks for this configuration (numba; cached for the "
                 "next runs) ...")
        while not done.wait(PROGRESS_EVERY_S):
            progress(f"  ... compiling, {time.perf_counter() - t0:.0f} s")

    ticker = threading.Thread(target=tell, daemon=True) if progress is not None else None
    if ticker is not None:
        ticker.start()
    try:
        run_loop(plant, axes, min(WARM_UP_S, scn.duration_s), events=events, seed=scn.seed,
                 x0=x0, keep_diagnostics=False, on_control=_no_hook if hooked else None)
    finally:
        done.set()
        if ticker is not None:
            ticker.join()
    wall = time.perf_counter() - t0
    if progress is not None and wall > PROGRESS_AFTER_S:
        progress(f"compiled in {wall:.1f} s")
    return wall


def _no_hook(axis: int, t: float) -> None:
    """The warm-up's ``on_control`` in place of the run's."""


def build_run(scn: ScenarioSpec):
    """(plant, axis loops, events, x0) of a scenario, ready for ``run_loop`` (or the viewer)."""
    built = plant_part(scn.plant).build(scn)
    axes = []
    for spec, adapter in zip(scn.axes.values(), built.adapters):
        ctrl = registry()[spec.controller](spec.controller_params)
        axes.append(AxisLoop(ctrl, spec.reference,
                             None if adapter is None else ADAPTERS[adapter.kind](ctrl, **adapter.options)))
    return built.plant, axes, list(scn.events), built.x0


def scenario_metrics(scn: ScenarioSpec, trace: Trace, plant, axes: list[AxisLoop]) -> dict[str, Any]:
    """The run's metrics: its own, the plant's (``PlantScenario.metrics``) and ``timings``."""
    try:
        own = plant_part(scn.plant).metrics(trace, plant, scn.axes)
    except ValueError as exc:  # a run the plant cannot measure (a non-finite tracking error)
        raise ValueError(f"scenario {scn.name!r}: {exc}") from None
    results, timings = split_timings(own)
    return {"scenario": scn.name, "plant": scn.plant, "duration_s": trace.duration_s, "seed": scn.seed,
            "compiled_tick_fraction": trace.compiled_ticks / max(len(trace["t"]), 1), **results,
            "timings": {"wall_s": trace.wall_s, "real_time_factor": trace.real_time_factor,
                        **controller_timings(axes), **timings}}


def controller_timings(axes: list[AxisLoop]) -> dict[str, float]:
    """Median and 99th percentile over every axis of the MPCs' solve times (``solve_us``) and
    whole steps in the compiled kernel (``kernel_us``), us."""
    out = {}
    for key in ("solve_us", "kernel_us"):
        samples = [np.asarray(getattr(ax.controller, key)) for ax in axes if getattr(ax.controller, key, None)]
        if samples:
            s = np.concatenate(samples)
            out[f"mpc_{key}_median"] = float(np.median(s))
            out[f"mpc_{key}_p99"] = float(np.percentile(s, 99))
    return out
