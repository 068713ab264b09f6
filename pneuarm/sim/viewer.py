"""The closed loop live in MuJoCo's passive viewer: ``pneuarm view``.

Any plant that steps a MuJoCo model (``plant.model``, ``plant.data``) runs here through the
same ticks as ``run_loop`` (:class:`pneuarm.sim.loop.ClosedLoop`: events, controllers,
force loops, the plant's substeps), compiled where the loop allows (:class:`ViewTicks`), paced
to the wall clock, while the viewer's own thread draws ``plant.data``. Each frame's ticks are
the simulated time due by the wall clock; the trajectory is ``run_loop``'s, whatever the frames
(tests/test_viewer.py). The stats and the overlay give the physics' and the drawing's share of
a frame separately (:class:`ViewStats`):

- a mouse perturbation (double-click a body, then Ctrl + right-drag to pull it) acts as a
  force on that body: ``viewer.sync()`` writes MuJoCo's perturbation spring into
  ``data.xfrc_applied``, which the plant's substeps (``mj_step``) apply and never overwrite,
  so the pull is felt through the controllers' compliance; the pull and its force are shown;
- the scenario's pushes are drawn as arrows at their sites, a model without a floor gets one
  (``render.add_floor``);
- keys: Space pauses and resumes; Up / Down multiply / divide the stiffness bound
  stiffness bound (``Controller.stiffness_bound``) of every axis controller that has one by ``BOUND_STEP`` (as a
  ``BoundChange`` event does); 1-9 select one axis for Up / Down, 0 all axes.

It opens ready: the side panels hidden (``show_ui``), the model's front camera from the first
frame (:func:`open_on_front_view`), a compact overlay of time, state and the bounds with their
units (N/m on a piston axis, N m/rad on a joint) at the bottom and the keys at the top. The
viewer's own keys keep working (its Space toggles its own, unused pause flag).
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from pneuarm.sim.loop import AxisLoop, ClosedLoop, TickRecord
from pneuarm.sim.render import add_floor, add_push_arrows, view_pose

BOUND_STEP = 1.5  # factor of one Up / Down key press on the stiffness bound
FRAME_S = 1.0 / 60.0  # the viewer is synced at about 60 Hz, or less (FramePacer)
MAX_FRAME_S = 0.2  # the longest frame the pacer stretches to (5 frames a second)
# the window thread takes the viewer's lock once a frame, in this gap between the loop's holds
# (it then prepares its scene, unlocks and draws while the next frame's ticks run)
DRAW_GAP_S = 0.002
PHYSICS_SHARE = 0.5  # frames are stretched while the ticks take more of the wall time than this
DRAW_SHARE = 0.25  # ... and the drawing's CPU more than this share of it (software OpenGL)
STRETCH = 1.25  # per frame
# a loop slower than real time drops behind by at most this, then runs slow, this much simulated
# time per frame: a frame that takes long to draw (software GL: 60-100 ms at 640 x 480) is
# caught up with in the next one's ticks, so the physics keeps real time with fewer frames
MAX_LAG_S = 0.25
KEY_SPACE, KEY_UP, KEY_DOWN, KEY_0 = 32, 265, 264, 48  # GLFW key codes
RECORD_WINDOW_S = 10.0  # the ticks' rows (unused here) are kept for this long, then dropped


@dataclass
class ViewStats:
    """What a viewing session did (for the caller and the tests).

    ``physics_s`` is the wall time of the ticks (the loop's thread, the viewer waiting);
    ``draw_cpu_s`` the CPU time of the viewer's window thread drawing and of the threads its
    OpenGL starts (:class:`DrawClock`), which compete with the physics for the cores. Real time is out of reach when ``physics_ms`` alone exceeds the
    frame time ``frame_ms`` at 1x (the physics limits), or when the drawing's CPU leaves the
    physics too little of the machine (the drawing limits).
    """

    sim_s: float = 0.0
    wall_s: float = 0.0
    frames: int = 0
    max_perturb_n: float = 0.0  # largest perturbation force the mouse applied
    bounds: list[float] = field(default_factory=list)  # stiffness bounds at the end
    physics_s: float = 0.0  # wall time of the ticks
    draw_cpu_s: float = 0.0  # CPU time of the viewer's threads (drawing)
    ticks: int = 0
    compiled_ticks: int = 0  # of them in compiled code

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.nan

    def _per_frame_ms(self, seconds: float) -> float:
        return 1e3 * seconds / self.frames if self.frames else math.nan

    @property
    def frame_ms(self) -> float:
        """Wall time of one frame of the loop (its ticks, the overlay, the sync, the wait)."""
        return self._per_frame_ms(self.wall_s)

    @property
    def physics_ms(self) -> float:
        """Wall time of one frame's ticks."""
        return self._per_frame_ms(self.physics_s)

    @property
    def draw_cpu_ms(self) -> float:
        """CPU time of the drawing threads per frame."""
        return self._per_frame_ms(self.draw_cpu_s)

    def summary(self) -> str:
        """One line: real-time factor, frames, and per frame its time, physics and drawing."""
        share = self.compiled_ticks / self.ticks if self.ticks else math.nan
        return (f"{self.real_time_factor:.2f}x real time, {self.frames} frames of {self.frame_ms:.1f} ms: "
                f"physics {self.physics_ms:.1f} ms ({share:.0%} of the ticks compiled), "
                f"drawing {self.draw_cpu_ms:.1f} ms CPU a frame")


class ViewTicks:
    """The ticks of a started :class:`ClosedLoop` up to the one due, compiled where the loop
    allows (``ClosedLoop.run_ticks``: the same trajectory as ``run_loop``'s whatever the
    stops). The rows the ticks write (the viewer reads ``plant.data``) go to a record indexed
    by tick that is renewed every ``window_s`` of simulated time: its memory is lazily
    allocated, so what is held stays that window's rows."""

    def __init__(self, loop: ClosedLoop, window_s: float = RECORD_WINDOW_S) -> None:
        self.loop, self.i, self.compiled = loop, 0, 0
        self._window = max(int(round(window_s * loop.fast_hz)), 1)
        self._rec: TickRecord | None = None
        self._end = 0

    def run_to(self, due: int) -> None:
        """Ticks ``i .. due - 1``."""
        if due <= self.i:
            return
        if self._rec is None or due > self._end:
            self._end = due + self._window
            self._rec = TickRecord(self.loop.plant, len(self.loop.axes), self._end, self.loop.fast_hz,
                                   self.loop.fast_hz / self._window)
        self.compiled += self.loop.run_ticks(self.i, due, self._rec)
        self.i = due


class Keys:
    """The key callback (called on the viewer's thread): pause and stiffness-bound requests."""

    def __init__(self, n_axes: int) -> None:
        self.n_axes = n_axes
        self.paused = False
        self.axis: int | None = None  # None: all axes
        self._lock = threading.Lock()
        self._factors: list[tuple[int | None, float]] = []

    def __call__(self, key: int) -> None:
        if key == KEY_SPACE:
            self.paused = not self.paused
        elif key in (KEY_UP, KEY_DOWN):
            with self._lock:
                self._factors.append((self.axis, BOUND_STEP if key == KEY_UP else 1.0 / BOUND_STEP))
        elif KEY_0 <= key <= KEY_0 + 9:
            k = key - KEY_0
            self.axis = None if k == 0 or k > self.n_axes else k - 1

    def take(self) -> list[tuple[int | None, float]]:
        """The bound changes asked for since the last call."""
        with self._lock:
            out, self._factors = self._factors, []
        return out


def bound_unit(axis_unit: str) -> str:
    """The unit of a stiffness bound on an axis in ``axis_unit`` ("m" or "rad")."""
    return "N m/rad" if axis_unit == "rad" else "N/m"


def scale_bounds(loop: ClosedLoop, axis: int | None, factor: float, units: Sequence[str]) -> list[str]:
    """Multiply the stiffness bound of ``axis`` (None: every axis) by ``factor``; messages
    (``units``: each axis's unit, "m" or "rad")."""
    notes = []
    for j, ax in enumerate(loop.axes):
        if axis is not None and j != axis:
            continue
        k = ax.controller.stiffness_bound()
        if math.isnan(k):
            notes.append(f"{loop.names[j]}: controller {ax.controller.name!r} has no stiffness bound")
            continue
        ax.controller.set_stiffness_bound(k * factor)
        loop.k_max[j] = ax.controller.stiffness_bound()
        notes.append(f"{loop.names[j]}: K_max {loop.k_max[j]:.4g} {bound_unit(units[j])}")
    return notes


def look_through_front_camera(cam: mujoco.MjvCamera, model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Point the viewer's free camera (still turnable with the mouse) as the model's front
    camera looks (:func:`pneuarm.sim.render.view_pose`: its eye and direction, the look-at
    point where it passes the model's bodies)."""
    eye, target, _ = view_pose(model, data)
    forward = target - eye
    dist = float(np.linalg.norm(forward))
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = target
    cam.distance = dist
    cam.azimuth = math.degrees(math.atan2(forward[1], forward[0]))
    cam.elevation = math.degrees(math.asin(max(-1.0, min(1.0, forward[2] / dist))))


def open_on_front_view(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Make MuJoCo's default free camera (the viewer's first frame, and its reset) the front
    view: ``stat.center``, ``stat.extent`` and the visual azimuth and elevation, which only the
    visualisation reads (the viewer frames the model by them)."""
    cam = mujoco.MjvCamera()
    look_through_front_camera(cam, model, data)
    model.stat.center[:] = cam.lookat
    model.stat.extent = cam.distance / 1.5  # mjv_defaultFreeCamera: distance = 1.5 extent
    model.vis.global_.azimuth, model.vis.global_.elevation = cam.azimuth, cam.elevation


class FramePacer:
    """How long a frame lasts: ``FRAME_S``, stretched by ``STRETCH`` a frame (the viewer draws
    fewer frames, each frame's ticks cover more simulated time) while the ticks take more
    than ``PHYSICS_SHARE`` of the frame and the drawing's CPU more than ``DRAW_SHARE`` of it:
    drawing in software (2 cores, the rasteriser's threads) takes the CPU the physics needs
    to keep real time. Shortened again once the ticks take less than half that share; at
    most ``MAX_FRAME_S``."""

    def __init__(self) -> None:
        self.frame_s = FRAME_S

    def update(self, wall_s: float, physics_s: float, draw_cpu_s: float) -> float:
        """The next frame's length after one of ``wall_s`` whose ticks took ``physics_s`` and
        whose drawing ``draw_cpu_s`` of CPU."""
        if physics_s > PHYSICS_SHARE * wall_s and draw_cpu_s > DRAW_SHARE * wall_s:
            self.frame_s = min(self.frame_s * STRETCH, MAX_FRAME_S)
        elif physics_s < 0.5 * PHYSICS_SHARE * wall_s:
            self.frame_s = max(self.frame_s / STRETCH, FRAME_S)
        return self.frame_s


class DrawClock:
    """CPU seconds of the threads started after it was made: the viewer's window thread and
    the ones its OpenGL starts (software OpenGL rasterises in its own threads). Read from
    ``/proc/self/task`` (Linux; an ended thread keeps its last reading); elsewhere the
    process's CPU but the calling thread's, which also holds library worker threads (BLAS)."""

    TASKS = Path("/proc/self/task")

    def __init__(self) -> None:
        self._proc = self.TASKS.is_dir()
        self._before = self._tasks()
        self._seen: dict[str, float] = {}
        self._base = time.process_time() - time.thread_time()

    def _tasks(self) -> set[str]:
        return {t.name for t in self.TASKS.iterdir()} if self._proc else set()

    def cpu_s(self) -> float:
        if not self._proc:
            return time.process_time() - time.thread_time() - self._base
        for tid in self._tasks() - self._before:
            try:  # schedstat: ns on a CPU, ns waiting, time slices
                self._seen[tid] = int((self.TASKS / tid / "schedstat").read_text().split()[0]) * 1e-9
            except (OSError, ValueError, IndexError):  # ended meanwhile, or no schedstat
                pass
        return sum(self._seen.values())


class _Recent:
    """Frame time, physics and drawing per frame (ms) over the last second of frames (the
    session's means until a second has passed)."""

    def __init__(self) -> None:
        self._mark: tuple | None = None
        self._ms: tuple[float, float, float] | None = None

    def update(self, stats: ViewStats) -> tuple[float, float, float]:
        now = (stats.frames, stats.wall_s, stats.physics_s, stats.draw_cpu_s)
        if self._mark is None:
            self._mark = now
        elif now[1] - self._mark[1] >= 1.0 and now[0] > self._mark[0]:
            n = now[0] - self._mark[0]
            self._ms = tuple(1e3 * (a - b) / n for a, b in zip(now[1:], self._mark[1:]))
            self._mark = now
        return self._ms or (stats.frame_ms, stats.physics_ms, stats.draw_cpu_ms)


def _overlay(loop: ClosedLoop, t: float, keys: Keys, rtf: float, perturb_n: float,
             units: Sequence[str], frame_ms: Sequence[float]) -> list[tuple]:
    """The overlay: time, the last second's frame time and its physics and drawing
    (``frame_ms``, ms), bounds and mouse force at the bottom left; the keys at the top."""
    axes = "all axes" if keys.axis is None else loop.names[keys.axis]
    left = ["time", "frame", *(f"K_max {n}" for n in loop.names), "mouse force"]
    right = [f"{t:.2f} s  ({rtf:.2f}x real time, {'paused' if keys.paused else 'running'})",
             f"{frame_ms[0]:.0f} ms: physics {frame_ms[1]:.0f}, drawing {frame_ms[2]:.0f}"]
    right += [f"{k:.4g} {bound_unit(u)}" if math.isfinite(k) else "-" for k, u in zip(loop.k_max, units)]
    right += [f"{perturb_n:.1f} N"]
    small = mujoco.mjtFontScale.mjFONTSCALE_100
    keys_left = ["Up / Down", "1-9, 0", "Space", "Ctrl + right-drag"]
    keys_right = [f"K_max x or / {BOUND_STEP:g} ({axes})", "one axis, all axes", "pause", "pull a body"]
    return [(small, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, "\n".join(left), "\n".join(right)),
            (small, mujoco.mjtGridPos.mjGRID_TOPLEFT, "\n".join(keys_left), "\n".join(keys_right))]


def view_loop(plant, axes: Sequence[AxisLoop], *, events: Sequence = (), seed: int = 0,
              x0: Sequence[float] | None = None, fast_hz: float = 1000.0,
              duration_s: float | None = None, realtime: float = 1.0,
              launch: Callable | None = None,
              on_frame: Callable[[object, ViewStats], None] | None = None,
              show_ui: bool = False) -> ViewStats:
    """Run the closed loop in the passive viewer until its window closes (or ``duration_s``).

    Parameters
    ----------
    plant, axes, events, seed, x0, fast_hz : as for ``run_loop``.
    duration_s : stop after this many simulated seconds (None: until the window is closed).
    realtime : simulated seconds per wall second (1 = real time).
    launch : the viewer factory (default ``mujoco.viewer.launch_passive``).
    on_frame : called as ``on_frame(handle, stats)`` after every viewer sync.
    show_ui : show the viewer's side panels (hidden by default: they cover most of a small window).
    """
    if not (realtime > 0 and math.isfinite(realtime)):
        raise ValueError(f"realtime = {realtime}: must be a positive finite number")
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise ValueError(f"duration_s = {duration_s}: must be a positive finite number")
    if launch is None:
        import glfw
        import mujoco.viewer

        # the viewer's thread would end the process (mju_error) if GLFW cannot start: check here
        if not glfw.init():
            raise ValueError(f"cannot open a window on DISPLAY={os.environ.get('DISPLAY', '')!r} "
                             "(GLFW does not start there)")
        launch = mujoco.viewer.launch_passive
    model, data = plant.model, plant.data
    loop = ClosedLoop(plant, axes, events=events, fast_hz=fast_hz, keep_diagnostics=False)
    loop.start(np.random.default_rng(seed), x0)
    ticks, keys, stats, recent = ViewTicks(loop), Keys(len(axes)), ViewStats(), _Recent()
    pacer = FramePacer()
    n_end = None if duration_s is None else int(round(duration_s * fast_hz))
    units = [ax.unit for ax in plant.axes]
    open_on_front_view(model, data)
    before, draw_clock = set(threading.enumerate()), DrawClock()
    with launch(model, data, key_callback=keys, show_left_ui=show_ui, show_right_ui=show_ui) as handle:
        with handle.lock():
            look_through_front_camera(handle.cam, model, data)
        wall0, cpu0 = time.perf_counter(), draw_clock.cpu_s()
        clock_i, clock_wall = 0, wall0  # the tick that is due at wall time clock_wall
        while handle.is_running() and (n_end is None or ticks.i < n_end):
            frame_start = time.perf_counter()
            for axis, factor in keys.take():
                for note in scale_bounds(loop, axis, factor, units):
                    print(f"pneuarm view: {note}", flush=True)
            if keys.paused:
                clock_i, clock_wall = ticks.i, frame_start
            else:
                due = clock_i + int((frame_start - clock_wall) * realtime * fast_hz)
                if due - ticks.i > MAX_LAG_S * realtime * fast_hz:  # slower than real time: do not catch up
                    clock_i, clock_wall = ticks.i, frame_start
                    due = ticks.i + int(MAX_LAG_S * realtime * fast_hz)
                if n_end is not None:
                    due = min(due, n_end)
                with handle.lock():  # the viewer draws between, never during, ticks
                    t0 = time.perf_counter()
                    ticks.run_to(due)
                    stats.physics_s += time.perf_counter() - t0
            pert = float(np.linalg.norm(data.xfrc_applied[:, :3], axis=1).max()) if model.nbody else 0.0
            stats.max_perturb_n = max(stats.max_perturb_n, pert)
            stats.sim_s, stats.ticks, stats.compiled_ticks = ticks.i / fast_hz, ticks.i, ticks.compiled
            if not handle.is_running():  # closed while the loop stepped
                break
            handle.set_texts(_overlay(loop, stats.sim_s, keys, stats.real_time_factor, pert, units,
                                      recent.update(stats)))
            scene = getattr(handle, "user_scn", None)
            if scene is not None:  # a floor if the model has none, the scenario's pushes as arrows
                with handle.lock():
                    scene.ngeom = 0
                    add_floor(scene, model)
                    add_push_arrows(scene, model, data, events, stats.sim_s)
            handle.sync()  # applies the mouse perturbation to data.xfrc_applied
            stats.frames += 1
            if on_frame is not None:
                on_frame(handle, stats)
            with handle.lock():  # the window thread waits: it draws (at most) once a frame
                rest = pacer.frame_s - (time.perf_counter() - frame_start) - DRAW_GAP_S
                if rest > 0:
                    time.sleep(rest)
            time.sleep(DRAW_GAP_S)  # it takes the lock, then draws unlocked
            last = (stats.wall_s, stats.physics_s, stats.draw_cpu_s)
            stats.wall_s, stats.draw_cpu_s = time.perf_counter() - wall0, draw_clock.cpu_s() - cpu0
            pacer.update(*(a - b for a, b in zip((stats.wall_s, stats.physics_s, stats.draw_cpu_s), last)))
        stats.bounds = [float(k) for k in loop.k_max]
    # the window's thread tears down its GL context after the handle closes: wait for it, or
    # GLFW's exit handler terminates under it (a segfault at interpreter exit)
    for thread in set(threading.enumerate()) - before:
        thread.join(timeout=10.0)
    return stats
