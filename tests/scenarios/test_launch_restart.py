"""``cdmp launch`` supervises: a generator, supervisor or library SIGKILLed mid-task is back
within 3 s (new pid, new liveliness token), the others untouched, the arm held, the supervisor
in FAULT until ``cdmp ack``, and ``cdmp resume`` finishes the task. Real ``cdmp launch`` (real
time and lockstep), real Zenoh on loopback, real MuJoCo; the operator speaks through the real
command line (``python -m cdmp.apps.cli ack``).

How the arm is held after each kill (the fault semantics of tests/scenarios/test_faults.py):

- **generator**: in real time the driver's watchdog holds it (HOLD at most the watchdog's
  20 ms of robot time after the last command it accepted); in lockstep the robot clock stops
  with the generator (one cycle per command), so the arm cannot move until the restarted
  generator commands, and it commands the held setpoint.
- **supervisor**: the generator sees the token go and pauses the primitive (speed ramped to
  zero); the restarted supervisor adopts it in FAULT.
- **library**: the primitive in flight needs no library and finishes at its goal, where the
  arm holds; the supervisor faults at the step boundary.

- **driver** (killed while commanding, mid-motion): ERROR events for its exit and restart,
  the supervisor in FAULT; the generator adopts the restarted driver where it measures
  itself (a new sim starts at its home pose) and nothing moves until ``ack``; ``ack`` +
  ``resume`` finish the interrupted task (ending where ``back`` ends).

A VM stall measured in real time (a stale driver state, watchdog trips in the kill window)
skips the real-time test and says what was measured; the lockstep tests never skip.

Each test prints its figures (``-s``): the robot time from the kill to the held setpoint (and
to the driver's HOLD for the generator in real time), the wall time from the kill to the new
liveliness token, and whether the task finished after ``resume``.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import pytest
from support import request_ok, request_until_up, wait_for

from cdmp.bus import ROLE_PORT_OFFSET, Bus
from cdmp.protocol import (
    DriverState,
    DriverStatus,
    Event,
    GeneratorState,
    GeneratorStatus,
    LibraryRequest,
    Mode,
    Severity,
    SimRequest,
    SupervisorRequest,
    SupervisorStatus,
    decode,
)
from generator import fit

pytestmark = pytest.mark.scenario

DT = 0.001
WATCHDOG = 0.020
"""The driver's default ``--command-timeout`` [s]."""
RESTART_BOUND = 3.0
"""Issue 16: the killed process is back (new liveliness token) within this long [wall s]."""
HELD_TOL = 2e-3
"""[rad] A setpoint within this of where it ends is held: on a loaded VM in real time a
watchdog trip sets the setpoint to the measured pose (a step of the tracking error, about a
milliradian) and the next command takes it back; in lockstep the held setpoint is exact."""
SWING = np.array([0.35, -0.25, -0.3, 0.35, 0.3, 0.3, 0.4])  # keeps the TCP above the table
T_SWING = 2.5
TASK = {"name": "out-and-back", "steps": [
    {"kind": "primitive", "primitive": "out", "space": "joint", "threshold": 0.01},
    {"kind": "primitive", "primitive": "back", "space": "joint", "threshold": 0.01},
]}
CELL = ("driver", "generator", "library", "supervisor")


@pytest.fixture
def bus_port(monkeypatch) -> int:
    """A base port below the kernel's ephemeral range (32768-60999 on Linux): a restarted
    process binds its port again while its peers keep connecting to it, and a connect whose
    ephemeral source port happens to equal that port connects to itself and holds it (seen:
    a driver refused its port for a minute). Ports below the range are never a source port."""
    span = max(ROLE_PORT_OFFSET.values()) + 1
    for _ in range(200):
        base = random.randrange(20000, 32768 - 8, 8)
        ok = True
        for port in range(base, base + span):
            with socket.socket() as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    ok = False
                    break
        if ok:
            monkeypatch.setenv("CDMP_BUS_PORT", str(base))
            return base
    pytest.fail("no free port range below the ephemeral range")


