"""The ``retrace`` retreat policy (generator.machine, RetreatPolicy.RETRACE), GeneratorCore
stepped directly as in test_core.py: after a collision the setpoints are the executed ones in
reverse order, one per tick, for ``retreat_time`` or back to the start; no jump at the
switch; STOPPED at the end, holding still; a STOP, a HOLD or a driver hold during the retrace
ends it where it is.

No bus: a lockstep test driver applies each command exactly unless the test blocks the arm
(an obstacle); its states go through the real codec; the kinematics is the real Pinocchio
model and the primitive is learned with the generator's own ``fit``. ``contact: False``: the
thesis's mechanism alone, so the retrace replays the recorded setpoints exactly (the release
of generator.contact starts it from the recorded setpoint nearest the arm, offset by what the
release moved: tests/generator/test_contact.py).

The last tests run with the contact reaction on (its defaults): after a slow approach either
retreat still ends ``retreat_distance`` from where the contact began (the thesis's
``retreat_time`` alone backed out 1.4-2.1 mm there), smoothly, and no further back than the
path's start.
"""

from __future__ import annotations

import numpy as np
import pytest
from dmp_testdata import GROUPS

from cdmp.errors import GeneratorError
from cdmp.protocol import (
    ClockMode,
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    encode,
)
from cdmp.robot.kinematics import Kinematics
from generator import fit, make_continuous
from generator.core import GeneratorCore
from generator.retrace_path import RETREAT_SMOOTH, ExecutedPath

Q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])  # the start pose [rad]
DQ = np.array([0.25, 0.15, -0.2, 0.25, 0.1, -0.15, 0.2])  # the reach [rad]
T0 = 1.8e9  # wall clock of the first pass [s]
DT = 0.001  # the robot cycle and generator tick [s]
COLLIDE = {"law": "log", "mode": "autonomous", "force_threshold": 5.0, "b": 0.9 / 0.02**2}
RETRACE = {"retreat": "retrace", "contact": False}
Op, S = GeneratorOp, GeneratorState


@pytest.fixture(scope="module")
def kin():
    return Kinematics.from_mjcf()


@pytest.fixture(scope="module")
def reach(kin):
    """1 s from Q0 to Q0 + DQ (minimum jerk), in joints, TCP position and orientation."""
    t = np.linspace(0.0, 1.0, 1001)
    q = Q0 + np.outer(10 * t**3 - 15 * t**4 + 6 * t**5, DQ)
    poses = [kin.fk(qi) for qi in q]
    quat = make_continuous(np.array([o for _, o in poses]))
    return fit(t, np.hstack([q, np.array([p for p, _ in poses]), quat]), groups=GROUPS)


