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
  never applied (real time, where reordering is a matter of timing; judged by invariants of
  each applied cycle); 10 % of the commands missed by the driver's cycle leave the setpoint
  as smooth as without loss (the driver extrapolates a missing command for up to 3 cycles;
  sample and hold, shown for comparison, adds a hiccup per miss); a link that delivers no new
  command for 0.2 or 2 s of robot time holds the arm (the 20 ms watchdog), the backlog it
  then releases is refused, and motion comes back only through the operator's ``resume``.

Every behaviour test here runs the driver in lockstep and judges on the robot clock, so a
loaded machine can slow them but neither skip nor fail them; only the dup/reorder test runs in
real time, with verdicts no timing can excuse or break.
"""

from __future__ import annotations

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
    SimRequest,
    decode,
)
from cdmp.robot import iiwa14
from drivers.contract import EXTRAPOLATE_CYCLES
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
    options, sim=(sim driver options), supervised=False)`` starts the sim driver on ``drv``
    (real time unless ``sim`` says ``--lockstep``) and the generator (and the library and the
    supervisor, when supervised) on ``gen``."""
    log = open(tmp_path / "relay.log", "w")  # noqa: SIM115 - closed below
    relay = RelayProcess(GEN.ns, DRV.ns, env=procs.env, log=log, seed=11)
    procs.procs["relay"] = relay.proc

    def start(*driver_opts: str, sim: tuple[str, ...] = (), supervised: bool = False) -> None:
        procs.start("driver", "driver", "--ns", DRV.ns, *driver_opts, "sim", *sim)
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
    the driver stalled by the loaded VM), or a queryable this session has not discovered yet,
    is tried again for a while."""
    deadline = time.monotonic() + 20.0
    while True:
        try:
            reply = client.request(GEN.generator_control, GeneratorControl(op=op, **fields),
                                   timeout=10.0)
        except BusError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
            continue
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


def test_duplicated_and_reordered_commands_are_refused_and_never_applied(linked, client):
    """Real time, where a reordered command really arrives after its successor. Every
    verdict is an invariant of each applied cycle (no old seq applied, the setpoint that of
    the newest accepted command), which no timing of the machine can excuse or break."""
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
    # exactly that of the newest accepted command in the cycle that took it; in the cycles
    # after it with no new one (its successor refused or late) an extrapolation of it, a few
    # cycles at the joints' top speed at most
    ordered = sorted(states, key=lambda s: s.seq)
    seqs = [s.last_command_seq for s in ordered]
    assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False)), "an old seq applied"
    commands = sent.commands()
    checked = guessed = gaps = 0
    reach = EXTRAPOLATE_CYCLES * iiwa14.QD_MAX * DT + 1e-12
    for a, s in zip(ordered, ordered[1:], strict=False):
        c = commands.get(s.last_command_seq)
        if c is None or s.status is not DriverStatus.COMMANDING:
            continue
        if s.seq != a.seq + 1:  # a state this log never got (the state publisher drops under
            # congestion, by design): whether s took a new command is not known from a
            gaps += 1
            continue
        off = np.abs(np.asarray(s.q_cmd) - np.asarray(c.q_des))
        if s.last_command_seq == a.last_command_seq:
            assert np.all(off <= reach), (s.seq, off)
            guessed += bool(off.any())
        else:
            assert not off.any(), (s.seq, off)
        checked += 1
    assert checked > 0.8 * len(_commanding_only(states)) > 1000, checked
    print(f"dup/reorder: relay duplicated {stats['duplicated']}, reordered "
          f"{stats['reordered']} of {stats['received']}; driver refused {refused} as stale, "
          f"{checked} applied setpoints checked against their command ({guessed} of them "
          f"extrapolated; {gaps} after a state the log missed, not judged)")



LOCKSTEP = ("--lockstep", "--heartbeat", "1.0")
"""The link tests' lockstep driver: one cycle per command it receives (the relay's ``miss``
and ``cut`` make it cycle without a new one, see tests/_lib/relay.py), its state published
again only after 1 s without a command: the relay and the generator may be descheduled for
tens of milliseconds on a loaded machine without that ever looking like a lost command."""


INFLIGHT = 2
"""Commands in flight between the relay's and the driver's counters at either snapshot of
the missed-commands test (lockstep: one command per cycle, so one at each end)."""


def _driver_counters(client) -> dict:
    """The driver's counters, read inside its loop (``loop_stats``)."""
    return client.request(DRV.driver("loop_stats"), SimRequest(op="loop_stats"),
                          timeout=10.0).data["counters"]


def _taken(c: dict) -> int:
    """Commands the driver looked at: taken, refused or overwritten unread."""
    return c.get("accepted", 0) + c.get("rejected", 0) + c.get("superseded", 0)


