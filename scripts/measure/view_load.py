"""Does ``cdmp view`` disturb the cell? Its CPU share, and the 1 kHz loop's deadline misses
with and without a Foxglove client connected.

Each run is ``cdmp bench loop``'s real-time measurement at one rate (a real-time sim driver
and a generator swinging a joint-space primitive back and forth, separate processes on a
private bus port: :func:`cdmp.apps.bench_loop._run_rate`), on a port this script chose. In the
"with" runs a ``cdmp view`` process (``--rate 30``) watches that port before the cell starts,
and a client of Foxglove's protocol (tests/_lib/foxglove_client.py) subscribes to every channel
it serves and reads everything. The view's CPU share is its CPU time (user + system, from
``/proc/<pid>/stat``) over ``--window`` seconds of wall time once the client receives
transforms, divided by that wall time: the share of one core; per thread from
``/proc/<pid>/task`` (``python``: the interpreter's threads, ``rx-N``/``net-N``/``tx-N``:
Zenoh's, ``tokio-rt-worker``: the Foxglove server's); and per tick, that CPU time over the
window's ticks at ``--view-rate`` [us], which the machine's load moves less than the share.
Runs alternate without / with (/ with the baseline view: ``--baseline DIR``, a checkout of
another version whose ``cdmp view`` runs on the same cell, e.g. ``git archive REV | tar -x
-C DIR``).

Usage::

    nice -n 10 .venv/bin/python scripts/measure/view_load.py --duration 20 --reps 3
    nice -n 10 .venv/bin/python scripts/measure/view_load.py --reps 3 --baseline /tmp/base

Prints one JSON object (per run: the bench's figures, the generator's deadline misses and
the driver's overruns [% of cycles], the load average before and after the run; for the
"with" runs the view's CPU share, by thread and per tick, the transforms per second the
client got, the view's own tick count) and the load average before and after. The machine
may be shared: read the load average with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "_lib"))

from foxglove_client import FoxgloveClient  # noqa: E402

from cdmp.apps import bench_loop  # noqa: E402
from cdmp.apps.view import NICE  # noqa: E402
from cdmp.bus import free_base_port  # noqa: E402
from cdmp.errors import BusError  # noqa: E402
from cdmp.record.scene import SCHEMAS, TOPICS  # noqa: E402

_TICKS = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICKS


def _loadavg() -> str:
    return Path("/proc/loadavg").read_text().strip()


def _threads(pid: int) -> dict[str, float]:
    """CPU time [s] of a process's threads, summed by name (digits folded to N)."""
    out: dict[str, float] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        name = re.sub(r"\d+$", "N", stat[stat.index("(") + 1:stat.rindex(")")])
        fields = stat.rsplit(")", 1)[1].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / _TICKS
    return out


class _Watcher(threading.Thread):
    """The Foxglove client: subscribes to every channel, counts, measures the view's CPU."""

    def __init__(self, url: str, pid: int, window: float, view_rate: float) -> None:
        super().__init__(daemon=True)
        self.url, self.pid, self.window, self.view_rate = url, pid, window, view_rate
        self.result: dict = {}
        self.stop = threading.Event()

    def run(self) -> None:
        try:
            with FoxgloveClient(self.url, open_timeout=60) as fox:
                fox.subscribe(*SCHEMAS)
                fox.collect(lambda r: any(m.topic == TOPICS.tf for m in r), 120)
                n0 = sum(m.topic == TOPICS.tf for m in fox.received)
                j0 = sum(m.topic == TOPICS.joints for m in fox.received)
                cpu0, t0, th0 = _cpu_s(self.pid), time.monotonic(), _threads(self.pid)
                while time.monotonic() - t0 < self.window and not self.stop.is_set():
                    fox.pump(0.1)
                cpu1, t1, th1 = _cpu_s(self.pid), time.monotonic(), _threads(self.pid)
                n1 = sum(m.topic == TOPICS.tf for m in fox.received)
                j1 = sum(m.topic == TOPICS.joints for m in fox.received)
                wall = t1 - t0
                self.result = {
                    "view_cpu_pct_of_one_core": round(100 * (cpu1 - cpu0) / wall, 2),
                    "view_cpu_us_per_tick": round(1e6 * (cpu1 - cpu0) / (wall * self.view_rate),
                                                  1),
                    "view_pct_by_thread": {k: round(100 * (v - th0.get(k, 0.0)) / wall, 2)
                                           for k, v in sorted(th1.items())
                                           if v > th0.get(k, 0.0)},
                    "window_s": round(wall, 2),
                    "tf_per_s_at_client": round((n1 - n0) / wall, 1),
                    "joints_per_s_at_client": round((j1 - j0) / wall, 1)}
                while not self.stop.is_set():  # stay connected, reading, to the end
                    fox.pump(0.1)
                self.result["messages_received"] = len(fox.received)
        except Exception as e:  # reported, not raised: the bench run's figures still count
            self.result["error"] = f"{type(e).__name__}: {e}"


