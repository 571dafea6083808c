"""Where one ``cdmp view`` tick's time goes: the view's :class:`~cdmp.apps.view.Viewer` run
in this process under ``cProfile`` (its loop thread only, timed in that thread's CPU time, so
a wait for the GIL or the kernel is not counted as work), on a real-time cell, with a
Foxglove protocol client in another process subscribed to every channel.

Starts a real-time sim driver and a generator on a private bus port; a child process (this
script with ``--client URL``) connects a client of Foxglove's protocol
(tests/_lib/foxglove_client.py), subscribes to every channel, reads everything, and swings
the arm back and forth with a 2 s joint-space primitive (``cdmp bench loop``'s), so the
wrench arrow and the plans are drawn as in a working cell. This process ticks the viewer for
``--window`` seconds, reading the loop thread's CPU time (``time.thread_time``) around each
tick, and prints the mean and percentiles [us per tick], the share of one core at the view's
rate, the whole process's CPU share by thread (``/proc/self/task``: ``py:MainThread`` is the
loop, ``py:cdmp-view-obstacles`` the obstacle poller, ``rx-N``/``net-N``/``tx-N`` Zenoh's
(its callbacks into Python included), ``tokio-rt-worker`` the Foxglove server's), the
counters, and the top of the profile (cumulative and own time).

``--feed`` replaces the cell by a child putting a swinging arm's states and telemetry on the
slow keys at 50 Hz, so every tick has a new state even when the machine is too loaded for a
real-time cell; with ``PYTHONPATH=DIR`` the viewer of another checkout is measured the same
way (the script's own code is this one's).

Usage::

    nice -n 10 .venv/bin/python scripts/measure/view_profile.py --window 20 --top 25
    nice -n 10 .venv/bin/python scripts/measure/view_profile.py --feed --no-profile

The profiler itself slows the ticks (about 1.5-2x); ``--no-profile`` measures the ticks only.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import io
import json
import os
import pstats
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "_lib"))

from cdmp.bus import Bus, free_base_port  # noqa: E402

_TICKS = os.sysconf("SC_CLK_TCK")


def _threads() -> dict[str, float]:
    """CPU time [s] of this process's threads, summed by name (digits folded to N; a
    Python thread by its Python name, ``py:MainThread``...)."""
    python = {t.native_id: f"py:{t.name}" for t in threading.enumerate()}
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:
            continue
        name = python.get(int(tid)) or re.sub(
            r"\d+$", "N", stat[stat.index("(") + 1:stat.rindex(")")])
        fields = stat.rsplit(")", 1)[1].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / _TICKS
    return out


def _client(url: str, *, swing: bool) -> int:
    """The child: a Foxglove client reading every channel, and (``swing``) the swinging
    arm."""
    from foxglove_client import FoxgloveClient

    from cdmp.apps.bench_loop import _swing_primitive, _wait_state
    from cdmp.protocol import DriverStatus, GeneratorControl, GeneratorOp, GeneratorStatus, decode
    from cdmp.record.scene import SCHEMAS

    stop = threading.Event()

    def move() -> None:
        with Bus(None) as bus:
            states = bus.latest(bus.keys.driver_state_slow)
            gen = bus.latest(bus.keys.generator_status)
            q0 = np.array(_wait_state(states, lambda s: s.status is DriverStatus.COMMANDING,
                                      60.0).q)
            bus.request(bus.keys.generator_control, GeneratorControl(
                op=GeneratorOp.LOAD, name="swing", primitive=_swing_primitive(q0)), timeout=10)
            forward, runs = True, 0
            while not stop.wait(0.3):
                payload = gen.peek()
                g = decode(payload, GeneratorStatus) if payload is not None else None
                if runs == 0 or (g is not None and g.state.value in ("IDLE", "DONE")):
                    reply = bus.request(bus.keys.generator_control, GeneratorControl(
                        op=GeneratorOp.RUN, name="swing", goal=None if forward else q0),
                        timeout=10)
                    if reply.ok:
                        runs, forward = runs + 1, not forward

    mover = threading.Thread(target=move, daemon=True)
    if swing:
        mover.start()
    with FoxgloveClient(url, open_timeout=60) as fox:
        fox.subscribe(*SCHEMAS)
        try:
            while True:
                fox.pump(0.1)
                del fox.received[:]  # keep reading, keep nothing
        except Exception:  # the server went away: done
            pass
    stop.set()
    if swing:
        mover.join(15)
    return 0


def _feed() -> int:
    """The child of ``--feed``: a driver's and a generator's slow copies at 50 Hz, an arm
    swinging its joints (0.3 rad, 0.25 Hz) with a TCP force of 1-3 N, until killed."""
    from cdmp import protocol as P
    from cdmp.robot import iiwa14

    z = np.zeros(7)
    amplitude = 0.3 * np.array([1, 1, 1, 1, 0.5, 0.5, 0.5])
    with Bus("driver") as bus:
        states = bus.telemetry_publisher(bus.keys.driver_state_slow)
        telemetry = bus.telemetry_publisher(bus.keys.telemetry_slow("generator"))
        t0 = next_t = time.monotonic()
        seq = 0
        while True:
            seq += 1
            t = time.monotonic() - t0
            q = iiwa14.Q_HOME + amplitude * np.sin(2 * np.pi * 0.25 * t)
            force = 2.0 + np.sin(2 * np.pi * 0.5 * t)
            stamp = time.time()
            states.put(P.encode(P.DriverState(
                seq=seq * 20, stamp=stamp, robot_time=t, q=q, qd=z, tau_measured=z,
                tau_ext=z, wrench_tcp=np.array([force, 0.5, -force, 0.1, 0.0, 0.0]),
                tcp_pose=np.array([0.5, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0]), q_cmd=q + 0.002,
                last_command_seq=seq, status=P.DriverStatus.COMMANDING,
                clock=P.ClockMode.REALTIME, driver="sim", gripper=0.5)))
            telemetry.put(P.encode(P.GeneratorTelemetry(
                seq=seq, stamp=stamp, robot_time=t, state=P.GeneratorState.RUNNING,
                phase=float(np.exp(-t % 4.0)), alpha=1.0, q_des=q, q=q, y=q)))
            next_t += 0.02
            time.sleep(max(0.0, next_t - time.monotonic()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--window", type=float, default=20.0, help="seconds of ticks (20)")
    ap.add_argument("--rate", type=float, default=30.0, help="the view's rate [Hz] (30)")
    ap.add_argument("--held-rate", type=float, default=None,
                    help="the view's --held-rate [Hz] (default: its rate, every tick)")
    ap.add_argument("--top", type=int, default=25, help="profile rows shown (25)")
    ap.add_argument("--no-profile", action="store_true", help="time the ticks only")
    ap.add_argument("--no-client", action="store_true",
                    help="no Foxglove client (and the arm holds): the view's floor")
    ap.add_argument("--feed", action="store_true",
                    help="no cell: a child puts a swinging arm's states and telemetry on the "
                         "slow keys at 50 Hz (every tick has a new state, whatever the load)")
    ap.add_argument("--hold", action="store_true",
                    help="the client does not swing the arm: the generator holds it")
    ap.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)
    ap.add_argument("--no-swing", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--feed-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.client:
        return _client(args.client, swing=not args.no_swing)
    if args.feed_child:
        return _feed()

    from cdmp.apps.view import Viewer

    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    os.environ["CDMP_BUS_PORT"] = str(port)
    commands = [[__file__, "--feed-child"]] if args.feed else [
        ["-m", "cdmp.apps.cli", "driver", "sim"], ["-m", "cdmp.apps.cli", "generator"]]
    cell = [subprocess.Popen([sys.executable, *cmd], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.STDOUT) for cmd in commands]
    child = None
    try:
        with Viewer(host="127.0.0.1", port=0, rate_hz=args.rate,
                    held_rate_hz=args.held_rate) as viewer:
            if not args.no_client:
                child = subprocess.Popen([sys.executable, __file__, "--client",
                                          f"ws://127.0.0.1:{viewer.port}",
                                          *(["--no-swing"] if args.feed or args.hold else [])],
                                         env=env)
            stop = threading.Event()
            viewer.run(stop, duration=8.0)  # the cell starts, the client subscribes
            profile = None if args.no_profile else cProfile.Profile(time.thread_time_ns, 1e-9)
            period = 1.0 / args.rate
            costs = []
            gc_us = [0.0, 0.0, 0.0]  # the loop thread's CPU time in collections [us], by generation
            gc_start = [0]

            def on_gc(phase: str, info: dict) -> None:
                if threading.current_thread() is not threading.main_thread():
                    return
                if phase == "start":
                    gc_start[0] = time.thread_time_ns()
                else:
                    gc_us[info["generation"]] += (time.thread_time_ns() - gc_start[0]) / 1e3

            gc0 = [g["collections"] for g in gc.get_stats()]
            gc.callbacks.append(on_gc)
            load0 = Path("/proc/loadavg").read_text().split()[:3]
            c0 = dict(viewer.counters)
            threads0, wall0 = _threads(), time.monotonic()
            end = time.monotonic() + args.window
            next_t = time.monotonic()
            while time.monotonic() < end:
                t0 = time.thread_time_ns()
                if profile is not None:
                    profile.enable()
                viewer.tick()
                if profile is not None:
                    profile.disable()
                costs.append(time.thread_time_ns() - t0)
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
            threads1, wall1 = _threads(), time.monotonic()
            gc.callbacks.remove(on_gc)
            gc_n = [g["collections"] - n for g, n in zip(gc.get_stats(), gc0, strict=True)]
            counters = {k: v - c0.get(k, 0) for k, v in viewer.counters.items()}
    finally:
        if child is not None:
            child.wait(20)
        for p in cell:
            p.terminate()
        for p in cell:
            p.wait(20)
    us = np.asarray(costs) / 1e3
    print(json.dumps({
        "ticks": len(costs), "profiled": profile is not None,
        "us_per_tick": {"mean": round(float(us.mean()), 1),
                        **{f"p{p}": round(float(np.percentile(us, p)), 1)
                           for p in (50, 90, 99)}},
        "pct_of_one_core_at_rate": round(100 * float(us.mean()) * 1e-6 * args.rate, 2),
        "process_pct_of_one_core_by_thread": {
            k: round(100 * (v - threads0.get(k, 0.0)) / (wall1 - wall0), 2)
            for k, v in sorted(threads1.items()) if v > threads0.get(k, 0.0)},
        "gc": {"collections_by_generation": gc_n,
               "us_per_tick_by_generation": [round(u / max(1, len(costs)), 1) for u in gc_us]},
        "counters": counters, "loadavg": [load0, Path("/proc/loadavg").read_text().split()[:3]],
    }))
    if profile is not None:
        for key in ("cumulative", "tottime"):
            out = io.StringIO()
            pstats.Stats(profile, stream=out).sort_stats(key).print_stats(args.top)
            print(out.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