def _snapshot(client, relay) -> tuple[dict, dict, dict]:
    """The driver's counters just before the relay's command counters, the relay's, and the
    driver's just after: the relay's count fell between the two. The loop runs on while the
    test reads (lockstep does not wait for it), so the two counts are never of one instant;
    a loaded machine widens the gap, and the test says by how much."""
    before = _driver_counters(client)
    r = relay.request("stats")["cmd"]
    return before, r, _driver_counters(client)


def _hiccup(v_peak: float) -> float:
    """[rad/s^2] what one cycle of sample and hold at ``v_peak`` [rad/s] adds to the setpoint
    acceleration at ACC_WINDOW resolution: the setpoint lags one cycle and catches up, a
    second difference of v dt over two windows, 2 v dt / (W dt)^2."""
    return 2.0 * v_peak * DT / (ACC_WINDOW * DT) ** 2


@pytest.mark.parametrize("extrapolate", [EXTRAPOLATE_CYCLES, 0],
                         ids=["extrapolated", "sample-and-hold"])
def test_ten_percent_missed_commands_keep_the_motion_smooth(linked, client, extrapolate):
    """10 % of the commands never reach the driver's cycle (relay ``miss``: the cycle runs on
    the robot clock without its command, as a real-time driver's does). The driver
    extrapolates each from the stream's velocity, so the applied setpoint stays as smooth as
    without loss: judged on the robot clock, lockstep, so a loaded machine changes nothing.
    A run of more than EXTRAPOLATE_CYCLES missed in a row (at 10 %, one cycle in 10^4 starts
    one) is held for the rest, by design, and judged as such. The same run with sample and
    hold (``--extrapolate-cycles 0``, the driver before) shows each missed cycle as a hiccup
    of the setpoint: what the extrapolation is for, and that this test can see it."""
    relay, start = linked
    start("--extrapolate-cycles", str(extrapolate), sim=LOCKSTEP)
    drv_states = client.latest(DRV.driver_state)
    log = StateLog(client, DRV.driver_state)
    s0 = _wait_commanding(drv_states)
    q0 = np.array(s0.q_cmd)
    _gen(client, GeneratorOp.LOAD, name="out",
         primitive=_swing_primitive(q0, q0 + SWING).to_dict())
    _gen(client, GeneratorOp.LOAD, name="back",
         primitive=_swing_primitive(q0 + SWING, q0).to_dict())
    c_start, r_start, after_start = _snapshot(client, relay)
    gap_start = _taken(after_start) - _taken(c_start)
    profiles = {}
    for miss in (0.0, 0.1):
        relay.request("set", direction="cmd", miss=miss)
        for name in ("out", "back"):
            before = relay.request("stats")["cmd"]
            states, clean = _run_swing(client, name, log)
            after = relay.request("stats")["cmd"]
            assert clean, f"{name} with {miss:.0%} missed did not end DONE without a hold"
            prof = _miss_profile(states)
            prof["missed"] = after["missed"] - before["missed"]
            prof["received"] = after["received"] - before["received"]
            profiles[(miss, name)] = prof
    relay.request("set", direction="cmd", miss=0.0)
    missed = relay.request("stats")["cmd"]["missed"]
    _wait_commanding(drv_states)
    wait_for(lambda: (s := latest_state(drv_states)) and s.counters.get(
        "accepted", 0) > c_start.get("accepted", 0) + 100, 30, "more cycles")
    c_mid, r_end, c_end = _snapshot(client, relay)
    # the end's counters from after the relay's read (the start's are from before it): what
    # the driver took over the window is counted whole, and up to the two gaps more
    gap_end = _taken(c_end) - _taken(c_mid)
    for name in ("out", "back"):
        base, lossy = profiles[(0.0, name)], profiles[(0.1, name)]
        hiccup = _hiccup(base["v_peak"])
        over = max(lossy["k"] - EXTRAPOLATE_CYCLES, 0)  # cycles held at the longest run
        print(f"{name} (extrapolate {extrapolate}): {lossy['missed']}/{lossy['received']} "
              f"commands missed, at most "
              f"{lossy['k']} in a row ({lossy['long_runs']} runs beyond "
              f"{EXTRAPOLATE_CYCLES}), {lossy['extrapolated']} cycles extrapolated; setpoint "
              f"acc {base['acc_setpoint']:.4f} -> {lossy['acc_setpoint']:.4f} rad/s^2 (one "
              f"cycle of sample and hold at {base['v_peak']:.3f} rad/s: +{hiccup:.2f}); "
              f"measured acc {base['acc_measured']:.3f} -> {lossy['acc_measured']:.3f} rad/s^2")
        assert base["missed"] == 0 and 0.06 < lossy["missed"] / lossy["received"] < 0.14, lossy
        assert base["k"] == 0 and lossy["k"] >= 2, lossy  # the runs the cycles show are loss
        assert np.all(lossy["step"] < STEP_BOUND), lossy
        if not extrapolate:  # sample and hold: the hiccups the extrapolation removes
            assert lossy["extrapolated"] == 0, lossy
            assert lossy["acc_setpoint"] > base["acc_setpoint"] + 0.9 * hiccup, (base, lossy)
            continue
        # each missed cycle was extrapolated (all but those before the motion began: no
        # velocity known yet), and never stepped
        assert lossy["extrapolated"] > 0.8 * lossy["missed"], lossy
        # smooth: runs of up to EXTRAPOLATE_CYCLES missed add far less than one cycle of
        # sample and hold would (10 % gives runs of 2-3 at the peak speed, which sample and
        # hold shows as 2-3 hiccups); a longer run is held for its remaining cycles
        assert lossy["acc_setpoint"] < base["acc_setpoint"] + (over + 0.1) * hiccup, (
            base, lossy)
        # and the arm, an impedance-controlled low-pass, does not feel the difference (away
        # from the holds of runs beyond EXTRAPOLATE_CYCLES, where it does, by design)
        assert lossy["acc_measured"] < 1.1 * base["acc_measured"] + 0.05, (base, lossy)
        assert lossy["long_runs"] <= 3, lossy  # ~0.25 expected per run: the relay is sound
    # each missed cycle refused the relay's stand-in as stale (but for one the driver never
    # looked at: overwritten by a command that came with it, counted as superseded);
    # nothing else was refused, the watchdog never held
    superseded = c_end.get("superseded", 0) - c_start.get("superseded", 0)
    # ... or for one the bus dropped on the way (the control publishers drop under congestion,
    # by design): after a dropped command its stand-in is new to the driver, and taken. The
    # drops are what the relay forwarded less what the driver received (taken, refused or
    # superseded), within the commands in flight at the two snapshots (one each, lockstep)
    # and, below, the cycles the driver ran while the test read the two counts (_snapshot)
    def delta(name: str) -> int:
        return c_end.get(name, 0) - c_start.get(name, 0)

    forwarded = r_end["forwarded"] - r_start["forwarded"]
    dropped = forwarded - (delta("accepted") + delta("rejected") + superseded)
    gaps = gap_start + gap_end
    print(f"dropped {dropped} of {forwarded} forwarded; {gaps} cycles between the reads")
    assert -INFLIGHT - gaps <= dropped <= INFLIGHT + 0.002 * forwarded, (dropped, forwarded,
                                                                         gaps)
    for reason in ("stale", "step", "far_from_hold", "joint_limit", "bad_payload"):
        n = delta(f"rejected_{reason}")
        if reason == "stale":
            assert missed - superseded - max(dropped, 0) - INFLIGHT <= n <= missed, (
                n, missed, superseded, dropped)
        else:
            assert n == 0, (reason, n)
    assert c_end.get("watchdog_trips", 0) == c_start.get("watchdog_trips", 0)


