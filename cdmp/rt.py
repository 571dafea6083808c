"""Real-time helpers for the fixed-rate processes: the GIL switch interval, scheduling
priority, a frozen heap, and stop signals.

See ``shared/reference/zenoh.md`` for the measurements behind the GIL figure.
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading

from cdmp.errors import CdmpError

__all__ = ["tune_gil", "realtime_priority", "freeze_heap", "install_stop_signals",
           "raise_priority"]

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
