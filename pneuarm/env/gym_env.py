"""Gymnasium environments of the pneumatic arm: the dm_env tasks behind Gymnasium's API.

Registered (on ``import pneuarm.env``) as ``pneuarm/ArmTracking-v0`` and
``pneuarm/ArmReaching-v0``, with ``max_episode_steps`` = ``EPISODE_STEPS`` (the default 5 s
episode at 10 ms steps):

    import gymnasium as gym
    import pneuarm.env  # noqa: F401  (registers the ids)

    env = gym.make("pneuarm/ArmTracking-v0", action="torque", normalize=True)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

:class:`ArmGymEnv` wraps the ``dm_env`` environment of :func:`pneuarm.env.suite.load` (same
task, dynamics, reward and observations; keywords as ``load``). ``reset(seed=s)`` reseeds the
wrapped environment's random state with ``s``, so an episode equals that of
``load(task, seed=s)`` under the same actions (tests/test_gym_env.py). The episode's time limit
ends it as ``truncated``; with a ``time_limit_s`` or ``control_timestep_s`` other than the
defaults, pass ``gym.make(..., max_episode_steps=n)`` with the episode's steps (or -1), else
Gymnasium's ``TimeLimit`` ends episodes after ``EPISODE_STEPS`` steps. A step that breaks a
physical invariant ends the episode ``terminated`` with the violation in ``info["invariant"]``.

Units are SI throughout (rad, rad/s, m, Pa absolute, N, N m, V). Two forms:

- ``normalize=False`` (default): a ``Dict`` of the dm_env observation arrays (float64;
  ``pixels`` uint8 with ``pixels=True``) and actions in physical units (V, N or N m, float64,
  bounded by the valve range or the chambers' force).
- ``normalize=True``: a float32 ``Box`` in [-1, 1], the observations of the ``Dict`` in
  order mapped from their physical bounds (``PneumaticArmTask.observation_bounds``; clipped:
  ``observation_names`` lists the components), and float32 actions in [-1, 1] mapped onto the
  physical action range (``pneuarm.env.spaces.Scale``); with ``pixels=True`` a ``Dict`` of
  that ``"state"`` and the ``"pixels"``. Gymnasium's checker then warns about no bound,
  dtype or normalisation (tests/test_gym_env.py).

``info`` after reset and every step: ``"distance"`` to the goal (tracking: the largest joint
error, rad; reaching: the end effector's distance to the target, m) and ``"is_success"``
(within ``tracking.success_rad`` / ``reaching.success_radius_m``).
``render_mode="rgb_array"`` renders the model's front camera on a floor with the goal point as
a green sphere (``pneuarm.env.render``) and the pushes as arrows.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from dm_env import specs
from gymnasium import spaces

from pneuarm import arguments as arg
from pneuarm.env.arm_env import FRONT_CAMERA, ArmTaskParams
from pneuarm.env.render import add_target_marker
from pneuarm.env.spaces import Scale, concat
from pneuarm.env.suite import load
from pneuarm.gl import quiet_backend_probe
from pneuarm.sim.render import add_floor, add_push_arrows, offscreen_renderer

with quiet_backend_probe():  # dm_control probes GLFW at import (no MUJOCO_GL is set for it)
    from dm_control.rl.control import PhysicsError

ENV_IDS = {"pneuarm/ArmTracking-v0": "tracking", "pneuarm/ArmReaching-v0": "reaching"}
EPISODE_STEPS = round(ArmTaskParams().time_limit_s / ArmTaskParams().control_timestep_s)
RENDER_HEIGHT_PX, RENDER_WIDTH_PX = 480, 640  # the frames of render() (the models' offscreen buffer is 1280x720)


def _space(spec: specs.Array) -> spaces.Box:
    if isinstance(spec, specs.BoundedArray):
        lo = np.broadcast_to(spec.minimum, spec.shape).astype(spec.dtype)
        hi = np.broadcast_to(spec.maximum, spec.shape).astype(spec.dtype)
        return spaces.Box(lo, hi, spec.shape, spec.dtype)
    return spaces.Box(-np.inf, np.inf, spec.shape, spec.dtype)


class ArmGymEnv(gym.Env):
    """One arm task (``task`` = "tracking" or "reaching") as a ``gymnasium.Env``; keywords as
    :func:`pneuarm.env.suite.load`, ``normalize`` as the module docstring says."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(self, task: str = "tracking", render_mode: str | None = None,
                 normalize: bool = False, **kwargs) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        self.normalize = arg.flag("normalize", normalize)
        seed = kwargs.pop("seed", None)  # gym.make(..., seed=s): the environment's random state
        self.task_name = task
        self.render_mode = render_mode
        self.dm_env = load(task, seed=seed, **kwargs)
        self.control_period_s = float(self.dm_env.control_timestep())
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.control_period_s)}
        obs_spec = self.dm_env.observation_spec()
        act_spec = self.dm_env.action_spec()
        self._keys = [k for k in obs_spec if k != "pixels"]
        if self.normalize:
            bounds = self.task.observation_bounds()
            self.obs_scale = concat([Scale(*bounds[k], [f"{k}[{i}]" for i in range(obs_spec[k].shape[0])])
                                     for k in self._keys])
            self.action_scale = Scale(act_spec.minimum, act_spec.maximum, act_spec.name.split("\t"))
            self.observation_names = self.obs_scale.names
            self.action_space = self.action_scale.box()
            state = self.obs_scale.box()
            self.observation_space = (spaces.Dict({"state": state, "pixels": _space(obs_spec["pixels"])})
                                      if "pixels" in obs_spec else state)
        else:
            self.action_space = _space(act_spec)
            self.observation_space = spaces.Dict({k: _space(s) for k, s in obs_spec.items()})
        self._last_obs: Any = None
        self._failed = False
        self._renderer = None

    @property
    def task(self):
        """The composer task (plant, dynamics, references, ...)."""
        return self.dm_env.task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        arg.seed("seed", seed)
        arg.instance("options", options, dict, optional=True)
        super().reset(seed=seed)
        if seed is not None:  # the episode of load(task, seed=seed)
            self.dm_env.random_state.seed(seed)
        ts = self.dm_env.reset()
        self._failed = False
        self._last_obs = self._observe(ts.observation)
        return self._last_obs, self._info()

    def step(self, action):
        if self._failed:
            raise RuntimeError("step() after a step that broke a physical invariant: call reset()")
        a = arg.vector("action", action, self.action_space.shape[0])
        if self.normalize:
            a = self.action_scale.from_unit(a)
        try:
            ts = self.dm_env.step(a)
        except PhysicsError as exc:  # LoopPhysics: an invariant broke, or MuJoCo warned
            self._failed = True  # the last observation again, as a new object
            last = self._last_obs
            obs = {k: v.copy() for k, v in last.items()} if isinstance(last, dict) else last.copy()
            return obs, 0.0, True, False, {**self._info(), "invariant": str(exc)}
        truncated = bool(ts.last() and ts.discount > 0.0)  # the time limit (dm_env truncation)
        terminated = bool(ts.last() and not truncated)
        self._last_obs = self._observe(ts.observation)
        return self._last_obs, float(ts.reward), terminated, truncated, self._info()

    def _observe(self, observation):
        """The dm_env observation in this environment's form (composer's arrays are fresh)."""
        if not self.normalize:
            return dict(observation)
        state = self.obs_scale.to_unit(np.concatenate([observation[k] for k in self._keys]))
        if "pixels" in observation:
            return {"state": state, "pixels": observation["pixels"]}
        return state

    def _info(self) -> dict[str, Any]:
        task = self.task
        d = task.distance()
        return {"distance": d, "is_success": d <= task.success_tolerance}

    def render(self):
        """The front camera's RGB frame (``RENDER_HEIGHT_PX`` x ``RENDER_WIDTH_PX``) with the
        goal point as a green sphere and the pushes as arrows (MuJoCo's renderer on the
        environment's model and data, which it only reads)."""
        if self.render_mode != "rgb_array":
            return None
        physics = self.dm_env.physics
        model, data = physics.model.ptr, physics.data.ptr
        if self._renderer is None:
            self._renderer = offscreen_renderer(model, RENDER_HEIGHT_PX, RENDER_WIDTH_PX)
        self._renderer.update_scene(data, camera=FRONT_CAMERA)
        scene, task = self._renderer.scene, self.task
        add_floor(scene, model)
        add_target_marker(scene, task.goal_point())
        add_push_arrows(scene, model, data, task.pushes, float(data.time))
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self.dm_env is not None:  # closing twice is allowed
            self.dm_env.close()
            self.dm_env = None


def register_envs() -> None:
    """Register the ids of ``ENV_IDS`` with Gymnasium (once per process)."""
    for env_id, task in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="pneuarm.env.gym_env:ArmGymEnv", kwargs={"task": task},
                         max_episode_steps=EPISODE_STEPS)
