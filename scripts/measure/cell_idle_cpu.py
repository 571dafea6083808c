"""Issue 15's CPU row: the whole cell idle in real time (``cdmp launch --driver sim``: driver,
generator, supervisor, library), each process's CPU time over a window from
``/proc/<pid>/stat`` (every thread), as a share of one core and per 1 ms driver cycle.

Launches the cell on a private bus port with a throwaway library, waits for it to come up
(``--settle`` seconds), then reads the CPU time of every child of the launcher at the start
and the end of ``--window`` seconds and prints one JSON object with the load average.

    nice -n 10 .venv/bin/python scripts/measure/cell_idle_cpu.py [--window 10]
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
from pathlib import Path

from cdmp.bus import free_base_port

_HZ = os.sysconf("SC_CLK_TCK")


def _children(pid: int) -> dict[str, int]:
    """The launcher's child processes: ``{role: pid}`` (role from ``cdmp.apps.cli <role>``)."""
    out = {}
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        try:
            args = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode() for a in args if a]
        if "cdmp.apps.cli" in words:
            out[words[words.index("cdmp.apps.cli") + 1]] = int(child)
    return out


def _cpu(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _HZ


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--window", type=float, default=10.0, help="seconds measured (10)")
    ap.add_argument("--settle", type=float, default=15.0, help="seconds to come up (15)")
    args = ap.parse_args()
    env = {**os.environ, "CDMP_BUS_PORT": str(free_base_port())}
    with tempfile.TemporaryDirectory() as lib:
        launcher = subprocess.Popen(
            [sys.executable, "-m", "cdmp.apps.cli", "launch", "--driver", "sim", "--library",
             lib], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(args.settle)
            procs = _children(launcher.pid)
            c0 = {k: _cpu(p) for k, p in procs.items()}
            t0 = time.monotonic()
            time.sleep(args.window)
            c1 = {k: _cpu(p) for k, p in procs.items()}
            wall = time.monotonic() - t0
        finally:
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.wait(30)
            except subprocess.TimeoutExpired:
                launcher.kill()
    share = {k: round(100.0 * (c1[k] - c0[k]) / wall, 1) for k in procs}
    print(json.dumps({
        "core_pct": share, "cell_core_pct": round(sum(share.values()), 1),
        "us_per_1ms_cycle": {k: round((c1[k] - c0[k]) / wall * 1e3, 1)
                             for k in procs},
        "window_s": round(wall, 2), "loadavg": Path("/proc/loadavg").read_text().split()[:3]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