class _Watch:
    """What a tool session sees of a launched cell: the latest driver, generator and
    supervisor status, every event, liveliness changes (with their arrival time) and, when
    asked, every driver state (callbacks only store; decoding happens later)."""

    def __init__(self, bus: Bus, env: dict[str, str]) -> None:
        self.bus, self.keys, self.env = bus, bus.keys, env
        self._state = bus.latest(self.keys.driver_state)
        self._gen = bus.latest(self.keys.generator_status)
        self._sup = bus.latest(self.keys.supervisor_status)
        self._lock = threading.Lock()
        self._events: list[bytes] = []
        self._states: list[bytes] = []
        self.recording = False
        self.alive: list[tuple[float, str, bool]] = []
        bus.subscribe(self.keys.events, self._on_event)
        bus.subscribe(self.keys.driver_state, self._on_state)
        bus.watch_alive(lambda name, up: self.alive.append((time.monotonic(), name, up)))

    def _on_event(self, sample) -> None:
        with self._lock:
            self._events.append(sample.payload.to_bytes())

    def _on_state(self, sample) -> None:
        if self.recording:
            self._states.append(sample.payload.to_bytes())

    # reading
    def state(self) -> DriverState:
        return decode(wait_for(self._state.peek, 30, "a driver state"), DriverState)

    def generator(self) -> GeneratorStatus | None:
        p = self._gen.peek()
        return None if p is None else decode(p, GeneratorStatus)

    def supervisor(self) -> SupervisorStatus | None:
        p = self._sup.peek()
        return None if p is None else decode(p, SupervisorStatus)

    def events(self, kind: str, source: str, since: float = 0.0) -> list[Event]:
        with self._lock:
            raw = list(self._events)
        return [e for e in map(lambda p: decode(p, Event), raw)
                if e.kind == kind and e.source == source and e.stamp >= since]

    def states(self) -> list[DriverState]:
        return [decode(p, DriverState) for p in self._states]

    def came_up(self, name: str, after: float) -> float | None:
        """Arrival time of ``name``'s liveliness token after ``after`` (monotonic)."""
        return next((t for t, n, up in list(self.alive) if n == name and up and t > after),
                    None)

    def launcher(self) -> dict:
        reply = request_until_up(self.bus, self.keys.launcher_status, SimRequest(op="status"),
                                 timeout=20.0)
        assert reply.ok, reply.error
        return reply.data["processes"]

    # acting
    def sup(self, op: str, **args) -> dict:
        return request_ok(self.bus, self.keys.supervisor(op), SupervisorRequest(
            op=op, stamp=time.time(), args=args), timeout=30.0)

    def cli(self, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "cdmp.apps.cli", *argv], env=self.env,
                              capture_output=True, text=True, timeout=120)

    # waiting
    def wait_mode(self, mode: Mode, timeout: float = 120.0, after: float = 0.0):
        return wait_for(lambda: (s := self.supervisor()) is not None and s.mode is mode and (
            s.stamp > after) and s, timeout, f"supervisor {mode.value}",
            show=self.supervisor)

    def wait_robot(self, seconds: float, timeout: float = 120.0) -> None:
        t0 = self.state().robot_time
        wait_for(lambda: self.state().robot_time - t0 >= seconds, timeout,
                 f"{seconds} s of robot time")

    def wait_ready(self) -> dict:
        def ready():
            try:
                status = self.sup("status")
            except Exception:  # not up yet (no answer, or refused)
                return None
            return set(CELL) <= set(status["alive"]) and status["mode"] == "IDLE" and (
                self._state.peek() is not None)

        wait_for(ready, 90, "the launched cell ready", every=0.2)
        procs = self.launcher()
        assert {n: p["state"] for n, p in procs.items()} == dict.fromkeys(CELL, "running")
        return procs


def _launch(procs, *options: str) -> None:
    procs.start("launch", "launch", "--driver", "sim", "--library",
                str(procs.tmp_path / "library"), *options)


def _clear_startup_fault(cell: _Watch) -> None:
    """A real-time cell on a loaded VM may fault before the test did anything (a driver
    state stale for the supervisor's 0.3 s): that is not what the test is about; say so and
    acknowledge it."""
    status = cell.sup("status")
    if status["mode"] == Mode.FAULT.value:
        warnings.warn(f"the cell faulted before the test ({status['fault']}): acknowledged",
                      stacklevel=2)
        wait_for(lambda: _try_ack(cell), 30, "the start-up fault acknowledged")


