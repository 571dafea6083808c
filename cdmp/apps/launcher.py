"""Process supervision: start a cell's processes, restart the ones that crash, say so on the bus.

:class:`ProcessGroup` starts children in order and stops them together, nothing more (the demo
uses it). :class:`Launcher` supervises a group, from ``cdmp launch`` or from Python::

    with Launcher(specs, ns="iiwa") as launcher:   # start(); stop() on the way out
        while launcher.poll():                     # restarts what died, at its backoff
            time.sleep(0.02)

A child that exits without being asked (any exit: these processes never end on their own) is
started again with the same command after an exponential backoff (:class:`RestartPolicy`:
0.2 s, doubling, capped at 5 s), at most ``max_restarts`` times within ``window`` seconds;
then it is given up (it stays down and the others keep running). With
``on_failure=OnFailure.STOP`` (``cdmp launch --on-failure stop``, for scripts) the first exit
stops everything instead. Every exit, restart and give-up is an :class:`~cdmp.protocol.Event`
on ``<ns>/events/launcher`` (the process, its pid, exit code or signal, the restart count),
and the launcher answers ``<ns>/launcher/status`` (a ``SimRequest`` with op ``status``; per
process: pid, state, restarts, last exit), which ``cdmp status`` shows.

**The driver** is restarted too, never silently: its exit and its restart are ERROR events. A
restart is safe because nothing moves on it: the generator adopts a new driver at its measured
pose (no jump) and the supervisor, which faulted when the driver's liveliness token went, stays
in FAULT until the operator's ``ack`` (tests/scenarios/test_faults.py holds both). Leaving it
down instead would leave a cell that only a full relaunch recovers, which also loses the
interrupted task the supervisor keeps for ``ack`` + ``resume``; the deployed units restart it
as well (``deploy/systemd``). ``restart_driver=False`` (``--no-driver-restart``) leaves it
down (an ERROR event says so), for a cell where someone must look at the robot first. The
events promise the supervisor's FAULT only while a supervisor runs (not under
``--no-supervisor``, nor once it was given up): then they say no supervisor runs.

**The bus session.** The launcher opens one tool Zenoh session (role ``None``) after its
children started; with the local profile it also listens on an ephemeral loopback port, so
other tools (``cdmp status``) find it through gossip. Restarting a child later, while that
session's threads run, is safe: ``subprocess`` forks and execs at once, running only
async-signal-safe code in between, and closes every inherited descriptor (``close_fds``), so
no child shares the launcher's sockets or locks. A session that cannot be opened (any error,
the bus's or Zenoh's) costs the events and the status, never the supervision: the launcher
says so on stderr and ``cdmp status`` finds no launcher. The events publisher drops under
congestion rather than block, since it publishes from :meth:`Launcher.poll`: a stalled
subscriber never delays a restart. The status is answered on the session's serving thread
while :meth:`Launcher.poll` runs; both read and write the children under one lock.
"""

from __future__ import annotations

import collections
import contextlib
import enum
import errno
import json
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from cdmp.bus import Bus, make_config
from cdmp.errors import CdmpError, ConfigError
from cdmp.protocol import Event, Severity, SimRequest, encode

__all__ = ["Spec", "ProcessGroup", "RestartPolicy", "RestartBudget", "OnFailure", "ProcState",
           "Launcher"]

log = logging.getLogger(__name__)

_NICE = shutil.which("nice")


@dataclass(frozen=True)
class Spec:
    """One process of a launch: its name (``driver``, ``generator``...), its command and its
    CPU niceness (0: the launcher's own; a process outside the control loop, such as the
    library, runs at a higher one so that neither it nor its start after a restart takes the
    cores from the driver and the generator)."""

    name: str
    argv: tuple[str, ...]
    nice: int = 0


