"""The driver contract, as a pure logic core shared by every driver (sim and FRI).

:class:`DriverCore` takes command payloads and measured states, and returns the setpoint to
apply this cycle and the :class:`~cdmp.protocol.DriverState` to publish. It owns:

- the **command guard**: a payload that does not decode, a NaN, a position outside the joint
  limits minus a margin, a step beyond max joint velocity x elapsed time, stiffness or damping
  out of range, a stale or out-of-order ``seq`` — each is refused, counted by reason, reported
  in the state's ``reason`` and as an event, and the robot keeps its current setpoint;
- the **watchdog**: no valid command for ``command_timeout`` -> HOLD at the measured position
  with the current impedance; leaving HOLD needs a command close to the held pose and
  computed from a state that showed the HOLD (its ``state_seq``), so a backlog a stalled link
  releases cannot take the arm out of HOLD on its own;
- **extrapolation** of a missing command: a COMMANDING cycle without a newly accepted command
  (lost, late or refused) moves the setpoint on at the command stream's last velocity for at
  most ``extrapolate_cycles`` cycles (within the joint limits minus the margin, at most each
  joint's top speed), then holds it there; counted as ``extrapolated``. Sample and hold would
  stop the setpoint for that cycle and step it twice on the next: at 0.25 rad/s, one lost
  command then shows as 1.25 rad/s^2 of setpoint acceleration over 20 ms; extrapolated, only
  the error of a straight-line guess over a cycle or few is left (at 10 % loss on the 0.25
  rad/s test swing: +0.003 rad/s^2, against +1.95 with sample and hold; test_faults.py). The
  watchdog still counts from the last *accepted* command, and HOLD never extrapolates;
- the status (IDLE before the first command, COMMANDING, HOLD, FAULT) and counters.

No I/O here: the process shells (``drivers.runtime``) wire it to the bus and a backend.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field

import numpy as np

from cdmp.errors import CommandRejected, ConfigError, ProtocolError
from cdmp.protocol import (
    N_JOINTS,
    ClockMode,
    DriverState,
    DriverStatus,
    JointCommand,
    decode,
)
from cdmp.robot import iiwa14

__all__ = [
    "RejectReason",
    "GuardLimits",
    "Measured",
    "Setpoint",
    "DriverCore",
    "IIWA14_LIMITS",
    "HOLD_STIFFNESS",
    "HOLD_DAMPING",
    "EXTRAPOLATE_CYCLES",
]

EXTRAPOLATE_CYCLES = 3
"""Cycles a missing command is extrapolated for before the setpoint holds (see the module
doc): 3 ms at the sim's 1 ms cycle, covering a loss run of 3 (at 10 % loss, one cycle in 1000
starts a longer one), while a dead generator moves the setpoint at most 3 cycles at the
joints' top speed (under 6 mrad) before it stops."""


class RejectReason(enum.Enum):
    BAD_PAYLOAD = "bad_payload"  # undecodable, wrong type or version, NaN, out of schema range
    JOINT_LIMIT = "joint_limit"
    STEP = "step"  # beyond max joint velocity x elapsed time
    STIFFNESS = "stiffness"
    DAMPING = "damping"
    TORQUE = "torque"
    STALE = "stale"  # seq not newer than the last accepted one, or too old
    FAR_FROM_HOLD = "far_from_hold"  # resume from HOLD not close to the held pose
    FAULT = "fault"  # the driver is in FAULT and accepts nothing


@dataclass(frozen=True)
class GuardLimits:
    """What the command guard accepts. Angles [rad], velocities [rad/s], torques [N m]."""

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    tau_max: np.ndarray
    margin: float = math.radians(1.0)  # distance kept from the hard joint limits [rad]
    stiffness_max: float = 5000.0  # [N m / rad], the Sunrise joint-impedance maximum
    damping_min: float = 0.1  # Lehr's damping, as Sunrise accepts it
    damping_max: float = 1.0
    step_slack: float = 1.5  # allowed step = slack * qd_max * max(dt, elapsed)
    resume_tolerance: float = 0.01  # leaving HOLD: |q_des - q_hold| max [rad]
    max_age: float = 0.25  # a command stamped longer ago than this is stale [s]

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "qd_max", "tau_max"):
            a = np.asarray(getattr(self, name), dtype=float)
            if a.shape != (N_JOINTS,):
                raise ValueError(f"GuardLimits.{name} must have shape ({N_JOINTS},)")
            object.__setattr__(self, name, a)


