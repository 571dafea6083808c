"""The soak's figures: the summary of what was measured over the loop, and the table
``cdmp bench soak`` prints."""

from __future__ import annotations

import os
from collections import Counter

import numpy as np

from cdmp.apps.soak_loop import SoakLoop
from cdmp.apps.soak_metrics import (
    GAP_BINS_MS,
    Monitor,
    RssSampler,
    counter_deltas,
    cpu_pct,
    memory_summary,
    miss_bursts,
)

__all__ = ["summarize", "format_table"]


def summarize(mon: Monitor, rss: RssSampler, soak: SoakLoop, *, t0: float, t_end: float,
             warm: float, ready_s: float, aborted: str | None, sup_counters: dict) -> dict:
    log = soak.log
    outcomes = Counter(r["outcome"] for r in log)
    walls = [r for r in log if r["wall"]]
    interruptions = Counter(c for r in log for c in r["interruptions"])
    cycles = {
        "run": len(log),
        "succeeded": sum(1 for r in log if r["outcome"].startswith("ok")),
        "clean": sum(1 for r in log if r["outcome"] == "ok" and not r["interruptions"]),
        "with_wall": len(walls),
        "collided": sum(1 for r in walls if r["collided"]),
        "recovered": sum(1 for r in walls if r["collided"] and r["outcome"] == "ok"),
        "wall_not_hit": outcomes.get("ok_wall_not_hit", 0),
        "failed": sum(n for k, n in outcomes.items() if k.startswith("failed")),
        "unfinished": outcomes.get("unfinished", 0),
        "failures": {k: n for k, n in sorted(outcomes.items()) if k.startswith("failed")},
        "interruptions": dict(sorted(interruptions.items())),
        "failure_examples": {r["outcome"]: (r.get("error") or r.get("reason") or "")[:160]
                             for r in reversed(log) if r["outcome"].startswith("failed")},
        "cycle_s_mean": round(float(np.mean([r["wall_s"] for r in log])), 2) if log else None,
    }
    counters = {name: counter_deltas(s, t0) for name, s in sorted(mon.stats.items())}
    drv = counters.get("driver", {})
    drv_series = mon.stats.get("driver", [])
    misses = {
        "generator_overruns": miss_bursts(mon.gen_overruns, t0, t_end),
        "driver_overruns": miss_bursts(
            [(t, int(c.get("overruns", 0))) for t, c in drv_series], t0, t_end),
        "driver_missed_cycles": miss_bursts(
            [(t, int(c.get("missed_cycles", 0))) for t, c in drv_series], t0, t_end),
    }
    return {
        "ready_s": round(ready_s, 1),
        "wall_s": round(t_end - t0, 1),
        "warmup_s": round(warm, 1),
        "aborted": aborted,
        "cycles": cycles,
        "memory": {name: memory_summary(s, t0, t0 + warm) for name, s in rss.series.items()},
        "cpu_pct": {name: cpu_pct(s, t0) for name, s in rss.cpu.items()},
        "deadline_misses": misses,
        "driver_cycles": mon.cycles.summary((t_end - t0) / 60.0),
        "generator_telemetry_gap_max_ms": round(mon.telem_gap_max_ms, 1),
        # a counter the driver never bumped is not in its stats yet
        "watchdog_trips": drv.get("watchdog_trips", 0) if drv_series else None,
        "superseded_commands": drv.get("superseded", 0) if drv_series else None,
        "accepted_commands": drv.get("accepted", 0) if drv_series else None,
        "rejected_commands": drv.get("rejected", 0) if drv_series else None,
        "supervisor_faults": int(sup_counters.get("faults", 0)),
        "supervisor_collisions": int(sup_counters.get("collisions", 0)),
        "lost": {k: v.summary() for k, v in sorted(mon.topics.items())},
        "monitor_errors": mon.errors,
        "counters": counters,
        "cycle_log": log,
    }


# -------------------------------------------------------------------------------- output


def _f(v, spec: str = ".1f", none: str = "-") -> str:
    return none if v is None else format(v, spec)


