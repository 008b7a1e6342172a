"""Control laws behind one small interface (:mod:`vservo.control.base`).

One module per law: :mod:`~vservo.control.ibvs`, :mod:`~vservo.control.pbvs`,
:mod:`~vservo.control.hvs` (2-1/2-D); look-then-move ``nmt`` and ``fast`` plug in through
:func:`register_controller`. Importing this package loads no law; the registry imports them
on first use.
"""

from vservo.control.base import (
    BaseController,
    Command,
    ControlContext,
    Controller,
    ControllerInfo,
    Goal,
    JointVelocityCommand,
    Observation,
    ServoOptions,
    TaskCommand,
    TrajectoryCommand,
    TwistCommand,
    adaptive_gain,
    available_controllers,
    gain_for,
    make_controller,
    register_controller,
)

__all__ = [
    "BaseController",
    "Command",
    "ControlContext",
    "Controller",
    "ControllerInfo",
    "Goal",
    "JointVelocityCommand",
    "Observation",
    "ServoOptions",
    "TaskCommand",
    "TrajectoryCommand",
    "TwistCommand",
    "adaptive_gain",
    "available_controllers",
    "gain_for",
    "make_controller",
    "register_controller",
]