def _try_ack(cell: _Watch) -> bool:
    try:
        cell.sup("ack")
    except AssertionError:  # not healthy yet
        return False
    return True


def _swing(q_from: np.ndarray, q_to: np.ndarray):
    t = np.linspace(0.0, T_SWING, int(T_SWING / DT) + 1)
    s = 0.5 - 0.5 * np.cos(np.pi * t / T_SWING)
    return fit(t, q_from + s[:, None] * (q_to - q_from), n_kernels=40, groups={"joints": 7})


def _teach(cell: _Watch, q0: np.ndarray) -> None:
    """Store ``out`` (q0 -> q0 + SWING) and ``back`` as learned primitives."""
    for name, prim in (("out", _swing(q0, q0 + SWING)), ("back", _swing(q0 + SWING, q0))):
        # (until up: the library's token may be seen before this session reached its port)
        reply = request_until_up(cell.bus, cell.keys.library("put"), LibraryRequest(
            op="put", kind="primitive", name=name, body=prim.to_dict(), stamp=time.time()),
            timeout=30.0)
        assert reply.ok, reply.error


def _vm_stall(clock: str, why: str) -> None:
    """A second fault on top of the kill (a stale driver state, extra watchdog trips): the
    test fails, saying what was measured, in either clock. It never skips: a real-time cell
    that a loaded machine stalls this much is a finding, not a pass (in lockstep the clock
    waits for the processes, so it cannot happen there at all)."""
    where = "in lockstep, where no VM stall may matter" if clock == "lockstep" else (
        "in real time (a VM stall or a defect: both are to be found, not skipped)")
    pytest.fail(f"{where}: {why}")


def _through_vm_holds(cell: _Watch, predicate, timeout: float, what: str,
                      clock: str = "realtime"):
    """Wait for ``predicate``; a task the driver's watchdog held because the loaded VM
    starved the real-time loop (the supervisor's HOLD "driver held the arm") is resumed, as
    an operator would: the VM, not the system under test, stopped it. (In lockstep neither
    can happen; if it does, the test fails.)"""
    deadline = time.monotonic() + timeout
    held = 0
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        s = cell.supervisor()
        if s is not None and s.mode is Mode.FAULT and "stale" in s.fault:
            _vm_stall(clock, f"the supervisor faulted ({s.fault}) waiting for {what}")
        if s is not None and s.mode is Mode.HOLD and "driver held the arm" in s.message:
            held += 1
            if clock == "lockstep":
                _vm_stall(clock, f"the supervisor held ({s.message}) waiting for {what}")
            warnings.warn(f"a VM stall held the arm ({s.message}); resumed", stacklevel=2)
            if held > 5:
                _vm_stall(clock, f"{held} watchdog holds of the driver ({s.message}) "
                          f"waiting for {what}")
            with contextlib.suppress(AssertionError):
                cell.sup("resume")
            time.sleep(0.2)
        time.sleep(0.01)
    pytest.fail(f"timed out after {timeout} s waiting for {what}; supervisor "
                f"{cell.supervisor()}, generator {cell.generator()}")


def _mid_motion(cell: _Watch, clock: str, phase: float = 0.6, after: float = 0.0) -> None:
    _through_vm_holds(cell, lambda: (g := cell.generator()) is not None and g.state is (
        GeneratorState.RUNNING) and g.primitive == "out" and after <= g.phase < phase, 120,
        "'out' mid-motion", clock)


def _cycles(states: list[DriverState]) -> list[DriverState]:
    out: list[DriverState] = []
    for s in states:
        if not out or s.robot_time > out[-1].robot_time:
            out.append(s)
    return out


def _held_at(states: list[DriverState], tol: float = HELD_TOL) -> float:
    """Robot time from which the applied setpoint stays within ``tol`` [rad] of where it
    ends (in ``states``)."""
    cyc = _cycles(states)
    q = np.array([s.q_cmd for s in cyc])
    away = np.flatnonzero(np.abs(q - q[-1]).max(axis=1) > tol)
    return cyc[away[-1] + 1].robot_time if away.size else cyc[0].robot_time


