"""pneuarm: a physics-engine laboratory for compliant control of pneumatic robots."""

import os

# dm_control picks an OpenGL backend on import; the package is headless (no window, no GPU).
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
