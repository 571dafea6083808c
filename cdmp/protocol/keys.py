"""Every key expression of the system under one robot namespace."""

from __future__ import annotations

import re
from dataclasses import dataclass

from cdmp.errors import ProtocolError

# --------------------------------------------------------------------------------------------
# Key expressions

SLOW_HZ = 50.0
"""Rate of the decimated copies (:attr:`Keys.driver_state_slow`, :meth:`Keys.telemetry_slow`)
[Hz of robot time]: above ``cdmp view``'s default 30 Hz so each view tick finds a state at
most 20 ms old, and 1/20 of the 1 kHz state stream a watcher would otherwise receive."""


_NAMESPACE_RE = re.compile(r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")
_SEGMENT_RE = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class Keys:
    """Every key expression of the system under one robot namespace.

    Args:
        ns: robot namespace (default ``"iiwa"``); letters, digits, ``_``, ``-`` and ``/``
            separators; no wildcards, so two robots on one bus never see each other.

    Raises:
        ProtocolError: the namespace is not a valid plain key expression.
    """

    ns: str = "iiwa"

    def __post_init__(self) -> None:
        if not isinstance(self.ns, str) or not _NAMESPACE_RE.match(self.ns):
            raise ProtocolError(
                f"invalid robot namespace {self.ns!r}: use letters, digits, '_', '-' and '/'",
                value=self.ns,
            )

    # driver
    @property
    def driver_state(self) -> str:
        """DriverState, published every robot cycle."""
        return f"{self.ns}/driver/state"

    @property
    def driver_state_slow(self) -> str:
        """A DriverState every 1 / :data:`SLOW_HZ` (the same bytes; every state of a driver
        cycling slower), the lockstep heartbeats and the driver's last state: what the
        supervisor judges the driver's status and silence from (at 50 Hz it needs no 1 kHz
        stream), and what watchers (``cdmp view``) read. The generator's control and the
        recording of a demonstration read :attr:`driver_state`."""
        return f"{self.ns}/driver/state/slow"

    @property
    def driver_command(self) -> str:
        """JointCommand, published every generator tick."""
        return f"{self.ns}/driver/command"

    @property
    def driver_info(self) -> str:
        """DriverInfo (what the driver can do): put when the driver starts and once a second
        after, and served to every ``get`` (any payload or none) for as long as it runs."""
        return f"{self.ns}/driver/info"

    def driver(self, op: str) -> str:
        """Driver queryable (``gripper``: open / close / grasp; ``clear_fault``)."""
        if op in ("state", "command", "info"):
            raise ProtocolError(f"{op!r} is a topic, not a driver operation", value=op)
        return f"{self.ns}/driver/{_segment(op)}"

    # generator
    @property
    def generator_status(self) -> str:
        return f"{self.ns}/generator/status"

    @property
    def generator_plan(self) -> str:
        """GeneratorPlan: the running primitive's planned TCP path and goal, put when a RUN
        starts and when a GOAL moves the goal."""
        return f"{self.ns}/generator/plan"

    @property
    def generator_control(self) -> str:
        """Queryable: GeneratorControl requests."""
        return f"{self.ns}/generator/control"

    # supervisor
    @property
    def supervisor_status(self) -> str:
        return f"{self.ns}/supervisor/status"

    @property
    def supervisor_events(self) -> str:
        """The supervisor's events (every process publishes under ``<ns>/events/``)."""
        return self.events_of("supervisor")

    def supervisor(self, op: str) -> str:
        """Queryable for one supervisor operation (``mode``, ``teach``, ``run``...)."""
        return f"{self.ns}/supervisor/{_segment(op)}"

    # library
    def library(self, op: str) -> str:
        """Queryable for one library operation (``list``, ``get``, ``put``, ``delete``)."""
        return f"{self.ns}/library/{_segment(op)}"

    # launcher
    @property
    def launcher_status(self) -> str:
        """Queryable of ``cdmp launch`` (SimRequest op ``status``): per process pid, state,
        restarts, last exit."""
        return f"{self.ns}/launcher/status"

    # sim-only control surface
    def sim(self, op: str) -> str:
        """Sim-only queryable (``wrench``, ``obstacle``, ``reset``, ``snapshot``)."""
        return f"{self.ns}/sim/{_segment(op)}"

    @property
    def sim_all(self) -> str:
        return f"{self.ns}/sim/**"

    # telemetry and liveliness
    def telemetry(self, process: str) -> str:
        """Lower-rate telemetry of one process (may drop under congestion)."""
        return f"{self.ns}/telemetry/{_segment(process)}"

    def telemetry_slow(self, process: str) -> str:
        """Every Nth telemetry sample of one process (:data:`SLOW_HZ`, the same bytes), for
        watchers; ``<ns>/telemetry/<process>/slow`` is outside :attr:`telemetry_all`, so
        recordings and ``cdmp telemetry`` never get it twice."""
        return f"{self.ns}/telemetry/{_segment(process)}/slow"

    @property
    def telemetry_all(self) -> str:
        return f"{self.ns}/telemetry/*"

    @property
    def events(self) -> str:
        """Events from every process (``<ns>/events/<process>``)."""
        return f"{self.ns}/events/*"

    def events_of(self, process: str) -> str:
        return f"{self.ns}/events/{_segment(process)}"

    def alive(self, process: str) -> str:
        """Liveliness token of one process."""
        return f"{self.ns}/alive/{_segment(process)}"

    @property
    def alive_all(self) -> str:
        return f"{self.ns}/alive/*"

    @property
    def everything(self) -> str:
        return f"{self.ns}/**"

    def process_of_alive_key(self, key: str) -> str:
        """The process name in a liveliness key of this namespace."""
        prefix = f"{self.ns}/alive/"
        if not key.startswith(prefix):
            raise ProtocolError(f"{key!r} is not a liveliness key of {self.ns!r}", value=key)
        return key[len(prefix) :]


def _segment(name: str) -> str:
    if not isinstance(name, str) or not _SEGMENT_RE.match(name):
        raise ProtocolError(f"invalid key segment {name!r}", value=name)
    return name


