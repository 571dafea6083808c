"""A holding arm that gives way to what pushes it (:class:`HoldYield`): the idle hold, and a
stopped motion's once its retreat has come to rest (item 5 of :mod:`generator.contact`).
Pure: arrays in, arrays out, no allocation per tick."""

from __future__ import annotations

import math

import numpy as np

from cdmp.protocol import Severity

from .contact import ContactMonitor, ContactParams, Release

__all__ = ["HoldYield", "HOLD_YIELD_MAX", "RELEASED", "RELEASED_MAX", "CONTACT_LEVEL"]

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

CONTACT_LEVEL = 2.0
"""A hold that follows a contact (a stopped motion's, :meth:`HoldYield.take_over` with
``contact``) takes this [N] for the TCP force with nothing pushing until it has learned its
own level: what pushed it may still push under the threshold (a hand that goes on moving into
the arm, a soft obstacle springing back), so the hold goes on giving way while the force
stays :data:`RELEASED` above it, and learns its level only once the force has been back near
this one for half a second. The sensor model's own level at rest is 0.49-1.17 N, sd 0.20-0.28 N
(``scripts/measure/held_force_level.py``): 2 N is its highest mean and three of its sd."""

RELEASED_MAX = 0.1
"""Of a push's :data:`HOLD_YIELD_MAX`, at most this much [rad, joint norm] is given way under
the threshold (:data:`RELEASED`): a level that is off cannot walk the arm far."""


