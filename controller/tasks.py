"""Running a task: starting each step and judging it from the generator's statuses.

A mixin of :class:`controller.core.SupervisorCore` (it uses the core's state, jobs and
requests). A primitive step is done when its phase is under ``policy.reached_phase`` and its
goal distance under the step's threshold; a collision (COLLIDED, RETREATING, or a STOPPED
runner) turns AUTONOMOUS into RETREAT, and the retreat's end into HOLD, waiting for the
operator (``resume``, ``skip``, ``abort``). Gripper and wait steps end on the robot clock.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from cdmp.errors import CdmpError
from cdmp.protocol import (
    DriverStatus,
    GeneratorOp,
    GeneratorState,
    GripperAction,
    Mode,
    RetreatPolicy,
    Severity,
    Space,
)
from controller.policy import primitive_dict
from controller.ports import Job
from generator import Primitive
from library.task import GripperStep, PrimitiveStep, WaitStep

if TYPE_CHECKING:
    from controller.core import SupervisorCore

__all__ = ["StepRun", "TaskSequencer"]

log = logging.getLogger("controller.supervisor")


@dataclass
class StepRun:
    """The step in progress: ``kind`` is the step class's name (or ``interrupted``).

    ``started_robot_time`` [s, robot clock], ``started_at`` [s, supervisor clock],
    ``started_epoch`` [s since epoch]: only generator statuses stamped after it belong to
    this step's run."""

    index: int
    kind: str
    started_robot_time: float
    started_at: float
    data: dict = field(default_factory=dict)
    started_epoch: float = 0.0


def learned_quat_goal(prim_body: dict) -> np.ndarray:
    """The orientation goal (w, x, y, z) a primitive learned, from its library body."""
    p = Primitive.from_dict(primitive_dict(prim_body)).select("position", "quaternion")
    return np.asarray(p.goal, float)[3:7]


