"""The supervisor core: modes, health and faults, stepped on typed inputs (thesis chapter 4).

:class:`SupervisorCore` owns every decision of the supervisor and does no I/O: each
:meth:`SupervisorCore.step` takes the :class:`~controller.ports.Inputs` that arrived since
the last one and returns :class:`~controller.ports.Outputs` (requests to send, operator
answers, events). Requests are answered on later steps; their time-outs and retry waits are
deadlines on the supervisor's clock (``Inputs.now``), so a step never blocks or sleeps.

An operation (an operator request, starting a task step, holding after a time-out) runs as a
job (see :mod:`controller.ports`): one at a time, in order — operator requests queue behind
it. A fault preempts the job in progress (its operator gets the fault as the error).

Faults (what each lost part makes it do; tests/controller/test_supervisor.py and
tests/scenarios/test_faults.py hold it):

- the driver or the generator lost (liveliness token gone, or driver state stale for
  ``policy.stale_after``, ``stale_after_lockstep`` in lockstep), or a driver FAULT: FAULT at
  once; the generator is told to stop (its runner ramps to zero speed).
- the library lost (after it was up once): the primitive in flight is loaded in the
  generator and needs no library, so it finishes (it ends at a demonstrated pose), and the
  supervisor faults at the step boundary, before starting anything else; with no primitive in
  flight it faults at once.
- a generator request that gets no answer within ``policy.generator_timeout``, or any
  request refused while a task step starts or ends: FAULT (the task kept at that step).
- the driver held the arm during an autonomous step (its watchdog): HOLD, the task kept,
  waiting for the operator (``resume``).
- a (re)start while the generator holds a motion it halted because the supervisor was lost:
  FAULT, commanding nothing.

Capabilities: the driver announces what it can do (a DriverInfo, see
:mod:`drivers.capabilities`); a mode, run or request that needs what it lacks, or needs
anything while they are unknown (no DriverInfo yet, or the driver lost since), is refused
before anything moves, naming the driver and the capability, counted
(``capability_refusals``) and evented (``capability_refused``); see :mod:`controller.needs`.

A FAULT keeps the interrupted task; ``ack`` (refused while anything is still missing) holds
it at its step (``resume`` re-runs that step from where the arm is, or continues a paused
primitive), or goes IDLE when there is none. Nothing moves before the operator asks.
"""

from __future__ import annotations

import collections
import enum
import inspect
import logging
import math
from dataclasses import dataclass

import numpy as np

from cdmp.errors import CdmpError, SupervisorError
from cdmp.protocol import (
    ClockMode,
    DriverState,
    DriverStatus,
    Event,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    GripperAction,
    LibraryRequest,
    Mode,
    Severity,
    SimRequest,
    Space,
    SupervisorStatus,
)
from controller.modes import ModeMachine
from controller.needs import MissingCapability, Need, needs_of_request, refuse_unless
from controller.operations import OPS, Operations
from controller.policy import SupervisorPolicy
from controller.ports import (
    Call,
    Inputs,
    Job,
    OperatorReply,
    OperatorRequest,
    Outputs,
    Reply,
    Request,
    RequestTimeout,
    Target,
    Wait,
)
from controller.tasks import StepRun, TaskSequencer
from controller.teach import Recorder
from drivers.capabilities import Capabilities, Capability
from library.task import Task

__all__ = ["OPS", "SupervisorCore"]

log = logging.getLogger("controller.supervisor")


class OnError(enum.Enum):
    """What a job's failure does besides answering its operator (if any)."""

    REPLY = "reply"  # nothing more (a refused operator request)
    FAULT = "fault"  # FAULT (a step could not start or end)
    LOG = "log"  # a warning (a stop or a status read that is only a courtesy)


@dataclass
class _Running:
    """The job in progress and what it waits for."""

    job: Job
    what: str
    op_id: int | None = None  # the operator request it answers, if any
    on_error: OnError = OnError.REPLY
    request: Request | None = None
    wait_until: float | None = None


@dataclass
class _Pending:
    what: str
    job: Job
    on_error: OnError = OnError.FAULT


