"""The FRI driver over a real bus: ``cdmp driver fri`` as a child process against the fake
FRI controller (the KUKA controller cannot exist here) on UDP loopback.

It publishes DriverState like the sim driver, follows a client's command stream, and faults
at once when the link quality drops mid-motion, keeping the robot where it was; after the
session comes back, ``clear_fault`` and a command from the held pose resume it. The scripted
events are also served on the bus (``<ns>/sim/fri_*``) by the runtime.
"""

from __future__ import annotations

import collections
import contextlib
import socket
import threading
import time
import warnings

import numpy as np
import pytest
from support import latest_state, request_ok, wait_for

from cdmp.bus import Bus
from cdmp.protocol import DriverState, DriverStatus, JointCommand, SimRequest, decode, encode
from drivers.contract import HOLD_DAMPING, HOLD_STIFFNESS
from drivers.fri.driver import FRI_OPS, FRI_PORTS, FriBackend, FriConfig
from drivers.fri.fake_controller import FakeControllerProcess
from drivers.fri.sunrise import FakeRobotConfig
from drivers.runtime import DriverRuntime

pytestmark = pytest.mark.scenario

A1 = np.eye(7)[0]


def free_fri_port() -> int:
    for port in FRI_PORTS:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    pytest.skip("every FRI port 30200-30209 is taken on this host")


class Streamer:
    """A client publishing JointCommands at a fixed rate from a thread (a tiny generator).
    Like the generator, each command names the newest driver state it has seen (``states``):
    the driver leaves HOLD only for a command computed from a state that showed the HOLD."""

    def __init__(self, client: Bus, q0: np.ndarray, states, *, rate: float = 250.0) -> None:
        self.pub = client.control_publisher(client.keys.driver_command)
        self.states = states
        self.q = np.array(q0, dtype=float)
        self.rate = rate
        self.seq = 0
        self.velocity = np.zeros(7)  # [rad/s]
        self.goal: np.ndarray | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Streamer:
        self._thread.start()
        return self

    def move_to(self, goal: np.ndarray, speed: float) -> None:
        with self._lock:
            self.goal = np.array(goal, dtype=float)
            d = self.goal - self.q
            n = float(np.max(np.abs(d)))
            self.velocity = d / n * speed if n > 0 else np.zeros(7)

    def hold_at(self, q: np.ndarray) -> None:
        with self._lock:
            self.q = np.array(q, dtype=float)
            self.goal = None
            self.velocity[:] = 0.0

    def _run(self) -> None:
        period = 1.0 / self.rate
        next_t = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                if self.goal is not None:
                    step = self.velocity * period
                    rest = self.goal - self.q
                    self.q = np.where(np.abs(step) >= np.abs(rest), self.goal, self.q + step)
                self.seq += 1
                seen = latest_state(self.states)
                cmd = JointCommand(seq=self.seq, stamp=time.time(), q_des=self.q.copy(),
                                   stiffness=HOLD_STIFFNESS, damping_ratio=HOLD_DAMPING,
                                   state_seq=seen.seq if seen is not None else -1)
            self.pub.put(encode(cmd))
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def _at_rest(states, window: float = 0.2, tol: float = 2e-4) -> DriverState | None:
    """The latest state if the arm moved less than ``tol`` [rad] over ``window`` [s]."""
    a = latest_state(states)
    time.sleep(window)
    b = latest_state(states)
    if a is None or b is None or b.robot_time - a.robot_time < window / 2:
        return None
    return b if np.max(np.abs(np.array(b.q) - np.array(a.q))) < tol else None


class _Recorder(collections.deque):
    sub = None


def _state_recorder(client: Bus) -> _Recorder:
    """Every DriverState payload (the callback only stores it), the last 20 000."""
    ring = _Recorder(maxlen=20_000)
    ring.sub = client.subscribe(client.keys.driver_state, lambda sample: ring.append(
        sample.payload.to_bytes()))
    return ring


