"""The fake FRI controller's own tests: session state machine, quality, timing, impedance
motion, tracking performance, safety, scripting and the process shell (the wire protocol's
own tests: tests/drivers/test_fri_protocol.py).

Most run on the deterministic core (:class:`FakeRobot`, one ``cycle`` per send period) with
the real :class:`FriClient` answering; timing runs on the real UDP shell.
"""

from __future__ import annotations

import signal
import socket
import struct
import threading
import time

import numpy as np
import pytest

from cdmp.errors import ConfigError, SimError
from cdmp.robot import iiwa14
from drivers.contract import HOLD_DAMPING, HOLD_STIFFNESS, Setpoint
from drivers.fri import protocol
from drivers.fri.fake_controller import FakeController, FakeControllerProcess, FakeRobot
from drivers.fri.fake_link import _SO_TIMESTAMPNS, MIN_ANSWER_WINDOW
from drivers.fri.session import (
    ClientCommandMode,
    Command,
    CommandSource,
    ConnectionQuality,
    DriveState,
    FriClient,
    SafetyState,
    SessionState,
)
from drivers.fri.sunrise import FakeRobotConfig

S = SessionState
Q = ConnectionQuality
P = 0.002
# a strict link model (closer to a real controller) for the quality tests:
# 50 deadlines per window, EXCELLENT = none lost, GOOD <= 5 (10 %), FAIR <= 15 (30 %)
STRICT = dict(quality_window=0.1, loss_limits=(0.0, 0.1, 0.3), min_deadlines=10)


class Loop:
    """Step a FakeRobot with a FriClient answering, as the UDP link would (the answer to a
    message reaches the robot at its next cycle)."""

    def __init__(self, robot: FakeRobot, client: FriClient | None = None) -> None:
        self.robot = robot
        self.client = client or FriClient()
        self.pending: list = []
        self.msg = None
        self.history: list = []
        self.answers: list = []

    def run(self, n: int, setpoint=None, *, answer=True, lag: int = 0):
        for _ in range(n):
            msg = self.robot.cycle(self._due(lag))
            if msg is None:
                continue
            self.msg = msg
            self.history.append(msg)
            sp = setpoint(msg) if callable(setpoint) else setpoint
            if sp is None:
                sp = hold_at(msg.q_ipo)
            cmd = self.client.step(msg, sp)
            if cmd is not None and answer:
                self.pending.append((cmd, 0.0))
                self.answers.append(cmd)
        return self.msg

    def _due(self, lag: int) -> list:
        if lag == 0:
            due, self.pending = self.pending, []
            return due
        due = [a for a in self.pending if a[0].reflected_seq <= self.robot.k - lag]
        self.pending = [a for a in self.pending if a not in due]
        return due

    def until(self, predicate, limit: int = 5000, setpoint=None, **kw):
        for _ in range(limit):
            msg = self.run(1, setpoint, **kw)
            if msg is not None and predicate(msg):
                return msg
        raise AssertionError(f"not reached in {limit} cycles; last {self.msg}")

    def active(self):
        return self.until(lambda m: m.session is S.COMMANDING_ACTIVE)


def hold_at(q) -> Setpoint:
    return Setpoint(np.array(q, float), HOLD_STIFFNESS, HOLD_DAMPING)


@pytest.fixture(scope="module")
def shared_robot():
    """One robot for the read-only motion tests (loading MuJoCo takes a moment)."""
    return FakeRobot(FakeRobotConfig(send_period=P))


def transitions(loop: Loop):
    out, last = [], None
    for m in loop.history:
        if m.session is not last:
            out.append((m.session, m.seq))
            last = m.session
    return out


