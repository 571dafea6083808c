"""Issue 15 item 2: which thread of the driver and of the generator spends the CPU time of a
cycle, and how often each thread wakes up.

Starts a sim driver (real time, or ``--lockstep``) and a generator as separate processes on a
private bus port, as ``cdmp bench loop`` does (``--motion``: the bench's 2 s swing back and
forth; default: the cell holds still), and reads ``/proc/<pid>/task/<tid>/stat`` and
``status`` of every thread at the start and the end of a ``--window``: per process, the
CPU time per driver cycle [us] and the share of one core, then per thread (by name: the
loop is the first ``python``, the Zenoh callback thread a later ``python``, Zenoh's own
``rx-*``, ``tx-*``, ``net-*``, ``acc-*``) its CPU time per cycle and its voluntary and
involuntary context switches per cycle. A bench reading the driver's 50 Hz copy of the
state, so the driver's 1 kHz states go to the generator alone.

    nice -n 10 .venv/bin/python scripts/measure/loop_threads_cpu.py [--lockstep] [--motion]

``ZENOH_RUNTIME`` in the environment reaches both processes (e.g. ``'(rx: (worker_threads:
1))'`` to try one Zenoh receive worker instead of two).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from cdmp.apps.bench_loop import _spawn, _stop, _swing_primitive, _wait_state
from cdmp.bus import Bus, free_base_port
from cdmp.protocol import (
    DriverState,
    DriverStatus,
    GeneratorControl,
    GeneratorOp,
    GeneratorStatus,
    decode,
)

_HZ = os.sysconf("SC_CLK_TCK")


def _threads(pid: int) -> dict[tuple[str, str], tuple[float, int, int]]:
    """(tid, name) -> (CPU time [s], voluntary, involuntary context switches) per thread."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                stat = f.read()
            with open(f"/proc/{pid}/task/{tid}/status") as f:
                status = dict(line.split(":\t", 1) for line in f.read().splitlines()
                              if ":\t" in line)
        except OSError:  # the thread ended
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[(tid, name)] = ((int(fields[11]) + int(fields[12])) / _HZ,
                            int(status["voluntary_ctxt_switches"]),
                            int(status["nonvoluntary_ctxt_switches"]))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lockstep", action="store_true")
    ap.add_argument("--motion", action="store_true")
    ap.add_argument("--window", type=float, default=10.0, help="seconds measured (10)")
    args = ap.parse_args()
    port = free_base_port()
    env = {**os.environ, "CDMP_BUS_PORT": str(port)}
    os.environ["CDMP_BUS_PORT"] = str(port)
    procs = {"driver": _spawn(["driver", "sim", *(["--lockstep"] if args.lockstep else [])],
                              env),
             "generator": _spawn(["generator"], env)}
    runs = 0
    try:
        with Bus(None) as bus:
            states = bus.latest(bus.keys.driver_state_slow)
            gen = bus.latest(bus.keys.generator_status)
            st = _wait_state(states, lambda s: s.status is DriverStatus.COMMANDING, 60.0)
            q0 = np.array(st.q)
            if args.motion:
                bus.request(bus.keys.generator_control, GeneratorControl(
                    op=GeneratorOp.LOAD, name="swing", primitive=_swing_primitive(q0)),
                    timeout=10.0)
            time.sleep(1.0)
            c0 = {k: _threads(p.pid) for k, p in procs.items()}
            s0, t0 = decode(states.peek(), DriverState), time.monotonic()
            end, forward = t0 + args.window, True
            while time.monotonic() < end:
                if args.motion:
                    g = decode(gen.peek(), GeneratorStatus)
                    if g.state.value in ("IDLE", "DONE") or runs == 0:
                        reply = bus.request(bus.keys.generator_control, GeneratorControl(
                            op=GeneratorOp.RUN, name="swing", goal=None if forward else q0),
                            timeout=10.0)
                        if reply.ok:
                            runs, forward = runs + 1, not forward
                time.sleep(0.2)
            s1, t1 = decode(states.peek(), DriverState), time.monotonic()
            c1 = {k: _threads(p.pid) for k, p in procs.items()}
    finally:
        _stop(list(procs.values()))
    wall, cycles = t1 - t0, max(s1.seq - s0.seq, 1)
    result = {"mode": "lockstep" if args.lockstep else "real time",
              "motion": args.motion, "motions": runs, "wall_s": round(wall, 2),
              "cycles": cycles, "robot_s_per_wall_s": round((s1.robot_time - s0.robot_time)
                                                             / wall, 2),
              "zenoh_runtime": os.environ.get("ZENOH_RUNTIME", ""),
              "loadavg": Path("/proc/loadavg").read_text().split()[:3]}
    for name in procs:
        rows = []
        for key, (cpu, vol, invol) in c1[name].items():
            b = c0[name].get(key, (0.0, 0, 0))
            rows.append({"thread": key[1], "us_per_cycle": round((cpu - b[0]) / cycles * 1e6),
                         "wakeups_per_cycle": round((vol - b[1]) / cycles, 2),
                         "preempted_per_cycle": round((invol - b[2]) / cycles, 2)})
        rows.sort(key=lambda r: (-r["us_per_cycle"], -r["wakeups_per_cycle"]))
        total = sum(r["us_per_cycle"] for r in rows)
        result[name] = {"us_per_cycle": total,
                        "core_pct": round(100.0 * total * cycles * 1e-6 / wall, 1),
                        "wakeups_per_cycle": round(sum(r["wakeups_per_cycle"] for r in rows),
                                                   2),
                        "threads": [r for r in rows if r["us_per_cycle"] or
                                    r["wakeups_per_cycle"] >= 0.05]}
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
