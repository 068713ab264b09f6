"""Gymnasium environments of the pneumatic arm: the dm_env tasks behind Gymnasium's API.

Registered (on ``import pneuarm.env``) as ``pneuarm/ArmTracking-v0`` and
``pneuarm/ArmReaching-v0``:

    import gymnasium as gym
    import pneuarm.env  # noqa: F401  (registers the ids)

    env = gym.make("pneuarm/ArmTracking-v0", action="torque", time_limit_s=5.0)
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

:class:`ArmGymEnv` wraps the ``dm_env`` environment of :func:`pneuarm.env.suite.load` (same
task, dynamics, reward and observations; keywords as ``load``). ``reset(seed=s)`` reseeds the
wrapped environment's random state with ``s``, so an episode equals that of
``load(task, seed=s)`` under the same actions (tests/test_gym_env.py). The episode's time limit
ends it as ``truncated``. Observations are a ``Dict`` of the dm_env observation arrays
(float64; ``pixels`` uint8 with ``pixels=True``); ``render_mode="rgb_array"`` renders the
model's front camera.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from dm_env import specs
from gymnasium import spaces

from pneuarm import arguments as arg
from pneuarm.env.arm_env import FRONT_CAMERA
from pneuarm.env.suite import load
from pneuarm.gl import use_headless_gl

ENV_IDS = {"pneuarm/ArmTracking-v0": "tracking", "pneuarm/ArmReaching-v0": "reaching"}
RENDER_HEIGHT_PX, RENDER_WIDTH_PX = 480, 640  # the frames of render() (the models' offscreen buffer is 1280x720)


def _space(spec: specs.Array) -> spaces.Box:
    if isinstance(spec, specs.BoundedArray):
        lo = np.broadcast_to(spec.minimum, spec.shape).astype(spec.dtype)
        hi = np.broadcast_to(spec.maximum, spec.shape).astype(spec.dtype)
        return spaces.Box(lo, hi, spec.shape, spec.dtype)
    return spaces.Box(-np.inf, np.inf, spec.shape, spec.dtype)


class ArmGymEnv(gym.Env):
    """One arm task (``task`` = "tracking" or "reaching") as a ``gymnasium.Env``."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(self, task: str = "tracking", render_mode: str | None = None, **kwargs) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        seed = kwargs.pop("seed", None)  # gym.make(..., seed=s): the environment's random state
        self.task_name = task
        self.render_mode = render_mode
        self.dm_env = load(task, seed=seed, **kwargs)
        self.metadata = {**self.metadata,
                         "render_fps": round(1.0 / self.dm_env.control_timestep())}
        self.action_space = _space(self.dm_env.action_spec())
        self.observation_space = spaces.Dict(
            {k: _space(s) for k, s in self.dm_env.observation_spec().items()})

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
        return self._obs(ts.observation), {}

    def step(self, action):
        ts = self.dm_env.step(arg.vector("action", action, self.action_space.shape[0]))
        truncated = bool(ts.last() and ts.discount > 0.0)  # the time limit (dm_env truncation)
        terminated = bool(ts.last() and not truncated)
        return self._obs(ts.observation), float(ts.reward), terminated, truncated, {}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        use_headless_gl()
        return self.dm_env.physics.render(RENDER_HEIGHT_PX, RENDER_WIDTH_PX, camera_id=FRONT_CAMERA)

    def close(self) -> None:
        if self.dm_env is not None:  # closing twice is allowed
            self.dm_env.close()
            self.dm_env = None

    @staticmethod
    def _obs(observation) -> dict[str, np.ndarray]:
        return {k: np.array(v, copy=True) for k, v in observation.items()}


def register_envs() -> None:
    """Register the ids of ``ENV_IDS`` with Gymnasium (once per process)."""
    for env_id, task in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="pneuarm.env.gym_env:ArmGymEnv", kwargs={"task": task})