class Arm:
    """The core and a lockstep test driver that applies each command exactly; ``blocked``
    freezes the measured arm (an obstacle), ``force`` is the TCP force [N]. ``sent`` holds
    every commanded q_des, ``states`` the generator state after each pass."""

    def __init__(self, kin, reach) -> None:
        self.kin = kin
        self.core = GeneratorCore(rate_hz=1.0 / DT, kinematics=kin)
        self.seq, self.robot_time, self.now = 0, 0.0, 0.0
        self.q, self.q_cmd, self.last_seq = Q0.copy(), Q0.copy(), -1
        self.status, self.reason = DriverStatus.IDLE, ""
        self.force, self.blocked = 0.0, False
        self.sent: list[np.ndarray] = []
        self.states: list[GeneratorState] = []
        self.request(Op.LOAD, name="reach", primitive=reach.to_dict())
        self.run(3)  # adopt the driver

    def state(self) -> DriverState:
        pos, quat = self.kin.fk(self.q)
        z = np.zeros(7)
        return DriverState(
            seq=self.seq, stamp=T0 + self.now, robot_time=self.robot_time, q=self.q.copy(),
            qd=z, tau_measured=z, tau_ext=z, wrench_tcp=np.array([self.force, 0, 0, 0, 0, 0]),
            tcp_pose=np.concatenate([pos, quat]), q_cmd=self.q_cmd.copy(),
            last_command_seq=self.last_seq, status=self.status, clock=ClockMode.LOCKSTEP,
            driver="sim", counters={}, reason=self.reason)

    def step(self) -> None:
        self.core.receive(encode(self.state()), self.now)
        out = self.core.step(self.now, T0 + self.now)
        if out.command is not None:
            self.q_cmd, self.last_seq = out.command.q_des.copy(), out.command.seq
            if not self.blocked:
                self.q = self.q_cmd.copy()
            if self.status is DriverStatus.IDLE:
                self.status = DriverStatus.COMMANDING
            self.sent.append(self.q_cmd)
            self.seq += 1
            self.robot_time += DT
        self.states.append(self.core.state)
        self.now += DT

    def run(self, n: int) -> None:
        for _ in range(n):
            self.step()

    def until(self, state: GeneratorState, limit: int = 3000) -> int:
        """Step until the core is in ``state``; returns the index in ``sent`` of the first
        command sent in it."""
        for _ in range(limit):
            self.step()
            if self.core.state is state:
                return len(self.sent) - 1
        raise AssertionError(f"not {state} after {limit} passes: {self.core.state} "
                             f"({self.core.machine.message})")

    def request(self, op: GeneratorOp, **kw) -> dict:
        return self.core.handle(GeneratorControl(op=op, **kw), self.now)


def _collide_and_retrace(kin, reach, *, retreat_time: float | None, at: int = 400):
    """RUN the reach with the retrace policy, block the arm under 20 N after ``at`` ticks;
    returns (arm, index in ``sent`` of the first command of the motion, of the first
    command sent RETREATING)."""
    arm = Arm(kin, reach)
    arm.request(Op.RUN, name="reach", coupling={**COLLIDE, "retreat_time": retreat_time},
                options=RETRACE)
    first = len(arm.sent)
    arm.run(at)
    arm.blocked, arm.force = True, 20.0  # an obstacle: the arm stops, 20 N at the TCP
    switch = arm.until(S.RETREATING, limit=600)
    return arm, first, switch


def _max_step(q: list[np.ndarray]) -> float:
    return float(np.abs(np.diff(np.array(q), axis=0)).max())


def test_retrace_replays_the_executed_setpoints_newest_first_back_to_the_start(kin, reach):
    arm, first, switch = _collide_and_retrace(kin, reach, retreat_time=None)
    end = arm.until(S.STOPPED)
    forward, back = arm.sent[first:switch], arm.sent[switch + 1:end + 1]
    # one recorded setpoint per tick, newest first (the one before the switch's), then the
    # start: every executed setpoint, in reverse, none skipped, none repeated; the STOPPED
    # tick holds the start
    np.testing.assert_array_equal(np.array(back[:-1]), np.array([*forward[::-1], Q0]))
    np.testing.assert_array_equal(back[-1], Q0)
    arm.run(200)  # STOPPED holds the start, still
    assert arm.core.state is S.STOPPED
    assert all(np.array_equal(q, Q0) for q in arm.sent[end:])


@pytest.mark.parametrize("retreat_time", [0.05, 0.2])
def test_retrace_backs_out_for_retreat_time_then_stops_still(kin, reach, retreat_time):
    arm, first, switch = _collide_and_retrace(kin, reach, retreat_time=retreat_time)
    end = arm.until(S.STOPPED)
    forward, back = arm.sent[first:switch], arm.sent[switch + 1:end + 1]
    ticks = round(retreat_time / DT)
    # ``retreat_time`` of ticks, each one recorded setpoint further back (the last tick's
    # clock reaches retreat_time and stops there)
    assert ticks - 1 <= len(back) <= ticks + 1, (len(back), ticks)
    n = len(back) - 1  # the STOPPED tick holds the last one
    np.testing.assert_array_equal(np.array(back[:n]), np.array(forward[::-1][:n]))
    np.testing.assert_array_equal(back[-1], back[-2])
    arm.run(200)
    assert all(np.array_equal(q, back[-1]) for q in arm.sent[end:]), "moved after STOPPED"
    assert arm.core.state is S.STOPPED
    # it stopped part of the way back, at the setpoint retreat_time of path before the switch
    assert 0.0 < np.max(np.abs(back[-1] - Q0)) < np.max(np.abs(forward[-1] - Q0))


