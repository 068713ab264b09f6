"""The OpenGL backend of offscreen rendering: chosen where rendering starts, never at import.

A library must not change process-wide settings when it is imported: ``MUJOCO_GL=egl`` in the
environment before ``import triton`` (pulled in by CUDA torch) segfaults the process (SPEC).
So ``import pneuarm`` leaves ``MUJOCO_GL`` alone, and :func:`use_headless_gl` selects EGL (the
headless backend) only when a pneuarm path starts to render offscreen (a video, the
environment's pixels or ``render()``) and only if the user has not set ``MUJOCO_GL``. The
interactive viewer opens its own GLFW window and needs no backend choice.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

HEADLESS_BACKEND = "egl"


@contextlib.contextmanager
def quiet_backend_probe() -> Iterator[None]:
    """Silence GLFW's warning while dm_control is imported: without ``MUJOCO_GL`` it probes
    GLFW at import, which on a machine without a display warns "DISPLAY environment variable
    is missing" (nothing is rendered then; :func:`use_headless_gl` switches before a render)."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module="glfw")
        yield


def use_headless_gl() -> str:
    """Select EGL for MuJoCo's and dm_control's offscreen contexts unless the user chose a
    backend; return the backend in force.

    ``MUJOCO_GL`` set by the user is kept as it is. Otherwise it is set to ``egl`` (for
    libraries imported from here on), and the context classes that mujoco and dm_control
    picked when they were imported are replaced by their EGL ones.
    """
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    os.environ["MUJOCO_GL"] = HEADLESS_BACKEND
    if "mujoco" in sys.modules:
        from mujoco.rendering.classic import gl_context

        if getattr(gl_context, "_MUJOCO_GL", HEADLESS_BACKEND) != HEADLESS_BACKEND:
            try:
                from mujoco.egl import GLContext
            except ImportError:  # no EGL: the renderer reports what is missing when it starts
                pass
            else:
                gl_context.GLContext = GLContext
    render = sys.modules.get("dm_control._render")
    if render is not None and render.BACKEND != HEADLESS_BACKEND:
        try:
            from dm_control._render.pyopengl.egl_renderer import EGLContext
        except ImportError:  # dm_control raises its own error at the first render
            pass
        else:
            render.Renderer, render.BACKEND, render.USING_GPU = EGLContext, HEADLESS_BACKEND, True
    return HEADLESS_BACKEND
