"""Contact reaction beside the thesis's coupling: a direct trigger, a release, a guarded retreat.

The thesis's mechanism (3.17 with force gating, the latch on a zero crossing, the retreat by a
negative decay rate) stays the core: :class:`generator.runner.Runner` applies it. Met off its
stage it is slow: the log law reaches its crossing only once the tracking error has grown by
the crossing error (2 cm), and while it grows the setpoint, which leads the arm by the impedance
controller's lag, keeps pressing. Measured in-process on a 33 cm reach (a 5 cm box in the path,
``scripts/measure/contact.py``): the force on the box stays above the 5 N threshold for 0.35 to
2.2 s with 10 ms peaks of 9 to 20 N. Three departures, each what a robot engineer adds:

1. **A direct trigger** (:class:`ContactMonitor`): a collision is also declared when the TCP
   force exceeds ``force_limit`` or when the force's impulse above the gating threshold exceeds
   ``impulse_limit``, without waiting for the error to cross (the thesis's crossing and stall
   rules stay, and whichever fires first wins).
2. **A release** (:class:`Release`): at the collision the setpoint, which is ahead of the arm and
   into the obstacle, is moved onto the measured joint position and ``backoff`` times its lead
   beyond it, away from the obstacle, each joint at ``release_speed`` times its top speed (the
   fastest setpoint the drivers accept). The arm is where it was: only the command's spring
   stops pressing (and pulls it off); the setpoint moves towards the measured arm, so the arm
   does not jump. The thesis's latched phase reversal alone starts from the command's forward
   velocity and presses on for another 0.1 to 1 s.
3. **A guarded retreat**: the retreat (phase reversal or retrace) then runs from the released
   setpoint, offset by what the release moved, and never moves the setpoint back towards the
   obstacle (the component along the pressing direction that would is removed, a continuous
   projection; each joint's step stays within its top speed). A second contact during the
   retreat (once the first has gone for 20 ms, or when the first stays over the threshold
   :data:`ContactMonitor.PERSIST_TIME` after the release: the retreat is not leaving it, a
   hand follows the arm) releases again, 15-20 mm at the TCP away along the external torque
   (:data:`SECOND_AWAY_TCP`), and stops there. Measured (``cdmp bench contact --seed 5
   --runs 2``): a hand following the retreating arm pressed 70 N on it for 2.3 s before;
   worst contact of the matrix 0.36 s after.

4. **A retreat that ends clear** (``retreat_distance``, ``retreat_speed``): the thesis's
   retreat lasts ``retreat_time``: the phase reversed at the slowed rate, or the executed path
   backed out one setpoint per tick. After a slow approach (late near the goal, or the phase
   gated down by the force before the collision is declared) that is little path, so the
   clearance it left depended on how fast the arm came: ``scripts/measure/contact.py --slow``
   (seed 7, 12 cases, 9 collisions) worst 2.1 mm clear; ``--slow --retreat-time 0.3`` (seed
   11, 7 collisions) 3.5 mm; 1.4-2.1 mm backed out in tests/generator/test_retrace.py. Either
   retreat now goes on until both ``retreat_time`` has passed and the commanded TCP is
   ``retreat_distance`` from where the contact began (the measured TCP when the force last
   rose over 0.3 x the threshold, :data:`generator.reaction.ONSET`: a soft obstacle pressed
   into springs back to there; the measured TCP at the collision when that onset is older
   than 0.5 s or farther than ``retreat_distance``, a force bias), bounded by the path's start
   (the phase back at its start; the oldest executed setpoint kept), and a second contact
   still stops it. Measured on the same cases after: worst 12.1 mm and 10.1 mm; contact time,
   peak and force left unchanged. The retrace backs out no slower than the thesis's (one
   recorded setpoint per tick), nor than ``retreat_speed`` at the TCP if one is set (it skips
   setpoints recorded closer together, each joint within half its top speed; the default 0
   keeps the thesis's mirrored speed: with 30 mm/s the 5.7 retrace backed out 161 mm instead
   of 132 mm and its link 7 ended 10.8 mm from the box instead of 14.5, once 4.8 mm in CI:
   backing further along the path brings back links that passed where the box now stands),
   it stops where ``retreat_time`` ends (its braking, about ``2 r tau`` of path, starts that
   much earlier), and its rate follows
   its target through a critically damped filter (:data:`RETREAT_SMOOTH`), braking
   continuously onto the oldest setpoint and braking to a stop on a STOP or HOLD: the
   command's velocity stays continuous, and its acceleration too but for the retreat's
   first tick (the velocity reverses, as the thesis's retrace did) and a second contact
   (its release stops the motion into what it met at once); it stops under 1e-6 m/s
   (:meth:`ExecutedPath.glide_back`).

5. **A stopped motion gives way** (:class:`HoldYield`, by the generator once the retreat or a
   second contact's release has come to rest): the thesis's arm holds where the retreat ended
   with its full stiffness until the operator acts, and pressed back at what kept pushing
   (bench contact's hand moving in after the retreat: 44 N left, 0.71 s over the threshold);
   it now gives way as an idle hold does, along the external torque less its level with
   nothing pushing, on until the push is left (1 N over that level, :data:`RELEASED`).
   The thesis's mechanism alone (RUN option ``contact = false``) still holds stiffly.

The same release lets an idle arm give way to a push (:class:`HoldYield`), and
:class:`ExecutedPath` keeps the setpoints a ``retrace`` retreat backs out along.

What no reaction changes: the first 10 ms of a hard contact at speed. The arm's momentum meets
the contact before any trigger can act: ``scripts/measure/contact.py --seed 31 --cases 8
--slower 2,4 --oracle`` gives a 10 ms peak proportional to the TCP speed for a hard box
(108, 102 N s/m at the TCP, 575, 571 at link 4: 22 N at 0.20 m/s, 91 N at 0.16 m/s on the
elbow), the same with a trigger that fires at the first touching physics step (the oracle).
Below 2x the threshold on a hard obstacle takes an approach under 0.1 m/s at the TCP, under
0.02 m/s at the elbow.

All of it is pure: arrays in, arrays out, no allocation per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cdmp.errors import GeneratorError
from cdmp.protocol import Severity
from cdmp.robot import iiwa14

__all__ = ["ContactParams", "ContactMonitor", "Release", "HoldYield", "ExecutedPath",
           "away_from_contact", "CONTACT_KEYS", "AWAY_TCP", "SECOND_AWAY_TCP", "HOLD_YIELD_MAX",
           "RETREAT_SMOOTH"]

AWAY_TCP = 0.01
"""A release moves the arm away from what it met by at most this much at the TCP [m]."""

AWAY_FLOOR = 1e-4
"""A move away from a contact that shifts the TCP less than this [m] (a torque that hardly
moves it: noise, or a contact by the base) is not scaled up to a minimum."""

SECOND_AWAY_TCP = (0.015, 0.02)
"""A second contact (the retreat ran into something) releases away from it by this much at the
TCP [m] (at least, at most; :func:`away_from_contact`): the release is the last move before
the hold, and twice a small deflection left the arm 2 mm from what it met (bench contact's
second cases; at the TCP, so a contact nearer the base moves less there)."""

HOLD_YIELD_MAX = 0.3
"""A holding arm gives way to one push by at most this much in all [rad, joint norm]: a
force that goes on (a load, a wall it was parked against) must not walk the arm away."""

RELEASED = 1.0
"""A holding arm that gave way to a push goes on giving way while the TCP force stays this much
[N] above its level with nothing pushing (:class:`HoldYield`): a push that stops just under the
threshold is left, not pressed on with up to the threshold."""

BASE_TIME = 1.0
"""The time constant [s] of :class:`HoldYield`'s level of the TCP force with nothing pushing
(the estimate's bias and model error at the held pose; a push's force stays out of it)."""

BASE_SETTLE = 0.1
""":class:`HoldYield` gives way under the threshold only once its level has this much [s] of
quiet ticks behind it (at a hold's start the level is the first quiet force seen)."""

TAU_EVERY = 10
""":class:`HoldYield` updates its level of the external torque every this many quiet ticks."""

RELEASED_MAX = 0.1
"""Of a push's :data:`HOLD_YIELD_MAX`, at most this much [rad, joint norm] is given way under
the threshold (:data:`RELEASED`): a level that is off cannot walk the arm far."""

RETREAT_SMOOTH = 0.05
"""Time constant [s] of the critically damped filter the retrace's TCP speed follows its
target through (a speed step of dv gives at most dv / (e * RETREAT_SMOOTH) of acceleration;
stopping from v takes 2 v * RETREAT_SMOOTH of path)."""

RETRACE_JOINT_SPEED = 0.5
"""The retrace moves each joint at most this fraction of its top speed (``iiwa14.QD_MAX``)."""

BRAKE = 8.0
"""The retrace's braking target near the oldest setpoint is the path left over this many
:data:`RETREAT_SMOOTH`: the remaining path and the speed filter then decay together without
overshoot (the loop's poles are real from 6.75 on; at 2.4 it arrives still moving)."""

CONTACT_KEYS = ("force_limit", "impulse_limit", "release_speed", "backoff", "backoff_max",
                "retreat_distance", "retreat_speed")


@dataclass(frozen=True)
class ContactParams:
    """The reaction's settings (see the module docstring).

    Attributes:
        force_limit: TCP force [N] above which contact is a collision at once; ``None`` = 1.5x
            the coupling's force threshold. A step with planned contact sets its own.
        impulse_limit: impulse of the TCP force above the threshold [N s] that is a collision
            (e.g. 2 N over the threshold for 5 ms); 0 disables the rule. With a
            ``force_limit`` above 1.5x the threshold, the impulse counts above
            ``force_limit / 1.5`` instead.
        release_speed: how fast the setpoint moves onto the measured arm, as a fraction of
            each joint's top speed (``cdmp.robot.iiwa14.QD_MAX``; the drivers refuse a
            setpoint that steps faster than 1.5 times it) [-], in (0, 1.4].
        backoff: how far beyond the measured joint position the released setpoint goes, as a
            fraction of the setpoint's lead at the collision [-].
        backoff_max: the backoff's limit per joint [rad].
        retreat_distance: a retreat after a collision goes on until the commanded TCP is at
            least this far [m] from where the contact began (the measured TCP when the force
            last rose over :data:`generator.reaction.ONSET` of the threshold, or at the
            collision, :data:`generator.reaction.ONSET_AGE`) and ``retreat_time`` has
            passed, bounded by the path's start; 0: ``retreat_time`` alone.
        retreat_speed: the ``retrace`` retreat's smallest TCP speed [m/s]: it skips executed
            setpoints recorded closer together (a slow approach); 0 (the default): one per
            tick, the thesis's mirrored speed (item 4 of the module docstring says why).
    """

    force_limit: float | None = None
    impulse_limit: float = 0.01
    release_speed: float = 1.0
    backoff: float = 1.0
    backoff_max: float = 0.1
    retreat_distance: float = 0.015
    retreat_speed: float = 0.0

    def __post_init__(self) -> None:
        for name in CONTACT_KEYS:
            v = getattr(self, name)
            if v is None and name == "force_limit":
                continue
            if name == "force_limit" and not (isinstance(v, int | float) and v > 0.0):
                raise GeneratorError(f"contact force_limit must be > 0 N, got {v!r}", value=v,
                                     allowed="> 0")
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                math.isfinite(v) and v >= 0.0
            ):
                raise GeneratorError(f"contact {name} must be a finite number >= 0, got {v!r}",
                                     value=v, allowed=">= 0")
        for name, top in (("retreat_distance", 0.5), ("retreat_speed", 0.5)):
            if getattr(self, name) > top:
                raise GeneratorError(f"contact {name} must be <= {top}, got "
                                     f"{getattr(self, name)!r}", value=getattr(self, name),
                                     allowed=(0.0, top))
        if not 0.0 < self.release_speed <= 1.4:
            raise GeneratorError(f"contact release_speed must be in (0, 1.4], got "
                                 f"{self.release_speed!r}", value=self.release_speed,
                                 allowed=(0.0, 1.4))

    @classmethod
    def from_options(cls, value) -> ContactParams | None:
        """The RUN option ``contact``: ``False`` (the thesis's mechanism alone), ``True`` or
        absent (the defaults), or a mapping of :data:`CONTACT_KEYS`.

        Raises:
            GeneratorError: anything else, or an unknown key.
        """
        if value is None or value is True:
            return cls()
        if value is False:
            return None
        if not isinstance(value, dict):
            raise GeneratorError(f"contact must be true, false or a mapping, got {value!r}",
                                 value=value, allowed=list(CONTACT_KEYS))
        unknown = set(value) - set(CONTACT_KEYS)
        if unknown:
            raise GeneratorError(f"unknown contact options {sorted(unknown)}",
                                 value=sorted(unknown), allowed=list(CONTACT_KEYS))
        return cls(**value)


