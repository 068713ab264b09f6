"""The runner: ``run_scenario(spec, out_dir)`` runs a validated scenario and writes its metrics.

The spec comes from :func:`pneuarm.scenarios.schema.load_scenario`, which has checked every
value, so nothing here can fail on bad input after an output directory exists.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from pneuarm.scenarios.schema import ScenarioSpec
from pneuarm.signals import Trace
from pneuarm.sim.loop import AxisLoop, run_loop


def run_scenario(scn: ScenarioSpec, out_dir: Path | None = None, *, record: bool = True,
                 trace: bool = False, video: Path | None = None,
                 fps: float | None = None) -> dict[str, Any]:
    """Run a scenario; write ``metrics.json`` (and ``recording.rrd``, and with ``trace`` every
    signal at 1 kHz as ``trace.parquet``) to ``out_dir``; with ``video``, film the run to that
    .mp4 file at ``fps`` (``pneuarm.sim.render``; its frame count and wall time in
    ``metrics["video"]``)."""
    metrics, run, plant, poses = _simulate(scn, video, fps, out_dir is not None and record)
    if out_dir is not None:
        from pneuarm.sim.record import write_parquet, write_rerun

        out_dir = Path(out_dir)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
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


def _simulate(scn: ScenarioSpec, video: Path | None, fps: float | None, poses: bool):
    """(metrics, trace, plant, body poses or None): the run, filmed and its body poses kept
    (for the recording's geometry) on request."""
    plant, axes, events, x0 = build_run(scn)
    metrics_of = PLANTS[scn.plant][1]
    hooks: list = []
    camera = body_poses = None
    if video is not None:  # before the run: a missing OpenGL fails here
        from pneuarm.sim.render import DEFAULT_FPS, VideoRecorder

        camera = VideoRecorder(plant, video, DEFAULT_FPS if fps is None else fps, events=events)
        hooks.append(camera.on_control)
    if poses and hasattr(plant, "model"):  # a plant with a MuJoCo model: draw its geoms
        from pneuarm.sim.record import BodyPoses

        body_poses = BodyPoses(plant)
        hooks.append(body_poses.on_control)

    def on_control(axis: int, t: float) -> None:
        for hook in hooks:
            hook(axis, t)

    try:
        run = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                       on_control=on_control if hooks else None)
    except BaseException:
        if camera is not None:
            camera.abort()
        raise
    metrics = metrics_of(scn, run, plant, axes)
    if camera is not None:
        metrics["video"] = {"file": str(camera.close()), "frames": camera.frames,
                            "fps": camera.fps, "render_s": camera.render_s}
    return metrics, run, plant, body_poses


def build_run(scn: ScenarioSpec):
    """(plant, axis loops, events, x0) of a scenario, ready for ``run_loop`` (or the viewer)."""
    if scn.plant not in PLANTS:
        raise ValueError(f"plant = {scn.plant!r}: unknown plant ({' or '.join(PLANTS)})")
    return PLANTS[scn.plant][0](scn)


# -- the testbed ----------------------------------------------------------------------------
def build_testbed_run(scn: ScenarioSpec):
    """(plant, axis loops, events, x0) of a testbed scenario."""
    from pneuarm.control.base import registry
    from pneuarm.plants.testbed.plant import Testbed

    axis = scn.axes["x"]
    controller = registry()[axis.controller](axis.controller_params)
    x0 = scn.x0.get("x")
    return (Testbed(scn.plant_params, scn.sensors), [AxisLoop(controller, axis.reference)],
            tuple(scn.events), None if x0 is None else [x0])


def testbed_metrics(scn: ScenarioSpec, trace: Trace, plant, axes: list[AxisLoop]) -> dict[str, Any]:
    """Tracking over the second half of a sine (RMSE, NRMSVE of eq. 64), the controller's counters."""
    from pneuarm.experiments.metrics import nrmsve, rmse, second_half

    metrics: dict[str, Any] = {
        "scenario": scn.name, "controller": trace.controllers[0], "duration_s": trace.duration_s,
        "wall_s": trace.wall_s, "real_time_factor": trace.real_time_factor,
        "compiled_tick_fraction": trace.compiled_ticks / max(len(trace["t"]), 1), "seed": scn.seed,
    }
    ref_spec = scn.axes["x"].reference_spec
    if ref_spec.get("kind") == "sine" and axes[0].controller.output != "voltage":
        mask = second_half(trace["t"])
        amp = float(axes[0].reference.amplitude_m)
        r_dot = np.gradient(trace["x_ref"], trace.dt_s)
        metrics["rmse_mm"] = 1e3 * rmse(trace["x"][mask], trace["x_ref"][mask])
        metrics["nrmsve"] = nrmsve(trace["x_dot"][mask], r_dot[mask], amp)
        metrics["max_abs_error_mm"] = 1e3 * float(np.max(np.abs(trace["x"][mask] - trace["x_ref"][mask])))
    metrics.update(trace.run_metrics[0])
    return metrics