def test_no_jump_at_the_switch_to_the_retrace(kin, reach):
    arm, first, switch = _collide_and_retrace(kin, reach, retreat_time=0.3)
    arm.until(S.STOPPED)
    path = arm.sent[first:]
    # the retrace mirrors the forward speed, so no step is larger than the forward motion's
    # own largest (the collision only slows the phase before the switch)
    forward_step = _max_step(arm.sent[first:switch])
    assert _max_step(path) <= forward_step + 1e-12
    # and the direction reverses through the switch: the setpoint velocity one tick after
    # is the negative of the one before it
    v_before = arm.sent[switch - 1] - arm.sent[switch - 2]
    v_after = arm.sent[switch + 1] - arm.sent[switch]
    assert np.dot(v_before, v_after) < 0.0


@pytest.mark.parametrize("op", [Op.STOP, Op.HOLD])
def test_a_stop_or_hold_during_the_retrace_ends_it_where_it_is(kin, reach, op):
    arm, _, switch = _collide_and_retrace(kin, reach, retreat_time=None)
    arm.blocked, arm.force = False, 0.0  # backing out, the arm has left the obstacle
    arm.run(50)
    assert arm.core.state is S.RETREATING
    here = arm.sent[-1].copy()
    reply = arm.request(op)
    # retracing recorded setpoints has no speed to ramp down: idle at once, holding the
    # setpoint it had reached (no jump, no step back to the collision)
    assert reply["state"] == S.IDLE.value
    arm.run(200)
    assert arm.core.state is S.IDLE
    assert all(np.array_equal(q, here) for q in arm.sent[-200:])
    with pytest.raises(GeneratorError, match="no primitive is running"):
        arm.request(Op.RESUME)


def test_a_driver_hold_during_the_retrace_stops_it_and_adopts_the_hold(kin, reach):
    arm, _, _ = _collide_and_retrace(kin, reach, retreat_time=None)
    arm.run(30)
    arm.status, arm.reason = DriverStatus.HOLD, "watchdog"
    arm.q_cmd = arm.q.copy()  # the driver holds the measured (blocked) pose
    arm.step()
    assert arm.core.state is S.IDLE
    np.testing.assert_array_equal(arm.sent[-1], arm.q)
    arm.run(50)
    assert all(np.array_equal(q, arm.q) for q in arm.sent[-50:])


def test_a_motion_longer_than_the_history_retraces_its_newest_setpoints(kin, reach):
    """The executed path is a ring: a motion that outlasts ``max_history`` (here 0.15 s of a
    0.4 s run) still retraces, the newest setpoints kept, newest first, back to the oldest
    kept and no further (it used to index past the full buffer and end the process)."""
    arm = Arm(kin, reach)
    arm.core.machine._react.path = ExecutedPath(150, 7, 1.0 / DT)
    arm.request(Op.RUN, name="reach", coupling={**COLLIDE, "retreat_time": None},
                options=RETRACE)
    first = len(arm.sent)
    arm.run(400)
    arm.blocked, arm.force = True, 20.0
    switch = arm.until(S.RETREATING, limit=600)
    end = arm.until(S.STOPPED)
    forward, back = arm.sent[first:switch], arm.sent[switch + 1:end + 1]
    assert len(forward) > 150
    np.testing.assert_array_equal(np.array(back[:-1]), np.array(forward[::-1][:len(back) - 1]))
    assert 148 <= len(back) - 1 <= 150, len(back)
    arm.run(100)
    assert arm.core.state is S.STOPPED
    assert all(np.array_equal(q, back[-1]) for q in arm.sent[end:])


