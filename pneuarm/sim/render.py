"""Offscreen rendering of a run: MuJoCo's ``Renderer`` on the plant's own model, to an mp4.

Any plant that steps a MuJoCo model (``plant.model``, ``plant.data``: both pneuarm plants, and
plants built from a user's MJCF) can be filmed. The camera is the model's ``front`` camera
when it has one, else MuJoCo's free camera framed by the model's extent (:func:`view_pose`:
the same view opens ``pneuarm view`` and the recordings' 3-D view). A model without a floor of
its own gets one at z = 0 (``add_floor``, drawn only), and every frame its simulated time
stamp. Frames are taken in
the loop's ``on_control`` hook at the first controller tick of the first axis at or after each
frame time k / fps, so a frame shows the state the controllers saw (exact frame times when the
controller rate is a multiple of ``fps``: 50 fps at the usual 100 Hz); pushes are drawn as
arrows at their sites (``add_push_arrows``). Rendering reads the
model and data and writes neither: a run filmed equals the run unfilmed (tests/test_render.py).
Headless: rendering selects EGL (``pneuarm.gl.use_headless_gl``) unless ``MUJOCO_GL`` is set.

The mp4 is written by the ffmpeg binary that the ``imageio-ffmpeg`` wheel ships (H.264).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import mujoco
import numpy as np

from pneuarm.gl import use_headless_gl

FRONT_CAMERA = "front"
FPS_RANGE = (30.0, 60.0)
DEFAULT_FPS = 50.0  # divides the 100 Hz controller rate: frames at exact times
VIDEO_SUFFIXES = (".mp4",)


def camera_of(model: mujoco.MjModel) -> int:
    """The ``front`` camera's id, or -1 (the free camera) if the model has none."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, FRONT_CAMERA)
    return int(cam) if cam >= 0 else -1


def view_pose(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(eye, look-at point, up vector), world m, of the view a run is first shown through: the
    model's ``front`` camera (its eye and direction; the look-at point where its line of sight
    passes the centre of the model's bodies), else MuJoCo's default free camera. Runs
    ``mj_forward`` on ``data``."""
    mujoco.mj_forward(model, data)
    cam_id = camera_of(model)
    if cam_id >= 0:
        eye = data.cam_xpos[cam_id].copy()
        axes = data.cam_xmat[cam_id].reshape(3, 3)
        forward, up = -axes[:, 2], axes[:, 1].copy()  # a camera looks along its -z, y up
        bodies = [b for b in range(1, model.nbody) if model.body_mocapid[b] < 0]  # not a parked hand
        centre = data.xipos[bodies].mean(axis=0) if bodies else np.zeros(3)
        dist = max(float(np.dot(centre - eye, forward)), 0.1)
        return eye, eye + dist * forward, up
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    az, el = np.radians(cam.azimuth), np.radians(cam.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    target = np.array(cam.lookat, float)
    return target - cam.distance * forward, target, np.array([0.0, 0.0, 1.0])


FLOOR_MATERIAL = "floor"  # the checker the arm's and the testbed's MJCF carry (assets only)
FLOOR_HALF_M = 2.0
FLOOR_RGBA = np.array([0.25, 0.3, 0.35, 1.0], np.float32)


def has_floor(model: mujoco.MjModel) -> bool:
    """Whether the model has a plane geom of its own."""
    return bool(np.any(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE))


def add_floor(scene: mujoco.MjvScene, model: mujoco.MjModel) -> bool:
    """Draw a floor at z = 0 into ``scene`` (after ``update_scene``) if ``model`` has none: the
    model's ``floor`` material if it has one, else a plain grey. Drawn only: nothing collides
    with it. Whether one was added."""
    if has_floor(model) or scene.ngeom >= scene.maxgeom:
        return False
    mat = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, FLOOR_MATERIAL)
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_PLANE, np.array([FLOOR_HALF_M, FLOOR_HALF_M, 0.05]),
                        np.zeros(3), np.eye(3).ravel(), model.mat_rgba[mat] if mat >= 0 else FLOOR_RGBA)
    geom.matid = mat
    scene.ngeom += 1
    return True


def stamp_time(frame: np.ndarray, t: float) -> np.ndarray:
    """``frame`` (RGB) with its simulated time written into the top-left corner."""
    from PIL import Image, ImageDraw, ImageFont

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    size = max(12, frame.shape[0] // 24)
    font = ImageFont.load_default(size=size)
    text = f"t = {t:6.2f} s"
    left, top, right, bottom = draw.textbbox((8, 6), text, font=font)
    draw.rectangle((left - 4, top - 3, right + 4, bottom + 3), fill=(20, 20, 24))
    draw.text((8, 6), text, fill=(235, 235, 235), font=font)
    return np.asarray(image)


def offscreen_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A renderer of ``model`` no larger than its offscreen buffer; a clear error without GL."""
    height = min(height, int(model.vis.global_.offheight))
    width = min(width, int(model.vis.global_.offwidth))
    use_headless_gl()
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # noqa: BLE001  (no OpenGL: FatalError, GLError, ImportError)
        raise ValueError(f"offscreen rendering is not available (MUJOCO_GL="
                         f"{os.environ.get('MUJOCO_GL', '')!r}): {type(exc).__name__}: {exc}") from None


PUSH_M_PER_N = 0.01  # connector length per newton (MuJoCo draws the arrow about half of it)
PUSH_RGBA = np.array([0.86, 0.16, 0.16, 1.0], np.float32)


def add_push_arrows(scene: mujoco.MjvScene, model: mujoco.MjModel, data: mujoco.MjData,
                    events, t: float) -> int:
    """Draw every push active at ``t`` as a red arrow along its force, in length proportional
    to it, pointing at its site ``push_<link>``, into ``scene`` (after ``update_scene``);
    returns the number drawn. Pushes act through ``qfrc_applied``, which MuJoCo's own drawing
    does not show."""
    drawn = 0
    for ev in events:
        if not (hasattr(ev, "force_n") and hasattr(ev, "magnitude")) or scene.ngeom >= scene.maxgeom:
            continue
        s = ev.magnitude(float(t))
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"push_{getattr(ev, 'link', '')}")
        if s <= 0 or site < 0:
            continue
        tip = data.site_xpos[site].copy()
        tail = tip - PUSH_M_PER_N * s * np.asarray(ev.force_n, float)  # the arrow ends at the site
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3),
                            np.eye(3).ravel(), PUSH_RGBA)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, 0.006, tail, tip)
        scene.ngeom += 1
        drawn += 1
    return drawn


