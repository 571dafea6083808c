"""The 1 kHz loop end to end: a lockstep sim driver and the generator as real processes (two,
or one: ``cdmp pair``) run joint-space and task-space primitives to their goals, smoothly,
with pause and resume."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from support import latest_state, request_ok, wait_for

from cdmp.protocol import (
    ClockMode,
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    decode,
)
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics
from generator import fit

pytestmark = pytest.mark.scenario

DT = 0.001
SWING = np.array([0.35, -0.25, -0.3, 0.35, 0.3, 0.3, 0.4])  # keeps the TCP above the table


class StateLog:
    """Every DriverState (callback stores the payload; decoding happens in the test)."""

    def __init__(self, bus) -> None:
        self.payloads: list[bytes] = []
        self.lock = threading.Lock()
        bus.subscribe(bus.keys.driver_state, self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.payloads.append(sample.payload.to_bytes())

    def states(self, since: int = 0) -> list[DriverState]:
        with self.lock:
            chunk = self.payloads[since:]
        return [decode(p, DriverState) for p in chunk]

    def mark(self) -> int:
        with self.lock:
            return len(self.payloads)


def _gen_status(sub) -> GeneratorStatus | None:
    p = sub.peek()
    return None if p is None else decode(p, GeneratorStatus)


@pytest.fixture(params=["processes", "pair"])
def loop(request, procs, client):
    """A lockstep driver and the generator as two processes, or as one (``cdmp pair``)."""
    states = client.latest(client.keys.driver_state)
    gen = client.latest(client.keys.generator_status)
    log = StateLog(client)
    if request.param == "pair":
        procs.start("pair", "pair", "sim")
    else:
        procs.start("driver", "driver", "sim", "--lockstep")
        procs.start("generator", "generator")
    s0 = wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
                  and s, 60, "the lockstep loop to run")
    return client, states, gen, log, s0


def _max_setpoint_step(states: list[DriverState]) -> np.ndarray:
    """Largest per-cycle change of the applied setpoint, per joint [rad]."""
    q_cmd = np.array([s.q_cmd for s in states])
    t = np.array([s.robot_time for s in states])
    keep = np.r_[True, np.diff(t) > 0]
    return np.max(np.abs(np.diff(q_cmd[keep], axis=0)), axis=0)


def test_joint_space_primitive_reaches_goal_smoothly_with_pause_and_resume(loop):
    client, states, gen, log, s0 = loop
    q0 = np.array(s0.q_cmd)
    t = np.linspace(0.0, 2.5, 2501)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.5)
    prim = fit(t, q0 + s[:, None] * SWING, n_kernels=40, groups={"joints": 7})
    key = client.keys.generator_control
    request_ok(client, key, GeneratorControl(op=GeneratorOp.LOAD, name="swing",
                                             primitive=prim.to_dict()))
    mark = log.mark()
    request_ok(client, key, GeneratorControl(op=GeneratorOp.RUN, name="swing"))
    t_run = latest_state(states).robot_time
    wait_for(lambda: latest_state(states).robot_time > t_run + 1.0, 30, "1 s of motion")
    request_ok(client, key, GeneratorControl(op=GeneratorOp.PAUSE))
    wait_for(lambda: (g := _gen_status(gen)) and g.state is GeneratorState.PAUSED, 10, "PAUSED")
    paused_at = latest_state(states).robot_time
    wait_for(lambda: latest_state(states).robot_time > paused_at + 0.5, 30, "0.5 s paused")
    request_ok(client, key, GeneratorControl(op=GeneratorOp.RESUME))
    wait_for(lambda: (g := _gen_status(gen)) and g.state is GeneratorState.DONE, 60,
             "the primitive to finish", show=lambda: _gen_status(gen))
    t_done = latest_state(states).robot_time
    wait_for(lambda: latest_state(states).robot_time > t_done + 0.5, 30, "settling")
    run = [s for s in log.states(mark) if s.robot_time >= t_run]
    final = run[-1]
    goal = q0 + SWING
    assert np.max(np.abs(np.array(final.q) - goal)) < 5e-3  # reached within 5 mrad
    # tracking: the measured joints stay close to the applied setpoint
    err = max(np.max(np.abs(np.array(s.q) - np.array(s.q_cmd))) for s in run)
    assert err < 0.05, f"tracking error {err:.4f} rad"
    # no jump at start, pause or resume: per-cycle setpoint steps far below the guard's limit
    step = _max_setpoint_step(run)
    assert np.all(step < iiwa14.QD_MAX * DT), step / DT
    assert final.counters.get("rejected", 0) == 0
    # the pause really held the setpoint still for a while
    held = [s for s in run if paused_at + 0.25 < s.robot_time < paused_at + 0.45]  # ramp 0.2 s
    assert held and _max_setpoint_step(held).max() < 1e-6


def test_task_space_primitive_goes_through_ik_to_its_goal(loop):
    client, states, gen, log, s0 = loop
    kin = Kinematics.from_mjcf()
    p0, quat0 = kin.fk(np.array(s0.q_cmd))
    t = np.linspace(0.0, 3.0, 3001)
    s = (0.5 - 0.5 * np.cos(np.pi * t / 3.0))[:, None]
    offset = np.array([-0.12, 0.15, 0.08])
    pos = p0 + s * offset + np.sin(np.pi * t / 3.0)[:, None] * np.array([0.0, 0.0, 0.04])
    y = np.hstack([pos, np.repeat(quat0[None], t.size, axis=0)])
    prim = fit(t, y, n_kernels=40, groups={"position": 3, "quaternion": "quaternion"})
    key = client.keys.generator_control
    request_ok(client, key, GeneratorControl(op=GeneratorOp.LOAD, name="lift",
                                             primitive=prim.to_dict()))
    mark = log.mark()
    request_ok(client, key, GeneratorControl(op=GeneratorOp.RUN, name="lift", space="task"))
    wait_for(lambda: (g := _gen_status(gen)) and g.state is GeneratorState.DONE, 60,
             "the task-space primitive to finish", show=lambda: _gen_status(gen))
    t_done = latest_state(states).robot_time
    wait_for(lambda: latest_state(states).robot_time > t_done + 0.5, 30, "settling")
    run = log.states(mark)
    final = run[-1]
    goal = p0 + offset
    assert np.linalg.norm(np.array(final.tcp_pose[:3]) - goal) < 5e-3
    # orientation kept: angle between the measured and the demonstrated quaternion
    dot = abs(float(np.dot(final.tcp_pose[3:], quat0)))
    assert 2 * np.arccos(min(dot, 1.0)) < 0.02
    assert np.all(_max_setpoint_step(run) < iiwa14.QD_MAX * DT)
    assert final.counters.get("rejected", 0) == 0


def test_generator_refuses_to_start_without_a_driver(procs, client):
    procs.start("generator", "generator")
    from support import request_until_up

    reply = request_until_up(client, client.keys.generator_control,
                             GeneratorControl(op=GeneratorOp.HOLD))
    assert not reply.ok and "no fresh driver state" in reply.error
    reply = client.request(client.keys.generator_control, GeneratorControl(
        op=GeneratorOp.RUN, name="nothing"))
    assert not reply.ok
    time.sleep(0.2)
    assert procs.procs["generator"].poll() is None


def test_a_4_ms_driver_cycle_holds_each_command_over_four_physics_steps(procs, client):
    """``--cycle-ms 4``: one command and one state per 4 ms of 1 ms physics (as an FRI sample
    time of 4 ms); the generator integrates the driver's cycle and the primitive still ends at
    its goal without a rejected command or a jump."""
    run, _ = _swing(procs, client, (("driver", "sim", "--lockstep", "--cycle-ms", "4"),
                                    ("generator",)))
    steps = np.diff([s.robot_time for s in run])
    steps = steps[steps > 0]
    assert np.allclose(steps, 0.004, atol=1e-9), np.unique(np.round(steps, 6))
    final = run[-1]
    assert np.max(np.abs(np.array(final.q) - (np.array(run[0].q_cmd) + SWING))) < 5e-3
    assert np.all(_max_setpoint_step(run) < iiwa14.QD_MAX * 0.004)
    assert final.counters.get("rejected", 0) == 0


# ------------------------------------------------------------ cdmp pair
def _swing(procs, client, start: tuple[tuple[str, ...], ...]) -> tuple[list[DriverState], int]:
    """Start ``start``'s processes, run one 1.5 s joint-space swing to its end (and 0.3 s
    more), stop them; every state from the RUN on, and the index of the first whose setpoint
    moved."""
    states = client.latest(client.keys.driver_state)
    gen = client.latest(client.keys.generator_status)
    log = StateLog(client)
    for argv in start:
        procs.start(argv[0], *argv)
    s0 = wait_for(lambda: (s := latest_state(states)) and s.status is DriverStatus.COMMANDING
                  and s, 60, "the lockstep loop to run")
    q0 = np.array(s0.q_cmd)
    t = np.linspace(0.0, 1.5, 1501)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 1.5)
    prim = fit(t, q0 + s[:, None] * SWING, n_kernels=30, groups={"joints": 7})
    key = client.keys.generator_control
    request_ok(client, key, GeneratorControl(op=GeneratorOp.LOAD, name="swing",
                                             primitive=prim.to_dict()))
    mark = log.mark()
    request_ok(client, key, GeneratorControl(op=GeneratorOp.RUN, name="swing"))
    wait_for(lambda: (g := _gen_status(gen)) and g.state is GeneratorState.DONE, 60,
             "the primitive to finish", show=lambda: _gen_status(gen))
    t_done = latest_state(states).robot_time
    wait_for(lambda: latest_state(states).robot_time > t_done + 0.3, 30, "settling")
    procs.stop_all()
    run = log.states(mark)
    q_cmd = np.array([r.q_cmd for r in run])
    first = int(np.argmax(np.any(np.abs(q_cmd - q_cmd[0]) > 1e-9, axis=1)))
    assert first > 0, "the setpoint never moved"
    return run, first


def test_a_pair_moves_the_robot_as_the_two_processes_do(procs, client):
    """The same primitive on the same lockstep robot: the joints of the two processes and of
    the pair agree cycle for cycle from the first moving setpoint (the code is the same; only
    the way the bytes go differs), and the pair's motion is the primitive's (it ends at its
    goal), so a pair that did something else could not pass."""
    # a lockstep driver's heartbeat re-sends its state after 50 ms of wall time without a
    # command, and a loaded machine can make the two processes' generator that late: one
    # cycle more of the same command (a legitimate lockstep recovery, not the code under test)
    # shifts the rest of the run by a cycle. On loopback nothing is lost: 5 s keeps it off.
    two, i = _swing(procs, client, (("driver", "sim", "--lockstep", "--heartbeat", "5"),
                                    ("generator",)))
    one, j = _swing(procs, client, (("pair", "sim", "--heartbeat", "5"),))
    # matched by robot cycle from the first moving setpoint (the lockstep states block rather
    # than drop for a watcher that falls behind, but a match by cycle does not rely on it)
    runs = [{r.seq - run[k].seq: r for r in run[k:]} for run, k in ((two, i), (one, j))]
    common = sorted(set(runs[0]) & set(runs[1]) & set(range(1800)))
    assert len(common) > 1500, (len(two), len(one), len(common))
    q_two, cmd_two, q_one, cmd_one = (np.array([getattr(runs[m][c], k) for c in common])
                                      for m in (0, 1) for k in ("q", "q_cmd"))
    n = len(common)
    assert np.max(np.abs(cmd_one[:n] - cmd_two[:n])) < 1e-6
    assert np.max(np.abs(q_one[:n] - q_two[:n])) < 1e-6
    assert np.max(np.abs(q_one[-1] - q_one[0] - SWING)) < 5e-3


def test_a_pair_announces_both_roles_and_they_end_together(procs, client):
    states = client.latest(client.keys.driver_state_slow)
    procs.start("pair", "pair", "sim")
    wait_for(lambda: {"driver", "generator"} <= client.alive_processes(), 60,
             "both roles' liveliness tokens")
    s = wait_for(lambda: latest_state(states), 30, "a state")
    assert s.clock is ClockMode.LOCKSTEP
    # the generator's control surface answers (it refuses a primitive it does not have)
    reply = client.request(client.keys.generator_control,
                           GeneratorControl(op=GeneratorOp.RUN, name="nothing"))
    assert not reply.ok and "nothing" in reply.error
    procs.kill("pair")
    wait_for(lambda: not ({"driver", "generator"} & client.alive_processes()), 30,
             "both tokens gone")


def test_pair_refuses_the_fri_driver(procs):
    p = procs.start("pair", "pair", "fri")
    assert p.wait(60) != 0
    assert "cdmp pair runs the sim driver in lockstep" in procs.log("pair")
