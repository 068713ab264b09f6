"""Environments of the pneumatic arm: dm-control (composer, ``dm_env``) and Gymnasium.

``load(task_name, **kwargs)`` gives the ``dm_env`` environment of a task (``TASK_NAMES``);
importing this package registers the Gymnasium ids ``pneuarm/ArmTracking-v0`` and
``pneuarm/ArmReaching-v0`` (``pneuarm.env.gym_env``) and ``pneuarm/ScenarioTracking-v0``, any
scenario's plant (testbed, arm, a custom robot) driven by per-axis efforts
(``pneuarm.env.scenario_env``). Every step runs the closed loop's ticks of a control period
in compiled code where the loop allows it (``pneuarm.env.physics``). Units are SI in every
environment; ``normalize=True`` gives float32 observations and actions in [-1, 1]
(``pneuarm.env.spaces``).
"""

from pneuarm.env.arm_env import (
    ACTIONS,
    ArmEntity,
    ArmTaskParams,
    JointTracking,
    PneumaticArmTask,
    Reaching,
    ReachingParams,
    TrackingParams,
    make_env,
)
from pneuarm.env.gym_env import ENV_IDS, ArmGymEnv, register_envs
from pneuarm.env.scenario_env import ENV_ID as SCENARIO_ENV_ID
from pneuarm.env.scenario_env import ScenarioGymEnv, register_env
from pneuarm.env.suite import TASK_NAMES, load

register_envs()
register_env()

__all__ = ["ACTIONS", "ENV_IDS", "SCENARIO_ENV_ID", "ScenarioGymEnv", "TASK_NAMES", "ArmEntity", "ArmGymEnv", "ArmTaskParams",
           "JointTracking", "PneumaticArmTask", "Reaching", "ReachingParams", "TrackingParams",
           "load", "make_env", "register_envs"]