def _watchdog_hold(states: list[DriverState], t_kill: float) -> tuple[float, float]:
    """(robot time from the kill to the driver's first HOLD, from the last command it
    accepted to that HOLD) [s]."""
    cyc = [s for s in _cycles(states) if s.robot_time >= t_kill - 0.1]
    i = next(i for i, s in enumerate(cyc) if s.status is DriverStatus.HOLD
             and s.robot_time >= t_kill)
    accepted = [s.counters.get("accepted", 0) for s in cyc[:i + 1]]
    j = max(k for k in range(1, i + 1) if accepted[k] > accepted[k - 1])
    return cyc[i].robot_time - t_kill, cyc[i].robot_time - cyc[j].robot_time


# ---------------------------------------------------------------------- kill mid-task
@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
@pytest.mark.parametrize("victim", ["generator", "supervisor", "library"])
def test_a_killed_process_is_back_within_3_s_and_the_task_finishes_after_ack_and_resume(
        procs, client, victim, clock):
    _launch(procs, *(["--lockstep"] if clock == "lockstep" else []))
    cell = _Watch(client, procs.env)
    before = cell.wait_ready()
    q0 = np.array(cell.state().q_cmd)
    _teach(cell, q0)
    _clear_startup_fault(cell)
    cell.sup("run", task_body=TASK)
    cell.recording = True
    _mid_motion(cell, clock)
    t_kill_robot = cell.state().robot_time
    t_kill, stamp_kill = time.monotonic(), time.time()
    os.kill(before[victim]["pid"], signal.SIGKILL)

    # back: a new liveliness token within 3 s, a new pid, the others untouched
    t_up = wait_for(lambda: cell.came_up(victim, t_kill), 30, f"{victim}'s token back")
    restart_s = t_up - t_kill
    print(f"\n{victim} SIGKILL ({clock}): back (new token) after {restart_s:.2f} s wall")
    assert restart_s < RESTART_BOUND, f"{victim} back after {restart_s:.2f} s"
    after = wait_for(lambda: (v := cell.launcher())[victim]["pid"] != before[victim]["pid"]
                     and v[victim]["state"] == "running" and v, 10, "the launcher's view")
    assert after[victim]["restarts"] == 1 and after[victim]["last_signal"] == "SIGKILL"
    for name in set(CELL) - {victim}:
        assert after[name]["pid"] == before[name]["pid"] and after[name]["restarts"] == 0, (
            name, after[name])
        assert not [t for t, n, up in cell.alive if n == name and not up], f"{name} went down"
    restart = wait_for(lambda: cell.events("process_restart", "launcher", stamp_kill), 10,
                       "the launcher's restart event")[0]
    assert restart.data == {"process": victim, "pid": after[victim]["pid"], "old_pid": before[
        victim]["pid"], "exit_code": -9, "signal": "SIGKILL", "restarts": 1}, restart.data
    assert restart.severity is Severity.WARNING

    # the supervisor faults (the library: once "out" is done) and stays in FAULT
    fault = cell.wait_mode(Mode.FAULT, after=stamp_kill)
    if victim not in fault.fault and "stale" in fault.fault:
        _vm_stall(clock, f"the supervisor faulted on {fault.fault!r}, not on the {victim}")
    assert victim in fault.fault, fault.fault
    cell.wait_robot(0.5)
    assert cell.supervisor().mode is Mode.FAULT, "the fault cleared without the operator"
    cell.recording = False
    states = [s for s in cell.states() if s.robot_time >= t_kill_robot]
    assert len(_cycles(states)) > 50 or clock == "lockstep"
    trips = states[-1].counters.get("watchdog_trips", 0) - states[0].counters.get(
        "watchdog_trips", 0)
    if trips > (victim == "generator" and clock == "realtime"):
        # a second fault on top of the kill (the supervisor then holds or drops the task, as
        # it should): the loaded VM, not the restart, decided what happens next
        _vm_stall(clock, f"{trips} watchdog trips in the kill window: not the restart under "
                  "test")
    held_s = _held_at(states) - t_kill_robot
    note = ""
    if victim == "generator" and clock == "realtime":
        to_hold, from_last = _watchdog_hold(cell.states(), t_kill_robot)
        assert from_last <= WATCHDOG + 2 * DT + 1e-9, (to_hold, from_last)
        note = f", driver HOLD {to_hold * 1e3:.1f} ms after the kill ({from_last * 1e3:.1f} "
        note += "ms after its last accepted command)"
    elif victim == "generator":  # lockstep: no command, no cycle: the clock stopped
        note = ", the robot clock stopped with the generator"
    if victim == "library":
        assert np.max(np.abs(np.array(states[-1].q) - (q0 + SWING))) < 0.015  # "out" done
    else:
        assert held_s < 1.0, f"the setpoint moved {held_s:.3f} s of robot time after the kill"
    drift = np.abs(np.array(states[-1].q) - np.array(_cycles(states)[-1].q_cmd)).max()
    assert drift < 0.01
    stale = states[-1].counters.get("rejected_stale", 0) - states[0].counters.get(
        "rejected_stale", 0)
    if clock == "lockstep":  # in real time a command or two may cross the restart late
        assert stale == 0, f"{stale} commands of the restarted generator refused as stale"
    note += f"; {stale} commands refused as stale"

    # the operator, at the command line
    acked = cell.cli("ack")
    assert acked.returncode == 0, acked.stdout + acked.stderr
    assert "mode: HOLD" in acked.stdout, acked.stdout
    t_resume = time.time()
    resumed = cell.cli("resume")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    done = _through_vm_holds(cell, lambda: cell.events("task_done", "supervisor", t_resume),
                             180, "the task done", clock)[0]
    cell.wait_mode(Mode.IDLE, after=t_resume)
    cell.wait_robot(0.5)
    # the supervisor's restart adopted "out" alone ("back" died with the supervisor)
    goal = q0 + SWING if victim == "supervisor" else q0
    err = np.max(np.abs(np.array(cell.state().q) - goal))
    assert err < 0.01, f"ended {err:.4f} rad from the goal"
    status = cell.cli("status", "--json")
    assert status.returncode == 0, status.stderr
    view = json.loads(status.stdout)["launcher"]["processes"]
    assert view[victim]["restarts"] == 1 and view[victim]["pid"] == after[victim]["pid"]
    print(f"{victim} SIGKILL ({clock}): setpoint held {held_s * 1e3:.1f} ms of robot time "
          f"after the kill{note}; back (new token) after {restart_s:.2f} s wall; task "
          f"completed after resume: {done.message}")


