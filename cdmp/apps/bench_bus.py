"""``cdmp bench bus``: round trip between two real processes, ours against raw Zenoh.

The prober and an echo process (started with ``subprocess``, before the prober opens its
session) exchange, interleaved in one run:

- raw: a 200-byte payload, put and echoed back untouched (the reference);
- state: an encoded DriverState, decoded and validated by the echo, re-encoded and sent back,
  and decoded by the prober: what the control loop pays.

Prints p50/p99/p99.9/max round trip in microseconds; asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

from cdmp.bus import Bus
from cdmp.errors import BusError
from cdmp.protocol import ClockMode, DriverState, DriverStatus, decode, encode
from cdmp.rt import realtime_priority, tune_gil

__all__ = ["main", "probe", "percentiles"]

_PING_RAW = "bench/ping/raw"
_PING_STATE = "bench/ping/state"
_PONG = "bench/pong"


def _sample_state(seq: int) -> DriverState:
    rng = np.random.default_rng(seq)
    return DriverState(
        seq=seq,
        stamp=time.time(),
        robot_time=seq * 1e-3,
        q=rng.uniform(-1, 1, 7),
        qd=rng.uniform(-1, 1, 7),
        tau_measured=rng.uniform(-50, 50, 7),
        tau_ext=rng.uniform(-5, 5, 7),
        wrench_tcp=rng.uniform(-5, 5, 6),
        tcp_pose=np.array([0.5, 0.0, 0.6, 1.0, 0.0, 0.0, 0.0]),
        q_cmd=rng.uniform(-1, 1, 7),
        last_command_seq=seq - 1,
        status=DriverStatus.COMMANDING,
        clock=ClockMode.REALTIME,
        driver="sim",
        counters={"rejected": 0, "watchdog_trips": 0, "overruns": 0},
    )


def _echo(duration: float, rt_priority: int = 0) -> int:
    """The echo side: answers raw pings untouched and state pings after a full decode."""
    tune_gil()
    realtime_priority(rt_priority)
    inbox: collections.deque = collections.deque()
    wake = threading.Event()

    def on_ping(sample) -> None:  # store only: no Zenoh call in a callback
        inbox.append((str(sample.key_expr), sample.payload.to_bytes()))
        wake.set()

    with Bus("driver") as bus:
        pong = bus.control_publisher(_PONG)
        bus.subscribe("bench/ping/*", on_ping)
        bus.declare_alive("bench-echo")
        end = time.monotonic() + duration
        while time.monotonic() < end:
            if not inbox:
                wake.wait(0.1)
                wake.clear()
                continue
            key, payload = inbox.popleft()
            if key == _PING_RAW:
                pong.put(payload)
            else:
                pong.put(encode(decode(payload, DriverState)))
    return 0


def percentiles(us: np.ndarray) -> dict[str, float]:
    p50, p99, p999 = np.percentile(us, (50, 99, 99.9))
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1),
            "p999": round(float(p999), 1), "max": round(float(us.max()), 1)}


def probe(n: int, rate: float, *, state: bool = True, rt_priority: int = 0) -> dict:
    """Round trips to a fresh echo process: ``{"raw": [us...], "state": [us...], "lost": k}``.

    Raw pings (the reference) and, if ``state``, DriverState pings alternate in one run.
    ``rt_priority`` runs both ends under SCHED_FIFO (the prober for the probe only), for a
    reference comparable to a loop run that way.
    """
    kinds = 2 if state else 1
    expected_s = kinds * n / rate + 30.0
    echo = subprocess.Popen(
        [sys.executable, "-m", "cdmp.apps.bench_bus", "--echo", str(expected_s),
         "--rt-priority", str(rt_priority)],
        env=dict(os.environ),
    )
    tune_gil()
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    realtime_priority(rt_priority)
    got = threading.Event()
    box: list[bytes] = []

    def on_pong(sample) -> None:
        box.append(sample.payload.to_bytes())
        got.set()

    raw_rtt, state_rtt = [], []
    lost = 0
    try:
        with Bus("generator") as bus:
            bus.subscribe(_PONG, on_pong)
            ping_raw = bus.control_publisher(_PING_RAW)
            ping_state = bus.control_publisher(_PING_STATE)
            deadline = time.monotonic() + 20.0  # wait for the echo to be up and connected
            while time.monotonic() < deadline:
                got.clear()
                ping_raw.put(b"x" * 200)
                if got.wait(0.2):
                    break
            else:
                raise BusError("the echo process did not answer")
            time.sleep(0.2)
            raw = bytes(200)
            period = 1.0 / rate
            next_t = time.monotonic()
            for i in range(kinds * n):
                next_t += period
                box.clear()
                got.clear()
                if i % kinds == 0:
                    t0 = time.perf_counter()
                    ping_raw.put(raw)
                    ok = got.wait(0.5)
                    t1 = time.perf_counter()
                    if ok:
                        raw_rtt.append((t1 - t0) * 1e6)
                else:
                    msg = _sample_state(i)
                    t0 = time.perf_counter()
                    ping_state.put(encode(msg))
                    ok = got.wait(0.5)
                    if ok:
                        decode(box[-1], DriverState)
                    t1 = time.perf_counter()
                    if ok:
                        state_rtt.append((t1 - t0) * 1e6)
                lost += not ok
                slack = next_t - time.monotonic()
                if slack > 0:
                    time.sleep(slack)
    finally:
        if rt_priority > 0:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)
        echo.terminate()
        try:
            echo.wait(10)
        except subprocess.TimeoutExpired:
            echo.kill()
    return {"raw": raw_rtt, "state": state_rtt, "lost": lost}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp bench bus", description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=3000, help="round trips of each kind (default 3000)")
    ap.add_argument("--rate", type=float, default=1000.0, help="pings per second (default 1000)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--echo", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="both ends under SCHED_FIFO at priority N (default 0: normal)")
    args = ap.parse_args(argv)
    if args.echo is not None:
        return _echo(args.echo, args.rt_priority)
    if args.n < 10:
        ap.error("-n must be at least 10")

    result = probe(args.n, args.rate, rt_priority=args.rt_priority)
    raw_rtt, state_rtt, lost = result["raw"], result["state"], result["lost"]
    raw_s = percentiles(np.array(raw_rtt))
    state_s = percentiles(np.array(state_rtt))
    result = {"raw_rtt_us": raw_s, "state_rtt_us": state_s, "n": args.n, "lost": lost,
              "state_bytes": len(encode(_sample_state(1)))}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"round trip between two processes, {args.n} of each kind at {args.rate:g} Hz "
          f"(lost {lost})")
    print(f"{'payload':<28}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}   [us]")
    print(f"{'raw zenoh, 200 B':<28}" + "".join(f"{raw_s[k]:>9.0f}" for k in raw_s))
    label = f"DriverState, {result['state_bytes']} B"
    print(f"{label:<28}" + "".join(f"{state_s[k]:>9.0f}" for k in state_s))
    print("ratio to raw" + " " * 16 + "".join(
        f"{state_s[k] / raw_s[k]:>9.2f}" for k in raw_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