def test_executed_path_ring_keeps_the_newest_and_counts_from_the_start():
    rng = np.random.default_rng(8)
    path = ExecutedPath(5, 3, 1000.0)
    qs = rng.normal(size=(12, 3))
    for q in qs:
        path.record(q)
    assert (path.n, path.oldest) == (12, 7)
    for i in range(7, 12):
        np.testing.assert_array_equal(path.at(i), qs[i])
    assert 7 <= path.behind(qs[10], 0.0) <= 11
    assert path.behind(qs[11] + 100.0, 1e9) == 7  # nothing that far: the oldest kept
    path.start_retrace(path.n)
    seen = []
    while path.step_back(0.001, None):
        seen.append(path.i)
    assert seen == [11, 10, 9, 8, 7]
    path.clear()
    assert (path.n, path.oldest, path.behind(qs[0], 0.0)) == (0, 0, -1)


# ------------------------------------------- the retreat ends clear, however slow the approach
SLOW = 8.0  # tau of the slow reach: the reach takes 8 s [-]
CLEAR = 0.015  # the contact reaction's default retreat_distance [m]
GLIDE = 0.03  # the retrace's TCP speed floor these tests run with [m/s] (default 0: the
# thesis's mirrored speed, one recorded setpoint per tick)


def _slow_collision(kin, reach, retreat: str, space: str, tau: float = SLOW, **contact):
    """RUN the reach ``SLOW`` times slower (contact reaction on, retreat_time 0.3 s), block
    the arm under 20 N at 90 % of it (near the goal: slow), let it go once released; returns
    (arm, the TCP at the collision [m], index in ``sent`` of the first command after it)."""
    arm = Arm(kin, reach)
    arm.request(Op.RUN, name="reach", space=space, tau=tau,
                coupling={**COLLIDE, "retreat_time": 0.3},
                options={"retreat": retreat, "contact": {"retreat_speed": GLIDE, **contact}})
    arm.run(int(0.9 * tau / DT))
    held = kin.fk(arm.q)[0]
    arm.blocked, arm.force = True, 20.0  # an obstacle: the arm stops, 20 N at the TCP
    arm.run(2)  # the direct trigger fires (20 N over the 7.5 N limit)
    assert arm.core.machine.counters.get("releases") == 1
    arm.blocked, arm.force = False, 0.0  # released: the arm follows the command off it
    return arm, held, len(arm.sent)


@pytest.mark.parametrize(("retreat", "space"), [("retrace", "joint"), ("retrace", "task"),
                                                ("phase", "joint"), ("phase", "task")])
def test_a_slow_approach_still_retreats_the_minimum_distance_smoothly(kin, reach, retreat,
                                                                      space):
    """0.3 s of the thesis's retreat after a slow approach backs out a few mm (the old code
    ended 1-3 mm from where it was held); the retreat goes on until the commanded TCP is
    ``retreat_distance`` away, then stops with no velocity or acceleration step."""
    arm, held, after = _slow_collision(kin, reach, retreat, space)
    end = arm.until(S.STOPPED, limit=20000)
    # it ran at least retreat_time (0.3 s) after the release; the retrace was still at
    # STOPPED (judged on the ticks up to it; a phase retreat is STOPPED as its runner's
    # speed starts ramping down: the velocity and acceleration bounds below judge the ramp)
    assert end - after >= int(0.3 / DT)
    if retreat == "retrace":
        stop_v = np.abs(np.diff(np.array(arm.sent[end - 5:end + 1]), axis=0)).max() / DT
        assert stop_v < 1e-3, stop_v
    arm.run(1000)
    q = np.array(arm.sent[after:])
    assert np.linalg.norm(kin.fk(q[-1])[0] - held) >= CLEAR
    assert np.linalg.norm(kin.fk(q[-1])[0] - held) < 0.1  # ...and not much further
    # no jump: from the first 20 ms on (the release's own move onto the path comes first)
    # the setpoint's velocity and acceleration change little tick to tick [rad/s, rad/s^2]
    rel = int(0.02 / DT)
    v = np.diff(q[rel:], axis=0) / DT
    acc = np.diff(v, axis=0) / DT
    assert np.abs(v).max() < 0.2, np.abs(v).max()
    assert np.abs(acc).max() < 5.0, np.abs(acc).max()
    assert np.abs(np.diff(acc, axis=0)).max() * 1e-3 / DT < 1.0  # and the jerk is bounded


