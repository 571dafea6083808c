"""The TCP force estimate of a held arm with nothing touching it, under the sim's sensor model:
the level a holding arm's "nothing pushing" must sit at (generator.hold.HoldYield). In-process
(tests/_lib/contact_cell.py): per sensing seed, the arm is reset to a seeded random pose near
home, held 1.5 s, and the last second of the generator's |F| estimate summarised (mean, sd, max).

    .venv/bin/python scripts/measure/held_force_level.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "tests" / "_lib"), str(ROOT)]

from contact_cell import ContactCell, reach  # noqa: E402

from cdmp.robot.kinematics import Kinematics  # noqa: E402
from drivers.mujoco.sim import IiwaSim  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="sensing seeds 0..N-1 (5)")
    a = ap.parse_args()
    kin = Kinematics.from_mjcf()
    q0 = IiwaSim.load().q.copy()
    prim, _ = reach(kin, q0, np.full(7, 0.01), 1.0)  # (loaded, never run)
    for seed in range(a.seeds):
        cell = ContactCell(kin, prim, sensing_seed=seed)
        cell.sim.reset(q0 + np.random.default_rng(seed).uniform(-0.5, 0.5, 7))
        cell.machine.tick(0.0, cell.time)
        f = []
        for _ in range(1500):
            cell.step()
            f.append(cell.machine._force)
        f = np.array(f[500:])
        print(f"sensing seed {seed}: held |F| estimate mean {f.mean():.2f} N, sd {f.std():.2f} N,"
              f" max {f.max():.2f} N")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
