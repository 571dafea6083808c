"""``cdmp bench bus``: round trip between two real processes, ours against raw Zenoh.

The prober and an echo process (started with ``subprocess``, before the prober opens its
session) exchange, interleaved in one run:

- raw: a 200-byte payload, put and echoed back untouched through our :class:`~cdmp.bus.Bus`
  (its config, publishers and subscriptions; the reference of the state path);
- state: an encoded DriverState, decoded and validated by the echo, re-encoded and sent back,
  and decoded by the prober: what the control loop pays;
- bare: the same 200 bytes through a second pair of sessions opened with the bare Zenoh API
  only (:func:`_bare_open`, :func:`_bare_echo`: ``zenoh.open``, ``declare_publisher``,
  ``declare_subscriber``, ``put``; the control path's QoS: express, real-time priority, drop
  under congestion, as ``Bus.control_publisher``; no project code on the path), the floor that
  shows what the Bus itself adds to the raw path.

Prints p50/p99/p99.9/max round trip in microseconds; asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from cdmp.bus import Bus
from cdmp.errors import BusError
from cdmp.protocol import ClockMode, DriverState, DriverStatus, decode, encode
from cdmp.rt import realtime_priority, tune_gil

__all__ = ["main", "probe", "percentiles"]

_PING_RAW = "bench/ping/raw"
_PING_STATE = "bench/ping/state"
_PONG = "bench/pong"
_BARE_PING = "bench/bare/ping"
_BARE_PONG = "bench/bare/pong"


def _bare_open(listen_port: int | None, connect_port: int | None):
    """A Zenoh session from the bare API: a peer on loopback, multicast scouting off."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(
        [] if listen_port is None else [f"tcp/127.0.0.1:{listen_port}"]))
    cfg.insert_json5("connect/endpoints", json.dumps(
        [] if connect_port is None else [f"tcp/127.0.0.1:{connect_port}"]))
    return zenoh.open(cfg)


def _bare_publisher(session, key: str):
    """A publisher with the QoS the Bus's control path uses (express, real-time priority,
    drop under congestion), so bare against Bus compares code, not batching."""
    return session.declare_publisher(key, express=True, priority=zenoh.Priority.REAL_TIME,
                                     congestion_control=zenoh.CongestionControl.DROP)


def _bare_echo(port: int, stop: threading.Event) -> None:
    """The bare echo: every ping's payload put back as it came, Zenoh calls only (its own
    session, a FIFO subscriber read by this thread)."""
    session = _bare_open(port, None)
    try:
        pong = _bare_publisher(session, _BARE_PONG)
        sub = session.declare_subscriber(_BARE_PING)
        while not stop.is_set():
            pong.put(sub.recv().payload)
    except Exception:  # the session closed under recv: the echo's end
        if not stop.is_set():
            raise
    finally:
        session.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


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


def _echo(duration: float, rt_priority: int = 0, bare_port: int | None = None) -> int:
    """The echo side: answers raw pings untouched and state pings after a full decode; with
    ``bare_port`` also bare-API pings (:func:`_bare_echo`, in a thread listening there)."""
    tune_gil()
    realtime_priority(rt_priority)
    stop = threading.Event()
    if bare_port is not None:
        threading.Thread(target=_bare_echo, args=(bare_port, stop), daemon=True,
                         name="bare-echo").start()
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
    stop.set()
    return 0


def percentiles(us: np.ndarray) -> dict[str, float]:
    p50, p99, p999 = np.percentile(us, (50, 99, 99.9))
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1),
            "p999": round(float(p999), 1), "max": round(float(us.max()), 1)}