def _recover(client: Bus, states, stream: Streamer, timeout: float = 30.0) -> DriverState:
    """After a link fault: once the session is back, clear the fault and hold the arm."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        stream.hold_at(latest_state(states).q)
        request_ok(client, client.keys.driver("clear_fault"), SimRequest(op="clear_fault"))
        time.sleep(0.3)  # FAULT again at once while the session is not back
        s = latest_state(states)
        if s.status in (DriverStatus.HOLD, DriverStatus.COMMANDING):
            stream.hold_at(s.q)
            return s
    pytest.fail("the FRI session did not come back")


def test_fri_driver_publishes_states_and_follows_a_command_stream(procs, client):
    port = free_fri_port()
    states = client.latest(client.keys.driver_state)
    record = _state_recorder(client)
    procs.start("driver", "driver", "--command-timeout", "0.5", "fri", "--port", str(port))
    s0 = wait_for(lambda: latest_state(states), 40, "the FRI driver's first state",
                  show=lambda: procs.log("driver")[-2000:])
    assert s0.driver == "fri"
    assert s0.status is DriverStatus.IDLE
    record.clear()
    time.sleep(1.0)
    burst = [decode(p, DriverState) for p in list(record)]
    record.sub.undeclare()
    # one state per FRI cycle it handled, stamped with the robot's clock (2 ms periods), in
    # order; a loaded machine makes the driver skip messages (it answers the newest) but it
    # never repeats one
    ticks = np.diff([s.robot_time for s in burst]) / 0.002
    assert len(burst) > 100
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)
    assert ticks.min() >= 1 - 1e-6
    assert all(b.seq > a.seq for a, b in zip(burst, burst[1:], strict=False))
    q0 = np.array(latest_state(states).q)
    goal = q0 + 0.15 * A1

    stream = Streamer(client, q0, states).start()
    try:
        for attempt in range(3):
            stream.move_to(goal, speed=0.3)  # 0.5 s of motion
            # joint impedance (A1 at 300 N m/rad): it settles on the goal, the others stay
            end = wait_for(
                lambda: (s := latest_state(states)) and (
                    np.max(np.abs(s.q - goal)) < 1e-3 or s.status is DriverStatus.FAULT) and s,
                20, "the arm settled at the goal", show=lambda: latest_state(states))
            if end.status is not DriverStatus.FAULT:
                break
            # the link dropped under us: on this shared machine a load spike can starve the
            # client for long enough. That is the FRI semantics (FAULT at once, with the
            # reason); recover as an operator would and try again.
            assert end.reason.startswith(("FRI ", "no FRI message")), end.reason
            warnings.warn(f"attempt {attempt + 1}: FRI link fault under load: {end.reason}",
                          stacklevel=1)
            _recover(client, states, stream)
        reached = end
    finally:
        stream.stop()
    assert reached.status is DriverStatus.COMMANDING, reached.reason
    assert reached.counters.get("accepted", 0) > 100
    assert reached.last_command_seq > 0
    assert procs.procs["driver"].poll() is None


def test_fri_driver_faults_at_once_on_a_quality_drop_mid_motion(procs, client):
    port = free_fri_port()
    with FakeControllerProcess(FakeRobotConfig(send_period=0.002),
                               client=("127.0.0.1", port)) as fake:
        states = client.latest(client.keys.driver_state)
        record = _state_recorder(client)
        procs.start("driver", "driver", "--command-timeout", "0.5", "fri", "--port", str(port))
        s0 = wait_for(lambda: latest_state(states), 40, "the FRI driver's first state",
                      show=lambda: procs.log("driver")[-2000:])
        # the driver took the controller already running (a load spike may make the link
        # FAIR for a moment: wait for the session to be commanding again)
        info = wait_for(lambda: (i := fake.script("info"))["session"] == "COMMANDING_ACTIVE"
                        and i, 20, "the fake commanding", show=lambda: fake.script("info"))
        assert info["answers"] > 0, info
        q0 = np.array(s0.q)
        stream = Streamer(client, q0, states).start()
        try:
            for attempt in range(3):
                stream.move_to(q0 + 0.4 * A1, speed=0.4)  # 1 s of motion
                moving = wait_for(
                    lambda q0=q0: (s := latest_state(states)) and (
                        s.q[0] - q0[0] > 0.1 or s.status is DriverStatus.FAULT) and s,
                    20, "the arm moving", show=lambda: latest_state(states))
                if moving.status is not DriverStatus.FAULT:
                    break
                # the link dropped before our scripted drop (a load spike on this shared
                # machine): FRI semantics, FAULT with the reason; recover and try again
                assert moving.reason.startswith(("FRI ", "no FRI message")), moving.reason
                warnings.warn(f"attempt {attempt + 1}: FRI link fault under load: "
                              f"{moving.reason}", stacklevel=1)
                _recover(client, states, stream)
                q0 = np.array(latest_state(states).q)
                record.clear()
            drop = fake.script("degrade", {"quality": "FAIR"})  # mid-motion
            wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.FAULT, 5,
                     "FAULT after the quality drop", show=lambda: latest_state(states))
            seen = [decode(p, DriverState) for p in list(record)]
            faulted = next(s for s in seen if s.status is DriverStatus.FAULT)
            assert "quality FAIR" in faulted.reason
            # at once: of the states for messages sent after the drop, only the first (the
            # one that reported it; the runtime asks backend.fault() before each cycle) may
            # still say COMMANDING
            after = [s for s in seen if s.robot_time >= drop["effective_time"] - 1e-9
                     and s.seq < faulted.seq]
            assert len(after) <= 1, [(s.robot_time, s.status.value) for s in after]
            # the robot side holds the last commanded pose: the arm settles there (one
            # impedance tracking lag past where it was measured) and stays, short of the goal
            settled = wait_for(lambda: _at_rest(states), 15, "the arm at rest",
                               show=lambda: latest_state(states))
            info = fake.script("info")
            assert info["session"] == "MONITORING_WAIT"
            hold = np.array(info["q_ipo"])
            # a pose on the way: not beyond the farthest command the driver sent (its states'
            # q_cmd up to the fault; a loaded machine may have had no cycle left to send the
            # last). Not the last one: a command extrapolated over a late one (drivers.contract)
            # can go out ahead of the next one accepted, which the stream computed earlier
            # (CI: held 0.184 rad, the faulted state's q_cmd 0.1829), the other joints unmoved
            sent = max(s.q_cmd[0] for s in seen if s.seq <= faulted.seq)
            assert q0[0] + 0.1 < hold[0] <= sent + 1e-9, (hold[0], sent, faulted.q_cmd[0])
            assert np.max(np.abs(hold[1:] - q0[1:])) < 1e-6
            assert np.max(np.abs(np.array(settled.q) - hold)) < 3e-3
            assert settled.q[0] - q0[0] < 0.35
            time.sleep(0.3)  # the client keeps streaming: everything is refused
            later = latest_state(states)
            assert later.status is DriverStatus.FAULT
            assert later.counters.get("rejected_fault", 0) > 50
            assert np.max(np.abs(np.array(later.q) - np.array(settled.q))) < 1e-3

            # the link recovers, the application restarts its overlay: clear and resume
            fake.script("degrade", {"quality": "EXCELLENT"})
            wait_for(lambda: fake.script("info")["session"] == "COMMANDING_ACTIVE", 10,
                     "the fake back in COMMANDING_ACTIVE")
            time.sleep(0.1)
            held = np.array(latest_state(states).q)
            stream.hold_at(held)
            time.sleep(0.1)
            request_ok(client, client.keys.driver("clear_fault"), SimRequest(op="clear_fault"))
            resumed = wait_for(
                lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
                and s, 5, "COMMANDING after clear_fault", show=lambda: latest_state(states))
            assert np.max(np.abs(np.array(resumed.q) - held)) < 0.01  # no jump
        finally:
            stream.stop()
        assert procs.procs["driver"].poll() is None


def test_fri_scripted_events_are_served_on_the_bus(client):
    """The runtime serves FRI_OPS under <ns>/sim/<op> (in-process runtime, real bus)."""
    port = free_fri_port()
    backend = FriBackend(FriConfig(port=port))
    stop = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            with Bus("driver") as bus:
                DriverRuntime(backend, bus, command_timeout=0.2, sim_ops=FRI_OPS).run(stop)
        except BaseException as e:  # reported by the test
            errors.append(e)

    states = client.latest(client.keys.driver_state)
    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: latest_state(states) or errors, 40, "driver state")
        assert not errors, errors

        def sim(op: str, **args) -> dict:
            return request_ok(client, client.keys.sim(op), SimRequest(op=op, args=args))

        # the first state can come before the session has reached COMMANDING_ACTIVE (the
        # fake's session needs its cycles of good quality: wall time, long on a loaded VM)
        wait_for(lambda: sim("fri_info")["session"] == "COMMANDING_ACTIVE", 20,
                 "the FRI session COMMANDING_ACTIVE", every=0.05,
                 show=lambda: sim("fri_info")["session"])
        sim("fri_stop_motion")
        stopped = wait_for(lambda: (s := latest_state(states))
                           and s.status is DriverStatus.FAULT and s, 5, "FAULT on stop_motion")
        assert "MONITORING_READY" in stopped.reason
        sim("fri_start_motion")
        wait_for(lambda: sim("fri_info")["session"] == "COMMANDING_ACTIVE", 5, "restarted")
        request_ok(client, client.keys.driver("clear_fault"), SimRequest(op="clear_fault"))
        wait_for(lambda: latest_state(states).status is DriverStatus.HOLD, 5, "HOLD")
        sim("fri_safety_stop", level=2)
        safety = wait_for(lambda: (s := latest_state(states))
                          and s.status is DriverStatus.FAULT and s, 5, "FAULT on safety stop")
        assert "MONITORING_READY" in safety.reason or "SAFETY" in safety.reason
        assert sim("fri_info")["safety"] == "SAFETY_STOP_LEVEL_2"
        reply = client.request(client.keys.sim("fri_degrade"),
                               SimRequest(op="fri_degrade", args={"quality": "BAD"}))
        assert not reply.ok and "POOR" in reply.error  # refused, naming the choices
        reply = client.request(client.keys.driver("gripper"),
                               SimRequest(op="gripper", args={"action": "open"}))
        assert not reply.ok and "gripper" in reply.error
    finally:
        stop.set()
        thread.join(30)  # Bus.close takes ~1 s per queryable served (12 here)
    assert not thread.is_alive()
    last = decode(states.peek(), DriverState)
    assert last.status is DriverStatus.HOLD  # clean shutdown leaves it holding
    with contextlib.suppress(Exception):
        backend.close()
