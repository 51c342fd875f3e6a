"""The coordination supervisor of the paper, robot-agnostic.

Never imports gymnasium, pettingzoo or torch (DESIGN, contracts).
"""

from tpsm_envs.supervisor.constraints import (
    AbsoluteLimit,
    Constraint,
    ConstraintRows,
    Context,
    FunctionConstraint,
    JointPositionLimits,
    JointSpeedLimits,
    PositionConstraint,
    SpeedConstraint,
)
from tpsm_envs.supervisor.core import AbortReason, Command, Supervisor, SupervisorConfig, SupervisorState, TickInfo
from tpsm_envs.supervisor.linalg import DEFAULT_RTOL, PrioritySolution, damped_pinv, pinv, priority_solve
from tpsm_envs.supervisor.tasks import JointDamping, Path, ReferenceSample, SlidingModeTask, Task, TrackingTask

__all__ = [
    "DEFAULT_RTOL",
    "AbortReason",
    "AbsoluteLimit",
    "Command",
    "Constraint",
    "ConstraintRows",
    "Context",
    "FunctionConstraint",
    "JointDamping",
    "JointPositionLimits",
    "JointSpeedLimits",
    "Path",
    "PositionConstraint",
    "PrioritySolution",
    "ReferenceSample",
    "SlidingModeTask",
    "SpeedConstraint",
    "Supervisor",
    "SupervisorConfig",
    "SupervisorState",
    "Task",
    "TickInfo",
    "TrackingTask",
    "damped_pinv",
    "pinv",
    "priority_solve",
]