IIWA14_LIMITS = GuardLimits(
    q_min=iiwa14.Q_MIN, q_max=iiwa14.Q_MAX, qd_max=iiwa14.QD_MAX, tau_max=iiwa14.TAU_MAX,
    stiffness_max=iiwa14.STIFFNESS_MAX, damping_min=iiwa14.DAMPING_RATIO_RANGE[0],
    damping_max=iiwa14.DAMPING_RATIO_RANGE[1],
)
"""The iiwa 14 R820 figures of ``shared/reference/iiwa14.md`` (see cdmp.robot.iiwa14)."""

HOLD_STIFFNESS = np.array(iiwa14.HOLD_STIFFNESS)
"""Impedance used before the first command (cdmp.robot.iiwa14.HOLD_STIFFNESS) [N m / rad]."""
HOLD_DAMPING = np.array(iiwa14.DAMPING_RATIO)


@dataclass
class Measured:
    """What a backend measured this cycle (arrays are the backend's own buffers)."""

    robot_time: float
    q: np.ndarray
    qd: np.ndarray
    tau_measured: np.ndarray
    tau_ext: np.ndarray
    wrench_tcp: np.ndarray
    tcp_pose: np.ndarray
    gripper: float = 0.0
    grasped: bool = False


@dataclass
class Setpoint:
    """What the backend applies this cycle."""

    q_des: np.ndarray
    stiffness: np.ndarray
    damping_ratio: np.ndarray
    tau_ff: np.ndarray | None = None


@dataclass
class _Counters:
    values: dict[str, int] = field(default_factory=dict)

    def bump(self, key: str) -> None:
        self.values[key] = self.values.get(key, 0) + 1