class ProcessGroup:
    """Children started in order and stopped together."""

    def __init__(self, specs: list[Spec], *, env: dict[str, str] | None = None) -> None:
        self.specs = specs
        self.env = dict(os.environ if env is None else env)
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, *, stagger: float = 0.3) -> None:
        for spec in self.specs:
            self.spawn(spec)
            time.sleep(stagger)

    def spawn(self, spec: Spec) -> subprocess.Popen:
        """Start (or start again) one child; it replaces the one of the same name. A
        ``spec.nice`` above 0 is applied from the first instruction (``nice -n``, which
        ``exec``s the command: the child keeps its pid), its imports included."""
        argv = spec.argv
        if spec.nice > 0:
            if shutil.which(argv[0]) is None:  # as Popen would, not nice's exit 127
                raise FileNotFoundError(errno.ENOENT, "no such program", argv[0])
            if _NICE is None:
                log.warning("no 'nice' program: %s starts at the launcher's niceness",
                            spec.name)
            else:
                argv = (_NICE, "-n", str(spec.nice), *argv)
        self.procs[spec.name] = p = subprocess.Popen(argv, env=self.env)
        return p

    def exited(self) -> tuple[str, int] | None:
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is not None:
                return name, rc
        return None

    def stop(self, grace: float = 5.0) -> dict[str, int]:
        for p in reversed(list(self.procs.values())):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        return codes


@dataclass(frozen=True)
class RestartPolicy:
    """When a dead process is started again.

    Args:
        backoff: delay before the first restart [s] (default 0.2); each further restart
            within ``window`` doubles it.
        backoff_max: the delay's cap [s] (default 5).
        max_restarts: restarts allowed within ``window`` (default 5, as the systemd units);
            the next death gives the process up.
        window: the sliding window of ``max_restarts`` [s] (default 60).

    Raises:
        ConfigError: a value out of its range (named, with the range).
    """

    backoff: float = 0.2
    backoff_max: float = 5.0
    max_restarts: int = 5
    window: float = 60.0

    def __post_init__(self) -> None:
        for name, lo in (("backoff", 0.0), ("backoff_max", self.backoff), ("window", 0.0)):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= lo):
                raise ConfigError(f"restart {name} {value!r} out of range [{lo}, inf) s",
                                  value=value, allowed=(lo, math.inf))
        if not isinstance(self.max_restarts, int) or self.max_restarts < 0:
            raise ConfigError(f"max_restarts {self.max_restarts!r} must be an integer >= 0",
                              value=self.max_restarts, allowed=(0, math.inf))


class RestartBudget:
    """The restarts one process has left (pure: times in, decisions out).

    Not thread-safe: :class:`Launcher` calls it under its lock. :meth:`recent` only reads
    (a status request may ask at any time); :meth:`delay` and :meth:`restarted`, the
    supervision loop's, also forget restarts that left the window.
    """

    def __init__(self, policy: RestartPolicy) -> None:
        self.policy = policy
        self._restarts: collections.deque[float] = collections.deque()

    def recent(self, now: float) -> int:
        """Restarts within the window before ``now`` (monotonic [s]); changes nothing."""
        return sum(1 for t in self._restarts if now - t <= self.policy.window)

    def delay(self, now: float) -> float | None:
        """The backoff [s] before restarting a process that died at ``now``, or ``None``
        when it has used its ``max_restarts`` within the window (give it up)."""
        self._forget(now)
        n = len(self._restarts)
        if n >= self.policy.max_restarts:
            return None
        return min(self.policy.backoff * 2.0**n, self.policy.backoff_max)

    def restarted(self, now: float) -> None:
        self._forget(now)
        self._restarts.append(now)

    def _forget(self, now: float) -> None:
        while self._restarts and now - self._restarts[0] > self.policy.window:
            self._restarts.popleft()


class OnFailure(enum.StrEnum):
    RESTART = "restart"  # restart what died (backoff, limit); the others keep running
    STOP = "stop"  # the first exit stops everything (scripts)


class ProcState(enum.StrEnum):
    RUNNING = "running"
    RESTARTING = "restarting"  # dead, waiting out its backoff
    GAVE_UP = "gave_up"  # out of restarts: stays down
    DOWN = "down"  # a driver left down (restart_driver=False)
    STOPPED = "stopped"  # stopped by the launcher


@dataclass
class _Child:
    spec: Spec
    budget: RestartBudget
    state: ProcState = ProcState.RUNNING
    pid: int = 0
    restarts: int = 0
    started: float = 0.0  # wall clock [s]
    last_exit: int | None = None
    exited: float = 0.0  # wall clock [s]
    restart_at: float = math.inf  # monotonic [s]


