"""The supervisor process: modes, teaching, tasks, collisions, health (thesis chapter 4).

A loop at ``rate_hz`` (default 100 Hz) owns all state. Requests arrive on
``<ns>/supervisor/<op>`` queryables, are handed to the loop and answered with its result.
The supervisor never commands the robot directly: it drives the generator (``GeneratorControl``)
and the driver's gripper, reads the library over the bus, records demonstrations from the
DriverState stream, and publishes SupervisorStatus and Events.

Operations (``SupervisorRequest.op`` = the key's last segment, arguments in ``args``):

- ``mode {mode, primitive?, space?}``: IDLE, HAND_GUIDANCE, ROBOT_GUIDANCE (needs
  ``primitive``), HOLD;
- ``teach {action: start|stop, name?, label?}``: record a hand-guided demonstration (in
  HAND_GUIDANCE), store it in the library as a ``demo``;
- ``learn {demo, name?, label?, n_kernels?, ...fit params}``: fit a stored demo into a labelled
  primitive (joints + TCP position + quaternion) and store it;
- ``run {task? | task_body? | primitive?, ...step overrides}``: AUTONOMOUS task;
- ``goal {goal}``: online goal change of the running primitive;
- ``pause``, ``resume``, ``skip``, ``abort``, ``stop``; ``ack`` (acknowledge a fault);
  ``status``.
"""

from __future__ import annotations

import argparse
import collections
import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from cdmp.bus import Bus, RequestQueue
from cdmp.errors import BusError, CdmpError, ProtocolError, SupervisorError
from cdmp.protocol import (
    ClockMode,
    DriverState,
    DriverStatus,
    Event,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    LibraryRequest,
    Mode,
    Severity,
    SimRequest,
    SupervisorRequest,
    SupervisorStatus,
    decode,
    encode,
)
from cdmp.rt import install_stop_signals, tune_gil
from controller.modes import ModeMachine
from controller.teach import Recorder, build_demo, learn
from generator.handguide import D_FREE, K_FREE

__all__ = ["Supervisor", "OPS", "main", "AUTONOMOUS_STIFFNESS", "autonomous_coupling"]

log = logging.getLogger(__name__)

OPS = ("mode", "teach", "learn", "run", "goal", "pause", "resume", "skip", "abort", "stop",
       "ack", "status")

AUTONOMOUS_STIFFNESS = [300.0, 150.0, 150.0, 150.0, 150.0, 150.0, 150.0]
"""Table 5.6 joint stiffness [N m / rad], damping ratio 0.9."""
GUIDANCE_STIFFNESS = [150.0, 75.0, 75.0, 75.0, 75.0, 75.0, 75.0]
DAMPING = [0.9] * 7


def autonomous_coupling(space: str, *, force_threshold: float = 5.0,
                        crossing: float | None = None, retreat_time: float = 2.0) -> dict:
    """Canonical coupling for autonomous runs (3.17 with force gating, rules 3.18).

    The log rate crosses zero (collision) at an error of ``crossing``: 2 cm of TCP position
    in task space, 0.05 rad in joint space, unless given; a rate held under 0.1 (an error
    above 88 % of it) under contact for 0.25 s is a collision too (``Coupling.stall_rate``).
    """
    e = crossing if crossing is not None else (0.02 if space == "task" else 0.05)
    c = 0.1
    return {
        "law": "log", "mode": "autonomous", "a": 1.0, "c": c, "b": (1.0 - c) / (e * e),
        "dofs": ["position"] if space == "task" else ["joints"],
        "force_threshold": force_threshold, "retreat_time": retreat_time,
    }


def guidance_coupling(space: str, *, force_threshold: float = 2.0) -> dict:
    """Robot-guidance coupling (4.2.2): saturate at zero, advance only under force."""
    d = autonomous_coupling(space, force_threshold=force_threshold)
    d["mode"] = "guidance"
    return d


def primitive_dict(body: dict) -> dict:
    """The primitive of a library body (the body adds ``meta``: name, source demonstration,
    label, fit report, mean TCP force of the demonstration)."""
    return {k: v for k, v in body.items() if k != "meta"}


@dataclass
class _StepRun:
    index: int
    kind: str
    started_robot_time: float
    started_wall: float
    data: dict = field(default_factory=dict)
    started_epoch: float = field(default_factory=time.time)


