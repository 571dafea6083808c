"""The generator's state machine: driver adoption, control requests, and one tick -> setpoint.

:class:`GeneratorMachine` is stepped by :class:`generator.core.GeneratorCore` (which owns the
clock, the command numbering and the messages). It reads the freshest DriverState, steps the
active Runner coupled to the measured position and TCP force, maps task-space output through
Pinocchio IK, and returns a :class:`Tick`. With nothing to run it holds a fixed setpoint (the
driver's own ``q_cmd`` when it went idle), so the driver's watchdog stays quiet and nothing
jumps. Every change of stiffness is blended over ``blend_time``; every motion starts from the
current setpoint.
"""

from __future__ import annotations

import collections
import math
from typing import NamedTuple

import numpy as np

from cdmp.errors import DmpError, GeneratorError, ProtocolError
from cdmp.protocol import (
    N_JOINTS,
    CanonicalMode,
    ClockMode,
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    GeneratorTelemetry,
    RetreatPolicy,
    Severity,
    Space,
    checks,
    decode,
)
from cdmp.protocol.checks import START_AHEAD_MAX
from cdmp.rate import RateStats
from cdmp.robot import iiwa14
from cdmp.robot.kinematics import Kinematics

from .blend import Blend
from .canonical import Coupling
from .contact import AWAY_TCP, ContactParams, away_from_contact
from .feedforward import FeedForward
from .handguide import HandGuidance
from .hold import HOLD_YIELD_MAX, HoldYield
from .primitive import Primitive
from .reaction import FIRST, SECOND, ContactReaction, runner_coupling
from .runner import Runner, RunnerState
from .validate import check_start, check_vector, run_options, select_space

__all__ = ["GeneratorMachine", "Tick", "DEFAULT_STIFFNESS", "DEFAULT_DAMPING",
           "LOCKSTEP_STALE", "RETREAT_POLICIES", "AWAY_TCP", "HOLD_YIELD_MAX", "START_AHEAD_MAX"]

DEFAULT_STIFFNESS = np.array(iiwa14.AUTONOMOUS_STIFFNESS)
"""The thesis's autonomous joint stiffness (Table 5.6) [N m / rad]."""
DEFAULT_DAMPING = np.array(iiwa14.DAMPING_RATIO)

LOCKSTEP_STALE = 10.0
"""A lockstep driver silent for this long is gone [s], as for the supervisor
(``SupervisorPolicy.stale_after_lockstep``): a silent lockstep driver has stopped its robot
clock, so nothing moves; a loaded machine stalled one for over 2 s. A dead driver is caught at
once by the supervisor's watch of its liveliness token (the supervisor then stops us)."""

STILL = 1e-4
"""A stopped motion is at rest once no joint of its setpoint moves faster than this [rad/s]:
its hold may take over without a velocity or acceleration step."""

RETREAT_POLICIES = tuple(RetreatPolicy)
"""``phase``: the thesis's latched negative decay rate (3.17), the DMP runs backwards in phase;
``retrace``: back out along the setpoints actually executed (:class:`RetreatPolicy`)."""

_RUNNER_TO_STATE = {
    RunnerState.RUNNING: GeneratorState.RUNNING,
    RunnerState.PAUSED: GeneratorState.PAUSED,
    RunnerState.COLLIDED: GeneratorState.COLLIDED,
    RunnerState.RETREATING: GeneratorState.RETREATING,
    RunnerState.STOPPED: GeneratorState.STOPPED,
    RunnerState.DONE: GeneratorState.DONE,
}
_HELD = (DriverStatus.HOLD, DriverStatus.FAULT)


class Tick(NamedTuple):
    """What one tick produced (the machine's own buffers: copy them to keep them)."""

    q_des: np.ndarray  # [rad]
    stiffness: np.ndarray  # [N m / rad]
    damping_ratio: np.ndarray  # [-]
    tau_ff: np.ndarray | None = None  # [N m], the RUN's ``feedforward`` option


def _clip_alpha(alpha: float) -> float:
    """The phase rate as published: within +-1e3 (a NaN stays NaN, as np.clip's)."""
    a = float(alpha)
    return a if -1e3 <= a <= 1e3 or a != a else (1e3 if a > 0.0 else -1e3)