CAPS_QUIET = 3.0
"""After the driver's token is lost, its announcements are ignored until a token appears
again, or for this long [s] at most (two tokens of one name may come and go in either order
across a restart; the driver announces itself once a second, so a stale one is replaced)."""


class SupervisorCore(TaskSequencer, Operations):
    """The supervisor's state machine.

    Args:
        policy: the numbers it decides with (impedances, couplings, thresholds, time-outs).
        require: the processes it cannot work without (their loss is a FAULT).
    """

    def __init__(self, *, policy: SupervisorPolicy | None = None,
                 require: tuple[str, ...] = ("driver", "generator")) -> None:
        self.policy = policy if policy is not None else SupervisorPolicy()
        self.require = require
        self.modes = ModeMachine()
        self.counters: dict[str, int] = {}
        self.message = "idle"
        self.fault = ""
        self.alive: set[str] = set()
        self.now = 0.0  # the supervisor's clock [s]
        self._prev_now = 0.0  # the previous step's clock [s]
        self.wall = 0.0  # wall time [s since epoch]
        self._seen: set[str] = set()  # processes whose token was there once
        self._driver: DriverState | None = None
        self.driver_caps: Capabilities | None = None  # None: not announced (yet)
        self._caps_after_loss = False  # the driver was lost: no info until it is up again
        self._caps_lost_at = -math.inf  # ... or for at most CAPS_QUIET after the loss
        self._driver_at = -math.inf  # when the newest driver state arrived (our clock) [s]
        self._gen: GeneratorStatus | None = None
        self._statuses: collections.deque[GeneratorStatus] = collections.deque(maxlen=10_000)
        self._recorder: Recorder | None = None
        self._recording_name = ""
        self._recording_label = ""
        self._task: Task | None = None
        self._task_name = ""
        # the run's joint stiffness [N m / rad] and feed-forward option (operations.run)
        self._run_stiffness = self.policy.stiffness()
        self._run_feedforward = False
        # the robot time [s] the run's first motion starts at (operations.run; None: at once)
        self._run_start_at: float | None = None
        self._step: StepRun | None = None
        self._loaded: set[str] = set()
        self._events: list[Event] = []
        self._event_seq = 0
        self._collisions = 0
        self._paused = False
        self._resumed_epoch = 0.0  # wall time the generator answered the last RESUME [s]
        self._healthy_once = False
        self._adopted: dict | None = None  # a motion halted while no supervisor watched
        self._library_wait = False  # the library is lost; a primitive step is finishing
        self._driver_trips = 0  # the driver's watchdog trips seen so far
        self._job: _Running | None = None
        self._in_job = False  # the running job is executing (its own faults do not cancel it)
        self._pending: collections.deque[_Pending] = collections.deque()
        self._ops: collections.deque[OperatorRequest] = collections.deque()
        self._next_id = 0
        self._out = Outputs()

    # ------------------------------------------------------------------ public surface
    @property
    def mode(self) -> Mode:
        return self.modes.mode

    @property
    def recording(self) -> bool:
        """A demonstration is being recorded (the node forwards every DriverState)."""
        return self._recorder is not None

    @property
    def busy(self) -> bool:
        """A job is in progress (waiting for a reply or a deadline)."""
        return self._job is not None

    def bump(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def bad_input(self, counter: str, message: str = "") -> None:
        """The node dropped an undecodable input: count it (and say so, if ``message``)."""
        self.bump(counter)
        if message:
            self.message = message

    def step(self, inputs: Inputs) -> Outputs:
        """Take what arrived, advance the job in progress, decide; never blocks."""
        self._out = out = Outputs()
        self._prev_now = self.now
        self.now, self.wall = inputs.now, inputs.wall
        self._ingest(inputs)
        for reply in inputs.replies:
            self._on_reply(reply)
        self._check_deadlines()
        self._check_health()
        self._run_pending()
        if self._job is None:
            self._watch_driver_hold()
            self._run_pending()
        if self._job is None and not self._statuses:
            self._judge()  # gripper and wait steps end on the robot clock
        while self._job is None and self._statuses:
            self._gen = self._statuses.popleft()
            self._judge()
        if self._job is None and self.modes.mode is Mode.ROBOT_GUIDANCE and (
            self._gen is not None and self._gen.state is GeneratorState.DONE
        ):
            self.message = "robot guidance: primitive finished"
        self._expire_ops()
        while self._job is None and self._ops:
            self._start_op(self._ops.popleft())
        out.events, self._events = self._events, []
        self._out = Outputs()
        return out

    def _judge(self) -> None:
        if self.modes.mode in (Mode.AUTONOMOUS, Mode.RETREAT):
            self._sequence()
            self._run_pending()

    # ------------------------------------------------------------------ inputs
    def _ingest(self, inputs: Inputs) -> None:
        for change in inputs.alive:
            name, up = change.process, change.up
            (self.alive.add if up else self.alive.discard)(name)
            if up:
                self._seen.add(name)
            if name == "generator":
                self._loaded.clear()  # a (re)started generator has nothing loaded
            if name == "driver":
                # a restarted driver may be another one; what arrives between its loss and
                # the next driver's token is the lost one's last word (it answers while it
                # closes)
                self._caps_after_loss = not up
                if not up:
                    self.driver_caps = None
                    self._caps_lost_at = self.now
            self.event("liveliness", f"{name} {'up' if up else 'lost'}",
                       Severity.INFO if up else Severity.ERROR)
        quiet = self._caps_after_loss and self.now - self._caps_lost_at < CAPS_QUIET
        if inputs.driver_info is not None and not quiet:
            caps = Capabilities.from_info(inputs.driver_info)
            if caps != self.driver_caps:
                self.event("driver_capabilities", f"the {caps.driver} driver honours "
                           f"{', '.join(caps.names()) or 'nothing optional'} ({caps.detail})",
                           data=caps.summary())
            self.driver_caps = caps
        for st in inputs.recorded:
            if self._recorder is None:
                break
            try:
                self._recorder.add(st)
            except SupervisorError as e:
                self._recorder = None
                self.event("teach_aborted", str(e), Severity.ERROR)
        if inputs.driver_state is not None:
            self._driver = inputs.driver_state
        if inputs.driver_state_age is not None:
            self._driver_at = self.now - inputs.driver_state_age
        elif inputs.driver_state is not None:
            self._driver_at = self.now
        self._statuses.extend(inputs.generator)
        self._ops.extend(inputs.operator)

    # ------------------------------------------------------------------ events and modes
    def event(self, kind: str, message: str, severity: Severity = Severity.INFO,
              data: dict | None = None) -> None:
        self._event_seq += 1
        self._events.append(Event(seq=self._event_seq, stamp=self.wall, source="supervisor",
                                  kind=kind, severity=severity, message=message[:4000],
                                  data=data))
        log.info("%s: %s", kind, message)

    def _go(self, mode: Mode, reason: str) -> None:
        old = self.modes.mode
        t = self.modes.go(mode, reason)
        if t.old is not t.new:
            self.message = reason
            self.event("mode_change", f"{old.value} -> {mode.value}: {reason}",
                       Severity.ERROR if mode is Mode.FAULT else Severity.INFO,
                       {"from": old.value, "to": mode.value})

    # ------------------------------------------------------------------ jobs
    def _spawn(self, what: str, job: Job, *, on_error: OnError = OnError.FAULT) -> None:
        """Queue an internal job; it starts once the job in progress (if any) is done."""
        self._pending.append(_Pending(what, job, on_error))
        if self._job is None and not self._in_job:
            self._run_pending()

    def _run_pending(self) -> None:
        while self._job is None and self._pending:
            p = self._pending.popleft()
            self._begin(_Running(p.job, p.what, None, p.on_error))

    def _expire_ops(self) -> None:
        """Refuse the queued operator requests whose submitter stopped waiting."""
        if not any(self.now >= req.deadline for req in self._ops):
            return
        kept: collections.deque[OperatorRequest] = collections.deque()
        for req in self._ops:
            if self.now < req.deadline:
                kept.append(req)
                continue
            self.bump("operator_expired")
            self._out.replies.append(OperatorReply(req.id, error=SupervisorError(
                f"{req.op} expired after {req.timeout:g} s: not run", value=req.op)))
        self._ops = kept

    def _start_op(self, req: OperatorRequest) -> None:
        try:
            result = self.handle(req.op, req.args)
        except Exception as e:  # a refusal (or a bug): the error goes back to the operator
            if not isinstance(e, CdmpError):
                log.exception("operation %s failed", req.op)
            self._out.replies.append(OperatorReply(req.id, error=e))
            return
        if inspect.isgenerator(result):
            self._begin(_Running(result, req.op, req.id, OnError.REPLY))
        else:
            self._out.replies.append(OperatorReply(req.id, data=result or {}))

    def _begin(self, run: _Running) -> None:
        self._job = run
        self._advance(None)

    def _advance(self, value: Reply | None) -> None:
        """Run the job until it waits again (a Call or a Wait) or ends."""
        run = self._job
        assert run is not None
        done, result, error = False, None, None
        self._in_job = True
        try:
            item = run.job.send(value)
        except StopIteration as stop:
            done, result = True, stop.value
        except Exception as e:  # noqa: BLE001 - the job's failure is its result
            done, error = True, e
        finally:
            self._in_job = False
        if done:
            self._job = None
            self._finish(run, result, error)
            return
        if isinstance(item, Call):
            self._next_id += 1
            req = Request(self._next_id, item.target, item.message, item.timeout,
                          self.now + item.timeout)
            run.request, run.wait_until = req, None
            self._out.requests.append(req)
        elif isinstance(item, Wait):
            run.request, run.wait_until = None, item.until
        else:
            self._job = None
            run.job.close()
            self._finish(run, None, SupervisorError(f"job {run.what} yielded {item!r}"))

    def _finish(self, run: _Running, result, error: Exception | None) -> None:
        if error is not None and not isinstance(error, CdmpError):
            log.error("job %s failed", run.what, exc_info=error)
        if run.op_id is not None:
            self._out.replies.append(OperatorReply(run.op_id, data=None if error else (
                result or {}), error=error))
        if error is not None:
            generator_silent = isinstance(error, RequestTimeout) and (
                error.target is Target.GENERATOR)
            if run.on_error is OnError.FAULT or generator_silent:
                self._to_fault(str(error) if isinstance(error, CdmpError) else
                               f"internal error in {run.what}: {type(error).__name__}: {error}")
            elif run.op_id is None:
                log.warning("%s: %s", run.what, error)
        self._run_pending()

    def _cancel_job(self, why: str) -> None:
        run, self._job = self._job, None
        if run is None:
            return
        run.job.close()
        if run.request is not None:  # not sent yet, perhaps: it must not be
            self._out.cancelled.append(run.request)
        if run.op_id is not None:
            self._out.replies.append(OperatorReply(run.op_id, error=SupervisorError(
                f"{run.what} interrupted: {why}")))

    def _on_reply(self, reply: Reply) -> None:
        run = self._job
        if run is None or run.request is None or run.request.id != reply.id:
            self.bump("late_replies")  # its job was cancelled, or it timed out here first
            return
        run.request = None
        self._advance(reply)

    def _check_deadlines(self) -> None:
        run = self._job
        if run is None:
            return
        if run.request is not None and self.now >= run.request.deadline:
            req, run.request = run.request, None
            self.bump("request_timeouts")
            self._advance(Reply(req.id, False, error=f"no answer within {req.timeout:g} s",
                                timed_out=True))
        elif run.wait_until is not None and self.now >= run.wait_until:
            run.wait_until = None
            self._advance(None)

    # ------------------------------------------------------------------ requests (job helpers)
    def refuse_unless(self, needs: list[Need]) -> None:
        """Refuse (raise) unless the connected driver meets ``needs``; a refusal is counted
        (``capability_refusals``) and evented (``capability_refused``).

        Raises:
            MissingCapability: see :func:`controller.needs.refuse_unless`.
        """
        try:
            refuse_unless(self.driver_caps, needs)
        except MissingCapability as e:
            self.bump("capability_refusals")
            self.event("capability_refused", str(e), Severity.WARNING,
                       {"driver": e.driver, "capability": e.capability.value, "what": e.what})
            raise

    def _note_fixed_stiffness(self, stiffness) -> None:
        """A driver without per-cycle impedance holds its own fixed stiffness whatever a RUN
        asks: say so when it differs from what the run asked (``stiffness_fixed``), so a run
        softer or stiffer than asked is never silent."""
        caps = self.driver_caps
        fixed = None if caps is None else caps.fixed_stiffness
        if stiffness is None or fixed is None or Capability.IMPEDANCE in caps.have:
            return
        k = np.asarray(stiffness, dtype=float).reshape(-1)
        if k.shape == (len(fixed),) and np.allclose(k, fixed):
            return
        self.bump("stiffness_fixed")
        self.event("stiffness_fixed", f"the {caps.driver} driver holds its fixed joint "
                   f"stiffness {list(fixed)} N m/rad, not the run's {np.round(k, 3).tolist()}",
                   Severity.WARNING, {"fixed": list(fixed), "asked": k.tolist()})

    def _generator(self, op: GeneratorOp, **kw) -> Job:
        """A generator request; a refusal for no fresh driver state is tried again. A
        request needing what the driver lacks is refused before it is sent."""
        p = self.policy
        self.refuse_unless(needs_of_request(
            op, stiffness=kw.get("stiffness"), options=kw.get("options"),
            profile=p.autonomous_stiffness, what=f"generator {op.value}"))
        if op is GeneratorOp.RUN:
            self._note_fixed_stiffness(kw.get("stiffness"))
        reply = None
        for attempt in range(p.generator_attempts):
            reply = yield Call(Target.GENERATOR, GeneratorControl(
                op=op, stamp=self.wall, **kw), p.generator_timeout)
            if reply.ok:
                return reply.data or {}
            if reply.timed_out:
                raise RequestTimeout(f"the generator did not answer {op.value}: {reply.error}",
                                     target=Target.GENERATOR, value=op.value)
            if "no fresh driver state" not in reply.error or attempt == p.generator_attempts - 1:
                break
            yield Wait(self.now + p.retry_delay)  # a paused simulation resumes at once
        raise SupervisorError(f"generator refused {op.value}: {reply.error}", value=op.value)

    def _library(self, op: str, kind: str = "", name: str = "", body=None, label="") -> Job:
        reply = yield Call(Target.LIBRARY, LibraryRequest(
            op=op, kind=kind, name=name, body=body, label=label, stamp=self.wall),
            self.policy.library_timeout)
        if not reply.ok:
            raise SupervisorError(f"library {op} {kind}/{name}: {reply.error}", value=name)
        return reply.data or {}

    def _gripper(self, action: GripperAction) -> Job:
        self.refuse_unless([Need(Capability.GRIPPER, f"gripper {action.value}")])
        reply = yield Call(Target.GRIPPER, SimRequest(op="gripper", args={"action": action}),
                           self.policy.gripper_timeout)
        if not reply.ok:
            raise SupervisorError(f"gripper {action}: {reply.error}", value=action)
        return reply.data or {}

    def _generator_quiet(self, op: GeneratorOp, why: str, **kw) -> Job:
        """A generator request whose failure is only logged (stop on a fault, hold)."""
        try:
            yield from self._generator(op, **kw)
        except CdmpError as e:
            log.warning("%s: %s", why, e)

    # ------------------------------------------------------------------ health and faults
    def _health(self) -> str:
        missing = [p for p in self.require if p not in self.alive]
        if "library" in self._seen and "library" not in self.alive:
            missing.append("library")
        if missing:
            return f"process lost: {', '.join(missing)}"
        if self._driver is None:
            return "no driver state yet"
        bound = self.policy.stale_after
        if self._driver.clock is ClockMode.LOCKSTEP:
            # a simulation may pause: only a long silence is a fault
            bound = max(bound, self.policy.stale_after_lockstep)
        age = self.now - self._driver_at
        # a loop that was stalled itself first takes the samples that queued meanwhile
        loop_stalled = self.now - self._prev_now >= bound
        if age > bound and not loop_stalled:
            return f"driver state stale for {age:.2f} s"
        if self._driver.status is DriverStatus.FAULT:
            return f"driver fault: {self._driver.reason}"
        return ""

    def _check_health(self) -> None:
        problem = self._health()
        if not self._healthy_once:
            # start-up: nothing is "lost" before it was there once
            if problem:
                self.message = f"waiting for the system: {problem}"
            else:
                self._healthy_once = True
                self.message = "ready"
                self.event("ready", "driver and generator up, driver state fresh")
                self._spawn("adopt", self._adopt(), on_error=OnError.LOG)
        elif problem and self.modes.mode is not Mode.FAULT:
            if problem == "process lost: library" and self._primitive_in_flight():
                # the loaded primitive does not need the library: let it finish (it ends at a
                # demonstrated pose), then fault at the step boundary (_start_step)
                if not self._library_wait:
                    self._library_wait = True
                    self.message = "library lost: finishing the current primitive, then FAULT"
                    self.event("library_lost", self.message, Severity.ERROR)
            else:
                self._to_fault(problem)

    def _to_fault(self, why: str, *, resume_at: int | None = None,
                  stop_generator: bool = True) -> None:
        """Enter FAULT. A task in progress is kept, to be resumed after ``ack`` at step
        ``resume_at`` (default: the step that was interrupted); the generator is told to stop
        (its runner ramps its speed to zero, so the stop itself never jumps). A job in
        progress (other than the one faulting) is cancelled."""
        if self.modes.mode is Mode.FAULT:
            return
        if not self._in_job:
            self._cancel_job(why)
        self.fault = why
        self.bump("faults")
        self._recorder = None
        self._library_wait = False
        self._paused = False
        if self._task is not None and self._step is not None:
            index = self._step.index if resume_at is None else resume_at
            if index < len(self._task.steps):
                self._step = StepRun(index, "interrupted", self._robot_time(), self.now,
                                     started_epoch=self.wall)
            else:
                self._task = self._step = None
        else:
            self._task = self._step = None
        self._go(Mode.FAULT, why)
        if stop_generator and "generator" in self.alive:
            self._spawn("stop on fault", self._generator_quiet(
                GeneratorOp.STOP, "could not stop the generator on fault"), on_error=OnError.LOG)

    def _primitive_in_flight(self) -> bool:
        return self.modes.mode in (Mode.AUTONOMOUS, Mode.RETREAT) and (
            self._step is not None and self._step.kind == "PrimitiveStep")

    def _adopt(self) -> Job:
        """A (re)started supervisor adopts what the generator is doing. A motion the
        generator halted because its supervisor was lost is a fault to acknowledge; after
        ``ack`` the halted primitive is held as a one-step task (``resume`` continues it where
        it paused, ``run`` starts anew from the current setpoint, ``abort`` drops it).
        Nothing is commanded here: the generator holds its own setpoint, so nothing jumps."""
        try:
            gen = yield from self._generator(GeneratorOp.STATUS)
        except CdmpError as e:
            log.warning("could not read the generator's status: %s", e)
            return
        self._loaded.update(gen.get("loaded") or [])
        why = gen.get("interrupted") or ""
        if not why:
            return
        self._adopted = {"primitive": gen.get("primitive") or "",
                         "space": gen.get("space") or Space.JOINT,
                         "paused": gen.get("state") == GeneratorState.PAUSED.value}
        self._to_fault(f"supervisor restarted after a supervisor loss; the generator halted "
                       f"the motion ({why})", stop_generator=False)

    # ------------------------------------------------------------------ outputs
    def _robot_time(self) -> float:
        return self._driver.robot_time if self._driver is not None else 0.0

    def summary(self) -> dict:
        task = self._task
        return {
            "mode": self.modes.mode.value,
            "task": self._task_name if task else "",
            "step": self._step.index if self._step else -1,
            "n_steps": len(task.steps) if task else 0,
            "recording": self._recorder is not None,
            "recorded_samples": len(self._recorder) if self._recorder is not None else 0,
            "fault": self.fault,
            "message": self.message,
            "alive": sorted(self.alive),
            "generator": self._gen.state.value if self._gen else "",
            "collisions": self._collisions,
            "driver": None if self.driver_caps is None else self.driver_caps.summary(),
        }

    def status(self, seq: int) -> SupervisorStatus:
        task = self._task
        return SupervisorStatus(
            seq=seq, stamp=self.wall, mode=self.modes.mode,
            task=self._task_name if task else "", step=self._step.index if self._step else -1,
            n_steps=len(task.steps) if task else 0, recording=self._recorder is not None,
            message=self.message[:256], fault=self.fault[:256], counters=dict(self.counters))
