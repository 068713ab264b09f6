"""Suite-style loading of the arm environments (as ``dm_control.suite.load``).

    env = load("tracking", seed=0, action="torque", time_limit_s=5.0)

Keyword arguments that are fields of :class:`pneuarm.env.arm_env.ArmTaskParams` (``action``,
``control_timestep_s``, ``time_limit_s``, ``random_push_n``, ``pixels``, ...) set the task
parameters; the others go to the task (``arm``, ``actuator``, ``sensors``, ``pushes``,
``impacts``, ``tracking``/``references`` or ``reaching``).
"""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np

from pneuarm import arguments as arg
from pneuarm.env.arm_env import TASKS, ArmTaskParams, check_env_arguments, make_env
from pneuarm.gl import quiet_backend_probe

with quiet_backend_probe():  # dm_control probes GLFW at import (no MUJOCO_GL is set for it)
    from dm_control import composer

TASK_NAMES = tuple(sorted(TASKS))


def _task_keywords(task_name: str) -> set[str]:
    """The keyword arguments the task class (and its base) accepts besides ``params``."""
    names: set[str] = set()
    for cls in TASKS[task_name].__mro__:
        if "__init__" in cls.__dict__:
            sig = inspect.signature(cls.__dict__["__init__"])
            names |= {n for n, p in sig.parameters.items()
                      if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)}
    return names - {"self", "params"}


def load(task_name: str, *, seed: int | np.random.RandomState | None = None,
         params: ArmTaskParams | None = None, **kwargs) -> composer.Environment:
    """The ``dm_env`` environment of one task of the pneumatic arm.

    Parameters
    ----------
    task_name : one of ``TASK_NAMES`` ("reaching", "tracking").
    seed : the environment's random state (initial poses, goals, pushes, sensor noise).
    params : task parameters; fields given as keywords override it.
    **kwargs : ``ArmTaskParams`` fields, or the task's own arguments.

    Raises
    ------
    ValueError
        An unknown task name (the message lists the known ones) or keyword.
    """
    arg.text("task_name", task_name, TASK_NAMES)
    arg.seed("seed", seed, random_state=True)
    arg.instance("params", params, ArmTaskParams, optional=True)
    fields = {f.name for f in dataclasses.fields(ArmTaskParams)}
    overrides = {k: kwargs.pop(k) for k in list(kwargs) if k in fields}
    accepted = _task_keywords(task_name)
    for key in kwargs:
        if key not in accepted:
            raise TypeError(f"load({task_name!r}): unknown keyword {key!r} = {kwargs[key]!r}; task parameters are "
                             f"{', '.join(sorted(fields))}; task arguments are {', '.join(sorted(accepted))}")
    params = (params or ArmTaskParams()).replace(**overrides)  # each field checked by name
    check_env_arguments(task_name, seed, params, kwargs)
    return make_env(task_name, seed=seed, params=params, **kwargs)
