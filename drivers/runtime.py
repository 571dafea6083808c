"""The driver process shell: wires a robot backend and :class:`DriverCore` to the bus.

One loop, on the robot clock:

- real time (sim): a :class:`~cdmp.rate.Rate` at the robot cycle paces physics to wall time;
- robot-paced (FRI): the backend's ``cycle`` blocks on the robot's own message;
- lockstep (sim): one cycle per received command; with no command for ``heartbeat`` the last
  state is published again (so a lost message never deadlocks the pair).

Each cycle: take the freshest command payload (the subscription callback only stores it),
offer it to the guard, run the watchdog, apply the setpoint, publish the DriverState.

Control-surface requests (sim queryables, gripper) are served from a service thread and
applied inside the loop between cycles, never concurrently with physics.

What the driver can do (the backend's ``capabilities``, :mod:`drivers.capabilities`) is
announced off the hot stream as a :class:`~cdmp.protocol.DriverInfo` on
``<ns>/driver/info``: served to every ``get`` on that key while the process runs (a supervisor
or a tool reads it when it starts or sees the driver come back), and put when the driver
starts and again once a second with the telemetry (the same pre-encoded bytes), so a plain
subscriber hears it within a second of its link coming up. It is static for the process's
life, so it rides neither on the per-cycle DriverState (whose fixed float block stays as it
is) nor on the liveliness token (whose key carries no payload and which every process parses
as ``<ns>/alive/<process>``).

A DriverState every 1 / :data:`~cdmp.protocol.SLOW_HZ` (20 ms; of robot time in lockstep, of
this process's clock in real time, so a driver cycling slowly, e.g. an FRI link that went
quiet, puts every state), the very bytes just put, is put again on ``<ns>/driver/state/slow``,
as are the lockstep heartbeats and the last "holding" state: the supervisor judges the
driver's status and silence from it, and watchers (``cdmp view``) need not receive 1 kHz. It
goes at the control path's priority. The generator's control stays on ``<ns>/driver/state``.

The statistics put once a second on ``<ns>/telemetry/driver`` (a ProcessStats) carry the
process's CPU time per cycle over that second (:class:`~cdmp.rt.CycleCpu`: ``cpu_us_p50``,
``cpu_us_p99``, ``cpu_us_mean`` [us], ``cpu_cycles``), every thread of it counted.

Loop latency (``loop_stats``, for ``cdmp bench loop``) is measured on this process's clock in
two parts: from publishing a state to the arrival of the command answering it (stamped by the
subscription callback: bus both ways plus the generator's tick, comparable to a raw Zenoh
round trip), and from that arrival to the cycle that takes it (the sample-and-hold wait for
the driver's own clock, up to one cycle).
"""

from __future__ import annotations

import contextlib
import logging
import math
import resource
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from cdmp.bus import Bus, RequestQueue
from cdmp.errors import CdmpError, SimError
from cdmp.protocol import (
    SLOW_HZ,
    ClockMode,
    Event,
    ProcessStats,
    Severity,
    SimRequest,
    encode,
)
from cdmp.rate import Rate
from cdmp.rt import CycleCpu, freeze_heap
from drivers.capabilities import Capabilities
from drivers.contract import EXTRAPOLATE_CYCLES, DriverCore, Measured, Setpoint

__all__ = ["Backend", "DriverRuntime"]

_RING_MASK = (1 << 16) - 1  # ring sizes for latency accounting (65536 samples)

log = logging.getLogger(__name__)


