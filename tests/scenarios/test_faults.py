"""Fault injection over a real bus: processes SIGKILLed mid-motion, and an impaired link
between the generator and the driver. Real processes, real Zenoh on loopback, real MuJoCo.

What the system does (and these tests hold it to):

- **supervisor dies** mid-task: the generator, watching the supervisor's liveliness token,
  pauses the primitive the supervisor started (speed ramped to zero, no jump) and holds. A
  restarted supervisor adopts that state without commanding anything: it reports FAULT
  naming the supervisor loss; ``ack`` holds the halted primitive as a one-step task and
  ``resume`` continues it where it paused.
- **library dies** mid-task: the primitive in flight is loaded in the generator and needs no
  library, so it finishes (a stop halfway would leave the arm at an arbitrary pose; the end of
  a primitive is a demonstrated one); the supervisor then faults at the step boundary, before
  anything else starts. ``ack`` is refused until the library is back; then the task is held
  at the next step and ``resume`` runs it.
- **generator dies**: the driver's watchdog holds (test_driver_safety.py holds the 20 ms
  figure in real time), the supervisor faults; a restarted generator adopts the driver's
  setpoint and continues the driver's command ``seq`` (else the driver would refuse it as
  stale for ever); ``ack`` + ``resume`` re-runs the step from where the arm is.
- **driver dies**: the supervisor faults on the lost liveliness token (measured below), the
  generator stops its motion and refuses RUN without fresh state; a restarted driver is
  adopted at its measured pose (no jump) and nothing moves until the operator acks.
- **impaired link** (``tests/_lib/relay.py`` between the generator's and the driver's
  namespaces): duplicated and reordered commands are refused by the driver's seq guard and
  never applied; 10 % command loss leaves the setpoint as smooth as without loss (sample and
  hold: a lost command only delays the setpoint by a cycle); a stall longer than the
  watchdog timeout holds the arm, the late commands are refused, and motion comes back only
  through the operator: the supervisor holds the task (a short stall: it sees the driver's
  watchdog trip) or faults (a long one: stale state), then ``(ack +) resume``.

Kill tests run the driver in lockstep (deterministic, immune to VM stalls); the relay tests
run in real time, where the link timing is the point.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
import warnings

import numpy as np
import pytest
from relay import RelayProcess, client_config
from support import latest_state, request_ok, wait_for

from cdmp.apps.cell import Cell, Mark
from cdmp.bus import Bus
from cdmp.errors import BusError, SupervisorError
from cdmp.protocol import (
    DriverState,
    DriverStatus,
    Event,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    JointCommand,
    Keys,
    LibraryRequest,
    Mode,
    decode,
)
from cdmp.robot import iiwa14
from drivers.contract import IIWA14_LIMITS
from generator import fit

pytestmark = pytest.mark.scenario

DT = 0.001
SWING = np.array([0.35, -0.25, -0.3, 0.35, 0.3, 0.3, 0.4])  # keeps the TCP above the table
T_SWING = 2.5
STEP_BOUND = iiwa14.QD_MAX * DT
"""No jump: the applied setpoint moves less per cycle than the joints' top speed allows."""
ACC_WINDOW = 20
"""Cycles over which the setpoint velocity is averaged to judge its acceleration: the driver
applies sample and hold, so one late command makes a one-cycle hiccup (a step of 0, then 2)
whose v/dt says nothing about the motion; over 20 ms it shows as at most 2 v / (W^2 dt)."""
SETPOINT_ACC_BOUND = 8.0
"""[rad/s^2] at ACC_WINDOW resolution. The swing itself peaks near 0.5 rad/s^2, a pause or
stop ramp (smoothstep over 0.2 s from the swing's <= 0.35 rad/s) near 2.6, a hiccup adds
< 2; an abrupt stop from 0.3 rad/s shows 15 at this resolution."""
MEASURED_ACC_BOUND = 5.0
"""[rad/s^2] measured joint acceleration (from qd): the runs without faults peak near 1."""


