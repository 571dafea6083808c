"""GeneratorCore stepped directly: every control op, the lockstep clock, the resend, the
sequence floor, refusals, a collision and both retreats, supervisor loss, driver faults.

No bus: a test driver applies each command exactly (the arm is where it was told to be,
unless the test blocks it), one robot cycle per command as a lockstep driver does; its
states go through the real codec. The kinematics is the real Pinocchio model and the
primitives are learned with the generator's own ``fit``.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from dmp_testdata import GROUPS

from cdmp.errors import DmpError, GeneratorError
from cdmp.protocol import (
    ClockMode,
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    ProcessStats,
    Severity,
    encode,
)
from cdmp.robot.kinematics import Kinematics
from generator import fit, make_continuous
from generator.core import GeneratorCore
from generator.feedforward import FeedForward
from generator.machine import DEFAULT_STIFFNESS, LOCKSTEP_STALE

Q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])  # the start pose [rad]
DQ = np.array([0.25, 0.15, -0.2, 0.25, 0.1, -0.15, 0.2])  # the reach [rad]
T0 = 1.8e9  # wall clock of the test's first pass [s]
CROSSING = 0.02  # the log law of these tests crosses zero at 0.02 rad of error
COLLIDE = {"law": "log", "mode": "autonomous", "force_threshold": 5.0,
           "b": 0.9 / CROSSING**2}
Op = GeneratorOp
S = GeneratorState


@pytest.fixture(scope="module")
def kin():
    return Kinematics.from_mjcf()


@pytest.fixture(scope="module")
def reach(kin):
    """1 s from Q0 to Q0 + DQ (minimum jerk), in joints, TCP position and orientation."""
    t = np.linspace(0.0, 1.0, 1001)
    mj = 10 * t**3 - 15 * t**4 + 6 * t**5
    q = Q0 + np.outer(mj, DQ)
    poses = [kin.fk(qi) for qi in q]
    pos = np.array([p for p, _ in poses])
    quat = make_continuous(np.array([o for _, o in poses]))
    return fit(t, np.hstack([q, pos, quat]), groups=GROUPS)


class Cell:
    """The core and a test driver that follows every command exactly (lockstep by default).

    ``blocked`` freezes the measured arm (an obstacle) and ``force`` is the TCP force [N].
    """

    def __init__(self, kin, reach=None, *, clock=ClockMode.LOCKSTEP, cycle=0.001,
                 last_command_seq=-1, rate_hz=1000.0, **core) -> None:
        self.kin = kin
        self.core = GeneratorCore(rate_hz=rate_hz, kinematics=kin, **core)
        self.clock, self.cycle = clock, cycle
        self.seq, self.robot_time, self.now = 0, 0.0, 0.0
        self.q, self.q_cmd = Q0.copy(), Q0.copy()
        self.last_seq = last_command_seq
        self.status, self.reason, self.counters = DriverStatus.IDLE, "", {}
        self.force, self.blocked = 0.0, False
        self.last: object = None  # the last command applied
        self.events: list = []
        if reach is not None:
            self.request(Op.LOAD, name="reach", primitive=reach.to_dict())

    def state(self) -> DriverState:
        pos, quat = self.kin.fk(self.q)
        z = np.zeros(7)
        return DriverState(
            seq=self.seq, stamp=T0 + self.now, robot_time=self.robot_time, q=self.q.copy(),
            qd=z, tau_measured=z, tau_ext=z, wrench_tcp=np.array([self.force, 0, 0, 0, 0, 0]),
            tcp_pose=np.concatenate([pos, quat]), q_cmd=self.q_cmd.copy(),
            last_command_seq=self.last_seq, status=self.status, clock=self.clock,
            driver="sim", counters=dict(self.counters), reason=self.reason)

    def step(self, *, publish: bool = True, drop: bool = False):
        """One loop pass: the driver's state arrives (``publish=False``: none does), the
        core steps, the driver applies the command (one robot cycle; ``drop``: the command
        is lost on the way, so the driver, still waiting, will send the same state again)."""
        self.core.receive(encode(self.state()) if publish else None, self.now)
        out = self.core.step(self.now, T0 + self.now)
        self.events += [(e.kind, e.severity, e.message) for e in out.events]
        if out.command is not None and not drop:
            cmd = self.last = out.command
            self.q_cmd, self.last_seq = cmd.q_des.copy(), cmd.seq
            if not self.blocked:
                self.q = cmd.q_des.copy()
            self.status = DriverStatus.COMMANDING
            self.seq += 1
            self.robot_time += self.cycle
        self.now += self.cycle
        return out

    def run(self, n: int) -> list[GeneratorState]:
        states = []
        for _ in range(n):
            self.step()
            states.append(self.core.state)
        return states

    def until(self, state: GeneratorState, limit: int = 5000) -> int:
        for i in range(limit):
            self.step()
            if self.core.state is state:
                return i + 1
        raise AssertionError(f"not {state} after {limit} passes: {self.core.state} "
                             f"({self.core.machine.message})")

    def request(self, op: GeneratorOp, **kw) -> dict:
        return self.core.handle(GeneratorControl(op=op, **kw), self.now)

    def phase(self) -> float:
        return self.request(Op.STATUS)["phase"]

    def kinds(self) -> list[str]:
        return [k for k, _, _ in self.events]


def started(kin, reach, **kw) -> Cell:
    cell = Cell(kin, reach, **kw)
    cell.run(3)  # adopt the driver (the first pass is on the real-time clock)
    assert cell.core.state is S.IDLE
    return cell


# ------------------------------------------------------------------ adoption and numbering
def test_the_first_command_holds_the_driver_setpoint_above_its_last_seq(kin):
    cell = Cell(kin, last_command_seq=41)
    cell.q_cmd = Q0 + 0.01  # the driver applies its own hold, not the measured pose
    out = cell.step()
    assert out.command.seq == 42  # the sequence floor: a restarted generator is not stale
    np.testing.assert_array_equal(out.command.q_des, Q0 + 0.01)
    np.testing.assert_array_equal(out.command.stiffness, DEFAULT_STIFFNESS)
    assert out.command.state_seq == 0 and out.command.stamp == T0
    assert cell.core.state is S.IDLE and out.status.state is S.IDLE
    assert [cell.step().command.seq for _ in range(3)] == [43, 44, 45]


def test_a_restarted_driver_is_re_adopted_and_its_seq_floor_followed(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(100)
    seq = cell.last.seq
    # a new driver instance: its seq starts again, later stamps, a hold of its own, and it
    # has accepted commands up to 900 (from a generator that numbered further than we did)
    hold = cell.q + 0.02
    cell.seq, cell.last_seq, cell.q_cmd = 0, 900, hold
    out = cell.step()
    assert cell.core.counters["driver_restarts"] == 1
    assert "driver_lost" in cell.kinds()
    assert out.command.seq == 901 and seq < 900
    np.testing.assert_array_equal(out.command.q_des, hold)
    assert cell.core.state is S.IDLE
    # a reordered (older, earlier-stamped) state is dropped, not taken for a restart
    old = cell.state()
    cell.run(2)
    cell.core.receive(encode(old), cell.now)
    assert cell.core.counters["stale_state"] == 1


def test_a_bad_payload_is_counted_and_dropped(kin):
    cell = Cell(kin)
    cell.core.receive(b"\x93not a state", 0.0)
    out = cell.core.step(0.0, T0)
    assert out.command is None and cell.core.counters["bad_state"] == 1
    assert cell.core.state is S.NO_DRIVER


# ------------------------------------------------------------------ the clock
def test_lockstep_dt_is_the_driver_robot_time_step(kin, reach):
    cell = started(kin, reach, cycle=0.004)  # a 4 ms robot cycle, the core at 1 kHz
    cell.request(Op.RUN, name="reach")
    cell.run(50)
    assert cell.phase() == pytest.approx(math.exp(-reach.alpha * 50 * 0.004), rel=1e-9)
    # a pass without a new state integrates nothing and sends nothing
    for _ in range(5):
        assert cell.step(publish=False).command is None
    assert cell.phase() == pytest.approx(math.exp(-reach.alpha * 50 * 0.004), rel=1e-9)
    assert cell.step().command is not None  # the next state: one more robot cycle
    assert cell.phase() == pytest.approx(math.exp(-reach.alpha * 51 * 0.004), rel=1e-9)


def test_real_time_dt_is_the_nominal_period(kin, reach):
    cell = started(kin, reach, clock=ClockMode.REALTIME, cycle=0.004, rate_hz=500.0)
    cell.request(Op.RUN, name="reach")
    cell.run(50)
    assert cell.phase() == pytest.approx(math.exp(-reach.alpha * 50 * 0.002), rel=1e-9)
    out = cell.step(publish=False)  # no state in this slot: the grid ticks all the same
    assert out.command is not None and not out.lockstep


def test_a_lockstep_driver_repeating_its_state_gets_the_last_command_again(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(20)
    lost = cell.step(drop=True).command
    phase = cell.phase()
    out = cell.step()  # the driver repeats the state that command answered
    assert out.resent and out.command.seq == lost.seq + 1
    np.testing.assert_array_equal(out.command.q_des, lost.q_des)
    assert out.command.state_seq == lost.state_seq
    assert cell.core.counters["resent_commands"] == 1
    assert cell.phase() == phase  # nothing integrated: the robot did not move on
    out = cell.step()  # the resent command arrived: on with the motion
    assert not out.resent and out.command.seq == lost.seq + 2
    assert cell.phase() < phase
    cell.core.receive(None, cell.now)  # no state at all: nothing to answer
    assert cell.core.step(cell.now, T0 + cell.now).command is None


# ------------------------------------------------------------------ every op
def test_load_replies_with_the_groups_and_status_lists_what_is_loaded(kin, reach):
    cell = Cell(kin)
    reply = cell.request(Op.LOAD, name="reach", primitive=reach.to_dict())
    assert reply == {"loaded": "reach", "groups": ["joints", "position", "quaternion"]}
    status = cell.request(Op.STATUS)
    assert status["loaded"] == ["reach"] and status["state"] == "NO_DRIVER"
    with pytest.raises(DmpError, match="schema"):
        cell.request(Op.LOAD, name="bad", primitive={"schema": "x"})
    assert cell.request(Op.STATUS)["loaded"] == ["reach"]


def test_run_in_joint_space_reaches_the_goal(kin, reach):
    cell = started(kin, reach)
    reply = cell.request(Op.RUN, name="reach", space="joint")
    assert reply["state"] == "RUNNING" and reply["space"] == "joint"
    n = cell.until(S.DONE)
    assert 1000 <= n <= 1500  # the demonstration's 1 s, at the demonstration's speed
    np.testing.assert_allclose(cell.last.q_des, Q0 + DQ, atol=2e-3)
    assert cell.kinds()[:1] == ["motion_start"] and "runner_done" in cell.kinds()


def test_run_in_task_space_goes_through_ik_to_the_goal_pose(kin, reach):
    cell = started(kin, reach)
    assert cell.request(Op.RUN, name="reach", space="task")["space"] == "task"
    cell.until(S.DONE)
    cell.run(300)  # the IK converges on the still goal
    pos, _ = kin.fk(cell.last.q_des)
    goal, _ = kin.fk(Q0 + DQ)
    assert np.linalg.norm(pos - goal) < 2e-3
    assert cell.core.machine.space == "task"


def test_pause_holds_still_and_resume_goes_on(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(300)
    cell.request(Op.PAUSE)
    cell.run(250)  # past the 0.2 s speed ramp
    assert cell.core.state is S.PAUSED
    q, phase = cell.last.q_des.copy(), cell.phase()
    cell.run(100)
    np.testing.assert_array_equal(cell.last.q_des, q)
    assert cell.phase() == phase
    cell.request(Op.RESUME)
    cell.run(100)
    assert cell.core.state is S.RUNNING and cell.phase() < phase
    cell.until(S.DONE)


@pytest.mark.parametrize("space", ["task", "joint"])
@pytest.mark.parametrize("halt", ["let go", "pause"])
def test_robot_guidance_let_go_or_paused_stays_put(kin, reach, space, halt):
    """The commanded TCP stands still (< 1 mm over 2 s of robot time) once the phase rate is
    0 after letting go in guidance (it coasted 28 mm here before the time coupling), or
    past the speed ramp of a PAUSE; the reach is let go at 0.45 s, near its peak speed."""
    cell = started(kin, reach)
    guidance = {"law": "log", "mode": "guidance", "force_threshold": 2.0}
    cell.force = 10.0
    cell.request(Op.RUN, name="reach", space=space, coupling=guidance)
    cell.run(450)
    if halt == "pause":
        cell.request(Op.PAUSE)
    else:
        cell.force = 0.0
    if halt == "pause":
        cell.run(250)  # past the 0.2 s speed ramp
    ticks = 0
    while halt == "let go" and cell.request(Op.STATUS)["alpha"] != 0.0:
        cell.step()
        ticks += 1
        assert ticks < 300, "the phase rate never reached 0"
    tcp = kin.fk(cell.last.q_des)[0]
    for _ in range(2000):
        cell.step()
        assert np.linalg.norm(kin.fk(cell.last.q_des)[0] - tcp) < 1e-3
    assert cell.core.state is (S.PAUSED if halt == "pause" else S.RUNNING)


@pytest.mark.parametrize("space", ["task", "joint"])
def test_the_feedforward_option_sends_the_setpoints_inverse_dynamics(kin, reach, space):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach", space=space)
    assert cell.step().command.tau_ff is None  # off by default
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach", space=space, options={"feedforward": True})
    ff = FeedForward(kin, cell.q_cmd)
    for _ in range(400):
        cmd = cell.step().command
        want = ff.step(cmd.q_des, cell.cycle, cmd.stiffness, cmd.damping_ratio)
        np.testing.assert_allclose(cmd.tau_ff, want, rtol=1e-8, atol=1e-8)  # dt: robot time
    assert np.abs(cmd.tau_ff).max() > 0.5  # the reach is under way: a torque is sent
    cell.until(S.DONE)
    cell.request(Op.STOP)
    assert cell.step().command.tau_ff is None  # idle: none


def test_goal_moves_the_running_primitive_and_refuses_a_wrong_size(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(200)
    goal = Q0 + DQ + 0.05
    cell.request(Op.GOAL, goal=goal)
    cell.until(S.DONE)
    np.testing.assert_allclose(cell.last.q_des, goal, atol=2e-3)
    with pytest.raises(GeneratorError, match="goal has 3 values, the running space has 7") as e:
        cell.request(Op.GOAL, goal=np.zeros(3))
    assert (e.value.value, e.value.allowed) == (3, 7)
    with pytest.raises(GeneratorError, match="GOAL needs a goal"):
        cell.request(Op.GOAL)


def test_retreat_runs_the_phase_back_then_stops(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(400)
    phase = cell.phase()
    cell.request(Op.RETREAT)
    states = cell.run(50)
    assert states[-1] is S.RETREATING and cell.phase() > phase
    cell.until(S.STOPPED, limit=1500)  # retreat_time 1 s


def test_stop_ramps_to_a_standstill_then_idles(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(300)
    assert cell.request(Op.STOP)["state"] == "STOPPED"
    with pytest.raises(GeneratorError, match=r"RESUME: the motion is stopping \(stopped by"):
        cell.request(Op.RESUME)
    steps = []
    while cell.core.state is not S.IDLE:
        q = cell.last.q_des.copy()
        cell.step()
        steps.append(np.max(np.abs(cell.last.q_des - q)))
        assert len(steps) < 400
    assert len(steps) >= 150 and max(steps) < 1e-3 and steps[-1] < 1e-6  # no jump, still
    assert cell.request(Op.STATUS)["message"] == "stopped by request"
    with pytest.raises(GeneratorError, match="PAUSE: no primitive is running"):
        cell.request(Op.PAUSE)


def test_hold_blends_to_the_requested_stiffness(kin, reach):
    cell = started(kin, reach, blend_time=0.5)
    k = np.full(7, 500.0)
    cell.request(Op.HOLD, stiffness=k, damping_ratio=np.full(7, 0.5))
    cell.run(250)
    np.testing.assert_allclose(cell.last.stiffness, (DEFAULT_STIFFNESS + k) / 2, rtol=1e-2)
    cell.run(260)
    np.testing.assert_array_equal(cell.last.stiffness, k)
    np.testing.assert_array_equal(cell.last.damping_ratio, 0.5)
    np.testing.assert_array_equal(cell.last.q_des, Q0)  # holding where it was
    assert cell.core.state is S.IDLE


def test_follow_moves_the_setpoint_with_the_hand_at_a_bounded_speed(kin, reach):
    cell = started(kin, reach)
    assert cell.request(Op.FOLLOW, stiffness=np.full(7, 2.0))["state"] == "FOLLOW"
    cell.blocked = True  # the hand holds the arm 0.1 rad away on joint 1
    cell.q = Q0 + np.array([0.1, 0, 0, 0, 0, 0, 0])
    cell.step()
    first = cell.last.q_des[0] - Q0[0]
    assert 0.0 < first < 0.01  # towards the hand, at most 0.75 x its maximum speed
    cell.run(200)
    np.testing.assert_allclose(cell.last.q_des, cell.q, atol=1e-12)
    assert cell.core.state is S.FOLLOW


# ------------------------------------------------------------------ refusals
def test_run_without_a_driver_state_is_refused(kin, reach):
    cell = Cell(kin, reach)
    for op in (Op.RUN, Op.HOLD, Op.FOLLOW):
        with pytest.raises(GeneratorError, match="refusing to start: no fresh driver state"):
            cell.request(op, name="reach")


@pytest.mark.parametrize(("kw", "match", "value", "allowed"), [
    ({"name": "nope"}, "unknown primitive 'nope'", "nope", ["reach"]),
    ({"name": "reach", "space": "polar"}, "unknown space 'polar'", "polar", ["joint", "task"]),
    ({"name": "reach", "options": {"retreat": "teleport"}}, "unknown retreat policy",
     "teleport", ["phase", "retrace"]),
    ({"name": "reach", "options": {"speed": 2}}, r"unknown RUN options \['speed'\]",
     ["speed"], ["retreat", "feedforward", "contact", "start_at"]),
    ({"name": "reach", "options": {"feedforward": 1}}, "feedforward must be true or false",
     1, [True, False]),
    ({"name": "reach", "options": {"start_at": -1.0}}, "start_at must be a robot time",
     -1.0, ">= 0"),
    ({"name": "reach", "start": np.zeros(3)}, "start has 3 values, space has 7", 3, 7),
    ({"name": "reach", "start": Q0 + 0.1}, "more than 0.05 away", pytest.approx(0.1), 0.05),
])
def test_bad_run_requests_are_refused_with_the_value(kin, reach, kw, match, value, allowed):
    cell = started(kin, reach)
    with pytest.raises(GeneratorError, match=match) as e:
        cell.request(Op.RUN, **kw)
    assert e.value.value == value and e.value.allowed == allowed
    assert cell.core.state is S.IDLE  # nothing started


def test_a_primitive_without_the_space_groups_is_refused(kin, reach):
    cell = started(kin, reach)
    t = np.linspace(0.0, 1.0, 201)
    two = fit(t, np.column_stack([t, t**2]), groups={"x": 2})
    cell.request(Op.LOAD, name="two", primitive=two.to_dict())
    with pytest.raises(GeneratorError, match="has no 'joints' group"):
        cell.request(Op.RUN, name="two")
    with pytest.raises(GeneratorError, match=r"lacks \['position', 'quaternion'\]"):
        cell.request(Op.RUN, name="two", space="task")
    with pytest.raises(DmpError, match="unknown coupling law"):
        cell.request(Op.RUN, name="reach", coupling={"law": "magic"})
    with pytest.raises(GeneratorError, match="bad FOLLOW options"):
        cell.request(Op.FOLLOW, options={"nonsense": 1})
    with pytest.raises(GeneratorError, match="hand-guidance zones"):
        cell.request(Op.FOLLOW, options={"blocking": 0.5})


# ------------------------------------------------------------------ collisions
def _collide(cell: Cell) -> None:
    cell.run(300)
    cell.blocked, cell.force = True, 20.0  # an obstacle: the arm stops, 20 N at the TCP
    cell.until(S.COLLIDED, limit=400)


def test_a_collision_retreats_along_the_phase_then_stops(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach", coupling=COLLIDE)
    _collide(cell)
    phase = cell.phase()
    cell.until(S.RETREATING, limit=2)
    cell.until(S.STOPPED, limit=1500)
    assert cell.phase() > phase
    kinds = cell.kinds()
    assert kinds.index("runner_collided") < kinds.index("runner_retreating") < kinds.index(
        "runner_stopped")
    assert dict((k, s) for k, s, _ in cell.events)["runner_collided"] is Severity.WARNING


def test_a_collision_with_retrace_backs_out_along_the_executed_path(kin, reach):
    cell = started(kin, reach)
    # the thesis's mechanism alone (no release: generator.contact, tests/generator/test_contact.py)
    cell.request(Op.RUN, name="reach", coupling={**COLLIDE, "retreat_time": None},
                 options={"retreat": "retrace", "contact": False})
    forward = []
    for _ in range(300):
        cell.step()
        forward.append(cell.last.q_des.copy())
    cell.blocked, cell.force = True, 20.0
    while cell.core.state is not S.RETREATING:
        cell.step()
        forward.append(cell.last.q_des.copy())
        assert len(forward) < 800
    back = []
    while cell.core.state is not S.STOPPED:
        cell.step()
        back.append(cell.last.q_des.copy())
        assert len(back) < 2000
    # the setpoints sent before the collision, newest first, then the start
    expected = [*forward[-2::-1], Q0]
    np.testing.assert_array_equal(np.array(back[:len(expected)]), np.array(expected))
    np.testing.assert_array_equal(cell.last.q_des, Q0)
    assert any("retracing the executed path" in m for _, _, m in cell.events)
    assert any("retrace finished" in m for _, _, m in cell.events)


# ------------------------------------------------------------------ supervisor and driver
def test_losing_the_supervisor_pauses_the_primitive_it_started(kin, reach):
    cell = started(kin, reach)
    cell.core.on_alive("supervisor", True)
    cell.request(Op.RUN, name="reach")
    cell.run(300)
    cell.core.on_alive("library", False)  # another process: no effect
    cell.core.on_alive("supervisor", False)
    cell.run(250)
    assert cell.core.state is S.PAUSED
    reply = cell.request(Op.STATUS)
    assert reply["interrupted"].startswith("supervisor lost: 'reach' paused at phase")
    assert ("supervisor_lost", Severity.ERROR) in [(k, s) for k, s, _ in cell.events]
    assert cell.core.counters["supervisor_lost_halts"] == 1
    q = cell.last.q_des.copy()
    cell.run(50)
    np.testing.assert_array_equal(cell.last.q_des, q)
    cell.core.on_alive("supervisor", True)  # a restarted supervisor resumes it
    cell.request(Op.RESUME)
    assert cell.request(Op.STATUS)["interrupted"] == ""
    cell.until(S.DONE)


def test_a_motion_not_started_by_a_supervisor_or_hand_guidance_goes_on(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")  # no supervisor token seen
    cell.core.on_alive("supervisor", True)
    cell.core.on_alive("supervisor", False)
    cell.run(100)
    assert cell.core.state is S.RUNNING
    cell.core.on_alive("supervisor", True)
    cell.request(Op.FOLLOW)
    cell.core.on_alive("supervisor", False)
    cell.run(10)
    assert cell.core.state is S.FOLLOW and "supervisor_lost" not in cell.kinds()


def test_a_driver_hold_stops_the_motion_and_adopts_the_hold(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(200)
    cell.status, cell.reason = DriverStatus.HOLD, "watchdog"
    cell.q_cmd = cell.q + 0.001
    out = cell.step()
    np.testing.assert_array_equal(out.command.q_des, cell.q_cmd)
    assert cell.core.state is S.IDLE and "driver_hold" in cell.kinds()
    assert cell.request(Op.STATUS)["message"] == "driver HOLD: watchdog"


def test_a_stale_driver_stops_the_commands_and_refuses_a_start(kin, reach):
    cell = started(kin, reach, clock=ClockMode.REALTIME)
    cell.request(Op.RUN, name="reach")
    cell.run(10)
    cell.now += 0.3  # past stale_after (0.25 s) with no state
    out = cell.step(publish=False)
    assert out.command is None and cell.core.state is S.NO_DRIVER
    assert "driver_lost" in cell.kinds() and out.status.driver_fresh is False
    with pytest.raises(GeneratorError, match="no fresh driver state"):
        cell.request(Op.RUN, name="reach")
    cell.run(2)  # a fresh state: adopted again
    assert cell.core.state is S.IDLE


def test_a_lockstep_driver_is_stale_only_after_the_lockstep_bound(kin, reach):
    cell = started(kin, reach)
    cell.now += LOCKSTEP_STALE - 0.1
    assert cell.step(publish=False).command is None and cell.core.state is S.IDLE
    cell.now += 0.2
    cell.step(publish=False)
    assert cell.core.state is S.NO_DRIVER


# ------------------------------------------------------------------ outputs
def test_telemetry_status_and_statistics_come_at_their_rates(kin, reach):
    cell = Cell(kin, reach, rss_mb=lambda: 123.0)
    cell.core.service_counters = {"bad_request": 2}
    passes = []  # (command, telemetry, status, stats) of each pass (the Outputs is reused)
    for i in range(1000):  # 1 s of robot and monotonic time
        if i == 500:
            cell.request(Op.RUN, name="reach")
        out = cell.step()
        passes.append((out.command, out.telemetry, out.status, out.stats))
    assert [c.seq for c, _, _, _ in passes] == list(range(1, 1001))
    telem = [t for _, t, _, _ in passes if t is not None]
    assert len(telem) == 100 and [t.seq for t in telem] == list(range(1, 101))
    statuses = [i for i, (_, _, st, _) in enumerate(passes) if st is not None]
    assert statuses[0] == 0 and 500 in statuses  # the first pass, and on RUN
    assert passes[500][2].state is S.RUNNING and passes[0][2].state is S.IDLE
    assert 10 <= len(statuses) <= 12  # and every 0.1 s
    stats = [s for _, _, _, s in passes if s is not None]
    assert len(stats) == 1 and isinstance(stats[0], ProcessStats)
    assert stats[0].rss_mb == 123.0 and stats[0].counters["bad_request"] == 2


def test_the_hot_loop_retains_no_memory(kin, reach):
    cell = started(kin, reach)
    cell.request(Op.RUN, name="reach")
    cell.run(2000)  # done and holding the goal
    before = sys.getallocatedblocks()
    cell.run(5000)
    assert sys.getallocatedblocks() - before < 200