def _miss_profile(states: list[DriverState]) -> dict:
    """A lockstep run's smoothness with the relay's misses: :func:`_profile`, the runs of
    missed commands (driver cycles in a row with no new accepted seq), the extrapolated
    cycles, and the measured acceleration away from the runs longer than
    EXTRAPOLATE_CYCLES (the 0.1 s after each, the arm's response to the hold)."""
    cyc = _cycles(_commanding_only(states))
    prof = _profile(cyc)
    seq = np.array([s.last_command_seq for s in cyc])
    same = np.r_[False, seq[1:] == seq[:-1]]
    runs, k, long_at = [], 0, []
    for i, s in enumerate(same):
        k = k + 1 if s else 0
        if k == EXTRAPOLATE_CYCLES + 1:
            long_at.append(i)
        if k and (i + 1 == len(same) or not same[i + 1]):
            runs.append(k)
    t = np.array([s.robot_time for s in cyc])
    qd = np.array([s.qd for s in cyc])
    acc_q = np.abs(np.diff(qd, axis=0)).max(axis=1) / DT
    for i in long_at:
        acc_q[max(0, i - 1):i + 100] = 0.0
    prof.update(k=max(runs, default=0), long_runs=len(long_at),
                acc_measured=float(acc_q.max(initial=0.0)),
                v_peak=float(prof["step"].max()) / DT,
                extrapolated=cyc[-1].counters.get("extrapolated", 0) - cyc[0].counters.get(
                    "extrapolated", 0), t=t)
    return prof