# ---------------------------------------------------------------------- helpers
class StateLog:
    """Every DriverState on one key (the callback stores the payload; decoding is later)."""

    def __init__(self, bus: Bus, key: str) -> None:
        self.payloads: list[bytes] = []
        self.lock = threading.Lock()
        bus.subscribe(key, self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.payloads.append(sample.payload.to_bytes())

    def mark(self) -> int:
        with self.lock:
            return len(self.payloads)

    def states(self, since: int = 0) -> list[DriverState]:
        with self.lock:
            chunk = self.payloads[since:]
        return [decode(p, DriverState) for p in chunk]


def _cycles(states: list[DriverState]) -> list[DriverState]:
    """One state per robot cycle, in robot-time order (drops heartbeats and repeats)."""
    out: list[DriverState] = []
    for s in states:
        if not out or s.robot_time > out[-1].robot_time:
            out.append(s)
        elif s.robot_time < out[-1].robot_time - 1.0:  # a restarted driver: start over
            out = [s]
    return out


def _profile(states: list[DriverState]) -> dict:
    """Smoothness of the applied setpoint and of the measured motion: the largest per-cycle
    setpoint step per joint [rad], the largest setpoint acceleration at ACC_WINDOW
    resolution and the largest measured joint acceleration [rad/s^2] (and when)."""
    cyc = _cycles(states)
    t = np.array([s.robot_time for s in cyc])
    q_cmd = np.array([s.q_cmd for s in cyc])
    qd = np.array([s.qd for s in cyc])
    step = np.abs(np.diff(q_cmd, axis=0)).max(axis=0, initial=0.0)
    w = ACC_WINDOW
    acc_sp = np.zeros(0)
    if len(cyc) > 2 * w:
        t0, t1, t2 = t[:-2 * w], t[w:-w], t[2 * w:]
        v01 = (q_cmd[w:-w] - q_cmd[:-2 * w]) / (t1 - t0)[:, None]
        v12 = (q_cmd[2 * w:] - q_cmd[w:-w]) / (t2 - t1)[:, None]
        acc_sp = np.abs(v12 - v01).max(axis=1) / (0.5 * (t2 - t0))
    one = np.abs(np.diff(t) - DT) < 1e-6  # consecutive cycles for the measured acceleration
    acc_q = np.abs(np.diff(qd, axis=0)).max(axis=1) / DT
    acc_q[~one] = 0.0
    i = int(np.argmax(acc_sp)) if acc_sp.size else 0
    j = int(np.argmax(acc_q)) if acc_q.size else 0
    return {"step": step, "acc_setpoint": float(acc_sp.max(initial=0.0)),
            "acc_setpoint_at": float(t[i + w]) if acc_sp.size else 0.0,
            "acc_measured": float(acc_q.max(initial=0.0)),
            "acc_measured_at": float(t[j + 1]) if acc_q.size else 0.0, "cycles": len(cyc)}


def _assert_smooth(states: list[DriverState], what: str) -> dict:
    prof = _profile(states)
    assert prof["cycles"] > 100, f"{what}: only {prof['cycles']} cycles recorded"
    assert np.all(prof["step"] < STEP_BOUND), f"{what}: setpoint jumped {prof['step']}"
    assert prof["acc_setpoint"] < SETPOINT_ACC_BOUND, f"{what}: {prof}"
    assert prof["acc_measured"] < MEASURED_ACC_BOUND, f"{what}: {prof}"
    return prof


def _resume_steps(states: list[DriverState]) -> dict:
    """Setpoint steps of a run that may pass through HOLD: the largest step per joint [rad]
    per robot cycle between COMMANDING cycles (a gap in the log spreads over the cycles it
    spans), and the largest step [rad] from a HOLD cycle's setpoint to the next COMMANDING
    one. A watchdog hold sets the setpoint to the measured pose by design (it stops pulling),
    so the step into HOLD is neither; counted are the holds entered."""
    cyc = _cycles(states)
    step = np.zeros(7)
    reentry, holds = 0.0, 0
    for a, b in zip(cyc[:-1], cyc[1:], strict=True):
        d = np.abs(np.asarray(b.q_cmd) - np.asarray(a.q_cmd))
        if b.status is DriverStatus.COMMANDING and a.status is DriverStatus.COMMANDING:
            n = max(1, round((b.robot_time - a.robot_time) / DT))
            step = np.maximum(step, d / n)
        elif b.status is DriverStatus.COMMANDING and a.status is DriverStatus.HOLD:
            reentry = max(reentry, float(d.max()))
        elif b.status is DriverStatus.HOLD and a.status is not DriverStatus.HOLD:
            holds += 1
    return {"commanding": step, "reentry": reentry, "holds": holds}


def _drift(states: list[DriverState]) -> float:
    """Largest joint excursion [rad] from the first state of the window."""
    q = np.array([s.q for s in _cycles(states)])
    return float(np.max(np.abs(q - q[0])))


def _hold_drift(op: Cell, *, settle: float = 1.5, window: float = 1.0) -> float:
    """Let the arm settle (robot time), then measure its drift over ``window`` [rad]."""
    op.wait_robot(settle)
    mark = op.mark()
    op.wait_robot(window)
    states = op.recorded(mark).states
    assert _cycles(states)[-1].robot_time - _cycles(states)[0].robot_time > 0.8 * window
    return _drift(states)


def _swing_primitive(q_from: np.ndarray, q_to: np.ndarray):
    t = np.linspace(0.0, T_SWING, int(T_SWING / DT) + 1)
    s = 0.5 - 0.5 * np.cos(np.pi * t / T_SWING)
    return fit(t, q_from + s[:, None] * (q_to - q_from), n_kernels=40, groups={"joints": 7})


def _put_primitive(bus: Bus, name: str, prim) -> None:
    request_ok(bus, bus.keys.library("put"), LibraryRequest(
        op="put", kind="primitive", name=name, body=prim.to_dict(), stamp=time.time()),
        timeout=30.0)


TASK = {"name": "out-and-back", "steps": [
    {"kind": "primitive", "primitive": "out", "space": "joint", "threshold": 0.01},
    {"kind": "primitive", "primitive": "back", "space": "joint", "threshold": 0.01},
]}


def _events(op: Cell, kind: str, source: str | None = None) -> list[Event]:
    op.events()
    return [e for e in op.event_log if e.kind == kind and (source is None or e.source == source)]


def _mid_motion(op: Cell, primitive: str = "out", phase: float = 0.6) -> None:
    """Wait until ``primitive`` runs and its phase has dropped below ``phase``."""
    op.wait(lambda: (g := op.generator()) is not None and g.state is (
        GeneratorState.RUNNING) and g.primitive == primitive and g.phase < phase,
        timeout=60, what=f"{primitive!r} mid-motion")


def _start_task(op: Cell, q0: np.ndarray) -> Mark:
    """Store out (q0 -> q0 + SWING) and back, run the task; returns the recording mark."""
    _put_primitive(op.bus, "out", _swing_primitive(q0, q0 + SWING))
    _put_primitive(op.bus, "back", _swing_primitive(q0 + SWING, q0))
    mark = op.mark()
    op.events()
    op.run(TASK)
    return mark


def _finish(op: Cell, goal: np.ndarray, timeout: float = 180.0) -> None:
    op.wait_mode(Mode.IDLE, timeout=timeout)
    op.wait_robot(0.5)
    err = np.max(np.abs(np.array(op.state().q) - goal))
    assert err < 0.01, f"ended {err:.4f} rad from the goal"


@pytest.fixture
def system(procs, client, tmp_path):
    """Lockstep driver, generator, library and supervisor; an operator session recording."""
    op = Cell.attach(bus=client, record=True, ready_timeout=None)
    procs.start("driver", "driver", "sim", "--lockstep")
    procs.start("generator", "generator")
    procs.start("library", "library", "serve", "--root", str(tmp_path / "library"))
    procs.start("supervisor", "supervisor")
    op.wait_ready()
    op.wait_mode(Mode.IDLE, timeout=30)
    return op


# ---------------------------------------------------------------------- kill matrix
def test_supervisor_death_pauses_the_motion_and_a_restarted_supervisor_adopts_it(
        system, procs):
    op = system
    q0 = np.array(op.state().q_cmd)
    mark = _start_task(op, q0)
    _mid_motion(op)
    procs.kill("supervisor", signal.SIGKILL)
    g = op.wait(lambda: (g := op.generator()) is not None and g.state is (
        GeneratorState.PAUSED) and g, timeout=10, what="the generator to pause")
    assert "supervisor lost" in g.message, g.message
    assert _events(op, "supervisor_lost", "generator")
    drift = _hold_drift(op)
    assert drift < 1e-3, f"drift {drift * 1e3:.3f} mrad with the supervisor dead"
    # a restarted supervisor adopts the halted motion: FAULT, and nothing commanded
    hold_mark = op.mark()
    procs.start("supervisor-2", "supervisor")
    status = op.wait_mode(Mode.FAULT, timeout=60)
    assert "supervisor" in status.fault and "paused" in status.fault, status.fault
    op.wait_robot(0.5)
    assert _drift(op.recorded(hold_mark).states) < 1e-3  # the restart moved nothing
    assert op.generator().state is GeneratorState.PAUSED
    with pytest.raises(SupervisorError, match="mode is FAULT"):
        op.run(TASK)
    assert op.ack()["mode"] == Mode.HOLD.value
    op.resume()
    _finish(op, q0 + SWING)  # the adopted step was "out"; "back" died with the supervisor
    states = op.recorded(mark).states
    prof = _assert_smooth(states, "run, pause on supervisor loss, resume")
    assert states[-1].counters.get("rejected", 0) == 0
    print(f"supervisor kill: max setpoint step {prof['step'].max() * 1e3:.3f} mrad/cycle, "
          f"setpoint acc {prof['acc_setpoint']:.2f} rad/s^2, measured acc "
          f"{prof['acc_measured']:.2f} rad/s^2, hold drift {drift * 1e3:.4f} mrad")


def test_library_death_finishes_the_primitive_then_faults_before_the_next_step(
        system, procs, tmp_path):
    op = system
    q0 = np.array(op.state().q_cmd)
    mark = _start_task(op, q0)
    _mid_motion(op)
    procs.kill("library", signal.SIGKILL)
    status = op.wait_mode(Mode.FAULT, timeout=120)
    assert "library" in status.fault, status.fault
    events = op.events()
    kinds = [(e.kind, e.message) for e in op.event_log]
    assert any(k == "library_lost" for k, _ in kinds), kinds
    assert any(k == "step_done" and "'out'" in m for k, m in kinds), kinds  # finished
    assert not any(k == "step_start" and "'back'" in m for k, m in kinds), kinds
    del events
    # it ended where "out" ends, and holds there
    assert np.max(np.abs(np.array(op.state().q) - (q0 + SWING))) < 0.015
    drift = _hold_drift(op)
    assert drift < 1e-3, f"drift {drift * 1e3:.3f} mrad with the library dead"
    with pytest.raises(SupervisorError, match="cannot clear the fault yet.*library"):
        op.ack()
    procs.start("library-2", "library", "serve", "--root", str(tmp_path / "library"))
    op.wait(lambda: "library" in op.summary()["alive"], timeout=60,
            what="the library back")
    summary = op.ack()
    assert summary["mode"] == Mode.HOLD.value and summary["step"] == 1, summary
    op.resume()
    _finish(op, q0)
    states = op.recorded(mark).states
    prof = _assert_smooth(states, "out, library loss, FAULT, back")
    print(f"library kill: max setpoint step {prof['step'].max() * 1e3:.3f} mrad/cycle, "
          f"setpoint acc {prof['acc_setpoint']:.2f} rad/s^2, measured acc "
          f"{prof['acc_measured']:.2f} rad/s^2, hold drift {drift * 1e3:.4f} mrad")


def test_generator_death_faults_and_a_restarted_generator_continues_without_a_jump(
        system, procs):
    op = system
    q0 = np.array(op.state().q_cmd)
    mark = _start_task(op, q0)
    _mid_motion(op)
    procs.kill("generator", signal.SIGKILL)
    status = op.wait_mode(Mode.FAULT, timeout=30)
    assert "generator" in status.fault, status.fault
    stale_before = op.state().counters.get("rejected_stale", 0)
    restart_mark = op.mark()
    procs.start("generator-2", "generator")
    # the new generator adopts the driver's setpoint and continues its command seq
    op.wait(lambda: (g := op.generator()) is not None and g.state is GeneratorState.IDLE
            and op.state().status is DriverStatus.COMMANDING, timeout=60,
            what="the restarted generator commanding")
    drift = _hold_drift(op)
    assert drift < 1e-3, f"drift {drift * 1e3:.3f} mrad before the operator acked"
    assert op.state().counters.get("rejected_stale", 0) == stale_before
    assert op.status().mode is Mode.FAULT  # nothing moved on its own
    assert op.ack()["mode"] == Mode.HOLD.value
    op.resume()  # re-runs "out" from where the arm is, then "back"
    _finish(op, q0)
    states = op.recorded(mark).states
    # a dead generator cannot ramp down: the lockstep driver keeps its last setpoint (in real
    # time its watchdog holds the measured pose), so the velocity stops at once there; what
    # the system commands itself, from the restart on, is smooth
    assert np.all(_profile(states)["step"] < STEP_BOUND)
    prof = _assert_smooth(op.recorded(restart_mark).states, "generator restart, out again, back")
    assert states[-1].counters.get("rejected", 0) == 0
    print(f"generator kill: max setpoint step {prof['step'].max() * 1e3:.3f} mrad/cycle, "
          f"setpoint acc {prof['acc_setpoint']:.2f} rad/s^2, measured acc "
          f"{prof['acc_measured']:.2f} rad/s^2, hold drift {drift * 1e3:.4f} mrad")


def test_driver_death_faults_within_a_bound_and_a_restarted_driver_is_adopted(
        system, procs, client):
    op = system
    q0 = np.array(op.state().q_cmd)
    _start_task(op, q0)
    _mid_motion(op)
    op.events()
    t_kill = time.time()
    procs.kill("driver", signal.SIGKILL)
    status = op.wait_mode(Mode.FAULT, timeout=30)
    assert "driver" in status.fault, status.fault
    fault_ev = wait_for(lambda: [e for e in _events(op, "mode_change", "supervisor")
                                 if e.stamp > t_kill and "-> FAULT" in e.message], 10,
                        "the FAULT event")[0]
    to_fault = fault_ev.stamp - t_kill
    # the generator stopped the motion (the supervisor's STOP, then no fresh state)
    g = op.wait(lambda: (g := op.generator()) is not None and g.state is not (
        GeneratorState.RUNNING) and g.stamp > t_kill and g, timeout=10,
        what="the generator to leave RUNNING")
    to_stop = g.stamp - t_kill
    g = op.wait(lambda: (g := op.generator()) is not None and g.state is (
        GeneratorState.NO_DRIVER) and g, timeout=30, what="the generator to see no driver")
    to_no_driver = g.stamp - t_kill
    reply = client.request(client.keys.generator_control, GeneratorControl(
        op=GeneratorOp.RUN, name="out"))
    assert not reply.ok and "no fresh driver state" in reply.error, reply
    # a new driver: adopted where it measures itself, nothing moves until the operator acks
    new_log = StateLog(client, client.keys.driver_state)
    procs.start("driver-2", "driver", "sim", "--lockstep")
    op.wait(lambda: op.generator().state is GeneratorState.IDLE and (
        op.state().status is DriverStatus.COMMANDING), timeout=60,
        what="the generator to adopt the new driver")
    drift = _hold_drift(op)
    assert drift < 1e-3, f"drift {drift * 1e3:.3f} mrad before the ack"
    assert op.status().mode is Mode.FAULT
    first = new_log.states()
    assert _profile(first)["step"].max() < 1e-6, "the setpoint moved before the ack"
    assert np.max(np.abs(np.array(first[-1].q_cmd) - np.array(first[0].q))) < 1e-6
    assert first[-1].counters.get("rejected", 0) == 0, first[-1].counters
    assert op.ack()["mode"] == Mode.HOLD.value
    op.resume()
    _finish(op, q0)
    prof = _assert_smooth(new_log.states(), "adopted by the generator, then out and back")
    print(f"driver kill: supervisor FAULT after {to_fault * 1e3:.1f} ms, generator left "
          f"RUNNING after {to_stop * 1e3:.1f} ms, NO_DRIVER after {to_no_driver:.2f} s; "
          f"max setpoint step {prof['step'].max() * 1e3:.3f} mrad/cycle, hold drift "
          f"{drift * 1e3:.4f} mrad")
    assert to_fault < 1.0, f"FAULT {to_fault:.3f} s after the driver died"


# ---------------------------------------------------------------------- impaired link
GEN, DRV = Keys("gen"), Keys("drv")


@pytest.fixture
def linked(procs, tmp_path):
    """The relay between ``gen`` and ``drv``; returns (relay, start) where ``start(*driver
    options, supervised=False)`` starts a real-time driver on ``drv`` and the generator (and
    the library and the supervisor, when supervised) on ``gen``."""
    log = open(tmp_path / "relay.log", "w")  # noqa: SIM115 - closed below
    relay = RelayProcess(GEN.ns, DRV.ns, env=procs.env, log=log, seed=11)
    procs.procs["relay"] = relay.proc

    def start(*driver_opts: str, supervised: bool = False) -> None:
        procs.start("driver", "driver", "--ns", DRV.ns, *driver_opts, "sim")
        procs.start("generator", "generator", "--ns", GEN.ns)
        if supervised:
            procs.start("library", "library", "serve", "--ns", GEN.ns, "--root",
                        str(tmp_path / "library"))
            procs.start("supervisor", "supervisor", "--ns", GEN.ns)

    try:
        yield relay, start
    finally:
        relay.proc.stdin.close()
        procs.stop_all()
        log.close()


def _gen(client: Bus, op: GeneratorOp, **fields) -> dict:
    """A generator request on ``gen``; a start refused for want of fresh state (the relay or
    the driver stalled by the loaded VM) is tried again for a while."""
    deadline = time.monotonic() + 20.0
    while True:
        reply = client.request(GEN.generator_control, GeneratorControl(op=op, **fields),
                               timeout=10.0)
        if reply.ok:
            return reply.data or {}
        if "no fresh driver state" not in reply.error or time.monotonic() > deadline:
            pytest.fail(f"generator {op.value} refused: {reply.error}")
        time.sleep(0.1)


def _gen_state(client: Bus) -> GeneratorState:
    return GeneratorState(_gen(client, GeneratorOp.STATUS)["state"])


def _wait_commanding(drv_states) -> DriverState:
    return wait_for(lambda: (s := latest_state(drv_states)) and s.status is (
        DriverStatus.COMMANDING) and s.counters.get("accepted", 0) > 200 and s, 60,
        "the driver to follow the generator through the relay",
        show=lambda: latest_state(drv_states))


def _commanding_only(states: list[DriverState]) -> list[DriverState]:
    return [s for s in states if s.status is DriverStatus.COMMANDING]


class CommandLog(StateLog):
    def commands(self) -> dict[int, JointCommand]:
        with self.lock:
            chunk = list(self.payloads)
        out = {}
        for p in chunk:
            c = decode(p, JointCommand)
            out[c.seq] = c
        return out


def _run_swing(client: Bus, name: str, log: StateLog, timeout: float = 60.0):
    """RUN ``name`` on the generator and wait until it is DONE or dropped; returns the driver
    states of the run and whether it was clean (DONE, no watchdog hold on the way)."""
    mark = log.mark()
    _gen(client, GeneratorOp.RUN, name=name)
    state = wait_for(lambda: (g := _gen_state(client)) in (
        GeneratorState.DONE, GeneratorState.IDLE, GeneratorState.NO_DRIVER) and g, timeout,
        f"{name!r} to finish", show=lambda: _gen(client, GeneratorOp.STATUS))
    states = log.states(mark)
    trips = [s.counters.get("watchdog_trips", 0) for s in states]
    clean = state is GeneratorState.DONE and bool(trips) and trips[-1] == trips[0]
    if not clean:
        warnings.warn(f"{name}: ended {state.value}, {len(states)} states, watchdog trips "
                      f"{trips[:1]} -> {trips[-1:]}", stacklevel=2)
    return states, clean


def _clean_run(client: Bus, name: str, other: str, log: StateLog, relay, attempts: int = 4):
    """A clean run of ``name`` with the relay's command stats around it. A run the loaded VM
    spoiled (a stall long enough to hold the arm or stale the state) is not a false failure:
    ``other`` takes the arm back to the start and ``name`` runs again. Returns ``(states,
    stats, bursty)``: ``bursty`` when every attempt had most of its cycles spoiled by command
    bursts and the last (finished) one is returned all the same, to be judged with its
    bursts counted as loss runs (see :func:`_loss_profile`)."""
    for attempt in range(attempts):
        before = relay.request("stats")["cmd"]
        states, clean = _run_swing(client, name, log)
        after = relay.request("stats")["cmd"]
        prof = _loss_profile(states) if clean else None
        stats = {k: after[k] - before[k] for k in after}
        if clean and prof["stalls"] < 0.3 * prof["cycles"]:  # enough unspoiled cycles
            return states, stats, False
        why = (f"{prof['stalls']} of {prof['cycles']} cycles spoiled ({prof['bursts']} "
               f"command bursts, {prof['late']} late driver cycles)" if prof else "not clean")
        if clean and attempt == attempts - 1:
            warnings.warn(f"{name}: all {attempts} attempts spoiled ({why}): judged with its "
                          "bursts as loss runs", stacklevel=1)
            return states, stats, True
        warnings.warn(f"{name}: attempt {attempt + 1} spoiled by a VM stall ({why}); again",
                      stacklevel=1)
        _run_swing(client, other, log)
    pytest.skip(f"the loaded VM stalled the real-time loop in all {attempts} runs of {name}")


def test_duplicated_and_reordered_commands_are_refused_and_never_applied(linked, client):
    relay, start = linked
    start("--command-timeout", "1.0")  # about the seq guard; a VM stall must not hold the arm
    drv_states = client.latest(DRV.driver_state)
    log = StateLog(client, DRV.driver_state)
    sent = CommandLog(client, GEN.driver_command)
    s0 = _wait_commanding(drv_states)
    q0 = np.array(s0.q_cmd)
    _gen(client, GeneratorOp.LOAD, name="out",
         primitive=_swing_primitive(q0, q0 + SWING).to_dict())
    _gen(client, GeneratorOp.LOAD, name="back",
         primitive=_swing_primitive(q0 + SWING, q0).to_dict())
    before = latest_state(drv_states).counters
    relay.request("set", direction="cmd", dup=0.05, reorder=0.05)
    mark = log.mark()
    _run_swing(client, "out", log)
    _run_swing(client, "back", log)
    states = log.states(mark)
    relay.request("set", direction="cmd", dup=0.0, reorder=0.0)
    stats = relay.request("stats")["cmd"]
    after = latest_state(drv_states).counters
    assert stats["duplicated"] > 0.02 * stats["received"] > 40, stats
    assert stats["reordered"] > 0.02 * stats["received"], stats
    refused = after.get("rejected_stale", 0) - before.get("rejected_stale", 0)
    assert refused > 0, (stats, after)
    # refused for their seq alone: nothing else was wrong with them (a step refusal can
    # come from a generator catching up after a VM stall, so it is not counted here)
    for reason in ("joint_limit", "bad_payload", "far_from_hold"):
        assert after.get(f"rejected_{reason}", 0) == before.get(f"rejected_{reason}", 0)
    # never applied: the accepted seq never goes back, and the applied setpoint is always
    # exactly that of the newest accepted command
    seqs = [s.last_command_seq for s in sorted(states, key=lambda s: s.seq)]
    assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False)), "an old seq applied"
    commands = sent.commands()
    checked = 0
    for s in _commanding_only(states):
        c = commands.get(s.last_command_seq)
        if c is not None:
            assert np.array_equal(np.asarray(s.q_cmd), np.asarray(c.q_des)), s.seq
            checked += 1
    assert checked > 0.8 * len(_commanding_only(states)) > 1000, checked
    print(f"dup/reorder: relay duplicated {stats['duplicated']}, reordered "
          f"{stats['reordered']} of {stats['received']}; driver refused {refused} as stale, "
          f"{checked} applied setpoints checked against their command")