class Supervisor:
    """The supervisor's logic, stepped by :meth:`tick` in the loop thread.

    Faults (what each lost part makes it do; tests/scenarios/test_faults.py holds it):

    - the driver or the generator lost (liveliness token gone, or driver state stale for
      ``stale_after``, 2 s in lockstep), or a driver FAULT: FAULT at once; the generator is
      told to stop (its runner ramps to zero speed; with no driver it stops commanding).
    - the library lost (after it was up once): the primitive in flight is loaded in the
      generator and needs no library, so it finishes (stopping halfway would leave the arm
      at an arbitrary pose, possibly in a fixture; a primitive ends at a demonstrated one),
      and the supervisor faults at the step boundary, before starting anything else; with
      no primitive in flight it faults at once.
    - the driver held the arm during an autonomous step (its watchdog: a stalled link, a
      stalled VM): HOLD, the task kept, waiting for the operator (``resume``).
    - a (re)start while the generator holds a motion it halted because the supervisor was
      lost (see ``generator.process.GeneratorCore``): FAULT, commanding nothing.

    A FAULT keeps the interrupted task; ``ack`` (refused while anything is still missing)
    holds it at its step (``resume`` re-runs that step from where the arm is, or continues a
    paused primitive), or goes IDLE when there is none. Nothing moves before the operator
    asks.
    """

    def __init__(self, bus: Bus, *, stale_after: float = 0.3,
                 require: tuple[str, ...] = ("driver", "generator")) -> None:
        self.bus = bus
        self.keys = bus.keys
        self.modes = ModeMachine()
        self.stale_after = stale_after
        self.require = require
        self.counters: dict[str, int] = {}
        self.message = "idle"
        self.fault = ""
        self.alive: set[str] = set()
        self._alive_events: collections.deque = collections.deque()
        self._states: collections.deque = collections.deque(maxlen=200_000)
        self._driver: DriverState | None = None
        self._driver_wall = -math.inf
        self._gen: GeneratorStatus | None = None
        self._gen_statuses: collections.deque = collections.deque(maxlen=10_000)
        self._recorder: Recorder | None = None
        self._recording = False
        self._recording_name = ""
        self._recording_label = ""
        self._task: dict | None = None
        self._task_name = ""
        self._step: _StepRun | None = None
        self._primitive_cache: dict[str, dict] = {}
        self._loaded: set[str] = set()
        self._events_out: list[Event] = []
        self._event_seq = 0
        self._last_gen_state: GeneratorState | None = None
        self._collisions = 0
        self._paused = False
        self._healthy_once = False
        self._states_examined = 0
        self._seen: set[str] = set()  # processes whose token was there once
        self._adopted: dict | None = None  # a motion halted while no supervisor watched
        self._library_wait = False  # the library is lost; a primitive step is finishing
        self._driver_trips = 0  # the driver's watchdog trips seen so far

    # ------------------------------------------------------------------ wiring
    def open(self) -> None:
        bus = self.bus
        self._state_latest = bus.latest(self.keys.driver_state)
        bus.subscribe(self.keys.driver_state, self._on_state)
        bus.subscribe(self.keys.generator_status, self._on_gen_status)
        bus.watch_alive(lambda name, up: self._alive_events.append((name, up)))

    def _on_gen_status(self, sample) -> None:  # every status: no transition may be missed
        self._gen_statuses.append(sample.payload.to_bytes())

    def _on_state(self, sample) -> None:  # Zenoh callback: store only, and only to record
        if self._recording:
            self._states.append(sample.payload.to_bytes())

    def _drain_recording(self) -> None:
        while self._states:
            payload = self._states.popleft()
            if self._recorder is None:
                continue
            try:
                self._recorder.add(decode(payload, DriverState))
            except ProtocolError:
                self.bump("bad_driver_state")
            except SupervisorError as e:
                self._set_recorder(None)
                self.event("teach_aborted", str(e), Severity.ERROR)

    def _set_recorder(self, rec: Recorder | None) -> None:
        self._recorder = rec
        self._recording = rec is not None
        if rec is None:
            self._states.clear()

    def bump(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def event(self, kind: str, message: str, severity: Severity = Severity.INFO,
              data: dict | None = None) -> None:
        self._event_seq += 1
        self._events_out.append(Event(seq=self._event_seq, stamp=time.time(),
                                      source="supervisor", kind=kind, severity=severity,
                                      message=message[:4000], data=data))
        log.info("%s: %s", kind, message)

    def drain_events(self) -> list[Event]:
        out, self._events_out = self._events_out, []
        return out

    def _go(self, mode: Mode, reason: str) -> None:
        old = self.modes.mode
        t = self.modes.go(mode, reason)
        if t.old is not t.new:
            self.message = reason
            self.event("mode_change", f"{old.value} -> {mode.value}: {reason}",
                       Severity.ERROR if mode is Mode.FAULT else Severity.INFO,
                       {"from": old.value, "to": mode.value})

    # ------------------------------------------------------------------ bus helpers
    def _gen_request(self, op: GeneratorOp, **kw) -> dict:
        for attempt in range(4):
            reply = self.bus.request(self.keys.generator_control, GeneratorControl(
                op=op, stamp=time.time(), **kw), timeout=5.0)
            if reply.ok:
                return reply.data or {}
            if "no fresh driver state" not in reply.error or attempt == 3:
                break
            time.sleep(0.2)  # a simulation that paused (a render, a reset) resumes at once
        raise SupervisorError(f"generator refused {op.value}: {reply.error}")

    def _library(self, op: str, kind: str = "", name: str = "", body=None, label="") -> dict:
        reply = self.bus.request(self.keys.library(op), LibraryRequest(
            op=op, kind=kind, name=name, body=body, label=label, stamp=time.time()),
            timeout=10.0)
        if not reply.ok:
            raise SupervisorError(f"library {op} {kind}/{name}: {reply.error}")
        return reply.data or {}

    def _gripper(self, action: str) -> dict:
        reply = self.bus.request(self.keys.driver("gripper"), SimRequest(
            op="gripper", args={"action": action}), timeout=5.0)
        if not reply.ok:
            raise SupervisorError(f"gripper {action}: {reply.error}")
        return reply.data or {}

    # ------------------------------------------------------------------ health
    def _health(self, now: float) -> str:
        missing = [p for p in self.require if p not in self.alive]
        if "library" in self._seen and "library" not in self.alive:
            missing.append("library")
        if missing:
            return f"process lost: {', '.join(missing)}"
        if self._driver is None:
            return "no driver state yet"
        bound = self.stale_after
        if self._driver.clock is ClockMode.LOCKSTEP:
            bound = max(bound, 2.0)  # a simulation may pause: only a long silence is a fault
        if now - self._driver_wall > bound:
            return f"driver state stale for {now - self._driver_wall:.2f} s"
        if self._driver.status is DriverStatus.FAULT:
            return f"driver fault: {self._driver.reason}"
        return ""

    def _to_fault(self, why: str, *, resume_at: int | None = None,
                  stop_generator: bool = True) -> None:
        """Enter FAULT. A task in progress is kept, to be resumed after ``ack`` at step
        ``resume_at`` (default: the step that was interrupted); the generator is told to
        stop (its runner ramps its speed to zero, so the stop itself never jumps)."""
        if self.modes.mode is Mode.FAULT:
            return
        self.fault = why
        self.bump("faults")
        self._set_recorder(None)
        self._library_wait = False
        self._paused = False
        if self._task is not None and self._step is not None:
            index = self._step.index if resume_at is None else resume_at
            if index < len(self._task["task"].steps):
                self._step = _StepRun(index, "interrupted", self._robot_time(),
                                      time.monotonic())
            else:
                self._task = self._step = None
        else:
            self._task = self._step = None
        if stop_generator and "generator" in self.alive:
            try:
                self._gen_request(GeneratorOp.STOP)
            except CdmpError as e:
                log.warning("could not stop the generator on fault: %s", e)
        self._go(Mode.FAULT, why)

    def _primitive_in_flight(self) -> bool:
        return self.modes.mode in (Mode.AUTONOMOUS, Mode.RETREAT) and (
            self._step is not None and self._step.kind == "PrimitiveStep")

    def _adopt(self) -> None:
        """A (re)started supervisor adopts what the generator is doing. A motion the
        generator halted because its supervisor was lost is a fault to acknowledge; after
        ``ack`` the halted primitive is held as a one-step task (``resume`` continues it where
        it paused, ``run`` starts anew from the current setpoint, ``abort`` drops it).
        Nothing is commanded here: the generator holds its own setpoint, so nothing jumps."""
        try:
            gen = self._gen_request(GeneratorOp.STATUS)
        except CdmpError as e:
            log.warning("could not read the generator's status: %s", e)
            return
        self._loaded.update(gen.get("loaded") or [])
        why = gen.get("interrupted") or ""
        if not why:
            return
        self._adopted = {"primitive": gen.get("primitive") or "",
                         "space": gen.get("space") or "joint",
                         "paused": gen.get("state") == GeneratorState.PAUSED.value}
        self._to_fault(f"supervisor restarted after a supervisor loss; the generator halted "
                       f"the motion ({why})", stop_generator=False)

    # ------------------------------------------------------------------ the loop tick
    def tick(self) -> None:
        now = time.monotonic()
        while self._alive_events:
            name, up = self._alive_events.popleft()
            (self.alive.add if up else self.alive.discard)(name)
            if up:
                self._seen.add(name)
            if name == "generator":
                self._loaded.clear()  # a (re)started generator has nothing loaded
            self.event("liveliness", f"{name} {'up' if up else 'lost'}",
                       Severity.INFO if up else Severity.ERROR)
        self._drain_recording()
        payload = self._state_latest.take()
        if payload is not None:
            self._states_examined += 1  # the others were overwritten unread: count them too
            self.counters["superseded_driver_state"] = (self._state_latest.received
                                                        - self._states_examined)
            try:
                self._driver = decode(payload, DriverState)
            except ProtocolError as e:
                self.bump("bad_driver_state")
                self.message = f"bad driver state dropped: {e}"
        # freshness from the arrival time, so a busy supervisor never calls the driver stale
        self._driver_wall = now - self._state_latest.age
        statuses = []
        while self._gen_statuses:
            try:
                statuses.append(decode(self._gen_statuses.popleft(), GeneratorStatus))
            except ProtocolError:
                self.bump("bad_generator_status")
        problem = self._health(now)
        if not self._healthy_once:
            # start-up: nothing is "lost" before it was there once
            if problem:
                self.message = f"waiting for the system: {problem}"
            else:
                self._healthy_once = True
                self.message = "ready"
                self.event("ready", "driver and generator up, driver state fresh")
                self._adopt()
        elif problem and self.modes.mode is not Mode.FAULT:
            if problem == "process lost: library" and self._primitive_in_flight():
                # the loaded primitive does not need the library: let it finish (it ends at
                # a demonstrated pose), then fault at the step boundary (_start_step)
                if not self._library_wait:
                    self._library_wait = True
                    self.message = "library lost: finishing the current primitive, then FAULT"
                    self.event("library_lost", self.message, Severity.ERROR)
            else:
                self._to_fault(problem)
        self._watch_driver_hold()
        for status in statuses or [None]:
            if status is not None:
                self._gen = status
            if self.modes.mode is Mode.AUTONOMOUS or self.modes.mode is Mode.RETREAT:
                self._sequence()
        if self.modes.mode is Mode.ROBOT_GUIDANCE and self._gen is not None and (
            self._gen.state is GeneratorState.DONE
        ):
            self.message = "robot guidance: primitive finished"

    # ------------------------------------------------------------------ requests
    def handle(self, req: SupervisorRequest) -> dict:
        op = req.op
        args = dict(req.args or {})
        handler = getattr(self, f"_op_{op}", None)
        if op not in OPS or handler is None:
            raise SupervisorError(f"unknown operation {op!r}", value=op, allowed=list(OPS))
        self.bump(f"op_{op}")
        return handler(args) or {}

    def _op_status(self, args) -> dict:
        return self.summary()

    def _op_mode(self, args) -> dict:
        name = args.get("mode")
        try:
            mode = Mode(name)
        except ValueError:
            raise SupervisorError(f"unknown mode {name!r}", value=name,
                                  allowed=[m.value for m in Mode]) from None
        if mode in (Mode.FAULT, Mode.RETREAT, Mode.AUTONOMOUS):
            raise SupervisorError(f"{mode.value} is not entered by request (use run / the "
                                  "collision logic)", value=mode.value)
        if self.modes.mode is Mode.FAULT:
            raise SupervisorError(f"in FAULT ({self.fault}): acknowledge it first (ack)")
        if mode is self.modes.mode and mode is not Mode.ROBOT_GUIDANCE:
            return self.summary()  # already there: nothing to change
        if not self.modes.can(mode):
            raise SupervisorError(
                f"cannot go from {self.modes.mode.value} to {mode.value}", value=mode.value,
                allowed=sorted(m.value for m in self.modes.allowed()))
        if mode is Mode.HAND_GUIDANCE:
            self._gen_request(GeneratorOp.FOLLOW, stiffness=np.array(K_FREE),
                              damping_ratio=np.array(D_FREE),
                              options=args.get("zones") or None)
        elif mode is Mode.ROBOT_GUIDANCE:
            prim = args.get("primitive")
            if not prim:
                raise SupervisorError("ROBOT_GUIDANCE needs a primitive")
            space = args.get("space", "task")
            self._ensure_loaded(prim)
            self._gen_request(GeneratorOp.RUN, name=prim, space=space,
                              stiffness=np.array(GUIDANCE_STIFFNESS),
                              damping_ratio=np.array(DAMPING),
                              coupling=guidance_coupling(space, force_threshold=float(
                                  args.get("force_threshold", 2.0))))
        else:  # IDLE, HOLD: stop and hold where we are, with the autonomous impedance
            self._set_recorder(None)
            self._task = None
            self._step = None
            self._gen_request(GeneratorOp.HOLD, stiffness=np.array(AUTONOMOUS_STIFFNESS),
                              damping_ratio=np.array(DAMPING))
        self._go(mode, f"requested {mode.value}")
        return self.summary()

    def _op_teach(self, args) -> dict:
        action = args.get("action")
        if action == "start":
            if self.modes.mode is not Mode.HAND_GUIDANCE:
                raise SupervisorError("teach start needs HAND_GUIDANCE mode",
                                      value=self.modes.mode.value)
            if self._recorder is not None:
                raise SupervisorError(f"already recording {self._recording_name!r}")
            name = args.get("name") or time.strftime("demo-%Y%m%d-%H%M%S")
            from library.names import validate_name

            validate_name(name)
            self._set_recorder(Recorder())
            self._recording_name = name
            self._recording_label = str(args.get("label", ""))
            self.event("teach_start", f"recording demonstration {name!r}")
            return {"recording": name}
        if action == "stop":
            self._drain_recording()
            rec = self._recorder
            if rec is None:
                raise SupervisorError("not recording")
            self._set_recorder(None)
            body = build_demo(rec, label=self._recording_label)
            info = self._library("put", "demo", self._recording_name, body,
                                 self._recording_label)
            self.event("teach_stop", f"stored demonstration {self._recording_name!r}: "
                       f"{body['duration']:.2f} s, mean TCP force {body['mean_tcp_force']:.2f} N")
            return {"demo": self._recording_name, "samples": int(len(body["t"])),
                    "duration": body["duration"], "mean_tcp_force": body["mean_tcp_force"],
                    "max_tcp_force": body["max_tcp_force"], "info": info.get("info")}
        raise SupervisorError(f"teach action must be start or stop, got {action!r}",
                              allowed=["start", "stop"])

    def _op_learn(self, args) -> dict:
        demo = args.get("demo")
        if not demo:
            raise SupervisorError("learn needs a demo name")
        name = args.get("name") or demo
        params = {k: args[k] for k in ("regressor", "stiffness", "damping", "bandwidth", "lowpass",
                                       "orientation", "form", "overlap") if k in args}
        n_kernels = int(args.get("n_kernels", 50))
        body = self._library("get", "demo", demo)["body"]
        prim, report = learn(body, n_kernels=n_kernels, **params)
        pd = prim.to_dict()
        pd["meta"] = {"name": name, "demo": demo, "label": str(args.get("label", "")),
                      "fit": report, "mean_tcp_force": body.get("mean_tcp_force", 0.0)}
        self._library("put", "primitive", name, pd, str(args.get("label", "")))
        self._primitive_cache.pop(name, None)
        self._loaded.discard(name)
        self.event("learned", f"primitive {name!r} from {demo!r} in {report['learn_ms']:.1f} ms")
        return {"primitive": name, **report}

    def _ensure_loaded(self, name: str) -> None:
        if name in self._loaded:
            return
        body = self._library("get", "primitive", name)["body"]
        self._gen_request(GeneratorOp.LOAD, name=name, primitive=primitive_dict(body))
        self._loaded.add(name)

    def _op_run(self, args) -> dict:
        if self.modes.mode not in (Mode.IDLE, Mode.HOLD):
            raise SupervisorError(f"run needs IDLE or HOLD, mode is {self.modes.mode.value}")
        from library.task import Task

        if args.get("task_body") is not None:
            task = Task.from_dict(args["task_body"], source="request")
            name = task.name
        elif args.get("task"):
            name = args["task"]
            task = Task.from_dict(self._library("get", "task", name)["body"], source=name)
        elif args.get("primitive"):
            name = args["primitive"]
            overrides = {k: args[k] for k in ("space", "goal", "tau", "threshold", "timeout",
                                              "retreat") if k in args}
            step = {"kind": "primitive", "primitive": name, **overrides}
            task = Task.from_dict({"name": name, "steps": [step]}, source="request")
        else:
            raise SupervisorError("run needs a task, a task_body or a primitive")
        for p in task.primitives:
            self._ensure_loaded(p)
        self._task = {"task": task, "name": name}
        self._task_name = name
        self._go(Mode.AUTONOMOUS, f"running task {name!r}")
        self._start_step(0)
        return self.summary()

    def _robot_time(self) -> float:
        return self._driver.robot_time if self._driver is not None else 0.0

    def _watch_driver_hold(self) -> None:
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
        held = st.status is DriverStatus.HOLD and (
            st.robot_time >= self._step.started_robot_time + 0.05)  # (a hold from before
        if not (held or tripped):  # the step: its first commands lift it)
            return
        reason = st.reason if st.status is DriverStatus.HOLD else "watchdog trip"
        self.bump("driver_holds")
        self.event("driver_hold", f"the driver held the arm during step "
                   f"{self._step.index + 1}: {reason}", Severity.WARNING)
        try:
            self._gen_request(GeneratorOp.HOLD)
        except CdmpError as e:
            log.warning("could not hold the generator: %s", e)
        self._go(Mode.HOLD, f"driver held the arm ({reason}): resume, skip or abort")

    def _start_step(self, index: int) -> None:
        from library.task import GripperStep, PrimitiveStep, WaitStep

        task = self._task["task"]
        if self._library_wait and index < len(task.steps):
            self._to_fault("process lost: library (the task is held before step "
                           f"{index + 1})", resume_at=index)
            return
        if index >= len(task.steps):
            self._step = None
            self._task = None
            self.event("task_done", f"task {self._task_name!r} completed")
            self._gen_request(GeneratorOp.HOLD)
            self._go(Mode.IDLE, f"task {self._task_name!r} completed")
            return
        step = task.steps[index]
        self._step = _StepRun(index, type(step).__name__, self._robot_time(), time.monotonic())
        if isinstance(step, PrimitiveStep):
            self._ensure_loaded(step.primitive)
            goal = None if step.goal is None else np.asarray(step.goal, float)
            if goal is not None and step.space == "task" and goal.size == 3:
                prim = self._library("get", "primitive", step.primitive)["body"]
                goal = np.concatenate([goal, self._learned_quat_goal(prim)])
            start = None if step.start is None else np.asarray(step.start, float)
            options = {"retreat": step.retreat}
            self._gen_request(
                GeneratorOp.RUN, name=step.primitive, space=step.space, goal=goal, start=start,
                tau=step.tau, stiffness=np.array(AUTONOMOUS_STIFFNESS),
                damping_ratio=np.array(DAMPING),
                coupling=autonomous_coupling(step.space), options=options)
            # only statuses stamped after the generator took the RUN belong to this run: a
            # STOPPED left over from a retreat of the same primitive must not end the step
            self._step.started_epoch = time.time()
            self._step.data = {"threshold": step.threshold, "timeout": step.timeout,
                               "primitive": step.primitive}
            self.event("step_start", f"step {index + 1}/{len(task.steps)}: primitive "
                       f"{step.primitive!r} ({step.space} space)")
        elif isinstance(step, GripperStep):
            result = self._gripper(step.action)
            self.event("step_start", f"step {index + 1}/{len(task.steps)}: gripper "
                       f"{step.action} -> {result}")
            self._step.data = {"until": self._robot_time() + 0.5}
        elif isinstance(step, WaitStep):
            self._step.data = {"until": self._robot_time() + step.seconds}
            self.event("step_start", f"step {index + 1}/{len(task.steps)}: wait "
                       f"{step.seconds} s")

    def _learned_quat_goal(self, prim_body: dict) -> np.ndarray:
        from generator import Primitive

        p = Primitive.from_dict(primitive_dict(prim_body)).select("position", "quaternion")
        return np.asarray(p.goal, float)[3:7]

    def _sequence(self) -> None:
        step, gen = self._step, self._gen
        if step is None or gen is None:
            return
        elapsed = self._robot_time() - step.started_robot_time
        if step.kind != "PrimitiveStep":
            if self._robot_time() >= step.data["until"]:
                self._start_step(step.index + 1)
            return
        fresh = gen.stamp > step.started_epoch and gen.primitive == step.data["primitive"]
        if not fresh:
            if elapsed > step.data["timeout"]:
                self._timeout(step, gen)
            return  # a status from before this step's RUN: nothing to judge yet
        state = gen.state
        if state is GeneratorState.PAUSED and self.modes.mode is Mode.AUTONOMOUS and (
            "supervisor lost" in gen.message
        ):
            # the generator lost sight of us for a moment (a starved link) and paused
            self._paused = True
            self.event("generator_paused", gen.message, Severity.WARNING)
            self._go(Mode.HOLD, f"the generator paused the motion ({gen.message}): resume, "
                     "skip or abort")
            return
        if state in (GeneratorState.COLLIDED, GeneratorState.RETREATING):
            if self.modes.mode is Mode.AUTONOMOUS:
                self._collisions += 1
                self.bump("collisions")
                force = self._driver.wrench_tcp[:3] if self._driver is not None else [0, 0, 0]
                self.event("collision", f"collision during {step.data['primitive']!r} at "
                           f"phase {gen.phase:.3f}: slowing, retreating",
                           Severity.WARNING, {"phase": gen.phase, "alpha": gen.alpha,
                                              "force": float(np.linalg.norm(force))})
                self._go(Mode.RETREAT, f"collision in {step.data['primitive']!r}")
            return
        if state is GeneratorState.STOPPED and self.modes.mode is Mode.AUTONOMOUS:
            # the runner stopped without finishing (its collision statuses were lost)
            self.event("collision", f"{step.data['primitive']!r} stopped at phase "
                       f"{gen.phase:.3f} without finishing", Severity.WARNING)
            self._go(Mode.RETREAT, f"{step.data['primitive']!r} stopped")
        if self.modes.mode is Mode.RETREAT:
            if state in (GeneratorState.STOPPED, GeneratorState.IDLE):
                self._go(Mode.HOLD, "retreat finished: waiting for the operator "
                         "(resume, skip, abort)")
            return
        reached = gen.phase < 0.1 and gen.goal_distance < step.data["threshold"]
        if state in (GeneratorState.RUNNING, GeneratorState.DONE) and reached:
            self.event("step_done", f"step {step.index + 1}: {step.data['primitive']!r} "
                       f"reached its goal (distance {gen.goal_distance:.4f}) in "
                       f"{elapsed:.2f} s", data={"duration": elapsed,
                                                 "distance": gen.goal_distance})
            self._start_step(step.index + 1)
            return
        if elapsed > step.data["timeout"]:
            self._timeout(step, gen)

    def _timeout(self, step: _StepRun, gen: GeneratorStatus) -> None:
        self.event("step_timeout", f"step {step.index + 1}: {step.data['primitive']!r} "
                   f"did not reach its goal within {step.data['timeout']} s "
                   f"(distance {gen.goal_distance:.4f})", Severity.ERROR)
        self._gen_request(GeneratorOp.HOLD)
        self._go(Mode.HOLD, "step timed out: waiting for the operator")

    def _op_goal(self, args) -> dict:
        if self.modes.mode not in (Mode.AUTONOMOUS, Mode.ROBOT_GUIDANCE):
            raise SupervisorError("goal change needs a running primitive")
        goal = np.asarray(args.get("goal"), dtype=float)
        if goal.ndim != 1 or not np.all(np.isfinite(goal)):
            raise SupervisorError("goal must be a list of finite numbers")
        if goal.size == 3 and self._gen is not None and self._gen.space == "task":
            prim = self._library("get", "primitive", self._gen.primitive)["body"]
            goal = np.concatenate([goal, self._learned_quat_goal(prim)])
        self._gen_request(GeneratorOp.GOAL, goal=goal)
        self.event("goal_change", f"goal changed to {np.round(goal, 4).tolist()}")
        return self.summary()

    def _op_pause(self, args) -> dict:
        if self.modes.mode is not Mode.AUTONOMOUS:
            raise SupervisorError("pause needs AUTONOMOUS mode")
        self._gen_request(GeneratorOp.PAUSE)
        self._go(Mode.HOLD, "paused by the operator")
        self._paused = True
        return self.summary()

    def _op_resume(self, args) -> dict:
        if self.modes.mode is not Mode.HOLD or self._step is None:
            raise SupervisorError("resume needs HOLD with a task step to go back to")
        if getattr(self, "_paused", False) and self._gen is not None and (
            self._gen.state is GeneratorState.PAUSED
        ):
            self._gen_request(GeneratorOp.RESUME)
        else:  # after a retreat or timeout: run the step again from where the robot is
            self._start_step(self._step.index)
        self._paused = False
        self._go(Mode.AUTONOMOUS, "resumed by the operator")
        return self.summary()

    def _op_skip(self, args) -> dict:
        if self.modes.mode is not Mode.HOLD or self._step is None:
            raise SupervisorError("skip needs HOLD with a task step")
        self._paused = False
        self._go(Mode.AUTONOMOUS, "step skipped by the operator")
        self._start_step(self._step.index + 1)
        return self.summary()

    def _op_abort(self, args) -> dict:
        return self._op_stop(args)

    def _op_stop(self, args) -> dict:
        self._task = None
        self._step = None
        self._set_recorder(None)
        if self.modes.mode is Mode.FAULT:
            raise SupervisorError(f"in FAULT ({self.fault}): acknowledge it first (ack)")
        self._gen_request(GeneratorOp.HOLD, stiffness=np.array(AUTONOMOUS_STIFFNESS),
                          damping_ratio=np.array(DAMPING))
        self._go(Mode.IDLE, "stopped by the operator")
        return self.summary()

    def _op_ack(self, args) -> dict:
        """Clear a fault once the system is healthy. The robot keeps holding; a task that
        the fault interrupted is held at its step (mode HOLD: ``resume`` re-runs that step
        from where the robot is, ``skip``, ``abort``); otherwise the mode is IDLE."""
        if self.modes.mode is not Mode.FAULT:
            raise SupervisorError("no fault to acknowledge")
        problem = self._health(time.monotonic())
        if problem:
            raise SupervisorError(f"cannot clear the fault yet: {problem}")
        adopted, self._adopted = self._adopted, None
        if adopted is not None and adopted["primitive"]:
            from library.task import Task

            name = adopted["primitive"]
            task = Task.from_dict({"name": name, "steps": [
                {"kind": "primitive", "primitive": name, "space": adopted["space"]}]},
                source="adopted")
            self._task = {"task": task, "name": name}
            self._task_name = name
            step = task.steps[0]
            self._step = _StepRun(0, "PrimitiveStep", self._robot_time(), time.monotonic(),
                                  {"threshold": step.threshold, "timeout": step.timeout,
                                   "primitive": name})
            self._paused = adopted["paused"]
        if not self._paused:  # a paused runner is kept for resume; else hold the setpoint
            self._gen_request(GeneratorOp.HOLD, stiffness=np.array(AUTONOMOUS_STIFFNESS),
                              damping_ratio=np.array(DAMPING))
        self.fault = ""
        self._go(Mode.IDLE, "fault acknowledged by the operator")
        if self._task is not None and self._step is not None:
            self._go(Mode.HOLD, f"fault acknowledged: task {self._task_name!r} held at step "
                     f"{self._step.index + 1} (resume, skip, abort)")
        return self.summary()

    # ------------------------------------------------------------------ outputs
    def summary(self) -> dict:
        task = self._task["task"] if self._task else None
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
        }

    def status(self, seq: int) -> SupervisorStatus:
        task = self._task["task"] if self._task else None
        return SupervisorStatus(
            seq=seq, stamp=time.time(), mode=self.modes.mode,
            task=self._task_name if task else "", step=self._step.index if self._step else -1,
            n_steps=len(task.steps) if task else 0, recording=self._recorder is not None,
            message=self.message[:256], fault=self.fault[:256], counters=dict(self.counters))