# ---------------------------------------------------------------------------- session
def test_session_goes_wait_ready_commanding_wait_active_on_schedule():
    cfg = FakeRobotConfig(send_period=P, auto_start_delay=0.02, commanding_wait=0.01,
                          **STRICT)
    loop = Loop(FakeRobot(cfg))
    loop.active()
    seen = transitions(loop)
    assert [s for s, _ in seen] == [S.MONITORING_WAIT, S.MONITORING_READY, S.COMMANDING_WAIT,
                                    S.COMMANDING_ACTIVE]
    seq = dict(seen)
    # quality is measured from message 2 on; READY once min_deadlines were all on time
    assert seq[S.MONITORING_READY] == 1 + cfg.min_deadlines
    assert seq[S.COMMANDING_WAIT] - seq[S.MONITORING_READY] == round(0.02 / P)
    assert seq[S.COMMANDING_ACTIVE] - seq[S.COMMANDING_WAIT] == round(0.01 / P)
    # every message is stamped seq x send period, with the send period and multiplier
    assert all(m.time == pytest.approx(m.seq * P) for m in loop.history)
    assert all(m.sample_time == P and m.receive_multiplier == 1 for m in loop.history)
    assert loop.msg.quality is Q.EXCELLENT


def test_without_a_client_the_session_stays_monitoring_wait_poor():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P, **STRICT)))
    msg = loop.run(200, answer=False)
    assert msg.session is S.MONITORING_WAIT and msg.quality is Q.POOR
    assert loop.robot.stats.missed == 199


def test_silent_client_mid_motion_aborts_the_overlay_on_quality():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P, **STRICT)))
    loop.active()
    loop.run(100)  # a full window of good answers
    assert loop.msg.quality is Q.EXCELLENT
    start = loop.msg.seq
    dropped = loop.until(lambda m: m.session is not S.COMMANDING_ACTIVE, answer=False)
    assert dropped.session is S.MONITORING_WAIT and dropped.quality is Q.FAIR
    # 10 % of 50 deadlines may be lost and still be GOOD: the 6th loss drops it (the
    # answer to message `start` was already on its way)
    assert dropped.seq - start == 1 + 6
    assert loop.robot.stats.aborts == 1
    assert dropped.tracking == 0.0


def test_late_answers_degrade_the_quality():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P, **STRICT)))
    loop.active()
    loop.run(100)  # a full window of good answers
    # every answer arrives two periods late: answered, but after its deadline
    msg = loop.until(lambda m: m.session is not S.COMMANDING_ACTIVE, lag=2)
    assert msg.quality < Q.GOOD
    # 6 deadlines missed (the GOOD limit is 5), each answer arrived, but too late
    assert loop.robot.stats.missed == 6 and loop.robot.stats.late >= 4
    # answering on time again brings the quality back, the robot restarts its overlay
    loop.until(lambda m: m.session is S.COMMANDING_ACTIVE)


def test_scripted_degradation_caps_the_quality_for_its_duration():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P, **STRICT)))
    loop.active()
    loop.run(50)
    out = loop.robot.script("degrade", {"quality": "FAIR", "at": 0.01, "duration": 0.02})
    assert out["cap"] == "FAIR" and out["from"] == pytest.approx(loop.msg.time + P + 0.01)
    loop.run(20)
    capped = [m for m in loop.history if m.quality is Q.FAIR]
    assert capped[0].time == pytest.approx(out["from"])
    assert capped[0].session is S.MONITORING_WAIT  # aborted in the very first capped message
    assert len(capped) == round(0.02 / P)
    assert loop.history[-1].quality is Q.EXCELLENT  # the cap is over (answers were fine)
    loop.active()  # and the application (auto_start) restarts the overlay


def test_commanding_wait_answer_far_from_ipo_aborts():
    robot = FakeRobot(FakeRobotConfig(send_period=P, **STRICT))
    loop = Loop(robot)
    loop.until(lambda m: m.session is S.COMMANDING_WAIT)
    far = Command(loop.client.seq + 1, loop.msg.seq, CommandSource.SETPOINT,
                  loop.msg.q_ipo + 0.05)
    msg = robot.cycle([(far, 0.0)])
    assert msg.session is S.MONITORING_READY
    assert robot.stats.wait_refused == 1
    assert "from the IPO position" in robot.events[-1][1]
    loop.run(100)  # no automatic restart after a refused synchronisation
    assert loop.msg.session is S.MONITORING_READY