def test_ten_percent_command_loss_keeps_the_motion_smooth(linked, client):
    # this test is about loss, not the watchdog (test_driver_safety.py holds the 20 ms
    # one): a 200 ms timeout keeps a VM stall from holding the arm mid-run
    relay, start = linked
    start("--command-timeout", "0.2")
    drv_states = client.latest(DRV.driver_state)
    log = StateLog(client, DRV.driver_state)
    s0 = _wait_commanding(drv_states)
    q0 = np.array(s0.q_cmd)
    _gen(client, GeneratorOp.LOAD, name="out",
         primitive=_swing_primitive(q0, q0 + SWING).to_dict())
    _gen(client, GeneratorOp.LOAD, name="back",
         primitive=_swing_primitive(q0 + SWING, q0).to_dict())
    runs = {}
    for loss in (0.0, 0.1):
        relay.request("set", direction="cmd", loss=loss)
        for name, other in (("out", "back"), ("back", "out")):
            runs[(loss, name)] = _clean_run(client, name, other, log, relay)
    # on a VM that stalls the relay or the generator again and again, a run has few
    # unspoiled cycles: then every run is judged with its command bursts counted as loss runs
    # (a burst is k commands the driver never applied, like k lost in a row), which widens
    # the bound with the longest burst; the arm's own acceleration is then only reported
    bursty = any(b for _, _, b in runs.values())
    profiles = {}
    for key, (states, stats, _) in runs.items():
        prof = _loss_profile(states, bursts_as_loss=bursty)
        prof["lost"], prof["received"] = stats["lost"], stats["received"]
        c0, c1 = states[0].counters, states[-1].counters
        prof["refused"] = sum(c1.get(f"rejected_{r}", 0) - c0.get(f"rejected_{r}", 0)
                              for r in ("step", "far_from_hold"))
        profiles[key] = prof
    for name in ("out", "back"):
        base, lossy = profiles[(0.0, name)], profiles[(0.1, name)]
        print(f"{name}{' (bursts as loss)' if bursty else ''}: loss "
              f"{lossy['lost']}/{lossy['received']} commands, at most "
              f"{lossy['k']} in a row; {base['stalls']} / {lossy['stalls']} stall cycles left "
              f"out; setpoint acc {base['acc_setpoint']:.2f} -> {lossy['acc_setpoint']:.2f} "
              f"rad/s^2 (bound {lossy['bound']:.2f}); measured acc "
              f"{base['acc_measured']:.2f} -> {lossy['acc_measured']:.2f} rad/s^2; refused "
              f"{base['refused']} / {lossy['refused']}")
        assert base["lost"] == 0 and 0.06 < lossy["lost"] / lossy["received"] < 0.14, lossy
        # a lost command never makes the guard refuse the next one (with bursts, the guard
        # may rightly refuse a burst's catch-up, a velocity step: reported only)
        if not bursty:
            assert lossy["refused"] == 0, "a lost command made the guard refuse the next one"
        # sample and hold: a lost command leaves the previous setpoint applied one cycle
        # longer, so at ACC_WINDOW resolution k lost in a row move the setpoint's
        # acceleration by at most 2 k v_max dt / (W dt)^2 over the lossless motion
        assert lossy["acc_setpoint"] < max(base["acc_setpoint"], 1.0) + lossy["bound"], (
            base, lossy)
        # and the arm, an impedance-controlled low-pass, does not feel the difference (with
        # bursts in both runs, their random places decide the peaks: reported only)
        if not bursty:
            assert lossy["acc_measured"] < 1.5 * base["acc_measured"] + 0.5, (base, lossy)


