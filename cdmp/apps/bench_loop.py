"""``cdmp bench loop``: the driver-generator loop as it runs, against raw Zenoh.

For each rate (1 kHz and 500 Hz by default) it starts a real-time sim driver and a generator as
separate processes on a private bus port, lets the generator run a joint-space primitive back
and forth for ``--duration`` seconds, and reads:

- state-to-command latency: from the driver publishing a DriverState to the arrival of the
  command that answers it (stamped in the driver's subscription callback; both ends on the
  driver's clock): the bus both ways plus the generator's tick, what the raw round trip is the
  reference for;
- the driver's sample-and-hold wait, apart: from that arrival to the driver cycle that takes
  the command (up to one driver cycle; it belongs to the driver's clock, not to the answer);
- generator tick jitter (wake-up lateness p99), deadline misses (ticks that ran over) and the
  share of ticks started by a state's arrival (the generator is phase-locked to the driver);
- driver overruns (physics cycles that ran over their 1 ms);
- peak resident memory of each process;
- CPU time per cycle of each process, every thread of it counted (its loop's, Zenoh's), idle
  (holding, over a window before the first motion) and while the primitive runs: the mean
  over the window from ``/proc/<pid>/stat`` (``us_per_cycle``) and the share of one core it
  is (``core_pct``), and the p50/p99 of the per-cycle samples the process takes itself
  (:class:`~cdmp.rt.CycleCpu`, reported once a second: the median over the window's
  seconds of each second's p50 and p99). A driver cycle is one published state; a
  generator cycle one tick. The bench itself reads the driver's 50 Hz copy of the state
  (``<ns>/driver/state/slow``), so the driver sends its 1 kHz states to the generator
  alone.

Then lockstep pairs run for ``--lockstep-duration`` seconds each: simulated seconds per wall
second with one command per 1 ms physics step, and with one command per ``--lockstep-cycle-ms``
of physics (sample-and-hold over the cycle's 1 ms steps, as an FRI sample time of 1-5 ms
does), with the CPU time per driver cycle of each process (the generator answers each
cycle once); then the same two with the driver and the generator in one process (``cdmp
pair``, one thread turning both on one Zenoh session). A raw Zenoh round trip (200 B, two
processes) is measured in the same run as the reference. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from cdmp.apps.bench_bus import percentiles, probe
from cdmp.bus import Bus, free_base_port
from cdmp.errors import BusError
from cdmp.protocol import (
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorStatus,
    ProcessStats,
    SimRequest,
    decode,
)
from generator import fit

__all__ = ["main"]


_RT = {"priority": 0}  # --rt-priority: the driver and generator run under SCHED_FIFO


def _spawn(args: list[str], env: dict) -> subprocess.Popen:
    kind, rest = args[0], args[1:]
    if _RT["priority"] > 0:  # an option of ``cdmp driver`` / ``cdmp generator`` themselves
        rest = ["--rt-priority", str(_RT["priority"]), *rest]
    return subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", kind, *rest], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def _proc_cpu(pid: int) -> float:
    """CPU time [s] (user + system, every thread) of process ``pid`` so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS


_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


class _CpuWindow:
    """The CPU time of the loop's processes over one window of the run."""

    def __init__(self, procs: dict[str, subprocess.Popen]) -> None:
        self.procs = procs
        self.t0 = time.monotonic()
        self.c0 = {name: _proc_cpu(p.pid) for name, p in procs.items()}

    def close(self, cycles: dict[str, int], stats: dict[str, list]) -> dict:
        """Per process: ``us_per_cycle`` (mean, /proc), ``core_pct`` (share of one core) over
        the window, and ``p50``/``p99`` [us] from the ProcessStats that arrived in it (each
        covers the second before it: the first second of the window is left out)."""
        t1 = time.monotonic()
        wall = t1 - self.t0
        out = {}
        for name, p in self.procs.items():
            used = _proc_cpu(p.pid) - self.c0[name]
            n = cycles.get(name, 0)
            inside = [m.counters for t, m in stats.get(name, [])
                      if self.t0 + 1.0 < t <= t1 and m.counters.get("cpu_cycles", 0) > 0]
            out[name] = {
                "us_per_cycle": round(used / n * 1e6, 1) if n > 0 else None,
                "core_pct": round(100.0 * used / wall, 1),
                "p50": float(np.median([c["cpu_us_p50"] for c in inside])) if inside else None,
                "p99": float(np.median([c["cpu_us_p99"] for c in inside])) if inside else None,
                "cycles": n,
            }
        out["wall_s"] = round(wall, 2)
        out["loadavg"] = _loadavg()
        return out