# ---------------------------------------------------------------------- limits and stop
def test_a_process_that_keeps_dying_is_given_up_with_an_event_and_the_cell_runs_on(
        procs, client):
    _launch(procs, "--lockstep", "--max-restarts", "2", "--backoff", "0.1")
    cell = _Watch(client, procs.env)
    before = cell.wait_ready()
    pid = before["library"]["pid"]
    stamp = time.time()
    for n in (1, 2):
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda t=t_kill: cell.came_up("library", t), 30, f"library back ({n})")
        pid = cell.launcher()["library"]["pid"]
    os.kill(pid, signal.SIGKILL)
    gave_up = wait_for(lambda: cell.events("process_gave_up", "launcher", stamp), 10,
                       "the give-up event")[0]
    assert gave_up.severity is Severity.ERROR and gave_up.data["process"] == "library"
    assert gave_up.data["restarts"] == 2 and gave_up.data["signal"] == "SIGKILL"
    restarts = cell.events("process_restart", "launcher", stamp)
    assert [e.data["restarts"] for e in restarts] == [1, 2]
    time.sleep(1.0)  # no restart after the give-up
    view = cell.launcher()
    assert view["library"]["state"] == "gave_up" and view["library"]["restarts"] == 2
    for name in ("driver", "generator", "supervisor"):
        assert view[name]["state"] == "running" and view[name]["pid"] == before[name]["pid"]
    assert "library" not in cell.sup("status")["alive"]  # the cell runs on without it
    assert procs.procs["launch"].poll() is None
    status = cell.cli("status")
    assert "gave_up" in status.stdout, status.stdout


