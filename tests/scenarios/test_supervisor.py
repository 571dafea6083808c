"""The supervisor over the whole system in lockstep: teach by hand, learn, run tasks, guide,
collide and retreat, joint-limit zones. Real processes, real Zenoh on loopback."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support import next_generator_status

from cdmp.apps.cell import Cell
from cdmp.errors import SimError, SupervisorError
from cdmp.protocol import Mode, Space
from cdmp.robot import iiwa14

pytestmark = pytest.mark.scenario


@pytest.fixture
def system(procs, client, tmp_path):
    lib = tmp_path / "library"
    op = Cell.attach(bus=client, record=True, ready_timeout=None)
    procs.start("pair", "pair", "sim")  # the lockstep driver and the generator, one process
    procs.start("library", "library", "serve", "--root", str(lib))
    procs.start("supervisor", "supervisor")
    op.wait_ready()
    return op


def _teach_reach(op: Cell, name="reach", offset=(0.12, 0.12, -0.08)):
    op.mode(Mode.HAND_GUIDANCE)
    way = op.path_from_here([np.array(offset) * 0.5, np.array(offset) * 0.5], [1.2, 1.2])
    demo = op.teach(name, way)
    learned = op.learn(name, name=name)
    op.mode(Mode.IDLE)
    return way, demo, learned


def test_teach_learn_run_reaches_the_demonstrated_goal(system):
    op = system
    start = np.array(op.state().tcp_pose[:3])
    way, demo, learned = _teach_reach(op)
    assert demo["samples"] > 2000 and 2.0 < demo["duration"] < 3.5
    # Table 5.3: moving the arm in hand guidance takes a few newtons at the TCP
    assert 0.5 < demo["mean_tcp_force"] < 10.0, demo
    assert learned["learn_ms"] < 200 and max(learned["rmse"]) < 0.01
    demo_end = np.array(op.state().tcp_pose[:3])
    assert np.linalg.norm(demo_end - way[-1, 1:4]) < 0.02  # the hand got the arm there
    # the goal learned: the TCP where the recording ends (the arm read after the mode change
    # may have moved on since, by as much as the wall time the learning took in robot time)
    goal = np.asarray(op.library.get("demo", "reach")["Y"], float)[-1, 7:10]
    assert np.linalg.norm(goal - way[-1, 1:4]) < 0.02
    # put the robot back where the demonstration started and run the primitive
    op.sim.reset()
    op.wait_robot(0.3)
    assert np.linalg.norm(np.array(op.state().tcp_pose[:3]) - start) < 0.01
    op.run(primitive="reach", space="task", threshold=0.005)
    op.wait_mode(Mode.AUTONOMOUS)
    op.wait_mode(Mode.IDLE, timeout=120)
    end = np.array(op.state().tcp_pose[:3])
    print(f"run end {np.linalg.norm(end - goal) * 1e3:.1f} mm from the demonstration's end; "
          f"the arm after teaching {np.linalg.norm(demo_end - goal) * 1e3:.1f} mm from it")
    assert np.linalg.norm(end - goal) < 0.01
    kinds = [e.kind for e in op.events()]
    assert "task_done" in kinds and "collision" not in kinds


def test_three_step_task_completes_in_order(system):
    op = system
    op.mode(Mode.HAND_GUIDANCE)
    for i, off in enumerate([(0.1, 0.0, -0.05), (0.0, 0.12, 0.0), (-0.05, 0.0, 0.08)]):
        op.teach(f"m{i}", op.path_from_here([off], [1.5]))
        op.learn(f"m{i}", name=f"m{i}")
    op.mode(Mode.IDLE)
    end_of_demo = np.array(op.state().tcp_pose[:3])
    op.sim.reset()
    op.wait_robot(0.3)
    task = {"name": "three", "steps": [
        {"kind": "primitive", "primitive": "m0", "space": "task", "threshold": 0.005},
        {"kind": "gripper", "action": "close"},
        {"kind": "primitive", "primitive": "m1", "space": "task", "threshold": 0.005},
        {"kind": "wait", "seconds": 0.2},
        {"kind": "primitive", "primitive": "m2", "space": "task", "threshold": 0.005},
    ]}
    op.events()
    op.run(task)
    op.wait_mode(Mode.AUTONOMOUS)
    op.wait_mode(Mode.IDLE, timeout=180)
    events = op.events()
    done = [e.message for e in events if e.kind == "step_done"]
    assert [m.split(":")[1].strip().split()[0] for m in done] == ["'m0'", "'m1'", "'m2'"]
    assert events[-1].kind in ("task_done", "mode_change")
    assert "task_done" in [e.kind for e in events]
    # each primitive started from where the previous one ended, so the chain lands at the
    # end of the last demonstration
    assert np.linalg.norm(np.array(op.state().tcp_pose[:3]) - end_of_demo) < 0.015


@pytest.mark.parametrize("policy", ["phase", "retrace"])
def test_obstacle_in_the_path_triggers_stop_and_retreat(system, policy):
    op = system
    _teach_reach(op, offset=(0.0, 0.25, 0.0))
    op.sim.reset()
    op.wait_robot(0.3)
    p = np.array(op.state().tcp_pose[:3])
    # a box across the path, halfway along, placed only clear of the arm: one through the
    # gripper is refused and not left in the scene
    with pytest.raises(SimError, match="not placed"):
        op.sim.obstacle_add("wall", shape="box", size=[0.1, 0.02, 0.15], pos=p.tolist(),
                            clearance=0.02)
    assert op.sim.obstacles() == {}
    for bad in ("far", -0.1, 5.0, True):  # refused before anything is placed (NaN: protocol)
        with pytest.raises(SimError, match="clearance must be"):
            op.sim.obstacle_add("wall", shape="box", size=[0.1, 0.02, 0.15],
                                pos=[p[0], p[1] + 0.14, p[2]], clearance=bad)
    assert op.sim.obstacles() == {}
    placed = op.sim.obstacle_add("wall", shape="box", size=[0.1, 0.02, 0.15],
                                 pos=[p[0], p[1] + 0.14, p[2]], clearance=0.02)
    assert placed["clearance"] >= 0.02, placed
    marks = op.mark()
    op.events()
    op.run(primitive="reach", space="task", retreat=policy)
    op.wait_mode(Mode.RETREAT, timeout=60)
    op.wait_mode(Mode.HOLD, timeout=60)
    states, telem = op.recorded(marks)
    force = np.array([np.linalg.norm(s.wrench_tcp[:3]) for s in states])
    t = np.array([s.robot_time for s in states])
    contact = force > 5.0
    assert contact.any(), "the robot never touched the obstacle"
    duration = float(np.sum(np.diff(t)[contact[1:]]))
    peak = float(force.max())
    # compliant: contact is short and gentle, then the robot backs off and holds
    assert peak < 60.0, f"peak contact force {peak:.1f} N"
    assert duration < 1.0, f"contact lasted {duration:.3f} s"
    y_tcp = np.array([s.tcp_pose[1] for s in states])
    assert y_tcp[-1] < y_tcp.max() - 0.01  # it retreated
    assert force[-50:].max() < 5.0  # and is free of the obstacle while holding
    kinds = [e.kind for e in op.events()]
    assert "collision" in kinds
    # the operator decides: abort
    op.abort()
    op.wait_mode(Mode.IDLE)


def test_robot_guidance_advances_only_under_force(system):
    op = system
    _teach_reach(op, offset=(0.0, 0.2, 0.0))
    op.sim.reset()
    op.wait_robot(0.3)
    p0 = np.array(op.state().tcp_pose[:3])
    op.mode(Mode.ROBOT_GUIDANCE, primitive="reach", space=Space.TASK)
    op.wait_robot(1.5)
    g = next_generator_status(op)
    assert g.phase > 0.95, f"phase advanced to {g.phase} with no operator force"
    assert np.linalg.norm(np.array(op.state().tcp_pose[:3]) - p0) < 0.01
    # the operator pushes along the path: the primitive advances
    op.sim.guide(op.path_from_here([(0.0, 0.1, 0.0)], [2.0]), max_force=15.0)
    g2 = next_generator_status(op)
    assert g2.phase < g.phase - 0.2, (g.phase, g2.phase)
    # let go: it stops advancing (saturated at zero, never reverses)
    op.wait_robot(0.3)
    ph = next_generator_status(op).phase
    op.wait_robot(1.0)
    ph2 = next_generator_status(op).phase
    assert ph2 <= ph + 1e-6 and ph - ph2 < 0.05
    op.mode(Mode.IDLE)


def test_joint_limit_zones_stop_the_arm_before_the_limit(system):
    op = system
    q = np.array(iiwa14.Q_HOME)
    q[0] = math.radians(130)  # A1 just outside the restricted zone (136 deg)
    op.sim.reset(q.tolist())
    op.wait_robot(0.3)
    c0 = dict(op.state().counters)  # the driver's counters since launch: this test's are deltas
    op.mode(Mode.HAND_GUIDANCE)
    # the operator pushes the arm round A1 towards +170 deg, hard, for 3 s
    pose = np.array(op.state().tcp_pose)
    r = np.hypot(pose[0], pose[1])
    tangent = np.array([-pose[1], pose[0], 0.0]) / r
    op.sim.wrench("tcp", wrench=[*(25.0 * tangent), 0, 0, 0], duration=3.0)
    op.wait_robot(3.2)
    states, _ = op.recorded()
    a1 = np.array([s.q[0] for s in states])
    span = iiwa14.Q_MAX[0] - iiwa14.Q_MIN[0]
    blocking_edge = iiwa14.Q_MAX[0] - 0.02 * span
    assert a1.max() > math.radians(136), "the push never reached the restricted zone"
    assert a1.max() < blocking_edge, f"A1 reached {math.degrees(a1.max()):.1f} deg"
    c = op.state().counters  # the zones, not the command guard, kept the arm off the limit
    new = {k: c.get(k, 0) - c0.get(k, 0) for k in ("rejected_joint_limit", "rejected_step")}
    assert new["rejected_joint_limit"] == 0, (new, c)
    # a VM stall's burst can cost a step rejection or two (of thousands accepted): that is not
    # what kept the arm off the limit
    assert new["rejected_step"] <= 2, (new, c)
    op.mode(Mode.IDLE)


def test_bad_requests_are_refused_with_clear_errors(system):
    op = system
    with pytest.raises(SupervisorError, match="unknown mode"):
        op.mode("DANCE")
    with pytest.raises(SupervisorError, match="resume needs HOLD"):
        op.resume()
    with pytest.raises(SupervisorError, match="no primitive named .no-such-primitive."):
        op.run(primitive="no-such-primitive")
    op.mode(Mode.HAND_GUIDANCE)
    with pytest.raises(SupervisorError, match="name"):
        op.teach_start("../etc/passwd")
    with pytest.raises(SupervisorError, match="cannot go from HAND_GUIDANCE to ROBOT_GUIDANCE"):
        op.mode(Mode.ROBOT_GUIDANCE, primitive="x")
    status = op.summary()
    assert status["mode"] in ("IDLE", "HAND_GUIDANCE")