BURN = """
import os, sys, time
os.nice(int(sys.argv[3]))
burn, period = float(sys.argv[1]) * 1e-6, 1.0 / float(sys.argv[2])
nxt = time.monotonic()
while True:
    t = time.thread_time()
    while time.thread_time() - t < burn:
        pass
    nxt += period
    time.sleep(max(0.0, nxt - time.monotonic()))
"""


def _run(view_root: Path | None, rate: float, duration: float, window: float,
         view_rate: float, burn_us: float = 0.0) -> dict:
    """One bench run; with ``cdmp view`` (and a client) from ``view_root`` unless None; with
    a process burning ``burn_us`` of CPU per view tick instead (at the view's niceness) if
    that is above 0."""
    port = free_base_port()
    bench_loop.free_base_port = lambda: port  # the bench's cell on the port the view watches
    view = watcher = burner = None
    log = ROOT / f".view_load_{port}.log"
    load_before = _loadavg().split()[:3]
    if burn_us > 0.0:
        burner = subprocess.Popen([sys.executable, "-c", BURN, str(burn_us), str(view_rate),
                                   str(NICE)])
        cpu0, t0 = _cpu_s(burner.pid), time.monotonic()
    if view_root is not None:
        env = {**os.environ, "CDMP_BUS_PORT": str(port)}
        if view_root != ROOT:  # another checkout's cdmp first on the path
            env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(view_root),
                                                              env.get("PYTHONPATH"))))
        with open(log, "w") as out:
            view = subprocess.Popen([sys.executable, "-m", "cdmp.apps.cli", "view", "--host",
                                     "127.0.0.1", "--port", "0", "--rate", str(view_rate)],
                                    env=env, cwd=view_root, stdout=out,
                                    stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while not (m := re.search(r"ws://127\.0\.0\.1:(\d+)", log.read_text())):
            if time.monotonic() > deadline or view.poll() is not None:
                raise RuntimeError(f"cdmp view did not start: {log.read_text()}")
            time.sleep(0.1)
        watcher = _Watcher(f"ws://127.0.0.1:{m.group(1)}", view.pid, window, view_rate)
        watcher.start()
    try:
        out = bench_loop._run_rate(rate, duration, True)
    except BusError as e:  # the bench's cell did not answer (a loaded machine): reported
        out = {"error": str(e)}
    finally:
        if watcher is not None:
            watcher.stop.set()
            watcher.join(10)
        if view is not None:
            view.terminate()
            view.wait(20)
        if burner is not None:
            burn_pct = round(100 * (_cpu_s(burner.pid) - cpu0) / (time.monotonic() - t0), 2)
            burner.kill()
            burner.wait(20)
    keep = ("error", "rate_hz", "deadline_miss_pct", "jitter_us_p99", "driver_overruns",
            "driver_cycles", "latency_us", "motions")
    row = {"view": None if view_root is None else str(view_root),
           **({"burner_us_per_tick": burn_us, "burner_cpu_pct_of_one_core": burn_pct}
              if burner is not None else {}),
           **{k: out[k] for k in keep if k in out},
           "loadavg": [load_before, _loadavg().split()[:3]]}
    if out.get("driver_cycles"):
        row["driver_overrun_pct"] = round(100 * out["driver_overruns"] / out["driver_cycles"], 3)
    if watcher is not None:
        row.update(watcher.result)
        row["view_log"] = log.read_text().strip().splitlines()[-1:]
        log.unlink()
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per run (20)")
    ap.add_argument("--window", type=float, default=10.0,
                    help="seconds over which the view's CPU is measured (10)")
    ap.add_argument("--reps", type=int, default=2, help="pairs of runs (2)")
    ap.add_argument("--rate", type=float, default=1000.0, help="generator rate [Hz] (1000)")
    ap.add_argument("--view-rate", type=float, default=30.0, help="the view's rate [Hz] (30)")
    ap.add_argument("--baseline", metavar="DIR", type=Path, default=None,
                    help="also run the cdmp view of this checkout (a third case per pair)")
    ap.add_argument("--burner", metavar="US", type=float, default=0.0,
                    help="also run, instead of the view, a process that burns US of CPU per "
                         "view tick at the view's niceness: does any load of that size do "
                         "what the view does? (a further case per pair)")
    args = ap.parse_args()
    if args.window > args.duration - 5:
        ap.error("--window must be at least 5 s shorter than --duration")
    if args.baseline is not None and not (args.baseline / "cdmp" / "apps" / "view.py").is_file():
        ap.error(f"--baseline {str(args.baseline)!r} holds no cdmp/apps/view.py")
    cases = [None, ROOT] + ([args.baseline.resolve()] if args.baseline is not None else [])
    report = {"loadavg_before": _loadavg(), "runs": []}
    for _ in range(args.reps):
        for view_root in cases:
            report["runs"].append(_run(view_root, args.rate, args.duration, args.window,
                                       args.view_rate))
            print(json.dumps(report["runs"][-1]), file=sys.stderr, flush=True)
        if args.burner > 0.0:
            report["runs"].append(_run(None, args.rate, args.duration, args.window,
                                       args.view_rate, args.burner))
            print(json.dumps(report["runs"][-1]), file=sys.stderr, flush=True)
    report["loadavg_after"] = _loadavg()
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