class DriverCore:
    """The driver contract's state machine. Not thread-safe: call it from the driver cycle.

    Args:
        limits: what the guard accepts.
        dt: the robot cycle [s].
        command_timeout: watchdog timeout [s] (measured on the robot clock in lockstep
            clocks and on the monotonic clock otherwise, see ``clock``).
        driver: ``"sim"`` or ``"fri"``, published in the state.
        clock: REALTIME or LOCKSTEP.
        extrapolate_cycles: how many cycles in a row a missing command is extrapolated for
            (0: sample and hold).

    Raises:
        ConfigError: ``extrapolate_cycles`` is not a whole number in [0, 20].
    """

    def __init__(
        self,
        limits: GuardLimits = IIWA14_LIMITS,
        *,
        dt: float = 0.001,
        command_timeout: float = 0.02,
        driver: str = "sim",
        clock: ClockMode = ClockMode.REALTIME,
        extrapolate_cycles: int = EXTRAPOLATE_CYCLES,
    ) -> None:
        if isinstance(extrapolate_cycles, bool) or not isinstance(extrapolate_cycles, int) or (
                not 0 <= extrapolate_cycles <= 20):
            raise ConfigError(f"extrapolate_cycles {extrapolate_cycles!r} must be a whole "
                              "number in [0, 20]", value=extrapolate_cycles, allowed=(0, 20))
        self._limits = limits
        self.dt = dt
        self.command_timeout = command_timeout
        self.driver = driver
        self.clock = clock
        self.status = DriverStatus.IDLE
        self.reason = ""
        self.counters = _Counters()
        self._seq = 0
        self._last_cmd_seq = -1
        self._last_cmd_time = -math.inf  # clock of the last accepted command [s]
        self._q_cmd = np.zeros(N_JOINTS)
        self._stiffness = HOLD_STIFFNESS.copy()
        self._damping = HOLD_DAMPING.copy()
        self._tau_ff: np.ndarray | None = None
        self._q_hold = np.zeros(N_JOINTS)
        self._hold_seq = 0  # the first DriverState seq that showed the current HOLD
        self._started = False
        self._fault = ""
        self._lo = limits.q_min + limits.margin
        self._hi = limits.q_max - limits.margin
        # the same limits as Python floats, for the guard's per-command checks
        self._lo_list = self._lo.tolist()
        self._hi_list = self._hi.tolist()
        self._step_rate_list = (limits.step_slack * np.asarray(limits.qd_max, float)).tolist()
        self._tau_max_list = np.asarray(limits.tau_max, float).tolist()
        self.rejections: list[tuple[RejectReason, str]] = []  # since the last drain
        self.last_state_seq = -1  # the DriverState seq the last accepted command answered
        # extrapolation of a missing command (see the module doc)
        self.extrapolate_cycles = extrapolate_cycles
        self._q_last = np.zeros(N_JOINTS)  # the last accepted command's q_des [rad]
        self._v_cycle = np.zeros(N_JOINTS)  # the command stream's velocity [rad / cycle]
        self._moving = False  # _v_cycle is not all zero
        self._top_dt = math.nan  # the dt of _top, the largest extrapolation step per cycle
        self._top = self._neg_top = np.zeros(N_JOINTS)
        self._fresh = False  # a command was accepted since the last update()
        self._cycles = 0  # update() calls since the last accepted command
        self._extrapolated = 0  # cycles extrapolated since the last accepted command

    # ---------------------------------------------------------------- life cycle
    def start(self, measured: Measured) -> None:
        """Adopt the measured pose as the setpoint: a driver start never jumps."""
        self._q_cmd[:] = measured.q
        self._q_hold[:] = measured.q
        self._stop_extrapolating()
        self._started = True
        self.status = DriverStatus.IDLE
        self.reason = "waiting for the first command"

    def fault(self, reason: str) -> None:
        """Enter FAULT (e.g. FRI session lost). Commands are refused until :meth:`clear_fault`."""
        if self.status is not DriverStatus.FAULT:
            self.counters.bump("faults")
        self.status = DriverStatus.FAULT
        self._fault = reason
        self.reason = reason

    def clear_fault(self, measured: Measured) -> None:
        """Leave FAULT into HOLD at the measured pose."""
        self._fault = ""
        self._enter_hold(measured.q, "fault cleared: holding")

    @property
    def limits(self) -> GuardLimits:
        """What the guard accepts (fixed at construction: the guard caches it as floats)."""
        return self._limits

    @property
    def setpoint(self) -> Setpoint:
        return Setpoint(self._q_cmd, self._stiffness, self._damping, self._tau_ff)

    @property
    def last_command_seq(self) -> int:
        return self._last_cmd_seq

    # ---------------------------------------------------------------- commands
    def offer(self, payload: bytes, now: float, measured: Measured) -> bool:
        """Decode and guard one command payload. Returns True if it was accepted.

        Args:
            payload: the raw bytes from the bus.
            now: the watchdog clock [s] (monotonic, or robot time in lockstep).
            measured: this cycle's measurement.
        """
        try:
            cmd = decode(payload, JointCommand)
        except ProtocolError as e:
            self._reject(RejectReason.BAD_PAYLOAD, str(e))
            return False
        try:
            self._guard(cmd, now)
        except CommandRejected as e:
            self._reject(RejectReason(e.reason), str(e))
            return False
        self._accept(cmd, now)
        self.last_state_seq = cmd.state_seq
        return True

    @property
    def state_seq(self) -> int:
        """Seq of the last DriverState made by :meth:`state`."""
        return self._seq

    def _guard(self, cmd: JointCommand, now: float) -> None:
        lim = self.limits
        if self.status is DriverStatus.FAULT:
            raise CommandRejected(f"driver in FAULT: {self._fault}", reason="fault")
        if cmd.seq <= self._last_cmd_seq:
            raise CommandRejected(
                f"seq {cmd.seq} not newer than last accepted {self._last_cmd_seq}",
                reason="stale", value=cmd.seq,
            )
        if self.clock is ClockMode.REALTIME and time.time() - cmd.stamp > lim.max_age:
            raise CommandRejected(
                f"command {cmd.seq} is {time.time() - cmd.stamp:.3f} s old (max {lim.max_age})",
                reason="stale", value=cmd.stamp,
            )
        # The decoder let through only finite values within the message's declared ranges,
        # so the checks below run on Python floats (7 of them): a numpy reduction costs more
        # than the whole loop. A refusal names the first offending joint, as before.
        q = cmd.q_des
        ql = q.tolist()
        lo, hi = self._lo_list, self._hi_list
        for j in range(N_JOINTS):
            if not lo[j] <= ql[j] <= hi[j]:
                raise CommandRejected(
                    f"A{j + 1} = {ql[j]:.4f} rad outside [{lo[j]:.4f}, {hi[j]:.4f}] "
                    f"(joint limits minus {lim.margin:.4f} rad margin)",
                    reason="joint_limit", value=float(ql[j]), allowed=(lo[j], hi[j]),
                )
        k_max = max(cmd.stiffness.tolist())
        if k_max > lim.stiffness_max:
            raise CommandRejected(
                f"stiffness {k_max:.1f} N m/rad above {lim.stiffness_max}",
                reason="stiffness", value=float(k_max), allowed=(0.0, lim.stiffness_max),
            )
        dl = cmd.damping_ratio.tolist()
        d_min, d_max = min(dl), max(dl)
        if d_min < lim.damping_min or d_max > lim.damping_max:
            raise CommandRejected(
                f"damping ratio [{d_min:.3f}, {d_max:.3f}] outside "
                f"[{lim.damping_min}, {lim.damping_max}]",
                reason="damping", value=(float(d_min), float(d_max)),
                allowed=(lim.damping_min, lim.damping_max),
            )
        if cmd.tau_ff is not None and any(
                abs(t) > m for t, m in zip(cmd.tau_ff.tolist(), self._tau_max_list, strict=True)):
            raise CommandRejected("feed-forward torque above the joint torque limits",
                                  reason="torque", allowed=lim.tau_max.tolist())
        holding = self.status is DriverStatus.HOLD
        ref = (self._q_hold if holding else self._q_cmd).tolist()
        step = [abs(a - b) for a, b in zip(ql, ref, strict=True)]
        if holding:
            worst = max(step)
            if worst > lim.resume_tolerance:
                j = step.index(worst)
                raise CommandRejected(
                    f"resume from HOLD needs a command within {lim.resume_tolerance} rad of the "
                    f"held pose; A{j + 1} is {step[j]:.4f} rad away",
                    reason="far_from_hold", value=float(step[j]),
                    allowed=lim.resume_tolerance,
                )
            if cmd.state_seq < self._hold_seq:
                # computed before the generator could see the hold: a backlog released by a
                # stalled link, which must not take the arm out of HOLD on its own
                raise CommandRejected(
                    f"command {cmd.seq} answers state {cmd.state_seq}, from before the HOLD "
                    f"(state {self._hold_seq}); leaving HOLD needs a command computed from "
                    "a state that shows it", reason="stale", value=cmd.state_seq,
                )
            return
        elapsed = min(max(now - self._last_cmd_time, self.dt), self.command_timeout)
        # allowed = (step_slack * qd_max) * elapsed, the same floats as the vector form
        if any(st > r * elapsed for st, r in zip(step, self._step_rate_list, strict=True)):
            allowed = lim.step_slack * lim.qd_max * elapsed
            ratios = (np.asarray(step) / allowed).tolist()
            j = ratios.index(max(ratios))
            raise CommandRejected(
                f"A{j + 1} steps {step[j]:.4f} rad in {elapsed * 1e3:.1f} ms, above "
                f"{allowed[j]:.4f} rad ({lim.qd_max[j]:.3f} rad/s max)",
                reason="step", value=float(step[j]), allowed=float(allowed[j]),
            )

    def _accept(self, cmd: JointCommand, now: float) -> None:
        if self.status is DriverStatus.COMMANDING:
            # the stream's velocity per cycle: a loss run of k spans k + 1 cycles and steps
            # k + 1 commands; from IDLE or HOLD nothing is known (0)
            v = self._v_cycle
            np.subtract(cmd.q_des, self._q_last, out=v)
            if self._cycles > 1:
                v /= self._cycles
            if self._top_dt != self.dt:  # the cycle is known once the backend is open
                self._top_dt = self.dt
                self._top = self.limits.qd_max * self.dt
                self._neg_top = -self._top
            np.minimum(v, self._top, out=v)  # the clip as two ufuncs (no NaN: decoded)
            np.maximum(v, self._neg_top, out=v)
            self._moving = np.count_nonzero(v) > 0
        else:
            self._stop_extrapolating()
        self._q_last[:] = cmd.q_des
        self._fresh = True
        self._cycles = 0
        self._extrapolated = 0
        self._q_cmd[:] = cmd.q_des
        self._stiffness[:] = cmd.stiffness
        self._damping[:] = cmd.damping_ratio
        self._tau_ff = None if cmd.tau_ff is None else np.array(cmd.tau_ff)
        self._last_cmd_seq = cmd.seq
        self._last_cmd_time = now
        if self.status is not DriverStatus.COMMANDING:
            self.status = DriverStatus.COMMANDING
            self.reason = ""
        self.counters.bump("accepted")

    def _reject(self, reason: RejectReason, message: str) -> None:
        self.counters.bump("rejected")
        self.counters.bump(f"rejected_{reason.value}")
        self.reason = f"rejected ({reason.value}): {message}"
        if len(self.rejections) < 64:
            self.rejections.append((reason, message))

    def drain_rejections(self) -> list[tuple[RejectReason, str]]:
        """Rejections since the last call (for events); the counters keep the totals."""
        out, self.rejections = self.rejections, []
        return out

    # ---------------------------------------------------------------- each cycle
    def hold(self, q: np.ndarray, reason: str) -> None:
        """Hold ``q`` (the measured pose) with the current impedance."""
        self._enter_hold(q, reason)

    def _stop_extrapolating(self) -> None:
        self._v_cycle[:] = 0.0
        self._moving = False

    def _enter_hold(self, q: np.ndarray, reason: str) -> None:
        self._stop_extrapolating()
        self._q_hold[:] = q
        self._q_cmd[:] = q
        self._hold_seq = self._seq + 1
        self._tau_ff = None
        self.status = DriverStatus.HOLD
        self.reason = reason

    def update(self, now: float, measured: Measured) -> Setpoint:
        """Run the watchdog, extrapolate a missing command (see the module doc) and return
        the setpoint for this cycle."""
        if not self._started:
            self.start(measured)
        if (
            self.status is DriverStatus.COMMANDING
            and now - self._last_cmd_time > self.command_timeout
        ):
            self.counters.bump("watchdog_trips")
            self._enter_hold(
                measured.q,
                f"watchdog: no valid command for {(now - self._last_cmd_time) * 1e3:.1f} ms",
            )
        elif (self.status is DriverStatus.COMMANDING and not self._fresh and self._moving
              and self._extrapolated < self.extrapolate_cycles):
            q = self._q_cmd
            q += self._v_cycle
            np.clip(q, self._lo, self._hi, out=q)
            self._extrapolated += 1
            self.counters.bump("extrapolated")
        self._fresh = False
        self._cycles += 1
        return self.setpoint

    def state(self, measured: Measured, *, stamp: float | None = None) -> DriverState:
        """The DriverState to publish for this cycle."""
        self._seq += 1
        return DriverState(
            seq=self._seq,
            stamp=time.time() if stamp is None else stamp,
            robot_time=measured.robot_time,
            q=measured.q,
            qd=measured.qd,
            tau_measured=measured.tau_measured,
            tau_ext=measured.tau_ext,
            wrench_tcp=measured.wrench_tcp,
            tcp_pose=measured.tcp_pose,
            q_cmd=self._q_cmd,
            last_command_seq=self._last_cmd_seq,
            status=self.status,
            clock=self.clock,
            driver=self.driver,
            gripper=measured.gripper,
            grasped=measured.grasped,
            counters=self.counters.values,
            reason=self.reason[:256],
        )