def test_the_retrace_skips_slowly_recorded_setpoints_at_the_minimum_speed(kin, reach):
    """At the minimum TCP speed, the retrace backs out several slowly recorded setpoints per
    tick; with a long retreat_time it goes no further than the path's start, where it ends at
    rest."""
    arm = Arm(kin, reach)
    arm.request(Op.RUN, name="reach", tau=SLOW, coupling={**COLLIDE, "retreat_time": None},
                options={"retreat": "retrace", "contact": {"retreat_speed": 0.05}})
    first = len(arm.sent)
    arm.run(int(0.3 * SLOW / DT))
    arm.blocked, arm.force = True, 20.0
    arm.run(2)
    arm.blocked, arm.force = False, 0.0
    switch = len(arm.sent)
    end = arm.until(S.STOPPED, limit=20000)
    forward, back = arm.sent[first:switch], arm.sent[switch:end + 1]
    near = int(np.argmax(np.abs(np.array(back) - Q0).max(axis=1) < 1e-3))  # 1 mrad from it
    assert 0 < near < 0.5 * len(forward)  # faster than one setpoint per tick
    tcp = np.array([kin.fk(q)[0] for q in back[::10]])
    speed = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / (10 * DT)
    assert speed.max() >= 0.045  # the minimum speed reached...
    np.testing.assert_allclose(back[-1], Q0, atol=1e-3)  # ...and the start, not beyond
    v = np.diff(np.array(back), axis=0) / DT
    moving = np.flatnonzero(np.abs(v).max(axis=1) > 0.0)
    # at rest there: braked, the last moving tick under 1e-5 rad/s (no stop from speed)
    assert np.abs(v[moving[-1]]).max() < 1e-5, np.abs(v[moving[-1]]).max()
    assert np.abs(np.diff(v, axis=0)).max() / DT < 5.0


def test_retreat_distance_zero_is_the_thesis_retreat_time_alone(kin, reach):
    arm, held, after = _slow_collision(kin, reach, "phase", "joint", retreat_distance=0.0)
    arm.until(S.STOPPED, limit=20000)
    assert np.linalg.norm(kin.fk(arm.sent[-1])[0] - held) < CLEAR  # a slow, short retreat


@pytest.mark.parametrize("retreat", ["phase", "retrace"])
def test_a_retreat_distance_out_of_reach_ends_at_the_path_start(kin, reach, retreat):
    """Neither retreat goes further back than where the motion started (the phase back at its
    start, the oldest executed setpoint), however far ``retreat_distance`` asks."""
    arm, held, after = _slow_collision(kin, reach, retreat, "joint", tau=1.0,
                                       retreat_distance=0.5)
    arm.until(S.STOPPED, limit=20000)
    arm.run(1000)
    q = np.array(arm.sent[after:])
    start = kin.fk(Q0)[0]
    # at the start (the phase: within its settling; the retrace: the oldest setpoint, Q0)
    tol = 1e-6 if retreat == "retrace" else 0.01
    assert np.linalg.norm(kin.fk(q[-1])[0] - start) < tol
    assert np.abs(np.diff(q[-100:], axis=0)).max() == 0.0  # and stays there


# ------------------------------------- the glide's review (issue 13 item 1): each fails before
def _glide(path: ExecutedPath, kin, v_min: float = 0.03, ticks: int = 20000,
           finish_at: int | None = None) -> np.ndarray:
    """Glide ``path`` back from its newest setpoint until it stops (``finish`` from tick
    ``finish_at`` on); returns the points, the newest setpoint first."""
    path.start_retrace(path.n)
    out, pts = np.zeros(7), [path.at(path.n - 1).copy()]
    for t in range(ticks):
        finish = finish_at is not None and t >= finish_at
        if not path.glide_back(DT, kin.jacobian(pts[-1])[:3], v_min, finish, out):
            break
        pts.append(out.copy())
    return np.array(pts)


