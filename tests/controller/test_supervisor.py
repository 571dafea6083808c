"""The supervisor core stepped without a bus: modes, teaching, tasks, collisions, faults.

Each test drives :class:`controller.core.SupervisorCore` through the bench of conftest.py:
the test is the generator (it answers each request and publishes statuses), the library is the
real service on a temporary store.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from supervisor_bench import Bench, store_primitive, swing_states

from cdmp.errors import CdmpError, SupervisorError
from cdmp.protocol import (
    CanonicalMode,
    ClockMode,
    DriverStatus,
    GeneratorOp,
    GeneratorState,
    Law,
    Mode,
    Space,
)
from cdmp.protocol.checks import START_AHEAD_MAX
from controller.modes import ALLOWED
from controller.policy import AUTONOMOUS_STIFFNESS
from controller.ports import Reply, RequestTimeout, Target

S = GeneratorState


@pytest.fixture
def prim(bench, swing_demo) -> str:
    store_primitive(bench, "swing", swing_demo)
    return "swing"


def _refused(bench: Bench, op: str, match: str, **args) -> CdmpError:
    rid = bench.ask(op, **args)
    with pytest.raises(CdmpError, match=match) as info:
        bench.result(rid)
    return info.value


def _start_primitive_task(bench: Bench, steps: list[dict], name: str = "t") -> int:
    rid = bench.ask("run", task_body={"name": name, "steps": steps})
    while rid not in bench.replies:
        bench.answer()
    return rid


# ------------------------------------------------------------------------------ modes


def test_hand_guidance_follows_with_the_free_impedance_and_idle_holds(bench):
    rid = bench.ask("mode", mode="HAND_GUIDANCE")
    assert bench.mode == "IDLE"  # nothing changes before the generator took FOLLOW
    req = bench.answer(GeneratorOp.FOLLOW)
    np.testing.assert_allclose(req.message.stiffness, bench.core.policy.hand_stiffness)
    assert bench.result(rid)["mode"] == "HAND_GUIDANCE"
    rid = bench.ask("mode", mode="HAND_GUIDANCE")
    assert bench.result(rid)["mode"] == "HAND_GUIDANCE"  # already there: no request
    assert bench.outstanding == []
    rid = bench.ask("mode", mode="IDLE")
    req = bench.answer(GeneratorOp.HOLD)
    np.testing.assert_allclose(req.message.stiffness, AUTONOMOUS_STIFFNESS)
    assert bench.result(rid)["mode"] == "IDLE"
    assert bench.call("mode", mode="HOLD")["mode"] == "HOLD"
    assert bench.call("mode", mode="IDLE")["mode"] == "IDLE"
    changes = [e.data for e in bench.events if e.kind == "mode_change"]
    assert changes == [{"from": "IDLE", "to": "HAND_GUIDANCE"},
                       {"from": "HAND_GUIDANCE", "to": "IDLE"}, {"from": "IDLE", "to": "HOLD"},
                       {"from": "HOLD", "to": "IDLE"}]


def test_robot_guidance_loads_and_runs_with_the_guidance_coupling(bench, prim):
    rid = bench.ask("mode", mode="ROBOT_GUIDANCE", primitive=prim, space="joint",
                    force_threshold=3.5)
    load = bench.answer(GeneratorOp.LOAD)
    assert load.message.name == prim and "meta" not in load.message.primitive
    run = bench.answer(GeneratorOp.RUN)
    c = run.message.coupling
    assert (c["law"], c["mode"], c["force_threshold"], c["dofs"]) == (
        Law.LOG, CanonicalMode.GUIDANCE, 3.5, ["joints"])
    np.testing.assert_allclose(run.message.stiffness, [150.0] + [75.0] * 6)
    assert bench.result(rid)["mode"] == "ROBOT_GUIDANCE"
    bench.status(S.DONE, primitive=prim)
    assert bench.core.message == "robot guidance: primitive finished"
    # loaded once: a second guidance run needs no LOAD
    bench.call("mode", mode="IDLE")
    bench.ask("mode", mode="ROBOT_GUIDANCE", primitive=prim)
    assert bench.request().message.op is GeneratorOp.RUN
    assert bench.request().message.space == Space.TASK


@pytest.mark.parametrize("args, match", [
    ({"mode": "DANCE"}, "unknown mode 'DANCE'"),
    ({"mode": None}, "unknown mode None"),
    ({"mode": "FAULT"}, "FAULT is not entered by request"),
    ({"mode": "RETREAT"}, "RETREAT is not entered by request"),
    ({"mode": "AUTONOMOUS"}, "AUTONOMOUS is not entered by request"),
    ({"mode": "ROBOT_GUIDANCE"}, "ROBOT_GUIDANCE needs a primitive"),
    ({"mode": "ROBOT_GUIDANCE", "primitive": "x", "space": "cartesian"}, "unknown space"),
])
def test_mode_requests_refused_from_idle(bench, args, match):
    err = _refused(bench, "mode", match, **args)
    assert bench.mode == "IDLE" and bench.outstanding == []
    if "unknown mode" in match:
        assert err.allowed == [m.value for m in Mode]


def test_transitions_the_table_refuses_name_the_allowed_ones(bench):
    bench.call("mode", mode="HAND_GUIDANCE")
    err = _refused(bench, "mode", "cannot go from HAND_GUIDANCE to ROBOT_GUIDANCE",
                   mode="ROBOT_GUIDANCE", primitive="x")
    assert err.allowed == ["FAULT", "HOLD", "IDLE"]
    _refused(bench, "run", "run needs IDLE or HOLD, mode is HAND_GUIDANCE", primitive="x")
    _refused(bench, "pause", "pause needs AUTONOMOUS mode")
    _refused(bench, "resume", "resume needs HOLD with a task step")
    _refused(bench, "skip", "skip needs HOLD with a task step")
    _refused(bench, "goal", "goal change needs a running primitive", goal=[0.1, 0.2, 0.3])
    _refused(bench, "ack", "no fault to acknowledge")
    err = _refused(bench, "fly", "unknown operation 'fly'")
    assert "status" in err.allowed
    assert bench.mode == "HAND_GUIDANCE"


def _reach(bench: Bench, mode: str, prim: str) -> None:
    if mode in ("HAND_GUIDANCE", "HOLD"):
        bench.call("mode", mode=mode)
    elif mode == "ROBOT_GUIDANCE":
        bench.call("mode", mode=mode, primitive=prim)
    elif mode in ("AUTONOMOUS", "RETREAT"):
        _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim}])
        if mode == "RETREAT":
            bench.status(S.COLLIDED, primitive=prim)
    assert bench.mode == mode


REQUESTABLE = ("IDLE", "HAND_GUIDANCE", "ROBOT_GUIDANCE", "HOLD")


@pytest.mark.parametrize("old", ["IDLE", "HAND_GUIDANCE", "ROBOT_GUIDANCE", "HOLD",
                                 "AUTONOMOUS", "RETREAT"])
@pytest.mark.parametrize("new", REQUESTABLE)
def test_every_requested_transition_is_made_or_refused_by_the_table(bench, prim, old, new):
    _reach(bench, old, prim)
    sent = len(bench.sent)
    args = {"primitive": prim} if new == "ROBOT_GUIDANCE" else {}
    if new == old and new != "ROBOT_GUIDANCE":
        assert bench.call("mode", mode=new)["mode"] == old
        assert len(bench.sent) == sent  # already there: nothing asked of the generator
    elif Mode(new) in ALLOWED[Mode(old)]:
        assert bench.call("mode", mode=new, **args)["mode"] == new
        assert bench.generator_ops()[-1] is {
            "IDLE": GeneratorOp.HOLD, "HOLD": GeneratorOp.HOLD,
            "HAND_GUIDANCE": GeneratorOp.FOLLOW, "ROBOT_GUIDANCE": GeneratorOp.RUN}[new]
    else:
        err = _refused(bench, "mode", f"cannot go from {old} to {new}", mode=new, **args)
        assert err.allowed == sorted([m.value for m in ALLOWED[Mode(old)]] + ["FAULT"])
        assert bench.mode == old and len(bench.sent) == sent


def test_a_refused_mode_request_changes_nothing_and_is_no_fault(bench):
    rid = bench.ask("mode", mode="HAND_GUIDANCE")
    bench.answer(GeneratorOp.FOLLOW, ok=False, error="zones: unknown joint 9")
    with pytest.raises(SupervisorError, match="generator refused FOLLOW: zones: unknown joint 9"):
        bench.result(rid)
    assert bench.mode == "IDLE" and bench.core.fault == ""


def test_no_fresh_driver_state_is_retried_after_a_wait_then_refused(bench):
    rid = bench.ask("mode", mode="HOLD")
    for attempt in range(4):
        bench.answer(GeneratorOp.HOLD, ok=False, error="refusing to start: no fresh driver state")
        if attempt < 3:
            assert bench.outstanding == []  # waiting 0.2 s on the supervisor's clock
            bench.run_for(0.1)
            assert bench.outstanding == []
            bench.run_for(0.11)
    with pytest.raises(SupervisorError, match="generator refused HOLD: refusing to start"):
        bench.result(rid)
    assert bench.generator_ops().count(GeneratorOp.HOLD) == 4
    # and a retry that succeeds
    rid = bench.ask("mode", mode="HOLD")
    bench.answer(GeneratorOp.HOLD, ok=False, error="no fresh driver state")
    bench.run_for(0.21)
    bench.answer(GeneratorOp.HOLD)
    assert bench.result(rid)["mode"] == "HOLD"


def test_requests_queue_behind_the_operation_in_progress(bench):
    first = bench.ask("mode", mode="HAND_GUIDANCE")
    second = bench.ask("status")
    assert second not in bench.replies  # answered in order, after the first
    bench.answer(GeneratorOp.FOLLOW)
    assert bench.result(first)["mode"] == "HAND_GUIDANCE"
    assert bench.result(second)["mode"] == "HAND_GUIDANCE"


def test_an_abandoned_request_queued_behind_a_long_job_never_runs(bench):
    first = bench.ask("mode", mode="HAND_GUIDANCE")  # its FOLLOW is answered late
    given_up = bench.ask("mode", mode="IDLE", within=2.0)  # its submitter waits 2 s
    patient = bench.ask("status", within=30.0)
    bench.run_for(2.0)
    with pytest.raises(SupervisorError, match="mode expired after 2 s: not run"):
        bench.result(given_up)  # refused at its deadline, while the job still runs
    assert first not in bench.replies and patient not in bench.replies
    bench.answer(GeneratorOp.FOLLOW)
    assert bench.result(patient)["mode"] == bench.result(first)["mode"] == "HAND_GUIDANCE"
    bench.run_for(1.0)
    assert bench.generator_ops() == [GeneratorOp.STATUS, GeneratorOp.FOLLOW]  # no HOLD
    assert bench.mode == "HAND_GUIDANCE" and bench.core.counters["operator_expired"] == 1


# ------------------------------------------------------------------------------ teaching


def test_teach_records_a_demonstration_and_learn_makes_a_primitive(bench, kinematics):
    _refused(bench, "teach", "teach start needs HAND_GUIDANCE mode", action="start")
    bench.call("mode", mode="HAND_GUIDANCE")
    _refused(bench, "teach", "not recording", action="stop")
    _refused(bench, "teach", "teach action must be start or stop, got 'begin'", action="begin")
    _refused(bench, "teach", "name", action="start", name="../etc/passwd")
    assert bench.call("teach", action="start", name="reach", label="pick") == {
        "recording": "reach"}
    assert bench.core.recording
    _refused(bench, "teach", "already recording 'reach'", action="start")
    states = swing_states(kinematics)
    for i in range(0, len(states), 50):
        bench.step(recorded=states[i:i + 50])
    assert bench.core.summary()["recorded_samples"] == len(states)
    out = bench.call("teach", action="stop")
    assert not bench.core.recording
    # the still ends (under 1 mm from the first / last pose) are trimmed off
    assert out["demo"] == "reach" and 1.6 < out["duration"] < 2.0
    assert out["mean_tcp_force"] == pytest.approx(3.0, abs=0.05)
    stored = bench.library_get("demo", "reach")
    assert stored["info"]["label"] == "pick"
    assert np.asarray(stored["body"]["Y"]).shape == (out["samples"], 14)
    _refused(bench, "learn", "learn needs a demo name")
    _refused(bench, "learn", "library get demo/nope", demo="nope")
    rep = bench.call("learn", demo="reach", name="reach-p", n_kernels=30, label="pick")
    assert rep["primitive"] == "reach-p" and rep["n_kernels"] == 30
    assert max(rep["rmse"]) < 1e-3  # [rad] and [m]
    body = bench.library_get("primitive", "reach-p")
    assert body["body"]["meta"]["demo"] == "reach"
    assert [e.kind for e in bench.events][-1] == "learned"


def test_a_fault_stops_the_recording(bench):
    bench.call("mode", mode="HAND_GUIDANCE")
    bench.call("teach", action="start", name="d")
    bench.step(alive=[("generator", False)])
    assert bench.mode == "FAULT" and not bench.core.recording


# ------------------------------------------------------------------------------ tasks


def test_a_task_runs_step_by_step_on_the_generators_statuses(bench, prim):
    steps = [{"kind": "gripper", "action": "open"},
             {"kind": "primitive", "primitive": prim, "space": "task",
              "goal": [0.55, 0.1, 0.3], "threshold": 0.004, "timeout": 10.0, "tau": 2.0},
             {"kind": "wait", "seconds": 0.3}]
    rid = bench.ask("run", task_body={"name": "pick", "steps": steps})
    bench.answer(GeneratorOp.LOAD)  # every primitive loaded before the task starts
    assert bench.mode == "AUTONOMOUS"
    grip = bench.answer(target=Target.GRIPPER, data={"opening": 1.0})
    assert grip.message.args == {"action": "open"}
    assert bench.result(rid)["step"] == 0
    assert bench.outstanding == []
    bench.run_for(0.45)
    assert bench.outstanding == []  # the gripper settles 0.5 s of robot time
    bench.run_for(0.06)
    run = bench.answer(GeneratorOp.RUN)
    m = run.message
    assert (m.name, m.space, m.tau, m.options) == (prim, Space.TASK, 2.0, {"retreat": "phase"})
    np.testing.assert_allclose(m.goal[:3], [0.55, 0.1, 0.3])
    assert m.goal.size == 7 and np.linalg.norm(m.goal[3:]) == pytest.approx(1.0)
    c = m.coupling
    assert (c["law"], c["mode"], c["dofs"], c["force_threshold"]) == (
        Law.LOG, CanonicalMode.AUTONOMOUS, ["position"], 5.0)
    assert c["b"] == pytest.approx(0.9 / 0.02**2)
    np.testing.assert_allclose(m.stiffness, AUTONOMOUS_STIFFNESS)
    assert bench.core.summary()["step"] == 1
    # a status stamped before the RUN was taken is no news about this run
    bench.status(S.DONE, primitive=prim, phase=0.0, goal_distance=0.0, age=1.0)
    assert bench.core.summary()["step"] == 1
    bench.status(S.RUNNING, primitive=prim, phase=0.5, goal_distance=0.2)
    bench.status(S.RUNNING, primitive=prim, phase=0.05, goal_distance=0.01)  # not close enough
    assert bench.core.summary()["step"] == 1
    bench.status(S.RUNNING, primitive=prim, phase=0.05, goal_distance=0.003)
    assert bench.core.summary()["step"] == 2 and "step_done" in bench.kinds()
    bench.run_for(0.25)
    assert bench.mode == "AUTONOMOUS"
    bench.run_for(0.06)
    bench.answer(GeneratorOp.HOLD)  # the task's end holds the setpoint
    assert bench.mode == "IDLE" and bench.core.message == "task 'pick' completed"
    assert bench.kinds().count("step_start") == 3 and "task_done" in bench.kinds()


def test_a_primitive_that_does_not_arrive_in_time_holds_for_the_operator(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim, "timeout": 1.0}])
    bench.status(S.RUNNING, primitive=prim, phase=0.3, goal_distance=0.1)
    bench.run_for(0.95)
    assert bench.mode == "AUTONOMOUS" and bench.outstanding == []
    bench.run_for(0.06)
    bench.answer(GeneratorOp.HOLD)
    assert bench.mode == "HOLD" and bench.core.message == "step timed out: waiting for the operator"
    ev = [e for e in bench.events if e.kind == "step_timeout"][0]
    assert "did not reach its goal within 1.0 s (distance 0.1000)" in ev.message


def test_collision_retreats_then_holds_for_resume(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim},
                                  {"kind": "wait", "seconds": 0.1}])
    bench.status(S.RUNNING, primitive=prim, phase=0.7)
    bench.status(S.COLLIDED, primitive=prim, phase=0.6)
    assert bench.mode == "RETREAT"
    assert bench.core.summary()["collisions"] == 1 and bench.core.counters["collisions"] == 1
    bench.status(S.RETREATING, primitive=prim, phase=0.65)
    assert bench.mode == "RETREAT" and bench.core.summary()["collisions"] == 1
    bench.status(S.STOPPED, primitive=prim, phase=0.8)
    assert bench.mode == "HOLD"
    assert bench.core.message == "retreat finished: waiting for the operator (resume, skip, abort)"
    rid = bench.ask("resume")  # re-runs the step from where the arm is
    bench.answer(GeneratorOp.RUN)
    assert bench.result(rid)["mode"] == "AUTONOMOUS" and bench.core.summary()["step"] == 0
    # a STOPPED left from the retreat, stamped before the new RUN, does not end the step
    bench.status(S.STOPPED, primitive=prim, phase=0.8, age=0.5)
    assert bench.mode == "AUTONOMOUS"
    bench.status(S.DONE, primitive=prim, phase=0.01, goal_distance=0.0)
    assert bench.core.summary()["step"] == 1


def test_after_a_collision_skip_goes_on_and_abort_stops(bench, prim):
    steps = [{"kind": "primitive", "primitive": prim}, {"kind": "wait", "seconds": 5.0}]
    _start_primitive_task(bench, steps)
    # the runner stopped (its collision statuses lost): a collision, and its retreat is over
    bench.status(S.STOPPED, primitive=prim, phase=0.5)
    assert bench.mode == "HOLD"
    assert [e.data["to"] for e in bench.events if e.kind == "mode_change"][-2:] == [
        "RETREAT", "HOLD"]
    assert "'swing' stopped at phase 0.500 without finishing" in [
        e.message for e in bench.events if e.kind == "collision"]
    assert bench.call("skip")["step"] == 1 and bench.mode == "AUTONOMOUS"
    _start = len(bench.sent)
    bench.status(S.COLLIDED, primitive=prim)  # a wait step ignores the generator
    assert bench.mode == "AUTONOMOUS"
    rid = bench.ask("abort")
    bench.answer(GeneratorOp.HOLD)
    assert bench.result(rid)["mode"] == "IDLE" and bench.result(rid)["task"] == ""
    assert len(bench.sent) == _start + 1


def test_pause_and_resume_continue_the_paused_runner(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim}])
    rid = bench.ask("pause")
    bench.answer(GeneratorOp.PAUSE)
    assert bench.result(rid)["mode"] == "HOLD" and bench.core.message == "paused by the operator"
    bench.status(S.PAUSED, primitive=prim, phase=0.5)
    rid = bench.ask("resume")
    bench.answer(GeneratorOp.RESUME)
    assert bench.result(rid)["mode"] == "AUTONOMOUS"


def test_the_generator_pausing_for_a_lost_supervisor_holds_the_task(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim}])
    bench.status(S.PAUSED, primitive=prim, message="supervisor lost for 0.4 s")
    assert bench.mode == "HOLD" and "generator_paused" in bench.kinds()
    bench.call("resume")
    assert bench.generator_ops()[-1] is GeneratorOp.RESUME
    assert bench.mode == "AUTONOMOUS"
    # a status the generator published before it answered RESUME arrives late: no new pause
    # (seen after a supervisor restart: the task ran to its end while the supervisor held)
    bench.status(S.PAUSED, primitive=prim, message="supervisor lost for 0.4 s", age=0.05)
    assert bench.mode == "AUTONOMOUS" and bench.kinds().count("generator_paused") == 1
    bench.status(S.PAUSED, primitive=prim, message="supervisor lost for 0.1 s")  # a new one
    assert bench.mode == "HOLD" and bench.kinds().count("generator_paused") == 2


def test_goal_change_of_a_running_primitive(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim, "space": "task"}])
    _refused(bench, "goal", "goal must be a list of finite numbers", goal=[0.1, float("nan")])
    _refused(bench, "goal", "goal must be a list of finite numbers", goal="up")
    bench.status(S.RUNNING, primitive=prim, space="task", phase=0.5)
    rid = bench.ask("goal", goal=[0.5, 0.2, 0.3])
    goal = bench.answer(GeneratorOp.GOAL).message.goal
    assert goal.size == 7  # the orientation the primitive learned
    assert bench.result(rid)["mode"] == "AUTONOMOUS"
    bench.ask("goal", goal=[0.1] * 7)
    np.testing.assert_allclose(bench.answer(GeneratorOp.GOAL).message.goal, [0.1] * 7)
    rid = bench.ask("goal", goal=[0.1, 0.2])
    bench.answer(GeneratorOp.GOAL, ok=False, error="goal has 2 values, 7 expected")
    with pytest.raises(SupervisorError, match="generator refused GOAL: goal has 2 values"):
        bench.result(rid)
    assert bench.mode == "AUTONOMOUS"  # a refused goal change is no fault


def test_the_driver_holding_the_arm_holds_the_task(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim}])
    bench.run_for(0.1)
    bench.driver["trips"] = 1
    bench.step()
    bench.answer(GeneratorOp.HOLD)
    assert bench.mode == "HOLD" and "watchdog trip" in bench.core.message
    assert bench.core.counters["driver_holds"] == 1


def test_a_refused_gripper_action_faults_with_the_task_kept(bench):
    rid = bench.ask("run", task_body={"name": "g", "steps": [
        {"kind": "gripper", "action": "close"}]})
    assert bench.mode == "AUTONOMOUS" and rid not in bench.replies
    bench.answer(target=Target.GRIPPER, ok=False, error="no gripper on this driver")
    with pytest.raises(SupervisorError, match="gripper close: no gripper on this driver"):
        bench.result(rid)
    assert bench.mode == "FAULT"
    assert bench.core.fault == "task 'g' step 1: gripper close: no gripper on this driver"
    assert bench.call("ack")["step"] == 0


def test_run_refuses_unknown_primitives_and_tasks_without_moving(bench):
    _refused(bench, "run", "run needs a task, a task_body or a primitive")
    _refused(bench, "run", "library get primitive/nope: .*nope", primitive="nope")
    _refused(bench, "run", "library get task/nope", task="nope")
    _refused(bench, "run", "steps", task_body={"name": "t", "steps": [{}]})
    assert bench.mode == "IDLE" and GeneratorOp.RUN not in bench.generator_ops()


# ------------------------------------------------------------------------------ faults


@pytest.mark.parametrize("process", ["driver", "generator"])
def test_losing_the_driver_or_the_generator_faults_and_ack_waits_for_it(bench, prim, process):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim},
                                  {"kind": "wait", "seconds": 1.0}])
    bench.step(alive=[(process, False)])
    assert bench.mode == "FAULT" and bench.core.fault == f"process lost: {process}"
    if process == "driver":
        bench.answer(GeneratorOp.STOP)  # the generator ramps its motion down
    else:
        assert bench.outstanding == []  # nobody to tell
    _refused(bench, "ack", f"cannot clear the fault yet: process lost: {process}")
    _refused(bench, "mode", "acknowledge it first", mode="IDLE")
    _refused(bench, "stop", "acknowledge it first")
    bench.step(alive=[(process, True)])
    assert bench.call("ack")["mode"] == "IDLE"  # `stop` in FAULT dropped the task


def test_ack_holds_the_interrupted_task_and_resume_reruns_its_step(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim}])
    bench.driver["status"] = DriverStatus.FAULT
    bench.driver["reason"] = "FRI session lost"
    bench.step()
    assert bench.core.fault == "driver fault: FRI session lost"
    bench.answer(GeneratorOp.STOP)
    bench.driver["status"] = DriverStatus.COMMANDING
    bench.step()
    rid = bench.ask("ack")
    bench.answer(GeneratorOp.HOLD)
    out = bench.result(rid)
    assert (out["mode"], out["step"], out["fault"]) == ("HOLD", 0, "")
    assert "held at step 1 (resume, skip, abort)" in out["message"]
    bench.ask("resume")
    assert bench.answer().message.op is GeneratorOp.RUN  # the generator kept it loaded
    assert bench.mode == "AUTONOMOUS"


def test_stale_driver_state_faults_after_its_bound(bench):
    bench.state_on = False
    bench.run_for(0.25)
    assert bench.mode == "IDLE"
    bench.run_for(0.1)
    assert bench.mode == "FAULT" and bench.core.fault.startswith("driver state stale for 0.3")
    assert bench.request().message.op is GeneratorOp.STOP


def test_a_stalled_supervisor_loop_judges_the_driver_on_its_next_step(bench):
    bench.state_on = False
    bench.step(0.5)  # our own loop was late: the samples meanwhile are still queued
    assert bench.mode == "IDLE"
    bench.state_on = True
    bench.step()
    assert bench.mode == "IDLE"
    bench.state_on = False
    bench.step(0.5)
    bench.step()  # and none came: stale
    assert bench.mode == "FAULT" and bench.core.fault == "driver state stale for 0.51 s"


def test_lockstep_allows_a_longer_silence(bench):
    bench.driver["clock"] = ClockMode.LOCKSTEP
    bench.step()
    bench.state_on = False
    bound = bench.core.policy.stale_after_lockstep
    bench.run_for(bound - 0.5)  # far beyond the real-time bound: still no fault
    assert bench.mode == "IDLE"
    bench.run_for(0.6)
    assert bench.mode == "FAULT" and "stale" in bench.core.fault


def test_library_loss_finishes_the_primitive_then_faults_before_the_next_step(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim},
                                  {"kind": "primitive", "primitive": prim}])
    bench.step(alive=[("library", False)])
    assert bench.mode == "AUTONOMOUS" and "library_lost" in bench.kinds()
    bench.status(S.DONE, primitive=prim, phase=0.01, goal_distance=0.0)
    assert bench.mode == "FAULT"
    assert bench.core.fault == "process lost: library (the task is held before step 2)"
    bench.answer(GeneratorOp.STOP)
    _refused(bench, "ack", "cannot clear the fault yet: process lost: library")
    bench.step(alive=[("library", True)])
    assert bench.call("ack")["step"] == 1 and bench.mode == "HOLD"
    bench.ask("resume")
    assert bench.answer(GeneratorOp.RUN).message.name == prim  # still loaded: no LOAD
    assert bench.mode == "AUTONOMOUS" and bench.core.summary()["step"] == 1


def test_library_loss_with_nothing_in_flight_faults_at_once(bench):
    bench.step(alive=[("library", False)])
    assert bench.mode == "FAULT" and bench.core.fault == "process lost: library"


def test_a_refused_request_while_a_step_starts_faults_and_keeps_the_step(bench, prim):
    steps = [{"kind": "wait", "seconds": 0.05}, {"kind": "primitive", "primitive": prim}]
    _start_primitive_task(bench, steps)
    bench.run_for(0.06)
    bench.answer(GeneratorOp.RUN, ok=False, error="goal has 3 values, 7 expected")
    assert bench.mode == "FAULT"
    assert bench.core.fault == ("task 't' step 2: generator refused RUN: goal has 3 values, "
                                "7 expected")
    bench.answer(GeneratorOp.STOP)
    assert bench.call("ack")["step"] == 1


def test_an_unanswered_generator_request_faults(bench):
    rid = bench.ask("mode", mode="HAND_GUIDANCE")
    bench.run_for(4.9)
    assert rid not in bench.replies and bench.mode == "IDLE"
    bench.run_for(0.11)
    with pytest.raises(RequestTimeout, match="the generator did not answer FOLLOW: no answer "
                                             "within 5 s"):
        bench.result(rid)
    assert bench.mode == "FAULT" and "did not answer FOLLOW" in bench.core.fault
    follow = bench.request(GeneratorOp.FOLLOW)
    bench.outstanding.remove(follow)
    bench.answer(GeneratorOp.STOP)  # the fault stops the generator
    # the FOLLOW's late reply is dropped and counted
    bench.step(replies=[Reply(follow.id, True)])
    assert bench.core.counters["late_replies"] == 1 and bench.mode == "FAULT"


def test_a_fault_interrupts_the_operation_in_progress(bench):
    rid = bench.ask("mode", mode="HAND_GUIDANCE")
    bench.step(alive=[("driver", False)])
    with pytest.raises(SupervisorError, match="mode interrupted: process lost: driver"):
        bench.result(rid)
    assert bench.mode == "FAULT"
    assert [r.message.op for r in bench.cancelled] == [GeneratorOp.FOLLOW]  # not to go out


def test_a_restarted_supervisor_adopts_a_halted_motion(tmp_path):
    bench = Bench(tmp_path / "lib")
    bench.step(alive=[("driver", True), ("generator", True), ("library", True)])
    bench.answer(GeneratorOp.STATUS, data={
        "state": "PAUSED", "loaded": ["swing"], "primitive": "swing", "space": "joint",
        "interrupted": "supervisor lost"})
    assert bench.mode == "FAULT" and "generator halted the motion (supervisor lost)" in (
        bench.core.fault)
    assert bench.outstanding == []  # nothing commanded
    out = bench.call("ack")  # the paused runner is kept: no HOLD
    assert (out["mode"], out["task"]) == ("HOLD", "swing")
    assert GeneratorOp.HOLD not in bench.generator_ops()
    bench.status(S.PAUSED, primitive="swing")
    bench.call("resume")
    assert bench.generator_ops()[-1] is GeneratorOp.RESUME


def test_waiting_for_the_system_until_it_is_whole(tmp_path):
    bench = Bench(tmp_path / "lib")
    bench.step(alive=[("driver", True)])
    assert bench.core.message == "waiting for the system: process lost: generator"
    assert bench.mode == "IDLE"  # nothing is lost before it was there once
    bench.step(alive=[("generator", True)])
    assert bench.core.message == "ready"


def test_status_message_carries_mode_task_and_counters(bench, prim):
    _start_primitive_task(bench, [{"kind": "primitive", "primitive": prim}], name="job")
    st = bench.core.status(7)
    assert (st.seq, st.mode, st.task, st.step, st.n_steps) == (7, Mode.AUTONOMOUS, "job", 0, 1)
    assert st.counters["op_run"] == 1


def test_a_run_with_start_at_sends_it_to_its_first_motion_and_times_it_from_there(bench, prim):
    """``start_at`` [s, robot time] goes to the first primitive step's RUN only (the generator
    holds until then), and that step's time-out counts from it, not from the request; a bad
    one is refused before anything runs."""
    for bad in (-1.0, math.nan, True, "2"):
        _refused(bench, "run", "start_at must be a robot time >= 0 s", primitive=prim,
                 start_at=bad)
    _refused(bench, "run", "start_at .* is more than", primitive=prim,  # the generator's bound
             start_at=bench.core._robot_time() + START_AHEAD_MAX + 1.0)
    assert bench.mode == "IDLE"
    start = bench.core._robot_time() + 0.5
    rid = bench.ask("run", task_body={"name": "t", "steps": [
        {"kind": "primitive", "primitive": prim, "timeout": 1.0},
        {"kind": "primitive", "primitive": prim}]}, start_at=start)
    while rid not in bench.replies:
        bench.answer()
    runs = [r.message for r in bench.sent if r.target is Target.GENERATOR
            and r.message.op is GeneratorOp.RUN]
    assert runs[0].options == {"retreat": "phase", "start_at": start}
    bench.status(S.RUNNING, primitive=prim, phase=1.0, goal_distance=0.3)
    bench.run_for(1.2)  # 1.2 s after the request, 0.7 s after the start: not timed out
    assert bench.mode == "AUTONOMOUS" and "step_timeout" not in bench.kinds()
    bench.run_for(0.4)
    bench.answer(GeneratorOp.HOLD)
    assert bench.mode == "HOLD" and "step_timeout" in bench.kinds()
    rid = bench.ask("resume")
    while rid not in bench.replies:
        bench.answer()
    runs = [r.message for r in bench.sent if r.target is Target.GENERATOR
            and r.message.op is GeneratorOp.RUN]
    assert len(runs) == 2 and "start_at" not in runs[1].options  # the first motion's only


def test_a_driver_hold_while_the_first_motion_waits_for_its_start_holds_the_task(bench, prim):
    """The driver holds the arm (its guard, a sim reset) while the RUN waits for a start_at
    5 s ahead: the task holds for the operator then, not at the start or the time-out (the
    driver-hold check counts from the step's real start, only the time-out from start_at)."""
    rid = bench.ask("run", task_body={"name": "t", "steps": [
        {"kind": "primitive", "primitive": prim}]}, start_at=bench.core._robot_time() + 5.0)
    while rid not in bench.replies:
        bench.answer()
    bench.status(S.RUNNING, primitive=prim, phase=1.0, goal_distance=0.3)
    bench.run_for(0.5)
    assert bench.mode == "AUTONOMOUS"
    bench.driver.update(status=DriverStatus.HOLD, reason="reset")
    bench.step()
    bench.answer(GeneratorOp.HOLD)
    assert bench.mode == "HOLD" and "reset" in bench.core.message
    assert bench.core.counters["driver_holds"] == 1