def test_on_failure_stop_stops_every_process_at_the_first_death(procs, client):
    _launch(procs, "--lockstep", "--on-failure", "stop")
    cell = _Watch(client, procs.env)
    before = cell.wait_ready()
    os.kill(before["generator"]["pid"], signal.SIGKILL)
    assert procs.procs["launch"].wait(30) == 1
    for name, p in before.items():
        assert not os.path.exists(f"/proc/{p['pid']}"), f"{name} still runs"
    assert "generator (pid" in procs.log("launch") and "stopping the others" in procs.log(
        "launch")


def test_a_dead_driver_is_restarted_loudly_and_nothing_moves_before_the_ack(procs, client):
    """The driver is restarted too, never silently: ERROR events, the supervisor in FAULT
    naming it, the new driver adopted where it measures itself (no setpoint jump) until the
    operator acks."""
    _launch(procs, "--lockstep")
    cell = _Watch(client, procs.env)
    before = cell.wait_ready()
    stamp, t_kill = time.time(), time.monotonic()
    os.kill(before["driver"]["pid"], signal.SIGKILL)
    fault = cell.wait_mode(Mode.FAULT, after=stamp)
    assert "driver" in fault.fault, fault.fault
    wait_for(lambda: cell.came_up("driver", t_kill), 30, "the driver's token back")
    exit_ev = wait_for(lambda: cell.events("process_exit", "launcher", stamp), 10, "exit")[0]
    restart = wait_for(lambda: cell.events("process_restart", "launcher", stamp), 10,
                       "restart")[0]
    assert exit_ev.severity is Severity.ERROR and restart.severity is Severity.ERROR
    assert restart.data["process"] == "driver" and "FAULT until ack" in restart.message
    others = cell.launcher()
    for name in ("generator", "library", "supervisor"):
        assert others[name]["pid"] == before[name]["pid"], name
    wait_for(lambda: (g := cell.generator()) is not None and g.state is GeneratorState.IDLE
             and cell.state().status is DriverStatus.COMMANDING, 60,
             "the generator to adopt the new driver", show=cell.generator)
    cell.recording = True
    cell.wait_robot(0.5)
    cell.recording = False
    assert cell.supervisor().mode is Mode.FAULT
    cyc = _cycles(cell.states())
    q_cmd = np.array([s.q_cmd for s in cyc])
    assert np.abs(q_cmd - q_cmd[0]).max() < 1e-6, "the setpoint moved before the ack"
    acked = cell.cli("ack")
    assert acked.returncode == 0 and "mode: IDLE" in acked.stdout, acked.stdout + acked.stderr


