"""``pneuarm bench robots``: the bundled robots under ``plant.preset = "hardware"`` and with
strikes against the same runs without (wall-time ratios in one process, issue 27's goal <=
1.2), the robot stepping its model alone between strikes against the model with the hand
throughout, the preset's pieces one at a time on pendulum-hold (where its cost goes), MuJoCo's
own cost of the parked hand on that model (``bench_hand``), and what
``pneuarm view`` spends per frame on each robot: physics (the viewer's ticks) and drawing (a
640 x 480 frame offscreen).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from pneuarm.params import HARDWARE_PRESET

HARDWARE = ("plant.preset=hardware",)
_PRESET = HARDWARE_PRESET["custom"]
# the preset's pieces, each alone as the keys the preset sets: the sensors (noise, A/D steps,
# offsets, bandwidth, differentiated velocity), the output delay, each valve and chamber option
PRESET_PIECES = {"sensors": tuple(f"sensors.{k}={v}" for k, v in _PRESET["sensors"].items()),
                 **{k.rpartition(".")[2]: (f"plant.{k}={v}",) for k, v in _PRESET["plant"].items()}}
# three strikes of the hand on the pendulum's load, from above (pneuarm.plants.hand)
STRIKES = tuple(f"impacts.{k}.{f}" for k, t in enumerate((1.0, 4.0, 7.0))
                for f in ("link=load", f"start_s={t}", "speed_m_per_s=0.5", "direction=[0,0,-1]"))
# (label, scenario, duration s, sets of the run, sets of its baseline, drop its events, the
# baseline's robot steps alone between strikes: CustomPlant's ``alone``)
RATIO_RUNS = (
    ("pendulum-hold, plant.preset=hardware", "pendulum-hold", 10.0, HARDWARE, (), False, True),
    ("leg-hold, plant.preset=hardware", "leg-hold", 10.0, HARDWARE, (), False, True),
    ("pendulum-hold, preset and 3 strikes / ideal, none", "pendulum-hold", 10.0, HARDWARE + STRIKES,
     (), False, True),
    ("pendulum-hold, preset and 3 strikes: robot alone between strikes / with the hand throughout",
     "pendulum-hold", 10.0, HARDWARE + STRIKES, HARDWARE + STRIKES, False, False),
    ("arm-impacts, strikes / none", "arm-impacts", 16.0, (), (), True, True),
    *((f"pendulum-hold, preset piece: {piece}", "pendulum-hold", 10.0, sets, (), False, True)
      for piece, sets in PRESET_PIECES.items()),
)
VIEW_ROBOTS = ("arm-track", "leg-hold", "pendulum-hold", "tilt-reach", "testbed-sine")
VIEW_FRAME_S = 1.0 / 60.0  # pneuarm.sim.viewer.FRAME_S
VIEW_SIZE = (480, 640)


def _run(name: str, duration_s: float, sets, no_events: bool = False, alone: bool = True):
    """A scenario's run (``run_loop`` after the scenario's warm-up): its trace. ``alone=False``:
    a user's robot with strikes steps its model with the hand throughout."""
    from pneuarm.plants.custom.plant import CustomPlant
    from pneuarm.scenarios.run import build_run, warm_up
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.loop import run_loop

    scn = load_scenario(name, [f"duration_s={duration_s:g}", *sets])
    plant, axes, events, x0 = build_run(scn)
    if not alone and isinstance(plant, CustomPlant):
        plant = CustomPlant(plant.robot, plant.sensors, strikes=plant.hand is not None, alone=False)
    events = [] if no_events else events
    warm_up(scn, plant, axes, events, x0)  # numba loads what the run calls
    return run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0)


def bench_ratios(repeats: int = 5) -> list[dict[str, Any]]:
    """Per ``RATIO_RUNS`` row: the best wall time of ``repeats`` runs with the option and
    without it (interleaved), their ratio and the compiled tick fractions."""
    rows = []
    for label, name, dur, sets, base_sets, drop, base_alone in RATIO_RUNS:
        walls: dict[str, list[float]] = {"with": [], "without": []}
        fraction = {}
        for _ in range(repeats):
            for key, s, no_ev, alone in (("with", sets, False, True), ("without", base_sets, drop, base_alone)):
                tr = _run(name, dur, s, no_ev, alone)
                walls[key].append(tr.wall_s)
                fraction[key] = tr.compiled_ticks / len(tr["t"])
        w, wo = min(walls["with"]), min(walls["without"])
        rows.append(dict(run=label, sim_s=dur, wall_s=w, baseline_wall_s=wo, ratio=w / wo,
                         compiled_tick_fraction=fraction["with"],
                         baseline_compiled_tick_fraction=fraction["without"]))
    return rows


