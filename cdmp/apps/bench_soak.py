"""``cdmp bench soak``: a long real-time run with repeated tasks and collisions.

The sim driver (real time, 1 kHz), the generator (1 kHz), a library on a temporary folder and
the supervisor start as separate processes on a private loopback port. Three demonstrations
are generated (joint-space motions between IK poses, the TCP pose from forward kinematics),
stored in the library and learned by the supervisor. Then, until ``--duration`` seconds have
passed, a five-step task (out, gripper, lift, gripper, home) runs again and again; every
``--collide-every``-th cycle (the second, then every k-th) a wall stands in the first step's
path: the robot collides, retreats and holds, the wall is removed and the operator resumes.
Any other hold on the way (the driver's watchdog after a stall, a step timeout) is resumed too,
up to five times a cycle, and counted by cause. A failed cycle (too many holds, a fault after
a long stall...) is counted, the system is brought back to IDLE at home (the fault
acknowledged), and the loop goes on.

Measured:

- resident memory (VmRSS from ``/proc``, 1 Hz) of every process and of this one: at the start
  of the loop, after the warm-up (``--warmup`` s, at most a third of the run), at the end, the
  peak, and the growth after the warm-up (end minus after-warm-up, and a least-squares slope);
  and the mean CPU use of each over the loop;
- deadline misses as time series: generator tick overruns (GeneratorStatus, about 10 Hz),
  driver cycle overruns and missed cycles (its ProcessStats, 1 Hz): totals, bursts (runs of
  consecutive sample intervals with misses), the longest burst, bursts per minute; and, at
  cycle resolution, the gaps between consecutive driver states on the driver's own stamps (a
  gap of n ms is n - 1 missed cycles; a burst is a run of consecutive late cycles);
- watchdog trips, superseded and rejected commands (driver counters), supervisor faults and
  collisions;
- lost messages: seq gaps on the driver state, generator status and telemetry, and every
  process's stats, as received by this process;
- a raw Zenoh round trip (200 B, two processes) as the reference, before the system starts.

Prints a table (``--json``: one JSON object); asserts nothing. Exits 0 unless the system could
not start.

The pieces: :mod:`cdmp.apps.soak_metrics` (what is measured), :mod:`cdmp.apps.soak_scenario`
(the task), :mod:`cdmp.apps.soak_loop` (the operator's cycles), :mod:`cdmp.apps.soak_report`
(the summary and the table); the cell is a :class:`~cdmp.apps.cell.Cell`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from cdmp.apps.bench_bus import percentiles, probe
from cdmp.apps.cell import PROCESSES, Cell
from cdmp.apps.soak_loop import SoakLoop
from cdmp.apps.soak_metrics import Monitor, RssSampler, memory_summary, miss_bursts
from cdmp.apps.soak_report import format_table, summarize
from cdmp.apps.soak_scenario import make_demos, prepare
from cdmp.bus import free_base_port
from cdmp.errors import CdmpError
from cdmp.protocol import ClockMode

__all__ = ["main", "run_soak", "miss_bursts", "memory_summary", "format_table", "PROCESSES"]


def _say(msg: str, quiet: bool) -> None:
    if not quiet:
        print(f"[soak] {msg}", file=sys.stderr, flush=True)


def _raw_rtt(quiet: bool) -> dict | None:
    """The raw Zenoh round trip between two processes (200 B) on a free port of its own
    (:func:`cdmp.apps.bench_bus.probe` takes its port from ``CDMP_BUS_PORT``)."""
    saved = os.environ.get("CDMP_BUS_PORT")
    os.environ["CDMP_BUS_PORT"] = str(free_base_port())
    try:
        raw = probe(3000, 1000.0, state=False)["raw"]
    except CdmpError as e:
        _say(f"no raw round trip ({e})", quiet)
        return None
    finally:
        if saved is None:
            os.environ.pop("CDMP_BUS_PORT", None)
        else:
            os.environ["CDMP_BUS_PORT"] = saved
    return percentiles(np.asarray(raw)) if raw else None


def run_soak(duration: float, *, warmup: float = 60.0, collide_every: int = 3,
             rate: float = 1000.0, rtt: bool = True, quiet: bool = False,
             keep_logs: bool = False, lockstep: bool = False,
             command_timeout: float | None = None) -> dict:
    """Run the soak and return its figures (see the module docstring); ``command_timeout``
    is the driver's watchdog [s] (default: the driver's own).

    Raises:
        CdmpError: the system did not start (or the task could not be prepared).
    """
    logdir = Path(tempfile.mkdtemp(prefix="cdmp-soak-"))
    result: dict[str, Any] = {"duration_s": duration, "rate_hz": rate,
                              "clock": "lockstep" if lockstep else "real time",
                              "command_timeout_s": command_timeout,
                              "loadavg_start": [round(v, 2) for v in os.getloadavg()],
                              "exit_codes": {}}
    cell = None
    try:
        result["raw_rtt_us"] = _raw_rtt(quiet) if rtt else None
        result["port"] = port = free_base_port()
        _say(f"launching {', '.join(PROCESSES)} ({result['clock']}, {rate:.0f} Hz) on port "
             f"{port}; logs in {logdir}", quiet)
        demos, wall = make_demos()
        t_launch = time.monotonic()
        try:
            cell = Cell.launch(lockstep=lockstep, pair=False, rate=rate,  # two processes
                               command_timeout=command_timeout, port=port,
                               library=logdir / "library", logdir=logdir,
                               ready_timeout=120.0, grace=10.0)
        except CdmpError as e:
            raise CdmpError(f"the system did not start: {e}", value=e.value) from None
        result.update(_run_loop(cell, demos, wall, duration=duration, warmup=warmup,
                                collide_every=collide_every, quiet=quiet, t_launch=t_launch,
                                clock=ClockMode.LOCKSTEP if lockstep else ClockMode.REALTIME))
    finally:
        result["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
        if cell is not None:
            cell.close()
            result["exit_codes"] = dict(cell.exit_codes or {})
        if keep_logs:
            result["logs"] = str(logdir)
        else:
            shutil.rmtree(logdir, ignore_errors=True)
    return result


def _run_loop(cell: Cell, demos: dict, wall: dict, *, duration: float, warmup: float,
              collide_every: int, quiet: bool, t_launch: float,
              clock: ClockMode = ClockMode.REALTIME) -> dict:
    procs = cell.group.procs
    mon = Monitor()
    pids = {name: p.pid for name, p in procs.items()}
    pids["soak"] = os.getpid()
    rss = RssSampler(pids)
    rss.start()
    try:
        bus = cell.bus
        bus.subscribe(bus.keys.driver_state, mon.on_state)
        bus.subscribe(bus.keys.generator_status, mon.on_gen_status)
        bus.subscribe(bus.keys.supervisor_status, mon.on_sup_status)
        bus.subscribe(bus.keys.telemetry_all, mon.on_telemetry)
        if cell.state().clock is not clock:
            raise CdmpError(f"the driver runs on the {cell.state().clock.value} clock, "
                            f"not {clock.value}", value=cell.state().clock.value,
                            allowed=clock.value)
        prepare(cell, demos)
        home = np.array(cell.state().tcp_pose[:3])
        ready_s = time.monotonic() - t_launch
        _say(f"system ready and task learned in {ready_s:.1f} s; soaking for "
             f"{duration:.0f} s", quiet)
        soak = SoakLoop(cell, home, wall, cycle_timeout=120.0)
        t0 = time.monotonic()
        mon.start_window()
        warm = min(warmup, duration / 3.0)
        aborted = None
        i = 0
        recover_errors = 0
        while time.monotonic() - t0 < duration:
            gone = [n for n, p in procs.items() if p.poll() is not None]
            if gone:
                aborted = f"process exited: {', '.join(gone)}"
                break
            with_wall = collide_every > 0 and i % collide_every == 1 % collide_every
            rec = soak.cycle(i, with_wall, until=t0 + duration + 60.0)
            _say(f"cycle {i + 1}{' (wall)' if with_wall else ''}: {rec['outcome']}"
                 f"{' after a collision' if rec['collided'] else ''} in "
                 f"{rec['wall_s']:.1f} s", quiet)
            recover_errors = recover_errors + 1 if "recover_error" in rec else 0
            if recover_errors >= 3:
                aborted = f"could not recover: {rec['recover_error']}"
                break
            i += 1
        t_end = time.monotonic()
        time.sleep(1.5)  # one more ProcessStats from each
        sup_counters = dict(cell.status().counters)
    finally:
        rss.stop()
    return summarize(mon, rss, soak, t0=t0, t_end=t_end + 1.5, warm=warm, ready_s=ready_s,
                     aborted=aborted, sup_counters=sup_counters)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cdmp bench soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0,
                    help="seconds of task cycles after start-up; the last cycle may go on "
                    "for up to 60 s more (600)")
    ap.add_argument("--warmup", type=float, default=60.0,
                    help="seconds excluded from memory growth, at most a third of the run (60)")
    ap.add_argument("--collide-every", type=int, default=3,
                    help="a wall in the path on the 2nd cycle, then every k-th (3; 0: never)")
    ap.add_argument("--rate", type=float, default=1000.0, help="generator rate [Hz] (1000)")
    ap.add_argument("--no-rtt", action="store_true", help="skip the raw Zenoh round trip")
    ap.add_argument("--lockstep", action="store_true",
                    help="lockstep driver clock: checks the soak's task loop on a loaded "
                    "machine; its timing figures are then not real-time figures")
    ap.add_argument("--command-timeout", type=float, default=None, metavar="S",
                    help="the driver's watchdog [s] (default: the driver's own)")
    ap.add_argument("--keep-logs", action="store_true", help="keep the processes' logs")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.collide_every < 0:
        ap.error("--duration must be positive and --collide-every not negative")
    if args.command_timeout is not None and not 0.002 <= args.command_timeout <= 1.0:
        ap.error("--command-timeout must be in [0.002, 1] s")
    result = run_soak(args.duration, warmup=args.warmup, collide_every=args.collide_every,
                      rate=args.rate, rtt=not args.no_rtt, quiet=args.quiet,
                      keep_logs=args.keep_logs, lockstep=args.lockstep,
                      command_timeout=args.command_timeout)
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print(format_table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
