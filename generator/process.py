"""The generator process: a fixed-rate loop that turns primitives into joint setpoints.

:class:`GeneratorCore` is the pure logic (stepped on DriverStates, answering GeneratorControl
requests, returning setpoints); :func:`run` is the thin shell that wires it to Zenoh.

Each tick the core reads the freshest DriverState, steps the active Runner coupled to the
measured position and TCP force, maps task-space output through Pinocchio IK, and returns a
JointCommand. With nothing to run it holds a fixed setpoint (the driver's own ``q_cmd`` when
it went idle), so the driver's watchdog stays quiet and nothing jumps. Every change of
stiffness is blended over ``blend_time``; every motion starts from the current setpoint.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import math
import resource
import threading
import time
from dataclasses import dataclass

import numpy as np

from cdmp.bus import Bus, RequestQueue
from cdmp.errors import CdmpError, DmpError, ProtocolError, SupervisorError
from cdmp.protocol import (
    N_JOINTS,
    ClockMode,
    DriverState,
    DriverStatus,
    Event,
    GeneratorControl,
    GeneratorOp,
    GeneratorState,
    GeneratorStatus,
    GeneratorTelemetry,
    JointCommand,
    ProcessStats,
    Severity,
    decode,
    encode,
)
from cdmp.rate import Rate
from cdmp.rt import freeze_heap, install_stop_signals, realtime_priority, tune_gil

__all__ = ["GeneratorCore", "Tick", "run", "main"]

log = logging.getLogger(__name__)

DEFAULT_STIFFNESS = np.array([300.0, 150.0, 150.0, 150.0, 150.0, 150.0, 150.0])
"""The thesis's autonomous joint stiffness (Table 5.6) [N m / rad]."""
DEFAULT_DAMPING = np.full(N_JOINTS, 0.9)

LOCKSTEP_STALE = 2.0
"""A lockstep driver silent for this long is gone [s] (the supervisor uses the same bound)."""

RETREAT_POLICIES = ("phase", "retrace")
"""``phase``: the thesis's latched negative decay rate (3.17), the DMP runs backwards in phase;
``retrace``: back out along the setpoints actually executed."""

_RUNNER_TO_STATE = {
    "RUNNING": GeneratorState.RUNNING,
    "PAUSED": GeneratorState.PAUSED,
    "COLLIDED": GeneratorState.COLLIDED,
    "RETREATING": GeneratorState.RETREATING,
    "STOPPED": GeneratorState.STOPPED,
    "DONE": GeneratorState.DONE,
}


@dataclass
class Tick:
    """What one tick produced."""

    q_des: np.ndarray
    stiffness: np.ndarray
    damping_ratio: np.ndarray


class _Blend:
    """Linear blend of an impedance vector towards a target over ``duration`` [s]."""

    def __init__(self, value: np.ndarray, duration: float) -> None:
        self.value = np.array(value, dtype=float)
        self._from = self.value.copy()
        self._to = self.value.copy()
        self._duration = duration
        self._t = duration

    def target(self, to: np.ndarray, duration: float | None = None) -> None:
        to = np.asarray(to, dtype=float)
        if np.array_equal(to, self._to):
            return
        self._from[:] = self.value
        self._to = to.copy()
        self._t = 0.0
        if duration is not None:
            self._duration = duration

    def step(self, dt: float) -> np.ndarray:
        if self._t < self._duration:
            self._t = min(self._t + dt, self._duration)
            a = self._t / self._duration if self._duration > 0 else 1.0
            np.multiply(self._from, 1.0 - a, out=self.value)
            self.value += a * self._to
        else:
            self.value[:] = self._to
        return self.value