def format_table(r: dict) -> str:
    """The soak's figures as a readable table."""
    lines = [f"cdmp bench soak: {r['wall_s']:.0f} s {r['clock']} at {r['rate_hz']:.0f} Hz "
             f"(asked {r['duration_s']:.0f} s; system ready in {r['ready_s']:.0f} s)"]
    lines.append(f"machine load average (1/5/15 min) at the start {r['loadavg_start']}, at the "
                 f"end {r['loadavg_end']} on {os.cpu_count()} cores; driver watchdog "
                 + (f"{r['command_timeout_s'] * 1e3:.0f} ms" if r.get("command_timeout_s")
                    else "the driver's default"))
    if r.get("aborted"):
        lines.append(f"ABORTED: {r['aborted']}")
    raw = r.get("raw_rtt_us")
    if raw:
        lines.append(f"raw zenoh round trip (200 B, 2 processes): p50 {raw['p50']:.0f}  "
                     f"p99 {raw['p99']:.0f}  p99.9 {raw['p999']:.0f} us")
    c = r["cycles"]
    lines.append(f"task cycles: {c['run']} run, {c['succeeded']} succeeded, {c['failed']} "
                 f"failed{' ' + str(c['failures']) if c['failures'] else ''}, "
                 f"{c['unfinished']} cut at the end; mean "
                 f"{_f(c['cycle_s_mean'])} s a cycle")
    lines.append(f"  clean (no hold on the way) {c['clean']}; with a wall {c['with_wall']}: "
                 f"collided {c['collided']}, completed after resume {c['recovered']}, wall not "
                 f"hit {c['wall_not_hit']}")
    lines.append("  holds answered with resume: " + (", ".join(
        f"{k} {n}" for k, n in c["interruptions"].items()) or "none"))
    for outcome, why in sorted(c["failure_examples"].items()):
        lines.append(f"  e.g. {outcome}: {why}")
    lines.append(f"memory (VmRSS MB; growth after a {r['warmup_s']:.0f} s warm-up)")
    lines.append(f"  {'process':<11}{'start':>8}{'warm':>8}{'end':>8}{'peak':>8}"
                 f"{'growth':>9}{'MB/min':>9}{'CPU %':>8}")
    for name, m in r["memory"].items():
        lines.append(f"  {name:<11}{_f(m['start_mb']):>8}{_f(m['warm_mb']):>8}"
                     f"{_f(m['end_mb']):>8}{_f(m['peak_mb']):>8}{_f(m['growth_mb'], '+.2f'):>9}"
                     f"{_f(m['mb_per_min'], '+.3f'):>9}{_f(r['cpu_pct'].get(name)):>8}")
    lines.append("deadline-miss counters (bursts: consecutive sample intervals with misses)")
    lines.append(f"  {'counter':<22}{'total':>8}{'bursts':>8}{'/min':>7}{'longest':>9}"
                 f"{'its s':>7}{'sample s':>10}")
    for name, m in r["deadline_misses"].items():
        lines.append(f"  {name:<22}{_f(m['total'], 'd'):>8}{_f(m['bursts'], 'd'):>8}"
                     f"{_f(m['bursts_per_min'], '.2f'):>7}{_f(m['longest_burst'], 'd'):>9}"
                     f"{_f(m['longest_burst_s'], '.1f'):>7}{_f(m['sample_s'], '.2f'):>10}")
    g = r["driver_cycles"]
    lines.append(f"driver cycles (gaps between its states, its own stamps): "
                 f"{g['late_cycles']} late, {g['missed_periods']} periods missed; "
                 f"{g['bursts']} bursts ({_f(g['bursts_per_min'], '.1f')}/min), longest "
                 f"{g['longest_burst_ms']:.1f} ms ({g['longest_burst_missed']} missed)")
    lines.append(f"  max gap {g['max_gap_ms']:.1f} ms; gaps "
                 + ", ".join(f">{e:g} ms: {g[f'over_{e:g}ms']}" for e in GAP_BINS_MS)
                 + f"; generator telemetry max gap {r['generator_telemetry_gap_max_ms']:.1f} ms")
    lines.append(f"watchdog trips {_f(r['watchdog_trips'], 'd')}; commands accepted "
                 f"{_f(r['accepted_commands'], 'd')}, superseded (overwritten unread) "
                 f"{_f(r['superseded_commands'], 'd')}, rejected "
                 f"{_f(r['rejected_commands'], 'd')}; supervisor faults "
                 f"{r['supervisor_faults']}, collisions {r['supervisor_collisions']}")
    lines.append("messages lost at this subscriber (seq gaps; reordered: a seq not above the last)")
    lines.append(f"  {'topic':<24}{'received':>10}{'lost':>8}{'lost %':>9}{'reordered':>11}")
    for key, m in r["lost"].items():
        lines.append(f"  {key:<24}{m['received']:>10}{m['lost']:>8}{m['lost_pct']:>9.3f}"
                     f"{m['reordered']:>11}")
    return "\n".join(lines)

