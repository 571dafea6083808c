"""What slows a single cold learning call: movement_primitives' work, or any gap at all?

``cdmp bench dmp`` times our single calls right after movement_primitives' (``cold``). This
script times the same call of ours (thread CPU time, so preemption itself is left out) right
after four different things, taking turns, on the bench's cases:

- ``steady``: our own call (caches warm with our work);
- ``mp``: one movement_primitives fit of the same data (the bench's cold call);
- ``spin``: a pure-Python busy wait as long as that fit's median (no numpy, no memory);
- ``sleep``: a sleep as long, the CPU left to the machine's other processes.

If ``spin`` and ``sleep`` cost as much as ``mp``, the cold penalty is the machine's (the
scheduler running other processes on the core between the calls), not the other library's.
One BLAS thread, GC off. Prints a table; asserts nothing::

    python scripts/measure/dmp_cold_controls.py [--repeat 30] [--sim]
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

from cdmp.apps.bench_demos import hand_2d, sim_guided  # noqa: E402
from cdmp.apps.bench_dmp import _mp_learn, blas_threads, demo_2d  # noqa: E402
from generator import fit  # noqa: E402


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def measure(t, y, groups, repeat: int) -> dict:
    def ours():
        fit(t, y, n_kernels=50, groups=groups)

    mp = _mp_learn(t, y)
    ours()
    mp()
    mp_s = []
    for _ in range(5):
        t0 = time.perf_counter()
        mp()
        mp_s.append(time.perf_counter() - t0)
    gap = float(np.median(mp_s))
    before = {"steady": ours, "mp": mp, "spin": lambda: _spin(gap),
              "sleep": lambda: time.sleep(gap)}
    cpu = {k: [] for k in before}
    gc.disable()
    try:
        for _ in range(repeat):
            for k, pre in before.items():
                pre()
                c0 = time.thread_time()
                ours()
                cpu[k].append(time.thread_time() - c0)
    finally:
        gc.enable()
    return {"gap_ms": 1e3 * gap, **{k: (1e3 * float(np.median(v)), 1e3 * min(v))
                                    for k, v in cpu.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--sim", action="store_true", help="add a sim hand-guided 14-DOF demo")
    args = ap.parse_args(argv)
    blas_threads(1)
    cases = {"synthetic 2-D": (*demo_2d(), None)}
    cases |= {d.name: (d.t, d.y, d.groups) for d in (hand_2d(1), hand_2d(2))}
    if args.sim:
        d = sim_guided(1)
        cases[d.name] = (d.t, d.y, d.groups)
    print(f"load average {os.getloadavg()[0]:.1f}; our fit's thread CPU time [ms], "
          "median/min, right after:")
    print(f"{'case':28s} {'gap':>6s} {'steady':>13s} {'mp':>13s} {'spin':>13s} {'sleep':>13s}")
    for name, (t, y, groups) in cases.items():
        r = measure(t, y, groups, args.repeat)
        cols = " ".join(f"{r[k][0]:6.2f}/{r[k][1]:<6.2f}" for k in ("steady", "mp", "spin",
                                                                   "sleep"))
        print(f"{name:28s} {r['gap_ms']:6.1f} {cols}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
