"""The operator's requests to the supervisor, one method each.

A mixin of :class:`controller.core.SupervisorCore`. ``_op_<op>(args)`` either answers at once
(a dict) or is a job (a generator: it yields requests and returns the answer). A refusal
raises :class:`~cdmp.errors.SupervisorError` naming what was wrong and what is allowed.

Operations (``SupervisorRequest.op`` = the key's last segment, arguments in ``args``):

- ``mode {mode, primitive?, space?, zones?, force_threshold?}``: IDLE, HAND_GUIDANCE,
  ROBOT_GUIDANCE (needs ``primitive``), HOLD;
- ``teach {action: start|stop, name?, label?}``: record a hand-guided demonstration (in
  HAND_GUIDANCE), store it in the library as a ``demo``;
- ``learn {demo, name?, label?, n_kernels?, ...fit params}``: fit a stored demo into a labelled
  primitive (joints + TCP position + quaternion) and store it;
- ``run {task? | task_body? | primitive?, ...step overrides, stiffness?, feedforward?}``:
  AUTONOMOUS task; ``stiffness`` (7 values [N m / rad], default the policy's autonomous
  profile) and ``feedforward`` (the generator's model torque, default false) apply to every
  primitive step of the run;
- ``goal {goal}``: online goal change of the running primitive;
- ``pause``, ``resume``, ``skip``, ``abort``, ``stop``; ``ack`` (acknowledge a fault);
  ``status``.

A mode or a run the connected driver cannot honour (:mod:`controller.needs`) is refused
before anything moves, naming the driver and the missing capability.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from cdmp.errors import SupervisorError
from cdmp.protocol import GeneratorOp, GeneratorState, Mode, Space, checks
from controller.needs import needs_of_mode, needs_of_task
from controller.policy import primitive_dict
from controller.ports import Job
from controller.tasks import StepRun, learned_quat_goal
from controller.teach import Recorder, build_demo, learn
from library.names import validate_name
from library.task import Task

if TYPE_CHECKING:
    from controller.core import SupervisorCore

__all__ = ["OPS", "Operations"]

OPS = ("mode", "teach", "learn", "run", "goal", "pause", "resume", "skip", "abort", "stop",
       "ack", "status")
"""Every operation the supervisor serves (each on ``<ns>/supervisor/<op>``)."""

_FIT_PARAMS = ("regressor", "stiffness", "damping", "bandwidth", "lowpass", "orientation",
               "form", "overlap")
_RUN_OVERRIDES = ("space", "goal", "tau", "threshold", "timeout", "retreat")


class Operations:
    """The operator's requests (mixed into the core)."""

    def handle(self: SupervisorCore, op: str, args: dict[str, Any] | None = None):
        """The answer to operation ``op`` (a dict), or the job that will produce it.

        Raises:
            SupervisorError: unknown operation (names the known ones), or a refusal.
        """
        handler = getattr(self, f"_op_{op}", None)
        if op not in OPS or handler is None:
            raise SupervisorError(f"unknown operation {op!r}", value=op, allowed=list(OPS))
        self.bump(f"op_{op}")
        return handler(dict(args or {}))

    def _op_status(self: SupervisorCore, args) -> dict:
        return self.summary()

    def _op_mode(self: SupervisorCore, args) -> dict | Job:
        name = args.get("mode")
        try:
            mode = Mode(name)
        except ValueError:
            raise SupervisorError(f"unknown mode {name!r}", value=name,
                                  allowed=[m.value for m in Mode]) from None
        if mode in (Mode.FAULT, Mode.RETREAT, Mode.AUTONOMOUS):
            raise SupervisorError(f"{mode.value} is not entered by request (use run / the "
                                  "collision logic)", value=mode.value)
        # what the driver cannot honour is refused whatever the mode (an ack would not help)
        self.refuse_unless(needs_of_mode(mode))
        if self.modes.mode is Mode.FAULT:
            raise SupervisorError(f"in FAULT ({self.fault}): acknowledge it first (ack)")
        if mode is self.modes.mode and mode is not Mode.ROBOT_GUIDANCE:
            return self.summary()  # already there: nothing to change
        if not self.modes.can(mode):
            raise SupervisorError(
                f"cannot go from {self.modes.mode.value} to {mode.value}", value=mode.value,
                allowed=sorted(m.value for m in self.modes.allowed()))
        space = None
        if mode is Mode.ROBOT_GUIDANCE:
            if not args.get("primitive"):
                raise SupervisorError("ROBOT_GUIDANCE needs a primitive")
            space = _space(args.get("space", Space.TASK))
        return self._mode_job(mode, space, args)

    def _mode_job(self: SupervisorCore, mode: Mode, space: Space | None, args) -> Job:
        p = self.policy
        if mode is Mode.HAND_GUIDANCE:
            yield from self._generator(GeneratorOp.FOLLOW, stiffness=p.stiffness("hand"),
                                       damping_ratio=p.damping("hand"),
                                       options=args.get("zones") or None)
        elif mode is Mode.ROBOT_GUIDANCE:
            prim = args["primitive"]
            yield from self._ensure_loaded(prim)
            threshold = float(args.get("force_threshold", p.guidance_force_threshold))
            yield from self._generator(
                GeneratorOp.RUN, name=prim, space=space, stiffness=p.stiffness("guidance"),
                damping_ratio=p.damping(),
                coupling=p.guidance_coupling(space, force_threshold=threshold))
        else:  # IDLE, HOLD: stop and hold where we are, with the autonomous impedance
            self._recorder = None
            self._task = None
            self._step = None
            yield from self._generator(GeneratorOp.HOLD, stiffness=p.stiffness(),
                                       damping_ratio=p.damping())
        self._go(mode, f"requested {mode.value}")
        return self.summary()

    def _op_teach(self: SupervisorCore, args) -> dict | Job:
        action = args.get("action")
        if action == "start":
            if self.modes.mode is not Mode.HAND_GUIDANCE:
                raise SupervisorError("teach start needs HAND_GUIDANCE mode",
                                      value=self.modes.mode.value)
            if self._recorder is not None:
                raise SupervisorError(f"already recording {self._recording_name!r}")
            name = args.get("name") or time.strftime("demo-%Y%m%d-%H%M%S",
                                                     time.localtime(self.wall))
            validate_name(name)
            self._recorder = Recorder(started_at=self.wall)
            self._recording_name = name
            self._recording_label = str(args.get("label", ""))
            self.event("teach_start", f"recording demonstration {name!r}")
            return {"recording": name}
        if action == "stop":
            rec = self._recorder
            if rec is None:
                raise SupervisorError("not recording")
            self._recorder = None
            return self._store_demo(rec, self._recording_name, self._recording_label)
        raise SupervisorError(f"teach action must be start or stop, got {action!r}",
                              value=action, allowed=["start", "stop"])

    def _store_demo(self: SupervisorCore, rec: Recorder, name: str, label: str) -> Job:
        body = build_demo(rec, label=label)
        info = yield from self._library("put", "demo", name, body, label)
        self.event("teach_stop", f"stored demonstration {name!r}: {body['duration']:.2f} s, "
                   f"mean TCP force {body['mean_tcp_force']:.2f} N")
        return {"demo": name, "samples": int(len(body["t"])), "duration": body["duration"],
                "mean_tcp_force": body["mean_tcp_force"],
                "max_tcp_force": body["max_tcp_force"], "info": info.get("info")}

    def _op_learn(self: SupervisorCore, args) -> Job:
        demo = args.get("demo")
        if not demo:
            raise SupervisorError("learn needs a demo name")
        return self._learn_job(demo, args)

    def _learn_job(self: SupervisorCore, demo: str, args) -> Job:
        name = args.get("name") or demo
        label = str(args.get("label", ""))
        params = {k: args[k] for k in _FIT_PARAMS if k in args}
        n_kernels = int(args.get("n_kernels", self.policy.n_kernels))
        body = (yield from self._library("get", "demo", demo))["body"]
        prim, report = learn(body, n_kernels=n_kernels, **params)
        pd = prim.to_dict()
        pd["meta"] = {"name": name, "demo": demo, "label": label, "fit": report,
                      "mean_tcp_force": body.get("mean_tcp_force", 0.0)}
        yield from self._library("put", "primitive", name, pd, label)
        self._loaded.discard(name)
        self.event("learned", f"primitive {name!r} from {demo!r} in {report['learn_ms']:.1f} ms")
        return {"primitive": name, **report}

    def _ensure_loaded(self: SupervisorCore, name: str) -> Job:
        if name in self._loaded:
            return
        body = (yield from self._library("get", "primitive", name))["body"]
        yield from self._generator(GeneratorOp.LOAD, name=name, primitive=primitive_dict(body))
        self._loaded.add(name)

    def _op_run(self: SupervisorCore, args) -> Job:
        if args.get("task_body") is None and not args.get("task") and not args.get("primitive"):
            raise SupervisorError("run needs a task, a task_body or a primitive")
        stiffness = _run_stiffness(args.get("stiffness"), self.policy.stiffness())
        feedforward = args.get("feedforward", False)
        if not isinstance(feedforward, bool):
            raise SupervisorError(f"feedforward must be true or false, got {feedforward!r}",
                                  value=feedforward, allowed=[True, False])
        # refused before it runs, ahead of the robot clock by the generator's own bound
        start_at = checks.start_at(args.get("start_at"), SupervisorError, self._robot_time())
        task = None  # a library task is read (and checked) in the job
        if args.get("task_body") is not None:
            task = Task.from_dict(args["task_body"], source="request")
        elif not args.get("task"):
            overrides = {k: args[k] for k in _RUN_OVERRIDES if k in args}
            step = {"kind": "primitive", "primitive": args["primitive"], **overrides}
            task = Task.from_dict({"name": args["primitive"], "steps": [step]},
                                  source="request")
        if task is not None:  # what the driver cannot honour is refused whatever the mode
            self._refuse_task(task, task.name, stiffness, feedforward)
        if self.modes.mode not in (Mode.IDLE, Mode.HOLD):
            raise SupervisorError(f"run needs IDLE or HOLD, mode is {self.modes.mode.value}",
                                  value=self.modes.mode.value, allowed=["IDLE", "HOLD"])
        return self._run_job(args, task, stiffness, feedforward, start_at)

    def _refuse_task(self: SupervisorCore, task: Task, name: str, stiffness: np.ndarray,
                     feedforward: bool) -> None:
        """Refuse ``task`` unless the driver can honour every step of it."""
        self.refuse_unless(needs_of_task(task, stiffness=stiffness, feedforward=feedforward,
                                         profile=self.policy.autonomous_stiffness, name=name))

    def _run_job(self: SupervisorCore, args, task: Task | None, stiffness: np.ndarray,
                 feedforward: bool, start_at: float | None) -> Job:
        if task is None:
            name = args["task"]
            body = (yield from self._library("get", "task", name))["body"]
            task = Task.from_dict(body, source=name)
            # every step checked before anything loads or moves
            self._refuse_task(task, name, stiffness, feedforward)
        name = task.name if args.get("task") is None else args["task"]
        for p in task.primitives:
            yield from self._ensure_loaded(p)
        self._task = task
        self._task_name = name
        self._run_stiffness, self._run_feedforward = stiffness, feedforward
        self._run_start_at = start_at
        self._go(Mode.AUTONOMOUS, f"running task {name!r}")
        yield from self._start_step(0)
        return self.summary()

    def _op_goal(self: SupervisorCore, args) -> Job:
        if self.modes.mode not in (Mode.AUTONOMOUS, Mode.ROBOT_GUIDANCE):
            raise SupervisorError("goal change needs a running primitive",
                                  value=self.modes.mode.value,
                                  allowed=["AUTONOMOUS", "ROBOT_GUIDANCE"])
        try:
            goal = np.asarray(args.get("goal"), dtype=float)
        except (TypeError, ValueError):
            goal = np.array([np.nan])
        if goal.ndim != 1 or goal.size == 0 or not np.all(np.isfinite(goal)):
            raise SupervisorError(f"goal must be a list of finite numbers, got "
                                  f"{args.get('goal')!r}", value=args.get("goal"))
        return self._goal_job(goal)

    def _goal_job(self: SupervisorCore, goal: np.ndarray) -> Job:
        if goal.size == 3 and self._gen is not None and self._gen.space == Space.TASK:
            prim = (yield from self._library("get", "primitive", self._gen.primitive))["body"]
            goal = np.concatenate([goal, learned_quat_goal(prim)])
        yield from self._generator(GeneratorOp.GOAL, goal=goal)
        self.event("goal_change", f"goal changed to {np.round(goal, 4).tolist()}")
        return self.summary()

    def _op_pause(self: SupervisorCore, args) -> Job:
        if self.modes.mode is not Mode.AUTONOMOUS:
            raise SupervisorError("pause needs AUTONOMOUS mode", value=self.modes.mode.value,
                                  allowed=["AUTONOMOUS"])
        return self._pause_job()

    def _pause_job(self: SupervisorCore) -> Job:
        yield from self._generator(GeneratorOp.PAUSE)
        self._go(Mode.HOLD, "paused by the operator")
        self._paused = True
        return self.summary()

    def _op_resume(self: SupervisorCore, args) -> Job:
        if self.modes.mode is not Mode.HOLD or self._step is None:
            raise SupervisorError("resume needs HOLD with a task step to go back to",
                                  value=self.modes.mode.value, allowed=["HOLD"])
        return self._resume_job()

    def _resume_job(self: SupervisorCore) -> Job:
        if self._paused and self._gen is not None and self._gen.state is GeneratorState.PAUSED:
            yield from self._generator(GeneratorOp.RESUME)
            # statuses stamped before the generator's answer may still say PAUSED: they are
            # not a new pause (_sequence judges only those stamped after this)
            self._resumed_epoch = self.wall
        else:  # after a retreat or timeout: run the step again from where the robot is
            yield from self._start_step(self._step.index)
        self._paused = False
        self._go(Mode.AUTONOMOUS, "resumed by the operator")
        return self.summary()

    def _op_skip(self: SupervisorCore, args) -> Job:
        if self.modes.mode is not Mode.HOLD or self._step is None:
            raise SupervisorError("skip needs HOLD with a task step", value=self.modes.mode.value,
                                  allowed=["HOLD"])
        return self._skip_job()

    def _skip_job(self: SupervisorCore) -> Job:
        self._paused = False
        self._go(Mode.AUTONOMOUS, "step skipped by the operator")
        yield from self._start_step(self._step.index + 1)
        return self.summary()

    def _op_abort(self: SupervisorCore, args) -> Job:
        return self._op_stop(args)

    def _op_stop(self: SupervisorCore, args) -> Job:
        self._task = None
        self._step = None
        self._recorder = None
        if self.modes.mode is Mode.FAULT:
            raise SupervisorError(f"in FAULT ({self.fault}): acknowledge it first (ack)")
        return self._stop_job()

    def _stop_job(self: SupervisorCore) -> Job:
        p = self.policy
        yield from self._generator(GeneratorOp.HOLD, stiffness=p.stiffness(),
                                   damping_ratio=p.damping())
        self._go(Mode.IDLE, "stopped by the operator")
        return self.summary()

    def _op_ack(self: SupervisorCore, args) -> Job:
        """Clear a fault once the system is healthy. The robot keeps holding; a task that
        the fault interrupted is held at its step (mode HOLD: ``resume`` re-runs that step
        from where the robot is, ``skip``, ``abort``); otherwise the mode is IDLE."""
        if self.modes.mode is not Mode.FAULT:
            raise SupervisorError("no fault to acknowledge", value=self.modes.mode.value,
                                  allowed=["FAULT"])
        problem = self._health()
        if problem:
            raise SupervisorError(f"cannot clear the fault yet: {problem}", value=problem)
        adopted, self._adopted = self._adopted, None
        if adopted is not None and adopted["primitive"]:
            name = adopted["primitive"]
            task = Task.from_dict({"name": name, "steps": [
                {"kind": "primitive", "primitive": name, "space": adopted["space"]}]},
                source="adopted")
            self._task = task
            self._task_name = name
            self._run_stiffness, self._run_feedforward = self.policy.stiffness(), False
            step = task.steps[0]
            self._step = StepRun(0, "PrimitiveStep", self._robot_time(), self.now,
                                 {"threshold": step.threshold, "timeout": step.timeout,
                                  "primitive": name}, started_epoch=self.wall)
            self._paused = adopted["paused"]
        return self._ack_job()

    def _ack_job(self: SupervisorCore) -> Job:
        if not self._paused:  # a paused runner is kept for resume; else hold the setpoint
            p = self.policy
            yield from self._generator(GeneratorOp.HOLD, stiffness=p.stiffness(),
                                       damping_ratio=p.damping())
        self.fault = ""
        self._go(Mode.IDLE, "fault acknowledged by the operator")
        if self._task is not None and self._step is not None:
            self._go(Mode.HOLD, f"fault acknowledged: task {self._task_name!r} held at step "
                     f"{self._step.index + 1} (resume, skip, abort)")
        return self.summary()


def _run_stiffness(value: Any, default: np.ndarray) -> np.ndarray:
    """A run's joint stiffness [N m / rad]: ``value`` (7 finite numbers in [0, 5000]) or
    ``default``."""
    if value is None:
        return default
    try:
        k = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        k = np.array([np.nan])
    if k.shape != (7,) or not np.all(np.isfinite(k)) or k.min() < 0.0 or k.max() > 5000.0:
        raise SupervisorError(f"run stiffness must be 7 numbers in [0, 5000] N m/rad, got "
                              f"{value!r}", value=value, allowed="7 values in [0, 5000]")
    return k


def _space(value: Any) -> Space:
    try:
        return Space(value)
    except ValueError:
        raise SupervisorError(f"unknown space {value!r}", value=value,
                              allowed=[s.value for s in Space]) from None
