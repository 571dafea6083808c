"""Issue 15: the CPU each process of an idle real-time cell takes, as a share of one core.

Launches the default cell in real time (``Cell.launch(lockstep=False)``: sim driver at 1 kHz,
generator, library, supervisor, separate processes on a private loopback port), waits until it
is ready, lets it settle for ``--settle`` s, then reads each process's CPU time (user + system,
``/proc/<pid>/stat``) over ``--window`` s of wall time. Prints one JSON object: per process the
share of one core and the CPU time per 1 ms robot cycle [µs], with the load average before and
after (the machine may be shared: read the figures with it).

    nice -n 10 .venv/bin/python scripts/measure/cell_cpu.py --window 10 --reps 3
"""

from __future__ import annotations

import argparse
import json
import os
import time

from cdmp.apps.cell import Cell

_TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` and its threads [s]."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def measure(window: float, settle: float) -> dict:
    with Cell.launch(lockstep=False) as cell:
        time.sleep(settle)
        procs = {name: p.pid for name, p in cell.group.procs.items()}
        t0, c0 = time.monotonic(), {n: cpu_seconds(pid) for n, pid in procs.items()}
        time.sleep(window)
        t1, c1 = time.monotonic(), {n: cpu_seconds(pid) for n, pid in procs.items()}
    wall = t1 - t0
    out = {}
    for name in procs:
        share = (c1[name] - c0[name]) / wall
        out[name] = {"share_of_one_core": round(share, 4),
                     "cpu_us_per_1ms_cycle": round(share * 1e3, 1)}
    out["cell"] = {"share_of_one_core": round(sum(v["share_of_one_core"]
                                                  for v in out.values()), 4)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--window", type=float, default=10.0, help="measured wall time [s]")
    ap.add_argument("--settle", type=float, default=3.0, help="wait after ready [s]")
    ap.add_argument("--reps", type=int, default=1)
    a = ap.parse_args()
    load0 = os.getloadavg()
    runs = [measure(a.window, a.settle) for _ in range(a.reps)]
    print(json.dumps({"runs": runs, "loadavg_before": load0, "loadavg_after": os.getloadavg(),
                      "window_s": a.window}, indent=1))


if __name__ == "__main__":
    main()
