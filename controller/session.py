"""An operator's session over the bus: the scripted operator of the demo, the experiments and
the scenario tests.

:class:`OperatorSession` wraps a tool :class:`~cdmp.bus.Bus` with what an operator does —
change modes, guide the arm by hand (in simulation, the scripted hand of ``<ns>/sim/hand``),
record and learn demonstrations, run tasks, place obstacles — and waits on the robot clock, so
the same script runs in lockstep and in real time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cdmp.bus import Bus
from cdmp.errors import BusError, SupervisorError
from cdmp.protocol import (
    DriverState,
    Event,
    GeneratorControl,
    GeneratorOp,
    GeneratorStatus,
    GeneratorTelemetry,
    LibraryRequest,
    Mode,
    SimRequest,
    SupervisorRequest,
    SupervisorStatus,
    decode,
)

__all__ = ["OperatorSession"]


class OperatorSession:
    """Operator actions on one robot namespace.

    Args:
        bus: an open tool bus (role ``None``).
        record: keep every DriverState and GeneratorTelemetry received (for figures).
    """

    def __init__(self, bus: Bus, *, record: bool = False) -> None:
        self.bus = bus
        self.keys = bus.keys
        self._state = bus.latest(self.keys.driver_state)
        self._gen = bus.latest(self.keys.generator_status)
        self._sup = bus.latest(self.keys.supervisor_status)
        self.events: list[Event] = []
        self._lock = threading.Lock()
        self._raw_events: list[bytes] = []
        bus.subscribe(self.keys.events, self._on_event)
        self.recording = record
        self._states: list[bytes] = []
        self._telemetry: list[bytes] = []
        if record:
            bus.subscribe(self.keys.driver_state, self._on_state)
            bus.subscribe(self.keys.telemetry("generator"), self._on_telemetry)

    # ------------------------------------------------------------------ callbacks (store only)
    def _on_event(self, sample) -> None:
        with self._lock:
            self._raw_events.append(sample.payload.to_bytes())

    def _on_state(self, sample) -> None:
        if self.recording:
            self._states.append(sample.payload.to_bytes())

    def _on_telemetry(self, sample) -> None:
        if self.recording:
            self._telemetry.append(sample.payload.to_bytes())

    # ------------------------------------------------------------------ reading
    def state(self) -> DriverState:
        payload = self._state.peek()
        if payload is None:
            raise BusError("no driver state received yet")
        return decode(payload, DriverState)

    def generator(self) -> GeneratorStatus | None:
        p = self._gen.peek()
        return None if p is None else decode(p, GeneratorStatus)

    def supervisor(self) -> SupervisorStatus | None:
        p = self._sup.peek()
        return None if p is None else decode(p, SupervisorStatus)

    def robot_time(self) -> float:
        return self.state().robot_time

    def new_events(self) -> list[Event]:
        with self._lock:
            raw, self._raw_events = self._raw_events, []
        fresh = [decode(p, Event) for p in raw]
        self.events.extend(fresh)
        return fresh

    def recorded(self, since_states: int = 0, since_telemetry: int = 0):
        """Decoded (states, telemetry) recorded since the given counts."""
        states = [decode(p, DriverState) for p in self._states[since_states:]]
        telem = [decode(p, GeneratorTelemetry) for p in self._telemetry[since_telemetry:]]
        return states, telem

    def marks(self) -> tuple[int, int]:
        return len(self._states), len(self._telemetry)

    # ------------------------------------------------------------------ waiting
    def wait_ready(self, timeout: float = 60.0,
                   processes=("driver", "generator", "supervisor", "library")) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                status = self.sup("status", timeout=2.0)
                if set(processes) <= set(status.get("alive", [])) and self._state.peek():
                    return
            except (BusError, SupervisorError):
                pass
            time.sleep(0.1)
        raise BusError(f"the system was not ready within {timeout} s")

    def wait_until(self, predicate: Callable[[], Any], *, timeout: float, what: str,
                   robot_timeout: float | None = None) -> Any:
        """Wait (wall ``timeout``, and optionally ``robot_timeout`` of robot time)."""
        deadline = time.monotonic() + timeout
        t0 = self.robot_time()
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            if robot_timeout is not None and self.robot_time() - t0 > robot_timeout:
                break
            time.sleep(0.01)
        raise SupervisorError(f"timed out waiting for {what}")

    def wait_robot(self, seconds: float, *, timeout: float = 120.0) -> None:
        """Let ``seconds`` of robot time pass. A simulation reset starts the robot clock
        again: time seen going backwards restarts the count from there (the newest state may
        still be the one from before a reset that was just answered)."""
        start = last = self.robot_time()

        def passed() -> bool:
            nonlocal start, last
            now = self.robot_time()
            if now < last:
                start = now
            last = now
            return now - start >= seconds

        self.wait_until(passed, timeout=timeout, what=f"{seconds} s of robot time")

    def wait_mode(self, *modes: Mode, timeout: float = 120.0) -> SupervisorStatus:
        return self.wait_until(
            lambda: (s := self.supervisor()) is not None and s.mode in modes and s,
            timeout=timeout, what=f"mode {[m.value for m in modes]}")

    # ------------------------------------------------------------------ acting
    def sup(self, op: str, *, timeout: float = 30.0, **args) -> dict:
        """A supervisor request; raises SupervisorError with the supervisor's reason."""
        reply = self.bus.request(self.keys.supervisor(op), SupervisorRequest(
            op=op, stamp=time.time(), args=args), timeout=timeout)
        if not reply.ok:
            raise SupervisorError(f"{op}: {reply.error}", value=reply.error)
        return reply.data or {}

    def sim(self, op: str, *, timeout: float = 10.0, **args) -> dict:
        reply = self.bus.request(self.keys.sim(op), SimRequest(op=op, args=args),
                                 timeout=timeout)
        if not reply.ok:
            raise SupervisorError(f"sim {op}: {reply.error}", value=reply.error)
        return reply.data or {}

    def guide(self, waypoints, *, settle: float = 0.0, **gains) -> dict:
        """Guide the TCP by hand along timed waypoints (robot time); returns the hand's
        report (mean force it needed)."""
        info = self.sim("hand", action="start", waypoints=np.asarray(waypoints).tolist(),
                        **gains)
        self.wait_robot(info["duration"] + settle + 0.05)
        return self.sim("hand", action="report")

    def teach(self, name: str, waypoints, *, label: str = "", **gains) -> dict:
        """Hand-guide a demonstration and store it (HAND_GUIDANCE must be active)."""
        self.sup("teach", action="start", name=name, label=label)
        self.wait_robot(0.1)
        hand = self.guide(waypoints, **gains)
        out = self.sup("teach", action="stop")
        out["hand"] = hand
        return out

    def path_from_here(self, offsets, durations, quats=None) -> np.ndarray:
        """Waypoints ``[t, x, y, z(, quat)]`` from the current TCP position through
        cumulative ``offsets`` [m] taking ``durations`` [s] each."""
        pose = np.array(self.state().tcp_pose)
        rows = [[0.0, *pose[:3]] + ([*pose[3:]] if quats is not None else [])]
        t, p = 0.0, pose[:3].copy()
        for i, (off, dur) in enumerate(zip(offsets, durations, strict=True)):
            t += dur
            p = p + np.asarray(off, float)
            row = [t, *p]
            if quats is not None:
                row += list(quats[i])
            rows.append(row)
        return np.array(rows)

    # ------------------------------------------------------------------ experiments
    def generator_request(self, op: GeneratorOp, *, timeout: float = 5.0, **fields) -> dict:
        """A GeneratorControl request straight to the generator (bypassing the supervisor:
        for experiments that set what the supervisor does not expose, e.g. a stiffness)."""
        reply = self.bus.request(self.keys.generator_control, GeneratorControl(
            op=op, stamp=time.time(), **fields), timeout=timeout)
        if not reply.ok:
            raise SupervisorError(f"generator {op.value}: {reply.error}", value=reply.error)
        return reply.data or {}

    def library_get(self, kind: str, name: str, *, timeout: float = 10.0) -> dict:
        """The stored body of a library item (``kind`` demo / primitive / task)."""
        reply = self.bus.request(self.keys.library("get"), LibraryRequest(
            op="get", kind=kind, name=name, stamp=time.time()), timeout=timeout)
        if not reply.ok:
            raise SupervisorError(f"library get {kind}/{name}: {reply.error}",
                                  value=reply.error)
        return (reply.data or {})["body"]

    def run_primitive(self, name: str, *, timeout: float = 300.0,
                      during: Callable[[], object] | None = None, **step) -> dict:
        """Run one primitive in AUTONOMOUS (``step``: space, goal, tau, threshold, timeout,
        retreat) and wait until the supervisor is IDLE or HOLD again; ``during`` is called
        on every poll while it runs (to change the scene mid-motion, say). Returns the
        events, and (if recording) the states and telemetry of the run, and the final mode."""
        marks = self.marks()
        self.new_events()
        self.sup("run", primitive=name, **step)
        after = time.time()  # a status stamped later was made after the run began

        def ended():
            if during is not None:
                during()
            s = self.supervisor()
            return s is not None and s.stamp > after and s.mode in (
                Mode.IDLE, Mode.HOLD, Mode.FAULT) and s

        status = self.wait_until(ended, timeout=timeout, what=f"the run of {name!r} to end")
        states, telem = self.recorded(*marks)
        return {"events": self.new_events(), "states": states, "telemetry": telem,
                "mode": status.mode}
