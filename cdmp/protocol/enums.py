"""The enums that cross the bus: driver, generator and supervisor states, and the names a
primitive, a task and a collision policy are configured with (``StrEnum``: they compare equal
to their wire strings)."""

from __future__ import annotations

import enum

# --------------------------------------------------------------------------------------------
# Enums


class DriverStatus(enum.Enum):
    IDLE = "IDLE"  # no command received yet: holding the start pose
    COMMANDING = "COMMANDING"  # following fresh commands
    HOLD = "HOLD"  # watchdog or guard: holding the measured pose
    FAULT = "FAULT"  # cannot command (FRI session lost, model error)


class ClockMode(enum.Enum):
    REALTIME = "REALTIME"
    LOCKSTEP = "LOCKSTEP"


class GeneratorOp(enum.Enum):
    LOAD = "LOAD"
    RUN = "RUN"
    PAUSE = "PAUSE"
    RESUME = "RESUME"
    GOAL = "GOAL"
    RETREAT = "RETREAT"
    STOP = "STOP"
    HOLD = "HOLD"  # follow a fixed hold setpoint with given impedance (no primitive)
    FOLLOW = "FOLLOW"  # hand guidance: setpoint follows the measured pose
    STATUS = "STATUS"


class GeneratorState(enum.Enum):
    IDLE = "IDLE"  # holding at the measured pose
    FOLLOW = "FOLLOW"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"
    COLLIDED = "COLLIDED"
    RETREATING = "RETREATING"
    STOPPED = "STOPPED"
    DONE = "DONE"
    NO_DRIVER = "NO_DRIVER"


class Mode(enum.Enum):
    IDLE = "IDLE"
    HAND_GUIDANCE = "HAND_GUIDANCE"
    ROBOT_GUIDANCE = "ROBOT_GUIDANCE"
    AUTONOMOUS = "AUTONOMOUS"
    HOLD = "HOLD"
    RETREAT = "RETREAT"
    FAULT = "FAULT"


class Severity(enum.Enum):
    INFO = "INFO"
    WARNING = "WARNING"
    ERROR = "ERROR"


class Space(enum.StrEnum):
    """Where a primitive runs: joint angles, or the TCP pose (through IK)."""

    JOINT = "joint"
    TASK = "task"


class Law(enum.StrEnum):
    """The canonical system's coupling law: 3.5 (plain), 3.14 (error) or 3.17 (log)."""

    PLAIN = "plain"
    ERROR = "error"
    LOG = "log"


class CanonicalMode(enum.StrEnum):
    """``autonomous``: latch and retreat on a collision; ``guidance``: the phase only slows."""

    AUTONOMOUS = "autonomous"
    GUIDANCE = "guidance"


class RetreatPolicy(enum.StrEnum):
    """After a collision: run the phase backwards (``phase``) or retrace the measured path."""

    PHASE = "phase"
    RETRACE = "retrace"


class GripperAction(enum.StrEnum):
    """What a task's gripper step asks for."""

    OPEN = "open"
    CLOSE = "close"
    GRASP = "grasp"
