"""cdmp bench loop's CPU accounting: /proc CPU time of a real child process over a window,
and the per-cycle percentiles taken from the ProcessStats that arrived inside it."""

from __future__ import annotations

import subprocess
import sys
import time

from cdmp.apps.bench_loop import _CpuWindow, _proc_cpu
from cdmp.protocol import ProcessStats

_BURN = "import time\nend = time.process_time() + {s}\nwhile time.process_time() < end: pass\n" \
        "time.sleep(30)"


def _stats(t: float, p50: int, p99: int, n: int = 1000) -> tuple[float, ProcessStats]:
    return t, ProcessStats(seq=1, stamp=time.time(), process="driver", counters={
        "cpu_us_p50": p50, "cpu_us_p99": p99, "cpu_us_mean": p50, "cpu_cycles": n})


def test_a_window_counts_the_child_cpu_per_cycle_and_the_stats_inside_it():
    child = subprocess.Popen([sys.executable, "-c", _BURN.format(s=0.6)])
    try:
        w = _CpuWindow({"driver": child})
        deadline = time.monotonic() + 30.0
        while _proc_cpu(child.pid) - w.c0["driver"] < 0.6 and time.monotonic() < deadline:
            time.sleep(0.05)
        t0 = w.t0
        time.sleep(max(0.0, t0 + 2.0 - time.monotonic()))  # the stats below are in the past
        stats = {"driver": [
            _stats(t0 + 0.5, 900, 9000),  # covers a second mostly before the window: left out
            _stats(t0 + 1.5, 100, 300), _stats(t0 + 1.6, 200, 500), _stats(t0 + 1.7, 300, 700),
            _stats(t0 + 1.8, 1, 1, n=0),  # a second without a cycle: left out
            _stats(time.monotonic() + 60.0, 900, 9000),  # after the window: left out
        ]}
        out = w.close({"driver": 600}, stats)
    finally:
        child.kill()
        child.wait()
    d = out["driver"]
    # 0.6 s of CPU (the child's own start-up adds some) over 600 cycles: >= 1000 us each
    assert 1000.0 <= d["us_per_cycle"] < 2500.0
    assert d["p50"] == 200.0 and d["p99"] == 500.0  # medians of the three seconds inside
    assert d["cycles"] == 600 and 0.0 < d["core_pct"] <= 100.0
    assert len(out["loadavg"]) == 3


def test_no_cycle_gives_no_figure_per_cycle():
    child = subprocess.Popen([sys.executable, "-c", _BURN.format(s=0.0)])
    try:
        out = _CpuWindow({"generator": child}).close({"generator": 0}, {})
    finally:
        child.kill()
        child.wait()
    g = out["generator"]
    assert g["us_per_cycle"] is None and g["p50"] is None and g["p99"] is None
