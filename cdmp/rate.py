"""Fixed-rate loops on absolute monotonic deadlines, with lateness counted and published.

Example::

    rate = Rate(1000.0)
    while not stop.is_set():
        work()
        rate.sleep()
    print(rate.stats())
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from cdmp.errors import ConfigError

__all__ = ["Rate", "RateStats"]

_WINDOW = 4096


@dataclass(frozen=True)
class RateStats:
    ticks: int
    overruns: int  # ticks whose work ended after the next deadline
    missed: int  # whole periods skipped because a tick ran over by more than a period
    period_us_mean: float  # measured tick-to-tick period over the window [us]
    jitter_us_p50: float  # wake-up lateness versus the deadline over the window [us]
    jitter_us_p99: float
    jitter_us_max: float


class Rate:
    """A loop rate on absolute deadlines (no drift), measuring its own lateness.

    Args:
        frequency: loop rate [Hz].
        spin: the last part of each wait is spent polling the clock instead of sleeping
            [s]; trades CPU for lower jitter (0 disables).
    """

    def __init__(self, frequency: float, *, spin: float = 0.0) -> None:
        if not 1.0 <= frequency <= 10_000.0:
            raise ConfigError(f"loop rate {frequency!r} Hz out of range [1, 10000]",
                              value=frequency, allowed=(1.0, 10_000.0))
        if not 0.0 <= spin < 1.0 / frequency:
            raise ConfigError(f"spin {spin!r} s must be in [0, period)", value=spin)
        self._period = 1.0 / frequency
        self._spin = spin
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

    def sleep(self) -> bool:
        """Wait for the next deadline. Returns False if this tick ran over it."""
        now = time.monotonic()
        on_time = now <= self._next
        if not on_time:
            self._overruns += 1
            behind = now - self._next
            if behind > self._period:  # skip whole periods rather than bursting to catch up
                skip = int(behind / self._period)
                self._missed += skip
                self._next += skip * self._period
        else:
            wait = self._next - now - self._spin
            if wait > 0:
                time.sleep(wait)
            while time.monotonic() < self._next:
                pass
        wake = time.monotonic()
        i = self._i % _WINDOW
        self._late[i] = wake - self._next
        if self._last_wake is not None:
            self._periods[i] = wake - self._last_wake
        self._last_wake = wake
        self._i += 1
        self._ticks += 1
        self._next += self._period
        return on_time

    def stats(self) -> RateStats:
        n = min(self._i, _WINDOW)
        if n == 0:
            return RateStats(self._ticks, self._overruns, self._missed, 0.0, 0.0, 0.0, 0.0)
        late = self._late[:n] * 1e6
        periods = self._periods[:n]
        periods = periods[periods > 0]
        p50, p99 = np.percentile(late, (50, 99))
        return RateStats(
            ticks=self._ticks,
            overruns=self._overruns,
            missed=self._missed,
            period_us_mean=float(periods.mean() * 1e6) if periods.size else 0.0,
            jitter_us_p50=float(p50),
            jitter_us_p99=float(p99),
            jitter_us_max=float(late.max()),
        )