def _for_op(req: SupervisorRequest, op: str) -> SupervisorRequest:
    """The request, if its ``op`` is the operation of the key it arrived on."""
    if req.op != op:
        raise SupervisorError(f"a {req.op!r} request sent to the supervisor {op!r} queryable",
                              value=req.op, allowed=[op])
    return req


def run(bus: Bus, stop: threading.Event, *, rate_hz: float = 100.0) -> None:
    sup = Supervisor(bus)
    sup.open()
    requests = RequestQueue()
    svc_counters: dict[str, int] = {}
    for op in OPS:
        bus.serve(bus.keys.supervisor(op), SupervisorRequest,
                  lambda req, op=op: requests.submit(_for_op(req, op), timeout=30.0),
                  svc_counters)
    status_pub = bus.event_publisher(bus.keys.supervisor_status)
    events_pub = bus.event_publisher(bus.keys.supervisor_events)
    bus.declare_alive("supervisor")
    period = 1.0 / rate_hz
    seq = 0
    last_status = 0.0
    next_t = time.monotonic()
    while not stop.is_set():
        sup.tick()
        requests.drain(sup.handle)
        for ev in sup.drain_events():
            events_pub.put(encode(ev))
        now = time.monotonic()
        if now - last_status >= 0.1:
            last_status = now
            seq += 1
            sup.counters.update({f"svc_{k}": v for k, v in dict(svc_counters).items()})
            status_pub.put(encode(sup.status(seq)))
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            stop.wait(delay)
        else:
            next_t = time.monotonic()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp supervisor", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ns", default="iiwa")
    ap.add_argument("--zenoh-config", default=None)
    ap.add_argument("--rate", type=float, default=100.0, help="loop rate [Hz]")
    args = ap.parse_args(argv)
    tune_gil(0.001)
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        with Bus("supervisor", ns=args.ns, config=args.zenoh_config) as bus:
            run(bus, stop, rate_hz=args.rate)
    except BusError as e:
        log.error("supervisor stopped: %s", e)
        return 1
    return 0
