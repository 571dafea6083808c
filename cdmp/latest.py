"""Latest-value subscriptions of the bus: what a hot loop reads its input from.

- :class:`Latest`: a Zenoh callback stores the newest payload; the loop takes it on its own
  clock (the rule of :mod:`cdmp.bus`: no decoding, no Zenoh call in a callback).
- :class:`Polled`: the same interface over a ring channel the loop polls, for two roles on one
  session (:meth:`cdmp.bus.Bus.share`), where a local ``put`` fills it inside the call.

:class:`cdmp.bus.Bus` makes them (``Bus.latest``); both are re-exported by :mod:`cdmp.bus`.
"""

from __future__ import annotations

import threading
import time

import zenoh

__all__ = ["Latest", "Polled"]


class Latest:
    """A latest-value subscription: the callback only stores the newest payload.

    ``take()`` returns the newest payload once (``None`` when nothing new arrived);
    ``take_stamped()`` returns it with its arrival time; ``peek()`` returns it without
    consuming. The callback stamps each arrival with ``time.monotonic()`` (one clock read, no
    decoding), so a loop can tell the bus latency of a sample from its own wait for its next
    cycle. Counters: ``received``.
    """

    __slots__ = ("_sub", "_payload", "_stamp", "_count", "_taken", "_lock", "_event")

    def __init__(self) -> None:
        self._payload: bytes | None = None
        self._stamp = 0.0
        self._count = 0
        self._taken = 0
        self._lock = threading.Lock()
        self._event = threading.Event()
        self._sub = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        stamp = time.monotonic()
        with self._lock:
            self._payload = payload
            self._stamp = stamp
            self._count += 1
        self._event.set()

    @property
    def received(self) -> int:
        return self._count

    @property
    def fresh(self) -> bool:
        """A sample newer than the last ``take()`` is waiting."""
        return self._taken != self._count

    @property
    def stamp(self) -> float:
        """Monotonic arrival time of the newest sample (0 if none) [s]."""
        return self._stamp

    @property
    def age(self) -> float:
        """Seconds since the last sample arrived (inf if none) [s]."""
        return time.monotonic() - self._stamp if self._count else float("inf")

    def take(self) -> bytes | None:
        with self._lock:
            if self._taken == self._count:
                return None
            self._taken = self._count
            return self._payload

    def take_stamped(self) -> tuple[bytes | None, float]:
        """Like :meth:`take`, with the payload's monotonic arrival time [s] (0 if none)."""
        with self._lock:
            if self._taken == self._count:
                return None, 0.0
            self._taken = self._count
            return self._payload, self._stamp

    def peek(self) -> bytes | None:
        return self._payload

    def wait(self, timeout: float) -> bool:
        """Block until a sample newer than the last ``take()`` arrives, or timeout."""
        if self._taken != self._count:
            return True
        self._event.clear()
        if self._taken != self._count:
            return True
        return self._event.wait(timeout)


class Polled:
    """A latest-value subscription read by polling a ring channel, for a loop that shares its
    session with the publisher (:meth:`Bus.share`): a local ``put`` lands in the channel
    inside the call, so the reader finds it at once, with no callback and no thread wake-up
    between the two roles. Samples from other processes land there too (from Zenoh's receive
    thread). The interface is :class:`Latest`'s; the arrival time is when the loop took the
    sample out of the channel, and ``received`` counts what the loop found there (a ring
    of ``RING`` samples: more arrivals between two reads than that are dropped uncounted).

    :meth:`wait` finds a local sample at once; anything else it polls for every
    ``POLL_S``, so it is for the lockstep pair, not for a real-time loop.
    """

    RING = 16
    POLL_S = 0.0002  # [s]

    __slots__ = ("_sub", "_payload", "_stamp", "_count", "_taken")

    def __init__(self, sub) -> None:
        self._sub = sub
        self._payload: bytes | None = None
        self._stamp = 0.0
        self._count = 0
        self._taken = 0

    def _pull(self) -> None:
        got = None
        while (sample := self._sub.try_recv()) is not None:
            got = sample
            self._count += 1
        if got is not None:
            self._payload = got.payload.to_bytes()
            self._stamp = time.monotonic()

    @property
    def received(self) -> int:
        self._pull()
        return self._count

    @property
    def fresh(self) -> bool:
        self._pull()
        return self._taken != self._count

    @property
    def stamp(self) -> float:
        return self._stamp

    @property
    def age(self) -> float:
        self._pull()
        return time.monotonic() - self._stamp if self._count else float("inf")

    def take(self) -> bytes | None:
        self._pull()
        if self._taken == self._count:
            return None
        self._taken = self._count
        return self._payload

    def take_stamped(self) -> tuple[bytes | None, float]:
        payload = self.take()
        return (payload, self._stamp) if payload is not None else (None, 0.0)

    def peek(self) -> bytes | None:
        self._pull()
        return self._payload

    def wait(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            self._pull()
            if self._taken != self._count:
                return True
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            time.sleep(min(self.POLL_S, left))
