"""Real-time helpers for the fixed-rate processes: the GIL switch interval, scheduling
priority, a frozen heap, stop signals, and the CPU time per cycle a loop reports.

See ``shared/reference/zenoh.md`` for the measurements behind the GIL figure.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
import time

import numpy as np

from cdmp.errors import CdmpError

__all__ = ["tune_gil", "realtime_priority", "freeze_heap", "install_stop_signals",
           "raise_priority", "lower_priority", "CycleCpu"]

log = logging.getLogger(__name__)


def tune_gil(interval_s: float = 0.0002) -> None:
    """Short GIL switch interval for compute-heavy processes (zenoh.md: GIL pitfall)."""
    sys.setswitchinterval(interval_s)


def realtime_priority(priority: int) -> bool:
    """Run this thread, and every thread it starts from now on (Zenoh's, if called before the
    session opens), under ``SCHED_FIFO`` at ``priority`` (1-99; 0 leaves the scheduling as
    it is). Opt-in, for the hot loops of a deployment (``--rt-priority``): on a shared machine
    it keeps other processes from delaying the 1 kHz wake-ups; the kernel's real-time
    throttling still leaves the CPU to them for part of every second. Returns False, with a
    warning, when the system refuses (no CAP_SYS_NICE)."""
    if priority <= 0:
        return False
    if priority > 99:
        raise CdmpError(f"real-time priority {priority} outside [1, 99]", value=priority)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as e:
        log.warning("cannot run under SCHED_FIFO %d (%s): normal scheduling", priority, e)
        return False
    return True


def freeze_heap() -> None:
    """Before a hot loop: collect once, then move every object alive now (the imported
    MuJoCo, Pinocchio, numpy modules) out of the garbage collector's reach, so a full
    collection no longer stalls the loop for tens of milliseconds."""
    gc.collect()
    gc.freeze()


def install_stop_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` (main thread only); a second signal exits at once."""

    def handler(signum, _frame):
        if stop.is_set():
            raise SystemExit(128 + signum)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def raise_priority(nice: int) -> None:
    """Set this process's nice value to ``nice`` if that raises its priority and is allowed.

    On Linux the nice value is per thread: every thread of the process gets it (the threads
    started later inherit it).
    """
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    changed = 0
    for tid in tids:
        try:
            if nice < os.getpriority(os.PRIO_PROCESS, tid):
                os.setpriority(os.PRIO_PROCESS, tid, nice)
                changed += 1
        except OSError as e:  # not permitted (or the thread is gone): normal priority
            log.info("cannot raise thread %d to nice %d: %s", tid, nice, e)
    if changed:
        log.info("nice %d for %d threads", nice, changed)


def lower_priority(nice: int) -> int:
    """Set this process's nice value to ``nice`` (0-19) where it is below: a process outside
    the control loop on the cell's host (the view, the library) yields the cores to it. Never
    lowers it (a process started under ``nice -n 19`` stays there). Every thread of the process
    now, and the threads started later (they inherit it): call it before Zenoh's or a server's
    threads start. Returns the main thread's nice value now."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tids = [0]
    for tid in tids:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
        except OSError:  # the thread is gone
            continue
    return os.getpriority(os.PRIO_PROCESS, 0)


class CycleCpu:
    """The CPU time this process spends per loop cycle: every thread of it (the loop's, the
    bus's callback and I/O threads), so a cycle's cost includes the Zenoh work it causes.

    The loop calls :meth:`mark` once at the start of every cycle (one ``process_time``
    read, about 0.4 us here, and one store into a preallocated ring: no numpy allocation);
    the sample is the process's CPU time [s] since the previous mark. :meth:`report`, once
    a second with the loop's statistics, summarises the samples since the last report as
    whole microseconds (``cpu_us_p50``, ``cpu_us_p99``, ``cpu_us_mean``, and
    ``cpu_cycles``, how many) and starts a new window.

    Args:
        window: samples kept between two reports; more cycles than this in one report's
            window keep the newest only.
    """

    __slots__ = ("_d", "_n", "_last", "_w")

    def __init__(self, window: int = 8192) -> None:
        if window < 1:
            raise CdmpError(f"CycleCpu window {window!r} must be >= 1", value=window)
        self._w = window
        self._d = np.zeros(window)
        self._n = 0
        self._last = -1.0

    def mark(self) -> None:
        """A cycle starts now: the previous one took the CPU time since the last mark."""
        c = time.process_time()
        if self._last >= 0.0:
            self._d[self._n % self._w] = c - self._last
            self._n += 1
        self._last = c

    def skip(self) -> None:
        """The time since the last mark was no cycle (an idle wait): its CPU is not a
        sample; the next :meth:`mark` starts afresh."""
        self._last = -1.0

    def report(self) -> dict[str, int]:
        """The window's figures [us] (all zero with no sample), and a new window."""
        n = min(self._n, self._w)
        self._n = 0
        if n == 0:
            return {"cpu_us_p50": 0, "cpu_us_p99": 0, "cpu_us_mean": 0, "cpu_cycles": 0}
        d = self._d[:n]
        k50, k99 = (n - 1) // 2, int(0.99 * (n - 1))
        part = np.partition(d, (k50, k99))
        return {"cpu_us_p50": int(part[k50] * 1e6), "cpu_us_p99": int(part[k99] * 1e6),
                "cpu_us_mean": int(d.mean() * 1e6), "cpu_cycles": n}