def _loss_profile(states: list[DriverState], *, bursts_as_loss: bool = False) -> dict:
    """Setpoint and measured accelerations of a real-time run, leaving out the cycles a VM
    stall spoiled: a stalled generator catches up in a burst, and the driver applies the
    newest of it, a step of many commands at once (loss alone makes 6 in a row with
    probability 1e-5 per cycle at 10 %), or a driver late by more than 5 cycles. A cycle or
    a few missed (the VM misses ~7 % of 1 kHz deadlines) spoil nothing: the accelerations
    use the cycles' own robot times. The accepted-seq gaps give the loss runs."""
    cyc = _cycles(_commanding_only(states))
    t = np.array([s.robot_time for s in cyc])
    q_cmd = np.array([s.q_cmd for s in cyc])
    qd = np.array([s.qd for s in cyc])
    lcs = np.array([s.last_command_seq for s in cyc])
    step = np.abs(np.diff(q_cmd, axis=0)).max(axis=1)
    gap = np.diff(lcs)
    v_step = np.median(step[step > 0]) if np.any(step > 0) else 0.0
    w = ACC_WINDOW
    spoiled = np.zeros(len(cyc), bool)
    burst, late = gap >= 6, np.diff(t) > 5.5 * DT
    for i in np.flatnonzero(late if bursts_as_loss else burst | late):
        spoiled[max(0, i - 2 * w):i + 2 * w + 100] = True  # and the arm's response, 0.1 s
    acc_sp = np.zeros(0)
    if len(cyc) > 2 * w:
        t0, t1, t2 = t[:-2 * w], t[w:-w], t[2 * w:]
        v01 = (q_cmd[w:-w] - q_cmd[:-2 * w]) / (t1 - t0)[:, None]
        v12 = (q_cmd[2 * w:] - q_cmd[w:-w]) / (t2 - t1)[:, None]
        acc_sp = np.abs(v12 - v01).max(axis=1) / (0.5 * (t2 - t0))
        acc_sp[spoiled[:-2 * w] | spoiled[2 * w:]] = 0.0
    acc_q = np.abs(np.diff(qd, axis=0)).max(axis=1) / DT
    acc_q[spoiled[1:] | (np.abs(np.diff(t) - DT) > 1e-6)] = 0.0
    k = int(gap[~spoiled[1:]].max(initial=1)) - 1
    v_max = float(step[~spoiled[1:]].max(initial=0.0) / max(k + 1, 1)) / DT  # [rad/s]
    return {"acc_setpoint": float(acc_sp.max(initial=0.0)),
            "acc_measured": float(acc_q.max(initial=0.0)), "k": k,
            "bound": 2.0 * k * max(v_max, v_step / DT) * DT / (w * DT) ** 2,
            "stalls": int(spoiled.sum()), "cycles": len(cyc), "bursts": int(burst.sum()),
            "late": int(late.sum())}