def bench_hand(substeps: int = 40000, repeats: int = 5) -> dict[str, Any]:
    """MuJoCo's own cost of the parked hand: bare ``mj_step`` of pendulum-hold's model with the
    hand (its run with ``STRIKES``) and without, at rest, best of ``repeats`` interleaved runs
    of ``substeps`` (us a substep)."""
    import mujoco

    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    plants = {key: build_run(load_scenario("pendulum-hold", list(sets)))[0]
              for key, sets in (("with", STRIKES), ("without", ()))}
    best = {key: math.inf for key in plants}
    for _ in range(repeats):
        for key, plant in plants.items():
            model, data = plant.model, mujoco.MjData(plant.model)
            mujoco.mj_forward(model, data)
            t0 = time.perf_counter()
            for _ in range(substeps):
                mujoco.mj_step(model, data)
            best[key] = min(best[key], (time.perf_counter() - t0) / substeps)
    return {"substep_us_with_hand": 1e6 * best["with"], "substep_us_without": 1e6 * best["without"],
            "ratio": best["with"] / best["without"]}


def _view_physics_s(plant, axes, events, seed, x0, sim_s: float) -> float:
    """Wall seconds of ``sim_s`` of the viewer's ticks (``pneuarm.sim.viewer.ViewTicks``:
    compiled where the loop allows), stopped every ``VIEW_FRAME_S`` as the viewer's frames."""
    from pneuarm.sim.loop import ClosedLoop
    from pneuarm.sim.viewer import ViewTicks

    loop = ClosedLoop(plant, axes, events=events, keep_diagnostics=False)
    loop.start(np.random.default_rng(seed), x0)
    ticks = ViewTicks(loop)
    n, per_frame = int(round(sim_s * 1000.0)), int(round(VIEW_FRAME_S * 1000.0))
    t0 = time.perf_counter()
    for due in range(per_frame, n + per_frame, per_frame):
        ticks.run_to(min(due, n))
    return time.perf_counter() - t0


def _frame_s(plant, frames: int, shadows: bool) -> float:
    """Mean wall seconds of one 640 x 480 frame of the plant offscreen (the scene updated
    from its data, the floor added, drawn and read back), its lights casting shadows or not."""
    from pneuarm.sim.render import add_floor, camera_of, offscreen_renderer

    model = plant.model
    cast = model.light_castshadow.copy()
    model.light_castshadow[:] = shadows
    renderer = offscreen_renderer(model, *VIEW_SIZE)
    camera = camera_of(model)
    try:
        renderer.update_scene(plant.data, camera=camera)
        renderer.render()  # the first frame uploads the model
        t0 = time.perf_counter()
        for _ in range(frames):
            renderer.update_scene(plant.data, camera=camera)
            add_floor(renderer.scene, model)
            renderer.render()
        return (time.perf_counter() - t0) / frames
    finally:
        renderer.close()
        model.light_castshadow[:] = cast


def bench_view(sim_s: float = 2.0, frames: int = 60) -> list[dict[str, Any]]:
    """Per bundled robot (``VIEW_ROBOTS``): the physics of one viewer frame (1/60 s of
    simulated time) in the viewer's ticks and in one ``run_loop``, and the
    drawing of one 640 x 480 frame with shadows off (the arm's light settings) and on."""
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario

    rows = []
    for name in VIEW_ROBOTS:
        scn = load_scenario(name)
        plant, axes, events, x0 = build_run(scn)
        _view_physics_s(plant, axes, events, scn.seed, x0, 0.05)  # warm-up
        viewer_s = _view_physics_s(plant, axes, events, scn.seed, x0, sim_s)
        compiled_s = _run(name, sim_s, ()).wall_s
        per_frame = VIEW_FRAME_S / sim_s
        frame_off, frame_on = _frame_s(plant, frames, False), _frame_s(plant, frames, True)
        physics = viewer_s * per_frame
        rows.append(dict(robot=name, shadow_lights=int(plant.model.light_castshadow.sum()), physics_ms=1e3 * physics, compiled_physics_ms=1e3 * compiled_s * per_frame,
                         frame_ms=1e3 * frame_off, frame_shadows_ms=1e3 * frame_on,
                         physics_real_time_factor=VIEW_FRAME_S / physics))
    return rows


def format_tables(ratios: list[dict[str, Any]], view: list[dict[str, Any]]) -> str:
    """The two tables as Markdown."""
    lines = ["| run | wall s | without | ratio | compiled ticks (with / without) |", "|---|---|---|---|---|"]
    lines += [f"| {r['run']} ({r['sim_s']:g} s) | {r['wall_s']:.3f} | {r['baseline_wall_s']:.3f} | "
              f"{r['ratio']:.2f} | {r['compiled_tick_fraction']:.3f} / {r['baseline_compiled_tick_fraction']:.3f} |"
              for r in ratios]
    lines += ["", "| robot | lights casting shadows | physics per frame, viewer (ms) | compiled ticks (ms) | frame 640x480, shadows off (ms) | shadows on (ms) | physics real-time factor |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {v['robot']} | {v['shadow_lights']} | {v['physics_ms']:.1f} | {v['compiled_physics_ms']:.1f} | {v['frame_ms']:.1f} | "
              f"{v['frame_shadows_ms']:.1f} | {v['physics_real_time_factor']:.1f} |" for v in view]
    return "\n".join(lines)