def _loadavg() -> list[float]:
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def _cpu_line(w: dict) -> str:
    def one(name: str) -> str:
        c = w.get(name, {})
        mean, p50, p99 = c.get("us_per_cycle"), c.get("p50"), c.get("p99")
        return (f"{name} {mean if mean is not None else float('nan'):.0f} (p50 "
                f"{p50 if p50 is not None else float('nan'):.0f} p99 "
                f"{p99 if p99 is not None else float('nan'):.0f}) {c.get('core_pct', 0):.1f} %")

    if "pair" in w:
        return one("pair")
    return f"{one('driver')}; {one('generator')}"


def _fmt_load(w: dict) -> str:
    return " ".join(f"{x:.2f}" for x in w.get("loadavg", []))


def _swing_primitive(q0: np.ndarray) -> dict:
    """A 2 s joint-space primitive from q0 to q0 + a swing of the first four joints."""
    t = np.linspace(0.0, 2.0, 2001)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    swing = np.array([0.4, 0.3, 0.3, -0.3, 0.0, 0.0, 0.0])
    y = q0 + s[:, None] * swing
    return fit(t, y, n_kernels=30, groups={"joints": 7}).to_dict()


def _wait_state(states, predicate, timeout: float) -> DriverState:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        payload = states.peek()
        if payload is not None:
            st = decode(payload, DriverState)
            if predicate(st):
                return st
        time.sleep(0.02)
    raise BusError(f"the driver did not reach the expected state within {timeout} s")


def _wait_status(gen, timeout: float) -> GeneratorStatus:
    deadline = time.monotonic() + timeout
    while gen.peek() is None:
        if time.monotonic() > deadline:
            raise BusError(f"no GeneratorStatus within {timeout} s")
        time.sleep(0.02)
    return decode(gen.peek(), GeneratorStatus)


