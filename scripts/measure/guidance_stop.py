"""Issue 13 item 3: how far the command moves once the phase stops (robot guidance let go,
or a pause), straight from the generator's Runner (no bus).

A reach fitted with the generator's own ``fit`` is run in robot-guidance coupling, pushed at
10 N (above the 2 N threshold) until ``--release`` of the way, then let go; and once more in
autonomous coupling with a PAUSE at the same moment. Printed: the braking travel (from the
release until the phase rate is 0) and the drift over the 2 s after that, for the default
gains and Table 5.4's K, D.

    .venv/bin/python scripts/measure/guidance_stop.py [--path curved|straight] [--release 0.3]
"""

from __future__ import annotations

import argparse

import numpy as np

from generator import fit
from generator.canonical import Coupling

DT = 0.001
AFTER = 2.0  # drift measured over this long after the phase stopped [s]


def reach(path: str, k: float, d: float):
    t = np.linspace(0.0, 1.0, 1001)
    mj = 10 * t**3 - 15 * t**4 + 6 * t**5
    if path == "straight":
        y = np.column_stack([0.2 * mj, 0 * mj, 0 * mj])
    else:
        y = np.column_stack([0.25 * mj, 0.15 * np.sin(np.pi * mj), -0.1 * mj**2])
    return fit(t, y, stiffness=k, damping=d)


def stop(primitive, release: float, pause: bool) -> tuple[float, float, float]:
    """(braking travel [m], drift over AFTER once stopped [m], time to stop [s])."""
    runner = primitive.runner(coupling=Coupling.autonomous() if pause else Coupling.guidance())
    n_rel = int(round(release / DT))
    ys, stopped = [], None
    for i in range(int((release + AFTER + 2.0) / DT)):
        if pause and i == n_rel:
            runner.pause()
        force = 10.0 if (pause or i < n_rel) else 0.0
        y, _, _ = runner.step(DT, measured=runner.y.copy(), force=force)
        ys.append(y.copy())
        still = (runner.speed == 0.0) if pause else (runner.rate == 0.0)
        if i >= n_rel and stopped is None and still:
            stopped = i
    ys = np.array(ys)
    if stopped is None:
        raise SystemExit("the phase never stopped")
    braking = np.linalg.norm(ys[stopped] - ys[n_rel - 1])
    drift = np.linalg.norm(ys[stopped + int(AFTER / DT)] - ys[stopped])
    return braking, drift, (stopped - n_rel + 1) * DT


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--path", choices=("curved", "straight"), default="curved")
    ap.add_argument("--release", type=float, default=0.3, help="fraction of the 1 s reach")
    args = ap.parse_args()
    for name, (k, d) in {"defaults K400 D40": (400.0, 40.0),
                         "Table 5.4 K50 D80": (50.0, 80.0)}.items():
        primitive = reach(args.path, k, d)
        for pause in (False, True):
            braking, drift, t_stop = stop(primitive, args.release, pause)
            print(f"{name}  {'pause  ' if pause else 'let go '}: braking {braking * 1e3:6.2f} mm"
                  f" in {t_stop * 1e3:4.0f} ms; drift over {AFTER:.0f} s after the stop "
                  f"{drift * 1e3:8.4f} mm")


if __name__ == "__main__":
    main()