def test_a_path_that_barely_moves_the_tcp_backs_out_no_slower_than_it_came(kin):
    """Joint 7 alone (screwing, reorienting: the TCP does not move): the glide still backs
    out at least one recorded setpoint per tick (it stopped at its second tick)."""
    path = ExecutedPath(5000, 7, 1.0 / DT)
    for k in range(3000):  # joint 7 at 0.05 rad/s for 3 s
        q = Q0.copy()
        q[6] += 0.05 * k * DT
        path.record(q)
    pts = _glide(path, kin)
    v7 = np.diff(pts[:, 6]) / DT
    assert len(pts) > 100
    assert np.all(v7[:100] <= -0.05 + 1e-9), v7[:100].max()  # never slower than mirrored
    assert np.abs(v7).max() <= 0.5 * np.deg2rad(135) + 1e-9  # half joint 7's top speed
    np.testing.assert_allclose(pts[-1], Q0, atol=1e-6)  # back to its start, at rest
    assert abs(v7[-1]) < 1e-5


def _slow_line(kin, n: int = 6000) -> ExecutedPath:
    """A slow reach (Q0 + DQ in 6 s at constant joint speed) in a ring of 2 s: the glide
    ends at the ring's oldest setpoint, far from the path's start."""
    path = ExecutedPath(2000, 7, 1.0 / DT)
    for k in range(n):
        path.record(Q0 + DQ * k / n)
    return path


def test_the_glide_brakes_continuously_onto_the_oldest_setpoint(kin):
    """No chattering target near the oldest setpoint (the acceleration's sign flipped tick
    after tick as a braking switch flipped), and it arrives there at rest."""
    path = _slow_line(kin)
    pts = _glide(path, kin)
    v = np.diff(pts, axis=0) / DT
    acc = np.diff(v, axis=0) / DT
    speed = np.linalg.norm(v, axis=1)
    np.testing.assert_allclose(pts[-1], path.at(path.oldest), atol=1e-6)
    # braking: the speed falls monotonically once it has started falling (no re-acceleration)
    peak = int(np.argmax(speed))
    assert np.all(np.diff(speed[peak:]) <= 1e-12), np.diff(speed[peak:]).max()
    assert np.abs(acc).max() < 1.0
    assert speed[-1] < 1e-5


def test_the_glide_stops_without_a_velocity_step(kin):
    """Braked to a stop (``finish``): the last tick that moved moved under 1e-5 rad/s (the
    old snap set up to 1e-4 m/s to 0; the snap is at 1e-6 m/s and 1e-6 rad/s a joint)."""
    pts = _glide(_slow_line(kin), kin, finish_at=100)
    v = np.abs(np.diff(pts, axis=0)).max(axis=1) / DT
    assert len(pts) > 150 and v[:100].min() > 1e-3  # it was moving when told to finish
    assert v[-1] < 1e-5, v[-1]


def test_at_the_mirrored_speed_the_glide_brakes_through_its_braking_path(kin):
    """No floor (``retreat_speed`` 0, the default): one recorded setpoint per tick until told
    to finish, then a smooth stop 2 tau of path further back (critically damped from r = 1:
    the path the reaction's braking anticipates). The glide's first segment, from a point
    between two setpoints, weighed as a whole tick stopped it dead within two ticks of the
    finish, 0.1 s of path short of where retreat_time ends."""
    path = _slow_line(kin)
    finish_at = 300
    pts = _glide(path, kin, v_min=0.0, finish_at=finish_at)
    newest = path.at(path.n - 1)
    step = DQ / 6000
    backed = (newest - pts) @ step / (step @ step)  # recorded ticks back along the line
    np.testing.assert_allclose(backed[:finish_at + 1], np.arange(finish_at + 1), atol=1e-9)
    braking = backed[-1] - finish_at
    tau = RETREAT_SMOOTH / DT
    assert abs(braking - 2 * tau) < 2.0, braking
    v = np.abs(np.diff(pts, axis=0)).max(axis=1) / DT
    assert v[-1] < 1e-5, v[-1]