def _new_driver(states: list[DriverState]) -> list[DriverState]:
    """The cycles of the restarted driver: its sim starts at robot time 0 again, so they
    follow the last step back in robot time (late samples of the dead one come before)."""
    drops = [i for i in range(1, len(states)) if states[i].robot_time < states[i - 1].robot_time]
    return _cycles(states[drops[-1]:] if drops else states)


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
def test_a_driver_killed_while_commanding_is_restarted_loudly_and_the_task_resumes_after_ack(
        procs, client, clock):
    """A driver SIGKILLed mid-motion is restarted, never silently: ERROR events for its exit
    and its restart, the supervisor in FAULT naming it, the generator adopting the new
    driver where it measures itself (a new sim starts at its home pose) and nothing moving
    before ``ack``; ``ack`` + ``resume`` finish the interrupted task (out, then back)."""
    _launch(procs, *(["--lockstep"] if clock == "lockstep" else []))
    cell = _Watch(client, procs.env)
    before = cell.wait_ready()
    q0 = np.array(cell.state().q_cmd)
    _teach(cell, q0)
    _clear_startup_fault(cell)
    cell.sup("run", task_body=TASK)
    _mid_motion(cell, clock, phase=0.2, after=0.05)  # the phase decays from 1: half-way
    q_kill = np.array(cell.state().q)
    assert cell.state().status is DriverStatus.COMMANDING  # killed while commanding
    t_kill, stamp_kill = time.monotonic(), time.time()
    os.kill(before["driver"]["pid"], signal.SIGKILL)
    cell.recording = True

    t_up = wait_for(lambda: cell.came_up("driver", t_kill), 30, "the driver's token back")
    restart_s = t_up - t_kill
    print(f"\ndriver SIGKILL mid-motion ({clock}): back (new token) after {restart_s:.2f} s")
    assert restart_s < RESTART_BOUND, f"the driver back after {restart_s:.2f} s"
    fault = cell.wait_mode(Mode.FAULT, after=stamp_kill)
    assert "driver" in fault.fault, fault.fault
    exit_ev = wait_for(lambda: cell.events("process_exit", "launcher", stamp_kill), 10,
                       "the exit event")[0]
    restart = wait_for(lambda: cell.events("process_restart", "launcher", stamp_kill), 10,
                       "the restart event")[0]
    new_pid = wait_for(lambda: (v := cell.launcher()["driver"])["pid"] != before["driver"][
        "pid"] and v["state"] == "running" and v["pid"], 10, "the launcher's view")
    assert exit_ev.severity is Severity.ERROR and exit_ev.data["action"] == "restart"
    assert exit_ev.data["signal"] == "SIGKILL"
    assert restart.severity is Severity.ERROR and "FAULT until ack" in restart.message
    assert restart.data == {"process": "driver", "pid": new_pid, "old_pid": before["driver"][
        "pid"], "exit_code": -9, "signal": "SIGKILL", "restarts": 1}, restart.data
    others = cell.launcher()
    for name in ("generator", "library", "supervisor"):
        assert others[name]["pid"] == before[name]["pid"] and others[name]["restarts"] == 0
    wait_for(lambda: (g := cell.generator()) is not None and g.state is GeneratorState.IDLE
             and g.stamp > stamp_kill and cell.state().status is DriverStatus.COMMANDING, 60,
             "the generator to adopt the new driver", show=cell.generator)
    cell.wait_robot(1.0)
    cell.recording = False
    assert cell.supervisor().mode is Mode.FAULT, "the fault cleared without the operator"
    # nothing moved from the restart on, judged in the new driver's robot time
    new = _new_driver(cell.states())
    span = new[-1].robot_time - new[0].robot_time
    assert span >= 1.0 or clock == "lockstep" and span >= 0.5, span
    q = np.array([s.q for s in new])
    q_cmd = np.array([s.q_cmd for s in new])
    moved = np.abs(q - q[0]).max()
    stepped = np.abs(q_cmd - q[0]).max()
    assert moved < 1e-3, f"the arm moved {moved * 1e3:.3f} mrad before the ack"
    assert stepped < (1e-6 if clock == "lockstep" else HELD_TOL), (
        f"the setpoint left the pose at restart by {stepped * 1e3:.3f} mrad before the ack")
    jump = np.abs(q[0] - q_kill).max()  # the new sim starts at home, not where it died

    acked = cell.cli("ack")
    assert acked.returncode == 0, acked.stdout + acked.stderr
    assert "mode: HOLD" in acked.stdout, acked.stdout
    t_resume = time.time()
    resumed = cell.cli("resume")
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    done = _through_vm_holds(cell, lambda: cell.events("task_done", "supervisor", t_resume),
                             180, "the task done", clock)[0]
    cell.wait_mode(Mode.IDLE, after=t_resume)
    cell.wait_robot(0.5)
    err = np.max(np.abs(np.array(cell.state().q) - q0))
    assert err < 0.01, f"ended {err:.4f} rad from the goal"
    print(f"driver SIGKILL mid-motion ({clock}): ERROR exit and restart events, supervisor "
          f"FAULT ({fault.fault}); over {span:.2f} s of the new driver's robot time before the "
          f"ack the arm moved {moved * 1e3:.4f} mrad, the setpoint {stepped * 1e3:.4f} mrad "
          f"from the pose at restart (the new sim's home, {jump:.3f} rad from the pose at the "
          f"kill); task completed after ack + resume: {done.message}")