def _run_rate(rate: float, duration: float, motion: bool) -> dict:
    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    os.environ["CDMP_BUS_PORT"] = str(port)
    named = {"driver": _spawn(["driver", "sim"], env),
             "generator": _spawn(["generator", "--rate", str(rate)], env)}
    procs = list(named.values())
    stats: dict[str, ProcessStats] = {}
    history: dict[str, list[tuple[float, ProcessStats]]] = {}
    cpu: dict[str, dict] = {}
    try:
        with Bus(None) as bus:
            # the driver's 50 Hz copy: a bench subscribed to the 1 kHz stream would double
            # what the driver sends (its own subscriber besides the generator)
            states = bus.latest(bus.keys.driver_state_slow)
            gen = bus.latest(bus.keys.generator_status)

            def on_stats(sample) -> None:
                try:
                    msg = decode(sample.payload.to_bytes(), ProcessStats)
                except Exception:
                    return
                stats[msg.process] = msg
                history.setdefault(msg.process, []).append((time.monotonic(), msg))

            bus.subscribe(bus.keys.telemetry_all, on_stats)
            st = _wait_state(states, lambda s: s.status is DriverStatus.COMMANDING, 60.0)
            q0 = np.array(st.q)
            if motion:  # the cell holding still first, for the idle figures
                cpu["idle"] = _measure_cpu(named, states, gen, history,
                                           min(5.0, max(2.0, duration / 3.0)))
            if motion:
                bus.request(bus.keys.generator_control, GeneratorControl(
                    op=GeneratorOp.LOAD, name="swing", primitive=_swing_primitive(q0)),
                    timeout=10.0)
            g0 = _wait_status(gen, 10.0)
            s0 = decode(states.peek(), DriverState)
            window = _CpuWindow(named)
            end = time.monotonic() + duration
            forward = True
            runs = 0
            while time.monotonic() < end:
                if motion:
                    g = decode(gen.peek(), GeneratorStatus)
                    if g.state.value in ("IDLE", "DONE") or runs == 0:
                        goal = None if forward else q0
                        reply = bus.request(bus.keys.generator_control, GeneratorControl(
                            op=GeneratorOp.RUN, name="swing", goal=goal), timeout=10.0)
                        if reply.ok:
                            runs += 1
                            forward = not forward
                time.sleep(0.3)
            g1 = decode(gen.peek(), GeneratorStatus)
            s1 = decode(states.peek(), DriverState)
            cpu["running" if motion else "idle"] = window.close(
                {"driver": s1.seq - s0.seq, "generator": g1.ticks - g0.ticks}, history)
            loop = bus.request(bus.keys.driver("loop_stats"), SimRequest(op="loop_stats"),
                               timeout=10.0)
            time.sleep(1.2)  # one more ProcessStats from each
    finally:
        _stop(procs)
    lat = np.asarray(loop.data["latency_us"])
    hold = np.asarray(loop.data.get("hold_us", []))
    ticks = g1.ticks - g0.ticks
    misses = g1.overruns - g0.overruns
    drv = stats.get("driver")
    return {
        "rate_hz": rate,
        "latency_us": percentiles(lat) if lat.size else {},
        "latency_samples": int(lat.size),
        "hold_us": percentiles(hold) if hold.size else {},
        # the two together: state published -> taken by a driver cycle (the figure this
        # bench reported as the latency before the two were told apart)
        "state_to_cycle_us": percentiles(lat + hold) if hold.size == lat.size and lat.size
        else {},
        "woken_pct": round(100.0 * (g1.counters.get("woken", 0) - g0.counters.get(
            "woken", 0)) / ticks, 1) if ticks else None,
        "deadline_miss_pct": round(100.0 * misses / ticks, 3) if ticks else None,
        "jitter_us_p99": round(g1.jitter_us_p99, 1),
        "driver_overruns": int(drv.counters.get("overruns", 0)) if drv else None,
        "driver_cycles": int(drv.counters.get("accepted", 0)) if drv else None,
        "rss_mb": {name: round(s.rss_mb, 1) for name, s in stats.items()},
        "motions": runs,
        "cpu": cpu,
    }


def _measure_cpu(named: dict, states, gen, history: dict, seconds: float) -> dict:
    """The CPU figures of ``named`` over the next ``seconds`` (see :class:`_CpuWindow`)."""
    g0 = _wait_status(gen, 10.0)
    s0 = decode(states.peek(), DriverState)
    window = _CpuWindow(named)
    time.sleep(seconds)
    g1 = decode(gen.peek(), GeneratorStatus)
    s1 = decode(states.peek(), DriverState)
    return window.close({"driver": s1.seq - s0.seq, "generator": g1.ticks - g0.ticks},
                        history)


