"""Importing pneuarm changes no process-wide setting (issue 26): ``os.environ`` is left as it
was, ``MUJOCO_GL`` included (``MUJOCO_GL=egl`` before ``import triton`` segfaults, SPEC); the
OpenGL backend is chosen where rendering starts, and only if the user has not chosen one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("pneuarm", "pneuarm.cli", "pneuarm.env", "pneuarm.env.gym_env", "pneuarm.plants.testbed.plant",
           "pneuarm.plants.arm.plant", "pneuarm.sim.loop", "pneuarm.sim.render", "pneuarm.study.sweep",
           "pneuarm.scenarios.run")


def _python(code: str, **env: str | None) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    environ["PYTHONPATH"] = str(ROOT)
    environ.update({k: v for k, v in env.items() if v is not None})
    return subprocess.run([sys.executable, "-c", code], env=environ, capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


DEPENDENCIES = ("import warnings; warnings.filterwarnings('ignore', module='glfw'); "
                "import gymnasium, dm_control.mujoco, dm_env, mujoco, numba, numpy; warnings.resetwarnings()")


@pytest.mark.parametrize("module", MODULES)
def test_import_leaves_the_environment_unchanged(module):
    """Each module imported in a fresh process: os.environ is the same before and after (no
    MUJOCO_GL, no NUMBA_CACHE_DIR), and nothing is printed (no GLFW warning on a machine
    without a display). The dependencies are imported first: gymnasium sets
    PYGAME_HIDE_SUPPORT_PROMPT itself (its own doing, not pneuarm's); ``import pneuarm`` alone
    is tested without them."""
    pre = "" if module == "pneuarm" else DEPENDENCIES + "; "
    code = (pre + "import os, json, importlib; before = dict(os.environ); "
            f"importlib.import_module({module!r}); after = dict(os.environ); "
            "print(json.dumps({k: [before.get(k), after.get(k)] for k in set(before) | set(after) "
            "if before.get(k) != after.get(k)}))")
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == {}, module
    assert "GLFW" not in out.stderr and "Warning" not in out.stderr, out.stderr


def test_gl_backend_is_chosen_where_rendering_starts_and_only_if_unset():
    """use_headless_gl (called by the video, the environment's pixels and render()) sets EGL
    when the user set nothing, after mujoco and dm_control were imported without it, and
    leaves a user's choice alone."""
    code = ("import os, pneuarm.env, mujoco; from pneuarm.gl import use_headless_gl; "
            "from mujoco.rendering.classic import gl_context; import dm_control._render as r; "
            "before = os.environ.get('MUJOCO_GL'); chosen = use_headless_gl(); "
            "print(before, chosen, os.environ['MUJOCO_GL'], gl_context.GLContext.__module__, r.BACKEND)")
    out = _python(code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["None", "egl", "egl", "mujoco.egl", "egl"]
    out = _python(code, MUJOCO_GL="osmesa")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[:3] == ["osmesa", "osmesa", "osmesa"]


def test_a_library_importing_triton_after_pneuarm_sees_no_mujoco_gl():
    """The segfault's condition: MUJOCO_GL=egl in the environment when triton (CUDA torch) is
    imported. triton may not be installed: the test checks the variable itself."""
    out = _python("import os, pneuarm.env, pneuarm.study.sweep; print('MUJOCO_GL' in os.environ)")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
