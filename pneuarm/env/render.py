"""The environments' rendered frames: the goal drawn into MuJoCo's scene.

The arm tasks draw their goal point as a translucent green sphere (:func:`add_target_marker`:
reaching's target; tracking's end-effector position at the reference angles);
``ScenarioTracking-v0`` draws its plant at the reference positions as a translucent green
ghost (:class:`PlantFrames`: a second plant of the same scenario reset there, its moving
geoms added to the scene, ``add_ghost``), since a scenario's plant has no single goal
point. Pushes are drawn as arrows (``pneuarm.sim.render.add_push_arrows``). Drawn only: the
markers are not in the model and change nothing the environment computes.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from pneuarm.sim.render import add_floor, add_push_arrows, camera_of, offscreen_renderer

TARGET_RGBA = np.array([0.15, 0.85, 0.25, 0.6], np.float32)
TARGET_RADIUS_M = 0.015  # assumed: visible at the arm's scale in a 640x480 frame
GHOST_RGBA = np.array([0.15, 0.85, 0.25, 0.35], np.float32)


def add_target_marker(scene: mujoco.MjvScene, point_m: np.ndarray,
                      radius_m: float = TARGET_RADIUS_M) -> bool:
    """A sphere at ``point_m`` (world, m) in ``scene`` (after the scene's update); whether it
    was added (the scene may be full)."""
    if scene.ngeom >= scene.maxgeom:
        return False
    geom = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_SPHERE, np.full(3, radius_m),
                        np.asarray(point_m, float), np.eye(3).ravel(), TARGET_RGBA)
    scene.ngeom += 1
    return True


def add_ghost(scene: mujoco.MjvScene, model: mujoco.MjModel, data: mujoco.MjData,
              rgba: np.ndarray = GHOST_RGBA) -> int:
    """The moving geoms of ``model`` in state ``data`` added to ``scene`` in one translucent
    colour; how many were added."""
    start = scene.ngeom
    mujoco.mjv_addGeoms(model, data, mujoco.MjvOption(), mujoco.MjvPerturb(),
                        int(mujoco.mjtCatBit.mjCAT_DYNAMIC), scene)
    for k in range(start, scene.ngeom):
        scene.geoms[k].rgba[:] = rgba
        scene.geoms[k].matid = -1  # the colour, not the material's texture
    return scene.ngeom - start


class PlantFrames:
    """RGB frames of a plant on its own MuJoCo model: its ``front`` camera (else MuJoCo's
    free camera), a floor where the model has none, the pushes active, and ``ghost`` (a plant
    of the same model) at the reference positions.

    Parameters
    ----------
    plant, ghost : the plant shown and one of the same kind and model for the reference.
    height, width : frame size in pixels (capped at the model's offscreen buffer).
    """

    def __init__(self, plant, ghost, height: int, width: int) -> None:
        self.plant, self.ghost = plant, ghost
        self.renderer = offscreen_renderer(plant.model, height, width)
        self.camera = camera_of(plant.model)
        self._rng = np.random.default_rng(0)  # the ghost's reset (its sensors are not read)

    def frame(self, t: float, q_ref: Sequence[float], events: Sequence = ()) -> np.ndarray:
        """The plant now with its ghost at ``q_ref`` (clipped to the axis ranges)."""
        q = np.array([min(max(float(v), ax.lo), ax.hi) for v, ax in zip(q_ref, self.ghost.axes)])
        self.ghost.reset(q, self._rng)
        self.renderer.update_scene(self.plant.data, camera=self.camera)
        scene = self.renderer.scene
        add_floor(scene, self.plant.model)
        add_push_arrows(scene, self.plant.model, self.plant.data, events, t)
        add_ghost(scene, self.ghost.model, self.ghost.data)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()