class ContactMonitor:
    """The direct collision trigger on the TCP force (see the module docstring, item 1).

    Args:
        threshold: the coupling's force threshold [N] (the gate of 3.17).
        params: the limits.
    """

    __slots__ = ("threshold", "limit", "impulse_limit", "impulse", "why", "armed", "_quiet",
                 "_over", "_from")

    REARM_TIME = 0.02
    """After a reaction the monitor re-arms once the force has stayed under the threshold
    this long [s]: the same contact fading is no new one."""

    PERSIST_TIME = 0.1
    """...but a contact that stays over the threshold this long [s] after the reaction (the
    monitor stepped: past the release's move; a tick under it takes a tick off) and has not
    fallen below :data:`PERSIST_KEEP` of the force it had then is one the reaction is not
    leaving (a hand following the arm, the retreat pressing into what it met): a collision
    again. A soft obstacle the retreat is leaving has a falling force: its window starts
    again from the force it has."""

    PERSIST_KEEP = 0.8

    def __init__(self, threshold: float, params: ContactParams) -> None:
        self.limit = 1.5 * threshold if params.force_limit is None else params.force_limit
        self.threshold = max(threshold, self.limit / 1.5)  # the impulse's base [N]
        self.impulse_limit = params.impulse_limit
        self.impulse = 0.0  # [N s] above the threshold since the force last fell under it
        self.why = ""
        self.armed = True
        self._quiet = 0.0
        self._over = 0.0
        self._from = math.inf  # [N] the force when the persistence window began

    def disarm(self) -> None:
        """A reaction started: ignore this contact until the force has gone, unless it stays
        (:data:`PERSIST_TIME`)."""
        self.impulse = 0.0
        self.armed = False
        self._quiet = 0.0
        self._over = 0.0
        self._from = math.inf

    def step(self, dt: float, force: float, persist: bool = True) -> bool:
        """Take the TCP force [N] of one tick of ``dt`` [s]; True when it is a collision
        (``why`` says which rule). A NaN force counts as a collision (the safe side).
        ``persist`` False: no :data:`PERSIST_TIME` rule this tick (a runner settling onto
        its goal: the next step's squeeze is no contact to leave)."""
        if not self.armed:
            if force <= self.threshold:
                self._quiet += dt
                self._over = max(0.0, self._over - dt)
                if self._over == 0.0:
                    self._from = math.inf
            elif persist:
                self._quiet = 0.0
                if self._from == math.inf:
                    self._from = force
                self._over += dt  # (NaN: over, as below)
                if self._over >= self.PERSIST_TIME:
                    if not force >= self.PERSIST_KEEP * self._from:  # (NaN: fires)
                        self._over, self._from = dt, force  # falling: a fresh window
                    else:
                        self.why = (f"TCP force {force:.1f} N still over the "
                                    f"{self.threshold:.1f} N threshold {self._over:.2f} s "
                                    "after the reaction")
                        return True
            else:
                self._quiet = 0.0
            self.armed = self._quiet >= self.REARM_TIME
            return False
        if not force <= self.limit:  # also NaN
            self.why = f"TCP force {force:.1f} N over the limit {self.limit:.1f} N"
            return True
        over = force - self.threshold
        if over <= 0.0:
            self.impulse = 0.0
            return False
        self.impulse += over * dt
        if self.impulse_limit > 0.0 and self.impulse >= self.impulse_limit:
            self.why = (f"TCP force impulse {self.impulse * 1e3:.1f} mN s over the "
                        f"{self.threshold:.1f} N threshold")
            return True
        return False


