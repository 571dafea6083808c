"""``cdmp bench soak``: a long real-time run with repeated tasks and collisions.

The sim driver (real time, 1 kHz), the generator (1 kHz), a library on a temporary folder and
the supervisor start as separate processes on a private loopback port. Three demonstrations
are generated (joint-space motions between IK poses, the TCP pose from forward kinematics),
stored in the library and learned by the supervisor. Then, until ``--duration`` seconds have
passed, a five-step task (out, gripper, lift, gripper, home) runs again and again; every
``--collide-every``-th cycle (the second, then every k-th) a wall stands in the first step's
path: the robot collides, retreats and holds, the wall is removed and the operator resumes.
Any other hold on the way (the driver's watchdog after a stall, a step timeout) is resumed too,
up to five times a cycle, and counted by cause. A failed cycle (too many holds, a fault after
a long stall...) is counted, the system is brought back to IDLE at home (the fault
acknowledged), and the loop goes on.

Measured:

- resident memory (VmRSS from ``/proc``, 1 Hz) of every process and of this one: at the start
  of the loop, after the warm-up (``--warmup`` s, at most a third of the run), at the end, the
  peak, and the growth after the warm-up (end minus after-warm-up, and a least-squares slope);
  and the mean CPU use of each over the loop;
- deadline misses as time series: generator tick overruns (GeneratorStatus, about 10 Hz),
  driver cycle overruns and missed cycles (its ProcessStats, 1 Hz): totals, bursts (runs of
  consecutive sample intervals with misses), the longest burst, bursts per minute; and, at
  cycle resolution, the gaps between consecutive driver states on the driver's own stamps (a
  gap of n ms is n - 1 missed cycles; a burst is a run of consecutive late cycles);
- watchdog trips, superseded and rejected commands (driver counters), supervisor faults and
  collisions;
- lost messages: seq gaps on the driver state, generator status and telemetry, and every
  process's stats, as received by this process;
- a raw Zenoh round trip (200 B, two processes) as the reference, before the system starts.

Prints a table (``--json``: one JSON object); asserts nothing. Exits 0 unless the system could
not start.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from cdmp.bus import Bus, free_base_port
from cdmp.errors import CdmpError, SupervisorError
from cdmp.protocol import ClockMode, LibraryRequest, Mode, ProcessStats, decode

__all__ = ["main", "run_soak", "miss_bursts", "memory_summary", "format_table"]

PROCESSES = ("driver", "generator", "library", "supervisor")
PRIMITIVES = ("soak-out", "soak-lift", "soak-home")
_WALL = "soak-wall"
_GAP_BINS_MS = (2.0, 5.0, 20.0, 100.0)
_NOTABLE = ("collision", "step_timeout", "watchdog", "fault")


def _say(msg: str, quiet: bool) -> None:
    if not quiet:
        print(f"[soak] {msg}", file=sys.stderr, flush=True)


# -------------------------------------------------------------------------------- measuring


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


class _RssSampler:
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


class _SeqTrack:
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


class _CycleGaps:
    """Gaps between consecutive states of a fixed-period stream, on the sender's stamps.

    A gap over 1.5 periods is a late cycle; ``round(gap / period) - 1`` periods were missed
    in it. A burst is a run of consecutive late cycles (a lost message ends the run).
    """

    def __init__(self, period: float) -> None:
        self.period_ms = period * 1e3
        self.reset()

    def reset(self) -> None:
        self.over = [0] * len(_GAP_BINS_MS)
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
        for i, edge in enumerate(_GAP_BINS_MS):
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
                **{f"over_{e:g}ms": n for e, n in zip(_GAP_BINS_MS, self.over, strict=True)},
                "late_cycles": self.late, "missed_periods": self.missed, "bursts": self.bursts,
                "bursts_per_min": round(self.bursts / minutes, 2) if minutes > 0 else None,
                "longest_burst_ms": round(self.longest_ms, 1),
                "longest_burst_missed": self.longest_missed}


class _Monitor:
    """What this process hears on the bus. Callbacks only count and append."""

    def __init__(self, driver_period: float = 0.001) -> None:
        self.topics: dict[str, _SeqTrack] = {}
        self.cycles = _CycleGaps(driver_period)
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

    def _track(self, key: str) -> _SeqTrack:
        track = self.topics.get(key)
        if track is None:
            track = self.topics[key] = _SeqTrack()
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


def _cpu_pct(series: list[tuple[float, float]], t0: float) -> float | None:
    """Mean CPU use over the loop [% of one core]."""
    pts = [(t, c) for t, c in series if t >= t0]
    if len(pts) < 2 or pts[-1][0] <= pts[0][0]:
        return None
    return round(100.0 * (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]), 1)


def _counter_deltas(samples: list[tuple[float, dict]], t0: float) -> dict[str, int]:
    """Growth of every integer counter from the last sample before ``t0`` (or the first
    after) to the last sample."""
    if not samples:
        return {}
    before = [c for t, c in samples if t < t0]
    first = before[-1] if before else samples[0][1]
    last = samples[-1][1]
    return {k: int(v) - int(first.get(k, 0)) for k, v in sorted(last.items())
            if isinstance(v, int) and not isinstance(v, bool) and k != "jitter_us_p99"}


# -------------------------------------------------------------------------------- the task


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def make_demos(duration: float = 2.0, rate: float = 1000.0) -> tuple[dict, dict]:
    """The three demonstrations of the soak task (library ``demo`` bodies) and the wall that
    blocks the first: ``({name: body}, obstacle args)``.

    From the home pose: 25 cm sideways (+y), 10 cm up, back home; each a minimum-jerk
    joint-space motion between IK solutions, the TCP pose by forward kinematics.
    """
    from cdmp.robot.kinematics import Kinematics
    from generator import make_continuous

    kin = Kinematics.from_mjcf()
    q = np.array(kin.q_home, float)
    p_home, quat = kin.fk(q)
    targets = [p_home + np.array([0.0, 0.25, 0.0]), p_home + np.array([0.0, 0.25, 0.10]),
               p_home]
    n = int(round(duration * rate)) + 1
    t = np.linspace(0.0, duration, n)
    s = _min_jerk(n)
    demos, first_path = {}, None
    for k, (name, target) in enumerate(zip(PRIMITIVES, targets, strict=True)):
        q_goal = np.array(kin.q_home, float) if k == len(PRIMITIVES) - 1 else np.asarray(
            kin.ik(q, target, quat)[0], float)
        qs = q[None, :] + s[:, None] * (q_goal - q)[None, :]
        y = np.empty((n, 14))
        y[:, :7] = qs
        for i in range(n):
            pos, qu = kin.fk(qs[i])
            y[i, 7:10] = pos
            y[i, 10:14] = qu
        y[:, 10:14] = make_continuous(y[:, 10:14])
        demos[name] = {
            "t": t, "Y": y, "groups": {"joints": 7, "position": 3, "quaternion": "quaternion"},
            "columns": [f"q{i}" for i in range(1, 8)] + ["x", "y", "z", "qw", "qx", "qy", "qz"],
            "rate_hz": rate, "duration": duration, "mean_tcp_force": 0.0,
            "max_tcp_force": 0.0, "source": "generated", "label": f"soak {name}",
            "recorded_at": time.time(),
        }
        if first_path is None:
            first_path = y[:, 7:10].copy()
        q = q_goal
    # a wall across the first motion, 56 % of the way along (as the supervisor scenario's)
    progress = (first_path[:, 1] - first_path[0, 1]) / (first_path[-1, 1] - first_path[0, 1])
    at = first_path[int(np.argmin(np.abs(progress - 0.56)))]
    wall = {"name": _WALL, "shape": "box", "size": [0.1, 0.02, 0.15], "pos": at.tolist()}
    return demos, wall


def _task() -> dict:
    step = {"kind": "primitive", "space": "task", "threshold": 0.005, "timeout": 20.0}
    return {"name": "soak", "description": "cdmp bench soak", "steps": [
        {**step, "primitive": PRIMITIVES[0]},
        {"kind": "gripper", "action": "close"},
        {**step, "primitive": PRIMITIVES[1]},
        {"kind": "gripper", "action": "open"},
        {**step, "primitive": PRIMITIVES[2]},
    ]}


def _prepare(op, demos: dict) -> None:
    """Store the demonstrations in the library and have the supervisor learn them."""
    for name, body in demos.items():
        reply = op.bus.request(op.keys.library("put"), LibraryRequest(
            op="put", kind="demo", name=name, body=body, label=body["label"],
            stamp=time.time()), timeout=20.0)
        if not reply.ok:
            raise CdmpError(f"library put demo/{name}: {reply.error}")
        op.sup("learn", demo=name, name=name, label=body["label"])


# -------------------------------------------------------------------------------- the loop


class _Soak:
    """The operator's side of the soak: one task cycle at a time, recovering from failures."""

    def __init__(self, op, home: np.ndarray, wall: dict, *, cycle_timeout: float,
                 max_resumes: int = 5) -> None:
        self.op = op
        self.max_resumes = max_resumes
        self.home = home
        self.wall = wall
        self.task = _task()
        self.cycle_timeout = cycle_timeout
        self.wall_up = False
        self.log: list[dict] = []

    def _collisions(self) -> int:
        st = self.op.supervisor()
        return int(st.counters.get("collisions", 0)) if st is not None else 0

    def _remove_wall(self) -> None:
        if self.wall_up:
            self.op.sim("obstacle", action="remove", name=_WALL)
            self.wall_up = False

    def recover(self, timeout: float = 60.0) -> None:
        """Back to IDLE (ack a fault, stop a task), at home, without the wall.

        Raises:
            CdmpError: the supervisor did not come back to IDLE within ``timeout`` s.
        """
        op = self.op
        try:
            self._remove_wall()
        except CdmpError:  # gone already, or the driver is busy: try once more later
            self.wall_up = False
            with contextlib.suppress(CdmpError):
                op.sim("obstacle", action="remove", name=_WALL)
        deadline = time.monotonic() + timeout
        asked = 0.0
        while True:
            st = op.supervisor()
            if st is not None and st.stamp > asked and st.mode is Mode.IDLE:
                break
            if time.monotonic() > deadline:
                raise SupervisorError("the system did not come back to IDLE within "
                                      f"{timeout} s (mode {st.mode.value if st else None})")
            try:
                if st is not None and st.mode is Mode.FAULT:
                    op.sup("ack")
                elif st is None or st.mode is not Mode.IDLE:
                    op.sup("stop")
                asked = time.time()
            except CdmpError:
                pass  # e.g. the fault cannot be cleared yet: the driver state is stale
            time.sleep(0.3)
        op.sim("reset")
        # the reset zeroes the robot clock, and a state from before it may still be the
        # latest: wait on the state seq (never reset) instead
        seq = op.state().seq
        op.wait_until(lambda: op.state().seq > seq + 300, timeout=30,
                      what="300 driver cycles after the reset")

    def _at_home(self) -> bool:
        try:
            pos = np.array(self.op.state().tcp_pose[:3])
        except CdmpError:
            return False
        st = self.op.supervisor()
        return st is not None and st.mode is Mode.IDLE and bool(
            np.linalg.norm(pos - self.home) < 0.01)

    def _events(self, rec: dict) -> set[str]:
        """The kinds of the events of this cycle; the notable ones go into ``rec``."""
        events = self.op.new_events()
        notable = [f"{e.source}/{e.kind}: {e.message[:120]}" for e in events
                   if e.kind in _NOTABLE or e.severity.value != "INFO"]
        kept = rec.setdefault("events", [])
        kept.extend(notable[:max(0, 12 - len(kept))])
        return {e.kind for e in events}

    def cycle(self, index: int, with_wall: bool, until: float = math.inf) -> dict:
        """One task run; never raises CdmpError (a failure is counted and recovered).

        Every HOLD on the way is answered as an operator would: after a collision with the
        wall, the wall is removed and the task resumed; after a driver hold (a watchdog trip
        when a stalled VM starved the 1 kHz loop), a collision without a wall or a step
        timeout, the task is resumed, up to ``max_resumes`` times a cycle. Each such
        interruption is recorded with its cause. At ``until`` (monotonic) a cycle still
        running is left unfinished.
        """
        op = self.op
        t_start = time.monotonic()
        rec: dict[str, Any] = {"i": index, "wall": with_wall, "outcome": "", "collided": False,
                               "interruptions": []}
        try:
            if not self._at_home():
                self.recover()
            if with_wall:
                op.sim("obstacle", action="add", **self.wall)
                self.wall_up = True
            op.new_events()
            op.events.clear()
            collisions = self._collisions()
            try:
                op.sup("run", task_body=self.task)
            except SupervisorError:  # the status we judged by was old (a fault since)
                rec["interruptions"].append("run_refused")
                self.recover()
                if with_wall:
                    op.sim("obstacle", action="add", **self.wall)
                    self.wall_up = True
                op.sup("run", task_body=self.task)
            t_run = time.time()
            outcome = ""
            deadline = min(time.monotonic() + self.cycle_timeout, until)
            while not outcome:
                if time.monotonic() > deadline:
                    outcome = "unfinished" if deadline == until else "failed:cycle_timeout"
                    break
                time.sleep(0.05)
                st = op.supervisor()
                if st is None or st.stamp < t_run:
                    continue  # a status from before the last run / resume request
                if st.mode is Mode.HOLD:
                    kinds = self._events(rec)
                    now_collisions = self._collisions()
                    # the counter misses a collision seen only as a stopped runner: the
                    # event says it too
                    collided = now_collisions > collisions or "collision" in kinds
                    collisions = now_collisions
                    cause = ("wall" if collided and self.wall_up else
                             "collision_without_wall" if collided else
                             "driver_hold" if "driver_hold" in kinds or "driver held" in
                             st.message else
                             "step_timeout" if "step_timeout" in kinds else "hold")
                    rec["interruptions"].append(cause)
                    rec["collided"] = rec["collided"] or cause == "wall"
                    if len(rec["interruptions"]) > self.max_resumes:
                        outcome = f"failed:{cause}"
                        rec["reason"] = st.message[:200]
                        break
                    if cause == "wall":
                        self._remove_wall()
                    op.wait_robot(0.2, timeout=30)
                    try:
                        op.sup("resume")
                    except SupervisorError:  # it left HOLD meanwhile (a fault): look again
                        rec["interruptions"].append("resume_refused")
                    t_run = time.time()
                elif st.mode is Mode.FAULT:
                    outcome = "failed:fault"
                    self._events(rec)
                    rec["reason"] = st.fault[:200]
                elif st.mode is Mode.IDLE:
                    time.sleep(0.3)  # let the last events arrive
                    kinds = self._events(rec)
                    outcome = "ok" if "task_done" in kinds else "failed:idle_without_task_done"
            if outcome == "ok" and with_wall and not rec["collided"]:
                outcome = "ok_wall_not_hit"
            rec["outcome"] = outcome
        except CdmpError as e:
            rec["outcome"] = f"failed:{type(e).__name__}"
            rec["error"] = str(e)[:200]
        if not rec["outcome"].startswith("ok") or self.wall_up:
            try:
                self.recover()
            except CdmpError as e:
                rec["recover_error"] = str(e)[:200]
        rec["wall_s"] = round(time.monotonic() - t_start, 2)
        op.events.clear()
        self.log.append(rec)
        return rec