def test_receive_multiplier_expects_an_answer_every_nth_period():
    cfg = FakeRobotConfig(send_period=P, receive_multiplier=2, **STRICT)
    loop = Loop(FakeRobot(cfg))
    msg = loop.active()
    assert msg.receive_multiplier == 2
    loop.run(200)
    assert loop.msg.quality is Q.EXCELLENT and loop.msg.session is S.COMMANDING_ACTIVE
    assert len(loop.answers) == pytest.approx(len(loop.history) / 2, abs=1)
    # a client answering every 4th message misses every other deadline
    slow = Loop(FakeRobot(cfg))
    slow.client.step = _every_nth(slow.client.step, 2)
    msg = slow.run(300)
    assert msg.quality < Q.GOOD and msg.session is S.MONITORING_WAIT


def _every_nth(step, n):
    count = {"i": 0}

    def wrapped(msg, sp):
        cmd = step(msg, sp)
        if cmd is None:
            return None
        count["i"] += 1
        return cmd if count["i"] % n == 0 else None

    return wrapped


def test_stop_and_start_motion():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P, **STRICT)))
    loop.active()
    loop.robot.script("stop_motion")
    loop.run(100)
    assert loop.msg.session is S.MONITORING_READY  # no automatic restart
    with pytest.raises(SimError, match="MONITORING_READY"):
        Loop(FakeRobot(FakeRobotConfig(send_period=P))).robot.script("start_motion")
    loop.robot.script("start_motion")
    loop.active()


def test_close_and_open_session():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P, **STRICT)))
    loop.active()
    loop.robot.script("close_session")
    assert loop.robot.cycle([]) is None  # IDLE: no session, nothing is sent
    assert loop.robot.session is S.IDLE
    loop.robot.script("open_session")
    msg = loop.run(1)
    assert msg.session is S.MONITORING_WAIT and msg.quality is Q.POOR
    loop.active()


# ---------------------------------------------------------------------------- motion
def test_joint_impedance_follows_commands_and_deflects_like_a_spring():
    cfg = FakeRobotConfig(send_period=P)
    robot = FakeRobot(cfg)
    loop = Loop(robot)
    msg = loop.active()
    q0 = msg.q_ipo.copy()
    goal = q0 + np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    t0 = msg.time

    def ramp(m):  # 0.2 rad/s on A4, then hold the goal
        return hold_at(q0 + (goal - q0) * min(1.0, (m.time - t0) / 0.5))

    loop.run(1000, ramp)  # 2 s
    msg = loop.msg
    np.testing.assert_allclose(msg.q_commanded, goal, atol=1e-9)  # applied as commanded
    np.testing.assert_allclose(msg.q, goal, atol=1e-3)  # and the arm is there
    assert msg.tracking > 0.99
    # IPO = the application's motion (the pose the overlay started from), not the overlay
    np.testing.assert_allclose(msg.q_ipo, q0)

    # a push on the TCP: each joint deflects by tau_ext / K (Sunrise stiffness)
    robot.script("wrench", {"body": "tcp", "wrench": [0.0, 0.0, -30.0, 0.0, 0.0, 0.0]})
    loop.run(1500, hold_at(goal))  # 3 s to settle
    msg = loop.msg
    k = np.array(cfg.stiffness)
    deflection = msg.q - goal
    assert np.max(np.abs(msg.tau_ext)) > 5.0
    np.testing.assert_allclose(deflection, msg.tau_ext / k, atol=2e-4)
    robot.script("clear_wrench")


def test_velocity_limit_lowers_tracking_performance_then_recovers():
    robot = FakeRobot(FakeRobotConfig(send_period=P))
    loop = Loop(robot)
    loop.active()
    loop.run(50)
    assert loop.msg.tracking == pytest.approx(1.0, abs=1e-3)
    goal = loop.msg.q_ipo + np.array([0.2, 0, 0, 0, 0, 0, 0])
    msgs = []
    for _ in range(300):  # the whole jump in every answer: the robot limits it
        jump = Command(0, robot.k, CommandSource.SETPOINT, goal)
        msgs.append(robot.cycle([(jump, 0.0)]))
    step = np.diff([m.q_commanded[0] for m in msgs])
    vmax = iiwa14.QD_MAX[0] * P
    assert np.all(step <= vmax + 1e-12)
    assert step[:50].min() == pytest.approx(vmax)  # moving at the velocity limit
    assert robot.stats.velocity_limited > 50
    assert min(m.tracking for m in msgs) < 0.5  # not executing as commanded
    assert msgs[-1].q_commanded[0] == pytest.approx(goal[0])
    assert msgs[-1].tracking > 0.95  # arrived: executing as commanded again
    assert msgs[-1].session is S.COMMANDING_ACTIVE