def probe(n: int, rate: float, *, state: bool = True, bare: bool = False,
          rt_priority: int = 0) -> dict:
    """Round trips to a fresh echo process:
    ``{"raw": [us...], "state": [us...], "bare": [us...], "lost": k, "lost_by_kind": {kind:
    k}}``.

    Raw pings (the reference), if ``state`` DriverState pings and if ``bare`` bare-API pings
    take turns in one run. ``rt_priority`` runs both ends under SCHED_FIFO (the prober for
    the probe only), for a reference comparable to a loop run that way.
    """
    kinds = ["raw"] + (["state"] if state else []) + (["bare"] if bare else [])
    expected_s = len(kinds) * n / rate + 30.0
    bare_port = _free_port() if bare else None
    echo = subprocess.Popen(
        [sys.executable, "-m", "cdmp.apps.bench_bus", "--echo", str(expected_s),
         "--rt-priority", str(rt_priority)]
        + ([] if bare_port is None else ["--bare-port", str(bare_port)]),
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

    bare_box: list[bytes] = []
    bare_got = threading.Event()

    def on_bare_pong(sample) -> None:  # bare API: the payload and a wake-up, as on_pong
        bare_box.append(sample.payload.to_bytes())
        bare_got.set()

    raw_rtt, state_rtt, bare_rtt = [], [], []
    lost = dict.fromkeys(kinds, 0)
    bare_session = None
    try:
        if bare_port is not None:
            bare_session = _bare_open(None, bare_port)
            bare_session.declare_subscriber(_BARE_PONG, on_bare_pong)
            bare_ping = _bare_publisher(bare_session, _BARE_PING)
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
            while bare_port is not None and time.monotonic() < deadline:
                bare_got.clear()
                bare_ping.put(b"x" * 200)
                if bare_got.wait(0.2):
                    break
            else:
                if bare_port is not None:
                    raise BusError("the echo process's bare session did not answer")
            time.sleep(0.2)
            raw = bytes(200)
            period = 1.0 / rate
            next_t = time.monotonic()
            for i in range(len(kinds) * n):
                next_t += period
                box.clear()
                got.clear()
                kind = kinds[i % len(kinds)]
                if kind == "bare":
                    bare_box.clear()
                    bare_got.clear()
                    t0 = time.perf_counter()
                    bare_ping.put(raw)
                    ok = bare_got.wait(0.5)
                    t1 = time.perf_counter()
                    if ok:
                        bare_rtt.append((t1 - t0) * 1e6)
                elif kind == "raw":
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
                lost[kind] += not ok
                slack = next_t - time.monotonic()
                if slack > 0:
                    time.sleep(slack)
    finally:
        if bare_session is not None:
            bare_session.close()
        if rt_priority > 0:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)
        echo.terminate()
        try:
            echo.wait(10)
        except subprocess.TimeoutExpired:
            echo.kill()
    return {"raw": raw_rtt, "state": state_rtt, "bare": bare_rtt,
            "lost": sum(lost.values()), "lost_by_kind": lost}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp bench bus", description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=3000, help="round trips of each kind (default 3000)")
    ap.add_argument("--rate", type=float, default=1000.0, help="pings per second (default 1000)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--echo", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--bare-port", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="both ends under SCHED_FIFO at priority N (default 0: normal)")
    args = ap.parse_args(argv)
    if args.echo is not None:
        return _echo(args.echo, args.rt_priority, args.bare_port)
    if args.n < 10:
        ap.error("-n must be at least 10")

    result = probe(args.n, args.rate, bare=True, rt_priority=args.rt_priority)
    raw_rtt, state_rtt, lost = result["raw"], result["state"], result["lost_by_kind"]
    raw_s = percentiles(np.array(raw_rtt))
    state_s = percentiles(np.array(state_rtt))
    bare_s = percentiles(np.array(result["bare"]))
    result = {"raw_rtt_us": raw_s, "state_rtt_us": state_s, "bare_rtt_us": bare_s,
              "n": args.n, "lost": lost, "state_bytes": len(encode(_sample_state(1))),
              "load_average": round(os.getloadavg()[0], 2)}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"round trip between two processes, {args.n} of each kind at {args.rate:g} Hz "
          f"(lost {lost}; load average {result['load_average']})")
    print(f"{'payload':<28}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}   [us]")
    print(f"{'bare Zenoh API, 200 B':<28}" + "".join(f"{bare_s[k]:>9.0f}" for k in bare_s))
    print(f"{'raw through our Bus, 200 B':<28}" + "".join(f"{raw_s[k]:>9.0f}" for k in raw_s))
    label = f"DriverState, {result['state_bytes']} B"
    print(f"{label:<28}" + "".join(f"{state_s[k]:>9.0f}" for k in state_s))
    print("DriverState / raw" + " " * 11 + "".join(
        f"{state_s[k] / raw_s[k]:>9.2f}" for k in raw_s))
    print("DriverState / bare" + " " * 10 + "".join(
        f"{state_s[k] / bare_s[k]:>9.2f}" for k in bare_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