class GeneratorCore:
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
        stale_after: a DriverState older than this is stale [s] (wall clock).
        blend_time: impedance changes are blended over this time [s].
        max_history: how much executed path the ``retrace`` retreat can back out of [s].
    """

    def __init__(
        self,
        *,
        rate_hz: float = 1000.0,
        kinematics=None,
        stale_after: float = 0.25,
        blend_time: float = 0.5,
        max_history: float = 120.0,
    ) -> None:
        self.rate_hz = rate_hz
        self._kin = kinematics
        self.stale_after = stale_after
        self.blend_time = blend_time
        self.state = GeneratorState.NO_DRIVER
        self.message = "waiting for the driver"
        self.primitives: dict[str, object] = {}
        self.counters: dict[str, int] = {}
        self._driver: DriverState | None = None
        self._driver_t = -math.inf  # monotonic arrival of the last state
        self._q_des = np.zeros(N_JOINTS)
        self._k = _Blend(DEFAULT_STIFFNESS, blend_time)
        self._d = _Blend(DEFAULT_DAMPING, blend_time)
        self._synced = False
        self._driver_dropped = False
        self.heartbeat = False  # the driver repeated its last state (see on_state_payload)
        self._runner = None
        self._motion_name = ""
        self._space = "joint"
        self._goal: np.ndarray | None = None
        self._y = np.zeros(N_JOINTS)
        self._force = 0.0
        self._error = 0.0
        self._manip = 0.0
        self._goal_distance = 0.0
        self._follow = None
        self.events: list[tuple[str, str, Severity]] = []
        self._policy = "phase"
        self._retreat_time: float | None = None
        self._hist = np.zeros((int(max_history * rate_hz), N_JOINTS))  # executed setpoints
        self._hist_n = 0
        self._retrace_i = -1
        self._retrace_t = 0.0
        self.seq_floor = -1  # commands continue above the driver's last accepted seq
        self._alive_events: collections.deque = collections.deque()
        self._supervisor_up = False
        self._supervised = False  # the running motion was started under a live supervisor
        self.interrupted = ""  # why a supervised motion was halted (supervisor lost), or ""
        self._halting = ""  # a stop ramping the runner's speed to zero, then idle (why)

    # --------------------------------------------------------------- inputs
    def bump(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def on_alive(self, process: str, up: bool) -> None:
        """Liveliness change of another process (Zenoh callback: only stores it)."""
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
            if runner is not None and self._halting == "" and (
                self.state is GeneratorState.RUNNING
            ):
                runner.pause()
                self.interrupted = (f"supervisor lost: {self._motion_name!r} paused at phase "
                                    f"{runner.phase:.3f}")
            else:
                continue
            self.message = self.interrupted
            self.bump("supervisor_lost_halts")
            self.events.append(("supervisor_lost", self.interrupted, Severity.ERROR))

    def on_state_payload(self, payload: bytes, now: float) -> DriverState | None:
        """Decode a DriverState payload; a bad one is counted and dropped.

        A state with an older ``seq`` is a reordered one (dropped, ``stale_state``) unless it
        was published later than the last one: then the driver restarted (its seq began
        again) and the generator stops any motion and re-adopts the new driver's setpoint.
        """
        try:
            st = decode(payload, DriverState)
        except ProtocolError as e:
            self.bump("bad_state")
            self.message = f"bad driver state dropped: {e}"
            return None
        if self._driver is not None and st.seq == self._driver.seq:
            # the driver re-sent its state: it is alive, and (in lockstep) waiting for us
            self._driver_t = now
            self.heartbeat = True
            self.bump("repeated_state")
            return None
        if self._driver is not None and st.seq < self._driver.seq:
            if st.stamp <= self._driver.stamp:
                self.bump("stale_state")
                return None
            self.bump("driver_restarts")
            self._lose_driver("driver restarted: re-adopting its setpoint")
        prev = self._driver.status if self._driver is not None else None
        if st.status in (DriverStatus.HOLD, DriverStatus.FAULT) and prev not in (
            DriverStatus.HOLD, DriverStatus.FAULT
        ):
            self._driver_dropped = True
        elif prev is not None and st.counters.get("watchdog_trips", 0) > (
            self._driver.counters.get("watchdog_trips", 0)
        ):
            # a hold we never saw (a stalled link delivers only its newest state): the
            # driver dropped our commands all the same
            self._driver_dropped = True
        self._driver = st
        self._driver_t = now
        return st

    @property
    def driver(self) -> DriverState | None:
        return self._driver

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
    def kinematics(self):
        if self._kin is None:
            from cdmp.robot.kinematics import Kinematics

            self._kin = Kinematics.from_mjcf()
        return self._kin

    # --------------------------------------------------------------- control requests
    def handle(self, req: GeneratorControl, now: float) -> dict:
        """Apply one control request (loop thread). Raises CdmpError with a clear message."""
        self._drain_alive()
        op = req.op
        if op is GeneratorOp.STATUS:
            return self.summary()
        if op is GeneratorOp.LOAD:
            return self._load(req)
        if op in (GeneratorOp.RUN, GeneratorOp.HOLD, GeneratorOp.FOLLOW) and not (
            self.driver_fresh(now)
        ):
            raise SupervisorError(
                "refusing to start: no fresh driver state (driver absent or stale)"
            )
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
            raise SupervisorError(f"{op.value}: no primitive is running", value=op.value)
        if op is GeneratorOp.PAUSE:
            runner.pause()
        elif op is GeneratorOp.RESUME:
            if self._halting:
                raise SupervisorError(f"RESUME: the motion is stopping ({self._halting})")
            runner.resume()
            self.message = f"running {self._motion_name!r} in {self._space} space"
        elif op is GeneratorOp.GOAL:
            if req.goal is None:
                raise SupervisorError("GOAL needs a goal")
            goal = self._check_vector(req.goal, "goal")
            runner.set_goal(goal)
            self._goal = goal
        elif op is GeneratorOp.RETREAT:
            runner.retreat()
        return self.summary()

    def _load(self, req: GeneratorControl) -> dict:
        from generator import Primitive

        if not req.name:
            raise SupervisorError("LOAD needs a name")
        if req.primitive is None:
            raise SupervisorError("LOAD needs a primitive dict")
        prim = Primitive.from_dict(req.primitive)
        self.primitives[req.name] = prim
        return {"loaded": req.name, "groups": list(prim.layout.names)}

    def _select(self, name: str, space: str):
        prim = self.primitives.get(name)
        if prim is None:
            raise SupervisorError(
                f"unknown primitive {name!r}", value=name, allowed=sorted(self.primitives)
            )
        names = prim.layout.names
        if space == "joint":
            if "joints" not in names:
                raise SupervisorError(f"primitive {name!r} has no 'joints' group",
                                      allowed=list(names))
            return prim.select("joints") if len(names) > 1 else prim
        if space == "task":
            missing = {"position", "quaternion"} - set(names)
            if missing:
                raise SupervisorError(
                    f"primitive {name!r} lacks {sorted(missing)} for task space",
                    allowed=list(names),
                )
            return prim.select("position", "quaternion")
        raise SupervisorError(f"unknown space {space!r}", value=space, allowed=["joint", "task"])

    def _check_vector(self, v: np.ndarray, what: str) -> np.ndarray:
        n = self._y.shape[0]
        v = np.asarray(v, dtype=float).ravel()
        if v.shape[0] != n:
            raise SupervisorError(f"{what} has {v.shape[0]} values, the running space has {n}")
        return v

    def _run(self, req: GeneratorControl) -> dict:
        from generator import Coupling

        prim = self._select(req.name, req.space)
        start_now = self._current_y(req.space)
        start = start_now if req.start is None else np.asarray(req.start, float)
        if start.shape != start_now.shape:
            raise SupervisorError(f"start has {start.shape[0]} values, space has "
                                  f"{start_now.shape[0]}")
        if np.max(np.abs(start - start_now)) > 0.05:
            raise SupervisorError(
                "start override is more than 0.05 away from the current setpoint: "
                "the robot would jump", value=float(np.max(np.abs(start - start_now))),
            )
        try:
            coupling = Coupling(**(req.coupling or {}))
        except TypeError as e:
            raise DmpError(f"bad coupling parameters: {e}") from None
        options = dict(req.options or {})
        unknown = set(options) - {"retreat"}
        if unknown:
            raise SupervisorError(f"unknown RUN options {sorted(unknown)}", allowed=["retreat"])
        policy = options.get("retreat", "phase")
        if policy not in RETREAT_POLICIES:
            raise SupervisorError(f"unknown retreat policy {policy!r}", value=policy,
                                  allowed=list(RETREAT_POLICIES))
        goal = None if req.goal is None else np.asarray(req.goal, dtype=float)
        runner = prim.runner(start=start, goal=goal, tau=req.tau, coupling=coupling)
        self._policy = policy
        self._retreat_time = coupling.retreat_time
        self._hist_n = 0
        self._retrace_i = -1
        self._runner = runner
        self._motion_name = req.name
        self._space = req.space
        self._y = np.array(runner.y, dtype=float)
        self._goal = np.array(runner.goal if hasattr(runner, "goal") else prim.goal, float)
        self._follow = None
        self._set_impedance(req)
        self.state = GeneratorState.RUNNING
        self.message = f"running {req.name!r} in {req.space} space"
        self.events.append(("motion_start", self.message, Severity.INFO))
        return self.summary()

    def _start_follow(self, req: GeneratorControl) -> dict:
        from generator.handguide import HandGuidance

        opts = dict(req.options or {})
        try:  # build it first: a bad request must leave the running motion alone
            follow = HandGuidance(cycle=1.0 / self.rate_hz, **opts)
        except (TypeError, ValueError) as e:
            raise SupervisorError(f"bad FOLLOW options {sorted(opts)}: {e}") from None
        self._runner = None
        self._follow = follow
        self._follow.reset(self._q_des)
        self._set_impedance(req)
        self.state = GeneratorState.FOLLOW
        self.message = "following the measured pose (hand guidance)"
        return self.summary()

    def _set_impedance(self, req: GeneratorControl) -> None:
        if req.stiffness is not None:
            self._k.target(req.stiffness)
        if req.damping_ratio is not None:
            self._d.target(np.clip(req.damping_ratio, 0.1, 1.0))

    def _current_y(self, space: str) -> np.ndarray:
        if space == "task":
            pos, quat = self.kinematics.fk(self._q_des)
            return np.concatenate([pos, quat])
        return self._q_des.copy()

    def _to_idle(self, why: str) -> None:
        self._runner = None
        self._follow = None
        self._halting = ""
        self.state = GeneratorState.IDLE
        self.message = why

    def _halt(self, why: str) -> None:
        """Stop the motion without a velocity step: a moving runner's speed ramps to zero
        (its ``ramp_time``) and the generator goes idle once it is still; anything else goes
        idle at once, holding the current setpoint."""
        runner = self._runner
        if runner is None or runner.speed == 0.0 or self._retrace_i >= 0 or (
            self.state is GeneratorState.DONE
        ):
            self._to_idle(why)  # still, at its goal, or retracing recorded setpoints
            return
        runner.stop()
        self._halting = why
        self.state = GeneratorState.STOPPED
        self.message = f"{why}: stopping"

    def _lose_driver(self, why: str) -> None:
        """No usable driver (stale, or a new instance): stop commanding and forget the sync."""
        if self.state is not GeneratorState.NO_DRIVER:
            self.events.append(("driver_lost", f"{why}: not commanding", Severity.ERROR))
            if self._runner is not None:
                self._runner.stop()
        self._runner = None
        self._follow = None
        self._halting = ""
        self.state = GeneratorState.NO_DRIVER
        self.message = why
        self._synced = False
        self._driver_dropped = False

    def summary(self) -> dict:
        r = self._runner
        return {
            "state": self.state.value,
            "primitive": self._motion_name if r is not None else "",
            "phase": float(r.phase) if r is not None else 0.0,
            "alpha": float(r.alpha) if r is not None else 0.0,
            "loaded": sorted(self.primitives),
            "message": self.message,
            "space": self._space,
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
        """One generator tick. Returns the setpoint to publish, or None (no driver)."""
        self._drain_alive()
        st = self._driver
        if st is None or not self.driver_fresh(now):
            if self.state is not GeneratorState.NO_DRIVER:
                self._lose_driver("no fresh driver state")
            self.message = "waiting for the driver"
            return None
        held = st.status in (DriverStatus.HOLD, DriverStatus.FAULT)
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
        self._driver_dropped = False
        k = self._k.step(dt)
        d = self._d.step(dt)
        wrench = st.wrench_tcp
        self._force = math.sqrt(wrench[0] ** 2 + wrench[1] ** 2 + wrench[2] ** 2)
        if self._follow is not None:
            q, k_override = self._follow.step(st.q, self._q_des, k)
            self._q_des[:] = q
            if k_override is not None:
                k = k_override
        elif self._runner is not None and dt > 0.0:
            self._step_runner(dt, st)
            if self._halting and self._runner.speed == 0.0:
                self._to_idle(self._halting)
        return Tick(self._q_des, k, d)

    def _step_retrace(self, dt: float) -> None:
        """Back out along the executed path: the recorded setpoints, newest first, one per
        tick (the forward speed, mirrored), for ``retreat_time`` or back to the start."""
        self._retrace_t += dt
        if self._retrace_i > 0 and (self._retreat_time is None
                                    or self._retrace_t < self._retreat_time):
            self._retrace_i -= 1
            self._q_des[:] = self._hist[self._retrace_i]
        elif self.state is not GeneratorState.STOPPED:
            self.state = GeneratorState.STOPPED
            self.events.append(("runner_stopped", f"{self._motion_name}: retrace finished "
                                f"after {self._retrace_t:.2f} s", Severity.WARNING))

    def _step_runner(self, dt: float, st: DriverState) -> None:
        runner = self._runner
        if self._retrace_i >= 0:
            self._step_retrace(dt)
            return
        if self._hist_n < self._hist.shape[0]:
            self._hist[self._hist_n] = self._q_des
            self._hist_n += 1
        task = self._space == "task"
        measured = st.tcp_pose if task else st.q
        y, _, _ = runner.step(dt, measured=measured, force=self._force)
        self._y = y
        if task:
            q_next, info = self.kinematics.ik_step(self._q_des, y[:3], y[3:7], dt)
            self._manip = float(getattr(info, "manipulability", 0.0))
            self._q_des[:] = q_next
            self._goal_distance = float(np.linalg.norm(st.tcp_pose[:3] - self._goal[:3]))
            self._error = float(np.linalg.norm(st.tcp_pose[:3] - y[:3]))
        else:
            self._q_des[:] = y
            self._goal_distance = float(np.max(np.abs(st.q - self._goal)))
            self._error = float(np.max(np.abs(st.q - y)))
        state = _RUNNER_TO_STATE[runner.state.name]
        if self._policy == "retrace" and state in (GeneratorState.COLLIDED,
                                                   GeneratorState.RETREATING):
            # take over from the phase reversal: retrace the executed path instead
            self._retrace_i = self._hist_n
            self._retrace_t = 0.0
            state = GeneratorState.RETREATING
            self.events.append(("runner_collided", f"{self._motion_name}: collision at phase "
                                f"{runner.phase:.3f}, retracing the executed path",
                                Severity.WARNING))
            self.state = state
            return
        if state is not self.state:
            self.events.append((f"runner_{state.value.lower()}",
                                f"{self._motion_name}: {state.value} at phase "
                                f"{runner.phase:.3f}", Severity.WARNING if state in (
                                    GeneratorState.COLLIDED, GeneratorState.RETREATING)
                                else Severity.INFO))
            self.state = state

    # --------------------------------------------------------------- outputs
    def status(self, seq: int, stats) -> GeneratorStatus:
        r = self._runner
        return GeneratorStatus(
            seq=seq, stamp=time.time(), state=self.state,
            primitive=self._motion_name if r is not None else "",
            space=self._space, phase=float(r.phase) if r is not None else 0.0,
            alpha=float(np.clip(r.alpha, -1e3, 1e3)) if r is not None else 0.0,
            rate_hz=self.rate_hz, tick_period_us_mean=stats.period_us_mean,
            jitter_us_p99=max(stats.jitter_us_p99, 0.0), overruns=stats.overruns,
            ticks=stats.ticks, driver_fresh=self.state is not GeneratorState.NO_DRIVER,
            goal_distance=self._goal_distance, message=self.message[:256],
            counters=dict(self.counters),
        )

    def telemetry(self, seq: int) -> GeneratorTelemetry:
        st = self._driver
        r = self._runner
        return GeneratorTelemetry(
            seq=seq, stamp=time.time(), robot_time=st.robot_time if st else 0.0,
            state=self.state, phase=float(r.phase) if r is not None else 0.0,
            alpha=float(np.clip(r.alpha, -1e3, 1e3)) if r is not None else 0.0,
            q_des=self._q_des, q=st.q if st is not None else self._q_des,
            y=self._y, force=self._force, error=self._error, manipulability=self._manip,
        )


class _NullStats:
    period_us_mean = 0.0
    jitter_us_p99 = 0.0
    overruns = 0
    ticks = 0
    missed = 0


def run(bus: Bus, stop: threading.Event, *, rate_hz: float = 1000.0, core=None) -> None:
    """Run the generator loop on ``bus`` until ``stop`` is set.

    The clock follows the driver: in real time a :class:`~cdmp.rate.Rate` at ``rate_hz``;
    with a lockstep driver, one tick per new DriverState (dt = the driver's cycle).

    In real time the loop keeps its fixed-rate grid of absolute deadlines (dt is always the
    nominal period) but is phase-locked to the driver: each tick starts as soon as a new
    DriverState arrives within its slot, or at its deadline when none came
    (``Rate.sleep(wake=states)``). Each command then answers the newest state at once instead
    of waiting up to a period for the next grid point; the loop still never waits for the bus
    past its deadline, so a silent driver changes nothing but the wake-up reason (and the
    driver's watchdog and the staleness check work as before).
    """
    keys = bus.keys
    core = core or GeneratorCore(rate_hz=rate_hz)
    cmd_pub = bus.control_publisher(keys.driver_command)
    status_pub = bus.event_publisher(keys.generator_status, hot_loop=True)
    telem_pub = bus.telemetry_publisher(keys.telemetry("generator"))
    stats_pub = bus.telemetry_publisher(keys.telemetry("generator_stats"))
    events_pub = bus.event_publisher(keys.events_of("generator"), hot_loop=True)
    states = bus.latest(keys.driver_state)
    requests = RequestQueue()
    svc_counters: dict[str, int] = {}
    bus.serve(keys.generator_control, GeneratorControl,
              lambda req: requests.submit(req, timeout=5.0), svc_counters)
    bus.declare_alive("generator")

    rate = Rate(rate_hz)
    period = 1.0 / rate_hz
    seq = 0
    status_seq = telem_seq = event_seq = stats_seq = 0
    last_robot_time = None
    last_status = last_stats = 0.0
    last_state_enum = None
    last_cmd: JointCommand | None = None
    examined = 0
    telem_every = max(1, int(rate_hz / 100))
    try:
        while not stop.is_set():
            now = time.monotonic()
            lockstep = core.driver is not None and core.driver.clock is ClockMode.LOCKSTEP
            if lockstep:  # (stale too: never spin while a lockstep driver is gone)
                states.wait(0.05)
            payload = states.take()
            if payload is not None:
                examined += 1  # states overwritten before a pass could look at them count too
                core.counters["superseded_state"] = states.received - examined
                core.on_state_payload(payload, time.monotonic())
            now = time.monotonic()
            requests.drain(lambda req, now=now: core.handle(req, now))
            st = core.driver
            if lockstep and st is not None:
                dt = st.robot_time - last_robot_time if last_robot_time is not None else 0.001
                if payload is None or dt <= 0.0:
                    dt = None  # no new state: nothing to integrate in lockstep
                last_robot_time = st.robot_time
            else:
                dt = period
                last_robot_time = st.robot_time if st is not None else None
            tick = core.tick(dt, now) if dt is not None else core.idle(now)
            if tick is None and lockstep and core.heartbeat and last_cmd is not None:
                # the lockstep driver is still waiting: our command was lost; send it again
                seq += 1
                cmd_pub.put(encode(dataclasses.replace(last_cmd, seq=seq, stamp=time.time())))
                core.bump("resent_commands")
            core.heartbeat = False
            if tick is not None:
                seq = max(seq, core.seq_floor) + 1  # a restarted generator is not "stale"
                last_cmd = JointCommand(
                    seq=seq, stamp=time.time(), q_des=tick.q_des.copy(),
                    stiffness=tick.stiffness.copy(), damping_ratio=tick.damping_ratio.copy(),
                    state_seq=st.seq)
                cmd_pub.put(encode(last_cmd))
                if seq % telem_every == 0:
                    telem_seq += 1
                    telem_pub.put(encode(core.telemetry(telem_seq)))
            for kind, message, severity in core.events:
                event_seq += 1
                events_pub.put(encode(Event(seq=event_seq, stamp=time.time(),
                                            source="generator", kind=kind, severity=severity,
                                            message=message[:4000])))
            core.events.clear()
            wall = time.monotonic()
            if wall - last_status >= 0.1 or core.state is not last_state_enum:
                last_status = wall
                last_state_enum = core.state
                status_seq += 1
                rate_stats = rate.stats()
                core.counters["woken"] = rate_stats.woken  # ticks started by a state
                status_pub.put(encode(core.status(status_seq, rate_stats)))
            if wall - last_stats >= 1.0:
                last_stats = wall
                stats_seq += 1
                counters = {**core.counters, **svc_counters}
                stats_pub.put(encode(ProcessStats(
                    seq=stats_seq, stamp=time.time(), process="generator", counters=counters,
                    rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)))
            if not lockstep:
                rate.sleep(wake=states)
    except CdmpError:
        log.exception("generator loop failed")
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp generator", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="tick rate [Hz] (default 1000)")
    ap.add_argument("--ns", default="iiwa", help="robot namespace (default iiwa)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config file")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run under SCHED_FIFO at priority N (1-99; default 0: normal)")
    args = ap.parse_args(argv)
    tune_gil()
    realtime_priority(args.rt_priority)  # before the session: Zenoh's threads inherit it
    stop = threading.Event()
    install_stop_signals(stop)
    with Bus("generator", ns=args.ns, config=args.zenoh_config) as bus:
        core = GeneratorCore(rate_hz=args.rate)
        core.kinematics  # load Pinocchio before the loop starts, not in a tick  # noqa: B018
        bus.watch_alive(core.on_alive)  # the supervisor's token (see GeneratorCore)
        freeze_heap()
        run(bus, stop, rate_hz=args.rate, core=core)
    return 0
