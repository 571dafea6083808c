"""``cdmp bench soak`` end to end (real processes, real time, real Zenoh on loopback), and its
pure helpers. The benchmark asserts nothing itself; these tests check that it runs task and
collision cycles and reports every documented figure — not how fast the loaded VM was."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from cdmp.apps import bench_soak, soak_metrics

PROCESSES = {"driver", "generator", "library", "supervisor", "soak"}


def test_bursts_are_runs_of_intervals_with_misses():
    series = [(0.0, 0), (1.0, 0), (2.0, 3), (3.0, 5), (4.0, 5), (5.0, 6), (6.0, 6)]
    b = bench_soak.miss_bursts(series, 0.0, 10.0)
    assert b["total"] == 6 and b["bursts"] == 2 and b["worst_interval"] == 3
    assert b["longest_burst"] == 5 and b["longest_burst_s"] == 2.0  # from t=1 to t=3
    assert b["bursts_per_min"] == 20.0 and b["sample_s"] == 1.0
    # the window counts: misses before t_from are not this run's
    assert bench_soak.miss_bursts(series, 3.0, 10.0)["total"] == 1
    assert bench_soak.miss_bursts(series[:1], 0.0, 10.0)["total"] is None


def test_driver_cycle_bursts_are_runs_of_late_states():
    gaps = soak_metrics.CycleGaps(0.001)
    for gap_ms in (1.0, 1.0, 3.0, 5.0, 1.0, 1.0, 10.0, 1.1, 0.9):
        gaps.add(gap_ms)
    s = gaps.summary(minutes=0.5)
    assert s["late_cycles"] == 3 and s["missed_periods"] == 2 + 4 + 9
    assert s["bursts"] == 2 and s["bursts_per_min"] == 4.0
    assert s["longest_burst_ms"] == 10.0 and s["longest_burst_missed"] == 9
    assert s["max_gap_ms"] == 10.0 and s["over_2ms"] == 3 and s["over_5ms"] == 1


def test_memory_growth_is_measured_after_the_warm_up():
    series = [(float(t), 100.0 + (50.0 if t < 10 else 0.5 * t)) for t in range(0, 130)]
    m = bench_soak.memory_summary(series, t0=0.0, t_warm=10.0)
    assert m["start_mb"] == 150.0 and m["warm_mb"] == 105.0 and m["end_mb"] == 164.5
    assert m["peak_mb"] == 164.5 and m["growth_mb"] == 59.5
    assert m["mb_per_min"] == pytest.approx(30.0)  # 0.5 MB/s; the start-up spike ignored
    assert bench_soak.memory_summary([], 0.0, 1.0)["samples"] == 0


@pytest.mark.scenario
def test_soak_runs_task_and_wall_cycles_and_reports_every_figure():
    proc = subprocess.run(
        [sys.executable, "-m", "cdmp.apps.cli", "bench", "soak", "--duration", "40", "--json",
         "--quiet", "--command-timeout", "0.1"], capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert r["aborted"] is None, r["aborted"]
    assert r["command_timeout_s"] == 0.1
    assert r["exit_codes"] == dict.fromkeys(bench_soak.PROCESSES, 0)  # clean shutdown
    assert set(r["raw_rtt_us"]) >= {"p50", "p99", "p999"} and r["raw_rtt_us"]["p50"] > 0

    c = r["cycles"]
    log = r["cycle_log"]
    assert c["run"] == len(log) >= 2
    assert c["succeeded"] + c["failed"] + c["unfinished"] == c["run"]
    assert [rec["wall"] for rec in log[:2]] == [False, True]  # the 2nd cycle has the wall
    assert c["with_wall"] >= 1 and c["wall_not_hit"] == 0  # the wall stands in the path
    for rec in log:
        assert rec["outcome"] in ("ok", "ok_wall_not_hit", "unfinished") or rec[
            "outcome"].startswith("failed:"), rec
        assert rec["wall_s"] > 0.0 and isinstance(rec["interruptions"], list)

    assert set(r["memory"]) == PROCESSES
    for name, m in r["memory"].items():
        assert m["samples"] >= 20, name  # 1 Hz over the 40 s loop
        assert 10.0 < m["start_mb"] <= m["peak_mb"] and m["end_mb"] <= m["peak_mb"], name
        assert isinstance(m["growth_mb"], float) and isinstance(m["mb_per_min"], float)

    assert set(r["deadline_misses"]) == {"generator_overruns", "driver_overruns",
                                         "driver_missed_cycles"}
    for name, m in r["deadline_misses"].items():
        assert m["total"] >= 0 and m["bursts"] >= 0 and m["longest_burst"] <= m["total"], name
    g = r["driver_cycles"]
    assert g["max_gap_ms"] >= 0.5  # a 1 kHz stream: states about 1 ms apart, never closer
    assert g["missed_periods"] >= g["late_cycles"] >= g["bursts"] >= 0
    assert g["longest_burst_ms"] <= g["max_gap_ms"] * max(g["late_cycles"], 1)
    for key in ("watchdog_trips", "superseded_commands", "accepted_commands",
                "rejected_commands", "supervisor_faults", "supervisor_collisions"):
        assert isinstance(r[key], int) and r[key] >= 0, key
    assert r["accepted_commands"] > 1000  # the generator commanded the driver throughout

    lost = r["lost"]
    assert {"driver/state", "generator/status", "supervisor/status", "telemetry/generator",
            "stats/driver", "stats/generator", "stats/library"} <= set(lost)
    assert lost["driver/state"]["received"] > 2000  # 1 kHz, however slow a loaded VM gets it
    assert all(v["lost"] >= 0 and v["reordered"] >= 0 for v in lost.values())
    assert r["monitor_errors"] == 0
    assert len(r["loadavg_start"]) == len(r["loadavg_end"]) == 3

    table = bench_soak.format_table(r)
    assert "memory (VmRSS MB" in table and "driver_missed_cycles" in table
