"""What one thread wake-up costs in CPU on this machine: two Python threads ping-pong N
times through a gate, as a loop and a bus callback hand samples over (``threading.Event``,
what :class:`cdmp.bus.Latest` waits on, against a bare lock). Prints the CPU time
(``process_time``, both threads) and the wall time per round trip (two wake-ups), best of 6,
with the GIL switch interval the loops use (0.2 ms).

    nice -n 10 .venv/bin/python scripts/measure/wake_cost.py
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

N = 4000


class _EventGate:
    """Latest's pattern: a counter and an Event."""

    def __init__(self) -> None:
        self.e, self.n, self.taken = threading.Event(), 0, 0

    def post(self) -> None:
        self.n += 1
        self.e.set()

    def wait(self, timeout: float) -> None:
        if self.taken == self.n:
            self.e.clear()
            if self.taken == self.n:
                self.e.wait(timeout)
        self.taken = self.n


class _LockGate:
    """A bare lock released by the poster when the waiter waits."""

    def __init__(self) -> None:
        self.gate, self.mutex = threading.Lock(), threading.Lock()
        self.gate.acquire()
        self.n = self.taken = 0
        self.waiting = False

    def post(self) -> None:
        with self.mutex:
            self.n += 1
            if self.waiting:
                self.waiting = False
                self.gate.release()

    def wait(self, timeout: float) -> None:
        with self.mutex:
            if self.taken != self.n:
                self.taken = self.n
                return
            self.waiting = True
        got = self.gate.acquire(timeout=timeout)
        with self.mutex:
            if not got and not self.waiting:  # released just after the timeout
                self.gate.acquire()
            self.waiting = False
            self.taken = self.n


def _round_trips(gate: type) -> tuple[float, float]:
    a, b = gate(), gate()

    def peer() -> None:
        for _ in range(N):
            a.wait(1.0)
            b.post()

    t = threading.Thread(target=peer)
    t.start()
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(N):
        a.post()
        b.wait(1.0)
    t.join()
    return (time.process_time() - c0) / N * 1e6, (time.perf_counter() - w0) / N * 1e6


def main() -> int:
    sys.setswitchinterval(0.0002)
    best: dict[str, list[float]] = {}
    for _ in range(6):
        for gate in (_EventGate, _LockGate):
            cpu, wall = _round_trips(gate)
            b = best.setdefault(gate.__name__.strip("_"), [1e9, 1e9])
            b[0], b[1] = min(b[0], cpu), min(b[1], wall)
    print(json.dumps({name: {"cpu_us_per_wakeup": round(c / 2, 1),
                             "wall_us_per_round_trip": round(w, 1)}
                      for name, (c, w) in best.items()} | {
        "loadavg": Path("/proc/loadavg").read_text().split()[:3]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