class Backend(Protocol):
    """What a robot backend gives the driver runtime."""

    name: str  # "sim" or "fri"
    dt: float  # robot cycle [s]
    paced_by_robot: bool  # True: cycle() blocks on the robot's clock (FRI)

    @property
    def capabilities(self) -> Capabilities:
        """What this backend honours, announced on ``<ns>/driver/info``; static for the
        process's life."""
        ...

    def open(self) -> Measured: ...

    def cycle(self, setpoint: Setpoint) -> Measured:
        """Apply ``setpoint`` for one robot cycle and return the new measurement."""
        ...

    def fault(self) -> str:
        """Non-empty while the backend cannot command the robot (reason)."""
        ...

    def handle(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        """Control-surface request (``gripper`` for all; ``wrench``, ``obstacle``... for sim)."""
        ...

    def close(self) -> None: ...


class DriverRuntime:
    """Run a backend as the ``driver`` process on the bus until ``stop`` is set.

    Args:
        backend: the robot (sim or FRI).
        bus: an open :class:`~cdmp.bus.Bus` with role ``driver``.
        lockstep: one cycle per received command (sim only).
        command_timeout: watchdog timeout [s].
        sim_ops: the control-surface operations served under ``<ns>/sim/<op>``.
        heartbeat: lockstep: with no command for this long [s], the last state is published
            again (the generator then re-sends its command).
        extrapolate_cycles: cycles a missing command is extrapolated for
            (:class:`~drivers.contract.DriverCore`).
    """

    def __init__(
        self,
        backend: Backend,
        bus: Bus,
        *,
        lockstep: bool = False,
        command_timeout: float = 0.02,
        sim_ops: tuple[str, ...] = (),
        heartbeat: float = 0.05,
        on_cycle: Callable[[Measured], None] | None = None,
        extrapolate_cycles: int = EXTRAPOLATE_CYCLES,
    ) -> None:
        if lockstep and backend.paced_by_robot:
            raise CdmpError(f"the {backend.name} driver cannot run in lockstep")
        self.backend = backend
        self.bus = bus
        self.lockstep = lockstep
        self.core = DriverCore(
            dt=backend.dt,
            command_timeout=command_timeout,
            driver=backend.name,
            clock=ClockMode.LOCKSTEP if lockstep else ClockMode.REALTIME,
            extrapolate_cycles=extrapolate_cycles,
        )
        self._sim_ops = sim_ops
        self._heartbeat = heartbeat
        self._on_cycle = on_cycle
        self._requests = RequestQueue()
        self._sent_at = np.zeros(_RING_MASK + 1)
        self._latency = np.zeros(_RING_MASK + 1)
        self._hold = np.zeros(_RING_MASK + 1)
        self._work = np.zeros(_RING_MASK + 1)
        self._lat_n = 0
        self._svc_counters: dict[str, int] = {}
        self._event_seq = 0
        self._events_sent_at = 0.0
        self._events_budget = 20  # events per second at most (rejection storms)

    # ------------------------------------------------------------------ requests
    def _submit(self, op: str) -> Callable[[SimRequest], dict]:
        def handler(req: SimRequest) -> dict:
            if req.op != op:  # the key names the operation; a request naming another is bad
                raise SimError(f"a {req.op!r} request sent to the {op!r} queryable",
                               value=req.op, allowed=[op])
            return self._requests.submit((op, dict(req.args or {})), timeout=5.0)

        return handler

    def _record_latency(self, arrived: float, taken: float) -> int:
        """Account the command just accepted, on this process's monotonic clock [us]:

        - latency: from handing the state it answers to the bus (encoded, just before the
          ``put``) to the command's arrival (stamped by the subscription callback): the bus
          both ways plus the generator's tick, what the raw Zenoh round trip is the
          reference for;
        - hold: from its arrival to this cycle taking it: the sample-and-hold wait for the
          driver's own clock (up to one cycle), reported apart because it belongs to the
          driver's cycle, not to the loop's answer;
        - work (filled in by the loop once the cycle published its state): from taking the
          command to handing the state it produced to the bus (guard, physics, encoding).

        Returns the sample's ring index, or -1 if the command answered no known state.
        """
        seq = self.core.last_state_seq
        if seq <= 0 or seq > self.core.state_seq or self.core.state_seq - seq > _RING_MASK:
            return -1
        i = self._lat_n & _RING_MASK
        self._latency[i] = (arrived - self._sent_at[seq & _RING_MASK]) * 1e6
        self._hold[i] = (taken - arrived) * 1e6
        self._work[i] = 0.0
        self._lat_n += 1
        return i

    def loop_stats(self) -> dict:
        """Latency, hold and work samples of the last 65536 accepted commands [us], and
        counters."""
        n = min(self._lat_n, _RING_MASK + 1)
        return {"latency_us": self._latency[:n].copy(), "hold_us": self._hold[:n].copy(),
                "work_us": self._work[:n].copy(), "counters": dict(self.core.counters.values)}

    def _apply_request(self, item: tuple[str, dict]) -> dict:
        op, args = item
        if op == "loop_stats":
            return self.loop_stats()
        if op == "clear_fault":
            self.core.clear_fault(self._measured)
            return {"status": self.core.status.value}
        result = self.backend.handle(op, args) or {}
        if getattr(self.backend, "reset_pending", False):  # the robot was moved (sim reset)
            self.backend.reset_pending = False
            self._measured = self.backend.measure()
            self.core.hold(self._measured.q, f"{op}: holding the new pose")
        return result

    # ------------------------------------------------------------------ events
    def _event(self, kind: str, message: str, severity=Severity.WARNING, data=None) -> None:
        now = time.monotonic()
        if now - self._events_sent_at >= 1.0:
            self._events_sent_at = now
            self._events_budget = 20
        if self._events_budget <= 0:
            self.core.counters.bump("events_suppressed")
            return
        self._events_budget -= 1
        self._event_seq += 1
        self._events_pub.put(encode(Event(
            seq=self._event_seq, stamp=time.time(), source="driver", kind=kind,
            severity=severity, message=message[:4000], data=data)))

    # ------------------------------------------------------------------ loop
    def run(self, stop: threading.Event) -> None:
        """Run the loop until ``stop`` is set, then leave the robot holding."""
        self.start()
        try:
            while not stop.is_set():
                self.iterate()
        finally:
            self.finish()

    def start(self) -> None:
        """Declare the driver's keys, open the backend and announce the driver (the loop's
        first half: :meth:`iterate` then runs one cycle at a time, :meth:`finish` ends)."""
        keys, bus = self.bus.keys, self.bus
        # in lockstep a watcher that falls behind (a recording) slows robot time instead of
        # missing states (Bus.control_publisher)
        self._state_pub = bus.control_publisher(keys.driver_state, block=self.lockstep)
        self._slow_pub = bus.control_publisher(keys.driver_state_slow,  # the supervisor's feed
                                               block=self.lockstep)
        self._events_pub = bus.event_publisher(keys.events_of("driver"), hot_loop=True)
        self._stats_pub = bus.telemetry_publisher(keys.telemetry("driver"))
        self._commands = bus.latest(keys.driver_command)
        for op in self._sim_ops:
            bus.serve(keys.sim(op), SimRequest, self._submit(op), self._svc_counters)
        for op in ("gripper", "clear_fault", "loop_stats"):
            bus.serve(keys.driver(op), SimRequest, self._submit(op), self._svc_counters)

        self._info = encode(self.backend.capabilities.info(stamp=time.time()))
        bus.serve_fixed(keys.driver_info, self._info)
        self._info_pub = bus.telemetry_publisher(keys.driver_info)
        self._info_pub.put(self._info)
        self._measured = self.backend.open()
        self.core.dt = self.backend.dt  # the backend knows its cycle once open
        self.core.start(self._measured)
        freeze_heap()
        bus.declare_alive("driver")
        paced = self.lockstep or self.backend.paced_by_robot
        self._slow_period = 1.0 / SLOW_HZ - 0.5 * self.backend.dt  # [s]; the half cycle: rounding
        self._last_slow = -math.inf
        self._rate = None if paced else Rate(1.0 / self.backend.dt)
        self._last_stats = 0.0
        self._last_info = time.monotonic()  # the announcement was just put
        self._stats_seq = 0
        self._trips = 0
        self._examined = 0
        self._last_payload: bytes | None = None
        self._counters = self.core.counters.values
        self._counters["superseded"] = 0
        self._cpu = CycleCpu()

    def iterate(self) -> bool:
        """One turn of the loop: a robot cycle (True), or in lockstep with no command for
        ``heartbeat`` the last state again (False)."""
        commands, counters, cpu = self._commands, self._counters, self._cpu
        if self.lockstep and not commands.wait(self._heartbeat):
            # heartbeat: the same state again (same seq), so the generator knows its
            # command was lost and re-sends it; nothing advances without a command
            if self._last_payload is None:
                self._last_payload = encode(self.core.state(self._measured))
            self._state_pub.put(self._last_payload)
            self._slow_pub.put(self._last_payload)  # the supervisor sees the driver is alive
            self._requests.drain(self._apply_request)
            if time.monotonic() - self._last_info >= 1.0:  # idle: announce all the same
                self._last_info = time.monotonic()
                self._info_pub.put(self._info)
            cpu.skip()  # an idle heartbeat is no cycle: not in the CPU per cycle
            return False
        cpu.mark()  # a cycle starts: the process's CPU time since the last one
        payload, arrived = commands.take_stamped()
        taken = time.monotonic()
        now = self._measured.robot_time if self.lockstep else taken
        sample = -1
        if payload is not None:
            self._examined += 1
            if self.core.offer(payload, now, self._measured):
                sample = self._record_latency(arrived, taken)
            # commands overwritten before a cycle could look at them are counted too
            counters["superseded"] = commands.received - self._examined
        setpoint = self.core.update(now, self._measured)
        self._measured = self.backend.cycle(setpoint)
        fault = self.backend.fault()
        if fault:  # report a fault in the very state that shows it
            self.core.fault(fault)
        if self._on_cycle is not None:
            self._on_cycle(self._measured)
        state = self.core.state(self._measured)
        self._last_payload = last_payload = encode(state)
        handed = self._sent_at[state.seq & _RING_MASK] = time.monotonic()
        self._state_pub.put(last_payload)
        last_publish = time.monotonic()
        # (now < last_slow: a simulation reset set the robot clock back to 0)
        if now - self._last_slow >= self._slow_period or now < self._last_slow:
            self._last_slow = now
            self._slow_pub.put(last_payload)
        if sample >= 0:
            self._work[sample] = (handed - taken) * 1e6
        self._requests.drain(self._apply_request)
        for reason, message in self.core.drain_rejections():
            self._event(f"command_rejected:{reason.value}", message)
        if counters.get("watchdog_trips", 0) != self._trips:
            self._trips = counters["watchdog_trips"]
            self._event("watchdog", self.core.reason, Severity.WARNING)
        if last_publish - self._last_info >= 1.0:
            self._last_info = last_publish
            self._info_pub.put(self._info)
        rate = self._rate
        if last_publish - self._last_stats >= 1.0:
            self._last_stats = last_publish
            self._stats_seq += 1
            report = dict(counters)
            report.update(self._svc_counters)
            report.update(getattr(self.backend, "counters", {}))
            report.update(cpu.report())  # this process's CPU per cycle [us]
            if rate is not None:
                st = rate.stats()
                counters["overruns"] = report["overruns"] = st.overruns
                report["missed_cycles"] = st.missed
                report["jitter_us_p99"] = int(st.jitter_us_p99)
            self._stats_pub.put(encode(ProcessStats(
                seq=self._stats_seq, stamp=time.time(), process="driver", counters=report,
                rss_mb=_rss_mb())))
        if rate is not None:
            rate.sleep()
        return True

    def finish(self) -> None:
        """Leave the robot holding where it is, say so, and close the backend."""
        self.core.hold(self._measured.q, "driver stopped: holding")
        with contextlib.suppress(CdmpError):
            self._last_payload = encode(self.core.state(self._measured))
            self._state_pub.put(self._last_payload)
            self._slow_pub.put(self._last_payload)
        self.backend.close()

def _rss_mb() -> float:
    """Peak resident memory of this process [MB]."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def unknown_op(op: str, ops) -> SimError:
    return SimError(f"unknown sim operation {op!r}", value=op, allowed=sorted(ops))