def _run_lockstep(duration: float, cycle_ms: float = 1.0, *,
                  pair: bool = False) -> tuple[float, dict]:
    """Simulated seconds per wall second of a lockstep driver and generator, as two processes
    or as one (``pair``: ``cdmp pair``), and where a cycle's wall time goes (p50 over the run,
    us): the bus both ways plus the generator's tick (``answer``), the driver's wake-up on
    the command (``wake``), and its cycle (``work``: guard, physics, state encoding); ``cpu``:
    each process's CPU time per driver cycle (:class:`_CpuWindow`; the pair's under
    ``pair``)."""
    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    os.environ["CDMP_BUS_PORT"] = str(port)
    sim = ["sim", "--lockstep", "--cycle-ms", f"{cycle_ms:g}"]
    if pair:
        named = {"pair": _spawn(["pair", *sim[:1], *sim[2:]], env)}
    else:
        named = {"driver": _spawn(["driver", *sim], env), "generator": _spawn(["generator"], env)}
    procs = list(named.values())
    history: dict[str, list[tuple[float, ProcessStats]]] = {}

    def on_stats(sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), ProcessStats)
        except Exception:
            return
        history.setdefault(msg.process, []).append((time.monotonic(), msg))

    try:
        with Bus(None) as bus:
            states = bus.latest(bus.keys.driver_state_slow)  # (as in _run_rate)
            bus.subscribe(bus.keys.telemetry_all, on_stats)
            s0 = _wait_state(states, lambda s: s.status is DriverStatus.COMMANDING, 60.0)
            t0 = time.monotonic()
            window = _CpuWindow(named)
            time.sleep(duration)
            s1 = decode(states.peek(), DriverState)
            wall = time.monotonic() - t0
            cycles = s1.seq - s0.seq
            # (the pair's per-cycle samples are in the ProcessStats of its driver role)
            cpu = window.close({name: cycles for name in named},
                               {"pair": history.get("driver", [])} if pair else history)
            loop = bus.request(bus.keys.driver("loop_stats"), SimRequest(op="loop_stats"),
                               timeout=10.0)
            gen = bus.latest(bus.keys.generator_status)
            try:
                g = _wait_status(gen, 2.0)
            except BusError:
                g = None
    finally:
        _stop(procs)
    parts = {"resent": g.counters.get("resent_commands", 0) if g else None}
    for key, name in (("latency_us", "answer"), ("hold_us", "wake"), ("work_us", "work")):
        v = np.asarray(loop.data.get(key, []))
        parts[name] = round(float(np.median(v)), 1) if v.size else None
    parts["cycle"] = round(wall / max(s1.seq - s0.seq, 1) * 1e6, 1)
    parts["cpu"] = cpu
    return (s1.robot_time - s0.robot_time) / wall, parts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp bench loop", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per rate (30)")
    ap.add_argument("--rates", default="1000,500", help="generator rates [Hz] (1000,500)")
    ap.add_argument("--lockstep-duration", type=float, default=10.0)
    ap.add_argument("--lockstep-cycle-ms", type=float, default=4.0,
                    help="driver cycle of the second lockstep run [ms] (4)")
    ap.add_argument("--idle", action="store_true", help="hold still instead of moving")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="run the driver, the generator and both ends of the raw round trip "
                         "under SCHED_FIFO at priority N (default 0: normal scheduling)")
    args = ap.parse_args(argv)
    _RT["priority"] = args.rt_priority
    rates = [float(r) for r in args.rates.split(",")]
    saved = os.environ.get("CDMP_BUS_PORT")
    try:
        os.environ["CDMP_BUS_PORT"] = str(free_base_port())
        raw = probe(3000, 1000.0, state=False, rt_priority=args.rt_priority)["raw"]
        per_rate = {str(int(r)): _run_rate(r, args.duration, not args.idle) for r in rates}
        os.environ["CDMP_BUS_PORT"] = str(free_base_port())
        raw += probe(3000, 1000.0, state=False, rt_priority=args.rt_priority)["raw"]
        rtf, parts = _run_lockstep(args.lockstep_duration)
        rtf_n, parts_n = _run_lockstep(args.lockstep_duration, args.lockstep_cycle_ms)
        prtf, pparts = _run_lockstep(args.lockstep_duration, pair=True)
        prtf_n, pparts_n = _run_lockstep(args.lockstep_duration, args.lockstep_cycle_ms,
                                         pair=True)
    finally:
        if saved is None:
            os.environ.pop("CDMP_BUS_PORT", None)
        else:
            os.environ["CDMP_BUS_PORT"] = saved
    raw_s = percentiles(np.asarray(raw))
    cyc = f"{args.lockstep_cycle_ms:g}"
    result = {"raw_rtt_us": raw_s, "rt_priority": args.rt_priority, **per_rate,
              "lockstep_rtf": round(rtf, 2),
              "lockstep_rtf_by_cycle_ms": {"1": round(rtf, 2), cyc: round(rtf_n, 2)},
              "lockstep_cycle_us_p50": {"1": parts, cyc: parts_n},
              "lockstep_pair_rtf_by_cycle_ms": {"1": round(prtf, 2), cyc: round(prtf_n, 2)},
              "lockstep_pair_cycle_us_p50": {"1": pparts, cyc: pparts_n}}
    if args.json:
        print(json.dumps(result))
        return 0
    if args.rt_priority > 0:
        print(f"every process of the loop and of the raw round trip under SCHED_FIFO "
              f"{args.rt_priority}")
    print(f"raw zenoh round trip (200 B, 2 processes): p50 {raw_s['p50']:.0f}  p99 "
          f"{raw_s['p99']:.0f}  p99.9 {raw_s['p999']:.0f} us")
    hdr = (f"{'rate':>6} {'lat p50':>8} {'p99':>7} {'p99.9':>7} {'p99/raw':>8} "
           f"{'hold p50':>9} {'p99':>6} {'miss %':>7} {'jit p99':>8} {'woken %':>8} "
           f"{'drv ovr':>8} {'RSS MB (drv/gen)':>17}")
    print(hdr)
    for key, r in per_rate.items():
        lat, hold = r["latency_us"], r["hold_us"]
        rss = r["rss_mb"]
        print(f"{key:>6} {lat.get('p50', 0):>8.0f} {lat.get('p99', 0):>7.0f} "
              f"{lat.get('p999', 0):>7.0f} {lat.get('p99', 0) / raw_s['p99']:>8.2f} "
              f"{hold.get('p50', 0):>9.0f} {hold.get('p99', 0):>6.0f} "
              f"{r['deadline_miss_pct']:>7.3f} {r['jitter_us_p99']:>8.0f} "
              f"{r['woken_pct'] or 0:>8.1f} {r['driver_overruns']:>8} "
              f"{rss.get('driver', 0):>8.0f}/{rss.get('generator', 0):.0f}")
    print("latency: state published -> answering command arrived (driver's clock); hold: "
          "arrived -> taken by the driver's next cycle")
    for key, r in per_rate.items():
        both = r["state_to_cycle_us"]
        if both:
            print(f"  {key} Hz, the two together (published -> taken by a cycle): p50 "
                  f"{both['p50']:.0f}  p99 {both['p99']:.0f}  p99.9 {both['p999']:.0f} us")
    print("CPU per cycle, every thread of a process [us]: mean (/proc), p50/p99 (the "
          "process's own samples); share of one core")
    for key, r in per_rate.items():
        for mode, w in r["cpu"].items():
            print(f"  {key} Hz {mode:<8} {_cpu_line(w)}  (load {_fmt_load(w)})")
    for label, p in (("1", parts), (cyc, parts_n)):
        print(f"  lockstep {label} ms {_cpu_line(p['cpu'])}  (load {_fmt_load(p['cpu'])})")
    for label, p in (("1", pparts), (cyc, pparts_n)):
        print(f"  lockstep pair {label} ms {_cpu_line(p['cpu'])}  (load {_fmt_load(p['cpu'])})")
    print(f"lockstep, one command per 1 ms physics step: {rtf:.2f} simulated s per wall s "
          f"(two processes), {prtf:.2f} (one: cdmp pair)")
    print(f"lockstep, one command per {cyc} ms (sample-and-hold over {cyc} physics steps of "
          f"1 ms): {rtf_n:.2f} simulated s per wall s (two processes), {prtf_n:.2f} (pair)")
    for label, p in (("1", parts), (cyc, parts_n), ("pair 1", pparts), (f"pair {cyc}", pparts_n)):
        print(f"  {label} ms cycle, p50 [us]: {p['cycle']:.0f} per cycle = answer (bus both ways "
              f"+ generator) {p['answer'] or 0:.0f} + driver wake {p['wake'] or 0:.0f} + driver "
              f"work {p['work'] or 0:.0f}; {p['resent']} commands re-sent after a lost "
              f"message")
    return 0
