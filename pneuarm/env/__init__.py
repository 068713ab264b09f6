"""dm-control (composer) environments of the pneumatic arm."""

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

__all__ = ["ACTIONS", "ArmEntity", "ArmTaskParams", "JointTracking", "PneumaticArmTask",
           "Reaching", "ReachingParams", "TrackingParams", "make_env"]