class TaskSequencer:
    """Starts task steps and sequences them (mixed into the core)."""

    def _start_step(self: SupervisorCore, index: int) -> Job:
        """Start step ``index`` of the task (past the last: the task is done). A refused or
        unanswered request here is a FAULT, the task held at this step (then re-raised)."""
        try:
            yield from self._start_step_unguarded(index)
        except CdmpError as e:
            self._to_fault(f"task {self._task_name!r} step {index + 1}: {e}", resume_at=index)
            raise

    def _start_step_unguarded(self: SupervisorCore, index: int) -> Job:
        task = self._task
        assert task is not None
        n = len(task.steps)
        # the run's start_at is for its first step, if a primitive, when it first starts (a
        # resume, or the step held for a lost library and started later, starts at once)
        start_at, self._run_start_at = self._run_start_at, None
        if self._library_wait and index < n:
            self._to_fault(f"process lost: library (the task is held before step {index + 1})",
                           resume_at=index)
            return
        if index >= n:
            self._step = None
            self._task = None
            self.event("task_done", f"task {self._task_name!r} completed")
            yield from self._generator(GeneratorOp.HOLD)
            self._go(Mode.IDLE, f"task {self._task_name!r} completed")
            return
        step = task.steps[index]
        p = self.policy
        self._step = run = StepRun(index, type(step).__name__, self._robot_time(), self.now,
                                   started_epoch=self.wall)
        if isinstance(step, PrimitiveStep):
            yield from self._ensure_loaded(step.primitive)
            space = Space(step.space)
            goal = None if step.goal is None else np.asarray(step.goal, float)
            if goal is not None and space is Space.TASK and goal.size == 3:
                prim = (yield from self._library("get", "primitive", step.primitive))["body"]
                goal = np.concatenate([goal, learned_quat_goal(prim)])
            start = None if step.start is None else np.asarray(step.start, float)
            yield from self._generator(
                GeneratorOp.RUN, name=step.primitive, space=space, goal=goal, start=start,
                tau=step.tau, stiffness=self._run_stiffness, damping_ratio=p.damping(),
                coupling=p.autonomous_coupling(space),
                options={"retreat": RetreatPolicy(step.retreat)} | (
                    {} if step.force_limit is None else {
                        "contact": {"force_limit": step.force_limit}}) | (
                    {"feedforward": True} if self._run_feedforward else {}) | (
                    {} if start_at is None else {"start_at": start_at}))
            # only statuses stamped after the generator took the RUN belong to this run: a
            # STOPPED left over from a retreat of the same primitive must not end the step
            run.started_epoch = self.wall
            # its time-out counts from the motion's start (a driver hold from the step's)
            run.data = {"threshold": step.threshold, "timeout": step.timeout,
                        "primitive": step.primitive,
                        "motion_from": -math.inf if start_at is None else start_at}
            self.event("step_start", f"step {index + 1}/{n}: primitive "
                       f"{step.primitive!r} ({space} space)")
        elif isinstance(step, GripperStep):
            result = yield from self._gripper(GripperAction(step.action))
            self.event("step_start", f"step {index + 1}/{n}: gripper {step.action} -> {result}")
            run.data = {"until": self._robot_time() + p.gripper_settle}
        elif isinstance(step, WaitStep):
            run.data = {"until": self._robot_time() + step.seconds}
            self.event("step_start", f"step {index + 1}/{n}: wait {step.seconds} s")

    def _next_step(self: SupervisorCore, index: int) -> None:
        self._spawn(f"step {index + 1}", self._start_step(index))

    def _sequence(self: SupervisorCore) -> None:
        """Judge the step in progress from the newest generator status (``self._gen``)."""
        step, gen = self._step, self._gen
        if step is None or step.kind == "interrupted":
            return
        elapsed = self._robot_time() - max(step.started_robot_time,
                                           step.data.get("motion_from", -math.inf))
        if step.kind != "PrimitiveStep":
            if self._robot_time() >= step.data["until"]:
                self._next_step(step.index + 1)
            return
        if gen is None:
            return
        fresh = gen.stamp > step.started_epoch and gen.primitive == step.data["primitive"]
        if not fresh:
            if elapsed > step.data["timeout"]:
                self._timeout(step)
            return  # a status from before this step's RUN: nothing to judge yet
        state = gen.state
        mode = self.modes.mode
        if state is GeneratorState.PAUSED and mode is Mode.AUTONOMOUS and (
            "supervisor lost" in gen.message
        ) and gen.stamp > self._resumed_epoch:
            # the generator lost sight of us for a moment (a starved link) and paused
            self._paused = True
            self.event("generator_paused", gen.message, Severity.WARNING)
            self._go(Mode.HOLD, f"the generator paused the motion ({gen.message}): resume, "
                     "skip or abort")
            return
        if state in (GeneratorState.COLLIDED, GeneratorState.RETREATING):
            if mode is Mode.AUTONOMOUS:
                self._collisions += 1
                self.bump("collisions")
                force = self._driver.wrench_tcp[:3] if self._driver is not None else [0, 0, 0]
                self.event("collision", f"collision during {step.data['primitive']!r} at "
                           f"phase {gen.phase:.3f}: slowing, retreating",
                           Severity.WARNING, {"phase": gen.phase, "alpha": gen.alpha,
                                              "force": float(np.linalg.norm(force))})
                self._go(Mode.RETREAT, f"collision in {step.data['primitive']!r}")
            return
        if state is GeneratorState.STOPPED and mode is Mode.AUTONOMOUS:
            # the runner stopped without finishing (its collision statuses were lost)
            self.event("collision", f"{step.data['primitive']!r} stopped at phase "
                       f"{gen.phase:.3f} without finishing", Severity.WARNING)
            self._go(Mode.RETREAT, f"{step.data['primitive']!r} stopped")
        if self.modes.mode is Mode.RETREAT:
            if state in (GeneratorState.STOPPED, GeneratorState.IDLE):
                self._go(Mode.HOLD, "retreat finished: waiting for the operator "
                         "(resume, skip, abort)")
            return
        reached = gen.phase < self.policy.reached_phase and (
            gen.goal_distance < step.data["threshold"])
        if state in (GeneratorState.RUNNING, GeneratorState.DONE) and reached:
            self.event("step_done", f"step {step.index + 1}: {step.data['primitive']!r} "
                       f"reached its goal (distance {gen.goal_distance:.4f}) in "
                       f"{elapsed:.2f} s", data={"duration": elapsed,
                                                 "distance": gen.goal_distance})
            self._next_step(step.index + 1)
            return
        if elapsed > step.data["timeout"]:
            self._timeout(step)

    def _timeout(self: SupervisorCore, step: StepRun) -> None:
        distance = self._gen.goal_distance if self._gen is not None else float("nan")
        self.event("step_timeout", f"step {step.index + 1}: {step.data['primitive']!r} "
                   f"did not reach its goal within {step.data['timeout']} s "
                   f"(distance {distance:.4f})", Severity.ERROR)
        self._spawn("hold on time-out", self._hold_then(
            Mode.HOLD, "step timed out: waiting for the operator"))

    def _hold_then(self: SupervisorCore, mode: Mode, reason: str, *,
                   quiet: str = "") -> Job:
        """Hold the generator's setpoint, then go to ``mode`` (a failed hold is only logged
        when ``quiet`` says why; else it fails the job)."""
        if quiet:
            yield from self._generator_quiet(GeneratorOp.HOLD, quiet)
        else:
            yield from self._generator(GeneratorOp.HOLD)
        self._go(mode, reason)

    def _watch_driver_hold(self: SupervisorCore) -> None:
        """The driver held the arm (its watchdog, its guard) during an autonomous step: the
        generator dropped the motion, so hold the task and wait for the operator instead of
        waiting for the step's timeout. A watchdog trip counts even if no HOLD state was seen
        (a stalled link delivers only its newest state)."""
        st = self._driver
        if st is None:
            return
        trips = st.counters.get("watchdog_trips", 0)
        tripped = trips > self._driver_trips
        self._driver_trips = trips
        if self.modes.mode is not Mode.AUTONOMOUS or self._step is None:
            return
        # a hold from before the step: its first commands lift it
        held = st.status is DriverStatus.HOLD and (
            st.robot_time >= self._step.started_robot_time + self.policy.hold_margin)
        if not (held or tripped):
            return
        reason = st.reason if st.status is DriverStatus.HOLD else "watchdog trip"
        self.bump("driver_holds")
        self.event("driver_hold", f"the driver held the arm during step "
                   f"{self._step.index + 1}: {reason}", Severity.WARNING)
        self._spawn("hold after a driver hold", self._hold_then(
            Mode.HOLD, f"driver held the arm ({reason}): resume, skip or abort",
            quiet="could not hold the generator"))