def _resume_until_done(op: Cell, goal: np.ndarray, attempts: int = 4) -> None:
    """``resume`` from HOLD and wait for the task to end; a real-time run a VM stall holds
    again (the driver's watchdog, seen by the supervisor) is resumed again, as an operator
    would."""
    for _ in range(attempts):
        t_req = time.time()
        op.resume()
        status = op.wait(lambda t_req=t_req: (s := op.status()) is not None and (
            s.stamp > t_req + 0.2) and s.mode in (Mode.IDLE, Mode.HOLD, Mode.FAULT) and s,
            timeout=120, what="the resumed task to end")
        if status.mode is Mode.IDLE:
            _finish(op, goal)
            return
        warnings.warn(f"held again ({status.fault or status.message}); resuming", stacklevel=1)
        if status.mode is Mode.FAULT:
            op.wait(lambda: _try_ack(op), timeout=30, what="the fault to clear")
    pytest.skip(f"the loaded VM stalled the real-time loop in all {attempts} resumes")


def _try_ack(op: Cell) -> bool:
    try:
        op.ack()
    except (SupervisorError, BusError):
        return False
    return True


@pytest.mark.parametrize("stall", [0.2, 2.0], ids=["short", "long"])
def test_a_stalled_link_holds_the_arm_and_motion_resumes_only_through_the_operator(
        linked, client, tmp_path, stall):
    relay, start = linked
    # a 100 ms watchdog, as in the loss test: the six processes of this test share two cores
    # at 1 kHz, and the VM stalls the loop for 40-60 ms at times even when idle; a 20 ms
    # watchdog then holds the resumed motion again and again (seen in all 4 resumes)
    start("--command-timeout", "0.1", supervised=True)
    drv_log = StateLog(client, DRV.driver_state)
    drv_states = client.latest(DRV.driver_state)
    with Bus(None, ns=GEN.ns, config=client_config(tmp_path / "gen-client.json5")) as gen_bus:
        op = Cell.attach(bus=gen_bus, ready_timeout=None)
        op.wait_ready(timeout=90)
        op.wait(lambda: (s := op.status()) is not None and _idle(op, s),
                timeout=60, what="the supervisor IDLE")
        q0 = np.array(_wait_commanding(drv_states).q_cmd)
        _start_task_rt(op, q0)
        trips = latest_state(drv_states).counters.get("watchdog_trips", 0)
        before = latest_state(drv_states).counters
        relay.request("stall", seconds=stall)
        held = wait_for(lambda: (s := latest_state(drv_states)) and s.status is (
            DriverStatus.HOLD) and s.counters.get("watchdog_trips", 0) > trips and s, 10,
            "the driver to hold")
        silence_ms = float(held.reason.split("for ")[1].split(" ms")[0])
        # after the stall: the supervisor holds (short) or faults on stale state (long)
        status = op.wait_mode(Mode.HOLD, Mode.FAULT, timeout=60)
        if stall > 1.0:
            assert status.mode is Mode.FAULT and "stale" in status.fault, status
        # nothing moves on its own: the released backlog is refused, the generator adopts
        # the held pose; the arm settles and holds still
        time.sleep(0.8)
        mark = drv_log.mark()
        time.sleep(1.0)
        drift = _drift(drv_log.states(mark))
        assert drift < 1e-3, f"drift {drift * 1e3:.3f} mrad after the stall"
        assert op.status().mode is status.mode
        after = latest_state(drv_states).counters
        refused = sum(after.get(f"rejected_{r}", 0) - before.get(f"rejected_{r}", 0)
                      for r in ("stale", "far_from_hold"))
        assert refused + after["superseded"] - before["superseded"] > 0, after
        stats = relay.request("stats")
        assert stats["cmd"]["held"] > 0
        # the operator path: ack (after a fault), resume; the task ends at its goal
        resume_mark = drv_log.mark()
        if status.mode is Mode.FAULT:
            assert op.ack()["mode"] == Mode.HOLD.value
        _resume_until_done(op, q0)
        steps = _resume_steps(drv_log.states(resume_mark))
        step = steps["commanding"]
        # the applied setpoint never jumps (a VM stall can make the driver apply several
        # commands' worth at once, still far below the guard's velocity limit) ...
        assert np.all(step < 1.5 * iiwa14.QD_MAX * 0.02), steps
        # ... and each way out of HOLD (the resume, and any resume after a VM stall held the
        # arm again) starts within the guard's resume tolerance of the held setpoint
        assert steps["reentry"] <= IIWA14_LIMITS.resume_tolerance + 1e-9, steps
        print(f"stall {stall} s: driver held after {silence_ms:.1f} ms of silence, "
              f"supervisor {status.mode.value} ({status.fault or status.message}); "
              f"drift {drift * 1e3:.4f} mrad; {refused} late commands refused; max "
              f"setpoint step on resume {step.max() * 1e3:.3f} mrad/cycle, "
              f"{steps['reentry'] * 1e3:.3f} mrad out of HOLD ({steps['holds']} holds)")