def _spawn(args: list[str], env: dict, log: Path) -> subprocess.Popen:
    with open(log, "w") as f:
        return subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", *args], env=env,
                                stdout=f, stderr=subprocess.STDOUT)


def _stop(procs: dict[str, subprocess.Popen], grace: float = 10.0) -> dict[str, int]:
    for p in reversed(list(procs.values())):
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + grace
    codes = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            codes[name] = p.wait(5)
    return codes


def _raw_rtt(quiet: bool) -> dict | None:
    from cdmp.apps.bench_bus import percentiles, probe

    try:
        raw = probe(3000, 1000.0, state=False)["raw"]
    except CdmpError as e:
        _say(f"no raw round trip ({e})", quiet)
        return None
    return percentiles(np.asarray(raw)) if raw else None


def run_soak(duration: float, *, warmup: float = 60.0, collide_every: int = 3,
             rate: float = 1000.0, rtt: bool = True, quiet: bool = False,
             keep_logs: bool = False, lockstep: bool = False,
             command_timeout: float | None = None) -> dict:
    """Run the soak and return its figures (see the module docstring); ``command_timeout``
    is the driver's watchdog [s] (default: the driver's own).

    Raises:
        CdmpError: the system did not start (or the task could not be prepared).
    """
    saved_port = os.environ.get("CDMP_BUS_PORT")
    logdir = Path(tempfile.mkdtemp(prefix="cdmp-soak-"))
    libdir = logdir / "library"
    procs: dict[str, subprocess.Popen] = {}
    result: dict[str, Any] = {"duration_s": duration, "rate_hz": rate,
                              "clock": "lockstep" if lockstep else "real time",
                              "command_timeout_s": command_timeout,
                              "loadavg_start": [round(v, 2) for v in os.getloadavg()]}
    try:
        os.environ["CDMP_BUS_PORT"] = str(free_base_port())
        result["raw_rtt_us"] = _raw_rtt(quiet) if rtt else None
        port = free_base_port()
        os.environ["CDMP_BUS_PORT"] = str(port)
        result["port"] = port
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        watchdog = [] if command_timeout is None else ["--command-timeout",
                                                       str(command_timeout)]
        argvs = {"driver": ["driver", *watchdog, "sim"] + (["--lockstep"] if lockstep else []),
                 "generator": ["generator", "--rate", str(rate)],
                 "library": ["library", "serve", "--root", str(libdir)],
                 "supervisor": ["supervisor"]}
        _say(f"launching {', '.join(PROCESSES)} ({result['clock']}, {rate:.0f} Hz) on port {port}; "
             f"logs in {logdir}", quiet)
        for name in PROCESSES:
            procs[name] = _spawn(argvs[name], env, logdir / f"{name}.log")
            time.sleep(0.2)
        demos, wall = make_demos()
        result.update(_run_loop(procs, demos, wall, duration=duration, warmup=warmup,
                                collide_every=collide_every, quiet=quiet,
                                clock=ClockMode.LOCKSTEP if lockstep else ClockMode.REALTIME))
    finally:
        result["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
        codes = _stop(procs)
        result["exit_codes"] = codes
        if saved_port is None:
            os.environ.pop("CDMP_BUS_PORT", None)
        else:
            os.environ["CDMP_BUS_PORT"] = saved_port
        if keep_logs:
            result["logs"] = str(logdir)
        else:
            shutil.rmtree(logdir, ignore_errors=True)
    return result


def _run_loop(procs: dict[str, subprocess.Popen], demos: dict, wall: dict, *,
              duration: float, warmup: float, collide_every: int, quiet: bool,
              clock: ClockMode = ClockMode.REALTIME) -> dict:
    from controller.session import OperatorSession

    mon = _Monitor()
    pids = {name: p.pid for name, p in procs.items()}
    pids["soak"] = os.getpid()
    rss = _RssSampler(pids)
    rss.start()
    try:
        with Bus(None) as bus:
            op = OperatorSession(bus)
            bus.subscribe(bus.keys.driver_state, mon.on_state)
            bus.subscribe(bus.keys.generator_status, mon.on_gen_status)
            bus.subscribe(bus.keys.supervisor_status, mon.on_sup_status)
            bus.subscribe(bus.keys.telemetry_all, mon.on_telemetry)
            t_launch = time.monotonic()
            try:
                op.wait_ready(timeout=120)
            except CdmpError as e:
                gone = {n: p.poll() for n, p in procs.items() if p.poll() is not None}
                raise CdmpError(f"the system did not start: {e}; exited: {gone}") from None
            if op.state().clock is not clock:
                raise CdmpError(f"the driver runs on the {op.state().clock.value} clock, "
                                f"not {clock.value}")
            _prepare(op, demos)
            home = np.array(op.state().tcp_pose[:3])
            ready_s = time.monotonic() - t_launch
            _say(f"system ready and task learned in {ready_s:.1f} s; soaking for "
                 f"{duration:.0f} s", quiet)
            soak = _Soak(op, home, wall, cycle_timeout=120.0)
            t0 = time.monotonic()
            mon.start_window()
            warm = min(warmup, duration / 3.0)
            aborted = None
            i = 0
            recover_errors = 0
            while time.monotonic() - t0 < duration:
                gone = [n for n, p in procs.items() if p.poll() is not None]
                if gone:
                    aborted = f"process exited: {', '.join(gone)}"
                    break
                with_wall = collide_every > 0 and i % collide_every == 1 % collide_every
                rec = soak.cycle(i, with_wall, until=t0 + duration + 60.0)
                _say(f"cycle {i + 1}{' (wall)' if with_wall else ''}: {rec['outcome']}"
                     f"{' after a collision' if rec['collided'] else ''} in "
                     f"{rec['wall_s']:.1f} s", quiet)
                recover_errors = recover_errors + 1 if "recover_error" in rec else 0
                if recover_errors >= 3:
                    aborted = f"could not recover: {rec['recover_error']}"
                    break
                i += 1
            t_end = time.monotonic()
            time.sleep(1.5)  # one more ProcessStats from each
            sup = op.supervisor()
            sup_counters = dict(sup.counters) if sup is not None else {}
    finally:
        rss.stop()
    return _summary(mon, rss, soak, t0=t0, t_end=t_end + 1.5, warm=warm, ready_s=ready_s,
                    aborted=aborted, sup_counters=sup_counters)


def _summary(mon: _Monitor, rss: _RssSampler, soak: _Soak, *, t0: float, t_end: float,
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
    counters = {name: _counter_deltas(s, t0) for name, s in sorted(mon.stats.items())}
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
        "cpu_pct": {name: _cpu_pct(s, t0) for name, s in rss.cpu.items()},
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
                 + ", ".join(f">{e:g} ms: {g[f'over_{e:g}ms']}" for e in _GAP_BINS_MS)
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp bench soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0,
                    help="seconds of task cycles after start-up; the last cycle may go on "
                    "for up to 60 s more (600)")
    ap.add_argument("--warmup", type=float, default=60.0,
                    help="seconds excluded from memory growth, at most a third of the run (60)")
    ap.add_argument("--collide-every", type=int, default=3,
                    help="a wall in the path on the 2nd cycle, then every k-th (3; 0: never)")
    ap.add_argument("--rate", type=float, default=1000.0, help="generator rate [Hz] (1000)")
    ap.add_argument("--no-rtt", action="store_true", help="skip the raw Zenoh round trip")
    ap.add_argument("--lockstep", action="store_true",
                    help="lockstep driver clock: checks the soak's task loop on a loaded "
                    "machine; its timing figures are then not real-time figures")
    ap.add_argument("--command-timeout", type=float, default=None, metavar="S",
                    help="the driver's watchdog [s] (default: the driver's own)")
    ap.add_argument("--keep-logs", action="store_true", help="keep the processes' logs")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.collide_every < 0:
        ap.error("--duration must be positive and --collide-every not negative")
    if args.command_timeout is not None and not 0.002 <= args.command_timeout <= 1.0:
        ap.error("--command-timeout must be in [0.002, 1] s")
    result = run_soak(args.duration, warmup=args.warmup, collide_every=args.collide_every,
                      rate=args.rate, rtt=not args.no_rtt, quiet=args.quiet,
                      keep_logs=args.keep_logs, lockstep=args.lockstep,
                      command_timeout=args.command_timeout)
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print(format_table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