class Release:
    """The setpoint's move onto the measured arm, then the guard of the retreat after it.

    :meth:`start` at the collision; :meth:`apply` every tick turns the retreat's candidate
    setpoint into the one to command: first the setpoint at the collision moving to the
    released one at ``release_speed`` times each joint's top speed; then the candidate plus
    the offset the release left, with its component back along the pressing direction removed.
    """

    __slots__ = ("params", "active", "t", "_from", "_to", "_dir", "_offset", "_tmp", "stop",
                 "_rate", "_moving", "_lim", "_neg")

    def __init__(self, params: ContactParams, n: int) -> None:
        self.params = params
        self.active = False
        self.stop = False  # hold at the released setpoint (a second contact), no retreat
        self.t = 0.0
        self._rate = params.release_speed * np.asarray(iiwa14.QD_MAX, dtype=float)[:n]
        self._moving = False
        self._from = np.zeros(n)
        self._to = np.zeros(n)
        self._dir = np.zeros(n)  # unit pressing direction (joint space)
        self._offset = np.zeros(n)
        self._tmp = np.zeros(n)
        self._lim = np.zeros(n)
        self._neg = np.zeros(n)

    @property
    def releasing(self) -> bool:
        """Still moving onto the arm (the retreat's candidate is not commanded yet)."""
        return self.active and self._moving

    @property
    def target(self) -> np.ndarray:
        """The released setpoint [rad]."""
        return self._to

    def start(self, q_cmd: np.ndarray, q: np.ndarray, *, away: np.ndarray | None = None,
              to: np.ndarray | None = None, stop: bool = False) -> float:
        """Begin a release from the command ``q_cmd`` with the arm at ``q`` [rad]; returns the
        setpoint's lead [rad] (norm) it removes.

        The released setpoint is ``q`` moved ``backoff`` times the lead back (the pressing
        direction is the lead's), or, with ``away`` [rad], ``q + away`` (the pressing direction
        then ``-away``: a second contact, whose direction the lead does not tell); each joint's
        move limited to ``backoff_max``. With ``to`` [rad], exactly there (a setpoint of the
        path already executed, behind the arm: the retreat then starts on its own path)."""
        p = self.params
        np.subtract(q_cmd, q, out=self._dir)
        lead = float(np.linalg.norm(self._dir))
        np.copyto(self._from, q_cmd)
        if away is None:
            np.multiply(self._dir, -p.backoff, out=self._to)
        else:
            np.copyto(self._to, away)
            np.multiply(away, -1.0, out=self._dir)
        np.clip(self._to, -p.backoff_max, p.backoff_max, out=self._to)
        self._to += q
        if to is not None:
            np.copyto(self._to, to)
        norm = float(np.linalg.norm(self._dir))
        if norm > 1e-12:
            self._dir /= norm
        self._offset.fill(0.0)
        self.t = 0.0
        self.active = True
        self._moving = True
        self.stop = stop
        return lead

    def apply(self, dt: float, candidate: np.ndarray, out: np.ndarray) -> None:
        """Write the setpoint to command into ``out`` [rad] for the retreat's ``candidate``;
        every joint moves at most ``release_speed`` times its top speed from the last one."""
        self.t += dt
        lim, neg, tmp, last = self._lim, self._neg, self._tmp, self._from
        np.multiply(self._rate, dt, out=lim)
        np.negative(lim, out=neg)
        if self._moving:  # towards the released setpoint, each joint at its rate
            np.subtract(self._to, last, out=tmp)
            np.minimum(tmp, lim, out=tmp)
            np.maximum(tmp, neg, out=tmp)
            last += tmp
            np.subtract(self._to, last, out=tmp)
            np.abs(tmp, out=tmp)
            if float(tmp.max()) <= 1e-12:
                np.copyto(last, self._to)
                self._moving = False
                np.subtract(self._to, candidate, out=self._offset)  # the retreat's offset
            np.copyto(out, last)
            return
        if self.stop:
            np.copyto(out, self._to)
            np.copyto(last, self._to)
            return
        np.add(candidate, self._offset, out=out)
        np.subtract(out, self._to, out=tmp)
        ahead = float(np.dot(tmp, self._dir))
        if ahead > 0.0:  # towards the obstacle: take that part out
            np.multiply(self._dir, ahead, out=tmp)
            out -= tmp
        np.subtract(out, last, out=tmp)  # the projection may speed one joint up: bound it
        np.minimum(tmp, lim, out=tmp)
        np.maximum(tmp, neg, out=tmp)
        np.add(last, tmp, out=out)
        np.copyto(last, out)

    def rebase(self, candidate: np.ndarray) -> None:
        """The retreat's candidate changes source (the retrace takes over from the phase
        reversal): offset it from the setpoint commanded last, so nothing steps."""
        if not self._moving:
            np.subtract(self._from, candidate, out=self._offset)