# -- the arm --------------------------------------------------------------------------------
SETTLE_S = 1.0  # arm metrics ignore the first second (start-up from rest)
RECOVERY_S = 1.0  # deflection is measured over a disturbance and the second after it


def build_arm_run(scn: ScenarioSpec):
    """(plant, axis loops, events, x0) of an arm scenario."""
    from pneuarm.control.base import registry
    from pneuarm.plants.arm.plant import JOINTS, ArmPlant
    from pneuarm.sim.adapters import JointAdapter

    plant = ArmPlant(scn.plant_params.arm, scn.plant_params.actuator, scn.sensors,
                     timing=scn.plant_params.timing)
    axes = []
    for name in JOINTS:
        axis = scn.axes[name]
        ctrl = registry()[axis.controller](axis.controller_params)
        axes.append(AxisLoop(ctrl, axis.reference,
                             JointAdapter(ctrl, axis.feedforward, axis.model_update_s)))
    x0 = [scn.x0[j] for j in JOINTS] if all(j in scn.x0 for j in JOINTS) else None
    return plant, axes, list(scn.events), x0


def stroke_error_m(trace: Trace, plant) -> tuple[np.ndarray, np.ndarray]:
    """Tracking error at the pistons: stroke(θ) - stroke(θ_ref), m, per joint."""
    from pneuarm.plants.arm import geometry as geo

    p = plant.arm
    (lo13, hi13), (lo35, hi35) = plant.ranges
    e1 = (geo.stroke_from_theta13(np.clip(trace["theta13"], lo13, hi13), p)
          - geo.stroke_from_theta13(np.clip(trace["theta13_ref"], lo13, hi13), p))
    e2 = (geo.stroke_from_theta35(np.clip(trace["theta35"], lo35, hi35), p)
          - geo.stroke_from_theta35(np.clip(trace["theta35_ref"], lo35, hi35), p))
    return np.asarray(e1, float), np.asarray(e2, float)


def arm_metrics(scn: ScenarioSpec, trace: Trace, plant, axes: list[AxisLoop]) -> dict[str, Any]:
    """The §6.4 metrics: tracking per joint (deg and at the piston), deflections, forces, MPC."""
    t = trace["t"]
    steady = t >= SETTLE_S
    in_push = np.zeros_like(t, bool)
    for t0, t1 in trace.disturbance_windows:
        in_push |= (t >= t0) & (t < t1 + RECOVERY_S)  # the disturbance and its recovery
    free = steady & ~in_push
    if not free.any():  # a run shorter than the start-up: measure what there is
        free = ~in_push if (~in_push).any() else np.ones_like(t, bool)
    e_piston = stroke_error_m(trace, plant)
    joints = {}
    for j, joint in enumerate(trace.axes):
        err_deg = np.degrees(trace[joint] - trace[joint + "_ref"])
        joints[joint] = dict(
            rmse_deg=float(np.sqrt(np.mean(err_deg[free] ** 2))),
            rmse_piston_mm=1e3 * float(np.sqrt(np.mean(e_piston[j][free] ** 2))),
            max_abs_error_deg=float(np.max(np.abs(err_deg[free]))),
            max_deflection_deg=float(np.max(np.abs(err_deg[in_push]))) if in_push.any() else 0.0,
            controller=trace.controllers[j],
        )
    mpc = [m for m in trace.run_metrics if "mpc_steps" in m]
    solve, kernel = (np.concatenate([np.asarray(getattr(ax.controller, key)) for ax in axes
                                     if getattr(ax.controller, key, None)] or [np.zeros(1)])
                     for key in ("solve_us", "kernel_us"))
    metrics: dict[str, Any] = {
        "scenario": scn.name, "duration_s": trace.duration_s, "wall_s": trace.wall_s,
        "real_time_factor": trace.real_time_factor,
        "compiled_tick_fraction": trace.compiled_ticks / max(len(trace["t"]), 1), "joints": joints,
        "max_interaction_force_n": float(max(np.max(trace["push_n"]), np.max(trace["contact_n"]))),
        "max_contact_force_n": float(np.max(trace["contact_n"])),
        "mpc": dict(solve_us_median=float(np.median(solve)), solve_us_p99=float(np.percentile(solve, 99)),
                    # the whole step in the compiled kernel (lean_step_at in the compiled ticks)
                    kernel_us_median=float(np.median(kernel)),
                    kernel_us_p99=float(np.percentile(kernel, 99)),
                    infeasible_steps=int(sum(m["mpc_infeasible_steps"] for m in mpc)),
                    fallback_steps=int(sum(m["mpc_fallback_steps"] for m in mpc)),
                    band_violation_steps=int(sum(m.get("mpc_band_violation_steps", 0) for m in mpc))),
        "min_moment_arm_mm": 1e3 * float(np.min(np.abs(plant.moment_arms(
            np.array([np.min(trace["theta13"]), np.mean(trace["theta35"])]))))),
    }
    if not all(math.isfinite(v["rmse_deg"]) for v in joints.values()):
        raise ValueError(f"scenario {scn.name!r}: non-finite tracking error")
    return metrics