def test_tracking_drops_while_commands_are_missing(shared_robot):
    loop = Loop(shared_robot)
    loop.active()
    loop.run(100)
    assert loop.msg.tracking == pytest.approx(1.0, abs=1e-3)
    loop.run(4, answer=False)  # three deadlines without a command (quality still GOOD)
    # each counts 0, low-passed with 20 ms at a 2 ms period: (1 - 0.1) per cycle
    assert loop.msg.tracking == pytest.approx(0.9**3, abs=1e-3)
    assert loop.msg.session is S.COMMANDING_ACTIVE
    loop.run(100)
    assert loop.msg.tracking > 0.98


def test_tracking_zero_and_ipo_at_hold_outside_commanding_active():
    loop = Loop(FakeRobot(FakeRobotConfig(send_period=P)))
    msg = loop.run(20)
    assert msg.session is S.MONITORING_READY or msg.session is S.MONITORING_WAIT
    hold = msg.q_ipo.copy()
    for m in loop.history:
        assert m.tracking == 0.0
        np.testing.assert_array_equal(m.q_ipo, hold)
        np.testing.assert_allclose(m.q, hold, atol=1e-4)  # the application holds it


def test_measured_commanded_and_external_torques(shared_robot):
    loop = Loop(shared_robot)
    loop.active()
    msg = loop.run(10)
    # at rest, the drives hold gravity: measured = commanded torque, no external torque
    np.testing.assert_allclose(msg.tau_measured, msg.tau_commanded)
    assert abs(msg.tau_measured[1]) > 10.0  # A2 carries the arm
    assert np.max(np.abs(msg.tau_ext)) < 0.5


# ---------------------------------------------------------------------------- safety
def test_safety_stop_0_drives_off_at_once_and_brakes():
    robot = FakeRobot(FakeRobotConfig(send_period=P))
    loop = Loop(robot)
    loop.active()
    out = robot.script("safety_stop", {"level": 0})
    assert out["drive"] == "OFF" and out["safety"] == "SAFETY_STOP_LEVEL_0"
    q_stop = loop.msg.q.copy()
    msg = loop.run(200)
    assert msg.session is S.MONITORING_READY and msg.drive is DriveState.OFF
    np.testing.assert_allclose(msg.q, q_stop, atol=1e-3)  # brakes hold
    with pytest.raises(SimError, match="SAFETY_STOP_LEVEL_0"):
        robot.script("start_motion")
    robot.script("safety_release")
    loop.run(1)
    assert loop.msg.drive is DriveState.TRANSITIONING
    msg = loop.until(lambda m: m.drive is DriveState.ACTIVE)
    assert msg.safety is SafetyState.NORMAL_OPERATION
    robot.script("start_motion")
    loop.active()


def test_safety_stop_1_brakes_then_drives_off_stop_2_keeps_drives_on():
    cfg = FakeRobotConfig(send_period=P, brake_time=0.05)
    robot = FakeRobot(cfg)
    loop = Loop(robot)
    loop.active()
    robot.script("safety_stop", {"level": 1})
    msg = loop.run(1)
    assert msg.drive is DriveState.TRANSITIONING and msg.session is S.MONITORING_READY
    t0 = msg.time
    msg = loop.until(lambda m: m.drive is DriveState.OFF)
    assert msg.time - t0 == pytest.approx(0.05, abs=2 * P)
    robot.script("safety_release")
    loop.until(lambda m: m.drive is DriveState.ACTIVE)
    robot.script("safety_stop", {"level": 2})
    msg = loop.run(100)
    assert msg.drive is DriveState.ACTIVE and msg.safety is SafetyState.SAFETY_STOP_LEVEL_2
    assert msg.session is S.MONITORING_READY


