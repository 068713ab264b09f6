"""MuJoCo's passive viewer without a window, for the tests of ``pneuarm view`` (test_viewer.py,
test_custom_plant.py)."""

from __future__ import annotations

import numpy as np

PULL_N = np.array([6.0, 0.0, -4.0])  # the default pull: on the arm's link5, world frame


class FakeViewer:
    """The passive viewer's handle without a window: ``sync`` does what the viewer's does with
    a mouse pull held on ``body`` (writes its force into ``xfrc_applied``); keys are pressed
    through the callback ``launch`` was given."""

    def __init__(self, model, data, body: int | None, keys_at: dict[int, int], frames: int = 10**9,
                 pull_n=PULL_N):
        self.model, self.data, self.body, self.keys_at = model, data, body, keys_at
        self.pull_n = np.asarray(pull_n, float)
        self.frames = frames  # the window is closed after this many frames
        self.frame = 0
        self.texts = None
        import mujoco

        self.cam = mujoco.MjvCamera()

    def __call__(self, model, data, *, key_callback, show_left_ui, show_right_ui):
        import mujoco

        self.key_callback = key_callback
        self.ui = (show_left_ui, show_right_ui)
        self.first_cam = mujoco.MjvCamera()  # the camera the viewer opens with (and resets to)
        mujoco.mjv_defaultFreeCamera(model, self.first_cam)
        self.sync_pull()  # the pull is held from the start (the loop has reset the plant)
        return self

    def sync_pull(self):
        if self.body is not None:
            self.data.xfrc_applied[self.body, :3] = self.pull_n

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def is_running(self):
        return self.frame < self.frames

    def lock(self):
        import contextlib

        return contextlib.nullcontext()

    def set_texts(self, texts):
        self.texts = texts

    def sync(self):
        self.sync_pull()
        if self.frame in self.keys_at:
            self.key_callback(self.keys_at[self.frame])
        self.frame += 1
