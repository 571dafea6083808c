"""A running motion's reaction to contact, beside the runner's own law (:mod:`generator.contact`).

:class:`ContactReaction` owns, for one motion: the direct trigger (:class:`ContactMonitor`),
the release and the retreat's guard (:class:`Release`), the executed path a ``retrace``
retreat backs out along (:class:`ExecutedPath`), and a second contact during the retreat.
The generator's machine (:class:`generator.machine.GeneratorMachine`) steps the runner and
maps its output; it asks this object, tick by tick, whether a contact is a collision, where
the released setpoint goes and what the retrace commands next. Events and counters go to the
machine's own (``events``, ``bump``). No allocation per tick.

After a collision the retreat (either policy) ends clear of what the arm met
(``ContactParams.retreat_distance``, item 4 of :mod:`generator.contact`):
:meth:`ContactReaction.retreat_done` says when, from the commanded TCP's distance to where
the contact began (:data:`ONSET`, or the measured TCP at the collision when that onset is
stale or far, :data:`ONSET_AGE`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from cdmp.protocol import DriverState, RetreatPolicy, Severity
from cdmp.robot.kinematics import Kinematics

from .canonical import Coupling
from .contact import (
    AWAY_TCP,
    SECOND_AWAY_TCP,
    ContactMonitor,
    ContactParams,
    Release,
    away_from_contact,
)
from .retrace_path import RETREAT_SMOOTH, ExecutedPath
from .runner import Runner, RunnerState

__all__ = ["ContactReaction", "FIRST", "SECOND", "runner_coupling"]

FIRST = 1
""":meth:`ContactReaction.check`: a first collision (latch it on the runner)."""
SECOND = 2
""":meth:`ContactReaction.check`: a second contact during the retreat (released; stopped)."""
ONSET = 0.3
"""A contact begins when the TCP force exceeds this fraction of the force threshold: the
retreat's distance counts from the measured TCP then (a soft obstacle the arm pressed into
before the collision was declared springs back to there)."""
ONSET_AGE = 0.5
"""An onset older than this before the collision [s] (a steady force bias over ONSET, a contact
that began before the motion), or farther from the measured TCP at the collision than the
``retreat_distance``, is no onset of this contact: the retreat's distance then counts from the
measured TCP at the collision."""


def runner_coupling(coupling: Coupling, params: ContactParams | None) -> Coupling:
    """The coupling a runner runs with: without ``retreat_time`` when the contact reaction
    ends the phase retreat (``params.retreat_distance`` > 0,
    :meth:`ContactReaction.step_phase_retreat`), else ``coupling`` itself."""
    if params is None or params.retreat_distance <= 0.0 or coupling.retreat_time is None:
        return coupling
    return replace(coupling, retreat_time=None)


class ContactReaction:
    """The contact reaction of the motion running now (one per machine, reset per motion).

    Args:
        capacity: setpoints the executed path keeps (``max_history`` x the tick rate).
        n: joints.
        rate_hz: the tick rate [Hz].
        kinematics: returns the Pinocchio model (the TCP Jacobian of :meth:`away`).
        bump: counts (``releases``, ``second_contacts``).
        events: ``(kind, text, severity)`` tuples are appended here.
    """

    def __init__(self, capacity: int, n: int, rate_hz: float, *,
                 kinematics: Callable[[], Kinematics], bump: Callable[[str], None],
                 events: list) -> None:
        self.path = ExecutedPath(capacity, n, rate_hz)
        self.monitor: ContactMonitor | None = None  # the direct trigger
        self.release: Release | None = None  # the release and the retreat's guard
        self.policy = RetreatPolicy.PHASE
        self.retreat_time: float | None = None
        self.name = ""  # the motion's (for events)
        self.q_virt = np.zeros(n)  # the retreat's own IK solution (task space) [rad]
        self._cand = np.zeros(n)  # scratch of away and of the retrace's point [rad]
        self.held = np.zeros(3)  # the measured TCP where the contact began (world) [m]
        self.has_held = False
        self.onset = np.zeros(3)  # the measured TCP when the force was last under ONSET [m]
        self._onset_n = math.inf  # ONSET x the force threshold [N]
        self._onset_age = 0  # ticks since the force was last under ONSET
        self._d3 = np.zeros(3)  # scratch of distance [m]
        self.done = False  # the retrace has stopped (latched: no more work per tick)
        self.retreat_clock = 0.0  # [s] the phase retreat has run
        self._kin = kinematics
        self._bump = bump
        self._events = events

    def begin(self, name: str, policy: RetreatPolicy, retreat_time: float | None,
              params: ContactParams | None, threshold: float | None, direct: bool) -> None:
        """A new motion: nothing executed. ``params`` ``None``: the thesis's mechanism alone;
        the direct trigger only when ``direct`` (autonomous, with a force ``threshold`` [N])."""
        self.name = name
        self.policy = policy
        self.retreat_time = retreat_time
        self.path.clear()
        self.monitor = (ContactMonitor(threshold, params) if direct and params is not None
                        else None)
        self.release = Release(params, self.q_virt.shape[0]) if params is not None else None
        self.has_held = False
        self.retreat_clock = 0.0
        self.done = False
        self._onset_n = math.inf if threshold is None else ONSET * threshold
        self._onset_age = 0
        self.onset.fill(math.nan)

    @property
    def retreat_distance(self) -> float:
        """How far [m] a retreat must bring the commanded TCP from where the contact began
        (:attr:`held`; 0: ``retreat_time`` alone, the thesis's retreat)."""
        rel = self.release
        return 0.0 if rel is None else rel.params.retreat_distance

    def distance(self, q_cmd: np.ndarray) -> float:
        """The commanded TCP's distance [m] from where the arm was when the contact began
        (:data:`ONSET`; 0 before a collision)."""
        if not self.has_held:
            return 0.0
        pos, _ = self._kin().fk(q_cmd)
        d = np.subtract(pos, self.held, out=self._d3)
        return math.sqrt(float(np.dot(d, d)))

    def retreat_done(self, t: float, q_cmd: np.ndarray) -> bool:
        """The retreat has run ``t`` [s] (the retrace: backed out ``t`` of recorded path) with
        the command at ``q_cmd`` [rad]: may it end? Once ``retreat_time`` has passed
        (``None``: never by time) and the commanded TCP is :attr:`retreat_distance` from
        where the contact began (:attr:`held`)."""
        rt = self.retreat_time
        if rt is None or t < rt:
            return False
        d = self.retreat_distance  # (a retreat asked for, no collision: retreat_time alone)
        return d <= 0.0 or not self.has_held or self.distance(q_cmd) >= d

    def step_phase_retreat(self, dt: float, q_cmd: np.ndarray) -> bool:
        """One tick of the phase retreat (the runner built without ``retreat_time``,
        :func:`runner_coupling`) with the command at ``q_cmd`` [rad]: True once it should
        stop (the runner then ramps its speed down, as at the end of its own
        ``retreat_time``; at the phase's start it stops by itself)."""
        self.retreat_clock += dt
        return self.retreat_done(self.retreat_clock, q_cmd)


    def end(self) -> None:
        """The motion ended (idle, or the driver lost)."""
        self.monitor = self.release = None

    @property
    def releasing(self) -> bool:
        """A release is under way or guards the retreat (the candidate passes through it)."""
        return self.release is not None and self.release.active

    @property
    def stopped(self) -> bool:
        """A second contact stopped the retreat: the release holds."""
        return self.release is not None and self.release.stop

    def check(self, dt: float, st: DriverState, force: float, k: np.ndarray, q_cmd: np.ndarray,
              runner: Runner, halting: bool) -> int:
        """The direct trigger on this tick's TCP ``force`` [N]: 0, :data:`FIRST` or
        :data:`SECOND`.

        A contact during the retreat that follows a release releases again from the command
        ``q_cmd`` [rad] (along the external torque, :meth:`away`) and stops the runner there:
        at once, not braked (the retrace's motion is taken as into what it met; the release
        moves off it at ``release_speed``). While a STOP or HOLD brakes the retreat
        (``halting``) the trigger is off, as during a runner's ramp down.
        Once the primitive's nominal duration has elapsed (it only settles onto its goal: the
        task has moved on, e.g. to a grasp whose squeeze reads as a TCP force) the thesis's
        law alone watches."""
        mon, rel = self.monitor, self.release
        if force < self._onset_n or math.isnan(self.onset[0]):  # (NaN: none yet)
            np.copyto(self.onset, st.tcp_pose[:3])
            self._onset_age = 0
        else:
            self._onset_age += 1
        if mon is None or halting or rel.releasing or rel.stop:
            return 0
        if not rel.active and runner.settling:
            return 0
        if not mon.step(dt, force, persist=not runner.settling):
            return 0
        if not rel.active:
            return FIRST if runner.state is RunnerState.RUNNING else 0
        away = self.away(st, k, SECOND_AWAY_TCP)
        mon.disarm()
        lead = rel.start(q_cmd, st.q, away=away, stop=True)
        runner.stop()
        self.path.end_retrace()
        self._bump("second_contacts")
        self._events.append(("runner_stopped", f"{self.name}: second contact during the "
                             f"retreat ({mon.why}): released {lead * 1e3:.1f} mrad, stopped",
                             Severity.WARNING))
        return SECOND

    def away(self, st: DriverState, k: np.ndarray,
             tcp: tuple[float, float] = (0.0, AWAY_TCP)) -> np.ndarray:
        """The joint move [rad] away from what the arm met at the joint stiffness ``k``, its
        TCP displacement within ``tcp`` (at least, at most [m])
        (:func:`~generator.contact.away_from_contact`; this object's buffer)."""
        return away_from_contact(st.tau_ext, k, self.release.params.backoff_max,
                                 self._kin().jacobian(st.q)[:3], self._cand, tcp_min=tcp[0],
                                 tcp_max=tcp[1])

    def start_release(self, st: DriverState, q_cmd: np.ndarray, k: np.ndarray, why: str) -> None:
        """A collision: move the setpoint ``q_cmd`` [rad] onto the arm and off the obstacle
        first. Retracing: to the executed setpoint ``backoff`` times the setpoint's lead behind
        the arm along the path (:meth:`ExecutedPath.behind`), moved away from the contact
        (:meth:`away`): the retrace starts on the path it came. Reversing the phase:
        ``backoff`` times the lead behind the arm (:meth:`Release.start`)."""
        rel, path = self.release, self.path
        path.back = path.behind(st.q, rel.params.backoff * float(np.linalg.norm(q_cmd - st.q)))
        to = None
        if path.back >= 0 and self.policy is RetreatPolicy.RETRACE:
            # that setpoint, moved away from what the arm met (the phase reversal keeps the
            # mirrored lead: its own path is not the executed one)
            to = self.away(st, k)
            to += path.at(path.back)
        lead = rel.start(q_cmd, st.q, to=to)
        np.copyto(self.q_virt, q_cmd)
        if not self.has_held:  # the first collision of this motion: the retreat's origin
            self._hold_origin(st.tcp_pose[:3])
            self.has_held = True
        self.retreat_clock = 0.0
        if self.monitor is not None:
            self.monitor.disarm()
        self._bump("releases")
        self._events.append(("contact_release", f"{self.name}: {why}; releasing the "
                             f"setpoint's lead of {lead * 1e3:.1f} mrad", Severity.WARNING))

    def _hold_origin(self, tcp: np.ndarray) -> None:
        """Where the retreat's distance counts from (:attr:`held`), the measured TCP at the
        collision being ``tcp`` [m]: the contact's onset, unless it is older than
        :data:`ONSET_AGE` or farther than the ``retreat_distance`` (a bias, not this
        contact's beginning: the measured TCP at the collision then)."""
        onset = self.onset
        stale = self._onset_age > ONSET_AGE * self.path.rate_hz
        if math.isnan(onset[0]) or stale or float(np.linalg.norm(onset - tcp)) > (
            self.retreat_distance
        ):
            np.copyto(self.held, tcp)
        else:
            np.copyto(self.held, onset)

    @property
    def gliding(self) -> bool:
        """The contact reaction's retrace is under way, past its release (it brakes)."""
        rel = self.release
        return (self.path.retracing and rel is not None and not rel.stop and not rel.releasing
                and not self.done)

    def brake(self) -> None:
        """Stop the retrace without a velocity step (a STOP or HOLD): it brakes through its
        filter (about 2 v x :data:`~generator.retrace_path.RETREAT_SMOOTH` of path) and
        :attr:`done` is set once it is still."""
        self.path.brake = True

    def take_over(self, releasing: bool) -> None:
        """Retrace the executed path instead of reversing the phase (the runner collided):
        after a release from the setpoint nearest the arm (the newest lie beyond it)."""
        path = self.path
        path.start_retrace(path.back if releasing and path.back >= 0 else path.n)
        if releasing and path.i < path.n:
            self.release.rebase(path.at(path.i))

    def step_retrace(self, dt: float, q_cmd: np.ndarray) -> bool:
        """One retrace tick into the command ``q_cmd`` [rad]: the recorded setpoints, newest
        first, for ``retreat_time`` or back to the start; after a release from the recorded
        setpoint it went back to, offset by what the release moved and guarded. The thesis's
        mechanism alone (no contact settings) backs out one setpoint per tick; with them
        (:meth:`ExecutedPath.glide_back`) at least ``retreat_speed``, until also
        ``retreat_distance`` is reached (:meth:`retreat_done`), stopping smoothly. False once
        the retrace has finished (the command stays), and at every tick after (:attr:`done`
        latched: no kinematics)."""
        path, rel = self.path, self.release
        if self.done:
            return False
        if rel is not None and rel.stop:  # a second contact: release, then hold there
            rel.apply(dt, q_cmd, q_cmd)
            return True
        if rel is not None and rel.releasing:  # moving onto the path behind the arm first
            path.t += dt
            rel.apply(dt, path.at(path.i), q_cmd)
            return True
        if rel is None:  # the thesis's mechanism alone: one setpoint per tick
            if not path.step_back(dt, self.retreat_time):
                self.done = True
                return False
            q_cmd[:] = path.at(path.i)
            return True
        # braking from the glide's rate r (recorded ticks per tick) and its change a still
        # backs out 2 r tau + a tau^2 of recorded path (critically damped to 0, time constant
        # tau = RETREAT_SMOOTH): it
        # starts that early, so the retrace stops where retreat_time ends, as the thesis's
        # does (not further back, where other links passed: 5.7, link 7 ended 4.8 mm from the
        # box after braking past it by ~38 mm of path)
        tau = RETREAT_SMOOTH * path.rate_hz  # [ticks]; the rest from r and its change a
        ahead = max(2.0 * path.r * tau + path.a * tau * tau, 0.0) / path.rate_hz  # [s]
        # retreat_time on the retrace's own clock (path.t: the part a release skipped and the
        # release's own ticks count, as in the thesis's retrace; the glide backs out at least
        # one recorded setpoint per tick, so never less path than that)
        if not path.brake and self.retreat_done(path.t + ahead, q_cmd):
            path.brake = True  # (latched: no FK per tick once it brakes)
        jac = self._kin().jacobian(q_cmd)[:3]
        if not path.glide_back(dt, jac, rel.params.retreat_speed, path.brake, self._cand):
            self.done = True
            return False
        if rel.active:
            rel.apply(dt, self._cand, q_cmd)
        else:
            q_cmd[:] = self._cand
        return True
