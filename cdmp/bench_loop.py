"""``cdmp bench loop``: the driver-generator loop as it runs, against raw Zenoh.

For each rate (1 kHz and 500 Hz by default) it starts a real-time sim driver and a generator as
separate processes on a private bus port, lets the generator run a joint-space primitive back
and forth for ``--duration`` seconds, and reads:

- state-to-command latency: from the driver publishing a DriverState to it accepting the
  command that answers it (the driver measures both ends on its own clock);
- generator tick jitter (wake-up lateness p99) and deadline misses (ticks that ran over);
- driver overruns (physics cycles that ran over their 1 ms);
- peak resident memory of each process.

Then a lockstep pair runs for ``--lockstep-duration`` seconds: simulated seconds per wall
second. A raw Zenoh round trip (200 B, two processes) is measured in the same run as the
reference. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from cdmp.bench_bus import percentiles, probe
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

__all__ = ["main"]


def _spawn(args: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "cdmp.cli", *args], env=env,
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


def _swing_primitive(q0: np.ndarray) -> dict:
    """A 2 s joint-space primitive from q0 to q0 + a swing of the first four joints."""
    from generator import fit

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


def _run_rate(rate: float, duration: float, motion: bool) -> dict:
    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    os.environ["CDMP_BUS_PORT"] = str(port)
    procs = [_spawn(["driver", "sim"], env), _spawn(["generator", "--rate", str(rate)], env)]
    stats: dict[str, ProcessStats] = {}
    try:
        with Bus(None) as bus:
            states = bus.latest(bus.keys.driver_state)
            gen = bus.latest(bus.keys.generator_status)

            def on_stats(sample) -> None:
                try:
                    msg = decode(sample.payload.to_bytes(), ProcessStats)
                except Exception:
                    return
                stats[msg.process] = msg

            bus.subscribe(bus.keys.telemetry_all, on_stats)
            st = _wait_state(states, lambda s: s.status is DriverStatus.COMMANDING, 60.0)
            q0 = np.array(st.q)
            if motion:
                bus.request(bus.keys.generator_control, GeneratorControl(
                    op=GeneratorOp.LOAD, name="swing", primitive=_swing_primitive(q0)))
            g0 = decode(gen.peek(), GeneratorStatus) if gen.peek() else None
            end = time.monotonic() + duration
            forward = True
            runs = 0
            while time.monotonic() < end:
                if motion:
                    g = decode(gen.peek(), GeneratorStatus)
                    if g.state.value in ("IDLE", "DONE") or runs == 0:
                        goal = None if forward else q0
                        reply = bus.request(bus.keys.generator_control, GeneratorControl(
                            op=GeneratorOp.RUN, name="swing", goal=goal))
                        if reply.ok:
                            runs += 1
                            forward = not forward
                time.sleep(0.3)
            g1 = decode(gen.peek(), GeneratorStatus)
            loop = bus.request(bus.keys.driver("loop_stats"), SimRequest(op="loop_stats"))
            time.sleep(1.2)  # one more ProcessStats from each
    finally:
        _stop(procs)
    lat = np.asarray(loop.data["latency_us"])
    ticks = g1.ticks - (g0.ticks if g0 else 0)
    misses = g1.overruns - (g0.overruns if g0 else 0)
    drv = stats.get("driver")
    return {
        "rate_hz": rate,
        "latency_us": percentiles(lat) if lat.size else {},
        "latency_samples": int(lat.size),
        "deadline_miss_pct": round(100.0 * misses / ticks, 3) if ticks else None,
        "jitter_us_p99": round(g1.jitter_us_p99, 1),
        "driver_overruns": int(drv.counters.get("overruns", 0)) if drv else None,
        "driver_cycles": int(drv.counters.get("accepted", 0)) if drv else None,
        "rss_mb": {name: round(s.rss_mb, 1) for name, s in stats.items()},
        "motions": runs,
    }


def _run_lockstep(duration: float) -> float:
    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    os.environ["CDMP_BUS_PORT"] = str(port)
    procs = [_spawn(["driver", "sim", "--lockstep"], env), _spawn(["generator"], env)]
    try:
        with Bus(None) as bus:
            states = bus.latest(bus.keys.driver_state)
            s0 = _wait_state(states, lambda s: s.status is DriverStatus.COMMANDING, 60.0)
            t0 = time.monotonic()
            time.sleep(duration)
            s1 = decode(states.peek(), DriverState)
            wall = time.monotonic() - t0
    finally:
        _stop(procs)
    return (s1.robot_time - s0.robot_time) / wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp bench loop", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per rate (30)")
    ap.add_argument("--rates", default="1000,500", help="generator rates [Hz] (1000,500)")
    ap.add_argument("--lockstep-duration", type=float, default=10.0)
    ap.add_argument("--idle", action="store_true", help="hold still instead of moving")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rates = [float(r) for r in args.rates.split(",")]
    saved = os.environ.get("CDMP_BUS_PORT")
    try:
        os.environ["CDMP_BUS_PORT"] = str(free_base_port())
        raw = probe(3000, 1000.0, state=False)["raw"]
        per_rate = {str(int(r)): _run_rate(r, args.duration, not args.idle) for r in rates}
        os.environ["CDMP_BUS_PORT"] = str(free_base_port())
        raw += probe(3000, 1000.0, state=False)["raw"]
        rtf = _run_lockstep(args.lockstep_duration)
    finally:
        if saved is None:
            os.environ.pop("CDMP_BUS_PORT", None)
        else:
            os.environ["CDMP_BUS_PORT"] = saved
    raw_s = percentiles(np.asarray(raw))
    result = {"raw_rtt_us": raw_s, **per_rate, "lockstep_rtf": round(rtf, 2)}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"raw zenoh round trip (200 B, 2 processes): p50 {raw_s['p50']:.0f}  p99 "
          f"{raw_s['p99']:.0f}  p99.9 {raw_s['p999']:.0f} us")
    hdr = (f"{'rate':>6} {'lat p50':>8} {'p99':>7} {'p99.9':>7} {'p99/raw':>8} {'miss %':>7} "
           f"{'jit p99':>8} {'drv ovr':>8} {'RSS MB (drv/gen)':>17}")
    print(hdr)
    for key, r in per_rate.items():
        lat = r["latency_us"]
        rss = r["rss_mb"]
        print(f"{key:>6} {lat.get('p50', 0):>8.0f} {lat.get('p99', 0):>7.0f} "
              f"{lat.get('p999', 0):>7.0f} {lat.get('p99', 0) / raw_s['p99']:>8.2f} "
              f"{r['deadline_miss_pct']:>7.3f} {r['jitter_us_p99']:>8.0f} "
              f"{r['driver_overruns']:>8} "
              f"{rss.get('driver', 0):>8.0f}/{rss.get('generator', 0):.0f}")
    print(f"lockstep: {rtf:.2f} simulated s per wall s")
    return 0
