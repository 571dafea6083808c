"""CPU cost of the executed path's per-tick work (generator.retrace_path.ExecutedPath): ``record``
(every running tick, the hot loop) and ``glide_back`` (every retrace tick with the contact
reaction on), on a recorded slow reach (a joint ramp, 20 s at 1 kHz, 0.02 rad/s).

    nice -n 10 .venv/bin/python scripts/measure/retrace_cost.py
"""

from __future__ import annotations

import time

import numpy as np

from cdmp.robot.kinematics import Kinematics
from generator.retrace_path import ExecutedPath

Q0 = np.array([0.0, 0.6, 0.0, -1.2, 0.0, 0.9, 0.0])


def main() -> int:
    kin = Kinematics.from_mjcf()
    n = 20000
    q = Q0 + np.outer(np.linspace(0.0, 0.4, n), np.ones(7))
    path = ExecutedPath(n, 7, 1000.0)
    t0 = time.perf_counter()
    for row in q:
        path.record(row)
    rec = (time.perf_counter() - t0) / n * 1e6
    path.start_retrace(path.n)
    out = np.zeros(7)
    jac = kin.jacobian(q[-1])[:3]
    ticks, t0 = 0, time.perf_counter()
    while ticks < 5000 and path.glide_back(1e-3, jac, 0.03, False, out):
        ticks += 1
    glide = (time.perf_counter() - t0) / max(ticks, 1) * 1e6
    t0 = time.perf_counter()
    for _ in range(1000):
        kin.jacobian(out)
    jt = (time.perf_counter() - t0) * 1e3
    print(f"record {rec:.1f} us/tick; glide_back {glide:.1f} us/tick over {ticks} ticks; "
          f"TCP Jacobian {jt:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
