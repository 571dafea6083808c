"""cdmp.rt.CycleCpu: the CPU time per cycle a loop reports, on this process's real clock."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from cdmp.errors import CdmpError
from cdmp.rt import CycleCpu


def _burn(seconds: float) -> None:
    """Spend ``seconds`` of this process's CPU time."""
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


_CYCLES = """
import json, time
from cdmp.rt import CycleCpu

def burn(seconds):
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass

cpu = CycleCpu()
cpu.mark()
t0 = time.process_time()
for i in range(101):  # 99 cycles of 1 ms and 2 of 10 ms
    burn(0.010 if i in (30, 70) else 0.001)
    cpu.mark()
total = time.process_time() - t0  # (read beside the marks: the cycles' own CPU time)
print(json.dumps({**cpu.report(), "own_us_mean": 1e6 * total / 101}))
"""


def test_a_cycle_is_the_cpu_time_between_two_marks():
    """In a fresh interpreter: process time counts every thread, and this test process runs
    others (bus sessions of earlier tests) that would add their CPU to the cycles'."""
    out = subprocess.run([sys.executable, "-c", _CYCLES], capture_output=True, text=True,
                         timeout=60, check=True)
    r = json.loads(out.stdout)
    assert r["cpu_cycles"] == 101
    # CPU time, not wall time: a loaded machine stretches the wall clock, not these
    assert 1000 <= r["cpu_us_p50"] < 1300
    assert 10000 <= r["cpu_us_p99"] < 11000  # the 2nd largest of 101
    # (99 + 20) / 101 ms at least; the mean is the cycles' own: this VM's process clock
    # sometimes steps 4 ms at once (a 1 ms burn read 5 ms), which moved a bound of 1450 us
    assert r["cpu_us_mean"] >= 1150 and abs(r["cpu_us_mean"] - r["own_us_mean"]) < 2


def test_sleeping_costs_no_cpu_and_each_report_starts_a_new_window():
    cpu = CycleCpu()
    cpu.mark()
    _burn(0.005)
    cpu.mark()
    assert cpu.report()["cpu_cycles"] == 1
    time.sleep(0.05)  # waiting for the next cycle is not CPU time
    cpu.mark()
    r = cpu.report()
    assert r["cpu_cycles"] == 1 and r["cpu_us_p50"] < 2000
    assert cpu.report() == {"cpu_us_p50": 0, "cpu_us_p99": 0, "cpu_us_mean": 0,
                            "cpu_cycles": 0}


def test_a_window_longer_than_the_ring_keeps_the_newest_samples():
    cpu = CycleCpu(window=4)
    cpu.mark()
    for _ in range(3):
        _burn(0.004)
        cpu.mark()
    for _ in range(4):
        cpu.mark()  # near-empty cycles overwrite the three long ones
    r = cpu.report()
    assert r["cpu_cycles"] == 4 and r["cpu_us_p99"] < 1000


def test_refuses_an_empty_window():
    with pytest.raises(CdmpError, match="window"):
        CycleCpu(window=0)


def test_a_skipped_stretch_is_no_sample():
    """An idle wait (a lockstep heartbeat) between two cycles is not counted as a cycle."""
    cpu = CycleCpu()
    cpu.mark()
    _burn(0.001)
    cpu.mark()
    _burn(0.02)  # the heartbeat's work
    cpu.skip()
    cpu.mark()
    _burn(0.001)
    cpu.mark()
    r = cpu.report()
    assert r["cpu_cycles"] == 2 and r["cpu_us_p99"] < 5000
