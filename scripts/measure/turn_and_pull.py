"""Issue 13 / 5.8: what the turn-and-pull presses on while the plug is still locked.

Teaches the three primitives (as 5.8's ``prepare``), then runs the task once with the exact
force (``--ideal-sensing`` default on: the force is the physics', not the sensor model's) at
the nominal connector pose or 5.8's run ``--run`` K of seed 0, and prints every ``--every`` s
of robot time from the grasp on: the phase, the commanded TCP x and turn angle (the DMP's
output), the measured ones, the plug's angle (polled from the sim) and the TCP force; then
the turn-and-pull's peak force and how long it was over 30 N.

    .venv/bin/python scripts/measure/turn_and_pull.py --run 10
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from burndy_run import taught_poses  # (this folder: 5.8's primitives and poses)

from cdmp.apps.cell import Cell
from cdmp.apps.demo import run_task, task_for


def _angle(qa, qb) -> float:
    d = abs(float(np.dot(qa, qb)) / (np.linalg.norm(qa) * np.linalg.norm(qb)))
    return float(np.degrees(2.0 * np.arccos(min(1.0, d))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=int, default=0, help="5.8's run (1-based); 0: nominal")
    ap.add_argument("--every", type=float, default=1.0)
    ap.add_argument("--sensed", action="store_true", help="the sensor model's force instead")
    args = ap.parse_args()
    libdir = Path(tempfile.mkdtemp(prefix="cdmp-turn-pull-"))
    quiet = {"say": lambda m: None}
    try:
        nominal, poses = taught_poses(libdir, 0, args.run)
        pos = poses[-1] if poses else nominal
        print(f"connector at {np.round(pos, 4).tolist()}")
        with Cell.launch(lockstep=True, pair=True, burndy=pos.tolist(), library=libdir,
                         record=True, ideal_sensing=not args.sensed, **quiet) as cell:
            poses = cell.sim.burndy()
            grasp_q = np.asarray(poses["grasp"][3:])
            out: dict = {}
            run = threading.Thread(target=lambda: out.update(r=run_task(cell, task_for(poses))))
            run.start()
            plug = []  # (robot time, angle [deg]) polled
            while run.is_alive():
                plug.append((cell.robot_time(), np.degrees(cell.sim.burndy()["angle"])))
                time.sleep(0.05)
            run.join()
            r = out["r"]
            states = r["states"]
            t_grasp = next(s.robot_time for s in states if s.grasped)
            by_time = {round(s.robot_time, 3): s for s in states}
            tel = [t for t in r["telemetry"] if t.robot_time > t_grasp and t.y.size == 7]
            pt, pa = np.array(plug).T if plug else (np.zeros(1), np.zeros(1))
            next_t = t_grasp
            for t in tel:
                if t.robot_time < next_t:
                    continue
                next_t += args.every
                s = by_time.get(round(t.robot_time, 3))
                if s is None:
                    continue
                a = float(np.interp(t.robot_time, pt, pa))
                print(f"t={t.robot_time - t_grasp:6.2f} s phase {t.phase:.3f}  command x "
                      f"{t.y[0]:.4f} turn {_angle(t.y[3:], grasp_q):5.1f} deg | measured x "
                      f"{s.tcp_pose[0]:.4f} turn {_angle(s.tcp_pose[3:], grasp_q):5.1f} | plug "
                      f"{a:5.1f} deg | |F| {np.linalg.norm(s.wrench_tcp[:3]):5.1f} N")
            f = np.array([np.linalg.norm(s.wrench_tcp[:3]) for s in states
                          if s.robot_time > t_grasp])
            print(f"turn-and-pull: peak |F| {f.max():.1f} N, over 30 N for "
                  f"{np.sum(f > 30.0) * 1e-3:.2f} s; task "
                  f"{'SUCCESS' if r['ok'] else 'FAILED'}, steps "
                  f"{[round(d, 2) for _, d in r['steps']]} s")
    finally:
        shutil.rmtree(libdir, ignore_errors=True)


if __name__ == "__main__":
    main()