class HoldYield:
    """A holding arm gives way to a contact: above the threshold (by the rules of
    :class:`ContactMonitor`) the setpoint moves onto the measured arm and beyond (a release
    that stops there), again while the push goes on, and, once it has given way, on while the
    force stays :data:`RELEASED` above its level with nothing pushing (a push that stopped
    under the threshold is left, not pressed on): the arm gives way to what pushes it (an
    obstacle moving into it, a hand) instead of pressing back with its stiffness; by at most
    :data:`HOLD_YIELD_MAX` per push, of which at most :data:`RELEASED_MAX` under the threshold
    (a force that goes on, a load or a wall it was parked against, must not walk the arm
    away, nor may the estimate's noise); a push given way to ends only once the force has
    been back near its level for half a second.

    A hold that starts while the gripper holds something, or whose gripper takes hold of
    something while it holds (:attr:`grasping`), tares: the TCP force it judges is the force
    vector less the one at its first tick (:attr:`tare`), so the load of what it holds on
    purpose (a payload's weight, a plug pulled out of its socket and still on its slide, the
    twist left on it) is no push, and a push on top of that load still is. Without it the
    hold that followed 5.8's turn-and-pull gave way 0.33 rad to the 16 N of the plug it held
    (``scripts/measure/burndy_run.py``); KUKA's controller is told its tool's load data for the
    same reason. A hold that follows a contact, or takes over a release still in flight (a
    contact being left), or whose gripper grasps while it gives way to a push, does not tare:
    the force then is no load. So a grasped load under a collision's stopped hold is still
    given way to, by at most :data:`HOLD_YIELD_MAX`.

    The level (:attr:`base`, and :attr:`tau_base` of the external torque) is a slow mean
    (:data:`BASE_TIME`) over the ticks with nothing pushing, learned afresh at each hold (the
    estimate's bias and model error depend on the pose); until it has :data:`BASE_SETTLE` of
    them, only the threshold gives way, but for a hold that follows a contact
    (:data:`CONTACT_LEVEL`). The way out (``away`` of :meth:`step`) takes the external torque
    less that level. The trigger's impulse is a cumulative sum (``ContactMonitor``'s
    ``cumulative``).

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
        self.monitor = ContactMonitor(threshold, params, cumulative=True)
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
        self._after_contact = False  # a contact's push may go on under the threshold
        self.grasping = False  # the gripper holds something: a hold tares (set_grasping)
        self.tare = np.zeros(3)  # [N] the TCP force at the hold's first tick, when tared
        self._tared = False
        self._tare_next = False  # tare at the next tick
        self._reset()

    def _reset(self) -> None:
        self._since = 10**9  # ticks since the last yield
        self._calm = 10**9  # ticks the force has stayed near its level with nothing pushing
        self._told = False  # the push being given way to has had its event
        self._yielded = 0.0  # how far [rad] the hold gave way to the push going on
        self._continued = 0.0  # ...of it under the threshold [rad]
        self.base = math.nan  # [N] the TCP force with nothing pushing (a slow mean)
        self._quiet = 0  # ticks of that mean
        self.tau_base.fill(0.0)
        self.monitor.impulse = 0.0
        self._tared = False
        self._tare_next = False

    @property
    def settled(self) -> bool:
        """The level with nothing pushing is known (:data:`BASE_SETTLE` of quiet ticks)."""
        return self._quiet >= self._settle

    @property
    def tared(self) -> bool:
        """The hold judges the TCP force less :attr:`tare` (see the class docstring)."""
        return self._tared

    def set_grasping(self, grasping: bool) -> None:
        """The gripper took hold of something (``True``) or let go: the hold learns its level
        afresh, tared at its next tick when ``grasping`` (what it now holds, or no longer
        holds, changed the force it reads); a hold that follows a contact keeps giving way to
        that contact, untared."""
        grasping = bool(grasping)
        if grasping == self.grasping:
            return
        self.grasping = grasping
        if self._after_contact:
            return
        yielding = self.release.active  # a push being given way to: its force is no load
        self._reset()
        self._tare_next = grasping and not yielding

    @property
    def after_contact(self) -> bool:
        """The hold follows a contact and gives way as if to it (:data:`CONTACT_LEVEL`)."""
        return self._after_contact

    def take_over(self, q_cmd: np.ndarray, running: Release | None, *,
                  contact: bool = False) -> None:
        """The arm goes to hold at ``q_cmd`` [rad]: a release the motion had begun (a STOP or
        HOLD mid-release, or this hold's own yield: ``running``) finishes here, from
        ``q_cmd``, and then the hold stays there; the level with nothing pushing is learned
        again. ``contact``: the hold follows a contact (a collision's retreat at rest): what
        pushed may go on pushing, and is given way to under the threshold too, above
        :data:`CONTACT_LEVEL` until the hold has learned its own level."""
        hold = self.release
        go_on = running is not None and running.releasing
        if go_on:
            np.copyto(self._tmp, running.target)  # (running may be this hold's own yield)
        hold.active = False
        # the same contact's hold again (a stopped hold going idle): its push and what it
        # gave way to so far go on, not a fresh allowance
        carry = (self._yielded, self._continued, self._since, self._told) if (
            contact and self._after_contact) else None
        self._reset()
        self._after_contact = contact
        if contact:
            self._since = self._calm = 0  # the contact's push: not a new one, no level yet
        if carry is not None:
            self._yielded, self._continued, self._since, self._told = carry
        # a release in flight is a contact being left: its force is no load (no tare)
        self._tare_next = self.grasping and not contact and not go_on
        if go_on:
            hold.start(q_cmd, self._tmp, to=self._tmp, stop=True)

    def step(self, dt: float, q_cmd: np.ndarray, q: np.ndarray, force: float,
             away=None, tau_ext: np.ndarray | None = None,
             wrench: np.ndarray | None = None) -> None:
        """One holding tick: the setpoint ``q_cmd`` [rad] (updated in place), the arm at
        ``q`` [rad], the TCP force [N], the external torque ``tau_ext`` [N m] (for its level
        with nothing pushing). ``away``: a callable returning the joint move [rad] away from
        what pushes (:func:`away_from_contact` of the external torque less
        :attr:`tau_base`; called only to give way), or None: the arm's deflection from the
        setpoint (``q - q_cmd``, ``backoff`` times beyond the arm) tells the direction, which
        holds only for an arm that was still: just after a release the arm lags a setpoint
        already moved off the obstacle, and its deflection points back into it.
        ``wrench``: the TCP wrench (force first) ``force`` is the norm of, for a tared hold
        (without it the hold judges ``force`` as it is)."""
        rel, mon = self.release, self.monitor
        if wrench is not None and (self._tared or self._tare_next):
            tare = self.tare
            if self._tare_next and not rel.active and math.isfinite(
                wrench[0] + wrench[1] + wrench[2]
            ):  # (not while a release still moves the arm)
                tare[0], tare[1], tare[2] = wrench[0], wrench[1], wrench[2]
                self._tared, self._tare_next = True, False  # (a NaN tick: tare at the next)
            if self._tared:
                fx, fy, fz = wrench[0] - tare[0], wrench[1] - tare[1], wrench[2] - tare[2]
                force = math.sqrt(fx * fx + fy * fy + fz * fz)
        self._since += 1
        if rel.active:
            rel.apply(dt, q_cmd, q_cmd)  # a release that stops: blend, then hold
            if not rel.releasing:
                rel.active = False
                mon.impulse = 0.0  # armed again: a push that goes on yields again
            return
        calm = self.base + RELEASED if self.settled else CONTACT_LEVEL + RELEASED
        self._calm = self._calm + 1 if force < calm else 0  # (NaN: not calm)
        half = int(0.5 * self.rate_hz)
        # a new push: half a second without giving way, and, once this one was given way
        # to, with the force back near its level (a load that stays does not earn the arm
        # a new HOLD_YIELD_MAX every half second: it walked 0.5-0.9 rad in 20 s at 5 N)
        new_push = self._since > half and (
            self._calm > half or (self._yielded == 0.0 and not self._after_contact))
        if new_push:
            self._yielded = self._continued = 0.0
            self._after_contact = False  # half a second without giving way: it has gone
            self._told = False
        if not mon.step(dt, force):
            if new_push:  # nothing pushing: the estimate's own level (bias, model error)
                if force < mon.threshold:
                    self._learn(force, tau_ext)
                return
            level = self.base if self.settled else (
                CONTACT_LEVEL if self._after_contact else math.inf)
            if not force > level + RELEASED or (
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
        if new_push or not self._told:  # one event per push, not per yield
            self._told = True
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
