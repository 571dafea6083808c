"""A robot cell from Python: launch one (or attach to a running one) and drive it with typed
calls, as an operator would from the command line.

::

    with Cell.launch(lockstep=True) as cell:  # driver + generator (cdmp pair), library, supervisor
        cell.mode(Mode.HAND_GUIDANCE)
        cell.teach("reach", cell.path_from_here([(0.1, 0.1, -0.05)], [2.0]))
        cell.learn("reach")
        cell.run(primitive="reach", space=Space.TASK)
        cell.wait_mode(Mode.IDLE)

Every wait is on the robot clock where it can be (``wait_robot``), so the same script runs in
lockstep and in real time. A refused request raises the subsystem's :class:`CdmpError`
subclass with the refusing process's message (:class:`SupervisorError`, :class:`SimError`,
:class:`LibraryError`, :class:`GeneratorError`); a request nobody answers raises
:class:`BusError`. Simulation controls are under :attr:`Cell.sim`, the library under
:attr:`Cell.library`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from cdmp.apps.cell_controls import LibraryAccess, SimControls
from cdmp.apps.cell_launch import floats, launch_config, logged_argv
from cdmp.apps.launch import ProcessGroup, Spec, _cdmp
from cdmp.bus import Bus, free_base_port
from cdmp.config import CellConfig, override
from cdmp.errors import BusError, CdmpError, ConfigError, GeneratorError, SupervisorError
from cdmp.protocol import (
    DriverState,
    Event,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    GeneratorTelemetry,
    Mode,
    RetreatPolicy,
    Space,
    SupervisorRequest,
    SupervisorStatus,
    decode,
)
from library.task import Task, load_task

__all__ = ["Cell", "Mark", "Recording", "RunRecord", "PROCESSES", "launch_config"]

FIRST_STATE_WAIT_S = 1.0
"""How long :meth:`Cell.state` waits for a first driver state [s, wall]: the decimated feed
it reads sends one every 20 ms of robot time, so a cell attached without waiting may ask
before one came."""

PROCESSES = ("driver", "generator", "library", "supervisor")
"""The processes of a cell, in start order."""


class Mark(NamedTuple):
    """How many driver states and generator telemetry samples were recorded at a moment."""

    states: int
    telemetry: int


class Recording(NamedTuple):
    """Decoded driver states and generator telemetry recorded since a :class:`Mark`."""

    states: list[DriverState]
    telemetry: list[GeneratorTelemetry]


@dataclass(frozen=True)
class RunRecord:
    """What :meth:`Cell.run_primitive` saw: the events of the run, the states and telemetry
    recorded meanwhile (empty unless the cell records) and the mode it ended in."""

    events: list[Event]
    states: list[DriverState]
    telemetry: list[GeneratorTelemetry]
    mode: Mode


def _opened_bus(ns: str, port: int | None, zenoh_config: str | Path | None) -> Bus:
    """A tool session on ``port`` (the local profile's base port; ``None``: the default)."""
    return Bus(None, ns=ns, config=zenoh_config, port=port).open()


def _check_record(record: Any) -> None:
    if not (record is True or record is False or record == "decimated"):
        raise ConfigError(f"record must be True, False or 'decimated', got {record!r}",
                          value=record, allowed=[True, False, "decimated"])


class Cell:
    """An operator's handle on one robot cell (one namespace on one bus).

    Prefer :meth:`launch` or :meth:`attach`; the constructor does no I/O (:meth:`open`
    subscribes). Use as a context manager: :meth:`close` undeclares what the cell declared and
    stops what it launched.

    Args:
        bus: an open tool session (role ``None``) on the cell's bus.
        record: keep every DriverState and GeneratorTelemetry received (for figures);
            ``"decimated"``: those of the decimated feeds only (one every 20 ms of robot time:
            enough for a path's plot, at a twentieth of what the processes send).

    Raises:
        ConfigError: another ``record``.
    """

    def __init__(self, bus: Bus, *, record: bool | str = False) -> None:
        _check_record(record)
        self.bus = bus
        self.keys = bus.keys
        self.recording = record
        self.event_log: list[Event] = []
        """Every event :meth:`events` returned so far."""
        self.sim = SimControls(self)
        self.library = LibraryAccess(self)
        self._lock = threading.Lock()
        self._raw_events: list[bytes] = []
        self._states: list[bytes] = []
        self._telemetry: list[bytes] = []
        self._subs: list[Any] = []
        self._closers: list[Callable[[], object]] = []
        self._state = self._gen = self._sup = None
        self._state_key = self.keys.driver_state  # what open() subscribes to
        self.group: ProcessGroup | None = None
        """The launched processes (``None`` when attached)."""
        self.port: int | None = None
        self.library_root: Path | None = None
        self.exit_codes: dict[str, int] | None = None
        """The launched processes' exit codes (filled in by :meth:`close`)."""

    # ------------------------------------------------------------------ life cycle
    @classmethod
    def launch(cls, config: CellConfig | None = None, *, record: bool | str = False,
               logdir: str | Path | None = None, env: Mapping[str, str] | None = None,
               ready_timeout: float = 90.0, grace: float = 5.0,
               say: Callable[[str], None] | None = None, **overrides: Any) -> Cell:
        """Start a cell's processes (driver, generator, library, supervisor); return it ready.

        The processes and their options are ``config``'s (:meth:`CellConfig.process_argv`)
        with ``overrides`` over it (:func:`launch_config`); ``None``: the default cell, in
        lockstep for the simulation, with the generator in the driver's process (``pair``;
        ``pair=False``: two processes). A given ``config`` is also written to a temporary cell
        file for the supervisor's ``--config`` (gains, thresholds, retreat time). ``bus.port``
        0: a free port on loopback; ``library.root`` "": a temporary folder removed on close.

        Args:
            config: the cell (:func:`cdmp.config.load_cell`).
            record: record states and telemetry (see :meth:`recorded`; ``"decimated"``: of
                the decimated feeds).
            logdir: write each process's output to ``logdir/<name>.log`` (default: inherit).
            env: extra environment variables for the processes.
            ready_timeout: wall time allowed for every process to come up [s].
            grace: shutdown grace before the processes are killed [s].
            say: progress printer.
            overrides: cell keys by dotted name (``**{"driver.sim.viewer": True}``) or short
                name (``_LAUNCH_KEYS``): ``driver`` (``sim``, ``fri``), ``lockstep``, ``pair``
                (the generator in the lockstep driver's process: :mod:`cdmp.apps.pair`),
                ``scene``, ``burndy`` (``True``: the burndy scene, nominal pose, or ``[x, y,
                z(, yaw)]`` [m, rad]), ``command_timeout`` [s], ``rate`` [Hz], ``library``,
                ``ns``, ``port``, ``zenoh_config``, ``ideal_sensing`` (the exact force, no
                sensor model), ``sensing_seed``; ``None`` leaves the key as it is.

        Raises:
            ConfigError: an unknown override or a value the cell does not allow (names the
                key), a cell without the supervisor, or a bad ``record``.
            BusError: the cell was not ready within ``ready_timeout``.
        """
        _check_record(record)  # before anything starts
        cell = launch_config(config, **overrides)
        if not cell.supervisor.enabled:
            raise ConfigError("supervisor.enabled = false: a Cell acts through the supervisor",
                              value=False, allowed=(True,))
        own_lib = not cell.library.root
        libdir = Path(tempfile.mkdtemp(prefix="cdmp-cell-lib-")) if own_lib else Path(
            cell.library.root)
        port = cell.bus.port or free_base_port()
        cell = override(cell, {"bus.port": port, "library.root": str(libdir)})
        cell_file = None
        if config is not None:  # the supervisor reads the gains from the file
            fd, cell_file = tempfile.mkstemp(prefix="cdmp-cell-", suffix=".toml")
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(cell.to_toml())
        argvs = cell.process_argv(_cdmp(), cell_file=cell_file)
        nice = cell.niceness()
        specs = [Spec(n, logged_argv(argv, logdir, n), nice[n]) for n, argv in argvs.items()]
        child_env = {**os.environ, "PYTHONUNBUFFERED": "1",
                     "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **cell.environment(),
                     **(env or {})}
        group = ProcessGroup(specs, env=child_env)
        d = cell.driver
        if say is not None:
            clock = "lockstep" if d.sim.lockstep and d.kind == "sim" else "real time"
            scene = ", burndy scene" if d.kind == "sim" and d.sim.burndy else ""
            gen = "generator in the driver's process" if cell.paired else "generator"
            say(f"launching driver ({d.kind}, {clock}{scene}), {gen}, library ({libdir}), "
                f"supervisor on loopback port {port}")
        stopped: dict[str, int] = {}

        def stop_group() -> None:
            stopped.update(group.stop(grace))
            if say is not None:
                say(f"processes stopped: {stopped}")
            if own_lib:
                shutil.rmtree(libdir, ignore_errors=True)
            if cell_file is not None:
                Path(cell_file).unlink(missing_ok=True)

        group.start(stagger=0.2)
        zenoh_config = cell.bus.zenoh_config or None
        try:
            op = cls(_opened_bus(cell.namespace, port, zenoh_config), record=record).open()
        except BaseException:
            stop_group()
            raise
        op._closers += [stop_group, op.bus.close]
        op.group, op.port, op.library_root, op.exit_codes = group, port, libdir, stopped
        try:
            op.wait_ready(timeout=ready_timeout,
                          processes=tuple(n for n in cell.roles() if n in PROCESSES))
        except BaseException as e:
            gone = {n: p.poll() for n, p in group.procs.items() if p.poll() is not None}
            op.close()
            if isinstance(e, CdmpError) and gone:
                raise BusError(f"{e}; exited: {gone}", value=gone) from None
            raise
        return op

    @classmethod
    def attach(cls, *, ns: str = "iiwa", port: int | None = None,
               zenoh_config: str | Path | None = None, bus: Bus | None = None,
               record: bool | str = False, ready_timeout: float | None = 60.0) -> Cell:
        """A cell over a running one: its own tool session (``ns``, ``port``,
        ``zenoh_config``), or ``bus`` (an open tool session the cell uses and leaves open).
        Waits until every process answers, unless ``ready_timeout`` is ``None``."""
        own = bus is None
        _check_record(record)  # before a session is opened
        bus = _opened_bus(ns, port, zenoh_config) if own else bus
        cell = cls(bus, record=record).open()
        cell.port = port
        if own:
            cell._closers.append(bus.close)
        if ready_timeout is not None:
            try:
                cell.wait_ready(timeout=ready_timeout)
            except BaseException:
                cell.close()
                raise
        return cell

    def open(self) -> Cell:
        """Subscribe to the driver state (every state when recording every one, else the
        decimated feed), generator and supervisor status, the events (and, when recording,
        the states and telemetry samples of the feeds recorded)."""
        bus, keys = self.bus, self.keys
        # the decimated feed unless recording every state: every state sent to a client that
        # reads one now and then cost a lockstep pair ~10 % of its CPU per cycle (and this
        # process one callback per state)
        every = self.recording is True
        self._state_key = keys.driver_state if every else keys.driver_state_slow
        self._state = bus.latest(self._state_key)
        self._gen = bus.latest(keys.generator_status)
        self._sup = bus.latest(keys.supervisor_status)
        self._subs.append(bus.subscribe(keys.events, self._on_event))
        if self.recording:
            telemetry = keys.telemetry("generator") if every else keys.telemetry_slow(
                "generator")
            self._subs += [bus.subscribe(self._state_key, self._on_state),
                           bus.subscribe(telemetry, self._on_telemetry)]
        return self

    def close(self) -> None:
        """Undeclare the cell's subscriptions; close its own session; stop what it launched."""
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        self._subs.clear()
        closers, self._closers = self._closers, []
        for closer in reversed(closers):
            closer()

    def __enter__(self) -> Cell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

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
        """The newest driver state: of every state when recording every one
        (``record=True``), else of the driver's decimated feed (one every 20 ms of robot time,
        and every lockstep heartbeat: at most 20 ms of robot time old). Raises BusError if
        none arrived yet, after waiting up to :data:`FIRST_STATE_WAIT_S` for the first (a
        cell attached without waiting)."""
        payload = self._state.peek() if self._state else None
        if payload is None and self._state is not None and self._state.wait(
                FIRST_STATE_WAIT_S):
            payload = self._state.peek()
        if payload is None:
            raise BusError("no driver state received yet", value=self._state_key)
        return decode(payload, DriverState)

    def status(self) -> SupervisorStatus:
        """The supervisor's newest published status. Raises BusError if none arrived yet."""
        payload = self._sup.peek() if self._sup else None
        if payload is None:
            raise BusError("no supervisor status received yet", value=self.keys.supervisor_status)
        return decode(payload, SupervisorStatus)

    def _status_or_none(self) -> SupervisorStatus | None:
        payload = self._sup.peek() if self._sup else None
        return None if payload is None else decode(payload, SupervisorStatus)

    def generator(self) -> GeneratorStatus | None:
        """The generator's newest published status (``None`` before the first)."""
        payload = self._gen.peek() if self._gen else None
        return None if payload is None else decode(payload, GeneratorStatus)

    def summary(self) -> dict:
        """The supervisor's answer to a status request: mode, task, step, the processes
        alive, the generator's state, the collision count..."""
        return self._supervisor("status", timeout=5.0)

    def robot_time(self) -> float:
        """The robot clock [s] of the newest driver state."""
        return self.state().robot_time

    def events(self) -> list[Event]:
        """The events received since the last call (also appended to :attr:`event_log`)."""
        with self._lock:
            raw, self._raw_events = self._raw_events, []
        fresh = [decode(p, Event) for p in raw]
        self.event_log.extend(fresh)
        return fresh

    def mark(self) -> Mark:
        """Where the recording is now (for :meth:`recorded`)."""
        return Mark(len(self._states), len(self._telemetry))

    def recorded(self, since: Mark | None = None) -> Recording:
        """Decoded states and telemetry recorded since ``since`` (default: all)."""
        since = since or Mark(0, 0)
        return Recording([decode(p, DriverState) for p in self._states[since.states:]],
                         [decode(p, GeneratorTelemetry)
                          for p in self._telemetry[since.telemetry:]])

    def path_from_here(self, offsets, durations, quats=None) -> np.ndarray:
        """Waypoints ``[t, x, y, z(, qw, qx, qy, qz)]`` from the current TCP pose through
        cumulative ``offsets`` [m], each taking its ``durations`` [s] (and reaching its
        ``quats``, if given)."""
        pose = np.array(self.state().tcp_pose)
        rows = [[0.0, *pose[:3]] + ([*pose[3:]] if quats is not None else [])]
        t, p = 0.0, pose[:3].copy()
        for i, (off, dur) in enumerate(zip(offsets, durations, strict=True)):
            t += dur
            p = p + np.asarray(off, float)
            rows.append([t, *p] + (list(quats[i]) if quats is not None else []))
        return np.array(rows)

    # ------------------------------------------------------------------ waiting
    def wait_ready(self, timeout: float = 60.0, processes: Sequence[str] = PROCESSES) -> None:
        """Wait until the supervisor answers, sees ``processes`` alive, a driver state and a
        supervisor status have arrived, the supervisor knows the driver's capabilities (if
        the driver is one of ``processes``: until then it refuses what needs one) and (if it
        is one of ``processes``) the library answers (its liveliness token comes before its
        queryables). Raises BusError after ``timeout`` [s] (wall)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                summary = self._supervisor("status", timeout=2.0)
                alive = summary.get("alive", [])
                caps = summary.get("driver") is not None or "driver" not in processes
                if set(processes) <= set(alive) and caps and self._state.peek() and (
                    self._sup.peek()
                ):
                    if "library" in processes:
                        self.library.list()
                    return
            except CdmpError:
                pass
            time.sleep(0.1)
        raise BusError(f"the cell was not ready within {timeout} s", value=list(processes))

    def wait(self, predicate: Callable[[], Any], *, timeout: float, what: str,
             robot_timeout: float | None = None) -> Any:
        """Poll ``predicate`` until it returns something true, and return that. Raises
        SupervisorError after ``timeout`` [s] of wall time or ``robot_timeout`` [s] of robot
        time, naming ``what`` it waited for."""
        deadline = time.monotonic() + timeout
        t0 = self.robot_time()
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            if robot_timeout is not None and self.robot_time() - t0 > robot_timeout:
                break
            time.sleep(0.01)
        raise SupervisorError(f"timed out waiting for {what}", value=what)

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

        self.wait(passed, timeout=timeout, what=f"{seconds} s of robot time")

    def wait_mode(self, *modes: Mode, timeout: float = 120.0,
                  after: float | None = None) -> SupervisorStatus:
        """Wait for the supervisor to publish one of ``modes``; returns that status.
        ``after`` [s since epoch]: only a status stamped later counts (e.g. the time a
        request's reply came: the newest status received may be from before the request
        changed the mode, and a lockstep pair runs the robot clock ahead of it)."""
        return self.wait(lambda: (s := self._status_or_none()) is not None and s.mode in modes
                         and (after is None or s.stamp > after) and s, timeout=timeout,
                         what=f"mode {[m.value for m in modes]}")

    def wait_generator(self, *states: GeneratorState, timeout: float = 120.0) -> GeneratorStatus:
        """Wait for the generator to report one of ``states``; returns that status."""
        return self.wait(lambda: (g := self.generator()) is not None and g.state in states and g,
                         timeout=timeout, what=f"generator {[s.value for s in states]}")

    # ------------------------------------------------------------------ the supervisor
    def _supervisor(self, op: str, *, timeout: float = 30.0, **args) -> dict:
        reply = self.bus.request(self.keys.supervisor(op), SupervisorRequest(
            op=op, stamp=time.time(), args={k: v for k, v in args.items() if v is not None}),
            timeout=timeout)
        if not reply.ok:
            raise SupervisorError(f"{op}: {reply.error}", value=reply.error)
        return reply.data or {}

    def mode(self, mode: Mode | str, *, primitive: str | None = None, space: Space | None = None,
             zones: Any = None, force_threshold: float | None = None) -> dict:
        """Ask for ``mode`` (IDLE, HAND_GUIDANCE, ROBOT_GUIDANCE along ``primitive`` in
        ``space``, HOLD); returns the supervisor's summary. The supervisor judges the mode
        (a name it does not know is refused with its SupervisorError)."""
        return self._supervisor("mode", mode=mode.value if isinstance(mode, Mode) else mode,
                                primitive=primitive,
                                space=None if space is None else Space(space).value,
                                zones=zones, force_threshold=force_threshold)

    def teach_start(self, name: str, *, label: str = "") -> dict:
        """Start recording a demonstration (HAND_GUIDANCE must be active)."""
        return self._supervisor("teach", action="start", name=name, label=label)

    def teach_stop(self) -> dict:
        """Stop recording and store the demonstration; returns its duration, mean force..."""
        return self._supervisor("teach", action="stop")

    def teach(self, name: str, waypoints, *, label: str = "", **hand) -> dict:
        """Record a demonstration while the simulated hand guides the TCP along
        ``waypoints`` (see :meth:`SimControls.guide`; ``hand``: its gains, ``hold``...); the
        stop's answer with the hand's report under ``"hand"``."""
        self.teach_start(name, label=label)
        self.wait_robot(0.1)
        report = self.sim.guide(waypoints, **hand)
        out = self.teach_stop()
        out["hand"] = report
        return out

    def learn(self, demo: str, *, name: str | None = None, label: str = "",
              n_kernels: int | None = None, **fit) -> dict:
        """Learn the stored demonstration ``demo`` into primitive ``name`` (default: the
        demo's); ``fit``: the supervisor's fit parameters (regressor, stiffness, damping,
        bandwidth, lowpass, orientation, form, overlap). Returns the fit report."""
        return self._supervisor("learn", demo=demo, name=name or demo, label=label,
                                n_kernels=n_kernels, **fit)

    def run(self, task: str | Path | Mapping | Task | None = None, *,
            primitive: str | None = None, space: Space | None = None, goal=None,
            tau: float | None = None, threshold: float | None = None,
            timeout: float | None = None, retreat: RetreatPolicy | None = None,
            feedforward: bool | None = None, start_at: float | None = None) -> dict:
        """Start a task in AUTONOMOUS mode and return at once: ``task`` a library task name,
        a ``.toml`` file, a task body or a :class:`Task`; or one ``primitive`` with the step's
        ``space``, ``goal``, ``tau`` [s], ``threshold`` [m or rad], ``timeout`` [s] and
        ``retreat`` policy. ``feedforward``: the generator's model torque for every step
        (the supervisor's default: off; needs the driver's ``torque``). ``start_at``: the
        robot time [s] the first step's motion starts at, if that step is a primitive (the
        generator holds until then, and a contact meanwhile stops it unstarted; a late RUN
        starts at once with a ``start_late`` event; a resume starts at once)."""
        if (task is None) == (primitive is None):
            raise ConfigError("run needs a task or a primitive, not both",
                              value={"task": task, "primitive": primitive})
        if primitive is not None:
            return self._supervisor(
                "run", primitive=primitive, space=None if space is None else Space(space).value,
                goal=None if goal is None else floats(goal, "goal"), tau=tau,
                threshold=threshold, timeout=timeout, feedforward=feedforward,
                retreat=None if retreat is None else RetreatPolicy(retreat).value,
                start_at=start_at)
        if isinstance(task, Path) or (isinstance(task, str) and task.endswith(".toml")):
            task = load_task(task)
        if isinstance(task, Task):
            task = task.to_dict()
        if isinstance(task, Mapping):
            return self._supervisor("run", task_body=dict(task), feedforward=feedforward,
                                    start_at=start_at)
        return self._supervisor("run", task=task, feedforward=feedforward, start_at=start_at)

    def run_primitive(self, name: str, *, timeout: float = 300.0,
                      during: Callable[[], object] | None = None, **step) -> RunRecord:
        """Run one primitive (``step``: as :meth:`run`) and wait until the supervisor is IDLE,
        HOLD or FAULT again; ``during`` is called on every poll while it runs (to change the
        scene mid-motion, say)."""
        marks = self.mark()
        self.events()
        self.run(primitive=name, **step)
        after = time.time()  # a status stamped later was made after the run began

        def ended():
            if during is not None:
                during()
            s = self._status_or_none()
            return s is not None and s.stamp > after and s.mode in (
                Mode.IDLE, Mode.HOLD, Mode.FAULT) and s

        status = self.wait(ended, timeout=timeout, what=f"the run of {name!r} to end")
        rec = self.recorded(marks)
        return RunRecord(self.events(), rec.states, rec.telemetry, status.mode)

    def goal(self, values) -> dict:
        """Move the running primitive's goal (joint [rad], or task x, y, z [m] (+ quat))."""
        return self._supervisor("goal", goal=floats(values, "goal"))

    def pause(self) -> dict:
        """Pause the running task (HOLD; :meth:`resume` continues it)."""
        return self._supervisor("pause")

    def resume(self) -> dict:
        """Resume after a pause, a retreat, a timeout or an acknowledged fault."""
        return self._supervisor("resume")

    def skip(self) -> dict:
        """Skip the held step."""
        return self._supervisor("skip")

    def abort(self) -> dict:
        """Abort the task (IDLE, holding where the robot is)."""
        return self._supervisor("abort")

    def stop(self) -> dict:
        """Stop any motion and hold (IDLE)."""
        return self._supervisor("stop")

    def ack(self) -> dict:
        """Acknowledge a fault (once the cell is healthy again)."""
        return self._supervisor("ack")

    # ------------------------------------------------------------------ the generator
    def generator_control(self, op: GeneratorOp, *, timeout: float = 5.0, **fields) -> dict:
        """A GeneratorControl request straight to the generator, bypassing the supervisor
        (for experiments that set what the supervisor does not expose, e.g. a stiffness)."""
        reply = self.bus.request(self.keys.generator_control, GeneratorControl(
            op=op, stamp=time.time(), **fields), timeout=timeout)
        if not reply.ok:
            raise GeneratorError(f"generator {op.value}: {reply.error}", value=reply.error)
        return reply.data or {}
