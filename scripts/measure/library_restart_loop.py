"""What a library restart costs the 1 kHz loop, with the library niced or not.

Starts ``cdmp launch --driver sim`` in real time (a cell file: ``library.nice`` = ``--nice``,
the restart limit raised), adds ``--load`` busy processes at the launcher's niceness (a
contended 2-core machine), then alternates windows of ``--window`` s: one quiet, one in
which the library is SIGKILLed at a seeded random moment of its first half (the launcher
restarts it: a new Python process with its imports). In each window it keeps every
DriverState (the full 1 kHz stream, stored raw, decoded after the window) and counts the
commands missing at the driver, in robot time (see :func:`gaps`), and its watchdog trips
(20 ms without a command), and the robot cycles it ran against the window's wall time
(a real-time driver that overran runs fewer: ``cycles_short_of_wall``). One JSON line per
window, then a summary per window kind.

    .venv/bin/python scripts/measure/library_restart_loop.py --nice 10 --load 2 --kills 12
    .venv/bin/python scripts/measure/library_restart_loop.py --nice 0 --load 2 --kills 12
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from cdmp.apps.cell import Cell
from cdmp.bus import Bus, free_base_port
from cdmp.protocol import DriverState, decode
from controller.client import launcher_status

CLI = (sys.executable, "-m", "cdmp.apps.cli")


def gaps(raw: list[bytes]) -> dict:
    """Commands missing at the driver in the window: ``extrapolated`` (cycles without a new
    accepted command, the driver's own count) and the watchdog trips, from the first and the
    last state; the longest run of cycles without one (ms of robot time) only over states
    seen one cycle apart (a state this process missed ends a run: it may undercount)."""
    states = [decode(b, DriverState) for b in raw]
    cyc = []
    for s in states:
        if not cyc or s.robot_time > cyc[-1].robot_time:
            cyc.append(s)
    run = longest = 0
    for a, b in zip(cyc[:-1], cyc[1:], strict=True):
        dt = b.robot_time - a.robot_time
        if dt > 1.5e-3:
            run = 0
        elif b.counters.get("accepted", 0) == a.counters.get("accepted", 0):
            run += 1
            longest = max(longest, run)
        else:
            run = 0

    def delta(name: str) -> int:
        return cyc[-1].counters.get(name, 0) - cyc[0].counters.get(name, 0)

    return {"cycles": round((cyc[-1].robot_time - cyc[0].robot_time) * 1e3), "seen": len(cyc),
            "extrapolated": delta("extrapolated"), "longest_run_ms": longest,
            "watchdog_trips": delta("watchdog_trips")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--nice", type=int, default=10, help="library.nice of the cell")
    ap.add_argument("--load", type=int, default=2, help="busy processes beside the cell")
    ap.add_argument("--kills", type=int, default=12)
    ap.add_argument("--window", type=float, default=2.5, help="window length [s]")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    port, tmp = free_base_port(), tempfile.mkdtemp()
    cell_file = os.path.join(tmp, "cell.toml")
    with open(cell_file, "w") as f:
        f.write(f'[library]\nroot = "{tmp}/lib"\nnice = {args.nice}\n'
                "[launcher.restart]\nlimit = 100\nwindow = 1\nbackoff = 0.2\nbackoff_max = 0.2\n")
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    launch = subprocess.Popen([*CLI, "launch", "--config", cell_file], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(args.load)]
    rows: list[dict] = []
    try:
        with Cell.attach(port=port, ready_timeout=90) as cell, Bus(None, port=port) as bus:
            cell.wait_robot(1.0)
            raw: list[bytes] = []
            bus.subscribe(bus.keys.driver_state, lambda s: raw.append(s.payload.to_bytes()))
            for i in range(2 * args.kills):
                kill = i % 2 == 1
                raw.clear()
                t0 = time.monotonic()
                if kill:
                    time.sleep(float(rng.uniform(0.0, args.window / 2)))
                    pid = launcher_status(bus, wait=5.0)["processes"]["library"]["pid"]
                    os.kill(pid, signal.SIGKILL)
                time.sleep(max(0.0, t0 + args.window - time.monotonic()))
                row = {"window": "kill" if kill else "quiet", **gaps(list(raw))}
                rows.append(row)
                print(json.dumps(row), flush=True)
            view = launcher_status(bus, wait=5.0)["processes"]["library"]
    finally:
        for p in load:
            p.kill()
        launch.send_signal(signal.SIGINT)
        try:
            launch.wait(20)
        except subprocess.TimeoutExpired:
            launch.kill()
    for kind in ("quiet", "kill"):
        rs = [r for r in rows if r["window"] == kind]
        print(json.dumps({"summary": kind, "nice": args.nice, "load": args.load,
                          "windows": len(rs), "library_restarts": view["restarts"],
                          "longest_run_ms": max(r["longest_run_ms"] for r in rs),
                          "runs_ms": sorted(r["longest_run_ms"] for r in rs),
                          # robot cycles the real-time driver ran in these windows, against
                          # the wall time they lasted (a driver behind real time overran)
                          "cycles_short_of_wall": round(len(rs) * args.window * 1e3) - sum(
                              r["cycles"] for r in rs),
                          **{k: sum(r[k] for r in rs) for k in (
                              "cycles", "extrapolated", "watchdog_trips")}}))


if __name__ == "__main__":
    main()