@pytest.mark.parametrize("cycles", [200, 2000], ids=["short", "long"])
def test_a_stalled_link_holds_the_arm_and_motion_resumes_only_through_the_operator(
        linked, client, tmp_path, cycles):
    """The link delivers no new command for ``cycles`` driver cycles of robot time (relay
    ``cut``), then its backlog. The driver's watchdog (20 ms of robot time) holds the arm, the
    supervisor holds the task, the backlog is refused, nothing moves on its own, and the task
    ends at its goal only after the operator's ``resume``. Lockstep: the robot clock judges."""
    relay, start = linked
    start(sim=LOCKSTEP, supervised=True)
    drv_log = StateLog(client, DRV.driver_state)
    sent = CommandLog(client, GEN.driver_command)
    drv_states = client.latest(DRV.driver_state)
    with Bus(None, ns=GEN.ns, config=client_config(tmp_path / "gen-client.json5")) as gen_bus:
        op = Cell.attach(bus=gen_bus, ready_timeout=None)
        op.wait_ready(timeout=90)
        op.wait_mode(Mode.IDLE, timeout=60)
        q0 = np.array(_wait_commanding(drv_states).q_cmd)
        _put_primitive(op.bus, "out", _swing_primitive(q0, q0 + SWING))
        _put_primitive(op.bus, "back", _swing_primitive(q0 + SWING, q0))
        op.run(TASK)
        _mid_motion(op)
        assert op.status().mode is Mode.AUTONOMOUS
        before = latest_state(drv_states).counters
        trips = before.get("watchdog_trips", 0)
        mark = drv_log.mark()
        relay.request("cut", commands=cycles)
        wait_for(lambda: (s := latest_state(drv_states)) and s.status is (
            DriverStatus.HOLD) and s.counters.get("watchdog_trips", 0) > trips, 60,
            "the driver to hold")
        held = next(s for s in sorted(drv_log.states(mark), key=lambda s: s.seq)
                    if s.status is DriverStatus.HOLD)  # its reason: the watchdog's
        silence_ms = float(held.reason.split("for ")[1].split(" ms")[0])
        # the watchdog's own timeout on the robot clock: 20 ms and the cycle that saw it
        assert 20.0 <= silence_ms <= 21.0, held.reason
        status = op.wait_mode(Mode.HOLD, timeout=60)  # it saw the watchdog trip
        wait_for(lambda: relay.request("stats")["cmd"]["cut"] >= cycles, 120,
                 "the stall to end")
        # nothing moves on its own: the released backlog is refused, the generator adopts
        # the held pose; the arm settles and holds still, for 1 s of robot time
        op.wait_robot(0.8)
        hold_mark = drv_log.mark()
        op.wait_robot(1.0)
        drift = _drift(drv_log.states(hold_mark))
        assert drift < 1e-3, f"drift {drift * 1e3:.3f} mrad after the stall"
        assert op.status().mode is Mode.HOLD
        after = latest_state(drv_states).counters
        refused = after.get("rejected_stale", 0) - before.get("rejected_stale", 0)
        assert refused >= cycles, (refused, after)  # every cycle of the stall refused a stand-in
        assert after.get("watchdog_trips", 0) == trips + 1
        # the way out of HOLD was a command computed from a state that showed it (the
        # generator adopting the held pose), never one of the backlog
        stall = [s for s in sorted(drv_log.states(mark), key=lambda s: s.seq)]
        first_hold = next(s.seq for s in stall if s.status is DriverStatus.HOLD)
        commands = sent.commands()
        out_of_hold = [s for a, s in zip(stall, stall[1:], strict=False)
                       if a.status is DriverStatus.HOLD and s.status is DriverStatus.COMMANDING]
        assert out_of_hold, "the generator never adopted the held pose"
        for s in out_of_hold:
            assert commands[s.last_command_seq].state_seq >= first_hold, s.last_command_seq
        # the operator path: resume; the task ends at its goal
        resume_mark = drv_log.mark()
        op.resume()
        _finish(op, q0)
        steps = _resume_steps(drv_log.states(resume_mark))
        step = steps["commanding"]
        assert np.all(step < STEP_BOUND), steps  # the applied setpoint never jumps
        assert steps["holds"] == 0, steps  # and nothing held it again
        prof = _assert_smooth(drv_log.states(resume_mark), "resumed after the stall")
        print(f"stall of {cycles} cycles: driver held after {silence_ms:.1f} ms of robot time "
              f"without a command, supervisor {status.mode.value} ({status.message}); drift "
              f"{drift * 1e3:.4f} mrad; {refused} stale commands refused; resumed with max "
              f"setpoint step {step.max() * 1e3:.3f} mrad/cycle, setpoint acc "
              f"{prof['acc_setpoint']:.2f} rad/s^2")
