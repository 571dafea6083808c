"""Issue 15: what a client that subscribes to every driver state costs a lockstep pair.

Launches the default lockstep cell (the generator in the driver's process, ``cdmp pair``),
holding, and alternates windows of ``--window`` seconds: with a second session of this
process subscribed to every state on ``<ns>/driver/state``, and without (only the decimated
``<ns>/driver/state/slow``, which this script reads the robot clock from). Prints per window
the lockstep speed (robot time over wall time) and the pair process's CPU time per tick
(``/proc``, every thread). Run it on an otherwise quiet machine::

    .venv/bin/python scripts/measure/state_watcher_cost.py [--pairs 4] [--window 4]
"""

from __future__ import annotations

import argparse
import os
import time

from cdmp.apps.cell import Cell
from cdmp.bus import Bus
from cdmp.protocol import DriverState, decode


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=4, help="with/without windows [-]")
    ap.add_argument("--window", type=float, default=4.0, help="each window's wall time [s]")
    args = ap.parse_args()
    with Cell.launch() as cell:  # lockstep, paired; it reads the decimated feed itself
        pid = cell.group.procs["driver"].pid  # the pair runs as the cell's driver process
        slow = cell.bus.latest(cell.keys.driver_state_slow)
        time.sleep(1.0)

        def robot_time() -> float:
            return decode(slow.peek(), DriverState).robot_time

        rows: dict[str, list[tuple[float, float]]] = {"every state": [], "decimated only": []}
        for k in range(2 * args.pairs):
            label = ("every state", "decimated only")[k % 2]
            watcher = None
            if label == "every state":
                watcher = Bus(None, ns=cell.bus.keys.ns, port=cell.port).open()
                watcher.latest(cell.keys.driver_state)
            time.sleep(0.5)
            r0, c0, w0 = robot_time(), _cpu_s(pid), time.monotonic()
            time.sleep(args.window)
            r1, c1, w1 = robot_time(), _cpu_s(pid), time.monotonic()
            if watcher is not None:
                watcher.close()
            ticks = (r1 - r0) / 0.001
            speed, per_tick = (r1 - r0) / (w1 - w0), 1e6 * (c1 - c0) / max(ticks, 1.0)
            rows[label].append((speed, per_tick))
            print(f"{label:15s} speed {speed:5.2f}x  pair CPU per tick {per_tick:6.1f} us",
                  flush=True)
    for label, got in rows.items():
        cpu = sorted(c for _, c in got)
        print(f"{label:15s} median CPU per tick {cpu[len(cpu) // 2]:6.1f} us over "
              f"{len(cpu)} windows")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
