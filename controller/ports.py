"""What goes in and out of the supervisor core: typed inputs, requests, replies, outputs.

The core (:class:`controller.core.SupervisorCore`) never touches the bus. Each
:meth:`~controller.core.SupervisorCore.step` takes one :class:`Inputs` (liveliness changes,
the newest DriverState, the GeneratorStatus stream, replies to earlier requests, operator
requests) and returns one :class:`Outputs` (requests to the generator, the library or the
gripper, answers to operator requests, events). A request is answered on a later step by a
:class:`Reply` with the same ``id``; the core keeps its deadline on its own clock and treats a
missing answer as a time-out, so a step never waits.

Inside the core an operation is a job: a Python generator that yields a :class:`Call` (and
gets its :class:`Reply` back) or a :class:`Wait` (resumed once the clock passes ``until``).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

from cdmp.errors import SupervisorError
from cdmp.protocol import (
    DriverInfo,
    DriverState,
    Event,
    GeneratorControl,
    GeneratorStatus,
    LibraryRequest,
    SimRequest,
)

__all__ = [
    "Alive",
    "Call",
    "Inputs",
    "Job",
    "OperatorReply",
    "OperatorRequest",
    "Outputs",
    "Reply",
    "Request",
    "RequestTimeout",
    "Target",
    "Wait",
]


class Target(enum.Enum):
    """Who a request goes to (the node maps each to its key expression)."""

    GENERATOR = "generator"  # <ns>/generator/control, a GeneratorControl
    LIBRARY = "library"  # <ns>/library/<op>, a LibraryRequest
    GRIPPER = "gripper"  # <ns>/driver/gripper, a SimRequest


class RequestTimeout(SupervisorError):
    """A request got no answer within its time-out [s] (on the supervisor's clock)."""

    def __init__(self, message: str, *, target: Target, value: Any = None) -> None:
        super().__init__(message, value=value)
        self.target = target


@dataclass(frozen=True, slots=True)
class Call:
    """What a job yields to send a request: the core gives it an id and a deadline."""

    target: Target
    message: GeneratorControl | LibraryRequest | SimRequest
    timeout: float  # [s]


@dataclass(frozen=True, slots=True)
class Wait:
    """What a job yields to be resumed once the supervisor's clock reaches ``until`` [s]."""

    until: float


Job = Generator["Call | Wait", "Reply | None", Any]
"""An operation in progress: yields Calls and Waits, returns its result."""


@dataclass(frozen=True, slots=True)
class Request:
    """A request out. ``deadline`` is on the supervisor's clock [s]."""

    id: int
    target: Target
    message: GeneratorControl | LibraryRequest | SimRequest
    timeout: float  # [s]
    deadline: float  # [s]


@dataclass(frozen=True, slots=True)
class Reply:
    """The answer to :class:`Request` ``id``: ``ok`` with ``data``, or an ``error``.

    ``timed_out``: nobody answered (the node's bus time-out, or the core's deadline)."""

    id: int
    ok: bool
    data: dict = field(default_factory=dict)
    error: str = ""
    timed_out: bool = False


@dataclass(frozen=True, slots=True)
class Alive:
    """A liveliness token appeared (``up``) or vanished."""

    process: str
    up: bool


@dataclass(frozen=True, slots=True)
class OperatorRequest:
    """An operator request (``op`` is the supervisor queryable's last key segment).

    ``deadline`` is on the supervisor's clock [s]: its submitter stops waiting then
    (``timeout`` [s] after it asked), so a request not started by then is refused, not run."""

    id: int
    op: str
    args: dict = field(default_factory=dict)
    timeout: float = math.inf  # [s]
    deadline: float = math.inf  # [s]


@dataclass(frozen=True, slots=True)
class OperatorReply:
    """The answer to :class:`OperatorRequest` ``id``: ``data``, or the ``error`` to raise
    (a :class:`~cdmp.errors.CdmpError` for a refusal; anything else is a bug, passed on so
    the queryable counts it as an internal error)."""

    id: int
    data: dict | None = None
    error: Exception | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass(slots=True)
class Inputs:
    """Everything that arrived since the previous step.

    Args:
        now: the supervisor's monotonic clock [s] (deadlines, staleness).
        wall: wall time [s since epoch] (stamps; the generator stamps its statuses with it).
        driver_info: the driver's DriverInfo (what it can do), if one arrived (announced
            when a driver starts, read again when its liveliness token appears).
        driver_state: the newest DriverState of the decimated copy (``<ns>/driver/state/slow``:
            every 20 ms, and every state of a slower driver), if a new one arrived.
        driver_state_age: seconds since the newest DriverState arrived (inf: none yet); None:
            ``driver_state`` (if any) arrived now, else the last one keeps ageing.
        recorded: every DriverState since the last step, in order (only while recording).
        generator: every GeneratorStatus since the last step, in order.
    """

    now: float
    wall: float
    alive: list[Alive] = field(default_factory=list)
    driver_info: DriverInfo | None = None
    driver_state: DriverState | None = None
    driver_state_age: float | None = None
    recorded: list[DriverState] = field(default_factory=list)
    generator: list[GeneratorStatus] = field(default_factory=list)
    replies: list[Reply] = field(default_factory=list)
    operator: list[OperatorRequest] = field(default_factory=list)


@dataclass(slots=True)
class Outputs:
    """What one step produced: requests to send, operator answers, events to publish, and
    the requests sent earlier that are no longer wanted (their job was cancelled: a request
    still waiting to go out must not)."""

    requests: list[Request] = field(default_factory=list)
    cancelled: list[Request] = field(default_factory=list)
    replies: list[OperatorReply] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
