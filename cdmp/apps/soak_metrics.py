"""What ``cdmp bench soak`` measures, and the arithmetic over it: resident memory and CPU time
of every process (from ``/proc``), seq gaps and cycle gaps of what this process hears on the
bus, deadline-miss bursts of sampled counters, memory growth after a warm-up."""

from __future__ import annotations

import os
import threading
import time

import msgpack
import numpy as np

from cdmp.protocol import ProcessStats, decode

__all__ = ["RssSampler", "SeqTrack", "CycleGaps", "Monitor", "GAP_BINS_MS", "miss_bursts",
           "memory_summary", "cpu_pct", "counter_deltas"]

GAP_BINS_MS = (2.0, 5.0, 20.0, 100.0)
"""Edges of the driver-cycle gap histogram [ms]."""


def _vmrss_mb(pid: int) -> float | None:
    """Current resident memory of a process [MB] (``None`` once it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    """CPU time (user + system) a process has used [s]."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class RssSampler:
    """Samples VmRSS (and CPU time) of named processes every ``period`` s in a thread."""

    def __init__(self, pids: dict[str, int], period: float = 1.0) -> None:
        self.pids = pids
        self.period = period
        self.series: dict[str, list[tuple[float, float]]] = {n: [] for n in pids}
        self.cpu: dict[str, list[tuple[float, float]]] = {n: [] for n in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rss-sampler", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            for name, pid in self.pids.items():
                mb = _vmrss_mb(pid)
                if mb is not None:
                    self.series[name].append((now, mb))
                cpu = _cpu_s(pid)
                if cpu is not None:
                    self.cpu[name].append((now, cpu))
            self._stop.wait(self.period)


class SeqTrack:
    """Seq gaps of one topic at this subscriber (lost, and duplicated or reordered)."""

    __slots__ = ("received", "lost", "reordered", "last")

    def __init__(self) -> None:
        self.received = 0
        self.lost = 0
        self.reordered = 0
        self.last = -1

    def add(self, seq: int) -> bool:
        """Count one message; True if it directly follows the previous one."""
        self.received += 1
        if self.last < 0:
            self.last = seq
            return False
        if seq <= self.last:
            self.reordered += 1
            return False
        follows = seq == self.last + 1
        self.lost += seq - self.last - 1
        self.last = seq
        return follows

    def summary(self) -> dict:
        total = self.received + self.lost
        return {"received": self.received, "lost": self.lost, "reordered": self.reordered,
                "lost_pct": round(100.0 * self.lost / total, 4) if total else 0.0}


class CycleGaps:
    """Gaps between consecutive states of a fixed-period stream, on the sender's stamps.

    A gap over 1.5 periods is a late cycle; ``round(gap / period) - 1`` periods were missed
    in it. A burst is a run of consecutive late cycles (a lost message ends the run).
    """

    def __init__(self, period: float) -> None:
        self.period_ms = period * 1e3
        self.reset()

    def reset(self) -> None:
        self.over = [0] * len(GAP_BINS_MS)
        self.max_ms = 0.0
        self.late = 0
        self.missed = 0
        self.bursts = 0
        self.longest_ms = 0.0
        self.longest_missed = 0
        self._burst_ms = 0.0
        self._burst_missed = 0

    def add(self, gap_ms: float) -> None:
        if gap_ms > self.max_ms:
            self.max_ms = gap_ms
        for i, edge in enumerate(GAP_BINS_MS):
            if gap_ms > edge:
                self.over[i] += 1
        if gap_ms > 1.5 * self.period_ms:
            missed = int(round(gap_ms / self.period_ms)) - 1
            self.late += 1
            self.missed += missed
            self._burst_ms += gap_ms
            self._burst_missed += missed
        else:
            self.end_burst()

    def end_burst(self) -> None:
        if self._burst_missed or self._burst_ms:
            self.bursts += 1
            if self._burst_ms > self.longest_ms:
                self.longest_ms = self._burst_ms
                self.longest_missed = self._burst_missed
        self._burst_ms = 0.0
        self._burst_missed = 0

    def summary(self, minutes: float) -> dict:
        self.end_burst()
        return {"max_gap_ms": round(self.max_ms, 1),
                **{f"over_{e:g}ms": n for e, n in zip(GAP_BINS_MS, self.over, strict=True)},
                "late_cycles": self.late, "missed_periods": self.missed, "bursts": self.bursts,
                "bursts_per_min": round(self.bursts / minutes, 2) if minutes > 0 else None,
                "longest_burst_ms": round(self.longest_ms, 1),
                "longest_burst_missed": self.longest_missed}


class Monitor:
    """What this process hears on the bus. Callbacks only count and append."""

    def __init__(self, driver_period: float = 0.001) -> None:
        self.topics: dict[str, SeqTrack] = {}
        self.cycles = CycleGaps(driver_period)
        self._state_stamp = 0.0
        self.gen_overruns: list[tuple[float, int]] = []
        self.stats: dict[str, list[tuple[float, dict]]] = {}
        self.telem_gap_max_ms = 0.0
        self._telem_stamp = 0.0
        self.errors = 0

    def start_window(self) -> None:
        """Count from now on (the soak loop), not the start-up."""
        self.cycles.reset()
        for track in self.topics.values():
            track.received = track.lost = track.reordered = 0
        self.telem_gap_max_ms = 0.0
        self.errors = 0

    def _track(self, key: str) -> SeqTrack:
        track = self.topics.get(key)
        if track is None:
            track = self.topics[key] = SeqTrack()
        return track

    def on_state(self, sample) -> None:
        try:
            obj = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            stamp = float(obj["stamp"])
            if self._track("driver/state").add(int(obj["seq"])):
                if self._state_stamp:
                    self.cycles.add((stamp - self._state_stamp) * 1e3)
            else:
                self.cycles.end_burst()
            self._state_stamp = stamp
        except Exception:
            self.errors += 1

    def on_gen_status(self, sample) -> None:
        try:
            obj = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            self._track("generator/status").add(int(obj["seq"]))
            self.gen_overruns.append((time.monotonic(), int(obj["overruns"])))
        except Exception:
            self.errors += 1

    def on_sup_status(self, sample) -> None:
        try:
            obj = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            self._track("supervisor/status").add(int(obj["seq"]))
        except Exception:
            self.errors += 1

    def on_telemetry(self, sample) -> None:
        try:
            payload = sample.payload.to_bytes()
            obj = msgpack.unpackb(payload, raw=False)
            key = str(sample.key_expr).split("/telemetry/", 1)[-1]
            if obj.get("_t") == "ProcessStats":
                msg = decode(payload, ProcessStats)
                self._track(f"stats/{msg.process}").add(msg.seq)
                self.stats.setdefault(msg.process, []).append(
                    (time.monotonic(), dict(msg.counters)))
            else:  # GeneratorTelemetry, every 10th tick
                stamp = float(obj["stamp"])
                if self._track(f"telemetry/{key}").add(int(obj["seq"])) and self._telem_stamp:
                    self.telem_gap_max_ms = max(self.telem_gap_max_ms,
                                                (stamp - self._telem_stamp) * 1e3)
                self._telem_stamp = stamp
        except Exception:
            self.errors += 1


def miss_bursts(series: list[tuple[float, int]], t_from: float, t_to: float) -> dict:
    """Deadline misses from a sampled cumulative counter over ``[t_from, t_to]``.

    A burst is a run of consecutive sample intervals in each of which the counter grew; its
    size is the misses in it, its length the time from the sample before it to its last
    sample (an upper bound) [s].
    """
    pts = [(t, c) for t, c in series if t_from <= t <= t_to]
    if len(pts) < 2:
        return {"total": None, "bursts": None, "bursts_per_min": None, "longest_burst": None,
                "longest_burst_s": None, "worst_interval": None, "sample_s": None}
    t = np.array([p[0] for p in pts])
    c = np.array([p[1] for p in pts], dtype=np.int64)
    d = np.clip(np.diff(c), 0, None)
    bursts: list[tuple[float, int]] = []
    start, size = None, 0
    for i, di in enumerate(d):
        if di > 0:
            if start is None:
                start, size = t[i], 0
            size += int(di)
            end = t[i + 1]
        elif start is not None:
            bursts.append((float(end - start), size))
            start = None
    if start is not None:
        bursts.append((float(end - start), size))
    minutes = (t[-1] - t[0]) / 60.0
    longest = max(bursts, key=lambda b: b[1]) if bursts else (0.0, 0)
    return {
        "total": int(d.sum()),
        "bursts": len(bursts),
        "bursts_per_min": round(len(bursts) / minutes, 2) if minutes > 0 else None,
        "longest_burst": int(longest[1]),
        "longest_burst_s": round(longest[0], 2),
        "worst_interval": int(d.max()) if d.size else 0,
        "sample_s": round(float(np.median(np.diff(t))), 3),
    }


def memory_summary(series: list[tuple[float, float]], t0: float, t_warm: float) -> dict:
    """Resident memory over the loop [MB]: at ``t0``, after the warm-up (``t_warm``), at the
    end, the peak, and the growth after the warm-up (end minus warm; slope [MB/min])."""
    pts = [(t, mb) for t, mb in series if t >= t0]
    if not pts:
        return {"start_mb": None, "warm_mb": None, "end_mb": None, "peak_mb": None,
                "growth_mb": None, "mb_per_min": None, "samples": 0}
    warm = [(t, mb) for t, mb in pts if t >= t_warm]
    out = {"start_mb": round(pts[0][1], 1), "warm_mb": round(warm[0][1], 1) if warm else None,
           "end_mb": round(pts[-1][1], 1), "peak_mb": round(max(mb for _, mb in pts), 1),
           "growth_mb": round(pts[-1][1] - warm[0][1], 2) if warm else None,
           "mb_per_min": None, "samples": len(pts)}
    if len(warm) >= 3 and warm[-1][0] > warm[0][0]:
        t = np.array([p[0] for p in warm])
        mb = np.array([p[1] for p in warm])
        out["mb_per_min"] = round(float(np.polyfit(t - t[0], mb, 1)[0]) * 60.0, 3)
    return out


def cpu_pct(series: list[tuple[float, float]], t0: float) -> float | None:
    """Mean CPU use over the loop [% of one core]."""
    pts = [(t, c) for t, c in series if t >= t0]
    if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
        return None
    return round(100.0 * (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]), 1)


def counter_deltas(samples: list[tuple[float, dict]], t0: float) -> dict[str, int]:
    """Growth of every integer counter from the last sample before ``t0`` (or the first
    after) to the last sample."""
    if not samples:
        return {}
    before = [c for t, c in samples if t < t0]
    first = before[-1] if before else samples[0][1]
    last = samples[-1][1]
    return {k: int(v) - int(first.get(k, 0)) for k, v in sorted(last.items())
            if isinstance(v, int) and not isinstance(v, bool) and k != "jitter_us_p99"}