# -- a user's robot (pneuarm.plants.custom) --------------------------------------------------
def build_custom_run(scn: ScenarioSpec):
    """(plant, axis loops, events, x0) of a custom-robot scenario: one joint controller per
    cylinder, in joint units through MuJoCo's moment arms."""
    from pneuarm.control.base import registry
    from pneuarm.plants.custom.plant import CustomPlant
    from pneuarm.sim.adapters import JointAdapter

    plant = CustomPlant(scn.plant_params, scn.sensors)
    axes = []
    for name in plant.robot.axes:
        axis = scn.axes[name]
        ctrl = registry()[axis.controller](axis.controller_params)
        axes.append(AxisLoop(ctrl, axis.reference, JointAdapter(ctrl, axis.feedforward, axis.model_update_s)))
    return plant, axes, list(scn.events), None


def push_deflections(trace: Trace, plant, events) -> list[dict[str, Any]]:
    """Per push: the axis loads J^T F it applies, the deflection it causes and the stiffness
    bound's prediction (load / K_max), per axis.

    The deflection is the mean tracking error over the second half of the push's plateau less
    the mean error over the second before the push; J^T F is taken at the mean configuration
    of that half (``plant.push_torques``).
    """
    from pneuarm.sim.events import Push

    t, out = trace["t"], []
    for push in (e for e in events if isinstance(e, Push)):
        t1 = push.start_s + push.duration_s - push.ramp_s
        hold = (t >= 0.5 * (push.start_s + push.ramp_s + t1)) & (t < t1)
        before = (t >= push.start_s - 1.0) & (t < push.start_s)
        if not hold.any() or not before.any():
            continue
        q = np.array([np.mean(trace[a][hold]) for a in trace.axes])
        loads = plant.push_torques(push.link, np.asarray(push.force_n), q)
        row: dict[str, Any] = {"link": push.link, "start_s": push.start_s, "force_n": list(push.force_n),
                               "axes": {}}
        for j, a in enumerate(trace.axes):
            err = trace[a] - trace[a + "_ref"]
            deflection = float(np.mean(err[hold]) - np.mean(err[before]))
            k_max = float(np.mean(trace[a + "_k_max"][hold]))
            k_max = k_max if math.isfinite(k_max) else None  # a controller without a bound
            row["axes"][a] = dict(load=float(loads[j]), deflection=deflection, k_max=k_max,
                                  predicted=float(loads[j] / k_max) if k_max else None,
                                  stiffness=float(loads[j] / deflection) if deflection else None)
        out.append(row)
    return out


def custom_metrics(scn: ScenarioSpec, trace: Trace, plant, axes: list[AxisLoop]) -> dict[str, Any]:
    """Tracking per axis (deg or mm) outside the pushes, and each push's deflection against the
    stiffness bound (``push_deflections``; rad or m, N m or N)."""
    t = trace["t"]
    in_push = np.zeros_like(t, bool)
    for t0, t1 in trace.disturbance_windows:
        in_push |= (t >= t0) & (t < t1 + RECOVERY_S)
    free = (t >= SETTLE_S) & ~in_push
    if not free.any():
        free = ~in_push if (~in_push).any() else np.ones_like(t, bool)
    joints = {}
    for j, (a, unit) in enumerate(zip(trace.axes, plant.robot.units)):
        scale, shown = (180 / math.pi, "deg") if unit == "rad" else (1e3, "mm")
        err = scale * (trace[a] - trace[a + "_ref"])
        joints[a] = {f"rmse_{shown}": float(np.sqrt(np.mean(err[free] ** 2))),
                     f"max_abs_error_{shown}": float(np.max(np.abs(err[free]))),
                     f"max_deflection_{shown}": float(np.max(np.abs(err[in_push]))) if in_push.any() else 0.0,
                     "controller": trace.controllers[j]}
    mpc = [m for m in trace.run_metrics if "mpc_steps" in m]
    metrics: dict[str, Any] = {
        "scenario": scn.name, "robot": plant.robot.name, "duration_s": trace.duration_s,
        "wall_s": trace.wall_s, "real_time_factor": trace.real_time_factor,
        "compiled_tick_fraction": trace.compiled_ticks / max(len(trace["t"]), 1), "seed": scn.seed,
        "joints": joints, "pushes": push_deflections(trace, plant, scn.events),
        "max_push_n": float(np.max(trace["push_n"])),
        "mpc": dict(infeasible_steps=int(sum(m["mpc_infeasible_steps"] for m in mpc)),
                    fallback_steps=int(sum(m["mpc_fallback_steps"] for m in mpc))),
    }
    if not all(math.isfinite(next(iter(v.values()))) for v in joints.values()):
        raise ValueError(f"scenario {scn.name!r}: non-finite tracking error")
    return metrics


PLANTS = {"testbed": (build_testbed_run, testbed_metrics), "arm": (build_arm_run, arm_metrics),
          "custom": (build_custom_run, custom_metrics)}
"""Plant name -> (build the run from a scenario, its metrics)."""