def test_script_errors_name_the_choices():
    robot = FakeRobot(FakeRobotConfig(send_period=P))
    with pytest.raises(SimError, match="unknown fake FRI operation") as e:
        robot.script("explode")
    assert "degrade" in e.value.allowed
    with pytest.raises(SimError) as e:
        robot.script("degrade", {"quality": "MEDIOCRE"})
    assert e.value.allowed == ["POOR", "FAIR", "GOOD", "EXCELLENT"]
    with pytest.raises(SimError, match="level"):
        robot.script("safety_stop", {"level": 3})
    with pytest.raises(SimError, match="seconds"):
        robot.script("degrade", {"quality": "FAIR", "duration": -1})
    info = robot.script("info")
    assert info["session"] == "MONITORING_WAIT" and info["config"]["send_period"] == P


# ---------------------------------------------------------------------------- config
@pytest.mark.parametrize(("over", "text"), [
    ({"send_period": 0.003}, "send period"),
    ({"receive_multiplier": 0}, "receive multiplier"),
    ({"stiffness": [6000.0] * 7}, "stiffness"),
    ({"damping_ratio": 0.05}, "damping ratio"),
    ({"control_mode": "FORCE"}, "control_mode"),
    ({"loss_limits": (0.5, 0.1, 0.2)}, "loss_limits"),
])
def test_config_is_checked(over, text):
    with pytest.raises(ConfigError, match=text):
        FakeRobotConfig(**over)


def test_config_json_roundtrip():
    cfg = FakeRobotConfig(send_period=0.005, receive_multiplier=2,
                          command_mode=ClientCommandMode.TORQUE, stiffness=[500.0] * 7,
                          q0=tuple(iiwa14.Q_HOME))
    assert FakeRobotConfig.from_json(cfg.to_json()) == cfg


