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
   :data:`ContactMonitor.PERSIST_TIME` after the release, or
   :data:`ContactMonitor.PERSIST_MAX` in all however it falls: the retreat is not leaving
   it, a hand follows the arm) releases again, 15-20 mm at the TCP away along the external torque
   (:data:`SECOND_AWAY_TCP`), and stops there. Measured (``cdmp bench contact --seed 5
   --runs 2``): a hand following the retreating arm pressed 70 N on it for 2.3 s before;
   worst contact of the matrix 0.36 s after.

4. **A retreat that ends clear** (``retreat_distance``, ``retreat_speed``): the thesis's retreat
   lasts ``retreat_time``: the phase reversed at the slowed rate, or the executed path backed
   out one setpoint per tick. After a slow approach (late near the goal, or the phase gated down
   by the force before the collision is declared) that is little path, so the clearance it left
   depended on how fast the arm came: ``scripts/measure/contact.py --slow`` (seed 7, 12 cases, 9
   collisions) worst 2.1 mm clear; ``--slow --retreat-time 0.3`` (seed 11, 7 collisions) 3.5 mm;
   1.4-2.1 mm backed out in tests/generator/test_retrace.py. Either retreat now goes on until
   both ``retreat_time`` has passed and the commanded TCP is ``retreat_distance`` from where the
   contact began (the measured TCP when the force last rose over 0.3 x the threshold,
   :data:`generator.reaction.ONSET`: a soft obstacle pressed into springs back to there; the
   measured TCP at the collision when that onset is older than 0.5 s or farther than
   ``retreat_distance``, a force bias), bounded by the path's start (the phase back at its
   start; the oldest executed setpoint kept), and a second contact still stops it. Measured on
   the same cases after: worst 12.1 mm and 10.1 mm; contact time, peak and force left unchanged.
   The retrace backs out no slower than the thesis's (one recorded setpoint per tick), nor than
   ``retreat_speed`` at the TCP if one is set (it skips setpoints recorded closer together, each
   joint within half its top speed; the default 0 keeps the thesis's mirrored speed: with 30
   mm/s the 5.7 retrace backed out 161 mm instead of 132 mm and its link 7 ended 10.8 mm from
   the box instead of 14.5, once 4.8 mm in CI: backing further along the path brings back links
   that passed where the box now stands), it stops where ``retreat_time`` ends (its braking,
   about ``2 r tau`` of path, starts that much earlier), and its rate follows its target through
   a critically damped filter (:data:`~generator.retrace_path.RETREAT_SMOOTH`), braking
   continuously onto the oldest setpoint and braking to a stop on a STOP or HOLD: the command's
   velocity stays continuous, and its acceleration too but for the retreat's first tick (the
   velocity reverses, as the thesis's retrace did) and a second contact (its release stops the
   motion into what it met at once); it stops under 1e-6 m/s
   (:meth:`~generator.retrace_path.ExecutedPath.glide_back`).

5. **A stopped motion gives way** (:class:`generator.hold.HoldYield`, by the generator once the
   retreat or a second contact's release has come to rest): the thesis's arm holds where the
   retreat ended with its full stiffness until the operator acts, and pressed back at what kept
   pushing (bench contact's hand moving in after the retreat: 44 N left, 0.71 s over the
   threshold); it now gives way as an idle hold does, along the external torque less its level
   with nothing pushing, on until the push is left (1 N over that level,
   :data:`generator.hold.RELEASED`). What stopped it may still push under the threshold (a
   hand that goes on moving into the arm): this hold gives way to that too, over
   :data:`generator.hold.CONTACT_LEVEL` until it has learned its own level, which it does only
   once the force has been back near that for half a second (it used to learn the hand's light
   push as its level and hold against it), and its trigger sums the force less the threshold
   instead of starting again at every tick under it (a push that hovers at the threshold in
   the estimate's noise fired no hold, and the arm was left pressed with 3.3 N). The thesis's
   mechanism alone (RUN option ``contact = false``) still holds stiffly.

The same release lets an idle arm give way to a push (:class:`generator.hold.HoldYield`), and
:class:`generator.retrace_path.ExecutedPath` keeps the setpoints a ``retrace`` retreat backs
out along.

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
from cdmp.robot import iiwa14

__all__ = ["ContactParams", "ContactMonitor", "Release", "away_from_contact", "CONTACT_KEYS",
           "AWAY_TCP", "SECOND_AWAY_TCP"]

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
        cumulative: the impulse is a cumulative sum of the force less the threshold, floored
            at 0 (a tick under the threshold takes its part off), not restarted each time the
            force falls under it: a holding arm's (:class:`generator.hold.HoldYield`), where
            a push that hovers at the threshold in the estimate's noise is still a push. A
            motion's keeps the restart: a task's intended contacts press near it.
    """

    __slots__ = ("threshold", "limit", "impulse_limit", "impulse", "why", "armed", "_quiet",
                 "_over", "_from", "cumulative", "_total")

    REARM_TIME = 0.02
    """After a reaction the monitor re-arms once the force has stayed under the threshold
    this long [s]: the same contact fading is no new one."""

    PERSIST_TIME = 0.1
    """...but a contact that stays over the threshold this long [s] after the reaction (the
    monitor stepped: past the release's move; a tick under it takes a tick off) and has not
    fallen below :data:`PERSIST_KEEP` of the force it had then is one the reaction is not
    leaving (a hand following the arm, the retreat pressing into what it met): a collision
    again. A soft obstacle the retreat is leaving has a falling force: its window starts
    again from the force it has (up to :data:`PERSIST_MAX` in all)."""

    PERSIST_KEEP = 0.8

    PERSIST_MAX = 0.2
    """...and one over the threshold this long [s] in all after the reaction is, falling or
    not: a force that falls as slowly as that is not being left (a hand that goes on pushing
    across the arm's retreat: 31 -> 17 -> 12 -> 8 N over 0.3 s, each 0.1 s window a fall of
    more than a fifth, in bench contact's task/retrace/hand of seed 0 as the bench was at
    a13525c, before its wrist ran into the hand at 144 N)."""

    def __init__(self, threshold: float, params: ContactParams, *,
                 cumulative: bool = False) -> None:
        self.cumulative = cumulative
        self.limit = 1.5 * threshold if params.force_limit is None else params.force_limit
        self.threshold = max(threshold, self.limit / 1.5)  # the impulse's base [N]
        self.impulse_limit = params.impulse_limit
        self.impulse = 0.0  # [N s] above the threshold since the force last fell under it
        # (cumulative: the sum of the force less the threshold, floored at 0)
        self.why = ""
        self.armed = True
        self._quiet = 0.0
        self._over = 0.0
        self._from = math.inf  # [N] the force when the persistence window began
        self._total = 0.0  # [s] over the threshold in all since the reaction

    def disarm(self) -> None:
        """A reaction started: ignore this contact until the force has gone, unless it stays
        (:data:`PERSIST_TIME`, :data:`PERSIST_MAX`)."""
        self.impulse = 0.0
        self.armed = False
        self._quiet = 0.0
        self._over = 0.0
        self._from = math.inf
        self._total = 0.0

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
                self._total += dt
                if self._total >= self.PERSIST_MAX:
                    self.why = (f"TCP force {force:.1f} N over the {self.threshold:.1f} N "
                                f"threshold {self._total:.2f} s in all after the reaction")
                    return True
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
            # cumulative: the force under the threshold takes its part off (a cumulative sum:
            # a push that hovers at the threshold in the estimate's noise adds up)
            self.impulse = max(0.0, self.impulse + over * dt) if self.cumulative else 0.0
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
