"""Issue 13: after 5.8's task, does the idle hold give way to the plug it still holds?

Teaches the three primitives (as 5.8's ``prepare``), then for each ``--runs`` K (1-based, the
connector pose 5.8's run K of seed 0 draws) runs the task in a fresh launch and holds 3 s of
robot time after it: prints the generator's ``hold_yields`` before and after, how far the hold's
setpoint moved [rad] and the TCP force then [N].

    .venv/bin/python scripts/measure/hold_after_task.py --runs 1 4 7
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np
from burndy_run import taught_poses  # (this folder: 5.8's primitives and poses)

from cdmp.apps.demo import launch_cell, run_task, task_for


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, nargs="+", default=[1])
    ap.add_argument("--hold", type=float, default=3.0, help="robot time held after [s]")
    args = ap.parse_args()
    libdir = Path(tempfile.mkdtemp(prefix="cdmp-hold-after-"))
    try:
        poses = taught_poses(libdir, 0, max(args.runs))[1]
        for k in args.runs:
            with launch_cell(burndy=poses[k - 1].tolist(), library=libdir,
                             say=lambda m: None) as cell:
                r = run_task(cell, task_for(cell.sim.burndy()))
                before = cell.generator().counters.get("hold_yields", 0)
                q0 = np.array(cell.state().q_cmd)
                cell.wait_robot(args.hold)
                after = cell.generator().counters.get("hold_yields", 0)
                st = cell.state()
                print(f"run {k}: task {'SUCCESS' if r['ok'] else 'FAILED'}, grasped "
                      f"{st.grasped}; over {args.hold:g} s of holding: hold_yields {before} -> "
                      f"{after}, setpoint moved {np.linalg.norm(np.array(st.q_cmd) - q0):.4f} "
                      f"rad, TCP force {np.linalg.norm(st.wrench_tcp[:3]):.1f} N", flush=True)
    finally:
        shutil.rmtree(libdir, ignore_errors=True)


if __name__ == "__main__":
    main()
