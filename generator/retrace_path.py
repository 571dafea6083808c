"""The executed path a ``retrace`` retreat backs out along, and its glide (item 4 of
:mod:`generator.contact`): a ring of the setpoints a motion executed, one per tick, and the
cursor that backs out along them at the thesis's mirrored speed or faster, braking smoothly.
Pure: arrays in, arrays out, no allocation per tick."""

from __future__ import annotations

import math

import numpy as np

from cdmp.robot import iiwa14

__all__ = ["ExecutedPath", "RETREAT_SMOOTH", "RETRACE_JOINT_SPEED", "BRAKE"]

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