def _exit_text(rc: int | None) -> str:
    if rc is None:
        return "failed to start"
    if rc < 0:
        return f"was killed by {_signal_name(rc)}"
    return f"exited with code {rc}"


def _signal_name(rc: int | None) -> str:
    if rc is None or rc >= 0:
        return ""
    try:
        return signal.Signals(-rc).name
    except ValueError:
        return f"signal {-rc}"


class Launcher:
    """A supervised process group (see the module docstring).

    Args:
        specs: the processes, in start order (driver first).
        ns: robot namespace (events and the status queryable live under it).
        zenoh_config: Zenoh JSON5 file for the launcher's own session (default: the local
            profile, or ``CDMP_ZENOH_CONFIG``).
        env: the children's environment (default: this process's).
        on_failure: restart what dies, or stop everything at the first exit.
        policy: backoff and restart limit.
        restart_driver: restart a dead ``driver`` (with ERROR events), or leave it down.
        bus: open the session for events and status (False: supervision only; the events
            are still kept in :attr:`events`).
        stagger: pause between starting two children [s].
        grace: shutdown grace before SIGKILL [s].
        out: where one line per exit, restart and give-up is printed (default stderr).
    """

    def __init__(self, specs: Sequence[Spec], *, ns: str = "iiwa",
                 zenoh_config: str | Path | None = None, env: dict[str, str] | None = None,
                 on_failure: OnFailure | str = OnFailure.RESTART,
                 policy: RestartPolicy | None = None, restart_driver: bool = True,
                 bus: bool = True, stagger: float = 0.3, grace: float = 5.0,
                 out: TextIO | None = None) -> None:
        try:
            self.on_failure = OnFailure(on_failure)
        except ValueError:
            raise ConfigError(f"unknown on-failure policy {on_failure!r}", value=on_failure,
                              allowed=[p.value for p in OnFailure]) from None
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ConfigError(f"process names must be unique, got {names}", value=names)
        self.policy = policy or RestartPolicy()
        self.group = ProcessGroup(list(specs), env=env)
        self.ns = ns
        self.restart_driver = restart_driver
        self.stagger = stagger
        self.grace = grace
        self.failed: str | None = None  # the process whose exit stopped the group
        self.exit_codes: dict[str, int] = {}  # filled by stop()
        self.events: collections.deque[Event] = collections.deque(maxlen=1000)
        self._zenoh_config = zenoh_config
        self._want_bus = bus
        self._out = out
        self._bus: Bus | None = None
        self._events_pub = None
        self._seq = 0
        self._lock = threading.Lock()
        self._children = {s.name: _Child(s, RestartBudget(self.policy)) for s in specs}
        self._started = False
        self._stopped = False
        self._listen_file: Path | None = None

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Launcher:
        """Start every child in order, then open the bus session and announce them."""
        if self._started:
            raise CdmpError("the launcher was already started")
        self._started = True
        for spec in self.group.specs:
            child = self._children[spec.name]
            if not self._spawn(child):
                self._on_exit(child, None, time.monotonic())
            time.sleep(self.stagger)
        if self._want_bus:
            self._open_bus()
        self._event("launched", "launched: " + ", ".join(
            f"{c.spec.name} (pid {c.pid})" for c in self._children.values()), Severity.INFO,
            {"pids": self.pids()})
        return self

    def __enter__(self) -> Launcher:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def poll(self) -> bool:
        """Look at every child once: announce what died, restart what is due. Returns False
        when the launcher has nothing left to do (``on_failure=stop`` tripped, or every
        process is down for good); call :meth:`stop` then."""
        if self._stopped or self.failed is not None:
            return False
        now = time.monotonic()
        for child in self._children.values():
            if child.state is ProcState.RUNNING:
                proc = self.group.procs.get(child.spec.name)
                rc = None if proc is None else proc.poll()
                if rc is not None:
                    self._on_exit(child, rc, now)
                    if self.failed is not None:
                        return False
            elif child.state is ProcState.RESTARTING and now >= child.restart_at:
                self._restart(child, now)
        return any(c.state in (ProcState.RUNNING, ProcState.RESTARTING)
                   for c in self._children.values())

    def run(self, stop: threading.Event, *, period: float = 0.02) -> int:
        """Poll every ``period`` [s] until ``stop`` is set (0) or :meth:`poll` gives up (1);
        then stop everything."""
        rc = 0
        while not stop.wait(period):
            if not self.poll():
                rc = 1
                break
        self.stop()
        return rc

    def stop(self) -> dict[str, int]:
        """Stop every child (SIGTERM in reverse start order, SIGKILL after ``grace``) and
        close the session. Returns each child's exit code. Idempotent."""
        if self._stopped or not self._started:
            self._stopped = True
            return dict(self.exit_codes)
        self._stopped = True
        self._event("stopping", "stopping every process", Severity.INFO)
        codes = self.exit_codes = self.group.stop(self.grace)
        with self._lock:
            for child in self._children.values():
                child.state = ProcState.STOPPED
        if self._bus is not None:
            self._events_pub = None
            self._bus.close()
            self._bus = None
        return codes

    # ------------------------------------------------------------------ reading
    def pids(self) -> dict[str, int]:
        """The pid of every child (of the newest start of each)."""
        with self._lock:
            return {name: c.pid for name, c in self._children.items()}

    def status(self) -> dict:
        """The launcher's view: per process pid, state, restarts, last exit."""
        now = time.time()
        with self._lock:
            procs = {name: {
                "pid": c.pid, "state": c.state.value, "restarts": c.restarts,
                "restarts_in_window": c.budget.recent(time.monotonic()),
                "last_exit": c.last_exit, "last_signal": _signal_name(c.last_exit),
                "last_exit_ago_s": round(now - c.exited, 3) if c.exited else None,
                "uptime_s": round(now - c.started, 3) if c.state is ProcState.RUNNING
                else 0.0} for name, c in self._children.items()}
        return {"pid": os.getpid(), "on_failure": self.on_failure.value,
                "restart_driver": self.restart_driver,
                "policy": {"backoff_s": self.policy.backoff,
                           "backoff_max_s": self.policy.backoff_max,
                           "max_restarts": self.policy.max_restarts,
                           "window_s": self.policy.window},
                "processes": procs}

    # ------------------------------------------------------------------ internals
    def _spawn(self, child: _Child) -> bool:
        try:
            proc = self.group.spawn(child.spec)
        except OSError as e:
            self._say(f"cannot start {child.spec.name}: {e}")
            log.error("cannot start %s: %s", child.spec.name, e)
            return False
        with self._lock:
            child.pid, child.started, child.state = proc.pid, time.time(), ProcState.RUNNING
        return True

    def _on_exit(self, child: _Child, rc: int | None, now: float) -> None:
        name, old_pid = child.spec.name, child.pid
        how = _exit_text(rc)
        is_driver = name == "driver"
        data = {"process": name, "pid": old_pid, "exit_code": rc, "signal": _signal_name(rc),
                "restarts": child.restarts}
        with self._lock:
            child.last_exit, child.exited = rc, time.time()
        if self.on_failure is OnFailure.STOP:
            self.failed = name
            with self._lock:
                child.state = ProcState.STOPPED
            self._event("process_exit", f"{name} (pid {old_pid}) {how}; stopping the others",
                        Severity.ERROR, {**data, "action": "stop"})
            return
        if is_driver and not self.restart_driver:
            with self._lock:
                child.state = ProcState.DOWN
            self._event("process_exit", f"driver (pid {old_pid}) {how}; left down "
                        f"(--no-driver-restart){self._fault_note('nothing moves')}",
                        Severity.ERROR, {**data, "action": "leave"})
            return
        with self._lock:
            delay = child.budget.delay(now)
        if delay is None:
            with self._lock:
                child.state = ProcState.GAVE_UP
            self._event("process_gave_up", f"{name} (pid {old_pid}) {how}; giving up after "
                        f"{self.policy.max_restarts} restarts within {self.policy.window:g} s: "
                        "it stays down, the others keep running", Severity.ERROR,
                        {**data, "action": "give_up"})
            return
        with self._lock:
            child.state, child.restart_at = ProcState.RESTARTING, now + delay
        self._event("process_exit", f"{name} (pid {old_pid}) {how}; restart "
                    f"{child.restarts + 1} in {delay:.2f} s",
                    Severity.ERROR if is_driver else Severity.WARNING,
                    {**data, "action": "restart", "delay_s": delay})

    def _restart(self, child: _Child, now: float) -> None:
        name, old_pid, rc = child.spec.name, child.pid, child.last_exit
        with self._lock:
            child.budget.restarted(now)
            child.restarts += 1
        if not self._spawn(child):
            self._on_exit(child, None, now)
            return
        note = self._fault_note("the new driver is adopted at its measured pose") if (
            name == "driver") else ""
        self._event("process_restart", f"{name} restarted (pid {old_pid} -> {child.pid}, "
                    f"restart {child.restarts}; it {_exit_text(rc)}){note}",
                    Severity.ERROR if name == "driver" else Severity.WARNING,
                    {"process": name, "pid": child.pid, "old_pid": old_pid, "exit_code": rc,
                     "signal": _signal_name(rc), "restarts": child.restarts})

    def _fault_note(self, then: str) -> str:
        """What holds the cell after a driver's death: the supervisor's FAULT, but only when
        a supervisor runs (not under ``--no-supervisor``, nor once it was given up)."""
        with self._lock:
            sup = self._children.get("supervisor")
            running = sup is not None and sup.state is ProcState.RUNNING
        if running:
            return f": the supervisor stays in FAULT until ack; {then}"
        return f": no supervisor runs (no FAULT to ack); {then}"

    def _event(self, kind: str, message: str, severity: Severity, data: dict | None = None):
        self._seq += 1
        ev = Event(seq=self._seq, stamp=time.time(), source="launcher", kind=kind,
                   severity=severity, message=message, data=data)
        self.events.append(ev)
        if severity is not Severity.INFO:
            self._say(message)
        if self._events_pub is not None:
            try:
                self._events_pub.put(encode(ev))
            except Exception as e:  # the bus is a window on the launcher, never its job
                log.warning("could not publish %s: %s", kind, e)

    def _say(self, message: str) -> None:
        print(f"cdmp launch: {message}", file=self._out or sys.stderr, flush=True)

    def _open_bus(self) -> None:
        bus = None
        try:
            bus = Bus(None, ns=self.ns, config=self._tool_config())
            try:
                bus.open()
            finally:
                if self._listen_file is not None:
                    self._listen_file.unlink(missing_ok=True)
            pub = self._declare(bus)
        except Exception as e:  # CdmpError or Zenoh's own: the bus is a window, not the job
            log.warning("launcher: no bus session (%s: %s): no events, no status",
                        type(e).__name__, e)
            self._say(f"no bus session ({type(e).__name__}: {e}): supervising without events "
                      "or status (`cdmp status` shows no launcher)")
            if bus is not None:
                with contextlib.suppress(Exception):
                    bus.close()
            return
        self._bus, self._events_pub = bus, pub

    def _declare(self, bus: Bus):
        """The status queryable and the events publisher on ``bus``; returns the latter."""
        bus.serve(bus.keys.launcher_status, SimRequest, self._answer_status, {})
        # dropping, never blocking: the events go out from poll(), and a stalled subscriber
        # must never hold up a restart
        return bus.event_publisher(bus.keys.events_of("launcher"), hot_loop=True)

    def _tool_config(self) -> str | Path | None:
        """The local profile plus an ephemeral loopback listener (a tool that only connects
        is reachable by no other tool); any other profile as it is."""
        if self._zenoh_config or os.environ.get("CDMP_ZENOH_CONFIG"):
            return self._zenoh_config
        cfg = make_config(None)
        cfg.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        fd, path = tempfile.mkstemp(prefix="cdmp-launcher-", suffix=".json5")
        with os.fdopen(fd, "w") as f:
            f.write(str(cfg))
        self._listen_file = Path(path)
        return self._listen_file

    def _answer_status(self, req: SimRequest) -> dict:
        if req.op != "status":
            raise CdmpError(f"unknown launcher operation {req.op!r}", value=req.op,
                            allowed=["status"])
        return self.status()
