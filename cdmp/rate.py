"""Fixed-rate loops on absolute monotonic deadlines, with lateness counted and published.

Example::

    rate = Rate(1000.0)
    while not stop.is_set():
        work()
        rate.sleep()
    print(rate.stats())

A loop that answers an input stream (the generator answering DriverStates) passes the input to
``sleep(wake=latest)``: each tick then starts as soon as a new sample arrives within its slot
(the period ending at its deadline) instead of waiting for the deadline, and at the deadline
when none came. Why: a generator ticking on its own grid answers each state up to one period
late (the state waits for the next grid point), which doubles the state-to-command latency
for nothing. The grid itself stays absolute and fixed-rate (one tick per period, never two in
one slot, no drift, the same overrun and skip accounting), and the loop never waits past its
deadline for the input. Early ticks also pull the grid, by a bounded fraction of the period per
tick (at most 1 %), so that inputs land a quarter period into the slot (``lock_phase``): that
leaves three quarters of a period for a late input before the tick falls back to the deadline.
An input that arrived before the slot opened (an input faster than the loop) starts the tick at
the opening and does not move the grid, so the loop never speeds up to follow it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from cdmp.errors import ConfigError

__all__ = ["Rate", "RateStats"]

_WINDOW = 4096
_MAX_PULL = 0.01  # the most an early tick moves the grid, as a fraction of the period


@dataclass(frozen=True)
class RateStats:
    ticks: int
    overruns: int  # ticks whose work ended after the next deadline
    missed: int  # whole periods skipped because a tick ran over by more than a period
    period_us_mean: float  # measured tick-to-tick period over the window [us]
    jitter_us_p50: float  # wake-up lateness versus the deadline over the window [us]
    jitter_us_p99: float
    jitter_us_max: float
    woken: int = 0  # ticks started early by a new input (``sleep(wake=...)``)


class Rate:
    """A loop rate on absolute deadlines (no drift), measuring its own lateness.

    Args:
        frequency: loop rate [Hz].
        spin: the last part of each wait is spent polling the clock instead of sleeping
            [s]; trades CPU for lower jitter (0 disables).
        lock_phase: where in its slot a waking input should land, as a fraction of the
            period (see the module docstring).
        lock_gain: fraction of the phase error corrected per early tick (0 disables).
    """

    def __init__(self, frequency: float, *, spin: float = 0.0, lock_phase: float = 0.25,
                 lock_gain: float = 0.05) -> None:
        if not 1.0 <= frequency <= 10_000.0:
            raise ConfigError(f"loop rate {frequency!r} Hz out of range [1, 10000]",
                              value=frequency, allowed=(1.0, 10_000.0))
        if not 0.0 <= spin < 1.0 / frequency:
            raise ConfigError(f"spin {spin!r} s must be in [0, period)", value=spin)
        if not (0.0 <= lock_phase < 1.0 and 0.0 <= lock_gain <= 0.5):
            raise ConfigError(f"lock_phase {lock_phase!r} must be in [0, 1) and lock_gain "
                              f"{lock_gain!r} in [0, 0.5]", value=(lock_phase, lock_gain))
        self._period = 1.0 / frequency
        self._spin = spin
        self._lock_phase = lock_phase
        self._lock_gain = lock_gain
        self._woken = 0
        self._next = time.monotonic() + self._period
        self._last_wake = None
        self._ticks = 0
        self._overruns = 0
        self._missed = 0
        self._late = np.zeros(_WINDOW)
        self._periods = np.zeros(_WINDOW)
        self._i = 0

    @property
    def period(self) -> float:
        """Loop period [s]."""
        return self._period

    @property
    def next_tick(self) -> float:
        """Monotonic time of the next deadline [s]."""
        return self._next

    @property
    def slack(self) -> float:
        """Time left until the next deadline (negative when late) [s]."""
        return self._next - time.monotonic()

    @property
    def ticks(self) -> int:
        return self._ticks

    @property
    def overruns(self) -> int:
        return self._overruns

    def reset(self) -> None:
        """Restart the deadline grid from now (after a pause of the loop)."""
        self._next = time.monotonic() + self._period
        self._last_wake = None

    def sleep(self, wake=None) -> bool:
        """Wait for the next deadline. Returns False if this tick ran over it.

        Args:
            wake: optional input (a :class:`~cdmp.bus.Latest`: ``fresh``, ``stamp``,
                ``wait(timeout)``): the wait ends early when it has a sample not yet taken,
                but never before this tick's slot opens (the previous deadline) and never
                later than the deadline.
        """
        now = time.monotonic()
        on_time = now <= self._next
        woken = False
        if not on_time:
            self._overruns += 1
            behind = now - self._next
            if behind > self._period:  # skip whole periods rather than bursting to catch up
                skip = int(behind / self._period)
                self._missed += skip
                self._next += skip * self._period
        else:
            if wake is not None:
                opens = self._next - self._period
                if now < opens:  # the last tick started early: this slot is not open yet
                    time.sleep(opens - now)
                woken = wake.fresh or wake.wait(self._next - time.monotonic() - self._spin)
            if not woken:
                wait = self._next - time.monotonic() - self._spin
                if wait > 0:
                    time.sleep(wait)
                while time.monotonic() < self._next:
                    pass
        wake_t = time.monotonic()
        i = self._i % _WINDOW
        if woken:
            # lateness of an early tick: from when it could have started (the input's arrival,
            # or the slot's opening if the input came before it)
            opens = self._next - self._period
            arrived = wake.stamp
            self._late[i] = wake_t - max(arrived, opens)
            self._woken += 1
            if arrived >= opens:  # an input within the slot: pull the grid towards it
                err = (arrived - opens) / self._period - self._lock_phase
                self._next += min(max(self._lock_gain * err, -_MAX_PULL), _MAX_PULL) * (
                    self._period)
        else:
            self._late[i] = wake_t - self._next
        if self._last_wake is not None:
            self._periods[i] = wake_t - self._last_wake
        self._last_wake = wake_t
        self._i += 1
        self._ticks += 1
        self._next += self._period
        return on_time

    def stats(self) -> RateStats:
        """Counters, and lateness and period over the last 4096 ticks (cheap enough to call
        from the loop: one partial sort, no copies of the window beyond it)."""
        n = min(self._i, _WINDOW)
        if n == 0:
            return RateStats(self._ticks, self._overruns, self._missed, 0.0, 0.0, 0.0, 0.0,
                             self._woken)
        k50, k99 = (n - 1) // 2, int(0.99 * (n - 1))
        late = np.partition(self._late[:n], (k50, k99))
        periods = self._periods[:n]
        counted = np.count_nonzero(periods)
        return RateStats(
            ticks=self._ticks,
            overruns=self._overruns,
            missed=self._missed,
            period_us_mean=float(periods.sum() / counted * 1e6) if counted else 0.0,
            jitter_us_p50=float(late[k50] * 1e6),
            jitter_us_p99=float(late[k99] * 1e6),
            jitter_us_max=float(late.max() * 1e6),
            woken=self._woken,
        )