def check_video_path(path: str | Path, flag: str = "--video") -> Path:
    """The video file, checked to be writable (nothing is created); ValueError naming it."""
    out = Path(path)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{flag} {str(out)!r}: must end in {' or '.join(VIDEO_SUFFIXES)}")
    if out.is_dir():
        raise ValueError(f"{flag} {str(out)!r}: is a directory")
    if out.exists() and not os.access(out, os.W_OK):
        raise ValueError(f"{flag} {str(out)!r}: the file is not writable")
    anc = out.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{flag} {str(out)!r}: {str(anc)!r} is a file, not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {str(out)!r}: cannot write there ({str(anc)!r} is not writable)")
    return out


def check_fps(fps: float, flag: str = "--fps") -> float:
    lo, hi = FPS_RANGE
    if not (math.isfinite(fps) and lo <= fps <= hi):
        raise ValueError(f"{flag} {fps!r}: must be between {lo:g} and {hi:g} frames per second")
    return float(fps)


class VideoRecorder:
    """Films a plant during ``run_loop``: pass ``recorder.on_control`` as its ``on_control``.

    Parameters
    ----------
    plant : a plant with ``model`` and ``data`` (MuJoCo).
    path : the .mp4 file (its folder is created).
    fps : frames per second of simulated time (30-60).
    height, width : frame size in pixels (capped at the model's offscreen buffer).
    """

    def __init__(self, plant, path: str | Path, fps: float = DEFAULT_FPS, *,
                 height: int = 480, width: int = 640, events=()) -> None:
        import imageio_ffmpeg

        self.plant, self.path, self.fps = plant, check_video_path(path), check_fps(fps, "fps")
        self.events = tuple(events)  # pushes among them are drawn as arrows
        self.renderer = offscreen_renderer(plant.model, height, width)
        self.camera = camera_of(plant.model)
        self.frames = 0
        self.render_s = 0.0  # wall time spent rendering and encoding
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = imageio_ffmpeg.write_frames(
            str(self.path), (self.renderer.width, self.renderer.height), fps=self.fps,
            codec="libx264", quality=7, macro_block_size=8, ffmpeg_log_level="error")
        self._writer.send(None)  # starts ffmpeg

    def frame(self, t: float = 0.0) -> np.ndarray:
        """The plant's current state on its floor, the pushes active at ``t`` and the time
        stamp, as an RGB image."""
        self.renderer.update_scene(self.plant.data, camera=self.camera)
        add_floor(self.renderer.scene, self.plant.model)
        add_push_arrows(self.renderer.scene, self.plant.model, self.plant.data, self.events, t)
        return stamp_time(self.renderer.render(), t)

    def on_control(self, axis: int, t: float) -> None:
        """The loop's hook: a frame at the first tick of axis 0 at or after each frame time."""
        if axis != 0 or t < self.frames / self.fps - 1e-9:
            return
        import time

        t0 = time.perf_counter()
        self._writer.send(np.ascontiguousarray(self.frame(t)))
        self.frames += 1
        self.render_s += time.perf_counter() - t0

    def close(self) -> Path:
        """Finish the file (idempotent); returns its path."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self.renderer.close()
        return self.path

    def abort(self) -> None:
        """Close and remove the partial file (a failed run)."""
        self.close()
        self.path.unlink(missing_ok=True)


def read_video(path: str | Path) -> tuple[dict, np.ndarray]:
    """(ffmpeg's metadata, frames (n, height, width, 3) uint8) of a video file."""
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in gen]
    return meta, np.array(frames)
