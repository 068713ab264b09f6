"""``pneuarm view``: the closed loop in MuJoCo's passive viewer, its keys and mouse force."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from fake_viewer import PULL_N, FakeViewer

from pneuarm.scenarios.run import build_run
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim import viewer
from pneuarm.sim.events import Push
from pneuarm.sim.loop import ClosedLoop, TickRecord, run_loop
from pneuarm.sim.viewer import (
    KEY_0,
    KEY_DOWN,
    KEY_SPACE,
    KEY_UP,
    FramePacer,
    Keys,
    ViewTicks,
    scale_bounds,
    view_loop,
)

ROOT = Path(__file__).resolve().parents[1]


def _arm_run(sets=()):
    return build_run(load_scenario("arm-track", ["joints.theta13.reference.amplitude_deg=0", *sets]))


def test_a_mouse_pull_acts_on_the_arm_as_a_push():
    """A pull held on link5 (the viewer's xfrc_applied at the body's centre of mass) moves the
    arm as a Push of the same force at link5's push site (its centre of mass) through the same
    loop; the plant's substeps keep the viewer's force (nothing overwrites xfrc_applied)."""
    duration = 0.4
    plant, axes, events, x0 = _arm_run()
    fake = FakeViewer(plant.model, plant.data, plant.model.body("link5").id, {})
    stats = view_loop(plant, axes, events=events, x0=x0, duration_s=duration, launch=fake,
                      realtime=5.0)
    assert stats.sim_s == pytest.approx(duration) and stats.max_perturb_n == pytest.approx(np.linalg.norm(PULL_N))
    viewed = plant.data.qpos.copy()
    plant2, axes2, events2, x02 = _arm_run()
    push = Push("link5", -1.0, 10.0, tuple(PULL_N), ramp_s=0.0)
    trace = run_loop(plant2, axes2, duration, events=[*events2, push], x0=x02)
    plant3, axes3, events3, x03 = _arm_run()
    still = run_loop(plant3, axes3, duration, events=events3, x0=x03)
    moved = abs(trace["theta35"][-1] - still["theta35"][-1])
    assert moved > np.radians(0.5), np.degrees(moved)  # the pull deflects the joint
    # equal but for where the force acts between ticks (the viewer's at every substep, the
    # push's at the tick's site position): within 1 % of the deflection
    np.testing.assert_allclose(viewed, plant2.data.qpos, atol=0.01 * moved)


@pytest.mark.parametrize("scenario", ["arm-push-link3", "pendulum-lift", "testbed-sine-noisy"])
def test_the_viewers_ticks_stopped_anywhere_are_run_loops(scenario):
    """The viewer's ticks (compiled where the loop allows), stopped at random frame ends and
    their record renewed within the run, leave the plant where ``run_loop`` does, bit for bit,
    with as many ticks compiled (the arm's and the pendulum's all but a few)."""
    spec = load_scenario(scenario, ["duration_s=1.2"])
    plant, axes, events, x0 = build_run(spec)
    loop = ClosedLoop(plant, axes, events=events, keep_diagnostics=False)
    loop.start(np.random.default_rng(spec.seed), x0)
    ticks, n = ViewTicks(loop, window_s=0.3), 1200
    for due in np.cumsum(np.random.default_rng(1).integers(1, 120, n)):
        ticks.run_to(min(int(due), n))
    plant2, axes2, events2, x02 = build_run(spec)
    trace = run_loop(plant2, axes2, spec.duration_s, events=events2, seed=spec.seed, x0=x02,
                     keep_diagnostics=False)
    assert ticks.i == n and ticks.compiled == trace.compiled_ticks
    if not scenario.startswith("testbed"):  # noisy sensors: Python ticks (today)
        assert ticks.compiled > 0.9 * n
    np.testing.assert_array_equal(plant.trace_row(), plant2.trace_row())
    np.testing.assert_array_equal(plant.data.qpos, plant2.data.qpos)
    np.testing.assert_array_equal(plant.data.qvel, plant2.data.qvel)


def _arm_bound_scaled_at(tick: int, factor: float, compiled: bool) -> np.ndarray:
    """arm-track's joint positions after 0.8 s, both bounds scaled by ``factor`` (the Up / Down
    keys' ``scale_bounds``) at ``tick``: through the viewer's ticks, or every tick in Python."""
    plant, axes, events, x0 = _arm_run()
    loop = ClosedLoop(plant, axes, events=events, keep_diagnostics=False)
    loop.start(np.random.default_rng(0), x0)
    units = [ax.unit for ax in plant.axes]
    if compiled:
        ticks = ViewTicks(loop)
        ticks.run_to(tick)
        scale_bounds(loop, None, factor, units)
        ticks.run_to(800)
        assert ticks.compiled > 700
    else:
        rec = TickRecord(plant, len(axes), 800, 1000.0, 1.0)
        loop.run_ticks(0, tick, rec, compiled=False)
        scale_bounds(loop, None, factor, units)
        loop.run_ticks(tick, 800, rec, compiled=False)
    return plant.data.qpos.copy()


def test_a_key_changed_bound_acts_in_the_compiled_ticks():
    """Up / Down between frames change what the compiled controller steps bound: the same
    joint positions as the Python ticks give, and not those of the unchanged bound."""
    viewed = _arm_bound_scaled_at(300, 0.2, True)
    np.testing.assert_array_equal(viewed, _arm_bound_scaled_at(300, 0.2, False))
    assert np.max(np.abs(viewed - _arm_bound_scaled_at(300, 1.0, True))) > 1e-4


class DrawingViewer(FakeViewer):
    """A windowless viewer with a drawing thread of its own that spends ``DRAW_CPU_S`` of CPU
    at every sync (a frame drawn) while the loop waits for it; a worker thread started before
    the viewer (as BLAS's) spends as much, and is not the drawing."""

    DRAW_CPU_S = 0.02

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.threads = [self._start()]  # the worker

    def __call__(self, *args, **kwargs):
        self.threads.append(self._start())  # the drawing
        return super().__call__(*args, **kwargs)

    def _start(self) -> tuple[threading.Event, threading.Event]:
        go, done = threading.Event(), threading.Event()
        threading.Thread(target=self._serve, args=(go, done), daemon=True).start()
        return go, done

    def _serve(self, go: threading.Event, done: threading.Event) -> None:
        while True:
            go.wait()
            go.clear()
            t0 = time.thread_time()
            while time.thread_time() - t0 < self.DRAW_CPU_S:
                pass
            done.set()

    def sync(self):
        super().sync()
        for go, done in self.threads:
            done.clear()
            go.set()
            done.wait()


def test_the_stats_tell_the_physics_from_the_drawing():
    """Per frame: the wall time, the ticks' wall time, and the CPU of the threads the viewer
    started (the drawing: 20 ms a frame here, not the older worker's); the arm's ticks ran
    compiled, as run_loop's do."""
    plant, axes, events, x0 = _arm_run()
    fake = DrawingViewer(plant.model, plant.data, None, {}, frames=15)
    stats = view_loop(plant, axes, events=events, x0=x0, launch=fake)
    assert stats.frames == 15 and stats.ticks == round(stats.sim_s * 1000) > 0
    assert stats.compiled_ticks > 0.9 * stats.ticks
    assert 1e3 * DrawingViewer.DRAW_CPU_S <= stats.draw_cpu_ms < 1.5e3 * DrawingViewer.DRAW_CPU_S
    assert stats.frame_ms == pytest.approx(1e3 * stats.wall_s / 15)
    assert 0.0 < stats.physics_s < stats.wall_s - 30 * DrawingViewer.DRAW_CPU_S  # not the drawing's wait
    line = stats.summary()
    assert f"{stats.frames} frames of {stats.frame_ms:.1f} ms: physics {stats.physics_ms:.1f} ms" in line
    assert f"drawing {stats.draw_cpu_ms:.1f} ms CPU a frame" in line


def test_frames_stretch_while_the_drawing_takes_the_physics_cpu():
    """Frames grow by STRETCH a frame (fewer drawn) while the ticks take most of a frame and
    the drawing's CPU a quarter or more of it, up to MAX_FRAME_S; not when the drawing costs
    no CPU (a GPU: fewer frames would not help the physics); back to FRAME_S once the ticks
    take less than a quarter."""
    FRAME_S, MAX_FRAME_S, STRETCH = viewer.FRAME_S, viewer.MAX_FRAME_S, viewer.STRETCH
    pacer = FramePacer()
    lengths = [pacer.update(0.1, 0.08, 0.05) for _ in range(30)]
    assert lengths[:3] == pytest.approx([FRAME_S * STRETCH ** k for k in (1, 2, 3)])
    assert lengths[-1] == MAX_FRAME_S
    assert pacer.update(0.1, 0.4, 0.05) == MAX_FRAME_S  # within the band: kept
    assert [pacer.update(0.1, 0.02, 0.05) for _ in range(30)][-1] == FRAME_S
    gpu = FramePacer()
    assert [gpu.update(0.1, 0.08, 0.001) for _ in range(5)] == [FRAME_S] * 5


def test_keys_scale_the_stiffness_bound_and_pause():
    plant, axes, events, x0 = _arm_run()
    k0 = [ax.controller.params.k_max_n_per_m for ax in axes]
    keys = {1: KEY_UP, 2: KEY_0 + 2, 3: KEY_DOWN, 4: KEY_DOWN, 5: KEY_SPACE}
    fake = FakeViewer(plant.model, plant.data, None, keys, frames=12)
    stats = view_loop(plant, axes, events=events, x0=x0, duration_s=1.0, launch=fake)
    # Up on both axes, then axis 2 selected and divided twice: k13 x 1.5, k35 / 1.5
    np.testing.assert_allclose(stats.bounds, [k0[0] * 1.5, k0[1] / 1.5])
    np.testing.assert_allclose([ax.controller.params.k_max_n_per_m for ax in axes], stats.bounds)
    assert stats.frames == 12 and stats.sim_s < 0.6  # paused from frame 5 (at most 0.1 s a frame)
    assert "paused" in fake.texts[0][3]  # the overlay says so
    k = Keys(2)
    k(KEY_0 + 9)  # no axis 9: all axes
    assert k.axis is None


def test_the_viewer_opens_ready_on_the_front_camera():
    """Side panels hidden, the first camera (MuJoCo's default free camera, also its reset) the
    MJCF's front view: from the front camera's eye along its line of sight; the overlay is two
    short blocks, the bounds with their joint unit."""
    plant, axes, events, x0 = _arm_run()
    fake = FakeViewer(plant.model, plant.data, None, {}, frames=2)
    view_loop(plant, axes, events=events, x0=x0, duration_s=0.1, launch=fake)
    assert fake.ui == (False, False)
    cam, front = fake.first_cam, plant.model.camera("front")
    assert (cam.azimuth, cam.elevation) == pytest.approx((90.0, 0.0), abs=1e-9)  # along +y, level
    el, az = np.radians(cam.elevation), np.radians(cam.azimuth)
    eye = np.asarray(cam.lookat) - cam.distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    np.testing.assert_allclose(eye, front.pos, atol=1e-9)
    (bottom, top) = fake.texts
    assert bottom[2].splitlines() == ["time", "frame", "K_max theta13", "K_max theta35", "mouse force"]
    assert bottom[3].splitlines()[2] == "1000 N m/rad" and "Space" in top[2]
    assert re.fullmatch(r"\d+ ms: physics \d+, drawing 0", bottom[3].splitlines()[1])  # no drawing thread
    assert all(len(line) <= 40 for block in (bottom, top) for line in block[3].splitlines())


def test_a_custom_robot_is_dressed_like_the_arm_and_moves_the_same():
    """The leg gets the arm's sky, the checker on its floor and no shadows; its run is the same
    bit for bit as on the undressed model (appearance only)."""
    import mujoco

    from pneuarm.plants.custom.robot import Robot
    from pneuarm.scenarios.run import simulate_scenario

    spec = load_scenario("leg-hold", ["duration_s=0.3"])
    plant, *_ = build_run(spec)
    m = plant.model
    assert any(m.tex_type[i] == mujoco.mjtTexture.mjTEXTURE_SKYBOX for i in range(m.ntex))
    floor = m.geom("floor")
    assert m.mat(floor.matid[0]).name == "floor" and not m.light_castshadow.any()
    dressed = simulate_scenario(spec)[1]
    compile_dressed = Robot.compile
    try:
        Robot.compile = lambda self: self.spec.copy().compile()
        bare = simulate_scenario(spec)[1]
    finally:
        Robot.compile = compile_dressed
    for col in ("hip", "knee", "hip_p_a", "knee_f"):
        np.testing.assert_array_equal(dressed[col], bare[col])


def _start_xvfb():
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("no virtual display: Xvfb is not installed (Debian package xvfb; not pip-installable)")
    read, write = os.pipe()
    proc = subprocess.Popen([xvfb, "-displayfd", str(write), "-screen", "0", "800x600x24", "-nolisten", "tcp"],
                            pass_fds=(write,), stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as f:
        display = ":" + f.readline().strip()
    from PIL import ImageGrab

    for _ in range(50):  # until the server takes connections (GLFW failed to start once)
        try:
            ImageGrab.grab(xdisplay=display)
            break
        except OSError:
            time.sleep(0.2)
    return proc, display


def test_view_under_a_virtual_display_shows_the_arm(tmp_path):
    """``pneuarm view`` runs 2 s of arm-track in a window on Xvfb: its screenshot shows the
    arm (the links' blue), the Up key (xdotool, where installed) raises the bound."""
    from PIL import ImageGrab

    xvfb, display = _start_xvfb()
    try:
        env = dict(os.environ, DISPLAY=display, PYTHONPATH=str(ROOT))
        view = subprocess.Popen([sys.executable, "-m", "pneuarm.cli", "view", "--duration", "2"],
                                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        best, pressed = None, False
        xdotool = shutil.which("xdotool")
        deadline = time.monotonic() + 300.0  # 2 s of arm time; generous for a loaded machine
        while view.poll() is None:
            if time.monotonic() > deadline:
                view.kill()
                pytest.fail("pneuarm view did not end within 300 s")
            time.sleep(0.5)
            shot = np.asarray(ImageGrab.grab(xdisplay=display), float)
            blue = np.sum((shot[..., 2] > 150) & (shot[..., 0] < 110) & (shot[..., 1] < 150))
            if best is None or blue > best[0]:
                best = (blue, shot.std())
            if xdotool and not pressed and blue > 0:
                pressed = subprocess.run([xdotool, "search", "--name", "MuJoCo", "windowfocus", "--sync",
                                          "key", "Up"], env=env, capture_output=True).returncode == 0
        out, err = view.communicate(timeout=30)
    finally:
        xvfb.terminate()
        xvfb.wait()
    assert view.returncode == 0, (out, err)
    assert "viewed 2.00 s of arm-track" in out and "running live on the arm;" in out
    assert " ms: physics " in out and " ms CPU a frame" in out
    blue, std = best
    assert std > 10.0 and blue > 200, best  # not blank: the arm's links are on screen
    if pressed:
        assert "theta13: K_max 1500" in out, out


def test_view_without_a_display_or_with_bad_options_exits_2(monkeypatch, capsys):
    from pneuarm.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", "--duration", "1"]) == 2
    assert "no display (DISPLAY is not set)" in capsys.readouterr().err
    monkeypatch.setenv("DISPLAY", ":59999")  # no X server there: GLFW cannot start
    assert main(["view", "--duration", "1"]) == 2
    assert "cannot open a window on DISPLAY=':59999'" in capsys.readouterr().err
    assert main(["view", "--realtime", "0"]) == 2
    assert "--realtime 0.0: must be > 0" in capsys.readouterr().err
    assert main(["view", "--scenario", "nope"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