class GeneratorMachine:
    """The generator's logic. Not thread-safe: drive it from the loop thread only.

    Faults: a stale driver (``stale_after``; ``LOCKSTEP_STALE`` in lockstep) stops the motion
    and the commands (NO_DRIVER), and RUN/HOLD/FOLLOW are refused until a fresh state comes;
    a driver that restarted (its seq began again, later stamps) or held the arm (watchdog,
    also when only a trip counter shows it) is re-adopted at its own setpoint; commands
    continue above the driver's last accepted ``seq`` (``seq_floor``), so a restarted
    generator is not refused as stale; the supervisor's liveliness token is watched
    (:meth:`on_alive`): losing it during a motion it started pauses that motion smoothly
    (``interrupted`` says so, for a restarted supervisor to adopt). HOLD and STOP ramp a
    moving primitive's speed to zero (its ``ramp_time``) instead of stopping it dead.

    Args:
        rate_hz: nominal tick rate [Hz] (the DMP step in real time).
        kinematics: a :class:`cdmp.robot.kinematics.Kinematics` for task-space primitives
            (loaded on first use when ``None``).
        stale_after: a DriverState older than this is stale [s] (monotonic clock).
        blend_time: impedance changes are blended over this time [s].
        max_history: how much executed path the ``retrace`` retreat can back out of [s].
        hold_contact: the reaction of a holding arm (IDLE) to a contact above
            ``hold_threshold`` [N] of TCP force (:class:`~generator.hold.HoldYield`: it
            gives way to what pushes it); ``None`` = hold stiffly.
    """

    def __init__(
        self,
        *,
        rate_hz: float = 1000.0,
        kinematics: Kinematics | None = None,
        stale_after: float = 0.25,
        blend_time: float = 0.5,
        max_history: float = 120.0,
        hold_contact: ContactParams | None = ContactParams(),  # noqa: B008 - frozen
        hold_threshold: float = 5.0,
    ) -> None:
        self.rate_hz = rate_hz
        self._kin = kinematics
        self.stale_after = stale_after
        self.blend_time = blend_time
        self.state = GeneratorState.NO_DRIVER
        self.message = "waiting for the driver"
        self.primitives: dict[str, Primitive] = {}
        self.counters: dict[str, int] = {}
        self._driver: DriverState | None = None
        self._driver_t = -math.inf  # monotonic arrival of the last state
        self._q_des = np.zeros(N_JOINTS)
        self._k = Blend(DEFAULT_STIFFNESS, blend_time)
        self._d = Blend(DEFAULT_DAMPING, blend_time)
        self._synced = False
        self._driver_dropped = False
        self.heartbeat = False  # the driver repeated its last state (see on_state)
        self._runner: Runner | None = None
        self._motion_name = ""
        self._space = Space.JOINT
        self._goal: np.ndarray | None = None
        self._y = np.zeros(N_JOINTS)
        self._force = 0.0
        self._error = 0.0
        self._manip = 0.0
        self._goal_distance = 0.0
        self._follow: HandGuidance | None = None
        self.events: list[tuple[str, str, Severity]] = []
        self.seq_floor = -1  # commands continue above the driver's last accepted seq
        self._alive_events: collections.deque = collections.deque()
        self._supervisor_up = False
        self._supervised = False  # the running motion was started under a live supervisor
        self.interrupted = ""  # why a supervised motion was halted (supervisor lost), or ""
        self._halting = ""  # a stop ramping the runner's speed to zero, then idle (why)
        self._ff: FeedForward | None = None  # the running motion's feed-forward torque
        self._react = ContactReaction(int(max_history * rate_hz), N_JOINTS, rate_hz,
                                      kinematics=lambda: self.kinematics, bump=self.bump,
                                      events=self.events)
        self._hold = None if hold_contact is None else HoldYield(
            hold_threshold, hold_contact, N_JOINTS, rate_hz, bump=self.bump,
            events=self.events)
        self._stopped_hold = False  # a stopped motion, still: the hold gives way (see tick)
        self._away_st: DriverState | None = None
        self._away_k = np.zeros(N_JOINTS)
        self._away_buf = np.zeros(N_JOINTS)
        self._away_tau = np.zeros(N_JOINTS)
        self._start_at = -math.inf  # [s, robot time] the RUN's motion starts (its start_at)
        self._pending_impedance: GeneratorControl | None = None  # its impedance, set then
        self._moved = math.inf  # [rad] the runner's setpoint moved last tick, at most a joint
        self._dt = 1.0 / rate_hz

    # --------------------------------------------------------------- inputs
    def bump(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def on_alive(self, process: str, up: bool) -> None:
        """Liveliness change of another process (safe from a Zenoh callback: only stores
        it; the loop thread applies it at its next call)."""
        self._alive_events.append((process, up))

    def _drain_alive(self) -> None:
        """Apply liveliness changes (loop thread). Losing the supervisor during a motion it
        started halts that motion smoothly: the supervisor is the safety monitor (collisions,
        stale state, faults), so nothing runs on unwatched. A primitive pauses (its speed
        ramps to zero, no jump, and it can be resumed by a restarted supervisor). Hand guidance
        goes on (the operator's hand moves the arm; stiffening it now would fight the hand),
        and so does a retreat under way (it moves away from contact and stops by itself). A
        token can also vanish for a moment on a starved machine (a link lease expiring): the
        pause is then resumed through the supervisor, which sees it and holds the task."""
        while self._alive_events:
            process, up = self._alive_events.popleft()
            if process != "supervisor":
                continue
            self._supervisor_up = up
            if up or not self._supervised:
                continue
            self._supervised = False
            runner = self._runner
            if runner is None or self._halting != "" or (
                self.state is not GeneratorState.RUNNING
            ):
                continue
            runner.pause()
            self.interrupted = (f"supervisor lost: {self._motion_name!r} paused at phase "
                                f"{runner.phase:.3f}")
            self.message = self.interrupted
            self.bump("supervisor_lost_halts")
            self.events.append(("supervisor_lost", self.interrupted, Severity.ERROR))

    def on_state_payload(self, payload: bytes, now: float) -> DriverState | None:
        """Decode a DriverState payload and take it (:meth:`on_state`); a bad one is counted
        (``bad_state``) and dropped."""
        try:
            st = decode(payload, DriverState)
        except ProtocolError as e:
            self.bump("bad_state")
            self.message = f"bad driver state dropped: {e}"
            return None
        return self.on_state(st, now)

    def on_state(self, st: DriverState, now: float) -> DriverState | None:
        """Take a DriverState that arrived at ``now`` [s, monotonic]; returns it if it is new.

        The same ``seq`` again is the driver's heartbeat (``heartbeat``; in lockstep it is
        waiting for a command). A state with an older ``seq`` is a reordered one (dropped,
        ``stale_state``) unless it was published later than the last one: then the driver
        restarted (its seq began again) and the generator stops any motion and re-adopts the
        new driver's setpoint.
        """
        last = self._driver
        if last is not None and st.seq == last.seq:
            # the driver re-sent its state: it is alive, and (in lockstep) waiting for us
            self._driver_t = now
            self.heartbeat = True
            self.bump("repeated_state")
            return None
        if last is not None and st.seq < last.seq:
            if st.stamp <= last.stamp:
                self.bump("stale_state")
                return None
            self.bump("driver_restarts")
            self._lose_driver("driver restarted: re-adopting its setpoint")
        prev = last.status if last is not None else None
        if st.status in _HELD and prev not in _HELD:
            self._driver_dropped = True
        elif last is not None and st.counters.get("watchdog_trips", 0) > (
            last.counters.get("watchdog_trips", 0)
        ):
            # a hold we never saw (a stalled link delivers only its newest state): the
            # driver dropped our commands all the same
            self._driver_dropped = True
        self._driver = st
        self._driver_t = now
        return st

    @property
    def driver(self) -> DriverState | None:
        """The newest DriverState taken, or None."""
        return self._driver

    @property
    def lockstep(self) -> bool:
        """The driver (fresh or stale) runs the robot clock in lockstep with our commands."""
        st = self._driver
        return st is not None and st.clock is ClockMode.LOCKSTEP

    def driver_fresh(self, now: float) -> bool:
        """A state arrived within ``stale_after`` (in lockstep within ``LOCKSTEP_STALE``:
        a simulation may pause for a render or a reset, or the VM for a while)."""
        st = self._driver
        if st is None:
            return False
        bound = self.stale_after if st.clock is not ClockMode.LOCKSTEP else max(
            self.stale_after, LOCKSTEP_STALE)
        return now - self._driver_t <= bound

    @property
    def kinematics(self) -> Kinematics:
        """The Pinocchio model of task-space primitives (loaded at the first call)."""
        if self._kin is None:
            self._kin = Kinematics.from_mjcf()
        return self._kin

    @property
    def q_des(self) -> np.ndarray:
        """The current joint setpoint [rad] (the machine's buffer: read, do not write)."""
        return self._q_des

    @property
    def space(self) -> Space:
        return self._space

    # --------------------------------------------------------------- control requests
    def handle(self, req: GeneratorControl, now: float) -> dict:
        """Apply one control request (loop thread); returns the reply's data.

        Raises:
            GeneratorError: the request is refused (the message says why, with the value).
            DmpError: a primitive, goal or coupling the DMP core refuses.
        """
        self._drain_alive()
        op = req.op
        if op is GeneratorOp.STATUS:
            return self.summary()
        if op is GeneratorOp.LOAD:
            return self._load(req)
        if op in (GeneratorOp.RUN, GeneratorOp.HOLD, GeneratorOp.FOLLOW) and not (
            self.driver_fresh(now)
        ):
            raise GeneratorError(
                "refusing to start: no fresh driver state (driver absent or stale)",
                value=op.value)
        if op in (GeneratorOp.RUN, GeneratorOp.FOLLOW, GeneratorOp.RESUME):
            self._supervised = self._supervisor_up
            self.interrupted = ""
        if op is GeneratorOp.RUN:
            return self._run(req)
        if op is GeneratorOp.HOLD:
            self._halt("hold requested")
            self._set_impedance(req)
            return self.summary()
        if op is GeneratorOp.FOLLOW:
            return self._start_follow(req)
        runner = self._runner
        if op is GeneratorOp.STOP:
            self._halt("stopped by request")
            return self.summary()
        if runner is None:
            raise GeneratorError(f"{op.value}: no primitive is running", value=op.value)
        if op is GeneratorOp.PAUSE:
            runner.pause()
        elif op is GeneratorOp.RESUME:
            if self._halting:
                raise GeneratorError(f"RESUME: the motion is stopping ({self._halting})",
                                     value=self._halting)
            runner.resume()
            self.message = f"running {self._motion_name!r} in {self._space} space"
        elif op is GeneratorOp.GOAL:
            if req.goal is None:
                raise GeneratorError("GOAL needs a goal")
            goal = check_vector(req.goal, "goal", self._y.shape[0])
            runner.set_goal(goal)
            self._goal = goal
        elif op is GeneratorOp.RETREAT:
            runner.retreat()
        return self.summary()

    def _load(self, req: GeneratorControl) -> dict:
        if not req.name:
            raise GeneratorError("LOAD needs a name")
        if req.primitive is None:
            raise GeneratorError("LOAD needs a primitive dict", value=req.name)
        prim = Primitive.from_dict(req.primitive)
        self.primitives[req.name] = prim
        return {"loaded": req.name, "groups": list(prim.layout.names)}

    def _run(self, req: GeneratorControl) -> dict:
        prim, space = select_space(self.primitives, req.name, req.space)
        start = check_start(req.start, self._current_y(space))
        try:
            coupling = Coupling(**(req.coupling or {}))
        except TypeError as e:
            raise DmpError(f"bad coupling parameters: {e}", value=req.coupling) from None
        policy, feedforward, contact, start_at = run_options(req.options)
        now = self._driver.robot_time  # (handle() takes a RUN only with a fresh driver state)
        start_at = checks.start_at(start_at, GeneratorError, now)
        goal = None if req.goal is None else np.asarray(req.goal, dtype=float)
        runner = prim.runner(start=start, goal=goal, tau=req.tau,
                             coupling=runner_coupling(coupling, contact))
        self._runner = runner
        self._stopped_hold, self._moved = False, math.inf
        self._ff = FeedForward(self.kinematics, self._q_des) if feedforward else None
        self._react.begin(req.name, policy, coupling.retreat_time, contact,
                          coupling.force_threshold, coupling.mode is CanonicalMode.AUTONOMOUS
                          and coupling.force_threshold is not None)
        self._motion_name = req.name
        self._space = space
        self._y = np.array(runner.y, dtype=float)
        self._goal = np.array(runner.goal, dtype=float)
        self._follow = None
        self._halting = ""  # (a stop still ramping the motion this one replaces is over)
        self._start_at = -math.inf if start_at is None or now >= start_at else start_at
        # the impedance's blend starts with the motion: a RUN with a start_at is then the same
        # motion however early it came (its blend began at its arrival, and its first run of a
        # launch, which loads the primitive, came later than the next ones)
        self._pending_impedance = req if now < self._start_at else None
        if self._pending_impedance is None:
            self._set_impedance(req)
        self.state = GeneratorState.RUNNING
        self.message = f"running {req.name!r} in {space} space"
        if start_at is not None and now > start_at:  # (it starts at once: say how late)
            self.bump("late_starts")
            self.events.append(("start_late", f"{req.name}: the RUN came at robot time "
                                f"{now:.3f} s, {now - start_at:.3f} s after its start_at: "
                                "starting at once", Severity.WARNING))
        elif start_at is not None:
            self.message += f", from robot time {start_at:.3f} s"
        self.events.append(("motion_start", self.message, Severity.INFO))
        return self.summary()

    def _start_follow(self, req: GeneratorControl) -> dict:
        opts = dict(req.options or {})
        try:  # build it first: a bad request must leave the running motion alone
            follow = HandGuidance(cycle=1.0 / self.rate_hz, **opts)
        except (TypeError, ValueError) as e:
            raise GeneratorError(f"bad FOLLOW options {sorted(opts)}: {e}",
                                 value=sorted(opts)) from None
        self._runner = self._ff = None
        self._no_start()
        self._stopped_hold = False
        self._follow = follow
        follow.reset(self._q_des)
        self._set_impedance(req)
        self.state = GeneratorState.FOLLOW
        self.message = "following the measured pose (hand guidance)"
        return self.summary()

    def _set_impedance(self, req: GeneratorControl) -> None:
        if req.stiffness is not None:
            self._k.target(req.stiffness)
        if req.damping_ratio is not None:
            self._d.target(np.clip(req.damping_ratio, 0.1, 1.0))

    def _current_y(self, space: Space) -> np.ndarray:
        if space is Space.TASK:
            pos, quat = self.kinematics.fk(self._q_des)
            return np.concatenate([pos, quat])
        return self._q_des.copy()

    def _away(self) -> np.ndarray:
        """A hold's way out of a push: along the external torque of the state it last saw
        (:func:`~generator.contact.away_from_contact`), not the arm's lag behind a setpoint
        that a release (or the hold's own last yield) has just moved off the obstacle."""
        st, hold = self._away_st, self._hold
        tau = self._away_tau
        np.subtract(st.tau_ext, hold.tau_base, out=tau)  # (its level with nothing pushing)
        return away_from_contact(tau, self._away_k, hold.release.params.backoff_max,
                                 self.kinematics.jacobian(st.q)[:3], self._away_buf)

    def _motion_still(self) -> bool:
        """STOPPED by the motion itself and at rest, with the contact reaction on: the
        retrace finished, or the phase retreat's runner ramped to rest, or a second
        contact's release arrived (not a STOP or HOLD still ramping down: that goes idle
        once still)."""
        if self._stopped_hold:
            return True
        react = self._react
        if self.state is not GeneratorState.STOPPED or self._halting or react.release is None:
            return False  # (a run with the thesis's mechanism alone holds stiffly, as its)
        if react.release.releasing:
            return False
        if react.stopped:
            return True
        if self._moved > STILL * self._dt:  # (a task-space setpoint: the IK converging)
            return False
        if react.path.retracing:
            return react.done
        return self._runner.state is RunnerState.STOPPED and self._runner.speed == 0.0

    def _to_idle(self, why: str) -> None:
        holding, self._stopped_hold = self._stopped_hold, False
        if self._hold is not None:  # (a stopped hold's yield in flight goes on from here)
            self._hold.take_over(self._q_des, self._hold.release if holding else (
                self._react.release), contact=holding and self._hold.after_contact)
        self._runner = self._ff = None
        self._no_start()
        self._react.end()
        self._follow = None
        self._halting = ""
        self.state = GeneratorState.IDLE
        self.message = why

    def _halt(self, why: str) -> None:
        """Stop the motion without a velocity step: a moving runner's speed ramps to zero
        (its ``ramp_time``) and the generator goes idle once it is still; anything else goes
        idle at once, holding the current setpoint (a stopped motion's hold included); so does
        the thesis's retrace (one recorded setpoint per tick). The contact reaction's retrace
        brakes through its speed filter first
        (:meth:`~generator.reaction.ContactReaction.brake`), then goes idle."""
        runner = self._runner
        if self._stopped_hold or self._start_at > -math.inf:
            self._to_idle(why)  # at rest, holding (its runner no longer stepped), or not begun
            return
        if runner is not None and self._react.gliding:
            self._react.brake()
            self._halting = why
            self.state = GeneratorState.STOPPED
            self.message = f"{why}: braking the retrace"
            return
        if runner is None or runner.speed == 0.0 or self._react.path.retracing or (
            self.state is GeneratorState.DONE
        ):
            self._to_idle(why)  # still, at its goal, or retracing recorded setpoints
            return
        runner.stop()
        self._halting = why
        self.state = GeneratorState.STOPPED
        self.message = f"{why}: stopping"

    def _no_start(self) -> None:
        """No RUN waits for its ``start_at`` (nor its impedance for the start)."""
        self._pending_impedance, self._start_at = None, -math.inf

    def _contact_before_start(self, why: str) -> None:
        """A contact while a RUN waits for its ``start_at``: it never starts. The motion is
        STOPPED where it is (nothing moved: the supervisor retreats and holds, a resume runs
        the step again), and the arm then holds as a stopped motion does, giving way."""
        self._no_start()
        self._runner.stop()
        self.state = GeneratorState.STOPPED
        self.bump("start_contacts")
        self.message = f"{self._motion_name!r}: contact before its start ({why})"
        self.events.append(("runner_stopped", f"{self._motion_name}: contact before its "
                            f"start ({why}): not started", Severity.WARNING))

    def _lose_driver(self, why: str) -> None:
        """No usable driver (stale, or a new instance): stop commanding and forget the sync."""
        if self.state is not GeneratorState.NO_DRIVER:
            self.events.append(("driver_lost", f"{why}: not commanding", Severity.ERROR))
            if self._runner is not None:
                self._runner.stop()
        self._runner = self._ff = None
        self._no_start()
        self._react.end()
        self._follow = None
        self._halting = ""
        self._stopped_hold = False
        if self._hold is not None:  # the setpoint comes from the driver at the next sync
            self._hold.take_over(self._q_des, None)
        self.state = GeneratorState.NO_DRIVER
        self.message = why
        self._synced = False
        self._driver_dropped = False

    def summary(self) -> dict:
        """The reply of every accepted request: state, primitive, phase, what is loaded."""
        r = self._runner
        return {
            "state": self.state.value,
            "primitive": self._motion_name if r is not None else "",
            "phase": float(r.phase) if r is not None else 0.0,
            "alpha": float(r.alpha) if r is not None else 0.0,
            "loaded": sorted(self.primitives),
            "message": self.message,
            "space": self._space.value,
            "interrupted": self.interrupted,
        }

    # --------------------------------------------------------------- the tick
    def idle(self, now: float) -> Tick | None:
        """A loop pass with no new state to integrate (lockstep): watch the driver's freshness
        and, for a driver that is fresh but not yet adopted (started or restarted), return
        the hold setpoint that adopts it (a lockstep driver advances only on a command)."""
        self._drain_alive()
        st = self._driver
        if st is None or not self.driver_fresh(now):
            if self.state is not GeneratorState.NO_DRIVER:
                self._lose_driver("no fresh driver state")
            return None
        if self._synced:
            return None
        return self.tick(0.0, now)

    def tick(self, dt: float, now: float) -> Tick | None:
        """One generator tick of ``dt`` [s]. Returns the setpoint to publish, or None (no
        driver)."""
        self._drain_alive()
        st = self._driver
        if st is None or not self.driver_fresh(now):
            if self.state is not GeneratorState.NO_DRIVER:
                self._lose_driver("no fresh driver state")
            self.message = "waiting for the driver"
            return None
        held = st.status in _HELD
        if not self._synced:
            # adopt what the driver applies: starting from anything else would jump
            self._q_des[:] = st.q_cmd
            self._to_idle("holding the driver's setpoint")
            self._synced = True
            self.seq_floor = st.last_command_seq
        elif self._driver_dropped:
            # the driver stopped following us (watchdog, guard, FRI): stop and adopt its hold
            if self._runner is not None or self._follow is not None:
                if self._runner is not None:
                    self._runner.stop()
                self.events.append(("driver_hold", f"driver {st.status.value}: {st.reason}",
                                    Severity.WARNING))
            self._q_des[:] = st.q_cmd
            self._to_idle(f"driver {st.status.value}: {st.reason}")
        elif held and self.state is GeneratorState.IDLE:
            self._q_des[:] = st.q_cmd
            if self._hold is not None:  # a yield in flight would resume from before
                self._hold.take_over(self._q_des, None)
        self._driver_dropped = False
        k = self._k.step(dt)
        d = self._d.step(dt)
        wrench = st.wrench_tcp
        self._force = math.sqrt(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)
        if self._hold is not None and bool(st.grasped) != self._hold.grasping:
            self._hold.set_grasping(st.grasped)  # what it holds is its load: it tares
        if self._follow is not None:
            q, k_override = self._follow.step(st.q, self._q_des, k)
            self._q_des[:] = q
            if k_override is not None:
                k = k_override
        elif self._runner is not None and dt > 0.0:
            if self._start_at > -math.inf:  # a RUN with a start_at, not begun yet
                if st.robot_time < self._start_at:
                    mon = self._react.monitor
                    if mon is not None and mon.step(dt, self._force):
                        self._contact_before_start(mon.why)  # (then it holds, giving way)
                    return Tick(self._q_des, k, d)
                self._start_at = -math.inf  # its start: the impedance's blend begins now
                if self._pending_impedance is not None:
                    self._set_impedance(self._pending_impedance)
                    self._pending_impedance = None
            if self._hold is not None and self._motion_still():
                # a retreat (or a second contact's release) has come to rest: the motion is
                # over (a resume runs the step again from here), so the arm holds as when
                # idle and gives way to what pushes it (a hand that goes on moving into it,
                # the soft obstacle it left pressed), not the runner's stiff setpoint
                if not self._stopped_hold:
                    self._hold.take_over(self._q_des, None, contact=self._react.has_held)
                    self._stopped_hold = True
                if held:  # the driver holds: adopt its setpoint, as when idle
                    self._q_des[:] = st.q_cmd
                    self._hold.take_over(self._q_des, None, contact=self._hold.after_contact)
                else:
                    self._away_st, self._away_k = st, k
                    self._hold.step(dt, self._q_des, st.q, self._force, self._away,
                                    st.tau_ext, wrench)
                return Tick(self._q_des, k, d)
            before = self._away_buf  # (free until a yield: the last tick's setpoint)
            np.copyto(before, self._q_des)
            self._step_runner(dt, st)
            np.subtract(self._q_des, before, out=before)
            np.abs(before, out=before)
            self._moved = float(before.max())
            ff = self._ff  # not while retracing the recorded setpoints, nor after a release
            react = self._react
            tau_ff = ff.step(self._q_des, dt, k, d) if ff and not react.path.retracing and not (
                react.releasing) else None
            if self._halting and (react.done if react.path.retracing else (
                self._runner.speed == 0.0
            )):
                self._to_idle(self._halting)
            return Tick(self._q_des, k, d, tau_ff)
        elif self._hold is not None and self.state is GeneratorState.IDLE and not held and (
            dt > 0.0
        ):
            self._away_st, self._away_k = st, k
            self._hold.step(dt, self._q_des, st.q, self._force, self._away,
                                    st.tau_ext, wrench)
        return Tick(self._q_des, k, d)

    def _step_runner(self, dt: float, st: DriverState) -> None:
        runner, react = self._runner, self._react
        k = self._k.value
        if react.path.retracing:
            if react.check(dt, st, self._force, k, self._q_des, runner, bool(self._halting)) \
                    == SECOND:
                self.state = GeneratorState.STOPPED
            if not react.step_retrace(dt, self._q_des) and (
                self.state is not GeneratorState.STOPPED
            ):
                self.state = GeneratorState.STOPPED
                self.events.append(("runner_stopped", f"{self._motion_name}: retrace finished "
                                    f"after {react.path.t:.2f} s", Severity.WARNING))
            return
        react.path.record(self._q_des)
        hit = react.check(dt, st, self._force, k, self._q_des, runner, bool(self._halting))
        if hit == SECOND:
            self.state = GeneratorState.STOPPED
        direct = hit == FIRST
        task = self._space is Space.TASK
        measured = st.tcp_pose if task else st.q
        y, _, _ = runner.step(dt, measured=measured, force=self._force)
        if direct and runner.state is RunnerState.RUNNING:
            runner.collide()  # (unless its own law collided, or stopped it at the very start)
        rel = react.release
        collided = direct or runner.state is RunnerState.COLLIDED
        if collided and rel is not None and not rel.stop:
            react.start_release(st, self._q_des, k, react.monitor.why if direct else (
                f"collision at phase {runner.phase:.3f}"))
        self._y = y
        releasing = react.releasing
        if task:
            q_from = react.q_virt if releasing else self._q_des
            q_next, info = self.kinematics.ik_step(q_from, y[:3], y[3:7], dt)
            self._manip = float(getattr(info, "manipulability", 0.0))
            if releasing:
                react.q_virt[:] = q_next
                rel.apply(dt, q_next, self._q_des)
            else:
                self._q_des[:] = q_next
            tcp = st.tcp_pose[:3].tolist()  # (math.dist on 3 floats: no numpy temporaries)
            self._goal_distance = math.dist(tcp, self._goal[:3].tolist())
            self._error = math.dist(tcp, y[:3].tolist())
        else:
            if releasing:
                rel.apply(dt, y, self._q_des)
            else:
                self._q_des[:] = y
            self._goal_distance = float(np.max(np.abs(st.q - self._goal)))
            self._error = float(np.max(np.abs(st.q - y)))
        if self.state is GeneratorState.STOPPED and react.stopped:
            return  # a second contact stopped the retreat: the release holds
        if react.policy is RetreatPolicy.PHASE and runner.state is RunnerState.RETREATING and (
            react.step_phase_retreat(dt, self._q_des)
        ):  # retreat_time has passed and the TCP is clear (generator.contact, item 4)
            runner.stop()
        state = _RUNNER_TO_STATE[runner.state]
        if react.policy is RetreatPolicy.RETRACE and state in (GeneratorState.COLLIDED,
                                                               GeneratorState.RETREATING):
            react.take_over(releasing)  # retrace the executed path, not the phase reversal
            self.events.append(("runner_collided", f"{self._motion_name}: collision at phase "
                                f"{runner.phase:.3f}, retracing the executed path",
                                Severity.WARNING))
            self.state = GeneratorState.RETREATING
            return
        if state is not self.state:
            self.events.append((f"runner_{state.value.lower()}",
                                f"{self._motion_name}: {state.value} at phase "
                                f"{runner.phase:.3f}", Severity.WARNING if state in (
                                    GeneratorState.COLLIDED, GeneratorState.RETREATING)
                                else Severity.INFO))
            self.state = state

    # --------------------------------------------------------------- outputs
    def status(self, seq: int, stamp: float, stats: RateStats) -> GeneratorStatus:
        """The status message at wall time ``stamp`` [s], with the loop's rate ``stats``."""
        r = self._runner
        return GeneratorStatus(
            seq=seq, stamp=stamp, state=self.state,
            primitive=self._motion_name if r is not None else "",
            space=self._space.value, phase=float(r.phase) if r is not None else 0.0,
            alpha=_clip_alpha(r.alpha) if r is not None else 0.0,
            rate_hz=self.rate_hz, tick_period_us_mean=stats.period_us_mean,
            jitter_us_p99=max(stats.jitter_us_p99, 0.0), overruns=stats.overruns,
            ticks=stats.ticks, driver_fresh=self.state is not GeneratorState.NO_DRIVER,
            goal_distance=self._goal_distance, message=self.message[:256],
            counters=dict(self.counters),
        )

    def telemetry(self, seq: int, stamp: float) -> GeneratorTelemetry:
        """The telemetry sample at wall time ``stamp`` [s]."""
        st = self._driver
        r = self._runner
        return GeneratorTelemetry(
            seq=seq, stamp=stamp, robot_time=st.robot_time if st else 0.0,
            state=self.state, phase=float(r.phase) if r is not None else 0.0,
            alpha=_clip_alpha(r.alpha) if r is not None else 0.0,
            q_des=self._q_des, q=st.q if st is not None else self._q_des,
            y=self._y, force=self._force, error=self._error, manipulability=self._manip,
        )
