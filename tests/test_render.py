"""Offscreen rendering and ``pneuarm run --video``: frames, their count, and bad paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pneuarm.cli import main
from pneuarm.scenarios.run import simulate_scenario
from pneuarm.scenarios.schema import load_scenario
from pneuarm.sim.render import read_video


def test_video_frames_are_counted_non_blank_and_moving(tmp_path):
    """0.6 s of the testbed sine at 50 fps: 30 frames; each shows the testbed (not a flat
    image) and the cart moves between them; the filmed run equals the run unfilmed."""
    spec = load_scenario("testbed-sine", ["duration_s=0.6"])
    path = tmp_path / "sub" / "testbed.mp4"
    filmed, trace, _ = simulate_scenario(spec, video=path, fps=50.0)
    assert filmed["video"]["frames"] == 30
    meta, frames = read_video(path)
    assert meta["fps"] == pytest.approx(50.0) and frames.shape == (30, 480, 640, 3)
    assert min(f.std() for f in frames) > 10.0  # the testbed against the sky, not one colour
    moved = np.mean(np.abs(frames[0].astype(float) - frames[12].astype(float)) > 30)
    assert moved > 1e-3, moved  # the cart at 0 s and 0.24 s (a quarter period) differs
    plain, trace_plain, _ = simulate_scenario(spec)
    for k in ("rmse_mm", "nrmsve", "max_abs_error_mm"):
        assert filmed[k] == plain[k]
    np.testing.assert_array_equal(trace["x_p_a"], trace_plain["x_p_a"])


def test_run_video_writes_the_arm(tmp_path, capsys):
    video = tmp_path / "arm.mp4"
    assert main(["run", "--duration", "0.4", "--no-record", "--video", str(video), "--fps", "30",
                 "--out", str(tmp_path / "run")]) == 0
    assert f"wrote {video}: 12 frames at 30 fps" in capsys.readouterr().out
    _, frames = read_video(video)
    assert len(frames) == 12 and min(f.std() for f in frames) > 10.0
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["video"]["frames"] == 12


@pytest.mark.parametrize("name, message", [
    ("afile/x.mp4", "is a file, not a directory"),  # the folder is a file: cannot be written
    ("x.avi", "must end in .mp4"),
    ("adir.mp4", "is a directory"),
])
def test_unwritable_video_path_exits_2_before_the_run(tmp_path, capsys, name, message):
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir.mp4").mkdir()
    out = tmp_path / "run"
    assert main(["run", "--video", str(tmp_path / name), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(tmp_path / name) in err and message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # nothing ran, no output folder


def test_fps_out_of_range_and_without_video(tmp_path, capsys):
    assert main(["run", "--video", str(tmp_path / "a.mp4"), "--fps", "120"]) == 2
    assert "--fps 120.0: must be between 30 and 60" in capsys.readouterr().err
    assert main(["run", "--fps", "40"]) == 2
    assert "only with --video" in capsys.readouterr().err


def test_pushes_are_drawn_while_they_act(tmp_path):
    """arm-push-link5's first push (9 N along +x from 5 s), moved to 0.2 s: red arrow pixels in
    the frames while it acts, none before."""
    import dataclasses

    spec = load_scenario("arm-push-link5", ["duration_s=0.4"])
    push = next(e for e in spec.events if hasattr(e, "force_n"))
    spec = dataclasses.replace(spec, events=(dataclasses.replace(push, start_s=0.2, ramp_s=0.02),))
    path = tmp_path / "push.mp4"
    simulate_scenario(spec, video=path, fps=50.0)
    _, frames = read_video(path)
    f = frames.astype(int)
    red = ((f[..., 0] > 150) & (f[..., 1] < 90) & (f[..., 2] < 90)).sum(axis=(1, 2))
    assert len(frames) == 20 and red[:11].max() < 20 and red[11:].min() > 100, red  # from 0.22 s


def test_frames_show_a_floor_and_their_time(tmp_path):
    """The arm (whose MJCF has no floor) is filmed on the checker floor, drawn only where its
    model has none; each frame carries its simulated time in the top-left corner only."""
    import mujoco

    from pneuarm.scenarios.run import build_run
    from pneuarm.sim.render import VideoRecorder, add_floor, has_floor, stamp_time

    plant, *_ = build_run(load_scenario("arm-track", ["duration_s=0.1"]))
    assert not has_floor(plant.model)
    camera = VideoRecorder(plant, tmp_path / "a.mp4")
    try:
        mujoco.mj_forward(plant.model, plant.data)
        with_floor = camera.frame(0.0).astype(int)
        camera.renderer.update_scene(plant.data, camera=camera.camera)
        bare = camera.renderer.render().astype(int)
    finally:
        camera.abort()
    h = with_floor.shape[0]
    changed = np.any(np.abs(with_floor - bare) > 20, axis=-1)
    assert changed[h // 2:].mean() > 0.3  # the floor fills much of the lower half
    stamped = stamp_time(bare.astype(np.uint8), 1.25)
    text = np.any(stamped.astype(int) != bare, axis=-1)
    assert text[:h // 12, :with_floor.shape[1] // 4].any() and not text[h // 12:].any()
    assert not np.array_equal(stamp_time(bare.astype(np.uint8), 1.25), stamp_time(bare.astype(np.uint8), 2.5))
    scene = mujoco.MjvScene(plant.model, maxgeom=10)
    leg = build_run(load_scenario("leg-hold", ["duration_s=0.1"]))[0]
    assert add_floor(scene, plant.model) and not add_floor(scene, leg.model)  # the leg has its own


def test_the_models_carry_the_one_floor_look():
    """The arm's generated MJCF and the testbed's file hold the floor assets of plants.scene."""
    from pneuarm.plants.arm.model import build_arm_mjcf
    from pneuarm.plants.scene import FLOOR_ASSETS_XML, SKY_XML
    from pneuarm.plants.testbed.plant import TESTBED_XML

    for text in (build_arm_mjcf(), TESTBED_XML.read_text()):
        assert FLOOR_ASSETS_XML in text and SKY_XML in text


@pytest.mark.parametrize("scenario", ["testbed-sine", "pendulum-hold", "leg-hold", "tilt-reach"])
def test_every_bundled_robot_is_lit_as_the_arm(scenario):
    """The viewer and the videos draw every bundled robot with the arm's light settings: no
    light casts a shadow (shadows triple the frame time in software OpenGL), the arm's
    headlight, its lights' colours and its sky."""
    import mujoco

    from pneuarm.scenarios.run import build_run

    arm = build_run(load_scenario("arm-track"))[0].model
    model = build_run(load_scenario(scenario))[0].model
    assert not model.light_castshadow.any() and not arm.light_castshadow.any()
    for part in ("ambient", "diffuse", "specular"):
        np.testing.assert_array_equal(getattr(model.vis.headlight, part), getattr(arm.vis.headlight, part))
    for colour in ("light_diffuse", "light_specular", "light_ambient"):
        np.testing.assert_array_equal(getattr(model, colour)[:1], getattr(arm, colour)[:1])
    assert mujoco.mjtTexture.mjTEXTURE_SKYBOX in model.tex_type