def away_from_contact(tau_ext: np.ndarray, stiffness: np.ndarray, backoff_max: float,
                      jac_pos: np.ndarray, out: np.ndarray, *, tcp_min: float = 0.0,
                      tcp_max: float = AWAY_TCP) -> np.ndarray:
    """The joint move [rad] away from what the arm met, written into ``out``: along the
    external torque ``tau_ext`` [N m] (which pushes the arm away from it), twice the deflection
    it gives through the joint ``stiffness`` [N m / rad], each joint within ``backoff_max``
    [rad], and at most ``tcp_max`` at the TCP (``jac_pos``: the TCP's 3 x n positional
    Jacobian at the measured joints): a wrist joint's small stiffness must not swing the tool;
    at least ``tcp_min`` there if it moves the TCP :data:`AWAY_FLOOR` at all (scaled as a
    whole, the direction kept, so no joint beyond ``backoff_max``; then it may be less): twice
    a small deflection leaves the arm only that deflection clear of what it met.
    A non-finite torque moves nothing."""
    np.divide(tau_ext, np.maximum(stiffness, 1.0), out=out)
    out *= 2.0
    np.nan_to_num(out, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    np.clip(out, -backoff_max, backoff_max, out=out)
    tcp = float(np.linalg.norm(jac_pos @ out))
    if tcp > tcp_max:
        out *= tcp_max / tcp
    elif AWAY_FLOOR <= tcp < tcp_min:  # scaled as a whole: the direction stays
        top = float(np.abs(out).max())
        out *= min(tcp_min / tcp, backoff_max / top)
    return out


class ExecutedPath:
    """The setpoints a motion executed, one per tick, and the cursor of a ``retrace`` retreat
    backing out along them (newest first, one per tick: the forward speed, mirrored).

    A ring: it keeps the newest ``capacity`` setpoints of a motion of any length (a motion
    whose phase the force coupling holds can run for minutes); indices are counted from the
    motion's start (``n`` setpoints recorded), and only the last ``capacity`` of them are
    here (:attr:`oldest` on).

    Args:
        capacity: how many setpoints it keeps (``max_history`` x the tick rate).
        n: joints.
        rate_hz: the tick rate [Hz].
    """

    __slots__ = ("q", "n", "i", "t", "back", "rate_hz", "_cap", "f", "r", "a", "brake",
                 "_ar", "_idx", "_rows", "_d", "_tcp", "_u", "_m", "_cumu", "_inv", "_w",
                 "_dq", "_pt", "_t3")

    WINDOW = 256
    """:meth:`glide_back` looks at most this many recorded setpoints back per tick."""

    def __init__(self, capacity: int, n: int, rate_hz: float) -> None:
        self._cap = max(1, int(capacity))
        self.q = np.zeros((self._cap, n))  # [rad], the ring
        self._dq = np.zeros(n)
        self.n = 0  # setpoints recorded
        self.i = -1  # the retrace's setpoint (index), -1 while not retracing
        self.t = 0.0  # [s] of path the retrace has backed out
        self.back = -1  # the setpoint a release went back to (index), or -1
        self.rate_hz = rate_hz
        # glide_back: the point is at(i) + f (at(i + 1) - at(i)); its rate and its change
        self.f = 0.0
        self.r = -1.0  # [recorded ticks / tick, weighted], < 0 before the first glide
        self.a = 0.0  # [1 / tick]
        self.brake = False  # glide_back brakes to a stop (finish), latched
        self._w = 16  # segments the next glide looks at (adapts to the speed)
        w = self.WINDOW
        self._ar = np.arange(w)
        self._idx = np.zeros(w, dtype=np.int64)
        self._rows = np.zeros((w + 1, n))  # the glide's point, then at(i), at(i - 1)...
        self._d = np.zeros((w, n))
        self._tcp = np.zeros((w, 3))
        self._u = np.zeros(w)
        self._m = np.zeros(w)
        self._cumu = np.zeros(w)
        self._pt = np.zeros(n)
        self._t3 = np.zeros(3)
        self._inv = 1.0 / (RETRACE_JOINT_SPEED * np.asarray(iiwa14.QD_MAX, dtype=float)[:n])

    def clear(self) -> None:
        """A new motion: nothing executed, not retracing."""
        self.n = 0
        self.i = -1

    @property
    def oldest(self) -> int:
        """Index of the oldest setpoint still kept."""
        return max(0, self.n - self._cap)

    @property
    def retracing(self) -> bool:
        return self.i >= 0

    def at(self, i: int) -> np.ndarray:
        """The setpoint of index ``i`` [rad] (``oldest <= i < n``; the ring's row: a view)."""
        return self.q[i % self._cap]

    def record(self, q: np.ndarray) -> None:
        self.q[self.n % self._cap] = q
        self.n += 1

    def behind(self, q: np.ndarray, distance: float) -> int:
        """Index of the executed setpoint ``distance`` [rad] behind the arm at ``q``: from the
        recorded setpoint nearest ``q`` among the last 5 s of the path (the arm lags its
        command: the newest setpoints lie beyond the contact) back to the first that far from
        ``q`` (or the oldest); -1 without a recorded path."""
        n = self.n
        lo = max(self.oldest, n - int(5.0 * self.rate_hz))
        if n - lo < 1:
            return -1
        d = self.q[np.arange(lo, n) % self._cap] - q
        d2 = np.einsum("ij,ij->i", d, d)
        nearest = int(np.argmin(d2))
        far = np.flatnonzero(d2[:nearest + 1] >= distance * distance)
        return lo + (int(far[-1]) if far.size else 0)

    def start_retrace(self, at: int) -> None:
        """Retrace from the setpoint ``at`` (index; ``n``: from the newest on). The retrace
        backs out the last ``retreat_time`` of the executed path counted from its newest
        setpoint, as without a release (the part a release skipped counts): it ends where the
        thesis's retrace would, not further back where other links passed (5.7: the box
        stood where link 6 had been)."""
        self.i = at
        self.t = (self.n - at) / self.rate_hz
        self.f = 0.0
        self.r = -1.0
        self.a = 0.0
        self.brake = False
        self._w = 16

    @property
    def backed(self) -> float:
        """How much of the recorded path [s] the retrace has backed out (counted from the
        newest setpoint, as :meth:`start_retrace`: the part a release skipped counts)."""
        return 0.0 if self.i < 0 else max(0.0, (self.n - self.i - self.f) / self.rate_hz)

    def end_retrace(self) -> None:
        """Back out no further (a second contact): the retrace ends at its next tick, where
        it is (the point between two setpoints forgotten: no step to the oldest one)."""
        if self.i >= 0:
            self.i = self.oldest
            self.f = 0.0

    def step_back(self, dt: float, retreat_time: float | None) -> bool:
        """One tick of the retrace: the cursor one setpoint back; False once it has backed
        out ``retreat_time`` [s] (``None``: all of it) or reached the oldest setpoint kept."""
        self.t += dt
        if self.i > self.oldest and (retreat_time is None or self.t < retreat_time):
            self.i -= 1
            return True
        return False


    def glide_back(self, dt: float, jac_pos: np.ndarray, v_min: float, finish: bool,
                   out: np.ndarray) -> bool:
        """One tick of a retrace at a controlled speed (the contact reaction's, item 4 of the
        module docstring), the point written into ``out`` [rad]: back along the recorded
        setpoints (linearly between them), with ``jac_pos`` (the TCP's 3 x n positional
        Jacobian at the command) measuring the path's TCP length.

        The glide's rate ``r`` counts recorded ticks of path per tick, each segment weighted
        by ``u``: 1 (one recorded setpoint per tick, the thesis's mirrored speed) or, where
        that is slower than ``v_min`` [m/s] at the TCP, the share of a tick that moves it at
        ``v_min``, but never less than each joint at :data:`RETRACE_JOINT_SPEED` of its top
        speed allows (``u`` in (0, 1]: at ``r`` = 1 it is never slower than the mirrored
        retrace, in joint space as at the TCP; a path that barely moves the TCP, a joint 7
        turning, backs out at least as fast as it came). ``r`` follows its target through a
        critically damped filter (:data:`RETREAT_SMOOTH`, time constant ``tau``): 1, or
        ``left / (BRAKE tau)`` if smaller (``left``: the weighted path to the oldest setpoint
        kept, in ticks; a continuous braking target, no switch: :data:`BRAKE`), 0 once
        ``finish`` is set (about ``2 r tau`` of path to stop). The first glide starts at the
        mirrored speed (one setpoint per tick, as the old retrace did).

        It goes no further than the oldest setpoint kept (``max_history``: it cannot back out
        more than it recorded; with 0.5 s, an 8 s reach blocked at 90 % ends 4.1 mm from the
        TCP at the collision, ``scripts/measure/retreat_ticks.py --max-history 0.5``), which
        it reaches at rest: the braking is an exponential approach (about 0.19 s time
        constant), so the last tenth of a mm takes a second or two before it stops. False
        once it has stopped (braking, the step under 1e-6 m/s at the TCP and 1e-6 rad/s at
        every joint; ``out`` is then not a point to command), and at every later call; a
        second contact (:meth:`end_retrace`) ends it at the next call."""
        self.t += dt
        oldest = self.oldest
        if self.i <= oldest and self.f <= 0.0:
            return False
        top = min(self.i, self.n - 1)
        f = self.f if self.i < self.n - 1 else 0.0
        rows = self._rows
        if f > 0.0:  # the point between at(i) and at(i + 1)
            np.subtract(self.at(top + 1), self.at(top), out=rows[0])
            rows[0] *= f
            rows[0] += self.at(top)
        else:
            np.copyto(rows[0], self.at(top))
        avail = top - oldest + (1 if f > 0.0 else 0)  # segments back to the oldest
        if avail <= 0:
            return False
        m = self._window(min(self._w, avail), top, f, dt, jac_pos, v_min)
        if self.r < 0.0:  # the first glide: at the thesis's mirrored speed
            self.r, self.a = float(self._u[0]), 0.0
        left = float(self._cumu[m - 1])
        if m < avail:
            left += self._rest(m, avail, dt, jac_pos, v_min)
        tau = RETREAT_SMOOTH / dt  # [ticks]
        if left < BRAKE * tau and m < min(avail, self.WINDOW):  # braking: the whole window
            m = self._window(min(self.WINDOW, avail), top, f, dt, jac_pos, v_min)
            left = float(self._cumu[m - 1])
            if m < avail:
                left += self._rest(m, avail, dt, jac_pos, v_min)
        target = 0.0 if finish else min(1.0, left / (BRAKE * tau))
        om = 1.0 / tau
        self.a += om * om * (target - self.r) - 2.0 * om * self.a  # [ticks/tick^2]
        self.r += self.a
        if self.r < 0.0:
            self.r, self.a = 0.0, max(self.a, 0.0)
        step = self.r
        if m < min(avail, self.WINDOW) and float(self._cumu[m - 1]) < step:
            # the step goes beyond the window: look further back (the whole window)
            m = self._window(min(self.WINDOW, avail), top, f, dt, jac_pos, v_min)
        u, cu, idx = self._u[:m], self._cumu[:m], self._idx[:m]
        k = int(np.searchsorted(cu, step))
        self._w = min(self.WINDOW, 2 * k + 8)  # the next tick's window: about twice this one
        pt = self._pt
        if k >= m:  # the whole window (to the oldest setpoint)
            np.copyto(pt, rows[m])
            i, fr = int(idx[-1]), 0.0
        else:
            lam = (step - (float(cu[k - 1]) if k else 0.0)) / max(float(u[k]), 1e-300)
            lam = min(max(lam, 0.0), 1.0)
            np.subtract(rows[k + 1], rows[k], out=pt)
            pt *= lam
            pt += rows[k]
            if k == 0 and f > 0.0:  # the point is between at(lower) and at(lower + 1)
                i, fr = top, f * (1.0 - lam)
            else:
                i, fr = int(idx[k]), 1.0 - lam
        if finish or self.a <= 0.0 and target < 1.0:  # braking: stopped once barely moving
            d = self._dq
            np.subtract(pt, rows[0], out=d)
            np.matmul(jac_pos, d, out=self._t3)
            slow = float(np.dot(self._t3, self._t3)) < (1e-6 * dt) ** 2
            np.abs(d, out=d)
            if slow and float(d.max()) < 1e-6 * dt:
                self.r, self.a = 0.0, 0.0
                self.i, self.f = oldest, 0.0  # (no further glide)
                return False
        np.copyto(out, pt)
        self.i, self.f = i, fr
        if i <= oldest and fr <= 0.0:  # arrived (at rest: the target is 0 there)
            self.r, self.a = 0.0, 0.0
        return True

    def _rest(self, m: int, avail: int, dt: float, jac_pos: np.ndarray, v_min: float) -> float:
        """The weighted path [ticks] from the window's end (``_rows[m]``) to the oldest
        setpoint, estimated from the chord (the larger of its TCP length at ``v_min`` and
        its joints' share), at most one tick per segment."""
        d = self._dq
        np.subtract(self.at(self.oldest), self._rows[m], out=d)
        np.matmul(jac_pos, d, out=self._t3)
        tcp = math.sqrt(float(np.dot(self._t3, self._t3)))
        np.abs(d, out=d)
        d *= self._inv
        joints = float(d.max()) / dt
        by_tcp = tcp / (v_min * dt) if v_min > 0.0 else math.inf
        return min(float(avail - m), max(by_tcp, joints))

    def _window(self, m: int, top: int, f: float, dt: float, jac_pos: np.ndarray,
                v_min: float) -> int:
        """Fill the glide's window of ``m`` segments back from its point (``_rows[0]``):
        the setpoints (``_rows[1:]``, their indices ``_idx``) and each segment's weight
        ``_u`` (see :meth:`glide_back`), cumulated ``_cumu``. Returns ``m``."""
        rows = self._rows
        np.subtract(top if f > 0.0 else top - 1, self._ar[:m], out=self._idx[:m])
        np.take(self.q, self._idx[:m], axis=0, out=rows[1:m + 1], mode="wrap")
        d, tcp, u, mm = self._d[:m], self._tcp[:m], self._u[:m], self._m[:m]
        np.subtract(rows[1:m + 1], rows[:m], out=d)
        if v_min > 0.0:
            np.matmul(d, jac_pos.T, out=tcp)
            np.einsum("ij,ij->i", tcp, tcp, out=u)
            np.sqrt(u, out=u)
            u *= 1.0 / (v_min * dt)
        else:
            u.fill(1.0)
        np.abs(d, out=d)
        d *= self._inv
        np.max(d, axis=1, out=mm)
        mm *= 1.0 / dt
        np.maximum(u, mm, out=u)
        np.minimum(u, 1.0, out=u)
        if f > 0.0 and u[0] > f:  # the point is f of a segment from at(top): f of a tick
            u[0] = f  # (weighted as a whole tick, the glide crept up to it and never reached
            # it: without a floor it stopped there dead, braking at r 0.999)
        np.cumsum(u, out=self._cumu[:m])
        return m


class HoldYield:
    """A holding arm gives way to a contact: above the threshold (by the rules of
    :class:`ContactMonitor`) the setpoint moves onto the measured arm and beyond (a release
    that stops there), again while the push goes on, and, once it has given way, on while the
    force stays :data:`RELEASED` above its level with nothing pushing (a push that stopped
    under the threshold is left, not pressed on): the arm gives way to what pushes it (an
    obstacle moving into it, a hand) instead of pressing back with its stiffness; by at most
    :data:`HOLD_YIELD_MAX` per push, of which at most :data:`RELEASED_MAX` under the threshold
    (a force that goes on, a load or a wall it was parked against, must not walk the arm
    away, nor may the estimate's noise).

    The level (:attr:`base`, and :attr:`tau_base` of the external torque) is a slow mean
    (:data:`BASE_TIME`) over the ticks with nothing pushing, learned afresh at each hold (the
    estimate's bias and model error depend on the pose); until it has :data:`BASE_SETTLE` of
    them, only the threshold gives way. The way out (``away`` of :meth:`step`) takes the
    external torque less that level.

    Args:
        threshold: the force threshold [N].
        params: the release's settings.
        n: joints.
        rate_hz: the tick rate [Hz].
        bump: counts (``hold_yields``, ``hold_yield_limits``).
        events: ``(kind, text, severity)`` tuples are appended here.
    """

    def __init__(self, threshold: float, params: ContactParams, n: int, rate_hz: float, *,
                 bump, events: list) -> None:
        self.monitor = ContactMonitor(threshold, params)
        self.release = Release(params, n)
        self.rate_hz = rate_hz
        self._bump = bump
        self._events = events
        self._k_base = 1.0 / (BASE_TIME * rate_hz)
        self._settle = int(BASE_SETTLE * rate_hz)
        self.tau_base = np.zeros(n)  # [N m] the external torque with nothing pushing
        self._tmp = np.zeros(n)
        self._fin = np.zeros(n, dtype=bool)
        self._last = 0.0  # [rad] the last yield's move
        self._reset()

    def _reset(self) -> None:
        self._since = 10**9  # ticks since the last yield
        self._yielded = 0.0  # how far [rad] the hold gave way to the push going on
        self._continued = 0.0  # ...of it under the threshold [rad]
        self.base = math.nan  # [N] the TCP force with nothing pushing (a slow mean)
        self._quiet = 0  # ticks of that mean
        self.tau_base.fill(0.0)
        self.monitor.impulse = 0.0

    @property
    def settled(self) -> bool:
        """The level with nothing pushing is known (:data:`BASE_SETTLE` of quiet ticks)."""
        return self._quiet >= self._settle

    def take_over(self, q_cmd: np.ndarray, running: Release | None) -> None:
        """The arm goes to hold at ``q_cmd`` [rad]: a release the motion had begun (a STOP or
        HOLD mid-release, or this hold's own yield: ``running``) finishes here, from
        ``q_cmd``, and then the hold stays there; the level with nothing pushing is learned
        again."""
        hold = self.release
        go_on = running is not None and running.releasing
        if go_on:
            np.copyto(self._tmp, running.target)  # (running may be this hold's own yield)
        hold.active = False
        self._reset()
        if go_on:
            hold.start(q_cmd, self._tmp, to=self._tmp, stop=True)

    def step(self, dt: float, q_cmd: np.ndarray, q: np.ndarray, force: float,
             away=None, tau_ext: np.ndarray | None = None) -> None:
        """One holding tick: the setpoint ``q_cmd`` [rad] (updated in place), the arm at
        ``q`` [rad], the TCP force [N], the external torque ``tau_ext`` [N m] (for its level
        with nothing pushing). ``away``: a callable returning the joint move [rad] away from
        what pushes (:func:`away_from_contact` of the external torque less
        :attr:`tau_base`; called only to give way), or None: the arm's deflection from the
        setpoint (``q - q_cmd``, ``backoff`` times beyond the arm) tells the direction, which
        holds only for an arm that was still: just after a release the arm lags a setpoint
        already moved off the obstacle, and its deflection points back into it."""
        rel, mon = self.release, self.monitor
        self._since += 1
        if rel.active:
            rel.apply(dt, q_cmd, q_cmd)  # a release that stops: blend, then hold
            if not rel.releasing:
                rel.active = False
                mon.impulse = 0.0  # armed again: a push that goes on yields again
            return
        new_push = self._since > int(0.5 * self.rate_hz)
        if new_push:
            self._yielded = self._continued = 0.0
        if not mon.step(dt, force):
            if new_push:  # nothing pushing: the estimate's own level (bias, model error)
                if force < mon.threshold:
                    self._learn(force, tau_ext)
                return
            if not (self.settled and force > self.base + RELEASED) or (
                self._yielded >= HOLD_YIELD_MAX or self._continued >= RELEASED_MAX
            ):
                return
            # a push given way to still presses, under the threshold (a hand that stopped):
            # on until it is left, RELEASED above the level with nothing pushing
            lead = self._give_way(q_cmd, q, away)
            self._continued += lead
            return
        if self._yielded >= HOLD_YIELD_MAX:  # a push that goes on and on: hold from here
            if self._yielded < math.inf:  # once per push
                self._bump("hold_yield_limits")
                self._events.append(("contact_yield", f"contact while holding ({mon.why}): "
                                     f"gave way {self._yielded:.3f} rad already, holding",
                                     Severity.WARNING))
                self._yielded = math.inf
            self._since = 0
            mon.impulse = 0.0
            return
        self._give_way(q_cmd, q, away)
        if new_push:  # one event per push, not per yield
            self._events.append(("contact_yield", f"contact while holding ({mon.why}): giving "
                                 f"way by {self._last * 1e3:.1f} mrad", Severity.WARNING))

    def _learn(self, force: float, tau_ext: np.ndarray | None) -> None:
        n = self._quiet
        k = max(self._k_base, 1.0 / (n + 1))  # a plain mean until it is that long
        self.base = force if n == 0 else self.base + k * (force - self.base)
        # the torque's level every TAU_EVERY-th quiet tick (a 1 s mean: 2.5 us a tick saved)
        if n % TAU_EVERY == 0 and tau_ext is not None and np.isfinite(
            tau_ext, out=self._fin
        ).all():
            np.subtract(tau_ext, self.tau_base, out=self._tmp)
            self._tmp *= max(TAU_EVERY * self._k_base, 1.0 / (n // TAU_EVERY + 1))
            self.tau_base += self._tmp
        self._quiet = n + 1

    def _give_way(self, q_cmd: np.ndarray, q: np.ndarray, away) -> float:
        """Start one yield; returns how far [rad] it moves the setpoint (joint norm)."""
        rel = self.release
        rel.start(q_cmd, q, stop=True, away=None if away is None else away())
        self._last = float(np.linalg.norm(rel.target - q_cmd))
        self._yielded += self._last
        self._bump("hold_yields")
        self._since = 0
        return self._last
