"""One of ``cdmp experiments``' 5.8 task runs again, to see why it failed.

Teaches the three primitives in a launched cell (as 5.8's ``prepare``), then runs the task in a
fresh launch with the connector at the pose 5.8's run ``--run`` K (1-based) of seed ``--seed``
drew, ``--repeat`` times. Prints per repetition: success, the steps done with their durations,
the connector's state, the supervisor's events after the last step done, and the TCP force
peak during the turn-and-pull [N].

    nice -n 10 .venv/bin/python scripts/measure/burndy_run.py --seed 0 --run 10 --repeat 2
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

from cdmp.apps.demo import launch_cell, run_task, task_for
from cdmp.apps.experiments import burndy_task
from cdmp.apps.experiments.common import Lab


def taught_poses(libdir: Path, seed: int, runs: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Teach 5.8's three primitives into ``libdir`` (as 5.8's ``prepare``, in a launch of its
    own) and draw the connector poses of 5.8's first ``runs`` runs of ``seed``: ``(nominal,
    poses)`` [m]."""
    lab = Lab(None, libdir, libdir=libdir, say=lambda m: None)
    with launch_cell(library=libdir, say=lambda m: None) as cell:
        lab.cell = cell
        burndy_task.prepare(lab)
        lab.cell = None
    nominal = lab.cache["burndy_nominal"]
    rng = np.random.default_rng(seed)
    return nominal, [nominal + rng.uniform(-burndy_task.SPREAD, burndy_task.SPREAD, 3)
                     for _ in range(runs)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--run", type=int, default=1, help="5.8's run number (1-based)")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    libdir = Path(tempfile.mkdtemp(prefix="cdmp-burndy-run-"))
    try:
        pos = taught_poses(libdir, args.seed, args.run)[1][-1]
        print(f"connector at {np.round(pos, 4).tolist()} (seed {args.seed}, run {args.run})")
        for k in range(args.repeat):
            with launch_cell(burndy=pos.tolist(), library=libdir, say=lambda m: None) as cell:
                poses = cell.sim.burndy()
                r = run_task(cell, task_for(poses))
                print(f"repetition {k + 1}: {'SUCCESS' if r['ok'] else 'FAILED'}, steps "
                      f"{r['steps']}, connector {r['burndy']}")
                n_done = 0
                for e in r["events"]:
                    n_done += e.kind == "step_done"
                    if n_done >= len(r["steps"]) and e.kind != "step_done":
                        print(f"  {e.source} {e.kind}: {e.message[:200]} {e.data or ''}")
                f = np.array([np.linalg.norm(s.wrench_tcp[:3]) for s in r["states"]])
                print(f"  TCP force peak over the run {f.max():.1f} N, at the end "
                      f"{f[-1]:.1f} N")
    finally:
        shutil.rmtree(libdir, ignore_errors=True)


if __name__ == "__main__":
    main()