def test_end_retrace_stops_the_glide_where_it_is(kin):
    """A second contact (end_retrace) between two setpoints: the glide ends, no step to the
    oldest setpoint (it jumped 0.047 rad)."""
    path = ExecutedPath(1000, 7, 1.0 / DT)
    for k in range(800):
        path.record(Q0 + DQ * 0.2 * k / 800)
    path.start_retrace(path.n)
    out, jac = np.zeros(7), kin.jacobian(Q0)[:3]
    for _ in range(50):
        assert path.glide_back(DT, jac, 0.03, False, out)
    here = out.copy()
    path.end_retrace()
    assert not path.glide_back(DT, jac, 0.03, False, out)
    np.testing.assert_array_equal(out, here)


def test_once_the_retrace_has_stopped_a_tick_asks_no_kinematics(kin, reach):
    """STOPPED after the retrace: no FK, no Jacobian per tick any more (51 us a tick)."""
    calls = []

    class Counted(Kinematics):
        def fk(self, q, frame=None):
            calls.append("fk")
            return super().fk(q, frame)

        def jacobian(self, q, frame=None):
            calls.append("jacobian")
            return super().jacobian(q, frame)

    counted = Counted(kin.model)
    arm, _, _ = _slow_collision(kin, reach, "retrace", "joint")
    arm.until(S.STOPPED, limit=20000)
    react = arm.core.machine._react
    react._kin = lambda: counted
    q = arm.sent[-1].copy()
    for _ in range(100):
        assert not react.step_retrace(DT, q)
    assert calls == []
    np.testing.assert_array_equal(q, arm.sent[-1])


@pytest.mark.parametrize("op", [Op.STOP, Op.HOLD])
def test_a_stop_or_hold_during_the_glide_brakes_then_idles(kin, reach, op):
    """With the contact reaction the retrace moves at ~30 mm/s: a STOP or HOLD brakes it
    through its filter (it stopped from speed in one tick, 43 rad/s^2), then goes idle."""
    arm, _, _ = _slow_collision(kin, reach, "retrace", "joint")
    arm.run(250)
    assert arm.core.state is S.RETREATING
    i0 = len(arm.sent)
    speed = np.abs(arm.sent[-1] - arm.sent[-2]).max() / DT
    assert speed > 0.01
    arm.request(op)
    arm.run(2000)
    assert arm.core.state is S.IDLE
    q = np.array(arm.sent[i0 - 20:])
    v = np.diff(q, axis=0) / DT
    assert np.abs(np.diff(v, axis=0)).max() / DT < 1.0  # [rad/s^2]
    assert np.abs(v[-100:]).max() == 0.0  # still at the end


def test_a_steady_force_bias_does_not_pin_the_contact_onset(kin, reach):
    """A force over 0.3 x the threshold all along (a sensor bias, 3 N of a 5 N threshold):
    the onset would be the motion's first tick, the distance met at once (1.4 mm); the
    retreat counts from the TCP at the collision instead."""
    arm = Arm(kin, reach)
    arm.request(Op.RUN, name="reach", tau=SLOW, coupling={**COLLIDE, "retreat_time": 0.3},
                options={"retreat": "retrace", "contact": True})
    arm.force = 3.0
    arm.run(int(0.9 * SLOW / DT))
    held = kin.fk(arm.q)[0]
    arm.blocked, arm.force = True, 20.0
    arm.run(2)
    assert arm.core.machine.counters.get("releases") == 1
    arm.blocked, arm.force = False, 3.0
    arm.until(S.STOPPED, limit=20000)
    assert np.linalg.norm(kin.fk(arm.sent[-1])[0] - held) >= CLEAR