# ---------------------------------------------------------------------------- UDP shell
def _udp_client(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(2.0)
    return s


def _free_port() -> int:
    for port in range(30200, 30210):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    pytest.skip("no free FRI port")


@pytest.mark.parametrize("period", [0.001, 0.005])
def test_udp_cycle_timing(period):
    port = _free_port()
    sock = _udp_client(port)
    client = FriClient()
    arrivals, msgs = [], []
    with FakeController(FakeRobotConfig(send_period=period), client=("127.0.0.1", port)) as fc:
        t_start = time.monotonic()
        t_end = t_start + 0.8
        while time.monotonic() < t_end:
            data, addr = sock.recvfrom(2048)
            arrivals.append(time.monotonic())
            msg, _ = protocol.decode_monitoring(data)
            msgs.append(msg)
            cmd = client.step(msg, None)
            if cmd is not None:
                sock.sendto(protocol.encode_command(cmd), addr)
        before = time.monotonic() - t_start
        info = fc.script("info")
        after = time.monotonic() - t_start
    sock.close()
    timing = info["timing"]
    # absolute deadlines, no drift: every period of the run was either a tick or counted
    # as missed (this shared VM stalls processes now and then; the fake skips the periods
    # it missed rather than bursting)
    grid = (timing["ticks"] + timing["missed"]) * period
    assert before - 5 * period <= grid <= after + 5 * period, (before, grid, after)
    assert np.median(np.diff(arrivals)) == pytest.approx(period, rel=0.5)
    assert all(b.seq == a.seq + 1 for a, b in zip(msgs, msgs[1:], strict=False))
    assert all(m.time == pytest.approx(m.seq * period) for m in msgs)
    assert info["answers"] > 0 and info["answer_latency_us"]["n"] > 0
    assert info["timing"]["ticks"] >= len(msgs)


def test_fake_controller_process_is_scripted_over_its_pipes():
    port = _free_port()
    sock = _udp_client(port)
    with FakeControllerProcess(FakeRobotConfig(send_period=0.005),
                               client=("127.0.0.1", port)) as proc:
        msg, _ = protocol.decode_monitoring(sock.recvfrom(2048)[0])
        assert msg.sample_time == 0.005
        info = proc.script("info")
        assert info["session"] == "MONITORING_WAIT" and info["config"]["send_period"] == 0.005
        assert proc.script("degrade", {"quality": "POOR"})["cap"] == "POOR"
        with pytest.raises(SimError, match="unknown fake FRI operation"):
            proc.script("explode")
    assert proc.proc.poll() is not None  # stopped with its owner
    sock.close()


# ---------------------------------------------------------------------------- bad commands
def test_a_bad_command_ends_commanding_at_once_and_never_moves_the_arm():
    robot = FakeRobot(FakeRobotConfig(send_period=P))
    loop = Loop(robot)
    msg = loop.active()
    q_before = robot.sim.q.copy()
    # an answer without joint positions in COMMANDING_ACTIVE
    out = robot.cycle([(Command(99, msg.seq, CommandSource.NONE), 0.0)])
    assert out.session is S.MONITORING_READY and robot.stats.bad_commands == 1
    assert "without finite joint positions" in robot.events[-1][1]
    loop.active()  # the application starts a new overlay
    # an undecodable datagram from the client
    robot.bad_datagram("truncated")
    out = robot.cycle([])
    assert out.session is S.MONITORING_READY and robot.stats.malformed == 1
    assert robot.stats.bad_commands == 2
    np.testing.assert_allclose(robot.sim.q, q_before, atol=1e-4)


def test_torque_mode_needs_torques_and_adds_them_to_the_impedance():
    cfg = FakeRobotConfig(send_period=P, command_mode=ClientCommandMode.TORQUE)
    robot = FakeRobot(cfg)
    loop = Loop(robot, FriClient(command_mode=ClientCommandMode.TORQUE))
    msg = loop.active()
    q0 = msg.q_ipo.copy()
    tau = np.array([0, 0, 0, 0, 0, 0, 0.4])
    sp = Setpoint(q0, HOLD_STIFFNESS, HOLD_DAMPING, tau)
    msg = loop.run(500, sp)  # 1 s: A7 deflects by tau / K on top of the impedance
    assert msg.q[6] - q0[6] == pytest.approx(0.4 / cfg.stiffness[6], rel=0.05)
    out = robot.cycle([(Command(999, msg.seq, CommandSource.SETPOINT, q0, None), 0.0)])
    assert out.session is S.MONITORING_READY  # positions without torques: refused
    assert "without finite joint torques" in robot.events[-1][1]


def test_torque_mode_with_zero_stiffness_holds_where_the_arm_is_after_the_overlay():
    cfg = FakeRobotConfig(send_period=P, command_mode=ClientCommandMode.TORQUE,
                          stiffness=0.0, hold_stiffness=HOLD_STIFFNESS)
    robot = FakeRobot(cfg)
    loop = Loop(robot, FriClient(command_mode=ClientCommandMode.TORQUE))
    msg = loop.active()
    q0 = msg.q_ipo.copy()
    push = Setpoint(q0, HOLD_STIFFNESS, HOLD_DAMPING, np.array([0, 0, 0, 0, 0, 0, 1.0]))
    msg = loop.run(100, push)  # 0.2 s of 1 N m on A7, nothing else holds it
    assert msg.q[6] - q0[6] > 0.05
    robot.script("stop_motion")
    at_stop = robot.sim.q.copy()
    msg = loop.run(500)  # 1 s after the overlay
    # held where it was when the overlay ended, not pulled back to the overlay's base
    np.testing.assert_allclose(msg.q, at_stop, atol=5e-3)
    np.testing.assert_allclose(msg.q_ipo, at_stop, atol=1e-9)
    later = loop.run(250)
    np.testing.assert_allclose(later.q, msg.q, atol=2e-3)


def test_a_joint_beyond_its_range_in_commanding_is_a_safety_stop():
    cfg = FakeRobotConfig(send_period=P, command_mode=ClientCommandMode.TORQUE,
                          stiffness=0.0, hold_stiffness=HOLD_STIFFNESS,
                          q0=(0, 0.5, 0, -1.2, 0, 0.8, 2.95))
    robot = FakeRobot(cfg)
    loop = Loop(robot, FriClient(command_mode=ClientCommandMode.TORQUE))
    msg = loop.active()
    push = Setpoint(msg.q_ipo, HOLD_STIFFNESS, HOLD_DAMPING, np.array([0, 0, 0, 0, 0, 0, 2.0]))
    msg = loop.until(lambda m: m.session is not S.COMMANDING_ACTIVE, limit=2000,
                     setpoint=push)
    assert msg.safety is SafetyState.SAFETY_STOP_LEVEL_1
    assert any("joint limit: A7" in e for _, e in robot.events)
    assert msg.q[6] < iiwa14.Q_MAX[6]


def test_quality_has_hysteresis():
    # 100 deadlines per window; GOOD while <= 20 are lost, reached again from FAIR at <= 16
    cfg = FakeRobotConfig(send_period=P, quality_window=0.2, loss_limits=(0.0, 0.2, 0.5),
                          min_deadlines=10)
    robot = FakeRobot(cfg)
    loop = Loop(robot)
    loop.active()
    loop.run(200)
    assert loop.msg.quality is Q.EXCELLENT
    seen = []  # (lost in the window, quality) as the losses come and age out
    for answer in [False] * 25 + [True] * 120:
        msg = loop.run(1, answer=answer)
        seen.append((robot._window_bad, msg.quality))
    falling = [q for bad, q in seen[:27] if bad <= 20 and bad > 0]
    assert falling and all(q >= Q.GOOD for q in falling)  # kept up to the limit
    rising = seen[27:]
    assert any(bad > 20 for bad, _ in seen)
    assert all(q is Q.FAIR for bad, q in rising if 16 < bad <= 20)  # not back yet
    assert any(q is Q.GOOD for bad, q in rising if bad <= 16)


def test_one_late_answer_in_a_short_window_costs_one_deadline_not_the_session():
    """A window that holds no more deadlines than ``min_deadlines`` (0.1 s at 5 ms: 20, the
    minimum 25) fell to POOR at a single missed answer, aborting the overlay."""
    cfg = FakeRobotConfig(send_period=0.005, quality_window=0.1, loss_limits=(0.0, 0.1, 0.3),
                          min_deadlines=25)
    robot = FakeRobot(cfg)
    loop = Loop(robot)
    loop.active()
    loop.run(60)
    assert loop.msg.quality is Q.EXCELLENT
    loop.run(1, answer=False)
    msg = loop.run(1)  # (a deadline is judged when the next one comes)
    assert robot._window_bad == 1
    assert msg.quality is Q.GOOD and msg.session is S.COMMANDING_ACTIVE  # 1 of 25 lost
    msg = loop.run(40)
    assert msg.quality is Q.EXCELLENT and msg.session is S.COMMANDING_ACTIVE
    loop.run(4, answer=False)  # 4 of 25 lost: 16 % > 10 %
    assert loop.run(1).quality is Q.FAIR


def test_a_silent_client_in_torque_mode_loses_the_overlay_after_torque_timeout():
    """In TORQUE mode the last torque is the only controller: a client silent for
    ``torque_timeout`` ends the overlay (the hold takes the arm), well before the quality
    window (1 s here) would."""
    cfg = FakeRobotConfig(send_period=P, command_mode=ClientCommandMode.TORQUE,
                          stiffness=0.0, hold_stiffness=HOLD_STIFFNESS, torque_timeout=0.05)
    robot = FakeRobot(cfg)
    loop = Loop(robot, FriClient(command_mode=ClientCommandMode.TORQUE))
    msg = loop.active()
    push = Setpoint(msg.q_ipo, HOLD_STIFFNESS, HOLD_DAMPING, np.array([0, 0, 0, 0, 0, 0, 1.0]))
    loop.run(20, push)
    seen = [loop.run(1, answer=False).session for _ in range(40)]
    left = seen.index(S.MONITORING_READY)
    assert round(0.05 / P) - 1 <= left <= round(0.05 / P) + 2, left
    assert all(s is S.COMMANDING_ACTIVE for s in seen[:left])
    assert any("in TORQUE mode" in e for _, e in robot.events)
    assert loop.msg.quality is not Q.POOR  # the quality alone would not have ended it yet


# ---------------------------------------------------------------------------- its own stalls
def _kernel_stamp(ancillary) -> float | None:
    """A datagram's kernel receive time (SO_TIMESTAMPNS) [s, epoch]."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack_from("@qq", data)
            return sec + 1e-9 * nsec
    return None


def test_a_stall_of_the_fake_never_charges_a_prompt_client_with_missed_answers():
    """A stall of the fake controller alone (SIGSTOP / SIGCONT of its process, as a loaded
    machine deschedules it) pauses its robot clock; it must not cut the next answer window
    short: its next message follows the last by at least MIN_ANSWER_WINDOW of a period (in
    its own protocol time: the kernel receive stamps of the messages at the client), and a
    client that answers every message at once misses no deadline for it. Before the fix the
    loop, woken late, ran its next grid point moments after the message it had just sent, and
    counted the answer missed (the story test's session faults under load)."""
    period, stalls = 0.005, 30
    port = _free_port()
    sock = _udp_client(port)
    sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    client = FriClient()
    stamps: list[tuple[int, float]] = []  # (seq, kernel receive time)
    slow = [0]  # answers sent more than a quarter period after their message arrived
    done = threading.Event()

    def answer() -> None:
        while not done.is_set():
            try:
                data, anc, _flags, addr = sock.recvmsg(2048, socket.CMSG_SPACE(16))
            except TimeoutError:
                continue
            msg, _ = protocol.decode_monitoring(data)
            cmd = client.step(msg, None)
            if cmd is not None:
                sock.sendto(protocol.encode_command(cmd), addr)
            got = _kernel_stamp(anc)
            stamps.append((msg.seq, got))
            if got is not None and time.time() - got > period / 4:
                slow[0] += 1

    with FakeControllerProcess(FakeRobotConfig(send_period=period),
                               client=("127.0.0.1", port)) as fake:
        thread = threading.Thread(target=answer, daemon=True)
        thread.start()
        deadline = time.monotonic() + 30.0
        while fake.script("info")["session"] != "COMMANDING_ACTIVE":
            assert time.monotonic() < deadline, fake.script("info")["events"]
            time.sleep(0.05)
        before, slow_before, first = fake.script("info"), slow[0], len(stamps)
        for i in range(stalls):
            fake.proc.send_signal(signal.SIGSTOP)
            time.sleep(0.004 + 0.0007 * i)  # 4-24 ms: every phase of the fake's cycle
            fake.proc.send_signal(signal.SIGCONT)
            time.sleep(0.05)
        after = fake.script("info")
        done.set()
        thread.join(3.0)
    sock.close()
    seen = [(s, t) for s, t in stamps[first:] if t is not None]
    spacing = [t1 - t0 for (s0, t0), (s1, t1) in zip(seen, seen[1:], strict=False)
               if s1 == s0 + 1]
    assert len(spacing) > 100
    # every deadline the fake counts missed meanwhile, the client was slow for it
    missed = after["missed"] - before["missed"]
    close = [t for t in spacing if t < MIN_ANSWER_WINDOW * period - 2e-4]
    figures = (missed, slow[0] - slow_before, sorted(spacing)[:5])
    assert after["session"] == "COMMANDING_ACTIVE", after["events"][-3:]
    # protocol time: no message within MIN_ANSWER_WINDOW of a period of the last one, but
    # for one or two the kernel stamped late (its loopback delivery runs deferred under load;
    # without the fix about one stall in four ends so, within 1 ms)
    assert len(close) <= 2, figures
    # ...and such a message reached the client late, so its answer may miss the fake's
    # deadline while the client, judged from that late stamp, was prompt: a fresh-clone CI run
    # had 1 missed, 0 slow and one message 0.61 ms after the last. Those are the kernel's
    # misses, not the fake's; every other one the client was slow for
    assert missed <= slow[0] - slow_before + len(close), figures
    assert after["timing"]["held_back"] > 0  # the fake did wake late, and waited