def _start_task_rt(op: Cell, q0: np.ndarray, attempts: int = 4) -> None:
    """Run the task in real time until "out" is mid-motion. A start the loaded VM spoils (a
    stall holds the arm or stales the state: the supervisor holds or faults) is not a false
    failure: back to IDLE (the arm returns to q0 with "back") and again."""
    _put_primitive(op.bus, "out", _swing_primitive(q0, q0 + SWING))
    _put_primitive(op.bus, "back", _swing_primitive(q0 + SWING, q0))
    for attempt in range(attempts):
        op.wait(lambda: (s := op.status()) is not None and _idle(op, s),
                timeout=60, what="the supervisor IDLE")
        op.events()
        try:
            op.run(TASK)
            _mid_motion(op)
            if op.status().mode is Mode.AUTONOMOUS:
                return
        except SupervisorError:
            pass
        warnings.warn(f"start {attempt + 1} spoiled by a VM stall "
                      f"({op.status().fault or op.status().message}); again",
                      stacklevel=1)
        op.wait(lambda: (s := op.status()) is not None and s.mode in (
            Mode.IDLE, Mode.HOLD, Mode.FAULT), timeout=120, what="the run to end")
        if op.status().mode is Mode.HOLD:
            op.abort()
        op.wait(lambda: (s := op.status()) is not None and _idle(op, s),
                timeout=60, what="the supervisor IDLE")
        with contextlib.suppress(SupervisorError):
            op.run(primitive="back", space="joint")  # to q0 (a DMP from anywhere)
        time.sleep(0.5)
        op.wait(lambda: (s := op.status()) is not None and s.mode is not (
            Mode.AUTONOMOUS), timeout=120, what="back at the start")
        if op.status().mode is Mode.HOLD:
            op.abort()
        elif op.status().mode is Mode.FAULT:
            _try_ack(op)
    pytest.skip(f"the loaded VM stalled the real-time loop in all {attempts} starts")


def _idle(op: Cell, status) -> bool:
    """IDLE; a start-up fault (a real-time process stalled while the system came up) is
    acknowledged as an operator would."""
    if status.mode is Mode.FAULT:
        _try_ack(op)
    elif status.mode is Mode.HOLD:
        with contextlib.suppress(SupervisorError, BusError):
            op.abort()
    return status.mode is Mode.IDLE
